"""`swarmcover sitl` stops its simulator within a bound after SIGINT or SIGTERM, and says so
when the simulator had to be killed (issue 28: Ctrl-C must stop promptly whatever the load).

The command's waiting loop (`bridge.apps.commands.sitl_cmd._wait_stopping`) is driven here with
a real child that ignores SIGINT, the one case the bound exists for; the clean stop of the real
simulator on SIGINT, SIGTERM and SIGKILL is `test_no_orphans`'s.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from bridge.apps.commands.sitl_cmd import STOP_BOUND_S, _wait_stopping

STUBBORN = (
    "import signal, sys, time\n"
    "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
    "print('ready', flush=True)\n"
    "time.sleep(120)\n"
)
# Its SIGINT made the default KeyboardInterrupt and unblocked, whatever it inherited: a child
# started while SIGINT is ignored or blocked in the parent keeps that across exec (a clean-clone
# run's child ignored SIGINT for 5 s and was killed; the simulator installs its own handlers).
CLEAN = (
    "import signal, time\n"
    "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
    "signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])\n"
    "print('ready', flush=True)\n"
    "try:\n"
    "    time.sleep(120)\n"
    "except KeyboardInterrupt:\n"
    "    pass\n"
)


def _start(code: str) -> subprocess.Popen[bytes]:
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.readline().strip() == b"ready"
    return proc


def _signal_self_soon(sig: signal.Signals) -> None:
    threading.Timer(0.3, os.kill, args=(os.getpid(), sig)).start()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_simulator_ignoring_sigint_is_killed_after_the_bound_and_the_user_told(capsys, sig) -> None:
    proc = _start(STUBBORN)
    try:
        t0 = time.monotonic()
        _signal_self_soon(sig)
        code = _wait_stopping(proc)
        elapsed_s = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == -signal.SIGKILL
    assert STOP_BOUND_S <= elapsed_s <= STOP_BOUND_S + 3.0, elapsed_s
    assert f"did not stop within {STOP_BOUND_S:g} s of SIGINT: killed" in capsys.readouterr().err


def test_a_simulator_that_stops_on_sigint_exits_cleanly_and_the_handlers_are_restored(capsys) -> None:
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    proc = _start(CLEAN)
    _signal_self_soon(signal.SIGINT)
    assert _wait_stopping(proc) == 0
    assert "killed" not in capsys.readouterr().err
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
