"""The intruder campaign (issue 23): a covering swarm flown by the real planner, one aircraft that
reacts to nobody flown through it, scored from the simulator's ground truth.

    python benchmarks/intruder_campaign.py --runs 8 --seed 1 --out out/intruder
    python benchmarks/intruder_campaign.py --runs 4 --case head_on --speed-fraction 1.0 --out out/intruder_h1
    python benchmarks/intruder_campaign.py --runs 4 --speed-fraction 1.5 --out out/intruder_fast
    python benchmarks/intruder_campaign.py --runs 100 --seed 1 --speed-fraction 0.5:1.0 --out out/intruder100
    python benchmarks/intruder_campaign.py --autopilot px4 --runs 5 --code-commit HEAD --out out/intruder_px4
    python benchmarks/intruder_campaign.py --autopilot ardupilot --runs 3 --case head_on,crossing,hover --out out/intruder_ap

Each run is a product user's flight, nothing in process: the built-in simulator
(``python -m sitl --manifest FILE``), ``swarmcover fly MISSION --swarm S1 --duration D
--land-at-end`` as a subprocess over UDP on 127.0.0.1, and the intruder, a plain pymavlink script
in this process (`intruder_pilot.py`). The planner's mission is the shipped geographic Example 2
with S2 removed: S1's four vehicles cover the pentagon alone. The intruder is an extra vehicle of
the simulator's manifest only (system id `INTRUDER_SYSTEM_ID`, so ICAO 0xC0FFEE00 + id): its address
belongs to no swarm of the mission the planner flies, and the planner hears it only as its own
vehicles' receivers relay its ADS-B. Why not fly the whole Example 2 and take S2-0 as the
intruder (the issue's first experiment): S2's three other vehicles would sit on the ground as
obstacles, and that case (a known swarm's vehicle that departs from its law) needs S2's planner
too; an unknown address is the case every non-cooperating aircraft falls into first.

The intruder's home, where it waits disarmed and climbs, is `intruder_geometry.STAND_OFF_M`
outside the area (never on a covering start; checked), and the planner is started only once the
ground truth shows it there, disarmed, on the ground. It arms as PX4 wants (setpoints, OFFBOARD,
arm), climbs to the mission altitude and waits until the swarm is covering: its receiver hears
every covering vehicle up and calm (settled on its cell, `intruder_pilot.CALM_SPEED_M_S`; or
`--calm-timeout-s` after they are up), then `--start-delay-s` more. It then flies its case (`--case`: transit, head_on, crossing,
hover; see `intruder_geometry.decide_encounter`) at `--speed-fraction` x S1's max speed
(one value, ``LOW:HIGH`` drawn uniformly per run, or a comma list cycled through), velocity
setpoints at 10 Hz, and holds outside the area after it, listening for the swarm to settle again.
`TAIL_S` after that (at most `MAX_TAIL_S` after the line) the harness ends the covering flight as
an operator would, with SIGINT (`fly` holds, lands as `--land-at-end` asks, exits 0);
`--duration` is only a backstop.

Scored from the ground-truth CSV (50 Hz here), not telemetry: the least disc-to-disc clearance
between the intruder and each covering vehicle while both are above 3 m and within 3 m of each
other's height (`bridge.apps.flown`'s rule), contact samples and seconds, whether the intruder's
line really met its target (its closest approach to where the target was when the line started),
the covering vehicles' own clearance, the planner's exit status and convergence (its report).
Speed fractions above 1.0 are reported as their own class.

`--autopilot px4|ardupilot` flies the same runs on real autopilots instead (`bridge.apps.demo.Backend`,
the backend ``swarmcover sitl MISSION --autopilot px4`` runs): S1's four vehicles are real PX4
(SIH) or ArduCopter SITL instances, and so is the intruder. The backend is started from a second
mission, the planner's plus a one-vehicle swarm ``X`` (`write_vehicle_mission`): X gets its own
instance, its own link port (the planner mission's fifth port, where the intruder's script
listens), ICAO `INTRUDER_ICAO` (no swarm's), and the backend's ADS-B receivers hear it as any
other aircraft (and it hears S1). The planner flies the mission without X, with the same S1
vehicles, system ids and ports, so it knows nothing of X but what its vehicles' receivers relay.
On PX4 the instance number is the vehicle's index in the mission and its system id that plus one,
so the intruder is system id 5; on ArduCopter it keeps `INTRUDER_SYSTEM_ID`. The intruder is
flown as its firmware wants (`intruder_pilot`: PX4's OFFBOARD sequence; ArduCopter's GUIDED, arm,
takeoff). Ground truth is the backend's CSV (PX4's SIH state, ArduPilot's SIM_STATE) at the
backends' 10 Hz, interpolated to 50 Hz for scoring (`intruder_geometry.resample_tracks`), on the
monotonic clock the backend counts from. The backend runs in this process, from this source tree
(the planner from `--code-root`/`--code-commit`): the summary records both trees' state. Output in `--out`: one folder per run
(mission, manifest, truth.csv, the planner's log and report, sitl.log), ``runs.csv``,
``summary.json``; the table is printed. Every process ends with the harness: children are
started through `bridge.procs.popen_child` (they die with it) and stopped in `finally`.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
for entry in (str(ROOT), str(HERE)):
    if entry not in sys.path:
        sys.path.insert(0, entry)

from bridge.apps.netports import free_udp_port_block  # noqa: E402
from bridge.errors import SwarmcoverError  # noqa: E402
from bridge.backends.builtin import SimulatorProcess, build_manifest, write_manifest  # noqa: E402
from bridge.mission import MissionPlan, load_and_resolve  # noqa: E402
from bridge.procs import popen_child, stop_child  # noqa: E402
from intruder_geometry import (  # noqa: E402
    CASES,
    HOVER_S,
    STAND_OFF_M,
    Score,
    area_polygon,
    distribution,
    read_truth_tracks,
    resample_tracks,
    score_run,
    staging_point,
    transit_line,
)
from intruder_pilot import IntruderPilot, PilotConfig  # noqa: E402

if TYPE_CHECKING:
    from bridge.apps.demo import Backend

SOURCE_MISSION = ROOT / "configs" / "paper_example2_geo.yaml"
COVERING_SWARM = "S1"
#: The intruder's system id: none of the mission's (S1 is 1..4); its ICAO is 0xC0FFEE00 + it.
INTRUDER_SYSTEM_ID = 42
SIM_ICAO_BASE = 0xC0FFEE00
#: The intruder's ICAO address on every backend (the built-in simulator derives it from the system
#: id; on a real backend the vehicle mission gives it): no vehicle of the planner's mission has it.
INTRUDER_ICAO = SIM_ICAO_BASE + INTRUDER_SYSTEM_ID
#: The backends the campaign flies on.
AUTOPILOTS = ("builtin", "px4", "ardupilot")
#: The vehicle mission's one-vehicle swarm of the intruder (never in the planner's mission).
INTRUDER_SWARM = "X"
#: UDP port ranges the real autopilots bind or send to on their own (PX4 instance i: 13030+i ..
#: 19450+i; ArduCopter instance 20+: 5501+10i, 5762+10i): a planner block is never drawn there.
RESERVED_PORTS = ((5000, 7000), (13000, 19500))
#: Ground truth rate (Hz): at 6 m/s closing speed a 0.02 s sample moves the minimum by < 0.06 m.
TRUTH_RATE_HZ = 50.0
#: Seconds allowed, on top of the flight, for the planner's start (links, preflight, numba warm-up)
#: and its landing; past them the run is stopped and recorded as such.
PLANNER_OVERHEAD_S = 120.0
#: Seconds the planner keeps covering after the swarm settled again behind the intruder, and the
#: most it waits for that after the intruder's line.
TAIL_S = 3.0
MAX_TAIL_S = 40.0
#: The runs.csv columns, in order.
COLUMNS = (
    "run",
    "autopilot",
    "case",
    "speed_fraction",
    "speed_m_s",
    "exit_code",
    "outcome",
    "converged",
    "converged_after_s",
    "min_clearance_m",
    "closest_vehicle",
    "contact_samples",
    "contact_s",
    "encounter_miss_m",
    "real_encounter",
    "target",
    "crossing_angle_deg",
    "trigger",
    "line_start_s",
    "line_end_s",
    "resettled_after_s",
    "swarm_min_clearance_m",
    "min_horizontal_clearance_m",
    "height_difference_at_closest_m",
    "intruder_error",
    "wall_s",
    "folder",
)


@dataclass(frozen=True)
class RunSpec:
    """One run: its index (its random draws come from `seed` and it alone), case and speed."""

    index: int
    case: str
    speed_fraction: float
    seed: int


@dataclass(frozen=True)
class Options:
    """What every run of a campaign shares."""

    altitude_m: float | None = None
    """The covering swarm's altitude (None: the mission's, 20 m)."""
    start_delay_s: float = 2.0
    """Seconds after the swarm is covering (every vehicle up and calm) before the intruder starts its line."""
    calm_timeout_s: float = 90.0
    """Seconds after the swarm is up after which the intruder starts even if it never calmed."""
    past_aim_m: float | None = None
    """End head_on and crossing lines this far past the target (None: out of the area, the campaign's)."""
    code_root: Path = ROOT
    """The source tree the planner process runs from (its working directory, first on its path):
    another tree (e.g. ``git archive`` of an older commit) flies the same runs on older code."""
    autopilot: str = "builtin"
    """The vehicles: the built-in simulator, or real PX4 or ArduCopter instances (`AUTOPILOTS`)."""
    px4_path: str | None = None
    """A PX4 SITL build or tarball (None: the backend's default, ``../shared/px4-sitl``)."""
    ardupilot_path: str | None = None
    """An ArduCopter SITL build or tarball (None: ``../shared/ardupilot-sitl``)."""


def write_mission(run_dir: Path, base_port: int, *, altitude_m: float | None) -> Path:
    """The planner's mission: Example 2 geo with only S1, its vehicles on `base_port`+i."""
    data = yaml.safe_load(SOURCE_MISSION.read_text(encoding="utf-8"))
    data["name"] = "intruder-campaign"
    data["swarms"] = [s for s in data["swarms"] if s["name"] == COVERING_SWARM]
    swarm = data["swarms"][0]
    if altitude_m is not None:
        swarm["altitude_m"] = float(altitude_m)
    for i, vehicle in enumerate(swarm["vehicles"]):
        vehicle["url"] = f"udpin:127.0.0.1:{base_port + i}"
        vehicle["system_id"] = i + 1
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "mission.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def intruder_system_id(autopilot: str, plan: MissionPlan) -> int:
    """The intruder's system id: PX4 SITL gives instance i id i+1 and the intruder is the vehicle
    mission's last vehicle; the other backends take `INTRUDER_SYSTEM_ID`."""
    return len(plan.vehicles) + 1 if autopilot == "px4" else INTRUDER_SYSTEM_ID


def write_vehicle_mission(run_dir: Path, mission: Path, *, port: int, system_id: int) -> Path:
    """The mission a real backend is started from: the planner's `mission` plus swarm
    INTRUDER_SWARM, one vehicle on `port` with `system_id` and INTRUDER_ICAO. Its start here is a
    placeholder inside the area (the schema refuses a start outside it, rightly for a vehicle a
    planner flies); `vehicle_plan` moves it to the intruder's home."""
    data = yaml.safe_load(mission.read_text(encoding="utf-8"))
    swarm = data["swarms"][0]
    vertices = np.asarray(load_and_resolve(mission).area.vertices_enu_m, dtype=float)
    middle = np.array(area_polygon(vertices).centroid.coords[0])
    data["name"] = "intruder-campaign-vehicles"
    data["swarms"].append(
        {
            "name": INTRUDER_SWARM,
            "radius_m": swarm["radius_m"],
            "max_speed_m_s": swarm["max_speed_m_s"],
            "gain": swarm.get("gain", 1.0),
            "altitude_m": swarm.get("altitude_m", 20.0),
            "vehicles": [
                {
                    "start_enu_m": [round(float(middle[0]), 3), round(float(middle[1]), 3)],
                    "url": f"udpin:127.0.0.1:{port}",
                    "system_id": system_id,
                    "icao_address": INTRUDER_ICAO,
                }
            ],
        }
    )
    path = run_dir / "vehicles.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def vehicle_plan(path: Path, planner_plan: MissionPlan, home_enu_m: np.ndarray) -> MissionPlan:
    """`write_vehicle_mission`'s file resolved, with the intruder's start moved to `home_enu_m`
    (outside the area), and checked against the planner's mission: the same S1 vehicles (system
    ids, ports, ICAO addresses, starts), in the same order (PX4's instance numbers)."""
    plan = load_and_resolve(path)
    swarms = []
    for swarm in plan.swarms:
        if swarm.name == INTRUDER_SWARM:
            (vehicle,) = swarm.vehicles
            home = np.array([float(home_enu_m[0]), float(home_enu_m[1])])
            home.setflags(write=False)
            swarm = replace(swarm, vehicles=(replace(vehicle, start_enu_m=home),))
        swarms.append(swarm)
    plan = replace(plan, swarms=tuple(swarms))
    covering = [v for v in plan.vehicles if v.swarm != INTRUDER_SWARM]

    def key(v: Any) -> tuple[Any, ...]:
        return (v.swarm, v.index, v.global_index, v.system_id, v.port, v.icao_address, tuple(v.start_enu_m))

    if [key(v) for v in covering] != [key(v) for v in planner_plan.vehicles]:
        raise ValueError("the vehicle mission's covering vehicles differ from the planner's")
    if INTRUDER_ICAO in {v.icao_address for v in planner_plan.vehicles}:
        raise ValueError(f"ICAO 0x{INTRUDER_ICAO:X} is a vehicle of the planner's mission")
    return plan


def port_block(count: int) -> int:
    """`free_udp_port_block(count)` clear of RESERVED_PORTS (a block there would be one a real
    autopilot binds or sends its other links to, and the backend refuses it)."""
    for _ in range(50):
        base = free_udp_port_block(count)
        if not any(lo <= base + count - 1 and base <= hi for lo, hi in RESERVED_PORTS):
            return base
    raise RuntimeError(f"no free block of {count} UDP ports outside {RESERVED_PORTS}")


def intruder_manifest(plan: MissionPlan, *, truth_csv: Path, home_enu_m: np.ndarray, port: int) -> dict[str, Any]:
    """The simulator's manifest for the planner's mission plus the intruder (system id
    INTRUDER_SYSTEM_ID, on `port`, at `home_enu_m`): the simulator relays every vehicle's ADS-B to
    the others, so S1's receivers hear it and it hears S1."""
    ids = {int(v.system_id) for v in plan.vehicles}
    if INTRUDER_SYSTEM_ID in ids:
        raise ValueError(f"system id {INTRUDER_SYSTEM_ID} is the mission's")
    manifest = build_manifest(plan, ground_truth_csv=truth_csv)
    manifest["ground_truth_rate_hz"] = TRUTH_RATE_HZ
    frame = plan.require_frame("place the intruder")
    lat, lon, _ = (float(x) for x in frame.enu_to_geodetic([float(home_enu_m[0]), float(home_enu_m[1]), 0.0]))
    manifest["vehicles"].append(
        {
            "name": "INTRUDER",
            "system_id": INTRUDER_SYSTEM_ID,
            "port": port,
            "home": {"lat_deg": lat, "lon_deg": lon, "alt_amsl_m": float(frame.origin.alt_amsl_m)},
        }
    )
    return manifest


def check_clear_of_starts(plan: MissionPlan, home_enu_m: np.ndarray, *, intruder_radius_m: float) -> None:
    """The intruder's home must not overlap any covering vehicle's start disc (with 1 m to spare)."""
    for v in plan.vehicles:
        radius = next(s.params.radius_m for s in plan.swarms if s.name == v.swarm)
        gap = float(np.linalg.norm(np.asarray(v.start_enu_m[:2]) - home_enu_m)) - radius - intruder_radius_m
        if gap < 1.0:
            raise ValueError(
                f"the intruder's home {home_enu_m.round(1)} is {gap:.1f} m from {v.swarm}-{v.index}'s start"
            )


def wait_in_truth(
    truth_csv: Path,
    home_enu_m: np.ndarray,
    plan: MissionPlan,
    *,
    intruder_id: int = INTRUDER_SYSTEM_ID,
    height_tolerance_m: float = 0.1,
    timeout_s: float = 20.0,
) -> None:
    """Wait until the ground truth shows the intruder disarmed on the ground at its home (within
    `height_tolerance_m`: a real autopilot's physics puts a landed vehicle a few cm off its home
    altitude)."""
    frame = plan.require_frame("read the truth")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        last = None
        if truth_csv.exists():
            with truth_csv.open(newline="", encoding="utf-8") as handle:
                for row in csv.DictReader(handle):
                    if row["system_id"] == str(intruder_id):
                        last = row
        if last is not None:
            e, n, _ = (
                float(x)
                for x in frame.geodetic_to_enu(
                    float(last["lat_deg"]), float(last["lon_deg"]), float(last["alt_amsl_m"])
                )
            )
            at_home = math.hypot(e - home_enu_m[0], n - home_enu_m[1]) < 0.5
            if last["armed"] == "0" and abs(float(last["down_m"])) < height_tolerance_m and at_home:
                return
        time.sleep(0.5)
    raise TimeoutError(f"the ground truth never showed the intruder disarmed on the ground at {home_enu_m.round(1)}")


def planner_duration_s(
    case: str,
    home_enu_m: np.ndarray,
    vertices_enu_m: np.ndarray,
    *,
    altitude_m: float,
    speed_m_s: float,
    start_delay_s: float,
    calm_timeout_s: float,
) -> float:
    """The longest the planner may fly (`fly --duration`, counted from OFFBOARD): its climb, the
    wait for calm, the delay, the longest line the intruder can fly from its home (through the area
    and out), the hover, a tail. A backstop: the harness ends the flight TAIL_S after the line."""
    reach_m = float(np.max(np.linalg.norm(vertices_enu_m - home_enu_m, axis=1))) + STAND_OFF_M
    line_s = reach_m / speed_m_s * (2.0 if case == "hover" else 1.0) + 5.0  # + PX4's velocity response
    climb_s = altitude_m / 1.0 + 10.0
    return climb_s + calm_timeout_s + start_delay_s + line_s + (HOVER_S if case == "hover" else 0.0) + MAX_TAIL_S


@contextmanager
def _working_directory(path: Path) -> Iterator[None]:
    old = Path.cwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


def export_commit(rev: str, out: Path) -> Path:
    """`git archive` of `rev` under `out`: a tree nobody edits while the campaign flies (the work
    tree is shared with engineers whose changes in progress would otherwise be what is measured)."""
    sha = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short", rev], capture_output=True, text=True, check=True
    ).stdout.strip()
    target = out / f"code-{sha}"
    if not (target / "bridge").is_dir():
        target.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", sha], capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(target)], input=archive, check=True)
    return target


