from __future__ import annotations

from pathlib import Path

import pytest

from robotstack.config import ConfigView, env_overrides, load_layered, load_toml, merge
from robotstack.errors import ConfigError


def test_layers_in_order(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text('[can]\nchannel = "can1"\nbitrate = 500000\n[selector]\nwindow = 50\n')
    view = load_layered(
        defaults={"can": {"channel": "can0", "interface": "socketcan"}, "selector": {"alpha": 0.2}},
        path=path,
        environ={
            "ROBOTSTACK_CAN__CHANNEL": "vcan0",
            "ROBOTSTACK_SELECTOR__ALPHA": "0.5",
            "ROBOTSTACK_LOAD_PLUGINS": "x",
            "HOME": "/root",
        },
        flags={"selector": {"window": 10}},
    )
    can = view.table("can")
    assert can.get_str("channel") == "vcan0"
    assert can.get_str("interface") == "socketcan"
    assert can.get_int("bitrate") == 500000
    assert view.table("selector").get_float("alpha") == 0.5
    assert view.table("selector").get_int("window") == 10
    assert "load_plugins" not in view.data


def test_errors_name_file_and_key(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text('[can]\nbitrate = "fast"\n[limits]\nmax_v_m_s = -1.0\n')
    view = ConfigView(load_toml(path), source=str(path))
    with pytest.raises(ConfigError, match=r"robot\.toml: can\.bitrate: must be an integer"):
        view.table("can").get_int("bitrate")
    with pytest.raises(ConfigError, match=r"limits\.max_v_m_s: must be > 0"):
        view.table("limits").get_float("max_v_m_s", positive=True)
    with pytest.raises(ConfigError, match=r"limits\.typo: unknown key"):
        ConfigView({"typo": 1}, source="f", prefix="limits").check_known({"max_v_m_s"})
    with pytest.raises(ConfigError, match="missing"):
        view.table("can").get_str("channel")


def test_bad_toml_names_file(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text("[can\n")
    with pytest.raises(ConfigError, match=r"broken\.toml: not valid TOML"):
        load_toml(path)


def test_toml_that_is_not_utf8_names_file_and_offset(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes('[robot]\nname = "Rollstuhl Gr\u00fcn"\n'.encode("latin-1"))
    message = r"latin1\.toml: not UTF-8 text \(byte 0xfc at offset 28\)"
    with pytest.raises(ConfigError, match=message):
        load_toml(path)


def test_toml_with_a_utf8_byte_order_mark_loads(tmp_path: Path) -> None:
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + '[robot]\nname = "Gr\u00fcn"\n'.encode())
    assert load_toml(path) == {"robot": {"name": "Gr\u00fcn"}}


def test_merge_is_deep_and_does_not_alias() -> None:
    base = {"a": {"b": 1, "c": [1]}}
    out = merge(base, {"a": {"b": 2}})
    out["a"]["c"].append(2)
    assert base == {"a": {"b": 1, "c": [1]}}
    assert out["a"]["b"] == 2


def test_env_values_parse_as_toml_or_text() -> None:
    layer = env_overrides(
        {"ROBOTSTACK_X__ON": "true", "ROBOTSTACK_X__NAME": "can0", "ROBOTSTACK_X__RATE": "50"}
    )
    assert layer == {"x": {"on": True, "name": "can0", "rate": 50}}


def test_bool_is_not_a_number() -> None:
    view = ConfigView({"w": True}, source="f")
    with pytest.raises(ConfigError):
        view.get_int("w")
    with pytest.raises(ConfigError):
        view.get_float("w")


def test_errors_name_the_variable_or_flag_that_set_the_key(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text("[can]\nbitrate = 500000\nchannel = 'can0'\n[can.filter]\nid = 1\n")
    environ = {"ROBOTSTACK_CAN__BITRATE": "fast", "ROBOTSTACK_CAN__FILTER": "{ id = 'x' }"}
    flags = {"can": {"channel": 3}, "selector": {"window": 0}}
    view = load_layered(
        defaults={"can": {"interface": 7}},
        path=path,
        environ=environ,
        flags=flags,
        flag_names={"selector.window": "--window"},
    )
    can = view.table("can")
    cases = {
        "ROBOTSTACK_CAN__BITRATE: can.bitrate": lambda: can.get_int("bitrate"),
        "ROBOTSTACK_CAN__FILTER: can.filter.id": lambda: can.table("filter").get_int("id"),
        "--set: can.channel": lambda: can.get_str("channel"),
        "--window: selector.window": lambda: view.table("selector").get_int("window", min=1),
        f"{path}: can.interface": lambda: can.get_str("interface"),  # defaults: under the file
    }
    for where, read in cases.items():
        with pytest.raises(ConfigError) as info:
            read()
        assert str(info.value).startswith(f"{where}: "), str(info.value)
