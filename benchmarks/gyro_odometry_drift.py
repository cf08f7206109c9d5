"""Yaw drift of wheel odometry and of gyro-aided wheel odometry on the simulator's demo route.

The chair (``open_route_drive``: the Joy Unit simulator peer and the driver over a virtual CAN
bus, ``SimNoise.realistic()`` wheel-radius asymmetry, track error, slip and encoder noise) stands
still for ``--still`` s, then follows the office world's ``loop`` route at 0.5 m/s with the
waypoint follower on the true pose, as ``robotstack sim record`` drives it. The chair carries
the simulated IMU (``open_route_drive(imu=...)``: a ``SimImu``, default ``ImuNoise``: seeded gyro
bias of σ 0.3 °/s, bias walk, white noise, 400 Hz on a drifting clock of its own, stepped with the
true pose, its stamps mapped onto the stack clock as the runtime's ``[imu] device = "sim"``).
Wheel odometry is the driver's own (``RouteDrive.odometry_poses``); the gyro-aided one gets the
same decoded feedback samples and the IMU samples. Yaw error = wrapped difference to the true
heading change since the start, at every control step; printed: the final and the maximum |error|
over the route per seed, and their ratio (wheel / gyro).
Run: .venv/bin/python benchmarks/gyro_odometry_drift.py [--seeds 0 1 2 3 4] [--laps 1] [--still 3]
[--bias-walk 0.002]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from robotstack.clock import NS_PER_S, ManualClock
from robotstack.drivers.joyunit import SimNoise, WheelFeedback, WheelOdometry, load_profile
from robotstack.drivers.joyunit.profile import DEFAULT_PROFILE
from robotstack.estimate import PoseEstimate
from robotstack.geometry import wrap_angle
from robotstack.localizers.gyro_yaw import WheelGyroOdometry
from robotstack.runtime.sim_drive import open_route_drive
from robotstack.sim.imu import ImuNoise
from robotstack.sim.world import load_world


def drive(
    seed: int, laps: float, still_s: float, noise: ImuNoise
) -> tuple[float, float, float, float, float]:
    """(wheel final, wheel max, gyro final, gyro max |yaw error| in rad, route length m)."""
    route = load_world("office").route("loop")
    profile = load_profile(DEFAULT_PROFILE)
    start = route.pose_at(0.0)
    distance = route.length_m * laps
    chair = open_route_drive(
        route,
        profile=profile,
        clock=ManualClock(0),
        speed_m_s=0.5,
        distance_m=distance,
        noise=SimNoise.realistic(),
        seed=seed,
        imu=noise,
        imu_seed=seed + 1000,
    )
    gyro = WheelGyroOdometry(
        WheelOdometry(profile.geometry, max_wheel_speed_m_s=profile.limits.max_wheel_speed_m_s),
        np.eye(3),
    )
    feedback: list[WheelFeedback] = []

    def listen(sample: WheelFeedback, _estimate: PoseEstimate) -> None:
        feedback.append(sample)

    chair.drive.driver.callbacks.append(listen)
    still_ns = round(still_s * NS_PER_S)
    wheel_err: list[float] = []
    gyro_err: list[float] = []
    now = 0
    try:
        while now < still_ns or not chair.finished:
            chair.sense(now)
            truth = chair.ground_truth.relative_to(start).yaw
            estimate = gyro.update(feedback, chair.imu_samples)
            feedback.clear()
            if estimate is not None and estimate.pose is not None and chair.odometry_poses:
                wheel_err.append(abs(wrap_angle(chair.odometry_poses[-1].yaw - truth)))
                gyro_err.append(abs(wrap_angle(estimate.pose.yaw - truth)))
            if now < still_ns:
                chair.drive.actuate(now, 0.0, 0.0)
            else:
                chair.act(now)
            now += chair.period_ns
            if now > still_ns + 4 * distance / 0.5 * NS_PER_S:
                raise RuntimeError(f"seed {seed}: the chair did not finish the route")
    finally:
        chair.close()
    return wheel_err[-1], max(wheel_err), gyro_err[-1], max(gyro_err), distance


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--laps", type=float, default=1.0)
    parser.add_argument("--still", type=float, default=3.0, help="standstill at the start (s)")
    parser.add_argument(
        "--bias-walk",
        type=float,
        default=math.degrees(ImuNoise().gyro_bias_walk_rad_s_sqrt_s),
        help="gyro bias random walk (deg/s/sqrt(s))",
    )
    args = parser.parse_args()
    noise = ImuNoise(gyro_bias_walk_rad_s_sqrt_s=math.radians(args.bias_walk))
    rows = []
    for seed in args.seeds:
        w_end, w_max, g_end, g_max, distance = drive(seed, args.laps, args.still, noise)
        rows.append((w_end, w_max, g_end, g_max))
        print(
            f"seed {seed}: {distance:.1f} m; |yaw error| final / max: wheel "
            f"{math.degrees(w_end):.2f} / {math.degrees(w_max):.2f} deg, gyro-aided "
            f"{math.degrees(g_end):.3f} / {math.degrees(g_max):.3f} deg"
        )
    w_end, w_max, g_end, g_max = np.mean(rows, axis=0)
    print(
        f"mean over {len(rows)} seeds: wheel final {math.degrees(w_end):.2f} deg, max "
        f"{math.degrees(w_max):.2f} deg; gyro-aided final {math.degrees(g_end):.3f} deg, max "
        f"{math.degrees(g_max):.3f} deg; ratio final x{w_end / g_end:.1f}, max x{w_max / g_max:.1f}"
    )


if __name__ == "__main__":
    main()
