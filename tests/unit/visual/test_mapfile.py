"""Map files: round trip, compact saving, versions 1-3, and clear errors for every kind of bad
file."""

from __future__ import annotations

import io
import pickle
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from posed_scene import corridor_map

from robotstack.errors import InputError
from robotstack.localizers.visual.mapfile import (
    FORMAT_VERSION,
    compact,
    load_map,
    map_summary,
    save_map,
)
from robotstack.localizers.visual.model import BuildEvent, VisualMap


@pytest.fixture(scope="module")
def visual_map() -> VisualMap:
    return corridor_map(seed=3, end_m=12.0)[0]


def rewrite(path: Path, **changes: np.ndarray) -> None:
    """Replace (or with ``None`` drop) arrays of a map file, keeping the others."""
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    for key, value in changes.items():
        if value is None:
            arrays.pop(key)
        else:
            arrays[key] = value
    with path.open("wb") as handle:  # a path not ending in .npz would get the suffix added
        np.savez_compressed(handle, **arrays)


def assert_same_map(a: VisualMap, b: VisualMap) -> None:
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), name
        else:
            assert x == y, name


def test_round_trip_keeps_every_field(visual_map: VisualMap, tmp_path: Path) -> None:
    """Exact but for what version 3 stores smaller: positions as float32, normals as float16,
    and an observing keypoint's descriptor, which becomes its point's."""
    path = tmp_path / "m.map"
    save_map(visual_map, path, compact_keypoints=False)
    back = load_map(path)
    observed = visual_map.kp_point >= 0
    assert 0 < observed.sum() < len(observed)
    kp_desc = visual_map.kp_desc.copy()
    kp_desc[observed] = visual_map.pt_desc[visual_map.kp_point[observed]]
    np.testing.assert_array_equal(back.kp_desc, kp_desc)
    np.testing.assert_allclose(back.pt_xyz, visual_map.pt_xyz, rtol=1e-7)
    np.testing.assert_allclose(back.pt_normal, visual_map.pt_normal, atol=1e-3)
    narrowed = replace(back, kp_desc=visual_map.kp_desc, pt_xyz=visual_map.pt_xyz)
    assert_same_map(visual_map, replace(narrowed, pt_normal=visual_map.pt_normal))
    assert not list(tmp_path.glob("*.tmp"))
    save_map(back, path, compact_keypoints=False)  # a loaded map saves to itself
    assert_same_map(back, load_map(path))


def test_version_3_stores_no_descriptor_of_an_observation(
    visual_map: VisualMap, tmp_path: Path
) -> None:
    path = tmp_path / "d.map"
    save_map(visual_map, path, compact_keypoints=False)
    with np.load(path, allow_pickle=False) as npz:
        assert npz["kp_desc"].shape == (int(np.sum(visual_map.kp_point < 0)), 32)
        assert npz["pt_xyz"].dtype == np.float32 and npz["pt_normal"].dtype == np.float16
    save_map(visual_map, path)
    with np.load(path, allow_pickle=False) as npz:
        assert npz["kp_desc"].shape == (0, 32)  # compact: every keypoint kept observes a point


def test_compact_drops_only_unobserved_keypoints(visual_map: VisualMap, tmp_path: Path) -> None:
    small = compact(visual_map)
    assert np.all(small.kp_point >= 0)
    assert len(small.kp_px) == int(np.sum(visual_map.kp_point >= 0))
    for k in range(visual_map.n_keyframes):
        full = visual_map.kp_point[visual_map.keyframe_slice(k)]
        assert np.array_equal(small.kp_point[small.keyframe_slice(k)], full[full >= 0])
    path = tmp_path / "c.map"
    save_map(visual_map, path)
    assert len(load_map(path).kp_px) == len(small.kp_px)


def test_summary(visual_map: VisualMap) -> None:
    summary = map_summary(visual_map)
    assert summary["keyframes"] == 13
    assert summary["route_length_m"] == pytest.approx(12.0)
    assert summary["condition"] == "c1"


def test_truncated_file(visual_map: VisualMap, tmp_path: Path) -> None:
    path = tmp_path / "t.map"
    save_map(visual_map, path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"t\.map: .*truncated"):
        load_map(path)


def test_corrupted_array(visual_map: VisualMap, tmp_path: Path) -> None:
    path = tmp_path / "x.map"
    save_map(visual_map, path)
    buffer = io.BytesIO()
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as dst:
        for item in src.infolist():
            dst.writestr(item.filename, src.read(item.filename))
    data = bytearray(buffer.getvalue())
    offset = data.index(b"pt_xyz.npy") + 200  # inside the stored array's bytes
    data[offset : offset + 8] = b"\xff" * 8
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"x\.map: pt_xyz: corrupted"):
        load_map(path)


