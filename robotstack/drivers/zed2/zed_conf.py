"""The ZED factory calibration file ``SN<serial>.conf`` (INI).

``[LEFT_CAM_<res>]`` / ``[RIGHT_CAM_<res>]`` for res in 2K, FHD, HD, VGA hold
``fx fy cx cy k1 k2 p1 p2 k3`` (px, OpenCV distortion order). ``[STEREO]`` holds ``Baseline``
(mm), ``TY`` and ``TZ`` (mm; newer files without the ``_<res>`` suffix, older ones with it) and
``CV_<res>``, ``RX_<res>``, ``RZ_<res>`` (rad). The rig maps left-camera to right-camera
coordinates as OpenCV expects: ``R = Rodrigues([RX, CV, RZ])``, ``T = [-Baseline, TY, TZ]``
(converted to m).

Factory files of older cameras (the original ZED, the ZED Mini) lack terms the ZED SDK takes as
zero: ``k3``, ``p1``/``p2`` and ``TY``/``TZ``. They are taken as zero here too, with a
:class:`CalibrationWarning` (also kept in :attr:`ZedFactoryCalibration.warnings`) naming each
key. Keys are case-insensitive, so ``BaseLine`` (some older files) reads as ``Baseline``.
"""

from __future__ import annotations

import configparser
import re
import warnings
from pathlib import Path

import cv2
import numpy as np

from robotstack.drivers.zed2.modes import MODES, Mode, mode_for_eye_size
from robotstack.drivers.zed2.rectify import Matrix, Rectifier, StereoRig
from robotstack.errors import InputError
from robotstack.ranges import FINITE, POSITIVE, check_value
from robotstack.textfile import read_text

RESOLUTIONS = tuple(mode.calib_key for mode in MODES.values())
INTRINSIC_KEYS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
#: Intrinsic terms taken as zero when a file lacks them (as the ZED SDK does).
OPTIONAL_INTRINSICS = frozenset({"p1", "p2", "k3"})


class CalibrationWarning(UserWarning):
    """A calibration file was read with terms it lacks taken as zero."""


_SERIAL = re.compile(r"^SN(\d+)\.conf$", re.IGNORECASE)


class ZedFactoryCalibration:
    """A parsed ``SN<serial>.conf``. Rigs and their rectifiers are built per resolution on first
    use and kept, so the remap tables of a mode are computed once."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        match = _SERIAL.match(self.path.name)
        self.serial: str | None = match.group(1) if match else None
        parser = configparser.ConfigParser(interpolation=None, strict=True)
        text = read_text(self.path, "calibration")
        try:
            parser.read_string(text, source=str(self.path))
        except configparser.Error as exc:
            raise InputError(
                f"not a valid INI file: {exc.message}", source=str(self.path)
            ) from None
        self._parser = parser
        self._rectifiers: dict[str, Rectifier] = {}
        #: One message per rig built with keys taken as zero.
        self.warnings: list[str] = []

    def resolutions(self) -> list[str]:
        """The resolution keys (``2K``, ``FHD``, ``HD``, ``VGA``) with both eye sections present."""
        return [
            res
            for res in RESOLUTIONS
            if self._parser.has_section(f"LEFT_CAM_{res}")
            and self._parser.has_section(f"RIGHT_CAM_{res}")
        ]

    def _value(self, section: str, keys: tuple[str, ...], zeroed: list[str] | None = None) -> float:
        """The first of ``keys`` present in ``section``, as a finite float. With ``zeroed``, a
        missing key is 0.0 and ``[section] key`` is appended to ``zeroed``."""
        where = f"{self.path} [{section}]"
        if not self._parser.has_section(section):
            raise InputError("section missing", source=where, field=keys[0])
        for key in keys:
            if self._parser.has_option(section, key):
                text = self._parser.get(section, key)
                try:
                    value = float(text)
                except ValueError:
                    raise InputError(f"not a number: {text!r}", source=where, field=key) from None
                check_value(value, FINITE, key, source=where, error=InputError)
                return value
        if zeroed is not None:
            zeroed.append(f"[{section}] {'/'.join(keys)}")
            return 0.0
        raise InputError("key missing", source=where, field=keys[0])

    def _eye(self, side: str, mode: Mode, zeroed: list[str]) -> tuple[Matrix, Matrix]:
        section = f"{side}_CAM_{mode.calib_key}"
        where = f"{self.path} [{section}]"
        fx, fy, cx, cy, k1, k2, p1, p2, k3 = (
            self._value(section, (k,), zeroed if k in OPTIONAL_INTRINSICS else None)
            for k in INTRINSIC_KEYS
        )
        for name, value in (("fx", fx), ("fy", fy)):
            check_value(value, POSITIVE, name, source=where, error=InputError)
        width, height = mode.eye_size
        for name, value, size in (("cx", cx, width), ("cy", cy, height)):
            if not 0 <= value <= size:
                raise InputError(
                    f"{value} px is outside the {width}x{height} image", source=where, field=name
                )
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return K, np.array([k1, k2, p1, p2, k3])

    def rig(self, mode: Mode) -> StereoRig:
        """The raw stereo rig of ``mode``'s resolution."""
        res = mode.calib_key
        zeroed: list[str] = []
        K_left, D_left = self._eye("LEFT", mode, zeroed)
        K_right, D_right = self._eye("RIGHT", mode, zeroed)
        baseline_mm = self._value("STEREO", ("Baseline",))
        check_value(
            baseline_mm, POSITIVE, "Baseline", source=f"{self.path} [STEREO]", error=InputError
        )
        ty_mm = self._value("STEREO", (f"TY_{res}", "TY"), zeroed)
        tz_mm = self._value("STEREO", (f"TZ_{res}", "TZ"), zeroed)
        rotation = np.array(
            [self._value("STEREO", (f"{axis}_{res}",)) for axis in ("RX", "CV", "RZ")]
        )
        R = np.asarray(cv2.Rodrigues(rotation)[0], dtype=np.float64)
        T_m = np.array([-baseline_mm, ty_mm, tz_mm]) / 1000.0
        if zeroed:
            message = f"{self.path} ({res}): taken as zero (missing): {', '.join(zeroed)}"
            self.warnings.append(message)
            warnings.warn(message, CalibrationWarning, stacklevel=2)
        return StereoRig(
            mode.eye_size, K_left, D_left, K_right, D_right, R, T_m, f"{self.path} ({res})"
        )

    def rectifier(self, eye_size: tuple[int, int]) -> Rectifier:
        """The rectifier for one eye of ``eye_size`` ``(width, height)``, computed once."""
        mode = mode_for_eye_size(*eye_size)
        if mode is None:
            raise InputError(
                f"no ZED mode has a {eye_size[0]}x{eye_size[1]} eye image", source=str(self.path)
            )
        rectifier = self._rectifiers.get(mode.calib_key)
        if rectifier is None:
            rectifier = Rectifier.from_rig(self.rig(mode))
            self._rectifiers[mode.calib_key] = rectifier
        return rectifier
