"""Output files of a command: checked before the work starts, never overwritten by accident.

The rule: a command refuses an output file that already exists unless ``--force`` is given, and
it checks every output's directory (existing, or creatable under a writable ancestor) before
a long computation. Writers write to a temporary name in the same directory and rename it into
place (:func:`robotstack.tum.write_tum`, :func:`robotstack.localizers.visual.mapfile.save_map`),
so an interrupted command leaves the old file or none, never half a file.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import click


def check_outputs(outputs: Mapping[str, Path | None], *, force: bool) -> None:
    """Refuse (``click.BadParameter`` naming the option: exit status 2) an output that exists
    (unless ``force``), is a directory, names the same file as another output, or lies in a
    directory that cannot be created or written. ``outputs``: option name → path (``None``:
    option not given)."""
    seen: dict[Path, str] = {}
    for option, path in outputs.items():
        if path is None:
            continue
        resolved = path.resolve()
        if resolved in seen:
            raise click.BadParameter(f"{path} is also {seen[resolved]}", param_hint=option)
        seen[resolved] = option
        if path.is_dir():
            raise click.BadParameter(f"{path} is a directory", param_hint=option)
        if path.exists() and not force:
            raise click.BadParameter(
                f"{path} exists (pass --force to overwrite it)", param_hint=option
            )
        ancestor = resolved.parent
        while not ancestor.exists():
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            raise click.BadParameter(f"{ancestor} is not a directory", param_hint=option)
        if not os.access(ancestor, os.W_OK | os.X_OK):
            raise click.BadParameter(f"cannot write in {ancestor}", param_hint=option)


def prepare_directory(path: Path) -> None:
    """Create the directory an output goes to (after the work, so a failed command leaves no
    empty directories behind)."""
    path.parent.mkdir(parents=True, exist_ok=True)