def test_not_a_map_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="cannot read map"):
        load_map(tmp_path / "absent.map")
    expected = "expected a NumPy .npz archive of format 'robotstack-visual-map', version 1, 2 or 3"
    (tmp_path / "text.map").write_text("hello")
    (tmp_path / "dump.map").write_bytes(pickle.dumps({"a": 1}))
    (tmp_path / "empty.map").write_bytes(b"")
    for name in ("text.map", "dump.map", "empty.map"):
        with pytest.raises(InputError) as info:
            load_map(tmp_path / name)
        assert str(info.value).startswith(f"{tmp_path / name}: not a robotstack map ({expected}")
        assert "pickle" not in str(info.value).lower()  # never numpy's advice to unpickle
    np.save(tmp_path / "bare.npy", np.zeros(3))
    with pytest.raises(InputError, match=r"not a robotstack map: a bare NumPy array \(expected"):
        load_map(tmp_path / "bare.npy")
    with zipfile.ZipFile(tmp_path / "zip.map", "w") as archive:
        archive.writestr("format.npy", b"hello")
    with pytest.raises(InputError, match=r"zip\.map: format: not a NumPy array"):
        load_map(tmp_path / "zip.map")
    (tmp_path / "cut.map").write_bytes(b"PK\x03\x04" + b"\x00" * 40)
    with pytest.raises(InputError, match=r"cut\.map: not a readable map file \(truncated"):
        load_map(tmp_path / "cut.map")
    np.savez(tmp_path / "other.npz", format=np.array("something-else"))
    with pytest.raises(InputError, match=r"other\.npz: format: not a visual map"):
        load_map(tmp_path / "other.npz")


def test_wrong_version(visual_map: VisualMap, tmp_path: Path) -> None:
    path = tmp_path / "v.map"
    save_map(visual_map, path)
    rewrite(path, version=np.array(FORMAT_VERSION + 1, dtype=np.int32))
    with pytest.raises(
        InputError, match=rf"v\.map: version: unsupported map format version {FORMAT_VERSION + 1}"
    ):
        load_map(path)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("pt_xyz", None, "missing from the map file"),
        ("pt_xyz", np.zeros((5, 3), np.float64), "expected dtype float32"),
        ("pt_normal", np.zeros((5, 3), np.float32), "expected dtype float16"),
        ("kp_desc", np.zeros((3, 32), np.uint8), r"expected shape \(0, 32\) \(the descriptors"),
        ("kp_desc", np.zeros((3, 16), np.uint8), r"expected shape \(0, 32\)"),
        ("kp_point", np.full(10, 10**6, np.int32), r"point indices must lie in \[-1, "),
        ("pt_desc", np.zeros((5, 8), np.uint8), r"expected shape \(P, 32\)"),
        ("calibration", np.zeros(3), "expected float64"),
        ("calibration", np.array([np.nan, 376, 1, 1, 1, 1, 0.1]), "width must be a finite"),
        ("calibration", np.array([672.5, 376, 1, 1, 1, 1, 0.1]), r"width must be .* \(whole\)"),
        ("pt_xyz", np.array(1.0, np.float32), r"expected 2 dimension\(s\), got shape \(\)"),
        ("condition", np.array([1, 2]), "expected a text scalar"),
    ],
)
def test_bad_fields_are_named(
    visual_map: VisualMap, tmp_path: Path, field: str, value: np.ndarray | None, message: str
) -> None:
    path = tmp_path / "f.map"
    save_map(visual_map, path)
    rewrite(path, **{field: value})
    with pytest.raises(InputError, match=f"f\\.map: {field}: {message}"):
        load_map(path)


def test_object_arrays_are_refused(visual_map: VisualMap, tmp_path: Path) -> None:
    path = tmp_path / "p.map"
    save_map(visual_map, path)
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["condition"] = np.array([{"evil": 1}], dtype=object)
    with path.open("wb") as handle:
        np.savez(handle, allow_pickle=True, **arrays)
    with pytest.raises(InputError, match=r"p\.map: condition: holds Python objects") as info:
        load_map(path)
    assert "allow_pickle" not in str(info.value)


