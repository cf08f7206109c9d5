"""The multi-map selector (paper 000, Section II): selects, at every localization step, the map
whose motion agrees with the interoceptive sensor, excluding maps whose absolute poses disagree.

Imports core modules only (geometry, estimate, clock, tum, config, errors).
"""

from robotstack.selection.params import EmptySetPolicy, SelectorParams
from robotstack.selection.selector import MapSelector, SelectionResult
from robotstack.selection.trace import (
    InputState,
    MapTrace,
    SelectionStatus,
    StepTrace,
    write_trace_csv,
)

__all__ = [
    "EmptySetPolicy",
    "InputState",
    "MapSelector",
    "MapTrace",
    "SelectionResult",
    "SelectionStatus",
    "SelectorParams",
    "StepTrace",
    "write_trace_csv",
]
