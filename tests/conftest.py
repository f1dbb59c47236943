"""Shared test helpers: free loopback UDP ports for tests that run real sockets."""

from __future__ import annotations

import os
from collections.abc import Callable

import pytest
from hypothesis import settings

from bridge.apps.netports import free_udp_port_block

# CI runs the property tests on a fixed example sequence (a red CI then means a real change, and
# the failing example is reproducible); a developer's run explores new examples every time.
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("dev", print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


@pytest.fixture
def free_udp_base_port() -> Callable[[int], int]:
    """Factory: `free_udp_base_port(n)` gives a base port with n consecutive free UDP ports."""
    return free_udp_port_block
