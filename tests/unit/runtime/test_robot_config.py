"""Robot configuration: layering, the shipped configs, and errors that name the file and key."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robotstack.clock import ManualClock
from robotstack.control.follower import TargetHeading
from robotstack.drivers.joyunit.profile import load_profile
from robotstack.errors import ConfigError, InputError
from robotstack.localizer_contract import LocalizerContext
from robotstack.localizers.visual.frontend import FrontEndConfig
from robotstack.plugins import PluginManager
from robotstack.runtime.robot_config import flag_overrides, load_robot_config

CONFIGS = Path(__file__).resolve().parents[3] / "configs"

MINIMAL = """
[camera]
source = "kitti:data/seq"

[[localizer]]
plugin = "wheel-odometry"
name = "wheel-odometry"

[[localizer]]
plugin = "visual-sparse-map"
name = "map1"
map = "maps/m1.map"
"""


def write(tmp_path: Path, text: str, name: str = "robot.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_minimal_file_takes_defaults_and_resolves_paths(tmp_path: Path) -> None:
    config = load_robot_config(write(tmp_path, MINIMAL), environ={})
    assert config.name == "robot"
    assert config.source == str(tmp_path / "robot.toml")
    assert (config.can.profile, config.can.interface, config.can.channel) == (
        "joyunit-x",
        "socketcan",
        "can0",
    )
    assert config.camera.source == f"kitti:{tmp_path / 'data/seq'}"
    assert config.route.map == "map1" and config.route.file is None
    assert config.localizers[1].path_option("map") == tmp_path / "maps/m1.map"
    assert config.control.rate_hz == 50.0
    assert config.control.period_s == pytest.approx(0.02)
    assert config.follower.target_heading is TargetHeading.BEARING
    assert config.selector.window == 100


@pytest.mark.parametrize("name", ["wheelchair.toml", "sim.toml"])
def test_shipped_configs_load_and_fit_the_drive_limits(name: str) -> None:
    config = load_robot_config(CONFIGS / name, environ={})
    limits = config.limits_for(load_profile(config.can.profile))
    assert config.follower.max_speed_m_s <= limits.max_forward_m_s
    assert [s.plugin for s in config.localizers].count("visual-sparse-map") == 4
    assert config.route.map == "map1"


@pytest.mark.parametrize("name", ["wheelchair.toml", "sim.toml"])
def test_shipped_localizer_entries_are_accepted_by_their_plugins(name: str) -> None:
    config = load_robot_config(CONFIGS / name, environ={})
    manager = PluginManager(environ={}, autoload=False)
    context = LocalizerContext(ManualClock(0))
    odometry = manager.create_localizer(config.localizers[0], context)
    assert getattr(odometry, "frame", None) == "odom"
    # The maps are built by `robotstack map` / the demo; where absent, the error names the file.
    visual = config.localizers[1]
    if visual.path_option("map").is_file():
        assert getattr(manager.create_localizer(visual, context), "frame", None) == "map"
    else:
        with pytest.raises(InputError, match=r"localizer\[1\]: map: no map file .*\.map"):
            manager.create_localizer(visual, context)


def test_navigate_before_the_maps_exist_names_the_key_the_path_and_the_command(
    tmp_path: Path,
) -> None:
    config = tmp_path / "configs" / "sim.toml"
    config.parent.mkdir()
    shutil.copyfile(CONFIGS / "sim.toml", config)  # ../.cache/maps does not exist beside it
    command = [sys.executable, "-m", "robotstack", "navigate", "--config", str(config)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2, done.stderr
    expected = tmp_path / "configs" / ".." / ".cache" / "maps" / "sim-office-cond1.map"
    assert done.stderr == (
        f"error: {config}: localizer[1]: map: no map file {expected} (maps are made by "
        "`robotstack map build`; the simulated world's, which configs/sim.toml reads, by "
        "`robotstack sim maps`)\n"
    )


def test_wheelchair_is_the_real_chair_and_sim_is_simulated() -> None:
    chair = load_robot_config(CONFIGS / "wheelchair.toml", environ={})
    sim = load_robot_config(CONFIGS / "sim.toml", environ={})
    assert (chair.can.interface, chair.can.channel, chair.can.simulator) == (
        "socketcan",
        "can0",
        False,
    )
    assert chair.camera.spec.scheme == "zed2"
    assert (sim.can.interface, sim.can.simulator) == ("virtual", True)
    assert sim.camera.spec.scheme == "sim"


def test_layers_file_then_environment_then_flags(tmp_path: Path) -> None:
    path = write(tmp_path, MINIMAL + '\n[can]\nchannel = "can1"\n[follower]\nlookahead_m = 1.5\n')
    assert load_robot_config(path, environ={}).can.channel == "can1"
    env = {"ROBOTSTACK_CAN__CHANNEL": "vcan0", "ROBOTSTACK_FOLLOWER__LOOKAHEAD_M": "2.0"}
    from_env = load_robot_config(path, environ=env)
    assert from_env.can.channel == "vcan0"
    assert from_env.follower.lookahead_m == 2.0
    flags = flag_overrides(["can.channel=vcan7", "follower.target_heading=keyframe"])
    both = load_robot_config(path, environ=env, flags=flags)
    assert both.can.channel == "vcan7"
    assert both.follower.lookahead_m == 2.0
    assert both.follower.target_heading is TargetHeading.KEYFRAME


def test_flag_overrides_parse_toml_literals() -> None:
    layer = flag_overrides(["control.rate_hz=25", "can.simulator=true", "robot.name=chair"])
    assert layer == {
        "control": {"rate_hz": 25},
        "can": {"simulator": True},
        "robot": {"name": "chair"},
    }
    # Only the first '=' separates: a source spec keeps its query.
    assert flag_overrides(["camera.source=zed2:auto?mode=VGA&fps=15"]) == {
        "camera": {"source": "zed2:auto?mode=VGA&fps=15"}
    }
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        flag_overrides(["control.rate_hz"])
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        flag_overrides(["control..rate_hz=1"])


def test_camera_mount_builds_the_optical_extrinsic(tmp_path: Path) -> None:
    text = MINIMAL.replace(
        '[camera]\nsource = "kitti:data/seq"',
        '[camera]\nsource = "zed2:/dev/video0"\n[camera.mount]\nx_m = 0.3\nz_m = 1.0\n'
        f"yaw_rad = {math.pi / 2}",
    )
    config = load_robot_config(write(tmp_path, text), environ={})
    T = config.camera.mount.T_base_cam()
    assert config.camera.source == "zed2:/dev/video0"
    # Camera optical z (forward) points along base +y after a 90 degree yaw; x (right) along +x.
    assert T[:3, 2] == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)
    assert T[:3, 0] == pytest.approx([1.0, 0.0, 0.0], abs=1e-12)
    assert T[:3, 3] == pytest.approx([0.3, 0.0, 1.0])
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))


def test_wheel_odometry_takes_the_drive_profile(tmp_path: Path) -> None:
    text = MINIMAL + '[can]\nprofile = "joyunit-x-wheelspeed"\n'
    config = load_robot_config(write(tmp_path, text), environ={})
    assert config.localizers[0].options["profile"] == "joyunit-x-wheelspeed"
    mismatch = (
        MINIMAL.replace(
            'name = "wheel-odometry"\n', 'name = "wheel-odometry"\nprofile = "joyunit-x"\n', 1
        )
        + '[can]\nprofile = "joyunit-x-wheelspeed"\n'
    )
    with pytest.raises(ConfigError, match=r"localizer\[0\]\.profile: 'joyunit-x' differs"):
        load_robot_config(write(tmp_path, mismatch), environ={})
    (tmp_path / "drive.toml").write_text("")
    as_path = (
        MINIMAL.replace(
            'name = "wheel-odometry"\n', 'name = "wheel-odometry"\nprofile = "./drive.toml"\n', 1
        )
        + '[can]\nprofile = "drive.toml"\n'
    )
    config = load_robot_config(write(tmp_path, as_path), environ={})
    assert config.can.profile == str(tmp_path / "drive.toml")
    assert config.localizers[0].options["profile"] == str(tmp_path / "drive.toml")


def test_mount_absent_means_the_maps_own_and_frontend_defaults(tmp_path: Path) -> None:
    config = load_robot_config(write(tmp_path, MINIMAL), environ={})
    assert config.camera.mount is None
    assert config.frontend == FrontEndConfig()
    tuned = load_robot_config(
        write(tmp_path, MINIMAL + "[frontend]\nn_features = 800\nstereo_ratio = 0.8\n"), environ={}
    )
    assert (tuned.frontend.n_features, tuned.frontend.stereo_ratio) == (800, 0.8)


def test_route_file_and_start_index(tmp_path: Path) -> None:
    config = load_robot_config(
        write(tmp_path, MINIMAL + '[route]\nfile = "route.csv"\nstart_index = 3\n'), environ={}
    )
    assert config.route.file == tmp_path / "route.csv"
    assert config.route.map is None
    assert config.route.start_index == 3


def test_limits_may_only_tighten_the_profile(tmp_path: Path) -> None:
    profile = load_profile("joyunit-x")
    tight = load_robot_config(
        write(tmp_path, MINIMAL + "[limits]\nmax_forward_m_s = 0.7\ncommand_timeout_s = 0.3\n"),
        environ={},
    )
    limits = tight.limits_for(profile)
    assert limits.max_forward_m_s == 0.7
    assert limits.command_timeout_s == 0.3
    assert limits.max_reverse_m_s == profile.limits.max_reverse_m_s
    loose = load_robot_config(
        write(tmp_path, MINIMAL + "[limits]\nmax_forward_m_s = 3.0\n"), environ={}
    )
    with pytest.raises(
        ConfigError, match=r"robot\.toml: limits\.max_forward_m_s: may only tighten"
    ):
        loose.limits_for(profile)
    fast = load_robot_config(
        write(
            tmp_path, MINIMAL + "[limits]\nmax_forward_m_s = 0.4\n[follower]\nmax_speed_m_s = 0.5\n"
        ),
        environ={},
    )
    with pytest.raises(ConfigError, match=r"follower\.max_speed_m_s: 0\.5 m/s exceeds"):
        fast.limits_for(profile)


def test_tightened_limits_must_stay_consistent(tmp_path: Path) -> None:
    """A wheel speed tightened below the profile's forward speed names the forward key."""
    path = write(tmp_path, MINIMAL + "[limits]\nmax_wheel_speed_m_s = 0.8\n")
    config = load_robot_config(path, environ={})
    with pytest.raises(ConfigError, match=r"limits\.max_forward_m_s: must not exceed") as info:
        config.limits_for(load_profile("joyunit-x"))
    assert info.value.source == str(path)
    fixed = load_robot_config(path, environ={"ROBOTSTACK_LIMITS__MAX_FORWARD_M_S": "0.7"})
    assert fixed.limits_for(load_profile("joyunit-x")).max_wheel_speed_m_s == 0.8
    env = {"ROBOTSTACK_LIMITS__MAX_FORWARD_M_S": "0.9"}
    with pytest.raises(ConfigError, match=r"limits\.max_forward_m_s: must not exceed") as info:
        load_robot_config(path, environ=env).limits_for(load_profile("joyunit-x"))
    assert info.value.source == "ROBOTSTACK_LIMITS__MAX_FORWARD_M_S"


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ("[follower]\nlookahed_m = 1.0\n", r"follower\.lookahed_m: unknown key"),
        ("[follower]\nlookahead_m = -1.0\n", r"follower\.lookahead_m: must be > 0"),
        ('[follower]\nlookahead_m = "far"\n', r"follower\.lookahead_m: must be a number"),
        ('[follower]\ntarget_heading = "north"\n', r"follower\.target_heading: must be one of"),
        ("[selector]\nalpha = 2.0\n", r"selector\.alpha: must be within \[0, 1\]"),
        ('[can]\ninterface = "pcan"\n', r"can\.interface: unknown interface 'pcan'"),
        ("[can]\nsimulator = true\n", r"can\.simulator: the drive simulator runs only"),
        ("[can.calibration]\ntrack_multiplier = 1.0\n", r"can\.calibration: unknown key"),
        (
            '[[localizer]]\nplugin = "wheel-odometry"\nname = "odo2"\nprofile = 3\n',
            r"localizer\[2\]\.profile: 3 differs from can\.profile",
        ),
        ("[control]\nrate_hz = 0.5\n", r"control\.rate_hz: must be within \[1, 1000\]"),
        ("[frontend]\nn_features = 10\n", r"frontend\.n_features: must be >= 50, got 10"),
        ("[frontend]\nn_features = 1500.0\n", r"frontend\.n_features: must be an integer"),
        ("[frontend]\nn_feature = 1500\n", r"frontend\.n_feature: unknown key"),
        ("[follower]\ninterpolate_target = 1\n", r"follower\.interpolate_target: must be true"),
        (
            "[limits]\nstop_linear_accel_m_s2 = 1.0\n",
            r"limits\.stop_linear_accel_m_s2: is a property",
        ),
        ("[limits]\nmax_speed = 1.0\n", r"limits\.max_speed: unknown key"),
        ('[route]\nmap = "map9"\n', r"route\.map: no \[\[localizer\]\] named 'map9'"),
        (
            '[route]\nmap = "wheel-odometry"\n',
            r"route\.map: localizer 'wheel-odometry' has no 'map'",
        ),
        ('[route]\nmap = "map1"\nfile = "r.csv"\n', r"route\.file: give either"),
        ('[robot]\nname = "x"\ncolour = "red"\n', r"robot\.colour: unknown key"),
        ("[motors]\nx = 1\n", r"robot\.toml: motors: unknown key"),
        (
            '[[localizer]]\nplugin = "visual-sparse-map"\nname = "map1"\nmap = "b"\n',
            r"localizer\[2\]\.name: localizer name 'map1' is used twice",
        ),
        (
            '[[localizer]]\nplugin = "visual-sparse-map"\nname = "Map 2"\n',
            r"localizer\[2\]\.name: 'Map 2' must be lower-case",
        ),
        ('[[localizer]]\nname = "map5"\n', r"localizer\[2\]\.plugin: missing"),
    ],
)
def test_errors_name_the_file_and_key(tmp_path: Path, extra: str, message: str) -> None:
    path = write(tmp_path, MINIMAL + extra)
    with pytest.raises(ConfigError, match=message) as info:
        load_robot_config(path, environ={})
    assert str(path) in str(info.value)


