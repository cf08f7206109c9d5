"""Visual map files: save and load a :class:`VisualMap` (format ``robotstack-visual-map``, v3).

A map file is a zip of ``.npy`` arrays (``numpy.savez_compressed``), read with
``allow_pickle=False``: nothing in it is ever executed. Every array has a fixed name, dtype and
shape (see ``docs/visual-map.md``, :data:`ARRAYS` and :data:`STORED_DTYPES`); the loader checks
all of them, the index ranges that tie them together (keyframe offsets, keypoint→point indices,
covisibility) and the finiteness of poses and positions, and names the file and the field of
any problem. A truncated or corrupted file, a file of another format or of an unknown version
is refused with a clear error.

Version 2 added the build's event log (``ev_*`` arrays, :class:`BuildEvent`). Version 3 stores
no descriptor for a keypoint that observes a map point (on load it takes its point's
representative descriptor: ``kp_desc`` holds the descriptors of the keypoints without a point
only), and point positions and normals in narrower dtypes (:data:`STORED_DTYPES`; float32
positions are exact to 0.1 mm within 1 km): the observations' descriptors were half of a map
file. Version 1 files (no log) and version 2 files still load. Files are written as version 3.

Compact saving (the default) drops keyframe keypoints that observe no map point: localization
never uses them, and the file stays small (the papers' argument for sparse maps).
"""

from __future__ import annotations

import io
import math
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robotstack.errors import ConfigError, InputError, RobotstackError
from robotstack.localizer_contract import LocalizerSpec
from robotstack.localizers.visual.model import EVENT_KINDS, BuildEvent, VisualMap
from robotstack.stereo import StereoCalibration

FORMAT_NAME = "robotstack-visual-map"
FORMAT_VERSION = 3
#: Versions :func:`load_map` reads (1: without the build's event log; 1 and 2: every keypoint's
#: descriptor stored, every array in its :data:`ARRAYS` dtype).
READABLE_VERSIONS = (1, 2, 3)
#: A map file is a zip archive (NumPy ``.npz``); a bare ``.npy`` array starts with NPY_MAGIC.
ZIP_MAGICS = (b"PK\x03\x04", b"PK\x05\x06")
NPY_MAGIC = b"\x93NUMPY"
_EXPECTED = (
    f"expected a NumPy .npz archive of format {FORMAT_NAME!r}, "
    f"version {', '.join(map(str, READABLE_VERSIONS[:-1]))} or {READABLE_VERSIONS[-1]}, "
    "as `robotstack map build` writes"
)

#: Array name → (dtype, shape); shape letters: K keyframes, M keypoints, P points, E edges.
ARRAYS: dict[str, tuple[type[np.generic], tuple[int | str, ...]]] = {
    "kf_stamps_ns": (np.int64, ("K",)),
    "kf_T_map_cam": (np.float64, ("K", 4, 4)),
    "kf_offsets": (np.int64, ("K+1",)),
    "kp_px": (np.float32, ("M", 2)),
    "kp_octave": (np.int8, ("M",)),
    "kp_depth_m": (np.float32, ("M",)),
    "kp_desc": (np.uint8, ("M", 32)),
    "kp_point": (np.int32, ("M",)),
    "pt_xyz": (np.float64, ("P", 3)),
    "pt_desc": (np.uint8, ("P", 32)),
    "pt_normal": (np.float32, ("P", 3)),
    "pt_min_dist_m": (np.float32, ("P",)),
    "pt_max_dist_m": (np.float32, ("P",)),
    "pt_n_obs": (np.int32, ("P",)),
    "covisibility": (np.int32, ("E", 3)),
    "reference_line": (np.float64, ("K", 3)),
    "T_base_cam": (np.float64, (4, 4)),
    "T_align": (np.float64, (4, 4)),
}
#: Version 3 stores these arrays in a narrower dtype (widened to the :data:`ARRAYS` one on load).
STORED_DTYPES: dict[str, type[np.generic]] = {
    "pt_xyz": np.float32,
    "pt_normal": np.float16,
}
#: Event log arrays (version 2), one row per :class:`BuildEvent`: name → (dtype kind, dtype).
EVENT_ARRAYS: dict[str, tuple[str, type[np.generic]]] = {
    "ev_kind": ("kind", np.str_),
    "ev_sequence": ("sequence", np.int64),
    "ev_stamp_ns": ("stamp_ns", np.int64),
    "ev_submap": ("submap", np.int32),
    "ev_other": ("other", np.int32),
    "ev_detail": ("detail", np.str_),
}
#: Builds the error for a message and the field it concerns.
_Fail = Callable[[str, str], InputError]
#: Calibration vector layout (float64).
CALIBRATION_FIELDS = ("width", "height", "fx", "fy", "cx", "cy", "baseline_m")