def end_covering_flight(planner: subprocess.Popen[bytes], pilot: IntruderPilot, *, deadline_s: float) -> int | None:
    """Wait for the planner; once the intruder is done and the swarm has settled again (TAIL_S
    later; at most MAX_TAIL_S after the intruder), end its flight as an operator would (SIGINT:
    `fly` holds, lands, as `--land-at-end` asks, and exits). Returns its exit status, None if it
    was still running at `deadline_s` (monotonic; it is then stopped by the caller)."""
    done_at: float | None = None
    settled_at: float | None = None
    interrupted = False
    while time.monotonic() < deadline_s:
        code = planner.poll()
        if code is not None:
            return code
        now = time.monotonic()
        if pilot.done.is_set() and done_at is None:
            done_at = now
        if pilot.resettled.is_set() and settled_at is None:
            settled_at = now
        due = (settled_at is not None and now - settled_at >= TAIL_S) or (
            done_at is not None and now - done_at >= MAX_TAIL_S
        )
        if due and not interrupted:
            planner.send_signal(signal.SIGINT)
            interrupted = True
        time.sleep(0.2)
    return None


class _Vehicles:
    """The run's vehicles: the built-in simulator from a manifest, or a real backend (`Backend`)
    from the vehicle mission. `start` returns once every vehicle is ready; `stop` ends them all."""

    def __init__(self, run_dir: Path, options: Options) -> None:
        self.run_dir = run_dir
        self.options = options
        self.sim: SimulatorProcess | None = None
        self.backend: Backend | None = None

    @property
    def real(self) -> bool:
        return self.options.autopilot != "builtin"

    def prepare(
        self, plan: MissionPlan, mission: Path, home_enu_m: np.ndarray, *, port: int, gcs_port: int, intruder_id: int
    ) -> None:
        """Write what the vehicles are started from (nothing runs yet)."""
        truth_csv = self.run_dir / "truth.csv"
        if not self.real:
            manifest = write_manifest(
                intruder_manifest(plan, truth_csv=truth_csv, home_enu_m=home_enu_m, port=port),
                self.run_dir / "manifest.json",
            )
            self.sim = SimulatorProcess(manifest, log_path=self.run_dir / "sitl.log")
            return
        from bridge.apps.demo import Backend

        path = write_vehicle_mission(self.run_dir, mission, port=port, system_id=intruder_id)
        self.backend = Backend(
            vehicle_plan(path, plan, home_enu_m),
            self.options.autopilot,
            self.run_dir,
            px4_path=self.options.px4_path,
            ardupilot_path=self.options.ardupilot_path,
            # PX4 instances send their GCS link somewhere: a port of the run's block nobody binds.
            gcs_port=gcs_port if self.options.autopilot == "px4" else None,
            truth_csv=truth_csv,
        )

    def start(self) -> None:
        if self.sim is not None:
            with _working_directory(self.options.code_root):  # `python -m sitl` imports from the code root too
                self.sim.start()
        if self.backend is not None:
            self.backend.start()  # from this (the main) thread: the instances die with it

    def stop(self) -> None:
        if self.sim is not None:
            self.sim.stop()
        if self.backend is not None:
            self.backend.stop()

    def truth_time_s(self, boot_s: float | None, mono_s: float | None) -> float | None:
        """An instant the pilot recorded, on the ground truth's clock: the built-in simulator's
        truth runs on the vehicles' boot clock, a real backend's on the monotonic clock from
        `Backend.truth_t0_s`."""
        if not self.real:
            return boot_s
        t0 = None if self.backend is None else self.backend.truth_t0_s
        return None if mono_s is None or t0 is None else round(mono_s - t0, 3)