def test_inconsistent_indices(visual_map: VisualMap, tmp_path: Path) -> None:
    bad_points = visual_map.kp_point.copy()
    bad_points[0] = visual_map.n_points
    with pytest.raises(InputError, match="kp_point: point indices"):
        save_map(replace(visual_map, kp_point=bad_points), tmp_path / "a.map")
    bad_offsets = visual_map.kf_offsets.copy()
    bad_offsets[-1] -= 1
    with pytest.raises(InputError, match="kf_offsets"):
        save_map(replace(visual_map, kf_offsets=bad_offsets), tmp_path / "b.map")
    bad_pose = visual_map.kf_T_map_cam.copy()
    bad_pose[0, :3, :3] *= 2.0
    with pytest.raises(InputError, match="kf_T_map_cam: rotations"):
        save_map(replace(visual_map, kf_T_map_cam=bad_pose), tmp_path / "c.map")
    nan_xyz = visual_map.pt_xyz.copy()
    nan_xyz[3, 1] = np.nan
    with pytest.raises(InputError, match="pt_xyz: contains non-finite"):
        save_map(replace(visual_map, pt_xyz=nan_xyz), tmp_path / "d.map")
    bad_cov = visual_map.covisibility.copy()
    bad_cov[0, 1] = visual_map.n_keyframes
    with pytest.raises(InputError, match="covisibility"):
        save_map(replace(visual_map, covisibility=bad_cov), tmp_path / "e.map")
    assert not list(tmp_path.iterdir())  # nothing written for a bad map


EVENTS = (
    BuildEvent("lost", 12, 1_200_000_000, 0, -1, "vision could not place it"),
    BuildEvent("merge", -1, -1, 1, 0, "2 placements, RMS 0.01 m"),
)


def test_build_events_round_trip(visual_map: VisualMap, tmp_path: Path) -> None:
    path = tmp_path / "e.map"
    save_map(replace(visual_map, build_events=EVENTS), path)
    assert load_map(path).build_events == EVENTS
    with np.load(path, allow_pickle=False) as npz:
        assert int(npz["version"]) == FORMAT_VERSION == 3


def as_version_2(visual_map: VisualMap, path: Path) -> VisualMap:
    """Rewrite a saved (compact) map file as version 2 wrote it: every keypoint's descriptor,
    float64 positions, float32 normals; the compact map it holds."""
    small = compact(visual_map)
    rewrite(
        path,
        version=np.array(2, dtype=np.int32),
        kp_desc=small.kp_desc,
        pt_xyz=small.pt_xyz,
        pt_normal=small.pt_normal,
    )
    return small


def test_version_2_file_still_loads(visual_map: VisualMap, tmp_path: Path) -> None:
    path = tmp_path / "v2.map"
    save_map(replace(visual_map, build_events=EVENTS), path)
    small = as_version_2(replace(visual_map, build_events=EVENTS), path)
    assert_same_map(load_map(path), small)  # exact: observation descriptors included


def test_version_1_file_still_loads(visual_map: VisualMap, tmp_path: Path) -> None:
    path = tmp_path / "v1.map"
    save_map(replace(visual_map, build_events=EVENTS), path)
    small = as_version_2(visual_map, path)
    drop = {name: None for name in ("ev_kind", "ev_sequence", "ev_stamp_ns", "ev_submap")}
    rewrite(path, version=np.array(1, dtype=np.int32), ev_other=None, ev_detail=None, **drop)
    back = load_map(path)
    assert back.build_events == ()
    assert_same_map(back, small)


def test_version_2_file_is_checked_with_its_own_dtypes(
    visual_map: VisualMap, tmp_path: Path
) -> None:
    path = tmp_path / "v2.map"
    save_map(visual_map, path)
    as_version_2(visual_map, path)
    rewrite(path, pt_xyz=compact(visual_map).pt_xyz.astype(np.float32))
    with pytest.raises(InputError, match=r"v2\.map: pt_xyz: expected dtype float64"):
        load_map(path)


def test_bad_event_log_names_the_field(visual_map: VisualMap, tmp_path: Path) -> None:
    path = tmp_path / "bad.map"
    save_map(replace(visual_map, build_events=EVENTS), path)
    rewrite(path, ev_submap=np.array([0], dtype=np.int32))
    with pytest.raises(InputError, match=r"bad\.map: ev_kind: event arrays differ in length"):
        load_map(path)
    rewrite(path, ev_submap=np.array([0.0, 1.0]))
    with pytest.raises(InputError, match=r"bad\.map: ev_submap: expected a 1-D int32 array"):
        load_map(path)
    rewrite(path, ev_submap=np.array([0, 1], dtype=np.int32), ev_kind=np.array(["lost", "jump"]))
    with pytest.raises(InputError, match=r"bad\.map: ev_kind: event 1: unknown kind 'jump'"):
        load_map(path)
    rewrite(path, ev_kind=None)
    with pytest.raises(InputError, match=r"bad\.map: ev_kind: missing from the map file"):
        load_map(path)
