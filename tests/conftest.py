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


@pytest.fixture(scope="session", autouse=True)
def planner_kernels_compiled() -> None:
    """numba compiles the planner's kernels on their first call (about 30 s for the compiled step
    on a fresh clone; then loaded from its disk cache in about a second). Done once here, before
    any test, so that no flight a test starts in a child process spends its warm-up (and the
    test's timeout) compiling."""
    from planner.algorithm import AvoidanceParams, SwarmParams
    from planner.area import ConvexArea
    from planner.density import UniformDensity
    from planner.warmup import warm_up

    area = ConvexArea.from_vertices([(0.0, 0.0), (40.0, 0.0), (40.0, 40.0), (0.0, 40.0)])
    swarms = [SwarmParams(name=f"S{k}", radius_m=0.5, max_speed_m_s=2.0, gain=1.0) for k in range(2)]
    warm_up(area, density=UniformDensity(), swarms=swarms, params=AvoidanceParams())
