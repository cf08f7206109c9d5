"""Entry point of the ``robotstack`` command and ``python -m robotstack``."""

from __future__ import annotations

import importlib
import importlib.util
import json
import sys

import click
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from robotstack import __version__
from robotstack.errors import RobotstackError
from robotstack.runtime.blas import single_threaded_blas

HOOK_PREFIX = "robotstack_"
#: Command name -> "module:attribute" of a click command, imported on first use.
LAZY_COMMANDS: dict[str, str] = {
    "select": "robotstack.cli.select:select",
    "scenario": "robotstack.cli.scenario:scenario",
    "joyunit": "robotstack.cli.joyunit:joyunit",
    "odometry": "robotstack.cli.odometry:odometry",
    "zed2": "robotstack.cli.zed2:zed2",
    "sim": "robotstack.cli.sim:sim",
    "map": "robotstack.cli.map:map_group",
    "localize": "robotstack.cli.localize:localize",
    "eval": "robotstack.cli.eval:eval_command",
    "navigate": "robotstack.cli.navigate:navigate",
    "demo": "robotstack.cli.demo:demo",
    "export-bag": "robotstack.cli.export_bag:export_bag",
}


class LazyGroup(click.Group):
    """A click group whose subcommands are imported only when listed in help or invoked."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        present = [name for name in LAZY_COMMANDS if _module_exists(LAZY_COMMANDS[name])]
        return sorted([*super().list_commands(ctx), *present])

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in LAZY_COMMANDS:
            module_name, attribute = LAZY_COMMANDS[cmd_name].split(":")
            module = importlib.import_module(module_name)
            command = getattr(module, attribute)
            assert isinstance(command, click.Command)
            return command
        return super().get_command(ctx, cmd_name)


def _module_exists(target: str) -> bool:
    module_name = target.split(":", maxsplit=1)[0]
    return importlib.util.find_spec(module_name) is not None


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="robotstack")
def cli() -> None:
    """robotstack: control stack for a research powered wheelchair.

    \b
    Examples:
      robotstack demo --quick
      robotstack navigate --config configs/sim.toml --duration 60
      robotstack COMMAND --help
    """


@cli.command()
@click.option("--json", "as_json", is_flag=True, help="Print machine-readable JSON.")
def plugins(as_json: bool) -> None:
    """List loaded plugins, the hooks they implement (less their robotstack_ prefix), the
    localizers they register, and load errors.

    \b
    Examples:
      robotstack plugins
      ROBOTSTACK_LOAD_PLUGINS=aruco robotstack plugins --json
    """
    from robotstack.plugins import PluginManager

    manager = PluginManager()
    localizers = manager.localizer_plugins()
    inputs = manager.input_types()
    infos = manager.plugins()
    if as_json:
        payload = {
            "plugins": [
                {
                    "name": i.name,
                    "version": i.version,
                    "distribution": i.distribution,
                    "builtin": i.builtin,
                    "hooks": i.hooks,
                    "error": i.error,
                }
                for i in infos
            ],
            "localizers": [
                {
                    "name": loc.name,
                    "kind": loc.kind.value,
                    "inputs": list(loc.inputs),
                    "distribution": loc.distribution,
                    "description": loc.description,
                }
                for loc in localizers.values()
            ],
            "inputs": [
                {"name": t.name, "requires": list(t.requires), "description": t.description}
                for t in inputs.values()
            ],
            "registration_errors": manager.registration_errors,
        }
        click.echo(json.dumps(payload, indent=2))
        return
    console = Console()
    table = Table(title="plugins")
    for column in ("name", "version", "distribution", "hooks"):
        table.add_column(column, overflow="fold")
    for i in infos:
        table.add_row(
            escape(i.name) + (" [red](failed)[/red]" if i.error else ""),
            i.version or "-",
            i.distribution or "-",
            "\n".join(hook.removeprefix(HOOK_PREFIX) for hook in i.hooks) or "-",
        )
    console.print(table)
    loc_table = Table(title="localizers")
    for column in ("name", "kind", "inputs", "distribution"):
        loc_table.add_column(column, overflow="fold")
    for loc in localizers.values():
        loc_table.add_row(
            escape(loc.name), loc.kind.value, "\n".join(loc.inputs), loc.distribution or "-"
        )
    console.print(loc_table)
    # errors below the tables, wrapped to the terminal: a column would cut them
    for i in infos:
        if i.error:
            console.print(f"[red]plugin {escape(i.name)} failed:[/red] {escape(i.error)}")
    for message in manager.registration_errors:
        console.print(f"[red]registration error:[/red] {escape(message)}")


def main() -> None:
    """Run the CLI; a :class:`RobotstackError` becomes a one-line message and exit status 2.

    With ``standalone_mode=False`` click returns the code of a ``ctx.exit(code)`` instead of
    exiting; it is passed on, so a command that failed at run time exits nonzero."""
    single_threaded_blas()
    try:
        code = cli(standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        sys.exit(130)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except RobotstackError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    if isinstance(code, int) and code != 0:
        sys.exit(code)