def fly_run(spec: RunSpec, out: Path, options: Options = Options()) -> dict[str, Any]:
    """Fly one run in `out/run{index}` and return its runs.csv row (see the module docstring)."""
    rng = random.Random(spec.seed * 100_003 + spec.index)
    run_dir = out / f"run{spec.index:03d}"
    run_dir.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    base = port_block(6)  # S1's 4, the intruder's, and a GCS sink nobody binds
    mission = write_mission(run_dir, base, altitude_m=options.altitude_m)
    plan = load_and_resolve(mission)
    swarm = next(s for s in plan.swarms if s.name == COVERING_SWARM)
    frame = plan.require_frame("fly the intruder")
    vertices = np.asarray(plan.area.vertices_enu_m, dtype=float)
    area = area_polygon(vertices)
    transit_end = None
    if spec.case == "transit":
        home, transit_end = transit_line(area, rng)
    else:
        home = staging_point(area, rng.uniform(0.0, 2.0 * math.pi))
    check_clear_of_starts(plan, home, intruder_radius_m=swarm.params.radius_m)
    speed_m_s = spec.speed_fraction * swarm.params.max_speed_m_s
    intruder_id = intruder_system_id(options.autopilot, plan)
    vehicles = _Vehicles(run_dir, options)
    vehicles.prepare(plan, mission, home, port=base + 4, gcs_port=base + 5, intruder_id=intruder_id)
    duration_s = planner_duration_s(
        spec.case,
        home,
        vertices,
        altitude_m=swarm.altitude_m,
        speed_m_s=speed_m_s,
        start_delay_s=options.start_delay_s,
        calm_timeout_s=options.calm_timeout_s,
    )
    covering = {int(v.icao_address): int(v.system_id) for v in plan.vehicles}
    pilot = IntruderPilot(
        PilotConfig(
            port=base + 4,
            system_id=intruder_id,
            home_enu_m=(float(home[0]), float(home[1])),
            altitude_m=swarm.altitude_m,
            case=spec.case,
            speed_m_s=speed_m_s,
            covering_icao=covering,
            area_vertices_enu_m=tuple((float(x), float(y)) for x, y in vertices),
            start_delay_s=options.start_delay_s,
            calm_timeout_s=options.calm_timeout_s,
            past_aim_m=options.past_aim_m,
            transit_end_enu_m=None if transit_end is None else (float(transit_end[0]), float(transit_end[1])),
            firmware="ardupilot" if options.autopilot == "ardupilot" else "px4",
        ),
        frame.geodetic_to_enu,
    )
    planner: subprocess.Popen[bytes] | None = None
    exit_code: int | None = None
    try:
        vehicles.start()
        pilot.start()
        if not pilot.on_ground.wait(30.0 if vehicles.real else 20.0):
            raise TimeoutError(
                f"the intruder did not report on the ground ({pilot.record.error or pilot.record.phase})"
            )
        wait_in_truth(
            run_dir / "truth.csv",
            home,
            plan,
            intruder_id=intruder_id,
            height_tolerance_m=0.5 if vehicles.real else 0.1,
        )
        cmd = [
            sys.executable,
            "-m",
            "bridge.apps.cli",
            "fly",
            str(mission),
            "--swarm",
            COVERING_SWARM,
            "--duration",
            f"{duration_s:.1f}",
            "--land-at-end",
            "--no-live",
            "--report",
            str(run_dir / "report.json"),
        ]
        with (run_dir / "fly.log").open("wb") as log:
            planner = popen_child(
                cmd, cwd=options.code_root, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
            )
            pilot.allow_takeoff()
            exit_code = end_covering_flight(
                planner, pilot, deadline_s=time.monotonic() + duration_s + PLANNER_OVERHEAD_S
            )
    finally:
        if planner is not None and planner.poll() is None:
            stop_child(planner, name="planner", signals=(signal.SIGINT, signal.SIGTERM, signal.SIGKILL))
        pilot.stop()
        vehicles.stop()
    return row_for(
        spec,
        run_dir,
        plan,
        pilot,
        exit_code=exit_code,
        speed_m_s=speed_m_s,
        wall_s=time.monotonic() - started,
        intruder_id=intruder_id,
        vehicles=vehicles,
    )


