"""Every file that can hold a signing key is created 0600, whatever the umask: each manifest
writer (the bridge's `write_manifest`, `demo`'s backend, `swarmcover sitl`, the fault campaign's
case, the simulator's own `write_manifest`), fed a signed mission, on real files in `tmp_path`."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from bridge.backends.builtin import build_manifest, write_manifest
from bridge.mission import MissionPlan, load_and_resolve
from tests.bridge.test_signing_keys import KEY, signed_mission

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def umask_022() -> Iterator[None]:
    """The usual umask, which leaves a plain `open()`'s file readable by everyone (0644)."""
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)


@pytest.fixture
def signed_plan(tmp_path: Path) -> MissionPlan:
    (tmp_path / "mission").mkdir()
    return load_and_resolve(signed_mission(tmp_path / "mission", KEY.hex()))


def mode_of(path: Path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def holds_the_key(path: Path) -> bool:
    return KEY.hex() in path.read_text(encoding="utf-8")


def no_leftovers(folder: Path) -> bool:
    """No temporary file of an atomic write is left beside the manifest."""
    return not [p for p in folder.iterdir() if p.name.endswith(".tmp")]


def test_bridge_manifest_is_0600_and_replaces_an_existing_wider_file(
    tmp_path: Path, signed_plan: MissionPlan, umask_022: None
) -> None:
    path = tmp_path / "out" / "sitl_manifest.json"
    path.parent.mkdir()
    path.write_text("{}\n", encoding="utf-8")
    path.chmod(0o644)  # an earlier run's file, or one another user prepared
    opened_before = path.open(encoding="utf-8")  # a reader holding the old file sees no key
    try:
        assert write_manifest(build_manifest(signed_plan), path) == path
        assert mode_of(path) == 0o600 and holds_the_key(path)
        assert opened_before.read() == "{}\n"
    finally:
        opened_before.close()
    assert no_leftovers(path.parent)


def test_demo_backend_writes_its_manifest_0600(tmp_path: Path, signed_plan: MissionPlan, umask_022: None) -> None:
    from bridge.apps.demo import Backend

    out = tmp_path / "demo"
    out.mkdir()
    Backend(signed_plan, "builtin", out)
    path = out / "sitl_manifest.json"
    assert mode_of(path) == 0o600 and holds_the_key(path)


def test_fault_case_writes_its_manifest_0600(tmp_path: Path, signed_plan: MissionPlan, umask_022: None) -> None:
    from bridge.apps.faults import case_manifest

    out = tmp_path / "case"
    out.mkdir()
    manifest = case_manifest(signed_plan, out, seed=3)
    path = out / "sitl_manifest.json"
    assert mode_of(path) == 0o600 and holds_the_key(path)
    assert json.loads(path.read_text(encoding="utf-8")) == manifest


def test_simulators_own_manifest_writer_is_0600(tmp_path: Path, signed_plan: MissionPlan, umask_022: None) -> None:
    from sitl.manifest import load_manifest, manifest_from_dict
    from sitl.manifest import write_manifest as sitl_write_manifest

    manifest = manifest_from_dict(build_manifest(signed_plan))
    assert manifest.vehicles[0].signing_key_hex == KEY.hex()
    path = tmp_path / "m.json"
    sitl_write_manifest(manifest, path)
    assert mode_of(path) == 0o600 and holds_the_key(path)
    assert load_manifest(path) == manifest
    assert no_leftovers(tmp_path)


def test_swarmcover_sitl_writes_its_manifest_0600_and_the_simulator_reads_it(
    tmp_path: Path, signed_plan: MissionPlan, umask_022: None
) -> None:
    mission = tmp_path / "mission" / "mission.yaml"
    assert mission.exists()
    path = tmp_path / "sitl" / "manifest.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "bridge.apps.cli", "sitl", str(mission), "--manifest-out", str(path), "--no-gcs"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None and proc.stderr is not None
        said = proc.stderr.readline()  # the bridge's line, once the manifest is written
        assert "manifest for 8 vehicles" in said and str(path) in said, said
        assert mode_of(path) == 0o600 and holds_the_key(path)
        ready = ""
        for line in proc.stdout:  # the simulator's vehicles, then its ready line
            if line.startswith("sitl: ready"):
                ready = line
                break
        assert ready and proc.poll() is None, "the simulator did not start from the 0600 manifest"
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=15)
