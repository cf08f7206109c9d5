"""Map alignment: recovers a known transform, reports near-identity for maps already in one
frame, and refuses what it cannot support (no overlap, inconsistent map, a straight line)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from visual_synthetic import arc_trajectory, make_scene, sequence

from robotstack.cli.map import map_group
from robotstack.errors import ConfigError
from robotstack.localizers.visual.align import (
    AlignmentConfig,
    AlignmentError,
    align_map,
    apply_alignment,
    keyframe_base_poses,
)
from robotstack.localizers.visual.geometry3d import (
    invert_pose,
    params_to_pose,
    rotation_angle,
    yaw_pose,
)
from robotstack.localizers.visual.localizer import LocalizerConfig
from robotstack.localizers.visual.mapfile import load_map, save_map
from robotstack.localizers.visual.posed_map import map_from_posed_frames

#: map B's frame in map A's (reference ← B): a turn, a shift and a little tilt.
T_KNOWN = params_to_pose(np.array([0.01, -0.02, 0.4, 1.5, -0.8, 0.05]))


def _map(seed: int, poses_world: list[np.ndarray], T_frame_world: np.ndarray, condition: str):
    rng = np.random.default_rng(seed)
    scene = make_scene(np.random.default_rng(21))  # one world for every map
    frames, mount = sequence(scene, poses_world, rng)
    T_map_cam = [T_frame_world @ T @ mount for T in poses_world]
    return map_from_posed_frames(frames, T_map_cam, T_base_cam=mount, condition=condition)


@pytest.fixture(scope="module")
def curve() -> list[np.ndarray]:
    start = yaw_pose(0.0, -3.5, 0.0)  # from near one wall of the hall, curving across it
    return [start @ T for T in arc_trajectory(32, 0.25, 0.2)]  # 8 m, turning 1.6 rad


@pytest.fixture(scope="module")
def reference(curve):
    return _map(1, curve, np.eye(4), "A")


def test_recovers_a_known_transform(reference, curve) -> None:
    # map B: other noise, driven 5 cm to the left, built in its own frame
    shifted = [T @ yaw_pose(0.0, 0.05, 0.0) for T in curve[1::2]]
    other = _map(2, shifted, invert_pose(T_KNOWN), "B")
    result = align_map(other, reference, source="B.map")
    delta = result.T_align @ invert_pose(T_KNOWN)
    assert np.linalg.norm(delta[:3, 3]) < 0.05
    # roll/pitch come from positions spread only ~0.45 m off a line: about 0.5 degrees
    assert rotation_angle(delta[:3, :3]) < np.radians(1.0)
    assert result.n_relocalized >= 0.8 * other.n_keyframes
    assert result.inlier_ratio > 0.8
    assert result.rms_m < 0.05
    assert result.max_m < 0.1
    assert result.model == "se3"
    # applying it moves B's keyframes onto the world path
    aligned = apply_alignment(other, result.T_align, "A")
    truth = np.array([T[:3, 3] for T in shifted])
    assert np.max(np.linalg.norm(aligned.reference_line - truth, axis=1)) < 0.05
    np.testing.assert_allclose(
        keyframe_base_poses(aligned)[:, :3, 3], aligned.reference_line, atol=1e-9
    )
    assert aligned.aligned_to == "A"
    np.testing.assert_allclose(aligned.T_align, result.T_align)
    # points moved with the keyframes: B's points land on A's scene (same world)
    moved_normals = np.linalg.norm(aligned.pt_normal, axis=1)
    np.testing.assert_allclose(moved_normals, 1.0, atol=1e-5)
    R, t = result.T_align[:3, :3], result.T_align[:3, 3]
    np.testing.assert_allclose(aligned.pt_xyz, other.pt_xyz @ R.T + t, atol=1e-9)
    # against the truth, within what the alignment bounds above allow: 0.05 m of translation
    # plus 1 degree of rotation acting at each point's distance from the origin
    truth_xyz = other.pt_xyz @ T_KNOWN[:3, :3].T + T_KNOWN[:3, 3]
    allowed = 0.05 + np.radians(1.0) * np.linalg.norm(other.pt_xyz, axis=1)
    assert np.all(np.linalg.norm(aligned.pt_xyz - truth_xyz, axis=1) <= allowed)


def test_maps_in_one_frame_align_to_near_identity(reference, curve) -> None:
    other = _map(3, curve[::3], np.eye(4), "B")
    result = align_map(other, reference)
    assert result.translation_m < 0.03
    assert result.rotation_rad < np.radians(0.3)


def test_planar_model_keeps_yaw_only(reference, curve) -> None:
    T_planar = yaw_pose(-0.7, 2.0, -0.6, 0.1)
    other = _map(4, curve[1::2], invert_pose(T_planar), "B")
    result = align_map(other, reference, config=AlignmentConfig(model="planar"))
    np.testing.assert_allclose(result.T_align[2, :3], [0.0, 0.0, 1.0], atol=1e-12)
    delta = result.T_align @ invert_pose(T_planar)
    assert np.linalg.norm(delta[:3, 3]) < 0.05
    assert rotation_angle(delta[:3, :3]) < np.radians(0.5)


def test_refuses_maps_that_do_not_overlap(reference) -> None:
    far_away = [yaw_pose(0.0, 0.0, np.pi) @ T for T in arc_trajectory(8, 0.25, 0.0)]
    other = _map(5, [yaw_pose(-6.0, 0.0, 0.0) @ T for T in far_away], np.eye(4), "B")
    with pytest.raises(AlignmentError, match=r"B\.map: only \d+ of 8 keyframes relocalized"):
        align_map(other, reference, source="B.map")


def test_refuses_an_inconsistent_map(reference, curve) -> None:
    """A map whose keyframes disagree (thirds of it shifted by a metre, as a badly drifted map
    would be): no transform fits a majority."""
    poses = curve[::2]
    rng = np.random.default_rng(6)
    scene = make_scene(np.random.default_rng(21))
    frames, mount = sequence(scene, poses, rng)
    offsets = [yaw_pose(0.0, 1.0 * ((i * 3) // len(poses) - 1), 0.0) for i in range(len(poses))]
    T_map_cam = [o @ T @ mount for o, T in zip(offsets, poses, strict=True)]
    other = map_from_posed_frames(frames, T_map_cam, T_base_cam=mount, condition="B")
    with pytest.raises(AlignmentError, match="agree on one transform"):
        align_map(other, reference)


def test_straight_route_is_degenerate_for_se3_but_fine_planar() -> None:
    line = arc_trajectory(16, 0.3, 0.0)
    reference = _map(7, line, np.eye(4), "A")
    T = yaw_pose(0.5, -0.3, 0.2)
    other = _map(8, line[1::2], invert_pose(T), "B")
    with pytest.raises(AlignmentError, match=r"degenerate geometry.*line"):
        align_map(other, reference)
    result = align_map(other, reference, config=AlignmentConfig(model="planar"))
    delta = result.T_align @ invert_pose(T)
    assert np.linalg.norm(delta[:3, 3]) < 0.05


def test_a_guess_lets_keyframes_be_tracked_where_place_recognition_fails(reference, curve) -> None:
    """Place recognition made impossible (it would need 10000 inliers): without a guess nothing
    relocalizes; with the right guess (maps from one start pose) the keyframes are tracked from
    it and the fit is checked as usual; a guess 2 m off finds nothing and is refused."""
    T = yaw_pose(0.1, -0.05, 0.02)  # the map's frame is a little off
    other = _map(9, curve[1::2], invert_pose(T), "B")
    blind = LocalizerConfig(reloc_min_inliers=10000)
    planar = AlignmentConfig(model="planar")
    with pytest.raises(AlignmentError, match="only 0 of"):
        align_map(other, reference, config=planar, localizer_config=blind)
    result = align_map(other, reference, config=planar, localizer_config=blind, guess=np.eye(4))
    assert result.n_seeded == result.n_relocalized >= 0.8 * other.n_keyframes
    delta = result.T_align @ invert_pose(T)
    assert np.linalg.norm(delta[:3, 3]) < 0.02
    assert rotation_angle(delta[:3, :3]) < np.radians(0.3)
    with pytest.raises(AlignmentError, match="relocalized"):
        align_map(
            other, reference, config=planar, localizer_config=blind, guess=yaw_pose(2.0, 0.0, 0.0)
        )
    plain = align_map(other, reference, config=planar, guess=np.eye(4))
    assert plain.n_seeded < plain.n_relocalized  # place recognition is tried first


def test_bad_config_is_refused() -> None:
    with pytest.raises(ConfigError, match="model"):
        AlignmentConfig(model="sim3")
    with pytest.raises(ConfigError, match="min_relocalized"):
        AlignmentConfig(min_relocalized=1)


def test_map_align_and_info_cli(reference, curve, tmp_path) -> None:
    save_map(reference, tmp_path / "a.map")
    save_map(_map(2, curve[1::2], invert_pose(T_KNOWN), "B"), tmp_path / "b.map")
    far = [yaw_pose(-6.0, 0.0, np.pi) @ T for T in arc_trajectory(8, 0.25, 0.0)]
    save_map(_map(5, far, np.eye(4), "C"), tmp_path / "c.map")
    runner = CliRunner()
    args = ["align", "--reference", str(tmp_path / "a.map"), str(tmp_path / "b.map")]
    result = runner.invoke(map_group, [*args, "--json"])
    assert result.exit_code == 0, result.output
    aligned = load_map(tmp_path / "b.aligned.map")
    assert aligned.aligned_to == "A"
    assert np.linalg.norm(aligned.T_align[:3, 3] - T_KNOWN[:3, 3]) < 0.05
    # a map that does not overlap is refused by name; the others are still written
    result = runner.invoke(
        map_group, [*args, str(tmp_path / "c.map"), "--out-dir", str(tmp_path / "out")]
    )
    assert result.exit_code != 0
    assert "c.map: only" in str(result.exception)
    assert (tmp_path / "out" / "b.map").is_file()
    assert not (tmp_path / "out" / "c.map").exists()
    result = runner.invoke(map_group, ["info", str(tmp_path / "out" / "b.map"), "--json"])
    assert result.exit_code == 0, result.output
    info = json.loads(result.output)
    assert info["aligned_to"] == "A"
    assert info["keyframes"] == aligned.n_keyframes
    assert info["mb_per_100_m"] > 0
    assert 1.0 < info["T_align_translation_m"] < 2.5


def test_map_align_same_start_tracks_from_the_start_pose(
    reference, curve, tmp_path, monkeypatch
) -> None:
    """`--same-start` passes the identity as the guess (the library's guess test shows what it
    does); the JSON says how many keyframes came from it; without the flag there is no guess."""
    import robotstack.cli.map as cli_map

    T = yaw_pose(0.1, -0.05, 0.02)
    save_map(reference, tmp_path / "a.map")
    save_map(_map(9, curve[1::2], invert_pose(T), "B"), tmp_path / "b.map")
    guesses: list[object] = []

    def blind_align(visual_map, ref, **kwargs):  # type: ignore[no-untyped-def]
        guesses.append(kwargs.get("guess"))
        blind = LocalizerConfig(reloc_min_inliers=10000)
        return align_map(visual_map, ref, localizer_config=blind, **kwargs)

    monkeypatch.setattr(cli_map, "align_map", blind_align)
    runner = CliRunner()
    args = ["align", "--model", "planar", "--reference", str(tmp_path / "a.map")]
    refused = runner.invoke(map_group, [*args, str(tmp_path / "b.map"), "--json"])
    assert refused.exit_code != 0 and guesses == [None]
    result = runner.invoke(map_group, [*args, "--same-start", str(tmp_path / "b.map"), "--json"])
    assert result.exit_code == 0, result.output
    assert np.array_equal(guesses[1], np.eye(4))
    row = json.loads(result.output)["maps"][0]
    assert row["from_start"] == row["relocalized"] > 0
    aligned = load_map(tmp_path / "b.aligned.map")
    assert np.linalg.norm((aligned.T_align @ invert_pose(T))[:3, 3]) < 0.02
