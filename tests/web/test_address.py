"""`--web HOST:PORT`: what it accepts, and the errors naming `--web` (exit 2) before anything starts."""

from __future__ import annotations

import logging
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from bridge.apps.cli import main
from bridge.errors import ConfigError
from bridge.web.address import WebAddress, parse_web_address

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "configs" / "paper_example2_geo.yaml"


@pytest.fixture(autouse=True)
def _root_logger_kept() -> Iterator[None]:
    """`main` sets up logging as the CLI does: undo it, so later tests' logs stay theirs."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


@pytest.mark.parametrize(
    ("text", "host", "port"),
    [
        ("8080", "127.0.0.1", 8080),
        (":8080", "127.0.0.1", 8080),
        ("127.0.0.1:8081", "127.0.0.1", 8081),
        ("0.0.0.0:80", "0.0.0.0", 80),
        ("[::1]:8080", "::1", 8080),
        ("localhost:9000", "localhost", 9000),
        ("ops-laptop.local:8080", "ops-laptop.local", 8080),
    ],
)
def test_web_address_defaults_to_loopback_and_takes_a_named_host(text: str, host: str, port: int) -> None:
    assert parse_web_address(text) == WebAddress(host, port)


def test_only_loopback_addresses_count_as_private() -> None:
    assert parse_web_address("8080").loopback and parse_web_address("[::1]:1").loopback
    assert parse_web_address("localhost:1").loopback
    assert not parse_web_address("0.0.0.0:8080").loopback
    assert not parse_web_address("192.168.1.20:8080").loopback
    assert parse_web_address("[::1]:8080").url == "http://[::1]:8080/"


@pytest.mark.parametrize(
    "text",
    [
        "",
        "http://x:80",
        "abc",
        "1:2:3",
        "127.0.0.1:",
        "127.0.0.1:70000",
        ":-1",
        "[::1]8080",
        "[nothost]:80",
        "bad_host:80",
        "999.1.1.1:80",
    ],
)
def test_bad_web_values_raise_a_config_error_naming_the_option(text: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_web_address(text)
    assert info.value.field == "--web"


@pytest.mark.parametrize(
    "argv",
    [
        ["demo", "--web", "nonsense"],
        ["demo", "--web", "127.0.0.1:99999"],
        ["fly", str(MISSION), "--web", "1:2:3"],
        ["fly", str(MISSION), "--swarm", "S1", "--web", "8080"],
    ],
)
def test_cli_refuses_a_bad_web_value_with_exit_2_before_starting(argv: list[str], capsys) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--web" in err


def test_fly_with_the_web_port_taken_exits_2_before_any_swarm_starts(capsys) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        assert main(["fly", str(MISSION), "--no-live", "--web", f"127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    assert "--web" in err and "cannot listen" in err
    assert "web view: http" not in err  # it never said it listens