def row_for(
    spec: RunSpec,
    run_dir: Path,
    plan: MissionPlan,
    pilot: IntruderPilot,
    *,
    exit_code: int | None,
    speed_m_s: float,
    wall_s: float,
    intruder_id: int = INTRUDER_SYSTEM_ID,
    vehicles: _Vehicles | None = None,
) -> dict[str, Any]:
    """The run's row: the ground truth's figures, the planner's report, the intruder's record."""
    swarm = next(s for s in plan.swarms if s.name == COVERING_SWARM)
    rec = pilot.record
    enc = rec.encounter
    report: dict[str, Any] = {}
    if (run_dir / "report.json").exists():
        report = json.loads((run_dir / "report.json").read_text(encoding="utf-8"))
    tracks = read_truth_tracks(run_dir / "truth.csv", plan.require_frame("score").geodetic_to_enu)
    real = vehicles is not None and vehicles.real
    if real:
        tracks = resample_tracks(tracks, TRUTH_RATE_HZ)
    on_truth = vehicles.truth_time_s if vehicles is not None else (lambda boot_s, mono_s: boot_s)
    line_start_s = on_truth(rec.line_start_boot_s, rec.line_start_mono_s)
    line_end_s = on_truth(rec.line_end_boot_s, rec.line_end_mono_s)
    covering_ids = [int(v.system_id) for v in plan.vehicles]
    score: Score = score_run(
        tracks,
        intruder_id=intruder_id,
        covering_ids=covering_ids,
        radius_sum_m=2.0 * swarm.params.radius_m,
        covering_radius_m=swarm.params.radius_m,
        line_start_s=line_start_s,
        target_id=None if enc is None else enc.target_system_id,
    )
    miss = score.encounter_miss_m
    return {
        "run": spec.index,
        "autopilot": "builtin" if vehicles is None else vehicles.options.autopilot,
        "case": spec.case,
        "speed_fraction": round(spec.speed_fraction, 4),
        "speed_m_s": round(speed_m_s, 3),
        "exit_code": exit_code,
        "outcome": report.get("outcome", "no report: the planner did not fly (see fly.log)"),
        "converged": report.get("converged"),
        "converged_after_s": report.get("converged_after_s"),
        "min_clearance_m": score.min_clearance_m,
        "closest_vehicle": score.closest_system_id,
        "contact_samples": score.contact_samples,
        "contact_s": round(score.contact_s, 3),
        "encounter_miss_m": miss,
        # The line passed within both radii of where a covering vehicle was: had it stayed, the
        # discs would have met.
        "real_encounter": miss is not None and miss < 2.0 * swarm.params.radius_m,
        "target": None if enc is None else enc.target_system_id,
        "crossing_angle_deg": None if enc is None else enc.crossing_angle_deg,
        "trigger": rec.trigger,
        # On the ground truth's clock.
        "line_start_s": line_start_s,
        "line_end_s": line_end_s,
        # How long after the intruder's line the swarm was calm again (its covering restored).
        "resettled_after_s": None
        if rec.resettled_boot_s is None or rec.line_end_boot_s is None
        else round(rec.resettled_boot_s - rec.line_end_boot_s, 2),
        "swarm_min_clearance_m": score.swarm_min_clearance_m,
        "min_horizontal_clearance_m": score.min_horizontal_clearance_m,
        "height_difference_at_closest_m": score.height_difference_at_closest_m,
        "intruder_error": rec.error,
        "wall_s": round(wall_s, 1),
        "folder": str(run_dir),
    }


