"""The ZED2's UVC video modes: one side-by-side YUYV frame per exposure, left eye on the left."""

from __future__ import annotations

from dataclasses import dataclass

from robotstack.errors import ConfigError


@dataclass(frozen=True, slots=True)
class Mode:
    """A UVC mode. ``width``/``height`` are the side-by-side frame's (px); each eye is
    ``eye_width`` x ``height``. ``calib_key`` names the resolution in the factory calibration file
    (``LEFT_CAM_<calib_key>``)."""

    name: str
    width: int
    height: int
    fps: tuple[int, ...]
    calib_key: str

    @property
    def eye_width(self) -> int:
        """Width of one eye's image (px)."""
        return self.width // 2

    @property
    def eye_size(self) -> tuple[int, int]:
        """``(width, height)`` of one eye's image (px), OpenCV's size order."""
        return self.eye_width, self.height


MODES: dict[str, Mode] = {
    m.name: m
    for m in (
        Mode("HD2K", 4416, 1242, (15,), "2K"),
        Mode("HD1080", 3840, 1080, (15, 30), "FHD"),
        Mode("HD720", 2560, 720, (15, 30, 60), "HD"),
        Mode("VGA", 1344, 376, (15, 30, 60, 100), "VGA"),
    )
}


def _mode_list() -> str:
    return "; ".join(
        f"{m.name} {m.width}x{m.height} @ {'/'.join(map(str, m.fps))} fps" for m in MODES.values()
    )


def get_mode(name: str, *, source: str = "zed2 mode") -> Mode:
    """The mode called ``name`` (case-insensitive); a :class:`ConfigError` listing the modes if
    there is none."""
    mode = MODES.get(name.upper())
    if mode is None:
        raise ConfigError(f"unknown mode {name!r} (modes: {_mode_list()})", source=source)
    return mode


def parse_mode(text: str, *, snap: bool = False, source: str = "zed2 mode") -> Mode:
    """A mode from its name (``HD720``) or a size ``WxH``, side-by-side (``2560x720``) or one eye
    (``1280x720``). A size no mode has is a :class:`ConfigError`, or with ``snap`` the mode whose
    side-by-side or single-eye pixel count is nearest."""
    width_text, sep, height_text = text.lower().partition("x")
    if not sep:
        return get_mode(text, source=source)
    try:
        width, height = int(width_text), int(height_text)
    except ValueError:
        raise ConfigError(f"bad size {text!r}, expected WxH", source=source) from None
    mode = mode_for_frame_size(width, height) or mode_for_eye_size(width, height)
    if mode is not None:
        return mode
    if not snap:
        raise ConfigError(
            f"no mode has size {width}x{height} (modes: {_mode_list()}; pass snap to take "
            "the nearest)",
            source=source,
        )
    area = width * height
    return min(
        MODES.values(),
        key=lambda m: min(abs(m.width * m.height - area), abs(m.eye_width * m.height - area)),
    )


def resolve_fps(mode: Mode, fps: float, *, snap: bool = False, source: str = "zed2 mode") -> int:
    """A frame rate the mode supports: ``fps`` itself, or with ``snap`` the nearest supported rate
    (ties go to the lower one). Without ``snap`` an unsupported rate is a :class:`ConfigError`."""
    if fps in mode.fps:
        return int(fps)
    if not snap:
        raise ConfigError(
            f"{mode.name} does not run at {fps:g} fps (supported: "
            f"{', '.join(map(str, mode.fps))}; pass snap to take the nearest)",
            source=source,
            field="fps",
        )
    return min(mode.fps, key=lambda rate: (abs(rate - fps), rate))


def mode_for_frame_size(width: int, height: int) -> Mode | None:
    """The mode whose side-by-side frame is ``width`` x ``height``, or ``None``."""
    for mode in MODES.values():
        if (mode.width, mode.height) == (width, height):
            return mode
    return None


def mode_for_eye_size(width: int, height: int) -> Mode | None:
    """The mode whose single-eye image is ``width`` x ``height``, or ``None``."""
    for mode in MODES.values():
        if mode.eye_size == (width, height):
            return mode
    return None
