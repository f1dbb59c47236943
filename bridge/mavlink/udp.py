"""The one rule of a `udpin:` link that is the socket's, not pymavlink's: its port must be free."""

from __future__ import annotations

import socket

from bridge.errors import ConfigError

__all__ = ["check_udp_port_free"]


def check_udp_port_free(url: str) -> None:
    """Refuse a `udpin:` port somebody already listens on.

    pymavlink binds with SO_REUSEADDR, with which Linux lets a second listener share the port
    silently (and the two then split the vehicle's traffic); a probe bind without it fails.
    """
    parts = url.split(":")
    if len(parts) != 3 or parts[0] not in ("udpin", "udp"):
        return
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((parts[1], int(parts[2])))
    except OSError as exc:
        raise ConfigError(
            url,
            f"UDP port {parts[2]} is already in use ({exc.strerror}): another "
            "planner, GCS or MAVProxy is listening there",
        ) from None
    finally:
        probe.close()
