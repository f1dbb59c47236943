"""Which `Host` headers the web view answers (`bridge.web.hosts`), without sockets: the bound
address and port, the connection's local IP literal, localhost on loopback, the operator's name;
never a rebinding site's name."""

from __future__ import annotations

import pytest

from bridge.web.hosts import HostCheck, split_host_header


@pytest.mark.parametrize(
    ("header", "parsed"),
    [
        ("127.0.0.1:8080", ("127.0.0.1", 8080)),
        ("LOCALHOST.:8080", ("localhost", 8080)),
        ("[0:0::1]:8080", ("::1", 8080)),
        ("[::ffff:127.0.0.1]:8080", ("127.0.0.1", 8080)),
        ("gcs.local", ("gcs.local", 80)),
        ("[::1]", ("::1", 80)),
        ("::1:8080", None),  # IPv6 without brackets
        ("[127.0.0.1]:8080", None),  # brackets are for IPv6 only
        ("[::1]8080", None),
        ("[::1", None),
        ("host:", None),
        ("host:0", None),
        ("host:65536", None),
        (":8080", None),
        ("", None),
    ],
)
def test_host_header_is_split_into_a_comparable_name_and_a_port(header: str, parsed: tuple[str, int] | None) -> None:
    assert split_host_header(header) == parsed


def test_loopback_bind_answers_its_literal_and_localhost_on_its_port_only() -> None:
    check = HostCheck("127.0.0.1", 8080)
    for ok in ("127.0.0.1:8080", "localhost:8080", "Localhost:8080"):
        assert check.accepts(ok, "127.0.0.1"), ok
    for bad in ("127.0.0.1:8081", "127.0.0.1", "rebind.example:8080", "127.0.0.2:8080", "[::1]:8080", None):
        assert not check.accepts(bad, "127.0.0.1"), bad


def test_ipv6_loopback_bind_answers_the_bracketed_literal() -> None:
    check = HostCheck("::1", 8080)
    assert check.accepts("[::1]:8080", "::1") and check.accepts("localhost:8080", "::1")
    assert not check.accepts("127.0.0.1:8080", "::1") and not check.accepts("[::2]:8080", "::1")


def test_the_operators_host_name_is_answered_and_localhost_is_not_off_loopback() -> None:
    check = HostCheck("gcs-laptop.local", 8080)
    assert check.accepts("GCS-laptop.local:8080", "192.168.1.20")
    assert check.accepts("192.168.1.20:8080", "192.168.1.20")  # typed as the address it resolves to
    assert not check.accepts("localhost:8080", "192.168.1.20")
    assert not check.accepts("gcs-laptop.local.rebind.example:8080", "192.168.1.20")


def test_wildcard_bind_answers_the_address_reached_and_this_machine_only() -> None:
    check = HostCheck("0.0.0.0", 8080, machine_name="fieldbox")
    assert check.accepts("10.0.0.5:8080", "10.0.0.5")
    assert check.accepts("fieldbox:8080", "10.0.0.5")
    assert check.accepts("localhost:8080", "127.0.0.1")  # reached over loopback
    assert check.accepts("127.0.0.1:8080", "::ffff:127.0.0.1")  # a dual-stack socket's IPv4 peer
    assert not check.accepts("10.0.0.6:8080", "10.0.0.5")  # an address of some other machine
    assert not check.accepts("localhost:8080", "10.0.0.5")
    assert not check.accepts("rebind.example:8080", "10.0.0.5")
    assert not HostCheck("10.0.0.5", 8080, machine_name="fieldbox").accepts("fieldbox:8080", "10.0.0.5")
