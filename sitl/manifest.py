"""The simulator manifest: which vehicles to simulate, where, on which ports, with which faults.

JSON, written by the bridge from a mission (`swarmcover sitl MISSION.yaml`) or built here from
`--count N --home LAT,LON,ALT`. Format (docs/SITL.md has the full description):

    {"physics_rate_hz": 50, "telemetry_rate_hz": 10, "gcs_port": 14550 | null, "bind_host": "127.0.0.1",
     "adsb": {"range_m": 500, "rate_hz": 2, "pos_noise_m": 0, "loss": 0},
     "seed": 0, "ground_truth_csv": "truth.csv" | null, "setpoint_log_csv": "sp.csv" | null,
     "vehicles": [{"name": "v1", "system_id": 1, "host": "127.0.0.1", "port": 14540, "bind_port": null,
                   "home": {"lat_deg": .., "lon_deg": .., "alt_amsl_m": ..},
                   "max_speed_h_m_s": 12, "max_speed_v_m_s": 3,
                   "params": {"COM_OF_LOSS_T": 1.0},
                   "faults": {"loss_in": 0, "loss_out": 0, "latency_s": 0, "pos_noise_m": 0,
                              "vel_estimate_error_m_s": 0, "vel_estimate_tau_s": 2,
                              "link_cut_at_s": null, "silent_at_s": null, "refuse_arm": false,
                              "reboot_at_s": null, "refuse_modes_after_s": null},
                   "signing_key_hex": null}]}

Every field but `vehicles` (and each vehicle's `system_id`, `port`, `home`) has a default.
Unknown keys are errors, so a typo never passes silently. Validation names the field.

`host` is where a vehicle's planner listens (its own host in a deployment with one host per swarm,
docs/MULTIHOST.md); `bind_host` the address every vehicle socket binds. A socket bound to a
loopback address reaches only loopback peers (any of 127.0.0.0/8 on Linux), so a vehicle sending
to another machine needs `bind_host` "0.0.0.0" (every interface) or that interface's address.
"""

from __future__ import annotations

import ipaddress
import json
import math
import os
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from sitl.geodesy import GeodeticPoint, offset_point
from sitl.px4 import DEFAULT_PARAMS

DEFAULT_BASE_PORT = 14540
#: Where a vehicle sends and what the simulator binds unless the manifest says otherwise.
DEFAULT_HOST = "127.0.0.1"
DEFAULT_GCS_PORT = 14550
MAX_SYSTEM_ID = 255


class ManifestError(ValueError):
    """A manifest (or CLI) value is invalid; `field` is the dotted path to it."""

    def __init__(self, field_path: str, reason: str) -> None:
        super().__init__(f"{field_path}: {reason}")
        self.field = field_path
        self.reason = reason


@dataclass(frozen=True)
class Faults:
    """Fault knobs of one vehicle (docs/SITL.md "Fault knobs")."""

    loss_in: float = 0.0
    """Probability that an inbound datagram is dropped."""
    loss_out: float = 0.0
    """Probability that an outbound MAVLink message is dropped."""
    latency_s: float = 0.0
    """Added one-way delay (s) in each direction."""
    pos_noise_m: float = 0.0
    """Standard deviation (m) of the Gaussian noise on each reported position axis."""
    vel_estimate_error_m_s: float = 0.0
    """Standard deviation (m/s) of the error of the vehicle's own horizontal velocity estimate,
    per axis: a first-order Gauss-Markov process of correlation time `vel_estimate_tau_s`. The
    velocity loop tracks the estimate, as PX4's tracks its EKF2's, so the vehicle truly flies
    the setpoint minus the error, and reports the estimate (0 = the estimate is the truth)."""
    vel_estimate_tau_s: float = 2.0
    """Correlation time (s) of that error."""
    link_cut_at_s: float | None = None
    """Simulation time (s) at which the link is cut in both directions (the vehicle flies on)."""
    link_cut_for_s: float | None = None
    """How long the cut lasts (s); None = for good."""
    silent_at_s: float | None = None
    """Simulation time (s) after which the vehicle sends nothing (it still obeys what it hears)."""
    refuse_arm: bool = False
    """Pre-arm checks fail: arming is denied and SYS_STATUS clears the pre-arm bit."""
    reboot_at_s: float | None = None
    """Simulation time (s) of an autopilot reboot: silent for a few seconds, then back disarmed."""
    refuse_modes_after_s: float | None = None
    """Simulation time (s) from which every mode command (DO_SET_MODE, SET_MODE) is refused:
    COMMAND_ACK DENIED and the mode unchanged. PX4's own failsafes still change the mode."""