def compact(visual_map: VisualMap) -> VisualMap:
    """A copy without the keyframe keypoints that observe no map point."""
    keep = visual_map.kp_point >= 0
    kept_before = np.r_[0, np.cumsum(keep)].astype(np.int64)
    offsets = kept_before[visual_map.kf_offsets]
    return VisualMap(
        kf_stamps_ns=visual_map.kf_stamps_ns,
        kf_T_map_cam=visual_map.kf_T_map_cam,
        kf_offsets=offsets,
        kp_px=visual_map.kp_px[keep],
        kp_octave=visual_map.kp_octave[keep],
        kp_depth_m=visual_map.kp_depth_m[keep],
        kp_desc=visual_map.kp_desc[keep],
        kp_point=visual_map.kp_point[keep],
        pt_xyz=visual_map.pt_xyz,
        pt_desc=visual_map.pt_desc,
        pt_normal=visual_map.pt_normal,
        pt_min_dist_m=visual_map.pt_min_dist_m,
        pt_max_dist_m=visual_map.pt_max_dist_m,
        pt_n_obs=visual_map.pt_n_obs,
        covisibility=visual_map.covisibility,
        reference_line=visual_map.reference_line,
        calibration=visual_map.calibration,
        T_base_cam=visual_map.T_base_cam,
        scale_factor=visual_map.scale_factor,
        condition=visual_map.condition,
        T_align=visual_map.T_align,
        aligned_to=visual_map.aligned_to,
        build_events=visual_map.build_events,
    )


def _event_arrays(events: tuple[BuildEvent, ...]) -> dict[str, NDArray[Any]]:
    return {
        name: np.array([getattr(e, attr) for e in events], dtype=dtype)
        for name, (attr, dtype) in EVENT_ARRAYS.items()
    }


def _calibration_vector(calibration: StereoCalibration) -> NDArray[np.float64]:
    return np.array([float(getattr(calibration, f)) for f in CALIBRATION_FIELDS], np.float64)


