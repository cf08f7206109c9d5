"""Benchmark: robotstack's stereo mapper and ORB-SLAM3 side by side, on the same frames.

Sequences: the KITTI excerpt (all frames, every 2nd, every 3rd) and the simulator's
map-construction drives of conditions 1-4 (rendered as ``robotstack demo --mapper slam``
renders them: one frame every ``map_spacing_m`` along the demo route, the map's noise seed).
Every sequence is written to a temporary KITTI-layout folder (``image_l/``, ``image_r/``,
``calib.txt``, ``times.txt``) that both systems read; the frames are lossless PNGs of the
rectified images.

- robotstack: in this process, images loaded first (untimed), then front end + mapper
  (``build_map``) single-threaded (``cv2.setNumThreads(1)``). ``default``: ``MapperConfig()``;
  on the sim drives also ``chair``: the demo's ``SLAM_CONFIG`` (floor prior, loop closing,
  1000 new points per keyframe, a keyframe after 0.5 m), and ``chair+odom``: the same with the
  drive's wheel odometry (the demo's mapping; ORB-SLAM3 gets no odometry). A mapper that loses
  track is a failure row: frames placed before the loss, their ATE, no map.
- ORB-SLAM3 (GPL, never a robotstack dependency): ``../shared/peers/orbslam3/run_orbslam3.py
  map`` (stereo SLAM over every frame, paced by the stamps as ORB-SLAM3's stereo_kitti example,
  keyframe trajectory saved after 3 s of settling) run by the peer venv's python
  (``--peer-venv``, default ``../peer-venv`` from the repository root), ``--orbslam3-runs``
  times per sequence (3: its tracking, local mapping and loop closing threads make runs
  differ; robotstack's single-threaded runs repeat exactly); skipped with a message when that
  venv, the vocabulary or the harness is absent.

Per run: frames, frames tracked (robotstack: placed, any method; ORB-SLAM3: state OK),
keyframes, ATE = position RMSE of the left camera after a rigid SE(3) fit
(:func:`robotstack.evaluation.accuracy`) for the final keyframes (also after a similarity
fit, Sim(3): the shape without the scale) and for every tracked frame
(poses as tracked), and ms per frame. robotstack: process CPU and wall time of front end +
mapper (local BA, loop closing) over the frames. ORB-SLAM3: CPU = the whole process's CPU
(all its threads: tracking, local mapping, loop closing) minus that of a 2-frame run of the
same image size (vocabulary load, start and shutdown), over the frames; wall = mean time inside
``track_stereo`` (its local mapping runs in other threads, between frames).

    .venv/bin/python benchmarks/slam_vs_orbslam3.py                  # KITTI x3, sim quick x4
    .venv/bin/python benchmarks/slam_vs_orbslam3.py --route loop     # the 49 m sim loop
    .venv/bin/python benchmarks/slam_vs_orbslam3.py --no-sim --kitti-steps 1
    .venv/bin/python benchmarks/slam_vs_orbslam3.py --triangulation-keyframes 10   # new points
                                                    # also triangulated between keyframes
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.cli.map import BuildLog
from robotstack.datasets.kitti import KittiSource, read_kitti_ground_truth
from robotstack.drivers.joyunit import SimNoise
from robotstack.evaluation import accuracy, associate, to_matrices
from robotstack.localizers.visual.frontend import FrontEnd
from robotstack.localizers.visual.mapping import (
    MapperConfig,
    TrackingLostError,
    build_map,
)
from robotstack.localizers.visual.model import default_camera_mount
from robotstack.runtime.demo.maps import SLAM_CONFIG, drive_odometry, map_stations_m, mount_of
from robotstack.runtime.demo.settings import DemoSettings, full, quick
from robotstack.sim.renderer import StereoRenderer
from robotstack.sim.world import load_world
from robotstack.stereo import StereoCalibration, StereoFrame
from robotstack.tum import Trajectory, read_tum

ROOT = Path(__file__).resolve().parents[1]
KITTI = ROOT.parent / "shared" / "data" / "kitti-stereo-seq2"
HARNESS = ROOT.parent / "shared" / "peers" / "orbslam3" / "run_orbslam3.py"
TIMEOUT_S = 1800  # per ORB-SLAM3 run


@dataclass
class Sequence:
    """A KITTI-layout folder, the true left-camera poses of its frames (world frame) and, for
    a sim drive, the drive's wheel odometry and camera mount."""

    name: str
    folder: Path
    stamps_ns: NDArray[np.int64]
    T_world_cam: NDArray[np.float64]
    T_base_cam: NDArray[np.float64]
    odometry: Trajectory | None = None


