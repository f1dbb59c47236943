"""The runtime install leaves Dask out (pyproject's "cluster" extra): `--scheduler` then says
which extra to install, as a usage error naming the option, before anything runs."""

from __future__ import annotations

import sys

import pytest

from bridge.apps.campaign import connect_scheduler
from bridge.errors import ConfigError


def test_a_scheduler_without_dask_installed_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` raises ImportError
    with pytest.raises(ConfigError) as err:
        connect_scheduler("tcp://127.0.0.1:8786", timeout_s=0.5)
    assert err.value.field == "--scheduler" and "swarmcover[cluster]" in err.value.reason
