"""Mission -> built-in simulator manifest, and starting/stopping the simulator subprocess.

The manifest format is the simulator's own (`sitl/manifest.py`, docs/SITL.md); this module
writes it as plain JSON, so the simulator stays an independent implementation of PX4's
conventions. It is the one module of `bridge/` that may import `sitl/`, and does so only in
`in_process_simulator` (the fault campaign reads the simulator's true state directly). Each mission vehicle becomes one simulated vehicle: its
home is its start (`start_enu_m` converted to geodetic at the origin's altitude), its system id
the mission's, and the port it sends to the one its `udpin:` URL listens on, on the URL's address
(`udpin:127.0.0.2:PORT`: a planner bound to another loopback address, standing in for another
host) or on the host `planner_hosts` names for its swarm (`swarmcover sitl --planner-host`, for a
planner that binds `udpin:0.0.0.0:PORT` on its own machine: docs/MULTIHOST.md). With `signing:` in the mission every
vehicle gets the mission's key (`signing_key_hex`), so the simulator and the bridge share it.
The manifest then holds the key: `write_manifest` creates the file readable by its owner only.

`SimulatorProcess` runs ``python -m sitl --manifest FILE`` as a subprocess and stops it with
SIGINT, then SIGKILL after `bridge.procs.STOP_BOUND_S`, saying so.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bridge.errors import ConfigError, LinkTimeoutError
from bridge.flight.mission import vehicle_name
from bridge.procs import STOP_BOUND_S

if TYPE_CHECKING:
    from bridge.mission import MissionPlan

    # The simulator's types, for the applications that run it in process (the fault campaign):
    # named here, the one module of bridge/ that may import sitl/.
    from sitl.simulator import SimulatorHandle as SimulatorHandle
    from sitl.vehicle import TruthSample as TruthSample

LOG = logging.getLogger(__name__)

#: ADS-B report rate of the simulated receivers unless the mission sets one (`sitl.adsb_rate_hz`):
#: 2 Hz, as the real autopilots' (`bridge.backends.common.DEFAULT_ADSB_RATE_HZ`, ADS-B Out's
#: airborne position rate, relayed by PX4 as heard) and the simulator's own default. It was 10 Hz:
#: each planner then took 5 times the reports real vehicles hand it, once per own vehicle (4 x 25
#: vehicles stepped at 1.6-1.9 Hz, issue 25).
DEFAULT_ADSB_RATE_HZ = 2.0
#: How far the simulated receivers hear (m) unless the mission sets it.
DEFAULT_ADSB_RANGE_M = 2000.0
#: Where a vehicle sends when its URL binds a wildcard or a name: the simulator's own machine.
LOOPBACK_HOST = "127.0.0.1"
#: What the simulator binds when some planner is on another machine: every interface.
ANY_HOST = "0.0.0.0"


def _planner_host(url_host: str, field: str, override: str | None) -> str:
    """The IPv4 address a simulated vehicle sends to: `override`, else its `udpin:` URL's address
    (a wildcard or ``localhost``: this machine)."""
    host = override if override is not None else url_host
    if host in ("localhost", ANY_HOST):
        return LOOPBACK_HOST
    try:
        return str(ipaddress.IPv4Address(host))
    except ValueError:
        where = "--planner-host" if override is not None else field
        raise ConfigError(
            where, f"the built-in simulator sends to an IPv4 address, got {host!r} (give --planner-host SWARM=ADDRESS)"
        ) from None


def build_manifest(
    plan: MissionPlan,
    *,
    ground_truth_csv: Path | None = None,
    gcs_port: int | None = None,
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    planner_hosts: dict[str, str] | None = None,
    bind_host: str | None = None,
) -> dict[str, Any]:
    """The simulator manifest (a JSON-ready dict) for every vehicle of a resolved mission.

    `overrides` maps a vehicle name (``S1-0``) to extra manifest keys for it (e.g. faults).
    `planner_hosts` maps a vehicle name, a swarm name or ``*`` to the IPv4 address its vehicles
    send to (default: each `udpin:` URL's own address). `bind_host` is what the simulator binds:
    by default 127.0.0.1, or 0.0.0.0 when some vehicle sends off this machine.
    """
    hosts = dict(planner_hosts or {})
    if plan.frame is None:
        raise ConfigError(
            "origin", "the simulator needs a geographic mission: give origin, or the area in latlon_deg or a file"
        )
    knobs = dict(plan.sitl)
    origin = plan.frame.origin
    vehicles = []
    for v in plan.vehicles:
        field = f"swarms[{[s.name for s in plan.swarms].index(v.swarm)}].vehicles[{v.index}].url"
        if not v.url.startswith("udpin:") or v.port is None:
            raise ConfigError(field, f"the built-in simulator needs a udpin:ADDRESS:PORT url, got {v.url!r}")
        lat, lon, _ = (
            float(x) for x in plan.frame.enu_to_geodetic([float(v.start_enu_m[0]), float(v.start_enu_m[1]), 0.0])
        )
        name = vehicle_name(v.swarm, v.index)
        override = hosts.get(name, hosts.get(v.swarm, hosts.get("*")))
        entry: dict[str, Any] = {
            "name": name,
            "system_id": int(v.system_id),
            "host": _planner_host(v.url.split(":")[1], field, override),
            "port": int(v.port),
            "home": {"lat_deg": lat, "lon_deg": lon, "alt_amsl_m": float(origin.alt_amsl_m)},
            "faults": {k: val for k, val in v.faults.items() if val is not None},
        }
        if plan.signing_key_hex is not None:
            # The simulator signs with the mission's key and rejects what is not signed with it.
            entry["signing_key_hex"] = plan.signing_key_hex
        if overrides and name in overrides:
            extra = dict(overrides[name])
            entry["faults"].update(extra.pop("faults", {}))
            entry.update(extra)
        vehicles.append(entry)
    if bind_host is None:
        remote = any(not ipaddress.IPv4Address(e["host"]).is_loopback for e in vehicles)
        bind_host = ANY_HOST if remote else LOOPBACK_HOST
    manifest: dict[str, Any] = {
        "bind_host": bind_host,
        "physics_rate_hz": float(knobs.get("physics_rate_hz", 50.0)),
        "telemetry_rate_hz": float(knobs.get("telemetry_rate_hz", max(10.0, plan.rate_hz))),
        "gcs_port": knobs.get("gcs_port", gcs_port),
        "adsb": {
            "range_m": float(knobs.get("adsb_range_m", DEFAULT_ADSB_RANGE_M)),
            "rate_hz": float(knobs.get("adsb_rate_hz", DEFAULT_ADSB_RATE_HZ)),
        },
        "seed": int(seed),
        "ground_truth_csv": None if ground_truth_csv is None else str(ground_truth_csv),
        "ground_truth_rate_hz": 10.0,
        "vehicles": vehicles,
    }
    if manifest["telemetry_rate_hz"] > manifest["physics_rate_hz"]:
        manifest["physics_rate_hz"] = manifest["telemetry_rate_hz"]
    return manifest


def write_manifest(manifest: dict[str, Any], path: Path) -> Path:
    """Write the manifest as JSON, mode 0600 from its first byte and atomically; returns the path.

    Every manifest the bridge writes goes through here (`demo`, `sitl`, `faults`), because it may
    carry the signing key: a key anyone on the machine can read signs nothing worth trusting. So
    the file is born private: a new file in the same folder (`tempfile.mkstemp`: O_CREAT |
    O_EXCL, mode 0600 whatever the umask, no symlink followed), filled, flushed, then renamed
    over `path`. Neither an old file's wider mode nor a reader that opened it before ever sees
    the key, and a simulator starting meanwhile reads the old manifest or the whole new one.
    (`sitl.manifest.write_manifest_json` does the same on the simulator's side: the bridge writes
    the simulator's format as plain JSON without its code, see the module docstring.)
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(json.dumps(manifest, indent=2) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def in_process_simulator(manifest: dict[str, Any]) -> SimulatorHandle:
    """The built-in simulator of `manifest` in a background thread of this process
    (`sitl.simulator.SimulatorHandle`, not started): its vehicles' true state is readable
    directly, and it still speaks only MAVLink over UDP to the planners."""
    from sitl.manifest import manifest_from_dict
    from sitl.simulator import SimulatorHandle

    return SimulatorHandle(manifest_from_dict(manifest))


#: The line the simulator prints once every vehicle's socket is bound (sitl/cli.py).
READY_LINE = "sitl: ready"


@dataclass
class SimulatorProcess:
    """The built-in simulator as a subprocess (see the module docstring)."""

    manifest_path: Path
    log_path: Path | None = None
    ready_timeout_s: float = 20.0
    process: subprocess.Popen[bytes] | None = None
    _pump: threading.Thread | None = None

    def start(self) -> SimulatorProcess:
        """Start ``python -m sitl --manifest FILE`` and wait for its ready line.

        Its output is copied to `log_path` (or dropped). Raises LinkTimeoutError when it exits
        early or does not get ready within `ready_timeout_s`.
        """
        env = dict(os.environ)
        env["PYTHONUNBUFFERED"] = "1"
        from bridge.procs import popen_child

        self.process = popen_child(  # ends with us, even when we are killed outright
            [sys.executable, "-m", "sitl", "--manifest", str(self.manifest_path)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
        )
        ready = threading.Event()
        self._pump = threading.Thread(target=self._copy_output, args=(ready,), daemon=True, name="sitl-output")
        self._pump.start()
        deadline = time.monotonic() + self.ready_timeout_s
        while not ready.wait(0.05):
            if self.process.poll() is not None or time.monotonic() > deadline:
                code = self.process.poll()
                self.stop()
                where = f"; see {self.log_path}" if self.log_path else ""
                state = f"exited with status {code}" if code is not None else "not ready"
                raise LinkTimeoutError(f"the simulator ({state}{where})", self.ready_timeout_s)
        return self

    def _copy_output(self, ready: threading.Event) -> None:
        assert self.process is not None and self.process.stdout is not None
        sink = None
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            sink = self.log_path.open("wb")
        try:
            for line in self.process.stdout:
                if sink is not None:
                    sink.write(line)
                    sink.flush()
                if READY_LINE.encode() in line:
                    ready.set()
        finally:
            if sink is not None:
                sink.close()

    def running(self) -> bool:
        """True while the subprocess lives."""
        return self.process is not None and self.process.poll() is None

    def stop(self, *, timeout_s: float = STOP_BOUND_S) -> int | None:
        """SIGINT (what the simulator stops cleanly on), then SIGKILL after `timeout_s`, saying
        so; returns the exit status."""
        proc = self.process
        if proc is None:
            return None
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                LOG.error("the simulator did not stop within %g s of SIGINT: killed (SIGKILL)", timeout_s)
        if self._pump is not None:
            self._pump.join(timeout=2.0)
        return proc.returncode

    def __enter__(self) -> SimulatorProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
