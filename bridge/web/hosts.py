"""Which ``Host`` headers the web view answers: its own names, never another site's.

Why: a page on any web site can make the operator's browser talk to ``127.0.0.1:PORT`` through
a name of its own that it re-points there (DNS rebinding). The browser then counts the answers
as that site's and lets its script read ``/api/state``; the one thing such a request cannot hide
is the ``Host`` header, which names the attacker's domain. So the server answers only requests
addressed to it by a name the operator could have typed:

- the address it was given with ``--web`` (an IP literal, IPv6 in brackets, or a host name),
  with the bound port;
- the IP literal of the local address the connection arrived on (what ``http://IP:PORT/`` sends,
  also when bound to a wildcard such as ``0.0.0.0``);
- ``localhost`` when bound to loopback (or reached over it);
- this machine's host name (``platform.node()``, what ``hostname`` prints) when bound to a
  wildcard address, where the operator asked for every way in.

The port must be the bound one (no port means 80, as the browser omits it there). Pure: the
caller gives the header and the connection's local address.
"""

from __future__ import annotations

import ipaddress
import platform
from dataclasses import dataclass

#: The port a browser leaves out of ``Host`` for ``http://``.
HTTP_DEFAULT_PORT = 80


def _ip(text: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    """`text` as an IP address (IPv4-mapped IPv6 as its IPv4 address), None for a name."""
    try:
        address = ipaddress.ip_address(text)
    except ValueError:
        return None
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        return address.ipv4_mapped
    return address


def _name(host: str) -> str:
    """A host's comparable form: an IP literal normalised (``0:0::1`` is ``::1``), a name lowercased
    without its root dot (``LOCALHOST.`` is ``localhost``)."""
    address = _ip(host)
    return str(address) if address is not None else host.lower().removesuffix(".")


def split_host_header(value: str) -> tuple[str, int] | None:
    """``name[:port]`` or ``[IPv6][:port]`` -> (comparable name, port); None when malformed."""
    value = value.strip()
    if value.startswith("["):
        close = value.find("]")
        if close < 0:
            return None
        host, rest = value[1:close], value[close + 1 :]
        if _ip(host) is None or not isinstance(ipaddress.ip_address(host), ipaddress.IPv6Address):
            return None
        if rest and not rest.startswith(":"):
            return None
        port_text = rest[1:] if rest else None
    elif value.count(":") == 1:
        host, port_text = value.split(":")
    elif ":" in value:  # an IPv6 literal without brackets is not a valid Host
        return None
    else:
        host, port_text = value, None
    if not host:
        return None
    if port_text is None:
        return _name(host), HTTP_DEFAULT_PORT
    if not port_text.isdigit() or not 0 < int(port_text) <= 65535:
        return None
    return _name(host), int(port_text)


@dataclass(frozen=True)
class HostCheck:
    """The names a server bound to `host`:`port` answers to (see the module docstring)."""

    host: str
    """The ``--web`` host as given (IP literal without brackets, or a name)."""
    port: int
    """The bound port (the system's choice when 0 was asked for)."""
    machine_name: str = ""
    """This machine's host name, accepted on a wildcard bind only; empty: none."""

    @classmethod
    def bound(cls, host: str, port: int) -> HostCheck:
        """The check for a server listening on `host`:`port` of this machine."""
        return cls(host=host, port=port, machine_name=platform.node())

    @property
    def _bound_ip(self) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
        return _ip(self.host)

    def names(self, local_ip: str | None) -> frozenset[str]:
        """Every comparable name accepted on a connection whose local address is `local_ip`."""
        names = {_name(self.host)}
        bound, local = self._bound_ip, _ip(local_ip) if local_ip else None
        if local is not None:
            names.add(str(local))
        if (
            _name(self.host) == "localhost"
            or (bound is not None and bound.is_loopback)
            or (local is not None and local.is_loopback)
        ):
            names.add("localhost")
        if bound is not None and bound.is_unspecified and self.machine_name:
            names.add(_name(self.machine_name))
        return frozenset(names)

    def accepts(self, header: str | None, local_ip: str | None) -> bool:
        """True when ``Host: header`` names this server (None, a missing header: False)."""
        if header is None:
            return False
        parsed = split_host_header(header)
        if parsed is None:
            return False
        name, port = parsed
        return port == self.port and name in self.names(local_ip)


__all__ = ["HostCheck", "split_host_header", "HTTP_DEFAULT_PORT"]