@dataclass
class Row:
    """One system's run over one sequence (``None``: not measured)."""

    sequence: str
    system: str
    frames: int
    tracked: int | None = None
    keyframes: int | None = None
    ate_kf_m: float | None = None
    ate_kf_sim3_m: float | None = None
    ate_frames_m: float | None = None
    cpu_ms: float | None = None
    wall_ms: float | None = None
    note: str = ""


# ---------------------------------------------------------------- KITTI-layout export


def write_calib(folder: Path, calibration: StereoCalibration) -> None:
    """``calib.txt``: unlabelled ``P0`` and ``P1`` rows (rectified pair, right eye at
    ``+baseline`` along x), as both readers take them."""
    c = calibration
    k = f"{c.fx!r} 0 {c.cx!r} {{}} 0 {c.fy!r} {c.cy!r} 0 0 0 1 0"
    text = k.format(0) + "\n" + k.format(repr(-c.fx * c.baseline_m)) + "\n"
    (folder / "calib.txt").write_text(text, encoding="utf-8")


def write_times(folder: Path, stamps_ns: NDArray[np.int64]) -> None:
    """``times.txt``: one stamp per frame (s)."""
    (folder / "times.txt").write_text("".join(f"{s / 1e9:.9f}\n" for s in stamps_ns))


def kitti_subset(source: Path, step: int, work: Path) -> Sequence:
    """Every ``step``-th frame of a KITTI folder (images linked, the original stamps kept)."""
    truth = read_kitti_ground_truth(source)
    if truth is None:
        raise SystemExit(f"{source}: no poses.txt (ground truth)")
    kitti = KittiSource(source)
    left_dir, right_dir = (
        sorted((source / "image_l").iterdir()),
        sorted((source / "image_r").iterdir()),
    )
    keep = np.arange(0, len(kitti), step)
    folder = work / f"kitti-step{step}"
    for eye, files in (("image_l", left_dir), ("image_r", right_dir)):
        (folder / eye).mkdir(parents=True)
        for n, i in enumerate(keep):
            (folder / eye / f"{n:06d}.png").symlink_to(files[i].resolve())
    write_calib(folder, kitti.calibration)
    stamps = kitti.stamps_ns[keep]
    write_times(folder, stamps)
    kitti.close()
    return Sequence(
        f"KITTI every {step}" if step > 1 else "KITTI all",
        folder,
        stamps,
        to_matrices(truth)[keep],
        default_camera_mount(0.0),
    )


def sim_drive(settings: DemoSettings, condition_id: int, work: Path, name: str) -> Sequence:
    """The demo's map-construction drive under ``condition_id`` (same stations, stamps, mount,
    noise seed and wheel odometry as :func:`robotstack.runtime.demo.maps.build_map`)."""
    world = load_world(settings.world)
    route = settings.route(world)
    condition = world.condition(condition_id)
    mount = mount_of(settings)
    seed = settings.map_seed + condition_id
    renderer = StereoRenderer(world, resolution=settings.resolution, mount=mount, seed=seed)
    stations = map_stations_m(route.length_m, settings.map_spacing_m, route.closed)
    period_ns = round(settings.map_spacing_m / settings.speed_m_s * 1e9)
    folder = work / f"sim-cond{condition_id}"
    for eye in ("image_l", "image_r"):
        (folder / eye).mkdir(parents=True)
    poses = [route.pose_at(float(s)) for s in stations]
    truth = []
    for index, pose in enumerate(poses):
        frame = renderer.render(pose, condition, stamp_ns=index * period_ns, sequence=index)
        cv2.imwrite(str(folder / "image_l" / f"{index:06d}.png"), frame.left)
        cv2.imwrite(str(folder / "image_r" / f"{index:06d}.png"), frame.right)
        truth.append(renderer.camera_pose(pose))
    write_calib(folder, renderer.calibration)
    stamps = np.arange(len(poses), dtype=np.int64) * period_ns
    write_times(folder, stamps)
    odometry = drive_odometry(
        poses,
        period_ns,
        noise=SimNoise.realistic() if settings.odometry_noise else SimNoise(),
        control_period_s=1.0 / settings.control_hz,
        seed=seed,
    )
    return Sequence(
        name,
        folder,
        stamps,
        np.array(truth),
        mount,
        odometry,
    )


