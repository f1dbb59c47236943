"""Monte Carlo campaigns on local processes and on a Dask distributed cluster give the serial rows.

A real `distributed.LocalCluster` (two worker processes on 127.0.0.1) runs the campaigns; one
test also starts `dask scheduler` and `dask worker` as separate processes. The comparisons are
byte-for-byte on runs.csv and summary.json, against the serial campaign of the same seed.
"""

from __future__ import annotations

import dataclasses
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bridge.apps.campaign import parse_scheduler_address, run_rows
from bridge.apps.cli import main
from bridge.apps.commands.offline import _campaign_setup
from bridge.errors import ConfigError
from bridge.mission import load_and_resolve
from planner.errors import PlannerInputError
from tests.support.config_helpers import paper_mission, write_yaml

distributed = pytest.importorskip("distributed")

RUNS = 5
MAX_STEPS = 15


@pytest.fixture(scope="module")
def cluster() -> Iterator[distributed.LocalCluster]:
    # dashboard_address ":0": any free port on the host (127.0.0.1); None still took 8787 here,
    # which clashes with any other cluster on the machine.
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=":0",
        silence_logs=40,
    ) as local:
        yield local


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> Path:
    m = paper_mission()
    m["control"]["max_steps"] = MAX_STEPS
    return write_yaml(tmp_path_factory.mktemp("mission"), m)


