"""Flight commands: `fly` (one planner process per swarm) and `demo` (simulator + planners + report).

`swarmcover fly MISSION --swarm NAME` flies one swarm in this process. Without `--swarm` it
starts one such process per swarm and supervises them (`bridge.apps.supervise.supervise_swarms`): they
share nothing but what their vehicles observe. Ctrl-C or SIGTERM asks every swarm to hold
(and, with `--land-at-end`, land) before exiting.

`swarmcover demo [MISSION] --out DIR` runs the built-in simulator for every vehicle, flies
every swarm to convergence over real UDP, lands and writes the report (`bridge.apps.demo`).
"""

from __future__ import annotations

import json
import logging
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, Optional, TextIO

import typer

from bridge.apps.commands.options import ArduPilotPathOption, AutopilotMixOption, Px4PathOption
from bridge.errors import ConfigError

__all__ = ["register", "setup_logging"]

LOG = logging.getLogger(__name__)
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


class _JsonLines(logging.Formatter):
    """One JSON object per record: time, level, logger, message (structured log files)."""

    def format(self, record: logging.LogRecord) -> str:
        data = {
            "t": round(record.created, 3),
            "level": record.levelname,
            "logger": record.name,
            "message": record.getMessage(),
            "process": record.process,
            "thread": record.threadName,
        }
        for key in ("swarm", "vehicle", "event", "status"):
            if hasattr(record, key):
                data[key] = getattr(record, key)
        if record.exc_info:
            data["exception"] = self.formatException(record.exc_info)
        return json.dumps(data)


if TYPE_CHECKING:
    from bridge.apps.webview import WebView
    from bridge.flight.state import FlightStatus
    from bridge.mission import MissionPlan
    from bridge.web.address import WebAddress

    _TextStreamHandler = logging.StreamHandler[TextIO]
else:  # StreamHandler is subscriptable at run time only from Python 3.11
    _TextStreamHandler = logging.StreamHandler


class _CurrentStderrHandler(_TextStreamHandler):
    """Writes to whatever `sys.stderr` is now, so rich's Live (which redirects it) keeps log
    lines above the live table instead of tearing it."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self) -> Any:
        return sys.stderr

    @stream.setter
    def stream(self, value: Any) -> None:
        pass


class _JsonLinesFileHandler(logging.FileHandler):
    """The log file's handler; its own class so `setup_logging` replaces it, and only it, when
    called again."""


def setup_logging(level: str, log_file: Path | None) -> None:
    """Console logs at `level` on stderr; with `log_file`, JSON lines at DEBUG or `level`."""
    name = level.upper()
    if name not in LOG_LEVELS:
        raise ConfigError("--log-level", f"must be one of {', '.join(LOG_LEVELS)}, got {level!r}")
    root = logging.getLogger()
    for handler in list(root.handlers):
        if isinstance(handler, (_CurrentStderrHandler, _JsonLinesFileHandler)):
            root.removeHandler(handler)
    console = _CurrentStderrHandler()
    console.setLevel(name)
    console.setFormatter(logging.Formatter("%(asctime)s %(levelname)-7s %(name)s: %(message)s", "%H:%M:%S"))
    root.addHandler(console)
    if log_file is not None:
        log_file.parent.mkdir(parents=True, exist_ok=True)
        file_handler = _JsonLinesFileHandler(log_file, encoding="utf-8")
        # The file keeps INFO even when the console is quieter: it is the record of the flight.
        file_handler.setLevel(min(logging.getLevelName(name), logging.INFO))
        file_handler.setFormatter(_JsonLines())
        root.addHandler(file_handler)
    root.setLevel(min(logging.getLevelName(name), logging.INFO) if log_file else name)


class StopOnSignal:
    """The first SIGINT/SIGTERM sets `event` (hold, and land with --land-at-end); the next sets
    `now` (the landing is not waited for). Handlers only set flags: nothing is interrupted halfway
    through a command or a lock's wait."""

    def __init__(self, event: threading.Event, now: threading.Event | None = None) -> None:
        self.event = event
        self.now = now or threading.Event()
        self._old: dict[int, Any] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if self.event.is_set():
            if not self.now.is_set():
                logging.getLogger("bridge").warning("%s received again: not waiting for the landing", name)
            self.now.set()
            return
        logging.getLogger("bridge").warning("%s received: holding and stopping", name)
        self.event.set()

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def fly_one_swarm(
    mission_path: Path,
    swarm: str,
    *,
    duration_s: float | None,
    land_at_end: bool,
    tlog_dir: Path | None = None,
    report_path: Path | None = None,
    status_path: Path | None = None,
    live: bool = True,
    autopilot_fence: bool = True,
) -> dict[str, Any]:
    """Fly one swarm of a mission in this process; returns its report (also written to `report_path`).
    `autopilot_fence` False: no fence is uploaded (the built-in simulator; the report says so)."""
    from bridge.apps.liveview import LiveView, write_status_file
    from bridge.flight.controller import SwarmFlight
    from bridge.flight.mission import FlightSettings, swarm_mission_from_plan
    from bridge.mission import load_and_resolve

    plan = load_and_resolve(mission_path)
    mission = swarm_mission_from_plan(plan, swarm)
    for line in plan.area_used:
        LOG.info("%s", line)
    for warning in plan.warnings:
        LOG.warning("%s", warning)
    if duration_s is not None and duration_s <= 0:
        raise ConfigError("--duration", f"must be > 0 seconds, got {duration_s}")
    stop, stop_now = threading.Event(), threading.Event()
    view = LiveView()

    def on_status(status: FlightStatus) -> None:
        if status_path is not None:
            write_status_file(status_path, status)
        if live:
            view.update(status)

    flight = SwarmFlight(
        mission,
        duration_s=duration_s,
        land_at_end=land_at_end,
        stop_event=stop,
        stop_now_event=stop_now,
        tlog_dir=tlog_dir,
        on_status=on_status,
        # "required": a vehicle whose fence cannot be uploaded and read back is not armed (PX4,
        # ArduPilot and the built-in simulator all serve the fence protocol).
        settings=FlightSettings(autopilot_fence="required" if autopilot_fence else "off"),
    )
    _watch_supervisor(stop)
    error: BaseException | None = None
    try:
        with StopOnSignal(stop, stop_now):
            if live:
                with view:
                    flight.run()
            else:
                flight.run()
    except BaseException as exc:
        error = exc
        raise
    finally:
        report = flight.report.as_dict()
        report["error"] = None if error is None else f"{type(error).__name__}: {error}"
        report["mission_files"] = plan.summary_record()  # what the area file gave, what it left out
        if report_path is not None:
            from bridge.apps.outputs import write_json

            write_json(report_path, report)
    _print_swarm_report(report)
    return report


