"""The built-in Joy Unit profile with its safety timeouts scaled for the machine running HIL.

Inside ``tools/hil-vm`` Python runs 10-26x slower and stalls for hundreds of milliseconds on a
loaded host, so the profile's 0.2 s feedback watchdog would trip on scheduling alone. The HIL
tests use the built-in ``joyunit-x`` profile with ``command_timeout_s`` and
``feedback_watchdog_s`` multiplied by the timing scale (x1 on a lab PC, so the very profile the
chair uses; x20 in the VM). Everything else (IDs, signals, limits, geometry) is unchanged.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

from robotstack.drivers.joyunit.profile import load_profile

SCALED_KEYS = ("command_timeout_s", "feedback_watchdog_s")


def scaled_profile(directory: Path, scale: float, name: str = "joyunit-x") -> Path:
    """Write ``name``'s TOML (safety timeouts x ``scale``) and its DBC into ``directory``;
    return the TOML's path, for ``load_profile`` and ``--profile``."""
    builtin = load_profile(name)
    text = builtin.source.read_text(encoding="utf-8")
    for key in SCALED_KEYS:
        pattern = re.compile(rf"^({key}\s*=\s*)([0-9.]+)", re.MULTILINE)
        text, found = pattern.subn(lambda m: f"{m.group(1)}{float(m.group(2)) * scale:g}", text)
        if found != 1:
            raise ValueError(f"{builtin.source}: expected one {key} line, found {found}")
    directory.mkdir(parents=True, exist_ok=True)
    shutil.copy(builtin.dbc_path, directory / builtin.dbc_path.name)
    path = directory / f"{name}-hil.toml"
    path.write_text(text, encoding="utf-8")
    return path
