"""`swarmcover sitl [MISSION.yaml]`: run the built-in simulator in the foreground.

With a mission: writes the simulator manifest for every vehicle of it (`bridge.backends.builtin`)
and runs ``python -m sitl --manifest FILE``. Without one: every option (``--count N --home
LAT,LON,ALT``, fault knobs, ...) goes to ``python -m sitl`` unchanged. Either way it runs
until Ctrl-C or SIGTERM and exits with the simulator's status.

``--planner-host S1=ADDR,S2=ADDR`` (or one ADDR for every swarm) sends each swarm's vehicles to
its planner's host instead of the address in their `udpin:` URLs; ``--bind-host`` sets what the
simulator binds (default 127.0.0.1, or 0.0.0.0 once a planner is off this machine). One host
per swarm: docs/MULTIHOST.md.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Optional

import typer

from bridge.apps.commands.options import ArduPilotPathOption, AutopilotMixOption, Px4PathOption
from bridge.errors import ConfigError
from bridge.procs import STOP_BOUND_S

if TYPE_CHECKING:
    from bridge.mission import MissionPlan

__all__ = ["parse_planner_hosts", "register"]

#: The simulator's GCS watch port when the mission names none (QGroundControl's default).
DEFAULT_GCS_PORT = 14550


def register(app: typer.Typer) -> None:
    """Add `sitl` to the CLI."""

    @app.command(
        "sitl",
        context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
    )
    def sitl(
        ctx: typer.Context,
        mission: Optional[Path] = typer.Argument(
            None,
            help="Mission YAML (omit to pass --count/--home and the other options straight to the simulator).",
            show_default=False,
        ),
        manifest_out: Optional[Path] = typer.Option(
            None, "--manifest-out", help="Where to write the manifest (default: a temporary file)."
        ),
        ground_truth: Optional[Path] = typer.Option(None, "--ground-truth", help="Write ground truth CSV here."),
        autopilot: AutopilotMixOption = "builtin",
        px4: Px4PathOption = None,
        ardupilot: ArduPilotPathOption = None,
        planner_host: Optional[str] = typer.Option(
            None,
            "--planner-host",
            help="Where the vehicles send (their planners' hosts): ADDR for all, or SWARM=ADDR,... "
            "(default: the address of each vehicle's udpin: URL).",
            show_default=False,
        ),
        bind_host: Optional[str] = typer.Option(
            None,
            "--bind-host",
            help="Address the simulator binds (default 127.0.0.1; 0.0.0.0 when a planner is on another host).",
            show_default=False,
        ),
    ) -> None:
        """Simulate every vehicle of a mission (or --count N --home LAT,LON,ALT) until Ctrl-C."""
        extra = list(ctx.args)
        if mission is not None and str(mission).startswith("-"):
            extra.insert(0, str(mission))
            mission = None
        if autopilot != "builtin":
            if planner_host is not None or bind_host is not None:
                option = "--planner-host" if planner_host is not None else "--bind-host"
                raise ConfigError(option, "is an option of the built-in simulator (--autopilot builtin)")
            _run_px4(
                mission,
                autopilot=autopilot,
                px4_path=px4,
                ground_truth=ground_truth,
                extra=extra,
                ardupilot_path=ardupilot,
            )
            return
        cmd = [sys.executable, "-m", "sitl"]
        if mission is None:
            if ground_truth is not None:
                extra += ["--ground-truth", str(ground_truth)]
            cmd += extra
        else:
            if any(a in ("--count", "--home", "--manifest") for a in extra):
                raise ConfigError("--count", "give either a mission or --count/--home, not both")
            from bridge.backends.builtin import build_manifest, write_manifest
            from bridge.mission import load_and_resolve

            plan = load_and_resolve(mission)
            manifest = build_manifest(
                plan,
                ground_truth_csv=ground_truth,
                gcs_port=DEFAULT_GCS_PORT,
                planner_hosts=parse_planner_hosts(planner_host, plan),
                bind_host=_bind_host(bind_host),
            )
            path = manifest_out or Path(tempfile.mkdtemp(prefix="swarmcover-sitl-")) / "manifest.json"
            write_manifest(manifest, path)
            typer.echo(f"sitl: manifest for {len(manifest['vehicles'])} vehicles of {plan.name} in {path}", err=True)
            cmd += ["--manifest", str(path), *extra]
        from bridge.procs import popen_child

        # The child gets SIGTERM from the kernel if we die. Our own SIGINT and SIGTERM only set a
        # flag (no KeyboardInterrupt raised into Popen.wait, which holds a lock it can leave
        # taken), and the simulator is then stopped within a bound (`_wait_stopping`).
        proc = popen_child(cmd)
        code = _wait_stopping(proc)
        if code:
            raise typer.Exit(1 if code < 0 else code)  # < 0: killed by a signal


def parse_planner_hosts(text: str | None, plan: MissionPlan) -> dict[str, str]:
    """``--planner-host``: ``ADDR`` (every vehicle) or ``NAME=ADDR,...`` with NAME a swarm or a
    vehicle (``S1-0``) of the mission; the addresses are checked by `build_manifest`."""
    if text is None:
        return {}
    names = {s.name for s in plan.swarms} | {f"{v.swarm}-{v.index}" for v in plan.vehicles}
    if "=" not in text:
        return {"*": text.strip()}
    out: dict[str, str] = {}
    for item in text.split(","):
        name, sep, host = (part.strip() for part in item.partition("="))
        if not sep or not host:
            raise ConfigError("--planner-host", f"expected ADDR or SWARM=ADDR,..., got {text!r}")
        if name not in names:
            raise ConfigError(
                "--planner-host", f"{name!r} is no swarm or vehicle of the mission ({', '.join(sorted(names))})"
            )
        out[name] = host
    return out


def _bind_host(text: str | None) -> str | None:
    """``--bind-host``: an IPv4 address, or None for `build_manifest`'s default."""
    if text is None:
        return None
    import ipaddress

    try:
        return str(ipaddress.IPv4Address(text.strip()))
    except ValueError:
        raise ConfigError("--bind-host", f"must be an IPv4 address such as 0.0.0.0, got {text!r}") from None