def _watch_supervisor(stop: threading.Event) -> None:
    """A child of `fly`/`demo` holds and stops if its supervisor dies (e.g. SIGKILL)."""
    import os

    from bridge.procs import SUPERVISOR_PID_ENV

    pid = os.environ.get(SUPERVISOR_PID_ENV)
    if not pid:
        return

    def watch() -> None:
        while not stop.wait(0.5):
            if os.getppid() != int(pid):
                logging.getLogger("bridge").error("supervisor %s is gone: holding and stopping", pid)
                stop.set()

    threading.Thread(target=watch, daemon=True, name="supervisor-watch").start()


def _print_swarm_report(report: dict[str, Any]) -> None:
    rates = report.get("setpoint_rate_hz") or {}
    rate_text = f"{min(rates.values()):.1f}-{max(rates.values()):.1f} Hz" if rates else "-"
    clearance = report.get("min_clearance_telemetry_m")
    typer.echo(
        f"[{report['swarm']}] {report['outcome']}: {report['steps']} steps in {report['flight_s']:.1f} s, "
        f"converged={'yes' if report['converged'] else 'no'}"
        + (f" after {report['converged_after_s']:.1f} s" if report.get("converged_after_s") is not None else "")
        + f", setpoint rate {rate_text}, min clearance (telemetry) "
        + ("-" if clearance is None else f"{clearance:.2f} m"),
        err=True,
    )


WEB_HELP = (
    "Serve a live, read-only web view of the flight at HOST:PORT (PORT or :PORT: 127.0.0.1 only; "
    "another address exposes the page to whoever reaches it)."
)


@contextmanager
def _web_view(address: WebAddress | None, plan: MissionPlan) -> Iterator[WebView | None]:
    """The started `bridge.apps.webview.WebView` for `address`, or None without `--web`."""
    if address is None:
        yield None
        return
    from bridge.apps.webview import WebView

    with WebView(address, plan) as view:
        yield view


