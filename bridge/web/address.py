"""The `--web` option's value: ``HOST:PORT``, ``:PORT`` or ``PORT`` (the last two on loopback)."""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass

from bridge.errors import ConfigError

#: Where a bare port or ``:PORT`` listens: this machine only.
DEFAULT_WEB_HOST = "127.0.0.1"
OPTION = "--web"


@dataclass(frozen=True)
class WebAddress:
    """Where the web view listens."""

    host: str
    port: int
    """TCP port; 0 lets the system choose a free one (tests)."""

    @property
    def loopback(self) -> bool:
        """True when only this machine can reach it."""
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False

    @property
    def url(self) -> str:
        """The page's address as an operator types it (IPv6 hosts in brackets)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"


def parse_web_address(text: str) -> WebAddress:
    """``8080`` and ``:8080`` -> 127.0.0.1:8080; ``0.0.0.0:8080``, ``[::1]:8080``, ``host:8080`` as
    given. Raises ConfigError naming ``--web`` (exit 2) for anything else."""
    value = text.strip()
    if not value:
        raise ConfigError(OPTION, "is empty; give PORT, :PORT or HOST:PORT (e.g. 127.0.0.1:8080)")
    if value.startswith("["):  # [IPv6]:PORT
        close = value.find("]")
        if close < 0 or value[close + 1 : close + 2] != ":":
            raise ConfigError(OPTION, f"{text!r} is not [IPv6]:PORT (e.g. [::1]:8080)")
        host, port_text = value[1:close], value[close + 2 :]
        _check_ip(host, text)
    elif value.count(":") > 1:
        raise ConfigError(OPTION, f"{text!r}: write an IPv6 address in brackets, [::1]:8080")
    elif ":" in value:
        host, port_text = value.split(":")
        host = host or DEFAULT_WEB_HOST
        _check_host(host, text)
    else:
        host, port_text = DEFAULT_WEB_HOST, value
    return WebAddress(host=host, port=_port(port_text, text))


def _port(port_text: str, text: str) -> int:
    if not port_text.isdigit():
        raise ConfigError(OPTION, f"{text!r}: the port must be a number 0-65535, got {port_text!r}")
    port = int(port_text)
    if not 0 <= port <= 65535:
        raise ConfigError(OPTION, f"{text!r}: the port must be 0-65535 (0: any free one), got {port}")
    return port


def _check_ip(host: str, text: str) -> None:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        raise ConfigError(OPTION, f"{text!r}: {host!r} is not an IP address") from None


def _check_host(host: str, text: str) -> None:
    """An IPv4 address or a host name (letters, digits, dots and hyphens)."""
    try:
        ipaddress.ip_address(host)
        return
    except ValueError:
        pass
    labels = host.split(".")
    if (
        all(
            label
            and len(label) <= 63
            and label.replace("-", "").isalnum()
            and label.isascii()
            and not label.startswith("-")
            for label in labels
        )
        and not host.replace(".", "").isdigit()
    ):
        return
    raise ConfigError(OPTION, f"{text!r}: {host!r} is neither an IP address nor a host name")
