"""The localization pipeline: derived inputs computed once per frame, then every localizer.

Built from ``[[localizer]]`` specs through the plugin manager. Derived inputs (e.g. the ORB front
end's ``stereo_features``) are computed only when some localizer needs them, once per new raw
input, in dependency order, and shared by every localizer that declared them; so N visual maps
cost one feature extraction. Every localizer runs behind :class:`IsolatedLocalizer`
(``derive_only``: no localizer is built, only the derivers their inputs need). With
``reloc_per_frame``, the map localizers share a per-frame relocalization budget
(:mod:`robotstack.runtime.reloc_budget`). :meth:`LocalizationPipeline.derive` (the front end) and
:meth:`LocalizationPipeline.localize` (the localizers) may run in two threads on consecutive
frames.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass

from robotstack.errors import PluginError
from robotstack.estimate import PoseEstimate
from robotstack.localizer_contract import (
    InputDeriver,
    InputType,
    LocalizerContext,
    LocalizerKind,
    LocalizerSpec,
)
from robotstack.localizers.isolation import IsolatedLocalizer
from robotstack.plugins import PluginManager
from robotstack.runtime.reloc_budget import RelocalizationBudget


@dataclass
class DeriverState:
    """One derived input's deriver and its failure count."""

    input_type: InputType
    derive: InputDeriver
    errors: int = 0
    last_error: str | None = None


@dataclass(frozen=True)
class DerivedInputs:
    """One step's inputs: the raw and derived ones by input name, and the derived inputs that
    failed → the error."""

    available: Mapping[str, object]
    failed: Mapping[str, str]


class LocalizationPipeline:
    """All localizers of a run and the derived inputs they need."""

    def __init__(
        self,
        *,
        manager: PluginManager,
        specs: Sequence[LocalizerSpec],
        context: LocalizerContext,
        reloc_per_frame: int | None = None,
        stage_timer: Callable[[], int] | None = None,
        derive_only: bool = False,
    ) -> None:
        plugins = manager.localizer_plugins()
        input_types = manager.input_types()
        names = [spec.name for spec in specs]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise PluginError(f"localizer names must be unique, repeated: {duplicates}")
        self.localizers: dict[str, IsolatedLocalizer] = {}
        needed: list[str] = []  # the inputs of every spec's localizer
        for spec in specs:
            if spec.plugin not in plugins:
                manager.create_localizer(spec, context)  # raises the manager's clear error
            plugin = plugins[spec.plugin]
            needed.extend(plugin.inputs)
            if derive_only:
                continue
            instance = plugin.factory(spec, context)
            self.localizers[spec.name] = IsolatedLocalizer(
                instance, kind=plugin.kind, inputs=plugin.inputs
            )
        #: Shared by the map localizers that take permits (``reloc_per_frame`` given), else None.
        self.reloc_budget: RelocalizationBudget | None = None
        if reloc_per_frame is not None:
            self.reloc_budget = RelocalizationBudget(reloc_per_frame)
            self.reloc_budget.install(
                (name, loc.inner)
                for name, loc in self.localizers.items()
                if loc.kind is LocalizerKind.MAP
            )
        #: With ``stage_timer`` (e.g. ``time.thread_time_ns``): its total (ns) per deriver and
        #: localizer name, summed over every call.
        self.stage_ns: dict[str, int] = {}
        self._timer = stage_timer
        self._derivers: dict[str, DeriverState] = {}
        self._failed: dict[str, str] = {}
        for name in self._derivation_order(input_types, needed):
            input_type = input_types[name]
            assert input_type.factory is not None
            self._derivers[name] = DeriverState(input_type, input_type.factory(context))

    def _derivation_order(
        self, input_types: Mapping[str, InputType], needed: Sequence[str]
    ) -> list[str]:
        order: list[str] = []

        def visit(name: str, chain: tuple[str, ...]) -> None:
            if name in chain:
                raise PluginError(f"derived inputs form a cycle: {' -> '.join((*chain, name))}")
            input_type = input_types[name]
            if input_type.factory is None or name in order:
                return
            for required in input_type.requires:
                visit(required, (*chain, name))
            order.append(name)

        for name in needed:
            visit(name, ())
        return order

    def names(self, kind: LocalizerKind) -> list[str]:
        """Instance names of the localizers of one kind, in configuration order."""
        return [name for name, loc in self.localizers.items() if loc.kind is kind]

    @property
    def derivers(self) -> Mapping[str, DeriverState]:
        """Derived inputs in the order they are computed."""
        return self._derivers

    @property
    def failed_inputs(self) -> Mapping[str, str]:
        """The derived inputs that failed in the last :meth:`process` call → the error."""
        return self._failed

    def process(self, stamp_ns: int, raw: Mapping[str, object]) -> dict[str, PoseEstimate]:
        """Derive what the raw inputs allow, then update every localizer that has new data
        (:meth:`derive` then :meth:`localize`).

        Returns the estimates of the localizers that were updated, by instance name. A deriver
        that raises is counted, and every localizer that needs its input (directly or through
        another derived input) is LOST at this step with the deriver's error.
        """
        return self.localize(stamp_ns, self.derive(raw))

    def derive(self, raw: Mapping[str, object]) -> DerivedInputs:
        """The derived inputs the raw inputs allow (the front end of a frame). It touches only
        the derivers, so one thread may run it for the next frame while another runs
        :meth:`localize` on this one (the worker process does)."""
        available: dict[str, object] = dict(raw)
        # per call: the control thread (odometry) and the camera thread call this concurrently
        failed_inputs: dict[str, str] = {}
        for name, state in self._derivers.items():
            failed = [req for req in state.input_type.requires if req in failed_inputs]
            if failed:
                failed_inputs[name] = failed_inputs[failed[0]]
                continue
            if not all(req in available for req in state.input_type.requires):
                continue
            start = self._tick()
            try:
                available[name] = state.derive(
                    {req: available[req] for req in state.input_type.requires}
                )
            except Exception as exc:  # isolation: a failing deriver must not stop the others
                state.errors += 1
                state.last_error = f"{type(exc).__name__}: {exc}"
                failed_inputs[name] = f"{name}: {state.last_error}"
            self._tock(name, start)
        self._failed = failed_inputs
        return DerivedInputs(available, failed_inputs)

    def localize(
        self, stamp_ns: int, derived: DerivedInputs, names: Collection[str] | None = None
    ) -> dict[str, PoseEstimate]:
        """Update every localizer (or those of ``names``) that has new data in ``derived``
        (see :meth:`process`)."""
        available, failed_inputs = derived.available, derived.failed
        estimates: dict[str, PoseEstimate] = {}
        for name, localizer in self.localizers.items():
            if names is not None and name not in names:
                continue
            failed = [key for key in localizer.inputs if key in failed_inputs]
            if failed:
                estimates[name] = localizer.lost(stamp_ns, failed_inputs[failed[0]])
            elif any(key in available for key in localizer.inputs):
                start = self._tick()
                estimates[name] = localizer.update(stamp_ns, available)
                self._tock(name, start)
        return estimates

    def _tick(self) -> int:
        return self._timer() if self._timer is not None else 0

    def _tock(self, name: str, start: int) -> None:
        if self._timer is not None:
            self.stage_ns[name] = self.stage_ns.get(name, 0) + self._timer() - start
