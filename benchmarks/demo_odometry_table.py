"""Table II figures of demo runs side by side, one row per run and condition: the selected
output's max and mean error, the steps with a selection, the changed region's right-map ratio,
the mismatched map's max error there (goal 3), and the interoceptive source's own drift (its
``odometry.tum`` against ``ground_truth.tum`` at the frames: final |yaw error| and max position
error, both after the start; odometry starts at the true start pose).

Run: .venv/bin/python benchmarks/demo_odometry_table.py OUT_DIR [OUT_DIR ...]
(each OUT_DIR a ``robotstack demo --out`` folder)
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from robotstack.tum import read_tum


def _drift(folder: Path) -> tuple[float, float]:
    """(final |yaw error| deg, max position error m) of odometry.tum against the truth."""
    odometry = read_tum(folder / "odometry.tum")
    truth = read_tum(folder / "ground_truth.tum")
    common = np.intersect1d(odometry.stamps_ns, truth.stamps_ns)
    odo = {int(t): p for t, p in zip(odometry.stamps_ns, odometry.poses2d(), strict=True)}
    gt = {int(t): p for t, p in zip(truth.stamps_ns, truth.poses2d(), strict=True)}
    yaw = [abs(math.remainder(odo[int(t)].yaw - gt[int(t)].yaw, math.tau)) for t in common]
    xy = [math.hypot(odo[int(t)].x - gt[int(t)].x, odo[int(t)].y - gt[int(t)].y) for t in common]
    return math.degrees(yaw[-1]), max(xy)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("out_dirs", nargs="+", type=Path)
    args = parser.parse_args()
    print(
        "| run | odometry | cond | selected max / mean (m) | selected steps | changed region:"
        " right map | mismatched max (m) | odometry final yaw err (deg) / max pos err (m) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for out in args.out_dirs:
        report = json.loads((out / "report.json").read_text(encoding="utf-8"))
        source = report["settings"].get("odometry", "wheel")
        mismatched = report["goals"]["mismatched_map_over_1_m_in_changed_region"]["values"]
        for key, c in sorted(report["conditions"].items()):
            sel = c["selected"]
            yaw_deg, pos_m = _drift(out / f"cond{key}")
            region = c["changed_region"]
            print(
                f"| {out.name} | {source} | {key} | {sel['max_m']:.3f} / {sel['mean_m']:.4f} | "
                f"{sel['selected_ratio']:.2f} | {region['right_map_ratio']:.2f} | "
                f"{mismatched[key]:.2f} | {yaw_deg:.2f} / {pos_m:.3f} |"
            )


if __name__ == "__main__":
    main()
