"""How long `fly` and `demo` take to stop once asked, flying the built-in simulator, on a loaded machine.

Cases (the shipped Example 2, 8 vehicles on free ports, flown at 5 m):

- `fly`: `swarmcover sitl MISSION` and `swarmcover fly MISSION` (one planner process per swarm);
  once flying, a random 0-2 s later, one SIGTERM to `fly`: timed until `fly` and its planners
  have exited (no landing: every swarm holds and stops).
- `demo`: `swarmcover demo MISSION`; once flying, SIGINT (every swarm holds and lands), 1 s later
  SIGINT again (stop now): timed from the second signal until the simulator and the planners
  have exited (the report is written after that and not timed).

`--load K` runs K busy loops meanwhile (the machine has 2 cores). Prints min / median / max per
case and the runs over `--bound-s`. `--repo` times another checkout (e.g. a `git worktree` of an
older commit) with this interpreter.

    python -m benchmarks.bench_fly_stop --runs 10 --load 2
    python -m benchmarks.bench_fly_stop --runs 10 --load 2 --repo /path/to/older/checkout
"""

from __future__ import annotations

import argparse
import multiprocessing
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import yaml

from bridge.apps.netports import free_udp_port_block
from benchmarks.bench_sigint_stop import _busy

REPO = Path(__file__).resolve().parents[1]
MISSION = "configs/paper_example2_geo.yaml"


def _mission(repo: Path, folder: Path) -> Path:
    data = yaml.safe_load((repo / MISSION).read_text(encoding="utf-8"))
    base = free_udp_port_block(sum(len(s["vehicles"]) for s in data["swarms"]))
    i = 0
    for swarm in data["swarms"]:
        swarm["altitude_m"] = 5.0
        for vehicle in swarm["vehicles"]:
            vehicle["url"] = f"udpin:127.0.0.1:{base + i}"
            i += 1
    path = folder / "mission.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


class _Lines:
    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.lines: list[str] = []
        self.cond = threading.Condition()
        threading.Thread(target=self._read, args=(proc,), daemon=True).start()

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            with self.cond:
                self.lines.append(line)
                self.cond.notify_all()

    def wait_for(self, *texts: str, timeout_s: float = 180.0) -> None:
        deadline_s = time.monotonic() + timeout_s
        with self.cond:
            while not any(t in line for line in self.lines for t in texts):
                if not self.cond.wait(max(0.0, deadline_s - time.monotonic())):
                    raise TimeoutError(f"none of {texts} printed within {timeout_s} s")


def _start(repo: Path, *args: str) -> tuple[subprocess.Popen[str], _Lines]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "bridge.apps.cli", *args],
        cwd=repo,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    return proc, _Lines(proc)


def _timed_exit(procs: list[psutil.Process], timeout_s: float) -> float | None:
    t0 = time.monotonic()
    _, alive = psutil.wait_procs(procs, timeout=timeout_s)
    return None if alive else time.monotonic() - t0


def _end(*procs: subprocess.Popen[str] | None) -> None:
    for p in procs:
        if p is None:
            continue
        for c in psutil.Process(p.pid).children(recursive=True) if p.poll() is None else []:
            c.kill()
        if p.poll() is None:
            p.kill()
        p.wait()


def run_fly(repo: Path, rng: random.Random, timeout_s: float) -> float | None:
    with tempfile.TemporaryDirectory() as tmp:
        mission = _mission(repo, Path(tmp))
        sim, sim_out = _start(repo, "sitl", str(mission))
        fly = None
        try:
            sim_out.wait_for("sitl: ready")
            fly, out = _start(repo, "fly", str(mission), "--no-live")
            out.wait_for("flying")
            time.sleep(rng.uniform(0.0, 2.0))
            procs = [psutil.Process(fly.pid), *psutil.Process(fly.pid).children(recursive=True)]
            fly.send_signal(signal.SIGTERM)
            return _timed_exit(procs, timeout_s)
        finally:
            _end(fly, sim)


def run_demo(repo: Path, rng: random.Random, timeout_s: float) -> float | None:
    with tempfile.TemporaryDirectory() as tmp:
        mission = _mission(repo, Path(tmp))
        demo, out = _start(repo, "demo", str(mission), "--out", str(Path(tmp) / "out"), "--no-live")
        try:
            out.wait_for("flying")
            time.sleep(rng.uniform(0.0, 2.0))
            procs = psutil.Process(demo.pid).children(recursive=True)
            demo.send_signal(signal.SIGINT)
            out.wait_for("received", timeout_s=10)
            time.sleep(1.0)
            demo.send_signal(signal.SIGINT)
            return _timed_exit(procs, timeout_s)
        finally:
            _end(demo)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10, help="runs of each case")
    ap.add_argument("--cases", default="fly,demo")
    ap.add_argument("--load", type=int, default=2, help="busy loops running meanwhile")
    ap.add_argument("--bound-s", type=float, default=5.0)
    ap.add_argument("--timeout-s", type=float, default=90.0)
    ap.add_argument("--repo", type=Path, default=REPO)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    rng = random.Random(args.seed)
    stop = multiprocessing.Event()
    loads = [multiprocessing.Process(target=_busy, args=(stop,), daemon=True) for _ in range(args.load)]
    for p in loads:
        p.start()
    over = 0
    try:
        print(f"repo {args.repo}, {args.runs} runs a case, {args.load} busy loops")
        for case in args.cases.split(","):
            run = {"fly": run_fly, "demo": run_demo}[case]
            times = [run(args.repo, rng, args.timeout_s) for _ in range(args.runs)]
            done = np.array([t for t in times if t is not None])
            hung = sum(t is None for t in times)
            over += int(np.count_nonzero(done > args.bound_s)) + hung
            if done.size:
                print(
                    f"{case}: stop in min {done.min():.2f} s, median {np.median(done):.2f} s, max {done.max():.2f} s; "
                    f"over {args.bound_s:g} s: {int(np.count_nonzero(done > args.bound_s))}; "
                    f"not stopped within {args.timeout_s:g} s: {hung}",
                    flush=True,
                )
    finally:
        stop.set()
        for p in loads:
            p.join(timeout=2.0)
    return 1 if over else 0


if __name__ == "__main__":
    sys.exit(main())