def test_camera_errors(tmp_path: Path) -> None:
    no_camera = MINIMAL.replace('[camera]\nsource = "kitti:data/seq"\n', "")
    with pytest.raises(ConfigError, match=r"robot\.toml: camera: missing table"):
        load_robot_config(write(tmp_path, no_camera), environ={})
    bad_scheme = MINIMAL.replace("kitti:data/seq", "webcam:0")
    with pytest.raises(ConfigError, match=r"camera\.source: .*unknown source scheme 'webcam'"):
        load_robot_config(write(tmp_path, bad_scheme), environ={})
    bad_mount = MINIMAL + "[camera.mount]\npitch_rad = 4.0\n"
    with pytest.raises(ConfigError, match=r"camera\.mount\.pitch_rad: must be within"):
        load_robot_config(write(tmp_path, bad_mount), environ={})


def test_no_localizer_and_no_route(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"localizer: at least one"):
        load_robot_config(write(tmp_path, '[camera]\nsource = "kitti:x"\n'), environ={})
    only_odometry = (
        '[camera]\nsource = "kitti:x"\n[[localizer]]\nplugin = "wheel-odometry"\nname = "odo"\n'
    )
    with pytest.raises(ConfigError, match=r"route\.file: no route"):
        load_robot_config(write(tmp_path, only_odometry), environ={})


