"""The import contracts of pyproject.toml cover every core module and every room, so a module
added later is checked by `lint-imports` (run by .ci/run) without anyone remembering to list it."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

PROJECT_ROOT = Path(__file__).resolve().parents[3]
PACKAGE = PROJECT_ROOT / "robotstack"
NOT_CORE = {"__init__", "__main__"}  # see the comment on the core contract


def _contracts() -> dict[str, dict[str, Any]]:
    config = tomllib.loads((PROJECT_ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    contracts = config["tool"]["importlinter"]["contracts"]
    return {contract["name"]: contract for contract in contracts}


def test_core_contract_lists_every_top_level_module() -> None:
    core = _contracts()["Core imports no room"]
    modules = {f"robotstack.{p.stem}" for p in PACKAGE.glob("*.py") if p.stem not in NOT_CORE}
    assert set(core["source_modules"]) == modules


def test_core_contract_forbids_every_room() -> None:
    core = _contracts()["Core imports no room"]
    rooms = {f"robotstack.{p.parent.name}" for p in PACKAGE.glob("*/__init__.py")}
    assert set(core["forbidden_modules"]) == rooms


def test_every_room_has_a_contract_of_its_own() -> None:
    sources = {m for c in _contracts().values() for m in c.get("source_modules", [])}
    rooms = {f"robotstack.{p.parent.name}" for p in PACKAGE.glob("*/__init__.py")}
    assert rooms - {"robotstack.cli"} <= sources  # the CLI may import everything


def test_type_checking_imports_are_checked() -> None:
    for contract in _contracts().values():
        assert not contract.get("exclude_type_checking_imports", False), contract["name"]