@dataclass(frozen=True)
class AdsbConfig:
    """The traffic receiver every vehicle carries (ADSB_VEHICLE reports of the others)."""

    range_m: float = 500.0
    """Other vehicles within this 3-D distance (m) are reported; 0 turns traffic off."""
    rate_hz: float = 2.0
    """Reports per second per reported vehicle. 2 Hz as the real autopilots' receivers: ADS-B
    Out broadcasts an airborne position at 2 Hz (1090ES, DO-260B), which PX4 v1.17 relays as it
    hears it (every ADSB_VEHICLE re-sent on all its links) and ArduCopter 4.6 re-sends about once
    a second (../shared/px4-sitl/README.md, ../shared/ardupilot-sitl/README.md)."""
    pos_noise_m: float = 0.0
    """Standard deviation (m) of the noise on each reported position axis."""
    loss: float = 0.0
    """Probability that a report is dropped (on top of the link's loss_out)."""


@dataclass(frozen=True)
class VehicleConfig:
    """One simulated vehicle."""

    name: str
    system_id: int
    port: int
    """UDP port on `host` the vehicle sends to (where the offboard client listens)."""
    home: GeodeticPoint
    host: str = DEFAULT_HOST
    """IPv4 address the vehicle sends to: its planner's host (PX4's `mavlink start -t` partner)."""
    bind_port: int | None = None
    """Local UDP port the vehicle binds (PX4 uses 14580+i); None = any free port."""
    max_speed_h_m_s: float = 12.0
    max_speed_v_m_s: float = 3.0
    """Max climb rate (m/s); the max descent rate is half of it, as PX4's defaults (3 / 1.5)."""
    lag_tau_s: float = 0.0
    accel_limit_m_s2: float | None = None
    velocity_model: str = "px4"
    """"px4": PX4 v1.17's velocity loop and SIH drag (sitl/kinematics.py); "first_order": the
    setpoint through `lag_tau_s` and `accel_limit_m_s2` (0 / null: followed at once). A manifest
    that gives a lag or an acceleration limit and no model gets "first_order"."""
    faults: Faults = field(default_factory=Faults)
    params: tuple[tuple[str, float], ...] = ()
    """PX4 parameter overrides at boot, as (name, value) pairs (JSON: an object); names must be
    ones the simulator knows (sitl.px4.DEFAULT_PARAMS)."""
    signing_key_hex: str | None = field(default=None, repr=False)
    """MAVLink 2 signing key (64 hex digits); with it, unsigned commands are rejected. Kept out
    of `repr`, so a logged vehicle config never shows the secret."""


@dataclass(frozen=True)
class Manifest:
    """A whole simulation."""

    vehicles: tuple[VehicleConfig, ...]
    physics_rate_hz: float = 50.0
    telemetry_rate_hz: float = 10.0
    gcs_port: int | None = DEFAULT_GCS_PORT
    bind_host: str = DEFAULT_HOST
    """IPv4 address every vehicle socket binds: a loopback address, "0.0.0.0" (every interface) or
    one interface's address. The GCS watch stream always goes to 127.0.0.1."""
    adsb: AdsbConfig = field(default_factory=AdsbConfig)
    seed: int = 0
    ground_truth_csv: str | None = None
    ground_truth_rate_hz: float = 10.0
    setpoint_log_csv: str | None = None
    """Where to write one row per setpoint message received (`time_s, monotonic_s, system_id,
    msg`: when the loop read it, in simulation seconds and on the simulator's wall clock,
    CLOCK_MONOTONIC by default): for measuring setpoint period jitter."""

    def __post_init__(self) -> None:
        validate(self)


# --- validation ---------------------------------------------------------------------------


def _check_prob(path: str, value: float) -> None:
    if not (0.0 <= value <= 1.0):
        raise ManifestError(path, f"must be a probability in [0, 1], got {value!r}")