def _campaign(out: Path, mission: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> tuple[bytes, bytes]:
    code = main(["montecarlo", str(mission), "--runs", str(RUNS), "--seed", "3", "--out", str(out), *extra])
    _, err = capsys.readouterr()
    assert code == 0, err
    return (out / "runs.csv").read_bytes(), (out / "summary.json").read_bytes()


@pytest.fixture(scope="module")
def serial(mission: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, bytes]:
    out = tmp_path_factory.mktemp("serial")
    assert main(["montecarlo", str(mission), "--runs", str(RUNS), "--seed", "3", "--out", str(out)]) == 0
    return (out / "runs.csv").read_bytes(), (out / "summary.json").read_bytes()


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_dask_campaign_files_equal_the_serial_files(
    cluster: distributed.LocalCluster,
    mission: Path,
    serial: tuple[bytes, bytes],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    runs_csv, summary_json = _campaign(tmp_path / "dask", mission, capsys, "--scheduler", cluster.scheduler_address)
    assert runs_csv.count(b"\n") == RUNS + 1
    assert runs_csv == serial[0]
    assert summary_json == serial[1]


def test_local_process_campaign_files_equal_the_serial_files(
    mission: Path,
    serial: tuple[bytes, bytes],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert _campaign(tmp_path / "procs", mission, capsys, "--workers", "2") == serial


def test_rows_do_not_depend_on_worker_history_or_completion_order(
    cluster: distributed.LocalCluster,
    mission: Path,
) -> None:
    setup = _campaign_setup(load_and_resolve(mission), max_steps=MAX_STEPS, baseline=False)
    expected = run_rows(setup, runs=RUNS, seed=9)
    seen: list[int] = []
    with distributed.Client(cluster.scheduler_address, set_as_default=False) as client:
        # Twice on the same (now warm) workers: nothing a run leaves behind changes the next one.
        for _ in range(2):
            seen.clear()
            got = run_rows(
                setup, runs=RUNS, seed=9, client=client, progress=lambda done, total, row: seen.append(row["run"])
            )
            assert got == expected
            assert sorted(seen) == list(range(RUNS))
    assert [r["run"] for r in expected] == list(range(RUNS))
    # A different seed gives different starts, so the equality above is not vacuous.
    assert run_rows(setup, runs=2, seed=10)[0]["total_final_cost"] != expected[0]["total_final_cost"]


def test_a_failing_run_on_the_cluster_stops_the_campaign_with_its_error(
    cluster: distributed.LocalCluster,
    tmp_path: Path,
) -> None:
    m = paper_mission()
    # Four discs of radius 0.2 m cannot be 0.4 m apart in a 0.3 m square: every run's draw fails.
    m["swarms"][0]["start_region_enu_m"] = [[1.5, 0.5], [1.8, 0.5], [1.8, 0.8], [1.5, 0.8]]
    setup = _campaign_setup(load_and_resolve(write_yaml(tmp_path, m)), max_steps=5, baseline=False)
    setup = dataclasses.replace(setup, tries_per_vehicle=64, max_attempts=2)
    with distributed.Client(cluster.scheduler_address, set_as_default=False) as client:
        with pytest.raises(PlannerInputError, match="cannot fit the starts of swarm 'S1'"):
            run_rows(setup, runs=3, seed=0, client=client)


@pytest.mark.parametrize(
    "address", ["127.0.0.1:8786", "http://127.0.0.1:8786", "tcp://127.0.0.1", "tcp://127.0.0.1:99999", "tcp://:8786"]
)
def test_malformed_scheduler_address_exits_2_before_any_run(
    address: str,
    mission: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "bad"
    code = main(["montecarlo", str(mission), "--runs", "2", "--out", str(out), "--scheduler", address])
    _, err = capsys.readouterr()
    assert code == 2
    assert "--scheduler" in err and address in err
    assert not (out / "runs.csv").exists()


def test_parse_scheduler_address_keeps_host_and_port() -> None:
    addr = parse_scheduler_address("tcp://127.0.0.1:8786")
    assert (addr.scheme, addr.host, addr.port) == ("tcp", "127.0.0.1", 8786)
    assert str(addr) == "tcp://127.0.0.1:8786"
    with pytest.raises(ConfigError):
        parse_scheduler_address("tcp://127.0.0.1:0")


def test_unreachable_scheduler_exits_1_within_the_timeout(
    mission: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "nobody"
    port = _free_tcp_port()  # nothing listens there
    t0 = time.monotonic()
    code = main(
        [
            "montecarlo",
            str(mission),
            "--runs",
            "2",
            "--out",
            str(out),
            "--scheduler",
            f"tcp://127.0.0.1:{port}",
            "--connect-timeout",
            "1",
        ]
    )
    elapsed_s = time.monotonic() - t0
    _, err = capsys.readouterr()
    assert code == 1
    assert f"tcp://127.0.0.1:{port}" in err and "1.0 s" in err
    assert not (out / "runs.csv").exists()
    # Bounded: the timeout plus the mission load, far from distributed's 30 s default.
    assert elapsed_s < 15.0


def test_workers_and_scheduler_together_is_a_usage_error(
    mission: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    code = main(
        [
            "montecarlo",
            str(mission),
            "--runs",
            "2",
            "--out",
            str(tmp_path / "x"),
            "--workers",
            "2",
            "--scheduler",
            "tcp://127.0.0.1:8786",
        ]
    )
    _, err = capsys.readouterr()
    assert code == 2 and "--workers" in err


def test_campaign_on_dask_scheduler_and_worker_subprocesses(
    mission: Path,
    serial: tuple[bytes, bytes],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """`dask scheduler` and `dask worker` as their own processes, as a real cluster runs them."""
    dask_cli = shutil.which("dask", path=str(Path(sys.executable).parent))
    if dask_cli is None:
        pytest.skip("the dask command-line tool is not installed")
    port = _free_tcp_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = (tmp_path / "scheduler.log").open("wb"), (tmp_path / "worker.log").open("wb")
    scheduler = subprocess.Popen(
        [dask_cli, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
        stdout=logs[0],
        stderr=subprocess.STDOUT,
    )
    worker = subprocess.Popen(
        [dask_cli, "worker", address, "--nworkers", "2", "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard"],
        stdout=logs[1],
        stderr=subprocess.STDOUT,
    )
    try:
        assert _campaign(tmp_path / "sub", mission, capsys, "--scheduler", address, "--connect-timeout", "30") == serial
    finally:
        for proc in (worker, scheduler):
            proc.terminate()
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
        for log in logs:
            log.close()
