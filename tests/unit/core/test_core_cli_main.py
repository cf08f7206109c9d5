"""The ``robotstack`` entry point: exit statuses and the one-BLAS-thread setting."""

from __future__ import annotations

import click
import pytest
from threadpoolctl import threadpool_info

from robotstack.cli import main as entry


def _run_with(monkeypatch: pytest.MonkeyPatch, command: click.Command) -> int:
    monkeypatch.setattr(entry, "cli", command)
    monkeypatch.setattr("sys.argv", ["robotstack"])
    with pytest.raises(SystemExit) as exit_info:
        entry.main()
    return int(exit_info.value.code or 0)


def test_a_command_that_exits_nonzero_at_run_time_exits_nonzero(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """click returns ``ctx.exit(1)``'s code in ``standalone_mode=False``; main passes it on
    (``navigate`` after a camera failure ended 0 before)."""

    @click.command()
    @click.pass_context
    def failing(ctx: click.Context) -> None:
        ctx.exit(1)

    assert _run_with(monkeypatch, failing) == 1


def test_a_command_that_succeeds_returns(monkeypatch: pytest.MonkeyPatch) -> None:
    @click.command()
    def fine() -> None:
        click.echo("done")

    monkeypatch.setattr(entry, "cli", fine)
    monkeypatch.setattr("sys.argv", ["robotstack"])
    entry.main()  # no SystemExit


def test_blas_runs_on_one_thread() -> None:
    blas = [pool for pool in threadpool_info() if pool["user_api"] == "blas"]
    assert len(blas) >= 2, "numpy's and scipy's OpenBLAS should both be loaded"
    assert all(pool["num_threads"] == 1 for pool in blas)