def save_map(visual_map: VisualMap, path: str | Path, *, compact_keypoints: bool = True) -> None:
    """Write a map file (atomically: a temporary file renamed into place).

    The map is checked first (same checks as :func:`load_map`), so a bad map is never written.
    ``compact_keypoints`` drops keypoints without a map point (see :func:`compact`).
    """
    path = Path(path)
    validate_map(visual_map, source=f"map to save as {path}")
    if compact_keypoints:
        visual_map = compact(visual_map)
    arrays: dict[str, NDArray[Any]] = {
        name: np.ascontiguousarray(getattr(visual_map, name), dtype=STORED_DTYPES.get(name, dtype))
        for name, (dtype, _) in ARRAYS.items()
    }
    arrays["kp_desc"] = np.ascontiguousarray(visual_map.kp_desc[visual_map.kp_point < 0])
    arrays["format"] = np.array(FORMAT_NAME)
    arrays["version"] = np.array(FORMAT_VERSION, dtype=np.int32)
    arrays["calibration"] = _calibration_vector(visual_map.calibration)
    arrays["scale_factor"] = np.array(visual_map.scale_factor, dtype=np.float64)
    arrays["condition"] = np.array(visual_map.condition)
    arrays["aligned_to"] = np.array(visual_map.aligned_to)
    arrays.update(_event_arrays(visual_map.build_events))
    tmp = path.with_name(path.name + ".tmp")
    try:
        with tmp.open("wb") as handle:
            np.savez_compressed(handle, allow_pickle=False, **arrays)
        tmp.replace(path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(f"cannot write map: {exc.strerror}", source=str(path)) from exc


class _Reader:
    """Reads named arrays from an open npz, naming file and field in every error."""

    def __init__(self, npz: Any, source: str) -> None:
        self.npz = npz
        self.source = source

    def error(self, message: str, field: str | None = None) -> InputError:
        return InputError(message, source=self.source, field=field)

    def get(self, name: str) -> NDArray[Any]:
        if name not in self.npz.files:
            raise self.error("missing from the map file", name)
        try:
            value: NDArray[Any] = self.npz[name]
        except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as exc:
            raise self.error(f"corrupted data ({exc})", name) from exc
        except ValueError as exc:
            if "allow_pickle" in str(exc):  # object arrays (pickles) are refused, never loaded
                raise self.error(
                    "holds Python objects, which a robotstack map never does", name
                ) from exc
            detail = str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__
            raise self.error(f"not a valid NumPy array ({detail})", name) from exc
        if not isinstance(value, np.ndarray):  # a member without the .npy header comes as bytes
            raise self.error("not a NumPy array", name)
        return value

    def text(self, name: str) -> str:
        value = self.get(name)
        if value.shape != () or value.dtype.kind != "U":
            raise self.error(f"expected a text scalar, got {value.dtype} {value.shape}", name)
        return str(value[()])

    def scalar(self, name: str, kind: str) -> float:
        value = self.get(name)
        if value.shape != () or value.dtype.kind not in kind:
            raise self.error(f"expected a numeric scalar, got {value.dtype} {value.shape}", name)
        return float(value[()])

    def events(self) -> tuple[BuildEvent, ...]:
        columns: dict[str, list[Any]] = {}
        for name, (attr, dtype) in EVENT_ARRAYS.items():
            value = self.get(name)
            kind = np.dtype(dtype).kind
            if (
                value.ndim != 1
                or value.dtype.kind != kind
                or (kind != "U" and value.dtype != np.dtype(dtype))
            ):
                expected = "text" if kind == "U" else str(np.dtype(dtype))
                raise self.error(
                    f"expected a 1-D {expected} array, got {value.dtype} {value.shape}", name
                )
            columns[attr] = value.tolist()
        lengths = {len(c) for c in columns.values()}
        if len(lengths) != 1:
            raise self.error("event arrays differ in length", "ev_kind")
        return tuple(
            BuildEvent(**dict(zip(columns, row, strict=True)))
            for row in zip(*columns.values(), strict=True)
        )


def spec_map_path(spec: LocalizerSpec) -> Path:
    """The ``map`` option of a ``[[localizer]]`` entry, resolved; a :class:`ConfigError` naming
    the entry's key and the path, and the command that makes maps, when there is no such file."""
    path = spec.path_option("map")
    if not path.exists():
        raise ConfigError(
            f"no map file {path} (maps are made by `robotstack map build`; the simulated "
            "world's, which configs/sim.toml reads, by `robotstack sim maps`)",
            source=spec.source,
            field="map",
        )
    return path


def load_map(path: str | Path) -> VisualMap:
    """Read and check a map file; raise :class:`InputError` naming the file and field."""
    path = Path(path)
    source = str(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read map: {exc.strerror}", source=source) from exc
    if data.startswith(NPY_MAGIC):
        raise InputError(f"not a robotstack map: a bare NumPy array ({_EXPECTED})", source=source)
    if not data.startswith(ZIP_MAGICS):
        raise InputError(f"not a robotstack map ({_EXPECTED})", source=source)
    try:
        npz = np.load(io.BytesIO(data), allow_pickle=False)
    except (zipfile.BadZipFile, ValueError, EOFError, OSError) as exc:
        raise InputError(
            f"not a readable map file (truncated or corrupted archive: {exc})", source=source
        ) from exc
    with npz:
        reader = _Reader(npz, source)
        fmt = reader.text("format")
        if fmt != FORMAT_NAME:
            raise reader.error(f"not a visual map file (format {fmt!r})", "format")
        version = reader.scalar("version", "iu")
        if version not in READABLE_VERSIONS:
            raise reader.error(
                f"unsupported map format version {version:g} (this robotstack reads "
                f"versions {', '.join(map(str, READABLE_VERSIONS))})",
                "version",
            )
        arrays = {name: reader.get(name) for name in ARRAYS}
        if version >= 3:
            _widen_stored(arrays, reader.error)
        calib_vec = reader.get("calibration")
        if calib_vec.shape != (len(CALIBRATION_FIELDS),) or calib_vec.dtype != np.float64:
            raise reader.error(
                f"expected float64 ({len(CALIBRATION_FIELDS)},) "
                f"({', '.join(CALIBRATION_FIELDS)}), got {calib_vec.dtype} {calib_vec.shape}",
                "calibration",
            )
        values = dict(zip(CALIBRATION_FIELDS, calib_vec.tolist(), strict=True))
        bad = [k for k, v in values.items() if not math.isfinite(v)]
        bad += [k for k in ("width", "height") if k not in bad and not values[k].is_integer()]
        if bad:
            message = f"{bad[0]} must be a finite (whole) number, got {values[bad[0]]}"
            raise reader.error(message, "calibration")
        try:
            calibration = StereoCalibration(
                width=int(values["width"]),
                height=int(values["height"]),
                fx=values["fx"],
                fy=values["fy"],
                cx=values["cx"],
                cy=values["cy"],
                baseline_m=values["baseline_m"],
            )
        except RobotstackError as exc:
            raise reader.error(str(exc), "calibration") from exc
        scale_factor = reader.scalar("scale_factor", "f")
        condition = reader.text("condition")
        aligned_to = reader.text("aligned_to")
        events = reader.events() if version >= 2 else ()
    visual_map = VisualMap(
        **arrays,
        calibration=calibration,
        scale_factor=scale_factor,
        condition=condition,
        aligned_to=aligned_to,
        build_events=events,
    )
    validate_map(visual_map, source=source)
    return visual_map


def validate_map(visual_map: VisualMap, *, source: str) -> None:
    """Check dtypes, shapes, index ranges and finiteness of a map; raise :class:`InputError`."""

    def fail(message: str, field: str) -> InputError:
        return InputError(message, source=source, field=field)

    for name, (dtype, shape) in ARRAYS.items():
        _check_kind(name, getattr(visual_map, name), dtype, len(shape), fail)
    n_kf = len(visual_map.kf_stamps_ns)
    sizes = {
        "K": n_kf,
        "K+1": n_kf + 1,
        "M": len(visual_map.kp_px),
        "P": len(visual_map.pt_xyz),
        "E": len(visual_map.covisibility),
    }
    for name, (_, shape) in ARRAYS.items():
        value = getattr(visual_map, name)
        expected = tuple(sizes[d] if isinstance(d, str) else d for d in shape)
        if value.shape != expected:
            raise fail(f"expected shape {expected}, got {value.shape}", name)
    offsets = visual_map.kf_offsets
    if offsets[0] != 0 or offsets[-1] != sizes["M"] or np.any(np.diff(offsets) < 0):
        raise fail(f"keyframe offsets must rise from 0 to {sizes['M']}", "kf_offsets")
    if n_kf > 1 and np.any(np.diff(visual_map.kf_stamps_ns) <= 0):
        raise fail("keyframe stamps must strictly increase", "kf_stamps_ns")
    _check_point_indices(visual_map.kp_point, sizes["P"], fail)
    cov = visual_map.covisibility
    if len(cov) and (
        np.any(cov[:, :2] < 0) or np.any(cov[:, :2] >= n_kf) or np.any(cov[:, 0] >= cov[:, 1])
    ):
        raise fail(f"edges need 0 <= kf_i < kf_j < {n_kf}", "covisibility")
    for name in ("kf_T_map_cam", "pt_xyz", "reference_line", "T_base_cam", "T_align", "kp_px"):
        if not np.all(np.isfinite(getattr(visual_map, name))):
            raise fail("contains non-finite values", name)
    bottom = visual_map.kf_T_map_cam[:, 3, :]
    if not np.allclose(bottom, [0.0, 0.0, 0.0, 1.0]):
        raise fail("poses must be rigid 4x4 transforms (last row 0 0 0 1)", "kf_T_map_cam")
    rot = visual_map.kf_T_map_cam[:, :3, :3]
    if n_kf and not np.allclose(rot @ rot.transpose(0, 2, 1), np.eye(3), atol=1e-5):
        raise fail("rotations are not orthonormal", "kf_T_map_cam")
    if not (1.0 < visual_map.scale_factor <= 2.0):
        raise fail(f"must lie in (1, 2], got {visual_map.scale_factor}", "scale_factor")
    for i, event in enumerate(visual_map.build_events):
        if event.kind not in EVENT_KINDS:
            raise fail(f"event {i}: unknown kind {event.kind!r}", "ev_kind")
        if event.submap < 0 or event.other < -1:
            raise fail(f"event {i}: submap ids must be >= 0 (other: >= -1)", "ev_submap")


def _check_kind(
    name: str, value: object, dtype: type[np.generic], n_dims: int, fail: _Fail
) -> None:
    """``value`` must be an array of ``dtype`` with ``n_dims`` dimensions."""
    if not isinstance(value, np.ndarray) or value.dtype != np.dtype(dtype):
        got = value.dtype if isinstance(value, np.ndarray) else type(value).__name__
        raise fail(f"expected dtype {np.dtype(dtype)}, got {got}", name)
    if value.ndim != n_dims:
        raise fail(f"expected {n_dims} dimension(s), got shape {value.shape}", name)


def _check_point_indices(kp_point: NDArray[np.int32], n_points: int, fail: _Fail) -> None:
    if np.any((kp_point < -1) | (kp_point >= n_points)):
        raise fail(f"point indices must lie in [-1, {n_points})", "kp_point")


def _widen_stored(arrays: dict[str, NDArray[Any]], fail: _Fail) -> None:
    """A version 3 file's arrays (in place) as :class:`VisualMap` holds them: the
    :data:`STORED_DTYPES` ones widened, and every keypoint's descriptor (``kp_desc`` in the file:
    those of the keypoints without a point; a keypoint with a point takes the point's)."""
    for name, stored in STORED_DTYPES.items():
        dtype, shape = ARRAYS[name]
        _check_kind(name, arrays[name], stored, len(shape), fail)
        arrays[name] = arrays[name].astype(dtype)
    for name in ("kp_point", "pt_desc", "kp_desc"):
        dtype, shape = ARRAYS[name]
        _check_kind(name, arrays[name], dtype, len(shape), fail)
    kp_point, pt_desc, own = arrays["kp_point"], arrays["pt_desc"], arrays["kp_desc"]
    if pt_desc.shape[1] != 32:
        raise fail(f"expected shape (P, 32), got {pt_desc.shape}", "pt_desc")
    _check_point_indices(kp_point, len(pt_desc), fail)
    alone = kp_point < 0
    n_alone = int(np.count_nonzero(alone))
    if own.shape != (n_alone, 32):
        raise fail(
            f"expected shape ({n_alone}, 32) (the descriptors of the {n_alone} keypoints "
            f"without a map point), got {own.shape}",
            "kp_desc",
        )
    desc = np.empty((len(kp_point), 32), np.uint8)
    desc[alone] = own
    desc[~alone] = pt_desc[kp_point[~alone]]
    arrays["kp_desc"] = desc


def map_summary(visual_map: VisualMap) -> dict[str, object]:
    """Counts and extents of a map, for ``map info`` and logs."""
    line = visual_map.reference_line
    length = float(np.sum(np.linalg.norm(np.diff(line, axis=0), axis=1))) if len(line) > 1 else 0.0
    observed = int(np.sum(visual_map.kp_point >= 0))
    return {
        "condition": visual_map.condition,
        "aligned_to": visual_map.aligned_to,
        "keyframes": visual_map.n_keyframes,
        "map_points": visual_map.n_points,
        "keypoints": len(visual_map.kp_px),
        "observations": observed,
        "covisibility_edges": len(visual_map.covisibility),
        "route_length_m": length,
        "image_size": f"{visual_map.calibration.width}x{visual_map.calibration.height}",
        "baseline_m": visual_map.calibration.baseline_m,
    }
