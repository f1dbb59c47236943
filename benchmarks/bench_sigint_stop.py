"""How long `swarmcover sitl` takes to stop after SIGINT, over many runs, on a loaded machine.

Each run starts `python -m bridge.apps.cli sitl --count 8 ...` on free ports, waits for
`sitl: ready`, waits a random 0-1 s (the signal lands anywhere in the simulator's loop), sends
SIGINT to the command (as the integration test `test_no_orphans` does) and times its exit.
`--load K` runs K busy loops meanwhile (the machine has 2 cores). Prints min / median / p95 /
max, the runs over `--bound-s`, and any simulator left running (killed, and counted).

    python -m benchmarks.bench_sigint_stop --runs 50 --load 2
    python -m benchmarks.bench_sigint_stop --runs 50 --load 2 --repo /path/to/other/checkout

`--repo` times another checkout (e.g. a `git worktree` of an older commit) with this interpreter.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil

from bridge.apps.netports import free_udp_port_block

REPO = Path(__file__).resolve().parents[1]
VEHICLES = 8


def _busy(stop) -> None:  # noqa: ANN001 - a multiprocessing Event
    while not stop.is_set():
        pass


def one_run(repo: Path, rng: random.Random, timeout_s: float) -> tuple[float | None, int]:
    """Seconds from SIGINT to the command's exit (None: not within `timeout_s`), and how many
    simulator processes were still alive 5 s after that."""
    base = free_udp_port_block(VEHICLES)
    cmd = [
        sys.executable,
        "-m",
        "bridge.apps.cli",
        "sitl",
        "--count",
        str(VEHICLES),
        "--home",
        "47.397742,8.545594,488",
    ]
    cmd += ["--base-port", str(base), "--no-gcs"]
    proc = subprocess.Popen(cmd, cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    children: list[psutil.Process] = []
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            if "sitl: ready" in line:
                break
        children = psutil.Process(proc.pid).children(recursive=True)
        time.sleep(rng.uniform(0.0, 1.0))
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout_s)
            stop_s: float | None = time.monotonic() - t0
        except subprocess.TimeoutExpired:
            stop_s = None
        _, alive = psutil.wait_procs(children, timeout=5.0)
        return stop_s, len(alive)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for c in children:
            if c.is_running():
                c.kill()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--load", type=int, default=2, help="busy loops running meanwhile")
    ap.add_argument("--bound-s", type=float, default=5.0)
    ap.add_argument("--timeout-s", type=float, default=30.0)
    ap.add_argument("--repo", type=Path, default=REPO)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None, help="write every run's time here")
    args = ap.parse_args(argv)
    rng = random.Random(args.seed)
    stop = multiprocessing.Event()
    loads = [multiprocessing.Process(target=_busy, args=(stop,), daemon=True) for _ in range(args.load)]
    for p in loads:
        p.start()
    times: list[float | None] = []
    left = 0
    try:
        for _ in range(args.runs):
            t, alive = one_run(args.repo, rng, args.timeout_s)
            times.append(t)
            left += alive
    finally:
        stop.set()
        for p in loads:
            p.join(timeout=2.0)
    done = np.array([t for t in times if t is not None])
    hung = sum(t is None for t in times)
    over = int(np.count_nonzero(done > args.bound_s)) + hung
    print(f"repo {args.repo}, {args.runs} runs, {args.load} busy loops")
    if done.size:
        print(
            f"stop after SIGINT: min {done.min():.2f} s, median {np.median(done):.2f} s, "
            f"p95 {np.percentile(done, 95):.2f} s, max {done.max():.2f} s"
        )
    print(f"over {args.bound_s:g} s: {over} (not stopped within {args.timeout_s:g} s: {hung}); simulators left: {left}")
    if args.json is not None:
        args.json.write_text(json.dumps({"times_s": times, "left": left}), encoding="utf-8")
    return 1 if over or left else 0


if __name__ == "__main__":
    sys.exit(main())