def _check_nonneg(path: str, value: float | None, *, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if value is None or not (math.isfinite(value) and value >= 0.0):
        raise ManifestError(path, f"must be a finite number >= 0, got {value!r}")


def _check_positive(path: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ManifestError(path, f"must be a finite number > 0, got {value!r}")


def _check_port(path: str, value: int | None, *, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if not isinstance(value, int) or isinstance(value, bool) or not (1 <= value <= 65535):
        raise ManifestError(path, f"must be a UDP port 1..65535, got {value!r}")


def _ipv4(path: str, value: object) -> ipaddress.IPv4Address:
    """`value` as an IPv4 address (a literal: the simulator resolves no names)."""
    try:
        return ipaddress.IPv4Address(value if isinstance(value, str) else "")
    except ValueError:
        raise ManifestError(path, f"must be an IPv4 address such as 127.0.0.1, got {value!r}") from None


def validate(manifest: Manifest) -> None:
    """Raise ManifestError naming the first invalid field."""
    bind = _ipv4("bind_host", manifest.bind_host)
    _check_positive("physics_rate_hz", manifest.physics_rate_hz)
    _check_positive("telemetry_rate_hz", manifest.telemetry_rate_hz)
    _check_positive("ground_truth_rate_hz", manifest.ground_truth_rate_hz)
    if manifest.telemetry_rate_hz > manifest.physics_rate_hz:
        raise ManifestError("telemetry_rate_hz", "must not exceed physics_rate_hz")
    _check_port("gcs_port", manifest.gcs_port, allow_none=True)
    _check_nonneg("adsb.range_m", manifest.adsb.range_m)
    _check_positive("adsb.rate_hz", manifest.adsb.rate_hz)
    _check_nonneg("adsb.pos_noise_m", manifest.adsb.pos_noise_m)
    _check_prob("adsb.loss", manifest.adsb.loss)
    if not manifest.vehicles:
        raise ManifestError("vehicles", "must list at least one vehicle")
    seen_ids: set[int] = set()
    for i, v in enumerate(manifest.vehicles):
        p = f"vehicles[{i}]"
        if not isinstance(v.system_id, int) or not (1 <= v.system_id <= MAX_SYSTEM_ID):
            raise ManifestError(f"{p}.system_id", f"must be 1..{MAX_SYSTEM_ID}, got {v.system_id!r}")
        if v.system_id in seen_ids:
            raise ManifestError(f"{p}.system_id", f"duplicate system id {v.system_id}")
        seen_ids.add(v.system_id)
        _check_port(f"{p}.port", v.port)
        host = _ipv4(f"{p}.host", v.host)
        if host.is_unspecified:
            raise ManifestError(f"{p}.host", "must name the planner's host, not 0.0.0.0")
        if bind.is_loopback and not host.is_loopback:
            raise ManifestError(
                f"{p}.host",
                f"{v.host} is not a loopback address and the sockets bind {manifest.bind_host}, "
                "which reaches loopback peers only: give bind_host 0.0.0.0 or this machine's interface address",
            )
        _check_port(f"{p}.bind_port", v.bind_port, allow_none=True)
        _check_positive(f"{p}.max_speed_h_m_s", v.max_speed_h_m_s)
        _check_positive(f"{p}.max_speed_v_m_s", v.max_speed_v_m_s)
        _check_nonneg(f"{p}.lag_tau_s", v.lag_tau_s)
        if v.velocity_model not in ("px4", "first_order"):
            raise ManifestError(f"{p}.velocity_model", f"must be 'px4' or 'first_order', got {v.velocity_model!r}")
        if v.accel_limit_m_s2 is not None:
            _check_positive(f"{p}.accel_limit_m_s2", v.accel_limit_m_s2)
        f = v.faults
        _check_prob(f"{p}.faults.loss_in", f.loss_in)
        _check_prob(f"{p}.faults.loss_out", f.loss_out)
        _check_nonneg(f"{p}.faults.latency_s", f.latency_s)
        _check_nonneg(f"{p}.faults.pos_noise_m", f.pos_noise_m)
        _check_nonneg(f"{p}.faults.vel_estimate_error_m_s", f.vel_estimate_error_m_s)
        _check_positive(f"{p}.faults.vel_estimate_tau_s", f.vel_estimate_tau_s)
        for name in ("link_cut_at_s", "link_cut_for_s", "silent_at_s", "reboot_at_s", "refuse_modes_after_s"):
            _check_nonneg(f"{p}.faults.{name}", getattr(f, name), allow_none=True)
        for name, value in v.params:
            if name not in DEFAULT_PARAMS:
                raise ManifestError(f"{p}.params.{name}", "unknown parameter")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ManifestError(f"{p}.params.{name}", f"must be a finite number, got {value!r}")
        if v.signing_key_hex is not None:
            try:
                key = bytes.fromhex(v.signing_key_hex)
            except ValueError:
                key = b""
            if len(key) != 32:
                raise ManifestError(f"{p}.signing_key_hex", "must be 64 hex digits (a 32-byte key)")


# --- JSON ----------------------------------------------------------------------------------


def _take(data: dict[str, Any], path: str, allowed: set[str]) -> None:
    if not isinstance(data, dict):
        raise ManifestError(path or "manifest", f"must be a JSON object, got {type(data).__name__}")
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ManifestError(f"{path}.{unknown[0]}" if path else unknown[0], "unknown key")


def _num(data: dict[str, Any], key: str, path: str, default: Any) -> Any:
    value = data.get(key, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ManifestError(f"{path}{key}", f"must be a number, got {value!r}")
    return value


def _int(data: dict[str, Any], key: str, path: str, default: Any) -> Any:
    value = data.get(key, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise ManifestError(f"{path}{key}", f"must be an integer, got {value!r}")
    return value


_FAULT_KEYS = {f for f in Faults.__dataclass_fields__}
_ADSB_KEYS = {f for f in AdsbConfig.__dataclass_fields__}
_VEHICLE_KEYS = {f for f in VehicleConfig.__dataclass_fields__}
_TOP_KEYS = {f for f in Manifest.__dataclass_fields__}


def _faults_from(data: dict[str, Any], path: str) -> Faults:
    _take(data, path, _FAULT_KEYS)
    d = Faults()
    refuse = data.get("refuse_arm", d.refuse_arm)
    if not isinstance(refuse, bool):
        raise ManifestError(f"{path}.refuse_arm", f"must be true or false, got {refuse!r}")
    kw = {k: _num(data, k, path + ".", getattr(d, k)) for k in _FAULT_KEYS if k != "refuse_arm"}
    return Faults(refuse_arm=refuse, **kw)


def _home_from(data: Any, path: str) -> GeodeticPoint:
    _take(data, path, {"lat_deg", "lon_deg", "alt_amsl_m"})
    values = {}
    for key in ("lat_deg", "lon_deg", "alt_amsl_m"):
        if key not in data:
            raise ManifestError(f"{path}.{key}", "missing")
        values[key] = _num(data, key, path + ".", None)
    try:
        return GeodeticPoint(**values)
    except ValueError as exc:
        raise ManifestError(path, str(exc)) from exc


def _vehicle_from(data: Any, path: str) -> VehicleConfig:
    _take(data, path, _VEHICLE_KEYS)
    for key in ("system_id", "port", "home"):
        if key not in data:
            raise ManifestError(f"{path}.{key}", "missing")
    d = VehicleConfig(name="", system_id=1, port=1, home=GeodeticPoint(0.0, 0.0, 0.0))
    system_id = _int(data, "system_id", path + ".", None)
    name = data.get("name", f"v{system_id}")
    if not isinstance(name, str) or not name:
        raise ManifestError(f"{path}.name", f"must be a non-empty string, got {name!r}")
    params = data.get("params", {})
    if not isinstance(params, dict):
        raise ManifestError(f"{path}.params", "must be an object of parameter name -> number")
    key_hex = data.get("signing_key_hex")
    if key_hex is not None and not isinstance(key_hex, str):
        raise ManifestError(f"{path}.signing_key_hex", "must be a hex string or null")
    model = data.get("velocity_model")
    if model is None:
        old_knobs = bool(data.get("lag_tau_s")) or data.get("accel_limit_m_s2") is not None
        model = "first_order" if old_knobs else d.velocity_model
    return VehicleConfig(
        velocity_model=model,
        name=name,
        system_id=system_id,
        port=_int(data, "port", path + ".", None),
        host=data.get("host", DEFAULT_HOST),
        bind_port=_int(data, "bind_port", path + ".", None),
        home=_home_from(data["home"], f"{path}.home"),
        max_speed_h_m_s=_num(data, "max_speed_h_m_s", path + ".", d.max_speed_h_m_s),
        max_speed_v_m_s=_num(data, "max_speed_v_m_s", path + ".", d.max_speed_v_m_s),
        lag_tau_s=_num(data, "lag_tau_s", path + ".", d.lag_tau_s),
        accel_limit_m_s2=_num(data, "accel_limit_m_s2", path + ".", None),
        faults=_faults_from(data.get("faults", {}), f"{path}.faults"),
        params=tuple(sorted(params.items())),
        signing_key_hex=key_hex,
    )


def manifest_from_dict(data: Any) -> Manifest:
    """Build and validate a Manifest from parsed JSON."""
    _take(data, "", _TOP_KEYS)
    if "vehicles" not in data:
        raise ManifestError("vehicles", "missing")
    if not isinstance(data["vehicles"], list):
        raise ManifestError("vehicles", "must be a list")
    adsb_data = data.get("adsb", {})
    _take(adsb_data, "adsb", _ADSB_KEYS)
    da = AdsbConfig()
    adsb = AdsbConfig(**{k: _num(adsb_data, k, "adsb.", getattr(da, k)) for k in _ADSB_KEYS})
    truth = data.get("ground_truth_csv")
    if truth is not None and not isinstance(truth, str):
        raise ManifestError("ground_truth_csv", "must be a path string or null")
    setpoint_log = data.get("setpoint_log_csv")
    if setpoint_log is not None and not isinstance(setpoint_log, str):
        raise ManifestError("setpoint_log_csv", "must be a path string or null")
    vehicles = tuple(_vehicle_from(v, f"vehicles[{i}]") for i, v in enumerate(data["vehicles"]))
    try:
        return Manifest(
            vehicles=vehicles,
            physics_rate_hz=_num(data, "physics_rate_hz", "", 50.0),
            telemetry_rate_hz=_num(data, "telemetry_rate_hz", "", 10.0),
            gcs_port=_int(data, "gcs_port", "", DEFAULT_GCS_PORT),
            bind_host=data.get("bind_host", DEFAULT_HOST),
            adsb=adsb,
            seed=_int(data, "seed", "", 0),
            ground_truth_csv=truth,
            ground_truth_rate_hz=_num(data, "ground_truth_rate_hz", "", 10.0),
            setpoint_log_csv=setpoint_log,
        )
    except TypeError as exc:  # a None where a number is required
        raise ManifestError("manifest", str(exc)) from exc


def load_manifest(path: str | Path) -> Manifest:
    """Read and validate a manifest JSON file."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ManifestError("manifest", f"cannot read {path}: {exc.strerror}") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ManifestError("manifest", f"{path} is not valid JSON: {exc}") from exc
    return manifest_from_dict(data)


def manifest_to_dict(manifest: Manifest) -> dict[str, Any]:
    """The JSON-ready form of `manifest` (round-trips through `manifest_from_dict`)."""
    data = asdict(manifest)
    data["vehicles"] = [dict(v, params=dict(v["params"])) for v in data["vehicles"]]
    return data


def write_manifest(manifest: Manifest, path: str | Path) -> None:
    """Write `manifest` as JSON, owner-only (`write_manifest_json`)."""
    write_manifest_json(manifest_to_dict(manifest), path)


def write_manifest_json(data: dict[str, Any], path: str | Path) -> Path:
    """Write a manifest's JSON form to `path`, mode 0600 whatever the umask; returns the path.

    A manifest may carry a vehicle's ``signing_key_hex``: a key anyone on the machine can read
    signs nothing worth trusting. So the file is born private: a new file in the same folder
    (`tempfile.mkstemp`: O_CREAT | O_EXCL, mode 0600, no symlink followed), filled, flushed to
    disk, then renamed over `path`. Neither an old file's wider mode nor a reader that opened it
    before ever sees the key, and a simulator starting meanwhile reads the old manifest or the
    whole new one, never half of one. (The bridge's `write_manifest` does the same: sitl imports
    nothing from it.)
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(json.dumps(data, indent=2) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return target


def manifest_for_count(
    count: int,
    home: GeodeticPoint,
    *,
    spacing_m: float = 5.0,
    base_port: int = DEFAULT_BASE_PORT,
    bind_base_port: int | None = None,
    host: str = DEFAULT_HOST,
    faults: Faults | None = None,
    params: dict[str, float] | None = None,
    **options: Any,
) -> Manifest:
    """N vehicles in PX4 multi-vehicle SITL style: vehicle i has system id i+1, sends to
    host:base_port+i, and spawns `i * spacing_m` east of `home` (its own home and local origin)."""
    if not isinstance(count, int) or count < 1:
        raise ManifestError("count", f"must be a positive integer, got {count!r}")
    if count > MAX_SYSTEM_ID:
        raise ManifestError("count", f"at most {MAX_SYSTEM_ID} vehicles (one system id each)")
    _check_nonneg("spacing_m", spacing_m)
    _check_port("base_port", base_port)
    if base_port + count - 1 > 65535:
        raise ManifestError("base_port", f"{base_port}+{count} runs past port 65535")
    vehicles = tuple(
        VehicleConfig(
            name=f"v{i + 1}",
            system_id=i + 1,
            port=base_port + i,
            host=host,
            bind_port=None if bind_base_port is None else bind_base_port + i,
            home=offset_point(home, north_m=0.0, east_m=i * spacing_m),
            faults=faults or Faults(),
            params=tuple(sorted((params or {}).items())),
        )
        for i in range(count)
    )
    return Manifest(vehicles=vehicles, **options)
