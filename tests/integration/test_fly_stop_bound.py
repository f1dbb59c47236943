"""`fly` and `demo` stop within a bound once asked to (issue 28), flying the built-in simulator.

The first SIGINT or SIGTERM holds every swarm (and lands it with --land-at-end, as `demo` does);
without a landing to wait for, every child (planner processes, the simulator) is gone within
`STOP_BOUND_S` of it. With a landing, the next signal stops now: every vehicle is left in its
autopilot's HOLD or LAND, and the children are gone within `STOP_BOUND_S` of that signal. The
processes are found from /proc (parent ids), before the stop, so a child that outlives its
supervisor is caught too.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from bridge.procs import STOP_BOUND_S
from tests.integration.test_fly_mission_files import mission_variant

#: A swarm's progress line in flight: `[S1] flying     t=   12 s steps= ...`.
FLYING_T = re.compile(r"flying\s+t=\s*(\d+) s")
#: Scheduling slack on top of the bound (a loaded 2-core machine; a poll period of 0.25 s).
SLACK_S = 2.0


def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(entry))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def _alive(pids: set[int]) -> set[int]:
    alive = set()
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":  # a zombie has stopped; its parent reaps it
            alive.add(pid)
    return alive


class _Output:
    """The command's merged output, read on a thread; `wait_for` a text."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            with self._cond:
                self.lines.append(line)
                self._cond.notify_all()

    def wait_for(self, text: str, *, timeout_s: float) -> None:
        deadline_s = time.monotonic() + timeout_s
        with self._cond:
            while not any(text in line for line in self.lines):
                remaining = deadline_s - time.monotonic()
                assert remaining > 0, f"{text!r} not printed within {timeout_s} s:\n{''.join(self.lines[-30:])}"
                self._cond.wait(remaining)

    def wait_for_flight_s(self, seconds: float, *, timeout_s: float) -> None:
        """Until a progress line says a swarm has flown `seconds` (`flying t= N s`)."""
        deadline_s = time.monotonic() + timeout_s
        with self._cond:
            while not any(float(m.group(1)) >= seconds for m in map(FLYING_T.search, self.lines) if m):
                remaining = deadline_s - time.monotonic()
                assert remaining > 0, f"not flying {seconds} s within {timeout_s} s:\n{''.join(self.lines[-30:])}"
                self._cond.wait(remaining)

    def text(self) -> str:
        with self._cond:
            return "".join(self.lines)


def _start(*args: str) -> tuple[subprocess.Popen[str], _Output]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "bridge.apps.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    return proc, _Output(proc)


def _gone_within(pids: set[int], bound_s: float) -> float:
    """Seconds until every one of `pids` has stopped; fails past `bound_s`."""
    t0 = time.monotonic()
    while _alive(pids):
        elapsed_s = time.monotonic() - t0
        assert elapsed_s <= bound_s, f"still running {elapsed_s:.1f} s after the stop: {sorted(_alive(pids))}"
        time.sleep(0.05)
    return time.monotonic() - t0


@pytest.mark.long  # a whole demo flight
def test_demo_stops_now_on_a_second_sigint_while_landing(tmp_path: Path, free_udp_base_port) -> None:
    # At the mission's 20 m and 15 s into the flight the landing lasts 10 s or more: the second
    # SIGINT lands in it (from 5 m, just after the climb began, a loaded run's landing had ended
    # before it, the flights over).
    mission = mission_variant(tmp_path, free_udp_base_port(8), altitude_m=None)
    proc, out = _start("demo", str(mission), "--out", str(tmp_path / "out"), "--no-live", "--timeout", "240")
    try:
        out.wait_for_flight_s(15.0, timeout_s=180)  # high enough for a landing of 10 s or more
        children = _descendants(proc.pid)
        assert len(children) >= 3, children  # the simulator and one planner per swarm
        proc.send_signal(signal.SIGINT)
        out.wait_for("again to stop now", timeout_s=10)
        time.sleep(2.0)  # held, and LAND sent (each within a command's round trip)
        proc.send_signal(signal.SIGINT)
        _gone_within(children, STOP_BOUND_S + SLACK_S)
        proc.wait(timeout=120)  # then the report is written
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = out.text()
    assert "received again: every swarm stops now" in text
    assert "killed (SIGKILL)" not in text, text[-3000:]
    assert "left landing in its autopilot's LAND mode" in text
    assert "stopped by operator" in text


def test_fly_holds_and_stops_within_the_bound_of_one_sigterm(tmp_path: Path, free_udp_base_port) -> None:
    mission = mission_variant(tmp_path, free_udp_base_port(8))
    sim, sim_out = _start("sitl", str(mission))
    fly = None
    try:
        sim_out.wait_for("sitl: ready", timeout_s=60)
        fly, out = _start("fly", str(mission), "--no-live")
        for swarm in ("S1", "S2"):  # both flying (a stop before one armed has nothing of it to hold)
            out.wait_for(f"[{swarm}] all vehicles in OFFBOARD", timeout_s=150)
        children = _descendants(fly.pid)
        assert len(children) >= 2, children  # one planner per swarm
        fly.send_signal(signal.SIGTERM)
        _gone_within(children | {fly.pid}, STOP_BOUND_S + SLACK_S)
        assert fly.wait(timeout=1) == 0, out.text()[-3000:]
        text = out.text()
        assert "every swarm holds and stops" in text
        assert "killed (SIGKILL)" not in text, text[-3000:]
        assert text.count("swarm holding") >= 2, text[-3000:]
    finally:
        for p in (fly, sim):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=STOP_BOUND_S + SLACK_S)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


def test_a_demo_that_reaches_its_timeout_fails_and_says_so(tmp_path: Path, free_udp_base_port) -> None:
    # `--timeout` is a failure: every swarm is stopped (held, and landed if it flew; 8 s: the
    # planners are up, their signal handlers set) and the
    # command exits 1 saying so. It used to exit 0, as if the mission had ended by itself.
    mission = mission_variant(tmp_path, free_udp_base_port(8))
    proc, out = _start("demo", str(mission), "--out", str(tmp_path / "out"), "--no-live", "--timeout", "8")
    try:
        assert proc.wait(timeout=150) == 1, out.text()[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = out.text()
    assert "timeout of 8 s reached: stopping every swarm" in text, text[-3000:]
    assert "error: timeout of 8 s reached after" in text, text[-3000:]
    assert "killed (SIGKILL)" not in text, text[-3000:]