def test_bad_environment_value_is_reported_with_the_key(tmp_path: Path) -> None:
    path = write(tmp_path, MINIMAL)
    with pytest.raises(ConfigError, match=r"control\.rate_hz: must be a number"):
        load_robot_config(path, environ={"ROBOTSTACK_CONTROL__RATE_HZ": "fast"})


@pytest.mark.parametrize("with_file", [True, False])
@pytest.mark.parametrize(
    ("environ", "assignments", "expected"),
    [
        ({}, ["follower.x=1"], "--set: follower.x: unknown key"),
        ({}, ["follower.lookahead_m=-1"], "--set: follower.lookahead_m: must be > 0, got -1"),
        (
            {"ROBOTSTACK_FOLLOWER__LOOKAHEAD_M": "-1"},
            [],
            "ROBOTSTACK_FOLLOWER__LOOKAHEAD_M: follower.lookahead_m: must be > 0",
        ),
        ({"ROBOTSTACK_FRONTEND__N_FEATURE": "9"}, [], "ROBOTSTACK_FRONTEND__N_FEATURE: frontend."),
        ({}, ["can=1"], "--set: can: must be a table"),
        ({"ROBOTSTACK_CONTROL": "{ rate_hz = 0 }"}, [], "ROBOTSTACK_CONTROL: control.rate_hz:"),
        # the flag wins over the variable, and is named
        ({"ROBOTSTACK_CAN__INTERFACE": "pcan"}, ["can.interface=x"], "--set: can.interface:"),
        ({}, ["limits.max_forward_m_s=9"], "--set: limits.max_forward_m_s: may only tighten"),
        (
            {"ROBOTSTACK_FOLLOWER__MAX_SPEED_MPS": "5"},
            [],
            "ROBOTSTACK_FOLLOWER__MAX_SPEED_MPS: follower.max_speed_m_s: 5.0 m/s exceeds",
        ),
    ],
)
def test_errors_from_variables_and_flags_name_them_not_the_file(
    tmp_path: Path, with_file: bool, environ: dict[str, str], assignments: list[str], expected: str
) -> None:
    path = write(tmp_path, MINIMAL) if with_file else None
    base = {
        "ROBOTSTACK_CAMERA__SOURCE": '"kitti:x"',
        "ROBOTSTACK_LOCALIZER": '[{ plugin = "wheel-odometry", name = "odo" }]',
        "ROBOTSTACK_ROUTE__FILE": '"r.csv"',
    }
    if with_file:
        base = {}
    with pytest.raises(ConfigError) as info:
        config = load_robot_config(
            path, environ={**base, **environ}, flags=flag_overrides(assignments)
        )
        config.limits_for(load_profile("joyunit-x"))
    assert str(info.value).startswith(expected), str(info.value)
    assert "robot.toml" not in str(info.value) and "<defaults>" not in str(info.value)


