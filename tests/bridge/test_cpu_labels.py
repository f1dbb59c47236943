"""The demo's CPU table names each process from its command line; one on its way out (no
command line left) keeps the name it had instead of losing it (a CI run counted 7 of 8 PX4
instances so)."""

from __future__ import annotations

from bridge.apps.demo import _process_label


class _Proc:
    def __init__(self, cmd: list[str] | None, pid: int = 4242) -> None:
        self._cmd, self.pid = cmd, pid

    def cmdline(self) -> list[str]:
        if self._cmd is None:
            raise ProcessLookupError("gone")
        return self._cmd


def test_processes_are_named_from_their_command_lines() -> None:
    assert _process_label(_Proc(["/opt/px4/bin/px4", "-i", "3", "-d"])) == "px4 instance 3"
    assert _process_label(_Proc(["python", "-m", "bridge.apps.cli", "fly", "m.yaml", "--swarm", "S2"])) == "planner S2"
    assert _process_label(_Proc(["/ap/arducopter", "--sysid", "5"])) == "arducopter system 5"


def test_a_process_without_a_command_line_has_no_name() -> None:
    assert _process_label(_Proc([])) is None  # exiting: /proc/PID/cmdline is empty
    assert _process_label(_Proc(None)) is None  # gone
