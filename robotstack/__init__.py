"""robotstack: a control stack for a research powered wheelchair.

The top level (core) holds what every room shares: pose and time types, geometry, TUM
trajectories, configuration, errors, the stereo frame, calibration and source types, source
specs, and the plugin manager with its hook specs and the localizer contract. Core imports no
room. ``hookimpl`` is the marker plugins implement the hooks with. See ``docs/`` and the design
notes.
"""

from importlib.metadata import PackageNotFoundError, version

from robotstack.hookspecs import hookimpl

try:
    __version__ = version("robotstack")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__", "hookimpl"]