def test_unreadable_and_invalid_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"missing\.toml: cannot read"):
        load_robot_config(tmp_path / "missing.toml", environ={})
    with pytest.raises(ConfigError, match=r"broken\.toml: not valid TOML"):
        load_robot_config(write(tmp_path, "[can\n", "broken.toml"), environ={})


def test_zenoh_config_file_reaches_every_session_of_the_run(tmp_path: Path) -> None:
    """``[zenoh] config`` resolves against the file, becomes each ``zenoh-remote`` localizer's
    ``zenoh_config`` unless it names its own, and a command's flag replaces it, named in errors."""
    text = (
        MINIMAL
        + '\n[zenoh]\nconfig = "zenoh/chair.json5"\n'
        + '\n[[localizer]]\nplugin = "zenoh-remote"\nname = "lidar"\nrobot = "chair1"\n'
        + '\n[[localizer]]\nplugin = "zenoh-remote"\nname = "own"\nrobot = "chair1"\n'
        + 'zenoh_config = "other.json5"\n'
    )
    config = load_robot_config(write(tmp_path, text), environ={})
    assert config.zenoh_config == tmp_path / "zenoh/chair.json5"
    lidar, own = config.localizers[2:]
    assert lidar.path_option("zenoh_config") == tmp_path / "zenoh/chair.json5"
    assert own.path_option("zenoh_config") == tmp_path / "other.json5"
    flagged = load_robot_config(
        write(tmp_path, text),
        environ={},
        flags={"zenoh": {"config": "/etc/robotstack/zenoh.json5"}},
        flag_names={"zenoh.config": "--zenoh-config"},
    )
    assert flagged.zenoh_config == Path("/etc/robotstack/zenoh.json5")
    assert flagged.localizers[2].options["zenoh_config"] == "/etc/robotstack/zenoh.json5"
    assert flagged.source_of("zenoh.config") == "--zenoh-config"
    assert load_robot_config(write(tmp_path, MINIMAL), environ={}).zenoh_config is None
    with pytest.raises(ConfigError, match=r"robot\.toml: zenoh\.listen"):
        load_robot_config(write(tmp_path, MINIMAL + '\n[zenoh]\nlisten = ["x"]\n'), environ={})


