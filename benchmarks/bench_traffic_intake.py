"""What one ADS-B report costs a planner: the traffic intake before and after issue 25, one run.

The timed path is everything a swarm process does with one ADSB_VEHICLE datagram after the
socket gave it: the link's raw-header walk (`VehicleLink._shed_traffic`), pymavlink's decode
(`_parse_datagram`), the link's filters and dispatch (`_handle`, `_on_adsb`: our codec), then
the flight's traffic intake (`SwarmFlight._on_traffic`: the gate, the geodetic -> ENU transform,
the track table and its Kalman filter), on real objects without sockets (the select and
recvfrom are left out: the same for both). The scene: 25 own vehicles hear 25 aircraft of
another swarm moving at 1 m/s, each broadcasting at 2 Hz; every broadcast reaches the planner
through each of the 25 own vehicles, 2 ms apart, for `--seconds` s (`relayed x25`: every
autopilot relays what its receiver hears), or once, for 25 times as long (`unique`: one relay,
or an observe feed; as many frames). The first broadcast of each aircraft (its new track) is
fed untimed.

"before" is the code of `--before` (default e1b9134, where this work started), extracted with
`git archive` into a temporary folder; "after" is this checkout. Each is measured in its own
subprocess (its own `bridge` on `sys.path`), alternately, `--repeats` times; the table gives
the fastest repeat of each (the least disturbed by the machine's other load) and the ratio.

Run: `python benchmarks/bench_traffic_intake.py [--before e1b9134] [--seconds 20] [--repeats 3] [--json]`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
OWN = 25
AIRCRAFT = 25
RELAYS = 25
RATE_HZ = 2.0
RELAY_SPACING_S = 0.002
MISSION = """\
name: intake
origin: {{lat_deg: 52.4735, lon_deg: 13.4010, alt_amsl_m: 45.0}}
area: {{enu_m: [[0, 0], [100, 0], [100, 100], [0, 100]]}}
control: {{rate_hz: 10}}
swarms:
  - name: S1
    radius_m: 1.0
    max_speed_m_s: 3.0
    altitude_m: 4.0
    vehicles:
{own}
  - name: S2
    radius_m: 1.0
    max_speed_m_s: 3.0
    altitude_m: 4.0
    vehicles:
{other}
"""


def measure(tree: Path, *, relays: int, seconds: float, workdir: Path) -> dict[str, float]:
    """In this process (whose `sys.path` starts at `tree`): microseconds per frame through the
    whole intake, and how many track updates the frames made."""
    import threading
    import types

    from pymavlink.dialects.v20 import common as mavlink2

    from bridge.flight.controller import FlightSettings, SwarmFlight, swarm_mission_from_plan
    from bridge.mavlink.link import VehicleLink
    from bridge.mission import load_and_resolve

    assert Path(sys.modules["bridge"].__file__ or "").resolve().is_relative_to(tree.resolve())
    own = "\n".join(f"      - {{start_enu_m: [{5 + (i % 5) * 8}, {5 + (i // 5) * 8}]}}" for i in range(OWN))
    other = "\n".join(f"      - {{start_enu_m: [{55 + (i % 5) * 8}, {5 + (i // 5) * 8}]}}" for i in range(AIRCRAFT))
    path = workdir / "intake.yaml"
    path.write_text(MISSION.format(own=own, other=other), encoding="utf-8")
    mission = swarm_mission_from_plan(load_and_resolve(path), "S1")
    now_s = [1000.0]

    def clock() -> float:
        return now_s[0]

    flight = SwarmFlight(
        mission,
        settings=FlightSettings(),
        duration_s=1.0,
        stop_event=threading.Event(),
        clock=clock,
        link_factory=None,
    )
    links = []
    for v in mission.own_vehicles:
        link = VehicleLink(v.name, "udpin:127.0.0.1:9", system_id=v.system_id, clock=clock)
        parser = mavlink2.MAVLink(None, 255, 190)
        parser.robust_parsing = True
        link._conn = types.SimpleNamespace(mav=parser)  # what the reader's parser needs, no socket
        link.add_traffic_listener(flight._on_traffic)
        links.append(link)
    packers = [mavlink2.MAVLink(None, link.system_id, 1) for link in links]
    aircraft = [v for v in mission.vehicles if v.name.startswith("S2")]
    frames: list[tuple[float, int, bytes]] = []  # (receive time, relaying link, datagram)
    warm_up = 0
    for k in range(int(seconds * RATE_HZ)):
        for j, v in enumerate(aircraft):
            east_m = 55 + (j % 5) * 8 + k / RATE_HZ  # 1 m/s east
            north_m = 5 + (j // 5) * 8
            lat, lon, alt = (float(q) for q in mission.frame.enu_to_geodetic([east_m, north_m, 4.0]))
            msg = mavlink2.MAVLink_adsb_vehicle_message(
                v.icao_address,
                round(lat * 1e7),
                round(lon * 1e7),
                mavlink2.ADSB_ALTITUDE_TYPE_GEOMETRIC,
                round(alt * 1000),
                9000,  # heading east, cdeg
                100,  # 1 m/s, cm/s
                0,
                b"S2",
                mavlink2.ADSB_EMITTER_TYPE_UAV,
                0,
                0x1FF,
                0,
            )
            sent_s = 1000.0 + k / RATE_HZ + j * 0.0173 % (1.0 / RATE_HZ)
            for i in range(relays):
                frames.append((sent_s + i * RELAY_SPACING_S, i, bytes(msg.pack(packers[i]))))
        if k == 0:
            warm_up = len(frames)
    frames.sort(key=lambda f: f[0])
    addr = ("127.0.0.1", 14580)

    def feed(part_frames: list[tuple[float, int, bytes]]) -> None:
        for received_s, i, datagram in part_frames:
            now_s[0] = received_s
            link = links[i]
            for part in link._shed_traffic(datagram):
                if isinstance(part, tuple):
                    continue
                for msg in link._parse_datagram(part):
                    link._handle(msg, addr)

    # The first broadcast of each aircraft (untimed) makes its track: the timed ones update it.
    feed(frames[:warm_up])
    updates_before = flight.tracks.reports_seen
    start = time.perf_counter()
    feed(frames[warm_up:])
    elapsed_s = time.perf_counter() - start
    timed = len(frames) - warm_up
    assert sum(flight.report.traffic_reports.values()) == len(frames), "every frame reached the intake"
    assert len(flight.tracks.keys) == AIRCRAFT, "every aircraft has its track"
    return {
        "us_per_frame": elapsed_s / timed * 1e6,
        "frames": timed,
        "track_updates": flight.tracks.reports_seen - updates_before,
    }


def _extract(rev: str, into: Path) -> Path:
    """The tree of commit `rev` (bridge/ and planner/) in `into`."""
    data = subprocess.run(
        ["git", "-C", str(ROOT), "archive", "--format=tar", rev, "bridge", "planner"],
        check=True,
        capture_output=True,
    ).stdout
    with tarfile.open(fileobj=BytesIO(data)) as tar:
        tar.extractall(into, filter="data")
    return into


def _run_child(tree: Path, relays: int, seconds: float, workdir: Path) -> dict[str, float]:
    out = subprocess.run(
        [
            sys.executable,
            __file__,
            "--child",
            str(tree),
            "--relays",
            str(relays),
            "--seconds",
            str(seconds),
            "--workdir",
            str(workdir),
        ],
        check=True,
        capture_output=True,
        text=True,
        cwd=str(tree),
    )
    result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", default="e1b9134", help="commit of the 'before' code")
    parser.add_argument("--seconds", type=float, default=20.0, help="traffic fed per case, s")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--relays", type=int, default=RELAYS, help=argparse.SUPPRESS)
    parser.add_argument("--workdir", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        sys.path.insert(0, str(args.child))
        print(json.dumps(measure(args.child, relays=args.relays, seconds=args.seconds, workdir=args.workdir)))
        return
    best: dict[tuple[str, int], dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="intake-") as tmp:
        before = _extract(args.before, Path(tmp) / "before")
        trees = {"before": before, "after": ROOT}
        for _ in range(args.repeats):
            for relays in (1, RELAYS):
                for name, tree in trees.items():
                    # As many frames in both cases: the unique one feeds RELAYS times as long.
                    got = _run_child(tree, relays, args.seconds * RELAYS / relays, Path(tmp))
                    key = (name, relays)
                    if key not in best or got["us_per_frame"] < best[key]["us_per_frame"]:
                        best[key] = got
    rows = []
    for relays, label in ((1, "unique"), (RELAYS, f"relayed x{RELAYS}")):
        b, a = best[("before", relays)], best[("after", relays)]
        rows.append(
            {
                "case": label,
                "frames": int(a["frames"]),
                "before_us_per_frame": round(b["us_per_frame"], 1),
                "after_us_per_frame": round(a["us_per_frame"], 1),
                "before_us_per_report": round(b["us_per_frame"] * relays, 1),
                "after_us_per_report": round(a["us_per_frame"] * relays, 1),
                "ratio": round(a["us_per_frame"] / b["us_per_frame"], 3),
                "before_track_updates": int(b["track_updates"]),
                "after_track_updates": int(a["track_updates"]),
            }
        )
    if args.json:
        print(json.dumps({"before": args.before, "repeats": args.repeats, "rows": rows}, indent=2))
        return
    print(f"traffic intake, before = {args.before}, after = this checkout; fastest of {args.repeats} repeats")
    print(
        "| case | frames | before us/frame | after us/frame | before us/report | after us/report | ratio | track updates before / after |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['case']} | {r['frames']:,} | {r['before_us_per_frame']} | **{r['after_us_per_frame']}** "
            f"| {r['before_us_per_report']:,} | **{r['after_us_per_report']:,}** | {r['ratio']} "
            f"| {r['before_track_updates']:,} / {r['after_track_updates']:,} |"
        )


if __name__ == "__main__":
    main()
