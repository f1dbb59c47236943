"""Running a Monte Carlo campaign's runs on an executor: serial, local processes, or Dask.

`planner.montecarlo.run_one(r, seed, setup)` is a pure function of its arguments (each run draws
from its own child of `SeedSequence(seed)`), so the runs may execute in any order, in any process,
on any machine. This module only decides *where* they run and collects the rows:

- ``serial``: in this process, run 0 first;
- ``processes``: a local `concurrent.futures.ProcessPoolExecutor` of `workers` processes;
- ``dask``: a Dask distributed cluster (`distributed.Client(address)`; `client.map` over the run
  indices, `as_completed` for progress). The setup is scattered once to every worker rather than
  pickled into each task.

Whatever the executor, `run_rows` returns the rows sorted by run index, so runs.csv and
summary.json are byte-identical to the serial campaign of the same seed (the tests compare them).

Connecting to a scheduler is separate (`connect_scheduler`) so the command can fail before any
run starts: a malformed address is a `ConfigError` (exit 2), a scheduler that does not answer
within the bounded timeout, or has no worker, a `LinkTimeoutError` (exit 1).
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import as_completed as futures_as_completed
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from bridge.errors import ConfigError, LinkTimeoutError, SwarmcoverError

if TYPE_CHECKING:
    from distributed import Client

    from planner.montecarlo import CampaignSetup

__all__ = [
    "DEFAULT_CONNECT_TIMEOUT_S",
    "SchedulerAddress",
    "parse_scheduler_address",
    "connect_scheduler",
    "run_rows",
    "progress_bar",
]

#: Bounded wait for a Dask scheduler to answer, and then for its first worker (s).
DEFAULT_CONNECT_TIMEOUT_S = 10.0

_ADDRESS = re.compile(r"^(?P<scheme>[a-z]+)://(?P<host>\[[0-9a-fA-F:]+\]|[^:/\s]+):(?P<port>\d+)/?$")

#: Progress callback: `(done, total, row)` after each run completes (completion order).
Progress = Callable[[int, int, dict[str, Any]], None]


@dataclass(frozen=True)
class SchedulerAddress:
    """A Dask scheduler address, checked for form (not for reachability)."""

    scheme: str
    """Transport: ``tcp`` or ``tls``."""
    host: str
    """Host name or IP address."""
    port: int
    """TCP port, 1..65535."""

    def __str__(self) -> str:
        return f"{self.scheme}://{self.host}:{self.port}"


def parse_scheduler_address(text: str, *, field: str = "--scheduler") -> SchedulerAddress:
    """`tcp://HOST:PORT` (or `tls://`) as a `SchedulerAddress`; a `ConfigError` naming `field` otherwise."""
    match = _ADDRESS.match(text.strip())
    if match is None:
        raise ConfigError(field, f"expected tcp://HOST:PORT, got {text!r}")
    scheme = match["scheme"]
    if scheme not in ("tcp", "tls"):
        raise ConfigError(field, f"unsupported transport {scheme!r} in {text!r} (tcp or tls)")
    port = int(match["port"])
    if not 1 <= port <= 65535:
        raise ConfigError(field, f"port must be 1..65535, got {port} in {text!r}")
    return SchedulerAddress(scheme, match["host"], port)


def connect_scheduler(address: str | SchedulerAddress, *, timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S) -> Client:
    """A `distributed.Client` on `address` with at least one worker, or an error within ~2 x `timeout_s`.

    Raises `ConfigError` for a malformed address and `LinkTimeoutError` when the scheduler does
    not answer in `timeout_s`, or answers but has no worker within another `timeout_s`.
    """
    addr = address if isinstance(address, SchedulerAddress) else parse_scheduler_address(address)
    try:
        from distributed import Client
    except ImportError as exc:  # the runtime install leaves Dask out (pyproject: the "cluster" extra)
        raise ConfigError(
            "--scheduler",
            "needs Dask's distributed scheduler client, which is not installed: pip install 'swarmcover[cluster]'",
        ) from exc
    try:
        client = Client(str(addr), timeout=timeout_s, set_as_default=False)
    except (OSError, TimeoutError) as exc:  # distributed raises OSError("Timed out trying to connect ...")
        raise LinkTimeoutError(f"the Dask scheduler at {addr} ({type(exc).__name__})", timeout_s) from None
    try:
        client.wait_for_workers(1, timeout=timeout_s)
    except (OSError, TimeoutError):
        client.close()
        raise LinkTimeoutError(f"a worker on the Dask scheduler at {addr}", timeout_s) from None
    return client


def run_rows(
    setup: CampaignSetup,
    *,
    runs: int,
    seed: int,
    workers: int = 1,
    client: Client | None = None,
    progress: Progress | None = None,
) -> list[dict[str, Any]]:
    """Every run's row, sorted by run index: serially (`workers == 1`), on `workers` local
    processes, or on the Dask cluster behind `client` (then `workers` is ignored).

    The rows do not depend on the executor or on the completion order (see the module docstring).
    A run that raises stops the campaign: the remaining runs are cancelled and the error re-raised.
    """
    if runs < 1:
        raise ConfigError("--runs", f"must be >= 1, got {runs}")
    if workers < 1:
        raise ConfigError("--workers", f"must be >= 1, got {workers}")
    if client is not None:
        rows = _run_dask(client, setup, runs=runs, seed=seed, progress=progress)
    elif workers == 1:
        rows = _run_serial(setup, runs=runs, seed=seed, progress=progress)
    else:
        rows = _run_processes(setup, runs=runs, seed=seed, workers=workers, progress=progress)
    rows.sort(key=lambda row: row["run"])
    if [row["run"] for row in rows] != list(range(runs)):
        raise RuntimeError(f"campaign returned runs {[row['run'] for row in rows]}, expected 0..{runs - 1}")
    return rows


def _run_serial(setup: CampaignSetup, *, runs: int, seed: int, progress: Progress | None) -> list[dict[str, Any]]:
    from planner.montecarlo import run_one

    rows = []
    for r in range(runs):
        rows.append(run_one(r, seed, setup))
        if progress is not None:
            progress(len(rows), runs, rows[-1])
    return rows


def _run_processes(
    setup: CampaignSetup, *, runs: int, seed: int, workers: int, progress: Progress | None
) -> list[dict[str, Any]]:
    from planner.montecarlo import run_one

    rows: list[dict[str, Any]] = []
    from bridge.procs import die_with_parent

    # Workers end with the command even when it is killed outright.
    with ProcessPoolExecutor(max_workers=min(workers, runs), initializer=die_with_parent) as pool:
        futures = {pool.submit(run_one, r, seed, setup): r for r in range(runs)}
        try:
            for fut in futures_as_completed(futures):
                rows.append(_result(fut, futures[fut], "a local worker process"))
                if progress is not None:
                    progress(len(rows), runs, rows[-1])
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise
    return rows


def _run_dask(
    client: Client, setup: CampaignSetup, *, runs: int, seed: int, progress: Progress | None
) -> list[dict[str, Any]]:
    from distributed import as_completed

    from planner.montecarlo import run_one

    # One copy of the setup per worker, not one per task. hash=False and pure=False: fresh keys
    # per campaign, so a second campaign in the same session never meets the keys the first one
    # is releasing (the scheduler would cancel its tasks for lost dependencies).
    setup_future = client.scatter(setup, broadcast=True, hash=False)
    futures = client.map(run_one, range(runs), seed=seed, setup=setup_future, pure=False)
    index = {fut.key: r for r, fut in enumerate(futures)}
    scheduler = client.scheduler  # None only on a client that never connected
    where = f"the Dask cluster at {'?' if scheduler is None else scheduler.address}"
    rows: list[dict[str, Any]] = []
    try:
        # The client's own loop: this client is not the process's default one (set_as_default=False).
        for fut in as_completed(futures, loop=client.loop):
            rows.append(_result(fut, index[fut.key], where))
            if progress is not None:
                progress(len(rows), runs, rows[-1])
    except BaseException:
        client.cancel(futures)
        raise
    finally:
        client.cancel([setup_future])
    return rows


def _result(future: Any, run_index: int, where: str) -> dict[str, Any]:
    """A run's row; a failure that is not already one of ours names the run and where it ran
    (a remote worker without this package, say), instead of a bare traceback."""
    try:
        row: dict[str, Any] = future.result()
        return row
    except SwarmcoverError:
        raise
    except Exception as exc:  # re-raised with the run named
        raise SwarmcoverError(f"run {run_index} failed on {where}: {type(exc).__name__}: {exc}") from exc


def progress_bar(total: int, *, enabled: bool | None = None) -> tuple[Progress, Callable[[], None]]:
    """A tqdm bar on stderr (a terminal only, unless `enabled`) as a `Progress`, and its close."""
    from tqdm import tqdm

    show = sys.stderr.isatty() if enabled is None else enabled
    bar = tqdm(total=total, desc="runs", unit="run", disable=not show, file=sys.stderr)
    collided = 0

    def update(done: int, _total: int, row: dict[str, Any]) -> None:
        nonlocal collided
        collided += row.get("collisions", 0) > 0
        bar.set_postfix(collided=collided, refresh=False)
        bar.update(done - bar.n)

    return update, bar.close
