"""`demo`, `sitl` and `faults` take `--autopilot`, `--px4` and `--ardupilot` alike: one definition each."""

from __future__ import annotations

from typing import Any

import pytest
import typer

from bridge.apps.cli import build_app

COMMANDS = ("demo", "sitl", "faults")


def _params(command: str) -> dict[str, Any]:
    """The Click parameters of one subcommand, by name (Typer's vendored Click objects)."""
    group: Any = typer.main.get_command(build_app())
    return {param.name: param for param in group.commands[command].params}


@pytest.mark.parametrize("option", ["px4", "ardupilot"])
def test_sitl_path_options_read_the_same_in_every_command(option: str) -> None:
    params = [_params(command)[option] for command in COMMANDS]
    assert {(tuple(p.opts), p.help, p.default, p.show_default) for p in params} == {
        ((f"--{option}",), params[0].help, None, False)
    }


def test_autopilot_option_defaults_to_builtin_and_names_every_kind() -> None:
    for command in COMMANDS:
        param = _params(command)["autopilot"]
        assert param.opts == ["--autopilot"] and param.default == "builtin"
        assert all(kind in param.help for kind in ("builtin", "px4", "ardupilot"))