def failed_row(spec: RunSpec, exc: BaseException, out: Path, *, autopilot: str = "builtin") -> dict[str, Any]:
    """The row of a run that did not get as far as a scored flight (the error says why)."""
    row: dict[str, Any] = {k: None for k in COLUMNS}
    row.update(
        run=spec.index,
        autopilot=autopilot,
        case=spec.case,
        speed_fraction=round(spec.speed_fraction, 4),
        contact_samples=0,
        contact_s=0.0,
        real_encounter=False,
        intruder_error=f"run failed: {type(exc).__name__}: {exc}",
        folder=str(out / f"run{spec.index:03d}"),
    )
    return row


def parse_speeds(text: str) -> list[tuple[float, float]]:
    """``1.0``, ``0.5:1.0`` (uniform) or a comma list of them -> (low, high) pairs."""
    out = []
    for part in text.split(","):
        low, _, high = part.strip().partition(":")
        lo, hi = float(low), float(high or low)
        if not (0.0 < lo <= hi) or not math.isfinite(hi):
            raise argparse.ArgumentTypeError(f"--speed-fraction: {part!r} is not a positive value or LOW:HIGH")
        out.append((lo, hi))
    return out


def campaign_specs(runs: int, seed: int, cases: Sequence[str], speeds: Sequence[tuple[float, float]]) -> list[RunSpec]:
    """Run k flies cases[k mod n] at speeds[(k div n) mod m], a range drawn from (seed, k)."""
    specs = []
    for k in range(runs):
        lo, hi = speeds[(k // len(cases)) % len(speeds)]
        fraction = random.Random(seed * 7919 + k).uniform(lo, hi) if hi > lo else lo
        specs.append(RunSpec(k, cases[k % len(cases)], fraction, seed))
    return specs


def code_state(root: Path) -> dict[str, Any]:
    """The commit the planner ran from and the files that differed from it (others' work in
    progress shares the tree): the figures belong to that code, not to a commit alone."""

    if (root / ".git").exists() is False and root.name.startswith("code-"):
        # An export of `export_commit`: exactly that commit, nothing modified.
        return {"root": str(root), "commit": root.name.removeprefix("code-"), "modified": [], "exported": True}

    def git(*args: str) -> str:
        done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, check=False)
        return done.stdout if done.returncode == 0 else ""

    return {
        "root": str(root),
        "commit": git("log", "-1", "--format=%h").strip() or None,
        # Porcelain lines are "XY path": the two status letters (either may be a space), then the path.
        "modified": [line[3:] for line in git("status", "--porcelain", "--untracked-files=no").splitlines()],
    }


def summarise(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The distributions by speed class: within the covering swarm's max speed, and faster."""

    def block(sel: list[dict[str, Any]]) -> dict[str, Any]:
        return {
            "runs": len(sel),
            "min_clearance_m": distribution([r["min_clearance_m"] for r in sel]),
            "min_horizontal_clearance_m": distribution([r.get("min_horizontal_clearance_m") for r in sel]),
            "runs_with_contact": sum(1 for r in sel if r["contact_samples"] > 0),
            "contact_samples": sum(r["contact_samples"] for r in sel),
            "contact_s": round(sum(r["contact_s"] for r in sel), 3),
            "real_encounters": sum(1 for r in sel if r["real_encounter"]),
            "converged": sum(1 for r in sel if r["converged"]),
            "resettled_after_line": sum(1 for r in sel if r["resettled_after_s"] is not None),
            "planner_exit_nonzero": sum(1 for r in sel if r["exit_code"] != 0),
            "intruder_errors": sum(1 for r in sel if r["intruder_error"]),
            "by_case": {
                c: distribution([r["min_clearance_m"] for r in sel if r["case"] == c])
                for c in CASES
                if any(r["case"] == c for r in sel)
            },
        }

    return {
        "within_max_speed": block([r for r in rows if r["speed_fraction"] <= 1.0 + 1e-9]),
        "faster_than_max_speed": block([r for r in rows if r["speed_fraction"] > 1.0 + 1e-9]),
    }


def _fmt(value: Any, spec: str = ".2f") -> str:
    return "-" if value is None else format(value, spec) if isinstance(value, float) else str(value)


def print_row(row: dict[str, Any]) -> None:
    print(
        f"| {row['run']} | {row['case']} | {row['speed_fraction']:.2f} | {_fmt(row['exit_code'])} | "
        f"{'yes' if row['converged'] else 'no'} / {_fmt(row['resettled_after_s'], '.0f')} | {_fmt(row['min_clearance_m'], '.3f')} | {row['contact_samples']} "
        f"({row['contact_s']:.2f} s) | {_fmt(row['encounter_miss_m'])} | {_fmt(row['target'])} | "
        f"{_fmt(row['crossing_angle_deg'], '.0f')} | {_fmt(row['swarm_min_clearance_m'], '.3f')} | "
        f"{row['intruder_error'] or ''} |",
        flush=True,
    )


def write_rows(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if row[k] is None else row[k]) for k in COLUMNS})