#: Seconds the simulator has to stop after our SIGINT before it is killed. It stops in about a
#: second: median 0.7 s, max 1.4 s from the signal to the command's exit over 50 runs with two
#: busy loops on this 2-core machine (`python -m benchmarks.bench_sigint_stop --runs 50 --load 2`).
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _wait_stopping(proc: subprocess.Popen[bytes]) -> int:
    """Wait for `proc`; on SIGINT or SIGTERM ask it to stop with SIGINT (what it stops cleanly
    on, no simulator left sending heartbeats) and kill it after `STOP_BOUND_S`, saying so."""
    signalled: list[int] = []
    old = {sig: signal.signal(sig, lambda signum, _f: signalled.append(signum)) for sig in _STOP_SIGNALS}
    try:
        while True:
            try:
                return proc.wait(timeout=0.1)
            except subprocess.TimeoutExpired:
                if signalled:
                    break
        # A terminal's Ctrl-C reached the simulator too (same process group): once more is harmless.
        proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(timeout=STOP_BOUND_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            typer.echo(f"sitl: the simulator did not stop within {STOP_BOUND_S:g} s of SIGINT: killed", err=True)
            return proc.wait()
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _run_px4(
    mission: Path | None,
    *,
    autopilot: str,
    px4_path: str | None,
    ground_truth: Path | None,
    extra: list[str],
    ardupilot_path: str | None = None,
) -> None:
    """`sitl --autopilot px4|ardupilot MISSION`: real instances for every vehicle until Ctrl-C/SIGTERM."""
    import threading

    from bridge.apps.demo import Backend
    from bridge.mission import load_and_resolve

    if mission is None:
        raise ConfigError("MISSION", f"--autopilot {autopilot} needs a mission file (its vehicles are the instances)")
    if extra:
        raise ConfigError(extra[0], f"not an option of sitl --autopilot {autopilot}")
    plan = load_and_resolve(mission)
    out = Path(tempfile.mkdtemp(prefix=f"swarmcover-{autopilot}-"))
    backend = Backend(
        plan,
        autopilot,
        out,
        px4_path=px4_path,
        gcs_port=DEFAULT_GCS_PORT,
        truth_csv=ground_truth,
        ardupilot_path=ardupilot_path,
    )
    kind = " and ".join(sorted({"ArduCopter" if k == "ardupilot" else "PX4" for k in backend.kinds.values()}))
    stop = threading.Event()
    old = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        typer.echo(f"sitl: starting {backend.description}", err=True)
        backend.start()
        typer.echo(f"sitl: ready ({len(plan.vehicles)} {kind} instances; logs in {out}); Ctrl-C stops them", err=True)
        while not stop.wait(0.5):
            if not backend.running():
                typer.echo(f"sitl: a {kind} instance exited; stopping the others", err=True)
                raise typer.Exit(1)
    finally:
        backend.stop()
        for sig, handler in old.items():
            signal.signal(sig, handler)
        typer.echo(f"sitl: every {kind} instance stopped", err=True)