def register(app: typer.Typer) -> None:
    """Add `fly` and `demo` to the CLI."""

    @app.command("fly")
    def fly(
        mission: Path = typer.Argument(..., help="Mission YAML file.", show_default=False),
        swarm: Optional[str] = typer.Option(None, "--swarm", help="Fly only this swarm (in this process)."),
        duration: Optional[float] = typer.Option(
            None, "--duration", help="Stop after this many seconds of flight (default: at convergence)."
        ),
        land_at_end: bool = typer.Option(False, "--land-at-end", help="Land after holding."),
        log_level: str = typer.Option("INFO", "--log-level", help="DEBUG, INFO, WARNING or ERROR."),
        log_file: Optional[Path] = typer.Option(
            None,
            "--log-file",
            help="Also write JSON-lines logs here (several swarms: fly-NAME.log in the same directory).",
        ),
        tlog_dir: Optional[Path] = typer.Option(None, "--tlog-dir", help="Write a .tlog per vehicle here."),
        report: Optional[Path] = typer.Option(
            None,
            "--report",
            help="Write the swarm's report (JSON) here (several swarms: report-NAME.json in the same directory).",
        ),
        status_file: Optional[Path] = typer.Option(None, "--status-file", hidden=True),
        no_live: bool = typer.Option(False, "--no-live", help="No live terminal view."),
        web: Optional[str] = typer.Option(None, "--web", help=WEB_HELP, show_default=False),
        no_autopilot_fence: bool = typer.Option(
            False,
            "--no-autopilot-fence",
            hidden=True,
            help="Upload no autopilot fence (the report and the log say that none protects the flight).",
        ),
    ) -> None:
        """Fly a mission's swarms: one planner process per swarm, over MAVLink."""
        from bridge.apps.webview import web_address_option

        web_address = web_address_option(web, swarm=swarm)  # exit 2 before anything starts
        setup_logging(log_level, log_file)
        if swarm is not None:
            fly_one_swarm(
                mission,
                swarm,
                duration_s=duration,
                land_at_end=land_at_end,
                tlog_dir=tlog_dir,
                report_path=report,
                status_path=status_file,
                live=not no_live,
                autopilot_fence=not no_autopilot_fence,
            )
            return
        from bridge.apps.supervise import supervise_swarms
        from bridge.mission import load_and_resolve

        plan = load_and_resolve(mission)  # config errors stop here, before any process starts
        with _web_view(web_address, plan) as web_view:
            supervise_swarms(
                mission,
                [s.name for s in plan.swarms],
                duration_s=duration,
                land_at_end=land_at_end,
                log_level=log_level,
                log_dir=None if log_file is None else log_file.parent,
                tlog_dir=tlog_dir,
                report_dir=None if report is None else report.parent,
                live=not no_live,
                on_statuses=None if web_view is None else web_view.update,
                autopilot_fence=not no_autopilot_fence,
            )

    @app.command("demo")
    def demo(
        mission: Optional[Path] = typer.Argument(
            None, help="Mission YAML (default: the shipped configs/paper_example2_geo.yaml).", show_default=False
        ),
        out: Path = typer.Option(Path("out/demo"), "--out", help="Output directory."),
        duration: Optional[float] = typer.Option(None, "--duration", help="Fly this long (default: to convergence)."),
        timeout: float = typer.Option(600.0, "--timeout", help="Give up after this many seconds in all."),
        log_level: str = typer.Option("INFO", "--log-level", help="DEBUG, INFO, WARNING or ERROR."),
        no_live: bool = typer.Option(False, "--no-live", help="No live terminal view."),
        autopilot: AutopilotMixOption = "builtin",
        px4: Px4PathOption = None,
        ardupilot: ArduPilotPathOption = None,
        web: Optional[str] = typer.Option(None, "--web", help=WEB_HELP, show_default=False),
    ) -> None:
        """Fly a mission end to end (built-in simulator, real PX4 or real ArduCopter) and write the report."""
        from bridge.apps.demo import DEFAULT_DEMO_MISSION, run_demo
        from bridge.apps.webview import web_address_option

        web_address = web_address_option(web)  # exit 2 before anything starts
        setup_logging(log_level, None)
        run_demo(
            mission or DEFAULT_DEMO_MISSION,
            out,
            duration_s=duration,
            timeout_s=timeout,
            log_level=log_level,
            live=not no_live,
            autopilot=autopilot,
            px4_path=px4,
            ardupilot_path=ardupilot,
            web=web_address,
        )