def wait_for_cpu(below_percent: float, *, unless_absent: Path | None, poll_s: float = 3.0) -> float:
    """Before a run (none of ours running): wait until the machine's CPU use over `poll_s` is
    under `below_percent`, or the file `unless_absent` does not exist (another campaign's marker:
    with it gone the machine is ours). Returns the last CPU figure (percent of all cores)."""
    import psutil

    waited_s = 0.0
    while True:
        if unless_absent is not None and not unless_absent.exists():
            return float(psutil.cpu_percent(0.5))
        cpu = float(psutil.cpu_percent(poll_s))
        if cpu < below_percent:
            return cpu
        waited_s += poll_s
        if waited_s % 60.0 < poll_s:
            print(f"waiting for CPU under {below_percent:.0f} % (now {cpu:.0f} %)", file=sys.stderr, flush=True)


def _parsed(row: dict[str, str]) -> dict[str, Any]:
    """A runs.csv row with its numbers and flags as the harness wrote them (empty: None)."""
    out: dict[str, Any] = {}
    for key in COLUMNS:
        text = row.get(key, "")
        if text == "":
            out[key] = None
        elif text in ("True", "False"):
            out[key] = text == "True"
        else:
            try:
                out[key] = int(text)
            except ValueError:
                try:
                    out[key] = float(text)
                except ValueError:
                    out[key] = text
    out["contact_samples"] = out["contact_samples"] or 0
    out["contact_s"] = out["contact_s"] or 0.0
    return out


