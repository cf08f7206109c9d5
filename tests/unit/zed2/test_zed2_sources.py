"""The zed2 source spec: parameters, and a device path used as given (no USB-id checks)."""

from __future__ import annotations

from pathlib import Path

import pytest

from robotstack.clock import ManualClock, MonotonicClock
from robotstack.drivers.zed2.capture import CaptureError
from robotstack.drivers.zed2.live import LiveStereoSource
from robotstack.errors import ConfigError, InputError
from robotstack.sources import open_source


def test_explicit_device_path_bypasses_discovery(tmp_path: Path, conf_path: Path) -> None:
    missing = tmp_path / "video9"
    source = open_source(
        f"zed2:{missing}?mode=VGA&fps=100&calib={conf_path}&give_up_s=0.3", clock=MonotonicClock()
    )
    assert isinstance(source, LiveStereoSource)
    assert source.loop.settings.width == 1344 and source.loop.settings.fps == 100
    assert source.calibration.width == 672
    try:
        with pytest.raises(CaptureError, match=rf"no frame for .*{missing}: cannot open"):
            source.read()
    finally:
        source.close()
    assert source.read() is None


def test_spec_parameters_are_checked(conf_path: Path) -> None:
    clock = ManualClock()
    with pytest.raises(ConfigError, match="HD720 does not run at 25 fps"):
        open_source(f"zed2:/dev/video0?fps=25&calib={conf_path}", clock=clock)
    with pytest.raises(InputError, match="snap: expected 0/1"):
        open_source(f"zed2:/dev/video0?snap=maybe&calib={conf_path}", clock=clock)
    with pytest.raises(InputError, match="give_up_s: must be > 0"):
        open_source(f"zed2:/dev/video0?give_up_s=0&calib={conf_path}", clock=clock)
    with pytest.raises(InputError, match="stale_s: must be finite"):
        open_source(f"zed2:/dev/video0?stale_s=inf&calib={conf_path}", clock=clock)
    with pytest.raises(InputError, match="unknown parameter"):
        open_source("zed2:/dev/video0?resolution=HD720", clock=clock)
    with pytest.raises(InputError, match="no calibration"):
        open_source("zed2:/dev/video0", clock=clock)


def test_snap_takes_the_nearest_rate(conf_path: Path) -> None:
    source = open_source(
        f"zed2:/dev/null?mode=HD2K&fps=30&snap=1&calib={conf_path}", clock=ManualClock()
    )
    assert isinstance(source, LiveStereoSource)
    assert source.loop.settings.fps == 15 and source.calibration.width == 2208
    source.close()