# ---------------------------------------------------------------- evaluation


def ate_m(
    sequence: Sequence,
    stamps_ns: NDArray[np.int64],
    T_world_cam: NDArray[np.float64],
    alignment: str = "se3",
) -> float | None:
    """Position RMSE (m) of the camera poses after a rigid SE(3) fit (or a similarity,
    ``alignment="sim3"``) to the truth at the nearest stamps (within 1 ms); ``None`` with
    fewer than 3 matched poses."""
    if len(stamps_ns) < 3:
        return None
    match = associate(sequence.stamps_ns, np.asarray(stamps_ns, np.int64), max_dt_ns=1_000_000)
    ok = match >= 0
    if ok.sum() < 3:
        return None
    truth, est = sequence.T_world_cam[ok], T_world_cam[match[ok]]
    return accuracy(truth, est, alignment).position_3d_m.rmse


# ---------------------------------------------------------------- robotstack


def run_robotstack(
    sequence: Sequence, system: str, config: MapperConfig, odometry: Trajectory | None
) -> Row:
    """Front end + mapper over the folder's frames (loaded first, untimed)."""
    source = KittiSource(sequence.folder)
    frames: list[StereoFrame] = []
    while (frame := source.read()) is not None:
        frames.append(frame)
    source.close()
    front_end = FrontEnd()
    log = BuildLog()
    row = Row(sequence.name, system, len(frames))
    cpu0, wall0 = time.process_time(), time.perf_counter()
    try:
        visual_map = build_map(
            (front_end.extract(f) for f in frames),
            calibration=frames[0].calibration,
            T_base_cam=sequence.T_base_cam,
            condition=sequence.name,
            odometry=odometry,
            config=config,
            on_frame=log.add,
        )
    except TrackingLostError:
        visual_map = None
        row.note = f"FAILED: tracking lost at frame {log.frames} (TrackingLostError)"
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    row.tracked = len(log.stamps_ns)
    done = log.frames + (1 if visual_map is None else 0)  # the frame it was lost at, too
    row.cpu_ms, row.wall_ms = 1e3 * cpu / done, 1e3 * wall / done
    row.ate_frames_m = ate_m(
        sequence,
        np.array(log.stamps_ns, np.int64),
        np.array(log.T_map_cam).reshape(-1, 4, 4),
    )
    if visual_map is not None:
        row.keyframes = visual_map.n_keyframes
        row.ate_kf_m = ate_m(sequence, visual_map.kf_stamps_ns, visual_map.kf_T_map_cam)
        row.ate_kf_sim3_m = ate_m(
            sequence, visual_map.kf_stamps_ns, visual_map.kf_T_map_cam, "sim3"
        )
        if log.methods["odometry"]:
            row.note = f"{log.methods['odometry']} frames bridged by odometry"
    return row


# ---------------------------------------------------------------- ORB-SLAM3


def peer_missing(python: Path, vocab: Path) -> str | None:
    """Why ORB-SLAM3 cannot run here, or ``None``."""
    for path, what in ((python, "peer venv python"), (vocab, "vocabulary"), (HARNESS, "harness")):
        if not path.exists():
            return (
                f"ORB-SLAM3 skipped: no {what} at {path} (see ../shared/peers/orbslam3/README.md)"
            )
    return None