def rescore(out: Path) -> list[dict[str, Any]]:
    """Score every run of `out/runs.csv` again from its folder's truth.csv (the line's start and
    target as the row recorded them) with this harness's scoring, and rewrite runs.csv and the
    summary's distributions: figures added to the scoring later are computed for runs flown before."""
    with (out / "runs.csv").open(newline="", encoding="utf-8") as handle:
        rows = [_parsed(r) for r in csv.DictReader(handle)]
    for row in rows:
        folder = Path(str(row["folder"]))
        if not (folder / "truth.csv").exists() or row["line_start_s"] is None:
            continue
        plan = load_and_resolve(folder / "mission.yaml")
        swarm = next(s for s in plan.swarms if s.name == COVERING_SWARM)
        autopilot = str(row.get("autopilot") or "builtin")
        tracks = read_truth_tracks(folder / "truth.csv", plan.require_frame("score").geodetic_to_enu)
        if autopilot != "builtin":
            tracks = resample_tracks(tracks, TRUTH_RATE_HZ)
        score = score_run(
            tracks,
            intruder_id=intruder_system_id(autopilot, plan),
            covering_ids=[int(v.system_id) for v in plan.vehicles],
            radius_sum_m=2.0 * swarm.params.radius_m,
            covering_radius_m=swarm.params.radius_m,
            line_start_s=float(row["line_start_s"]),
            target_id=None if row["target"] is None else int(row["target"]),
        )
        miss = score.encounter_miss_m
        row.update(
            min_clearance_m=score.min_clearance_m,
            closest_vehicle=score.closest_system_id,
            contact_samples=score.contact_samples,
            contact_s=round(score.contact_s, 3),
            encounter_miss_m=miss,
            real_encounter=miss is not None and miss < 2.0 * swarm.params.radius_m,
            swarm_min_clearance_m=score.swarm_min_clearance_m,
            min_horizontal_clearance_m=score.min_horizontal_clearance_m,
            height_difference_at_closest_m=score.height_difference_at_closest_m,
        )
    write_rows(out / "runs.csv", rows)
    path = out / "summary.json"
    summary = json.loads(path.read_text(encoding="utf-8")) if path.exists() else {"runs": len(rows)}
    summary.update(summarise(rows))
    summary["rescored_by"] = code_state(ROOT)
    path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return rows


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "intruder")
    ap.add_argument("--case", default="all", help=f"one of {', '.join(CASES)}, a comma list, or all (cycled)")
    ap.add_argument("--speed-fraction", type=parse_speeds, default=parse_speeds("0.5:1.0"))
    ap.add_argument("--altitude-m", type=float, default=None, help="covering altitude (default: the mission's 20 m)")
    ap.add_argument("--start-delay-s", type=float, default=Options.start_delay_s)
    ap.add_argument("--calm-timeout-s", type=float, default=Options.calm_timeout_s)
    ap.add_argument(
        "--past-aim-m", type=float, default=None, help="end head_on/crossing lines this far past the target"
    )
    code = ap.add_mutually_exclusive_group()
    code.add_argument("--code-root", type=Path, default=ROOT, help="source tree the planner and simulator run from")
    code.add_argument("--code-commit", help="fly this commit (git archive of it under --out), e.g. HEAD")
    ap.add_argument(
        "--autopilot",
        choices=AUTOPILOTS,
        default="builtin",
        help="the vehicles, intruder included: the built-in simulator, or real PX4 / ArduCopter SITL instances",
    )
    ap.add_argument(
        "--px4", default=None, help="PX4 SITL build or tarball (default: the backend's, ../shared/px4-sitl)"
    )
    ap.add_argument(
        "--ardupilot", default=None, help="ArduCopter SITL build or tarball (default: ../shared/ardupilot-sitl)"
    )
    ap.add_argument(
        "--wait-cpu-below",
        type=float,
        default=None,
        metavar="PERCENT",
        help="before each run, wait until the machine's CPU use is under PERCENT (or --unless-absent's file is gone)",
    )
    ap.add_argument("--unless-absent", type=Path, default=None, help="a marker file: once it is gone, do not wait")
    ap.add_argument("--rescore", action="store_true", help="score --out's runs again from their truth.csv, fly nothing")
    args = ap.parse_args(argv)
    if args.rescore:
        for row in rescore(args.out.resolve()):
            print_row(row)
        return 0
    cases = list(CASES) if args.case == "all" else [c.strip() for c in args.case.split(",")]
    for c in cases:
        if c not in CASES:
            ap.error(f"--case: {c!r} is not one of {', '.join(CASES)}")
    if args.runs < 1:
        ap.error("--runs: must be >= 1")
    args.out = args.out.resolve()
    args.out.mkdir(parents=True, exist_ok=True)
    options = Options(
        altitude_m=args.altitude_m,
        start_delay_s=args.start_delay_s,
        calm_timeout_s=args.calm_timeout_s,
        past_aim_m=args.past_aim_m,
        code_root=(export_commit(args.code_commit, args.out) if args.code_commit else args.code_root).resolve(),
        autopilot=args.autopilot,
        px4_path=args.px4,
        ardupilot_path=args.ardupilot,
    )
    rows: list[dict[str, Any]] = []
    code_at_start = code_state(options.code_root)
    print(f"autopilot: {options.autopilot}; planner code: {code_at_start.get('commit')}", flush=True)
    print(
        "| run | case | speed x | exit | converged / settled again after (s) | min clearance (m) | contacts (samples, s) | "
        "line miss (m) | target | crossing (deg) | swarm min clearance (m) | intruder error |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    interrupted = False
    # SIGTERM ends the campaign as Ctrl-C does: every run's `finally` stops its processes (the
    # autopilots would die with us anyway, PR_SET_PDEATHSIG, but PX4's sockets would stay).
    old_term = signal.signal(signal.SIGTERM, _interrupt)
    try:
        for spec in campaign_specs(args.runs, args.seed, cases, args.speed_fraction):
            if args.wait_cpu_below is not None:
                cpu = wait_for_cpu(args.wait_cpu_below, unless_absent=args.unless_absent)
                print(f"run {spec.index}: CPU {cpu:.0f} % before it", file=sys.stderr, flush=True)
            try:
                rows.append(fly_run(spec, args.out, options))
            except (OSError, TimeoutError, ValueError, RuntimeError, SwarmcoverError) as exc:  # a run that never flew
                rows.append(failed_row(spec, exc, args.out, autopilot=options.autopilot))
            print_row(rows[-1])
            write_rows(args.out / "runs.csv", rows)
    except KeyboardInterrupt:
        interrupted = True
        print("interrupted: writing the runs flown so far", file=sys.stderr)
    finally:
        signal.signal(signal.SIGTERM, old_term)
    summary = {
        "runs": len(rows),
        "seed": args.seed,
        "options": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(options).items()},
        "code_at_start": code_at_start,
        "code_at_end": code_state(options.code_root),
        # The vehicles' backend (and this harness) ran from this tree, whatever the planner ran from.
        "harness_code": code_state(ROOT),
        "interrupted": interrupted,
        **summarise(rows),
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    write_rows(args.out / "runs.csv", rows)
    for name in ("within_max_speed", "faster_than_max_speed"):
        s = summary[name]
        if s["runs"]:
            d = s["min_clearance_m"]
            print(
                f"{name}: {s['runs']} runs, min clearance min {_fmt(d['min'], '.3f')} / p5 {_fmt(d['p5'], '.3f')} / "
                f"median {_fmt(d['median'], '.3f')} m; runs with contact {s['runs_with_contact']} "
                f"({s['contact_s']:.2f} s in all); real encounters {s['real_encounters']}; converged {s['converged']}, "
                f"settled again after the line {s['resettled_after_line']}; "
                f"planner exit != 0: {s['planner_exit_nonzero']}"
            )
    return 130 if interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
