"""`swarmcover-sitl` / `python -m sitl`: run simulated PX4 vehicles until Ctrl-C or SIGTERM.

    python -m sitl --count 3 --home 47.397742,8.545594,488 [--spacing-m 5] [--base-port 14540]
    python -m sitl --manifest vehicles.json
    python -m sitl --count 4 --home ... --planner-host 192.168.1.20 --bind-host 0.0.0.0   (planner elsewhere)

Prints one line per vehicle at start (system id, ports, home), then `sitl: ready`. Exit status:
0 after a clean stop, 2 for bad arguments (the message names the option), 1 if a port is taken.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
from dataclasses import replace
from types import FrameType

from sitl.geodesy import GeodeticPoint
from sitl.manifest import (
    DEFAULT_BASE_PORT,
    DEFAULT_GCS_PORT,
    DEFAULT_HOST,
    Faults,
    Manifest,
    ManifestError,
    load_manifest,
    manifest_for_count,
)
from sitl.simulator import Simulator

LOG = logging.getLogger("sitl")


def _home(text: str) -> GeodeticPoint:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected LAT,LON,ALT (degrees, degrees, metres AMSL), got {text!r}")
    try:
        lat, lon, alt = (float(p) for p in parts)
        return GeodeticPoint(lat, lon, alt)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from exc


def _prob(text: str) -> float:
    value = _float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be a probability in [0, 1], got {text!r}")
    return value


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from exc
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def _nonneg(text: str) -> float:
    value = _float(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def _positive(text: str) -> float:
    value = _float(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="swarmcover-sitl",
        description="Simulated PX4 multicopters speaking MAVLink 2 over UDP (on 127.0.0.1 unless told otherwise).",
    )
    src = p.add_argument_group("vehicles (either --count and --home, or --manifest)")
    src.add_argument("--count", type=int, help="number of vehicles; vehicle i has system id i+1")
    src.add_argument("--home", type=_home, help="LAT,LON,ALT of vehicle 1's home (deg, deg, m AMSL)")
    src.add_argument("--spacing-m", type=_nonneg, default=5.0, help="east spacing of the homes (m), default 5")
    src.add_argument(
        "--base-port",
        type=int,
        default=DEFAULT_BASE_PORT,
        help="vehicle i sends to HOST:BASE+i (default 14540, PX4's offboard port)",
    )
    src.add_argument(
        "--planner-host",
        default=None,
        help="IPv4 address every vehicle sends to (its planner's host; default 127.0.0.1, or the manifest's)",
    )
    src.add_argument(
        "--bind-host",
        default=None,
        help="IPv4 address the vehicle sockets bind (default 127.0.0.1; 0.0.0.0 to reach other machines)",
    )
    src.add_argument(
        "--bind-base-port",
        type=int,
        default=None,
        help="vehicle i binds BIND_HOST:BIND+i (PX4 uses 14580); default: any free port",
    )
    src.add_argument("--manifest", help="JSON manifest (docs/SITL.md)")
    g = p.add_argument_group("simulation")
    g.add_argument("--physics-rate-hz", type=_positive, default=None, help="default 50")
    g.add_argument("--telemetry-rate-hz", type=_positive, default=None, help="position/attitude rate, default 10")
    g.add_argument("--gcs-port", type=int, default=None, help=f"GCS watch port (default {DEFAULT_GCS_PORT})")
    g.add_argument("--no-gcs", action="store_true", help="no GCS watch stream")
    g.add_argument("--ground-truth", metavar="CSV", default=None, help="write ground truth to this CSV")
    g.add_argument("--seed", type=int, default=None, help="random seed (faults), default 0")
    g.add_argument("--adsb-range-m", type=_nonneg, default=None, help="traffic report range (m), 0 = off; default 500")
    g.add_argument("--adsb-rate-hz", type=_positive, default=None, help="traffic reports per second, default 2")
    f = p.add_argument_group("faults (applied to every vehicle; per vehicle in the manifest)")
    f.add_argument("--loss-in", type=_prob, default=None, help="inbound datagram loss probability")
    f.add_argument("--loss-out", type=_prob, default=None, help="outbound message loss probability")
    f.add_argument("--latency-s", type=_nonneg, default=None, help="added one-way latency (s), each direction")
    f.add_argument("--pos-noise-m", type=_nonneg, default=None, help="reported position noise std (m) per axis")
    f.add_argument("--link-cut-at-s", type=_nonneg, default=None, help="cut the link at this time (s)")
    f.add_argument("--link-cut-for-s", type=_nonneg, default=None, help="restore the link after this long (s)")
    f.add_argument("--silent-at-s", type=_nonneg, default=None, help="stop sending anything at this time (s)")
    f.add_argument("--refuse-arm", action="store_true", help="pre-arm checks fail: arming is denied")
    p.add_argument("-v", "--verbose", action="store_true", help="log mode changes and warnings")
    return p


def _fault_overrides(args: argparse.Namespace) -> dict[str, object]:
    names = ("loss_in", "loss_out", "latency_s", "pos_noise_m", "link_cut_at_s", "link_cut_for_s", "silent_at_s")
    out: dict[str, object] = {n: getattr(args, n) for n in names if getattr(args, n) is not None}
    if args.refuse_arm:
        out["refuse_arm"] = True
    return out


def manifest_from_args(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Manifest:
    """The manifest the arguments describe; calls parser.error (exit 2) naming the option."""
    for opt, value in (
        ("--base-port", args.base_port),
        ("--bind-base-port", args.bind_base_port),
        ("--gcs-port", args.gcs_port),
    ):
        if value is not None and not 1 <= value <= 65535:
            parser.error(f"{opt}: must be a UDP port 1..65535, got {value}")
    fault_kw = _fault_overrides(args)
    try:
        if args.manifest:
            if args.count is not None or args.home is not None:
                parser.error("--manifest: give either --manifest or --count/--home, not both")
            manifest = load_manifest(args.manifest)
            if args.planner_host is not None or args.bind_host is not None:
                # One replace: a host off this machine is valid only with a bind_host that reaches it.
                manifest = replace(
                    manifest,
                    bind_host=args.bind_host or manifest.bind_host,
                    vehicles=tuple(replace(v, host=args.planner_host or v.host) for v in manifest.vehicles),
                )
            if fault_kw:
                manifest = replace(
                    manifest,
                    vehicles=tuple(replace(v, faults=replace(v.faults, **fault_kw)) for v in manifest.vehicles),
                )
        else:
            if args.count is None:
                parser.error("--count: required (or give --manifest)")
            if args.home is None:
                parser.error("--home: required with --count (LAT,LON,ALT)")
            if args.count < 1:
                parser.error(f"--count: must be >= 1, got {args.count}")
            manifest = manifest_for_count(
                args.count,
                args.home,
                spacing_m=args.spacing_m,
                base_port=args.base_port,
                bind_base_port=args.bind_base_port,
                host=args.planner_host or DEFAULT_HOST,
                bind_host=args.bind_host or DEFAULT_HOST,
                faults=Faults(**fault_kw),
            )
        changes: dict[str, object] = {}
        if args.physics_rate_hz is not None:
            changes["physics_rate_hz"] = args.physics_rate_hz
        if args.telemetry_rate_hz is not None:
            changes["telemetry_rate_hz"] = args.telemetry_rate_hz
        if args.no_gcs:
            changes["gcs_port"] = None
        elif args.gcs_port is not None:
            changes["gcs_port"] = args.gcs_port
        if args.ground_truth is not None:
            changes["ground_truth_csv"] = args.ground_truth
        if args.seed is not None:
            changes["seed"] = args.seed
        adsb_changes = {
            k: v for k, v in (("range_m", args.adsb_range_m), ("rate_hz", args.adsb_rate_hz)) if v is not None
        }
        if adsb_changes:
            changes["adsb"] = replace(manifest.adsb, **adsb_changes)
        return replace(manifest, **changes) if changes else manifest
    except ManifestError as exc:
        option = {
            "count": "--count",
            "base_port": "--base-port",
            "spacing_m": "--spacing-m",
            "physics_rate_hz": "--physics-rate-hz",
            "telemetry_rate_hz": "--telemetry-rate-hz",
            "bind_host": "--bind-host",
        }
        if exc.field.endswith(".host") and args.planner_host is not None:
            option[exc.field] = "--planner-host"
        name = option.get(exc.field, "--manifest" if args.manifest else f"--{exc.field.replace('_', '-')}")
        parser.error(f"{name}: {exc}")
    raise AssertionError("unreachable")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    manifest = manifest_from_args(args, parser)
    sim = Simulator(manifest)
    try:
        sim.open()
    except OSError as exc:
        print(f"swarmcover-sitl: cannot bind a vehicle socket: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()

    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    # A mask inherited from whoever started us (kept across exec) must not keep the stop out.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT, signal.SIGTERM])
    for vehicle, link in zip(sim.vehicles, sim.links):
        h = vehicle.home
        print(
            f"sitl: vehicle {vehicle.config.name} system_id={vehicle.system_id} "
            f"sends_to=udp:{vehicle.config.host}:{vehicle.config.port} "
            f"bound=udp:{manifest.bind_host}:{link.bound_port} "
            f"home={h.lat_deg:.7f},{h.lon_deg:.7f},{h.alt_amsl_m:.2f}",
            flush=True,
        )
    gcs = "off" if manifest.gcs_port is None else f"udp:127.0.0.1:{manifest.gcs_port}"
    print(
        f"sitl: ready ({len(sim.vehicles)} vehicles, physics {manifest.physics_rate_hz:g} Hz, "
        f"telemetry {manifest.telemetry_rate_hz:g} Hz, gcs {gcs})",
        flush=True,
    )
    try:
        sim.run(stop)
    finally:
        sim.close()
    elapsed_s = sim.wall_elapsed_s()
    rate = sim.tick / elapsed_s if elapsed_s > 0 else 0.0
    print(
        f"sitl: stopped after {sim.tick} physics ticks in {elapsed_s:.2f} s ({rate:.2f} Hz), "
        f"{sim.ticks_skipped} skipped",
        flush=True,
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
