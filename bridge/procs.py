"""Child processes that end with their parent, and background threads that end with their owner.

Every process the project starts (simulators, PX4 instances, planner processes) is started
through `popen_child`: on Linux the kernel sends the child SIGTERM when the thread that
started it dies (``prctl(PR_SET_PDEATHSIG)``), so a parent killed with SIGKILL leaves no
orphan behind; the parent's own SIGTERM/SIGINT handling then stops its children in order.
Children are started from the main thread where it matters (PDEATHSIG follows the starting
*thread*, not the process), which is what every caller here does.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from typing import Any

LOG = logging.getLogger(__name__)

#: Set by a supervisor (`bridge.apps.supervise.supervise_swarms`) for each planner child: the supervisor's pid.
#: A child that finds its parent is no longer that pid holds its vehicles and stops.
SUPERVISOR_PID_ENV = "SWARMCOVER_SUPERVISOR_PID"

#: How long a command that starts children (`sitl`, `fly`, `demo`) waits, once asked to stop
#: (Ctrl-C, SIGTERM), before it kills a child that has not stopped, saying so.
STOP_BOUND_S = 5.0

#: prctl option number of PR_SET_PDEATHSIG (linux/prctl.h).
_PR_SET_PDEATHSIG = 1


def _die_with_parent(sig: int) -> None:
    """Runs in the child between fork and exec: ask for `sig` when the parent dies."""
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, sig, 0, 0, 0)
    # The parent may have died between fork and prctl: then we were re-parented already.
    if os.getppid() == 1:
        os.kill(os.getpid(), sig)


def die_with_parent() -> None:
    """A process-pool initializer: the worker gets SIGTERM when the process that started it dies
    (the pool starts its workers from the submitting thread: the main thread)."""
    _die_with_parent(signal.SIGTERM)


def popen_child(cmd: Sequence[str], *, death_signal: int = signal.SIGTERM, **kwargs: Any) -> subprocess.Popen[bytes]:
    """`subprocess.Popen(cmd, **kwargs)` whose child gets `death_signal` when this process dies.

    Strictly: when the *thread* that calls this ends (Linux's PR_SET_PDEATHSIG). Call it from
    a thread that lives as long as the child should (the main thread, or the campaign's own).
    """
    return subprocess.Popen(list(cmd), preexec_fn=lambda: _die_with_parent(death_signal), **kwargs)


def stop_child(
    proc: subprocess.Popen[bytes],
    *,
    name: str,
    timeout_s: float = 5.0,
    signals: Sequence[int] = (signal.SIGTERM, signal.SIGKILL),
) -> int | None:
    """Send each of `signals` in turn until `proc` exits (bounded waits); returns its status."""
    for sig in signals:
        if proc.poll() is not None:
            break
        try:
            proc.send_signal(sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            LOG.warning("%s did not stop on %s", name, signal.Signals(sig).name)
    return proc.poll()


class BackgroundWorker:
    """A daemon thread that runs `_run` until `stop()` asks it to end (`_stop` set), joined for
    at most `JOIN_TIMEOUT_S`: the setpoint streamer, the truth recorders and monitors, the
    traffic sources and relays share this, each adding its own setup and sockets around it."""

    #: How long `stop()` waits for the thread; a thread still running then is a daemon and ends with the process.
    JOIN_TIMEOUT_S = 2.0

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _start_thread(self, name: str) -> None:
        self._thread = threading.Thread(target=self._run, daemon=True, name=name)
        self._thread.start()

    def _stop_thread(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self.JOIN_TIMEOUT_S)

    def _run(self) -> None:
        raise NotImplementedError
