"""The shipped secure Zenoh setup (configs/zenoh/*.json5: TLS, user/password, access control) on
loopback, with a certificate authority and a chair certificate this test makes with openssl."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
from zenoh_loopback import free_port, wait_until

from robotstack.clock import ManualClock
from robotstack.errors import ConfigError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.keyspace import key
from robotstack.localizer_contract import LocalizerContext, LocalizerSpec
from robotstack.localizers.zenoh_remote import ZenohRemoteLocalizer
from robotstack.payloads.v1 import encode_json
from robotstack.runtime.ros2_zenoh import Ros2Layout, Ros2Publisher
from robotstack.runtime.zenoh_bridge import RemoteLocalizerPublisher, ZenohBridge
from robotstack.zenoh_session import open_session, session_config

pytest.importorskip("zenoh")
pytest.importorskip("rosbags")

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "zenoh"
PASSWORDS = {"lidar": "lidar-pw", "monitor": "monitor-pw"}


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def make_certificates(folder: Path) -> None:
    """A CA and a chair certificate for ``localhost``/127.0.0.1 signed by it, in ``folder``."""
    folder.mkdir()
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
    _openssl("req", "-x509", *ec, "-days", "1", "-subj", "/CN=robotstack test CA",
             "-keyout", "ca-key.pem", "-out", "ca.pem", cwd=folder)  # fmt: skip
    _openssl("req", *ec, "-subj", "/CN=localhost", "-keyout", "chair-key.pem",
             "-out", "chair.csr", cwd=folder)  # fmt: skip
    (folder / "ext.cnf").write_text(
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nextendedKeyUsage=serverAuth\n"
    )
    _openssl("x509", "-req", "-in", "chair.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem",
             "-CAcreateserial", "-days", "1", "-extfile", "ext.cnf", "-out", "chair.pem",
             cwd=folder)  # fmt: skip


@pytest.fixture
def lab(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A folder laid out as docs/distributed.md says: the shipped configurations, certs/ and
    users.txt; the working directory (Zenoh reads relative paths from it)."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed: the test cannot make its certificates")
    make_certificates(tmp_path / "certs")
    (tmp_path / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in PASSWORDS.items()))
    shutil.copy(CONFIGS / "chair.json5", tmp_path / "chair.json5")
    remote = (CONFIGS / "remote.json5").read_text()
    assert 'user: "lidar", password: "change-me"' in remote
    for user, password in [*PASSWORDS.items(), ("intruder", "guess")]:
        text = remote.replace(
            'user: "lidar", password: "change-me"', f'user: "{user}", password: "{password}"'
        )
        (tmp_path / f"{user}.json5").write_text(text)
    wrong = remote.replace('password: "change-me"', 'password: "wrong"')
    (tmp_path / "wrong-password.json5").write_text(wrong)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _remote(lab: Path, name: str, ports: tuple[int, int], scheme: str = "tls") -> Any:
    return open_session(
        connect=[f"{scheme}/localhost:{port}" for port in ports],
        config_file=lab / f"{name}.json5",
    )


def test_tls_password_and_acl_let_only_the_named_users_in(lab: Path) -> None:
    """The chair runs a ``zenoh-remote`` localizer (its own session, from its ``zenoh_config``
    option) and a bridge (a session from ``open_session``), both on chair.json5."""
    ports = (free_port(), free_port())
    clock = ManualClock(10_000_000_000)
    spec = LocalizerSpec(
        name="lidar",
        plugin="zenoh-remote",
        options={
            "robot": "chair1",
            "listen": [f"tls/127.0.0.1:{ports[0]}"],
            "zenoh_config": "chair.json5",
        },
        base_dir=lab,
    )
    localizer = ZenohRemoteLocalizer(spec, LocalizerContext(clock=clock))
    chair = open_session(listen=[f"tls/127.0.0.1:{ports[1]}"], config_file=lab / "chair.json5")
    ros2 = Ros2Publisher(chair, namespace="chair1")  # --zenoh-ros2 bridge
    bridge = ZenohBridge(chair, robot="chair1", clock=clock, ros2=ros2)
    sessions = {name: _remote(lab, name, ports) for name in ("lidar", "monitor", "intruder")}
    sessions["wrong-password"] = _remote(lab, "wrong-password", ports)
    sessions["plain-tcp"] = _remote(lab, "lidar", ports, scheme="tcp")
    try:
        seen: dict[str, list[str]] = {name: [] for name in sessions}
        subscribers = [
            s.declare_subscriber(expr, lambda sample, n=name: seen[n].append(str(sample.key_expr)))
            for name, s in sessions.items()
            for expr in ("robotstack/@v1/chair1/**", "chair1/**")
        ]
        publishers = {
            name: RemoteLocalizerPublisher(s, robot="chair1", name="lidar")
            for name, s in sessions.items()
        }
        estimate = PoseEstimate(clock.now_ns(), "lidar", "map", Status.OK, Pose2D(1.0, 2.0, 0.3))

        def lidar_sends() -> None:
            publishers["lidar"].publish(estimate)
            bridge.publish_estimate(estimate)

        # the lidar user's pose reaches the localizer; the monitor sees the chair's telemetry
        assert wait_until(
            lambda: (
                localizer.update(clock.now_ns(), {}).status is Status.OK
                and {"robotstack/@v1/chair1/localizer/lidar/pose", "chair1/localizer/lidar/pose"}
                <= set(seen["monitor"])
            ),
            lidar_sends,
            timeout_s=10.0,
        )
        forged = PoseEstimate(clock.now_ns(), "lidar", "map", Status.OK, Pose2D(9.0, 9.0, 0.0))
        setpoint = encode_json({"stamp_ns": 1, "v_mps": 0.5, "omega_radps": 0.0})

        def others_send() -> None:
            for name, s in sessions.items():
                s.put(key("chair1", "cmd", "setpoint"), setpoint)
                if name != "lidar":
                    publishers[name].publish(forged)
            bridge.publish_estimate(estimate)

        # nobody may command the chair; no one but "lidar" may feed it a pose; only "monitor"
        # may read; a wrong password or a plain TCP link gets no session at all
        assert not wait_until(
            lambda: (
                localizer.update(clock.now_ns(), {}).pose == forged.pose
                or bridge.latest_setpoint(clock.now_ns(), 10**12) is not None
                or any(
                    k.endswith("localizer/lidar/pose")  # published by the chair, not by the session
                    for n in ("lidar", "intruder", "wrong-password", "plain-tcp")
                    for k in seen[n]
                )
            ),
            others_send,
            timeout_s=2.0,
        )
        assert bridge.rejected_setpoints == 0  # denied by the ACL, never delivered
        for subscriber in subscribers:
            subscriber.undeclare()
    finally:
        bridge.close()
        localizer.close()
        for s in sessions.values():
            s.close()
        chair.close()


def test_config_file_is_merged_under_the_safe_defaults(lab: Path, tmp_path: Path) -> None:
    config = session_config(config_file=CONFIGS / "remote.json5", connect=["tls/localhost:1"])
    assert config.get_json("connect/endpoints") == '["tls/localhost:1"]'
    assert config.get_json("listen/endpoints") == "[]"
    assert config.get_json("mode") == '"peer"'
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert '"certs/ca.pem"' in config.get_json("transport/link/tls/root_ca_certificate")
    chair = session_config(config_file=lab / "chair.json5")
    assert chair.get_json("listen/endpoints") == '["tls/0.0.0.0:7447"]'
    scouting = tmp_path / "scouting.json5"
    scouting.write_text("{ scouting: { multicast: { enabled: true } } }")
    with pytest.raises(ConfigError, match=r"scouting\.json5: scouting\.multicast\.enabled"):
        session_config(config_file=scouting)
    typo = tmp_path / "typo.json5"
    typo.write_text("{ transprot: {} }")
    with pytest.raises(ConfigError, match=r"typo\.json5: not a valid Zenoh configuration"):
        session_config(config_file=typo)
    with pytest.raises(ConfigError, match="not found"):
        session_config(config_file=tmp_path / "absent.json5")


def test_monitor_sees_the_rmw_zenoh_graph_and_no_one_else(lab: Path) -> None:
    """With ``--zenoh-ros2 rmw_zenoh`` the chair's liveliness tokens (rmw_zenoh's graph: what
    ``ros2 topic list`` shows) reach the monitor, and only the monitor."""
    port = free_port()
    chair = open_session(listen=[f"tls/127.0.0.1:{port}"], config_file=lab / "chair.json5")
    ros2 = Ros2Publisher(chair, layout=Ros2Layout.RMW_ZENOH, namespace="chair1")
    sessions = {name: _remote(lab, name, (port,)) for name in ("monitor", "lidar", "intruder")}
    odometry = PoseEstimate(10**9, "wheel-odometry", "odom", Status.OK, Pose2D(1.0, 2.0, 0.3))
    graph: dict[str, set[str]] = {name: set() for name in sessions}

    def query() -> None:
        ros2.publish_odometry(odometry)
        for name, s in sessions.items():
            graph[name] = {str(r.ok.key_expr) for r in s.liveliness().get("@ros2_lv/0/**") if r.ok}

    announced: dict[str, set[str]] = {name: set() for name in sessions}  # as rmw_zenoh follows it
    watchers = [
        s.liveliness().declare_subscriber(
            "@ros2_lv/0/**",
            lambda sample, n=name: announced[n].add(str(sample.key_expr)),
            history=True,
        )
        for name, s in sessions.items()
    ]
    try:
        assert wait_until(lambda: len(graph["monitor"]) == 3, query, timeout_s=10.0), graph
        assert {k.split("/")[5] for k in graph["monitor"]} == {"NN", "MP"}
        assert wait_until(lambda: announced["monitor"] >= graph["monitor"], lambda: None)
        assert not graph["lidar"] and not graph["intruder"]
        assert not announced["lidar"] and not announced["intruder"]
    finally:
        for watcher in watchers:
            watcher.undeclare()
        ros2.close()
        for s in sessions.values():
            s.close()
        chair.close()
