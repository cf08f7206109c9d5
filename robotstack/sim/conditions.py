"""Environmental conditions as data: a named set of appearance changes of one world.

A condition chooses what the world's *slots* show (e.g. the windows show the outdoor scene when the
blinds are open, the slats when they are closed), which lamp groups are lit and how strongly,
how much daylight and direct sun come in through the window apertures (and whether the sun is cut
into stripes by the slats), and the camera's response (gain, black level, noise, vignetting).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from robotstack.config import ConfigView
from robotstack.errors import InputError

SUN_PATTERNS = ("none", "open", "slats")

_KNOWN = frozenset(
    {
        "id",
        "name",
        "time_of_day",
        "blinds",
        "description",
        "slots",
        "lamps",
        "daylight",
        "sun",
        "sun_pattern",
        "gain",
        "black_level",
        "noise_sigma",
        "vignetting",
    }
)


@dataclass(frozen=True)
class Condition:
    """One environmental condition of a world.

    - ``id`` (1-based, as in paper 000's Table I) and ``name`` (e.g. ``midday-open``);
      ``time_of_day`` and ``blinds`` are labels for reports.
    - ``slots``: slot name -> texture shown by every surface with that slot.
    - ``lamps``: lamp group -> intensity multiplier (groups not named are off).
    - ``daylight``: diffuse daylight at the window apertures (relative illumination, 0 at night).
    - ``sun``: direct sunlight through the apertures (relative illumination); ``sun_pattern``
      ``open`` (whole aperture), ``slats`` (striped by the blind slats) or ``none``.
    - Camera response: ``gain`` (multiplies radiance), ``black_level`` (grey levels added, lifts
      the blacks and lowers contrast), ``noise_sigma`` (grey levels, Gaussian, per pixel and
      frame), ``vignetting`` (relative fall-off at the image corner, 0..1).
    """

    id: int
    name: str
    time_of_day: str
    blinds: str
    slots: dict[str, str] = field(default_factory=dict)
    lamps: dict[str, float] = field(default_factory=dict)
    daylight: float = 0.0
    sun: float = 0.0
    sun_pattern: str = "none"
    gain: float = 1.0
    black_level: float = 0.0
    noise_sigma: float = 1.0
    vignetting: float = 0.0
    description: str = ""

    @property
    def label(self) -> str:
        """``"<id>:<name>"`` for reports."""
        return f"{self.id}:{self.name}"


def parse_condition(view: ConfigView) -> Condition:
    """A :class:`Condition` from one ``[[condition]]`` table; errors name the file and key."""
    view.check_known(_KNOWN)
    slots_view = view.table("slots")
    slots = {key: slots_view.get_str(key) for key in slots_view.data}
    lamps_view = view.table("lamps")
    lamps = {key: lamps_view.get_float(key, min=0.0) for key in lamps_view.data}
    sun_pattern = view.get_str("sun_pattern", "none")
    if sun_pattern not in SUN_PATTERNS:
        raise view.error("sun_pattern", f"must be one of {', '.join(SUN_PATTERNS)}")
    return Condition(
        id=view.get_int("id", min=1),
        name=view.get_str("name"),
        time_of_day=view.get_str("time_of_day", ""),
        blinds=view.get_str("blinds", ""),
        description=view.get_str("description", ""),
        slots=slots,
        lamps=lamps,
        daylight=view.get_float("daylight", 0.0, min=0.0),
        sun=view.get_float("sun", 0.0, min=0.0),
        sun_pattern=sun_pattern,
        gain=view.get_float("gain", 1.0, positive=True),
        black_level=view.get_float("black_level", 0.0, min=0.0, max=128.0),
        noise_sigma=view.get_float("noise_sigma", 1.0, min=0.0, max=50.0),
        vignetting=view.get_float("vignetting", 0.0, min=0.0, max=0.9),
    )


def find_condition(conditions: tuple[Condition, ...], key: str | int, *, source: str) -> Condition:
    """The condition with id ``key`` (an int or digits) or name ``key``."""
    text = str(key).strip()
    for condition in conditions:
        if text == str(condition.id) or text == condition.name:
            return condition
    known = ", ".join(c.label for c in conditions)
    raise InputError(
        f"unknown condition {text!r} (known: {known})", source=source, field="condition"
    )