def orbslam3_once(
    python: Path, vocab: Path, folder: Path, out: Path
) -> tuple[dict[str, Any], float]:
    """One harness run (``map`` mode); its JSON and the child's CPU seconds."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    try:
        done = subprocess.run(
            [
                str(python),
                str(HARNESS),
                "map",
                "--seq",
                str(folder.resolve()),
                "--vocab",
                str(vocab.resolve()),
                "--out",
                str(out.resolve()),
            ],
            capture_output=True,
            text=True,
            check=False,
            timeout=TIMEOUT_S,
        )
    except subprocess.TimeoutExpired:
        raise RuntimeError(f"no result within {TIMEOUT_S} s") from None
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    report = out / "map.json"
    if done.returncode != 0 or not report.is_file():
        tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
        raise RuntimeError(f"exit status {done.returncode}: {' | '.join(tail)}")
    return json.loads(report.read_text()), cpu


def startup_cpu_s(python: Path, vocab: Path, folder: Path, work: Path) -> float:
    """CPU seconds of a harness run over the first 2 frames of ``folder`` (start-up, vocabulary
    load, shutdown): subtracted from each run of that image size."""
    small = work / f"{folder.name}-2frames"
    for eye in ("image_l", "image_r"):
        (small / eye).mkdir(parents=True)
        for path in sorted((folder / eye).iterdir())[:2]:
            (small / eye / path.name).symlink_to(path.resolve())
    (small / "calib.txt").write_text((folder / "calib.txt").read_text())
    (small / "times.txt").write_text(
        "".join((folder / "times.txt").read_text().splitlines(keepends=True)[:2])
    )
    _, cpu = orbslam3_once(python, vocab, small, work / f"{small.name}-out")
    return cpu


#: ORB-SLAM3 states of a map that has not started: after a loss it starts a new map.
NEW_MAP_STATES = frozenset({"NO_IMAGES_YET", "NOT_INITIALIZED"})


def run_orbslam3(
    sequence: Sequence, *, system: str, python: Path, vocab: Path, out: Path, startup_s: float
) -> Row:
    """ORB-SLAM3 stereo SLAM over the folder (a failure is a row, not an exception). When it
    loses track and starts a new map (state ``NO_IMAGES_YET``/``NOT_INITIALIZED`` after the
    loss), the frames ATE is that of the frames before the loss (the later ones are in the new
    map's frame: one rigid fit cannot align both) and its keyframe file holds only the new
    map's keyframes; the note says so."""
    n = len(sequence.stamps_ns)
    row = Row(sequence.name, system, n)
    try:
        report, cpu = orbslam3_once(python, vocab, sequence.folder, out)
    except RuntimeError as error:
        row.note = f"FAILED: {error}"
        return row
    records = report["frames"]
    ok = np.array([bool(r["ok"]) and r["T_wc"] is not None for r in records])
    stamps = np.array([round(r["t"] * 1e9) for r in records], np.int64)
    poses = np.array([r["T_wc"] if r["T_wc"] is not None else np.eye(4) for r in records])
    row.tracked = int(ok.sum())
    row.ate_frames_m = ate_m(sequence, stamps[ok], poses[ok])
    kf_path = out / "map-keyframes.tum"
    if kf_path.is_file() and kf_path.stat().st_size > 0:
        keyframes = read_tum(kf_path)
        row.keyframes = len(keyframes)
        row.ate_kf_m = ate_m(sequence, keyframes.stamps_ns, to_matrices(keyframes))
        row.ate_kf_sim3_m = ate_m(sequence, keyframes.stamps_ns, to_matrices(keyframes), "sim3")
    row.cpu_ms = 1e3 * max(cpu - startup_s, 0.0) / n
    row.wall_ms = float(np.mean([r["ms"] for r in records]))
    started = int(np.argmax(ok)) if ok.any() else len(records)
    lost = [i for i, r in enumerate(records) if i > started and r["state"] != "OK"]
    if lost:
        first = lost[0]
        where = f"{len(lost)} frames not OK up to {lost[-1]}"
        if any(records[i]["state"] in NEW_MAP_STATES for i in lost):
            before = ok[:first]
            row.ate_frames_m = ate_m(sequence, stamps[:first][before], poses[:first][before])
            row.note = (
                f"lost at frame {first} ({where}), then a new map: ATE frames of the "
                f"{int(before.sum())} frames before, keyframes of the new map"
            )
        else:
            row.note = f"lost at frame {first} ({where}), then tracked in the same map"
    return row


# ---------------------------------------------------------------- table


def _num(value: float | int | None, fmt: str) -> str:
    return "—" if value is None else format(value, fmt)


def print_table(rows: list[Row]) -> None:
    """A Markdown table, one row per sequence and system."""
    head = (
        "| sequence | system | frames | tracked | keyframes | ATE keyframes m "
        "| ATE keyframes Sim(3) m | ATE frames m "
        "| CPU ms/frame | wall ms/frame | note |"
    )
    print(head)
    print("|" + "---|" * 11)
    for r in rows:
        print(
            f"| {r.sequence} | {r.system} | {r.frames} | {_num(r.tracked, 'd')} | "
            f"{_num(r.keyframes, 'd')} | {_num(r.ate_kf_m, '.3f')} | "
            f"{_num(r.ate_kf_sim3_m, '.3f')} | "
            f"{_num(r.ate_frames_m, '.3f')} | {_num(r.cpu_ms, '.0f')} | "
            f"{_num(r.wall_ms, '.0f')} | {r.note} |",
            flush=True,
        )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kitti", type=Path, default=KITTI, help="KITTI-layout folder")
    parser.add_argument("--kitti-steps", default="1,2,3", help="frame steps (empty: none)")
    parser.add_argument("--route", choices=["quick", "loop"], default="quick", help="sim route")
    parser.add_argument("--no-sim", action="store_true", help="skip the sim drives")
    parser.add_argument("--conditions", default="1,2,3,4", help="sim conditions")
    parser.add_argument(
        "--peer-venv", type=Path, default=ROOT.parent / "peer-venv", help="ORB-SLAM3's venv"
    )
    parser.add_argument("--vocab", type=Path, help="default: PEER_VENV/ORBvoc.txt")
    parser.add_argument("--no-orbslam3", action="store_true", help="robotstack only")
    parser.add_argument(
        "--orbslam3-runs",
        type=int,
        default=3,
        help="ORB-SLAM3 runs per sequence (its threads make runs differ; robotstack's do not)",
    )
    parser.add_argument("--keep", type=Path, help="keep the exported folders and outputs here")
    parser.add_argument(
        "--triangulation-keyframes",
        type=int,
        default=0,
        help="MapperConfig.triangulation_keyframes of every robotstack configuration (0: off)",
    )
    parser.add_argument(
        "--triangulation-ratio", type=float, default=0.8, help="MapperConfig.triangulation_ratio"
    )
    args = parser.parse_args()
    cv2.setNumThreads(1)
    python = args.peer_venv / "bin" / "python"
    vocab = args.vocab or args.peer_venv / "ORBvoc.txt"
    missing = (
        "ORB-SLAM3 skipped: --no-orbslam3" if args.no_orbslam3 else peer_missing(python, vocab)
    )
    if missing:
        print(missing, flush=True)
    with tempfile.TemporaryDirectory(prefix="slam-vs-orbslam3-") as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        rows: list[Row] = []
        groups: list[tuple[str, list[Sequence], list[tuple[str, MapperConfig, bool]]]] = []
        steps = [int(s) for s in args.kitti_steps.split(",") if s.strip()]
        if steps:
            if not (args.kitti / "calib.txt").is_file():
                print(f"KITTI skipped: no {args.kitti}/calib.txt")
            else:
                kitti = [kitti_subset(args.kitti, step, work) for step in steps]
                groups.append(("kitti", kitti, [("robotstack", MapperConfig(), False)]))
        if not args.no_sim:
            settings = full() if args.route == "loop" else quick()
            sim = []
            for c in (int(s) for s in args.conditions.split(",")):
                t0 = time.perf_counter()
                sequence = sim_drive(settings, c, work, f"sim {args.route} cond {c}")
                print(
                    f"rendered {sequence.name}: {len(sequence.stamps_ns)} frames in "
                    f"{time.perf_counter() - t0:.0f} s",
                    flush=True,
                )
                sim.append(sequence)
            groups.append(
                (
                    "sim",
                    sim,
                    [
                        ("robotstack default", MapperConfig(), False),
                        ("robotstack chair", SLAM_CONFIG, False),
                        ("robotstack chair+odom", SLAM_CONFIG, True),
                    ],
                )
            )
        for _, sequences, variants in groups:
            startup = None
            if not missing:
                startup = startup_cpu_s(python, vocab, sequences[0].folder, work)
                print(f"ORB-SLAM3 start-up + shutdown: {startup:.1f} s CPU", flush=True)
            for sequence in sequences:
                for system, base_config, with_odometry in variants:
                    odometry = sequence.odometry if with_odometry else None
                    config = replace(
                        base_config,
                        triangulation_keyframes=args.triangulation_keyframes,
                        triangulation_ratio=args.triangulation_ratio,
                    )
                    rows.append(run_robotstack(sequence, system, config, odometry))
                    print(f"done: {sequence.name}, {system}", flush=True)
                for run in range(args.orbslam3_runs if startup is not None else 0):
                    system = f"ORB-SLAM3 #{run + 1}"
                    row = run_orbslam3(
                        sequence,
                        system=system,
                        python=python,
                        vocab=vocab,
                        out=work / f"{sequence.folder.name}-orbslam3-{run + 1}",
                        startup_s=startup or 0.0,
                    )
                    rows.append(row)
                    print(f"done: {sequence.name}, {system}", flush=True)
        print()
        print_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
