"""Every ``--help`` shows an example whose options the command has; ``robotstack plugins``
fits 80 columns and cuts nothing, even a long load error."""

from __future__ import annotations

import shlex
import textwrap
from collections.abc import Iterator
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from robotstack import plugins as plugin_module
from robotstack.cli.main import cli
from robotstack.plugins import BUILTIN_PLUGIN_MODULES


def _commands() -> Iterator[tuple[list[str], click.Command]]:
    ctx = click.Context(cli)

    def walk(command: click.Command, path: list[str]) -> Iterator[tuple[list[str], click.Command]]:
        yield path, command
        if isinstance(command, click.Group):
            for name in command.list_commands(ctx):
                sub = command.get_command(ctx, name)
                assert sub is not None
                yield from walk(sub, [*path, name])

    return walk(cli, [])


def _examples(help_text: str) -> list[str]:
    """The invocations under ``Example:``/``Examples:`` (continuation lines joined)."""
    _, _, block = help_text.partition("Example")
    block = block.partition(":")[2]
    joined = block.replace("\\\n", " ")
    return [line.strip() for line in joined.splitlines() if line.strip().startswith("robotstack")]


@pytest.mark.parametrize(
    ("path", "command"),
    [pytest.param(p, c, id=" ".join(p) or "robotstack") for p, c in _commands()],
)
def test_every_help_has_an_example_with_real_options(
    path: list[str], command: click.Command
) -> None:
    examples = _examples(command.help or "")
    assert examples, f"robotstack {' '.join(path)} --help has no example"
    ctx = click.Context(cli)
    for example in examples:
        words = shlex.split(example)
        assert words[: len(path) + 1] == ["robotstack", *path], example
        target: click.Command = cli
        for word in words[1:]:  # a group's examples name one of its subcommands
            if not isinstance(target, click.Group) or word not in target.list_commands(ctx):
                break
            sub = target.get_command(ctx, word)
            assert sub is not None
            target = sub
        options = {o for param in target.params for o in (*param.opts, *param.secondary_opts)}
        options.add("--help")
        unknown = {w.partition("=")[0] for w in words if w.startswith("--")} - options
        assert not unknown, f"{example}: no such option {unknown}"


def test_plugins_fits_80_columns_and_shows_a_long_error_in_full(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "rs_broken_plugin.py").write_text(
        textwrap.dedent("""
        raise RuntimeError("this plugin could not find its very long configuration file at "
                           "/opt/lab/robotstack/plugins/broken/configuration/settings.toml")
        """)
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    real = plugin_module.PluginManager
    builtins = {**BUILTIN_PLUGIN_MODULES, "broken-plugin-with-a-long-name": "rs_broken_plugin"}
    monkeypatch.setattr(
        plugin_module, "PluginManager", lambda: real(autoload=False, builtins=builtins)
    )
    result = CliRunner().invoke(cli, ["plugins"], env={"COLUMNS": "80"}, catch_exceptions=False)
    assert result.exit_code == 0
    lines = result.output.splitlines()
    assert max(len(line) for line in lines) <= 80
    assert "…" not in result.output
    assert "register_localizers" in result.output and "visual-sparse-map" in result.output
    flat = " ".join(result.output.split())
    assert "settings.toml" in flat and "broken-plugin-with-a-long-name" in flat