def test_deprecated_follower_spellings_are_read_with_a_warning(tmp_path: Path) -> None:
    old = "[follower]\nmax_speed_mps = 0.4\nmax_yaw_rate_radps = 0.5\nmin_speed_mps = 0.05\n"
    path = write(tmp_path, MINIMAL + old)
    config = load_robot_config(path, environ={})
    follower = config.follower
    assert (follower.max_speed_m_s, follower.max_yaw_rate_rad_s) == (0.4, 0.5)
    assert follower.min_speed_m_s == 0.05
    assert config.warnings == tuple(
        f"{path}: follower.{key}: deprecated spelling, read as follower.{new} (rename it; the "
        "old spelling will stop being read)"
        for key, new in (
            ("max_speed_mps", "max_speed_m_s"),
            ("max_yaw_rate_radps", "max_yaw_rate_rad_s"),
            ("min_speed_mps", "min_speed_m_s"),
        )
    )
    assert load_robot_config(write(tmp_path, MINIMAL), environ={}).warnings == ()


def test_deprecated_spelling_errors_name_what_set_it(tmp_path: Path) -> None:
    path = write(tmp_path, MINIMAL + "[follower]\nmax_speed_mps = -1.0\n")
    with pytest.raises(ConfigError, match=r"robot\.toml: follower\.max_speed_m_s: must be > 0"):
        load_robot_config(path, environ={})
    both = write(tmp_path, MINIMAL + "[follower]\nmax_speed_mps = 0.3\nmax_speed_m_s = 0.3\n")
    with pytest.raises(
        ConfigError, match=r"robot\.toml: follower\.max_speed_mps: deprecated spelling of follower"
    ):
        load_robot_config(both, environ={})
    variable = "ROBOTSTACK_FOLLOWER__MAX_SPEED_MPS"
    plain = write(tmp_path, MINIMAL)
    config = load_robot_config(plain, environ={variable: "0.3"})
    assert config.follower.max_speed_m_s == 0.3
    assert config.warnings[0].startswith(f"{variable}: follower.max_speed_mps: deprecated")
    with pytest.raises(ConfigError, match=rf"^{variable}: follower\.max_speed_m_s: must be > 0"):
        load_robot_config(plain, environ={variable: "0"})
    fast = load_robot_config(plain, environ={variable: "3.0"})
    with pytest.raises(ConfigError, match=rf"^{variable}: follower\.max_speed_m_s: 3\.0 m/s"):
        fast.limits_for(load_profile("joyunit-x"))
