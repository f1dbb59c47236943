"""The `swarmcover` console script.

Subcommands live in `bridge.apps.commands.*`, each module registering its commands on the one
Typer app. Errors raised on purpose (`SwarmcoverError`) become a one-line message on
stderr and an exit status: 2 for configuration and usage errors, 1 for a mission stopped
by a refusal or a failed check. No traceback reaches an operator for those.
"""

from __future__ import annotations

import importlib
import sys

import typer

from bridge.errors import EXIT_MISSION_FAILED, EXIT_USAGE, ConfigError, SwarmcoverError

#: Command modules, in the order their commands appear in `--help`.
COMMAND_MODULES = (
    "bridge.apps.commands.offline",  # validate, simulate, montecarlo
    "bridge.apps.commands.flight",  # fly, demo
    "bridge.apps.commands.sitl_cmd",  # sitl
    "bridge.apps.commands.bench",  # bench
    "bridge.apps.commands.faults",  # faults
)


def build_app() -> typer.Typer:
    """Build the Typer app with every available command module registered."""
    app = typer.Typer(
        name="swarmcover",
        help="Collision-free coverage for non-cooperating UAV swarms over MAVLink/PX4.",
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
    )

    @app.callback()
    def _root() -> None:
        """Collision-free coverage for non-cooperating UAV swarms over MAVLink/PX4."""

    @app.command("version")
    def version() -> None:
        """Print the swarmcover version."""
        from importlib.metadata import version as dist_version

        typer.echo(f"swarmcover {dist_version('swarmcover')}")

    for module_name in COMMAND_MODULES:
        # Every listed module must import: a missing one is a broken install, never a command
        # quietly absent from the CLI.
        importlib.import_module(module_name).register(app)
    return app


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status (also used by tests in-process)."""
    app = build_app()
    try:
        app(args=argv, prog_name="swarmcover", standalone_mode=False)
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        return EXIT_USAGE
    except SwarmcoverError as exc:
        typer.echo(f"error: {exc}", err=True)
        return EXIT_MISSION_FAILED
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except typer.Abort:
        typer.echo("aborted", err=True)
        return 130
    except Exception as exc:
        # Click's usage errors arrive here in non-standalone mode. Typer vendors its own
        # copy of Click, so match on the interface rather than on a class.
        if hasattr(exc, "show") and hasattr(exc, "exit_code"):
            exc.show()
            return int(exc.exit_code)
        raise
    return 0


if __name__ == "__main__":
    sys.exit(main())
