"""The supervisor of a multi-swarm flight: one ``swarmcover fly MISSION --swarm NAME`` process per
swarm (`supervise_swarms`), their statuses shown (a rich live view on a TTY, progress lines
elsewhere), Ctrl-C / SIGTERM forwarded to them (each then holds its vehicles, and lands with
`--land-at-end`), the others stopped when one fails. The processes share nothing but what they
observe. `fly` without `--swarm`, `demo` and the fleet benchmark run it.
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bridge.errors import SwarmcoverError
from bridge.procs import STOP_BOUND_S, SUPERVISOR_PID_ENV, popen_child

if TYPE_CHECKING:
    from bridge.apps.liveview import LiveView

LOG = logging.getLogger(__name__)

#: Seconds between two progress lines when not on a terminal.
PROGRESS_PERIOD_S = 5.0


class SwarmProcessError(SwarmcoverError):
    """A swarm process of `supervise_swarms` failed; `reports` holds every swarm's report as far
    as it got (the failed ones' ``outcome``, ``error`` and ``exit_status``), keyed by swarm name."""

    def __init__(self, message: str, reports: dict[str, dict[str, Any]]) -> None:
        super().__init__(message)
        self.reports = reports


# --- the swarm processes -------------------------------------------------------------------
@dataclass
class _Child:
    swarm: str
    process: subprocess.Popen[bytes]
    status_path: Path
    report_path: Path
    last_lines: list[str]
    pump: threading.Thread | None = None


def supervise_swarms(
    mission_path: Path,
    swarms: Sequence[str],
    *,
    duration_s: float | None,
    land_at_end: bool,
    log_level: str = "INFO",
    log_dir: Path | None = None,
    tlog_dir: Path | None = None,
    report_dir: Path | None = None,
    live: bool = True,
    timeout_s: float | None = None,
    child_console_level: str | None = None,
    on_statuses: Callable[[list[dict[str, Any]]], None] | None = None,
    autopilot_fence: bool = True,
) -> dict[str, dict[str, Any]]:
    """Run one `fly --swarm` process per swarm until all exit; returns each swarm's report.

    `autopilot_fence` False: the swarms fly without uploading the autopilot fence
    (`fly --no-autopilot-fence`, for the built-in simulator).

    `on_statuses` is given the swarms' latest statuses every time they are read (4 times a
    second, and once more when all have exited): the web view's feed.

    Raises SwarmProcessError naming the swarms that failed (after stopping the others), with
    every swarm's report.
    """
    from bridge.apps.liveview import LiveView, progress_line, read_status_file

    work = Path(tempfile.mkdtemp(prefix="swarmcover-fly-"))
    report_dir = report_dir or work
    view = LiveView()
    use_live = live and view.enabled
    stop = threading.Event()
    children: list[_Child] = []

    signalled: list[int] = []  # the handler only records; the loop acts (`_stop_request`)

    def forward(signum: int, frame: Any) -> None:
        signalled.append(signum)
        stop.set()

    old_handlers = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old_handlers[sig] = signal.signal(sig, forward)
    try:
        for name in swarms:
            cmd = [
                sys.executable,
                "-m",
                "bridge.apps.cli",
                "fly",
                str(mission_path),
                "--swarm",
                name,
                "--no-live",
                "--log-level",
                child_console_level or log_level,
                "--status-file",
                str(work / f"status-{name}.json"),
                "--report",
                str(report_dir / f"report-{name}.json"),
            ]
            if duration_s is not None:
                cmd += ["--duration", str(duration_s)]
            if land_at_end:
                cmd.append("--land-at-end")
            if not autopilot_fence:
                cmd.append("--no-autopilot-fence")
            if log_dir is not None:
                log_dir.mkdir(parents=True, exist_ok=True)
                cmd += ["--log-file", str(log_dir / f"fly-{name}.log")]
            if tlog_dir is not None:
                cmd += ["--tlog-dir", str(tlog_dir)]
            env = dict(os.environ)
            env["PYTHONUNBUFFERED"] = "1"
            env[SUPERVISOR_PID_ENV] = str(os.getpid())  # the child holds if we die
            # Own process group: a terminal's Ctrl-C reaches only us, and we decide how the
            # swarms stop (SIGTERM -> hold), so no swarm is interrupted halfway through a command.
            # PR_SET_PDEATHSIG as well: SIGTERM (hold, then stop) reaches it if we are killed.
            proc = popen_child(
                cmd,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=env,
                start_new_session=True,
            )
            child = _Child(name, proc, work / f"status-{name}.json", report_dir / f"report-{name}.json", [])
            child.pump = threading.Thread(
                target=_pump_output, args=(child, view if use_live else None), daemon=True, name=f"out-{name}"
            )
            child.pump.start()
            children.append(child)
        start_s = time.monotonic()
        last_progress_s = start_s
        failed: list[_Child] = []
        stopping = False
        timed_out_at_s: float | None = None  # the timeout ends the mission as a failure
        requests_seen = 0
        kill_at_s: float | None = None
        with view if use_live else _Null():
            while any(c.process.poll() is None for c in children):
                time.sleep(0.25)
                now_s = time.monotonic()
                while len(signalled) > requests_seen:  # each request in turn (two may come in one tick)
                    requests_seen += 1
                    bound_s = _stop_request(children, signalled[:requests_seen], land_at_end=land_at_end, now_s=now_s)
                    kill_at_s = kill_at_s if bound_s is None else min(bound_s, kill_at_s or math.inf)
                    stopping = True
                if kill_at_s is not None and now_s >= kill_at_s:
                    _kill_stragglers(children, signalled[-1])
                    kill_at_s = None
                statuses = [s for s in (read_status_file(c.status_path) for c in children) if s]
                if on_statuses is not None:
                    on_statuses(statuses)
                if use_live:
                    for s in statuses:
                        view.update(s)
                elif now_s - last_progress_s >= PROGRESS_PERIOD_S:
                    last_progress_s = now_s
                    for s in statuses:
                        print(progress_line(s), file=sys.stderr, flush=True)
                newly_failed = [c for c in children if c.process.poll() not in (None, 0) and c not in failed]
                failed += newly_failed
                timed_out = timeout_s is not None and now_s - start_s > timeout_s
                if (stop.is_set() or newly_failed or timed_out) and not stopping:
                    stopping = True
                    if timed_out:
                        timed_out_at_s = now_s - start_s
                        LOG.error("timeout of %.0f s reached: stopping every swarm", timeout_s)
                    if newly_failed:
                        LOG.error(
                            "swarm %s stopped with status %d: stopping the others",
                            newly_failed[0].swarm,
                            newly_failed[0].process.returncode,
                        )
                    for c in children:
                        if c.process.poll() is None:
                            c.process.send_signal(signal.SIGTERM)
        if on_statuses is not None:  # the swarms' last words (landed, disarmed)
            on_statuses([s for s in (read_status_file(c.status_path) for c in children) if s])
        for c in children:
            if c.pump is not None:
                c.pump.join(timeout=2.0)
    finally:
        alive = [c for c in children if c.process.poll() is None]
        for c in alive:
            c.process.send_signal(signal.SIGTERM)
        deadline_s = time.monotonic() + STOP_BOUND_S
        for c in alive:
            try:
                c.process.wait(timeout=max(0.0, deadline_s - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.process.kill()
                c.process.wait()
                LOG.error("swarm %s did not stop within %g s: killed (SIGKILL)", c.swarm, STOP_BOUND_S)
        for sig, old in old_handlers.items():
            signal.signal(sig, old)
    reports: dict[str, dict[str, Any]] = {}
    for c in children:
        try:
            reports[c.swarm] = json.loads(c.report_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            reports[c.swarm] = {"swarm": c.swarm, "outcome": "no report", "error": "\n".join(c.last_lines[-3:])}
        reports[c.swarm]["exit_status"] = c.process.returncode
    timeout = None if timed_out_at_s is None else f"timeout of {timeout_s:g} s reached after {timed_out_at_s:.0f} s"
    bad = [c for c in children if c.process.returncode != 0]
    if bad:
        reasons = "; ".join(f"{c.swarm} (exit {c.process.returncode}): {_last_error(c)}" for c in bad)
        raise SwarmProcessError(f"{'' if timeout is None else timeout + '; '}swarm process failed: {reasons}", reports)
    if timeout is not None:
        # Every swarm held (and landed, with --land-at-end) and exited 0, but the mission did not
        # end by itself: a failure, not a success.
        raise SwarmProcessError(
            f"{timeout}: every swarm was stopped (held, and landed with --land-at-end) before its mission ended",
            reports,
        )
    return reports


def _stop_request(
    children: Sequence[_Child], signalled: Sequence[int], *, land_at_end: bool, now_s: float
) -> float | None:
    """Pass the last of `signalled` on to every swarm (SIGTERM: the first holds, and lands with
    --land-at-end; the next stops waiting for the landing); returns when to kill the swarms
    still running (None: not yet bounded, they are landing)."""
    name = signal.Signals(signalled[-1]).name
    for c in children:
        if c.process.poll() is None:
            c.process.send_signal(signal.SIGTERM)
    if len(signalled) == 1 and land_at_end:
        LOG.warning(
            "%s received: every swarm holds and lands; %s again to stop now (each vehicle left in its "
            "autopilot's HOLD or LAND)",
            name,
            "Ctrl-C" if signalled[-1] == signal.SIGINT else name,
        )
        return None
    if len(signalled) == 1:
        LOG.warning("%s received: every swarm holds and stops (within %g s)", name, STOP_BOUND_S)
    else:
        LOG.warning("%s received again: every swarm stops now (within %g s)", name, STOP_BOUND_S)
    return now_s + STOP_BOUND_S


def _kill_stragglers(children: Sequence[_Child], signum: int) -> None:
    for c in children:
        if c.process.poll() is None:
            c.process.kill()
            LOG.error(
                "swarm %s did not stop within %g s of %s: killed (SIGKILL); its vehicles are left to their "
                "autopilot's offboard-loss failsafe",
                c.swarm,
                STOP_BOUND_S,
                signal.Signals(signum).name,
            )


class _Null:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


def _pump_output(child: _Child, view: LiveView | None) -> None:
    assert child.process.stdout is not None
    for raw in child.process.stdout:
        line = raw.decode("utf-8", "replace").rstrip()
        child.last_lines.append(line)
        del child.last_lines[:-20]
        text = f"[{child.swarm}] {line}" if not line.startswith(f"[{child.swarm}]") else line
        if view is not None:
            view.console.print(text, markup=False, highlight=False)
        else:
            print(text, file=sys.stderr, flush=True)


def _last_error(child: _Child) -> str:
    """The child's `error: ...` message with its indented detail lines."""
    for k in range(len(child.last_lines) - 1, -1, -1):
        if child.last_lines[k].startswith("error:"):
            detail = [child.last_lines[k][len("error:") :].strip()]
            detail += [line.strip() for line in child.last_lines[k + 1 :] if line.startswith(" ")]
            return " ".join(detail)
    return child.last_lines[-1] if child.last_lines else "no output"
