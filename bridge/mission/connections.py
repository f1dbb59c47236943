"""Each vehicle's link as a mission resolves it: url, system id and port (PX4 SITL's defaults
filled in), ICAO address, fault knobs; the observe feeds; the MAVLink 2 signing key. Checks
syntax and every duplicate (port, host and port, system id, ICAO address); several vehicles of
one swarm may share a `udpin:` url (a radio or a router: told apart by their system ids).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from bridge.errors import ConfigError
from bridge.mission import checks
from bridge.mission.collect import Collector
from bridge.mission.safe_io import short_repr
from bridge.mission.schema import FaultSpec, Mission, SitlSpec

__all__ = ["PX4_SITL_BASE_PORT", "SITL_ICAO_BASE", "read_signing_key", "resolve_connections", "vehicle_faults"]

#: PX4 multi-vehicle SITL: vehicle i sends to UDP 14540+i, where the offboard client listens.
PX4_SITL_BASE_PORT = 14540
#: Default ICAO addresses: ``SITL_ICAO_BASE + system_id`` (the built-in simulator's convention,
#: `sitl/adsb.py`; 32-bit, so never a real aircraft's 24-bit address).
SITL_ICAO_BASE = 0xC0FFEE00


def vehicle_faults(sitl: SitlSpec | None, own: FaultSpec | None) -> dict[str, Any]:
    merged: dict[str, Any] = {}
    for spec in (sitl.faults if sitl else None, own):
        if spec is not None:
            merged.update(spec.model_dump(exclude_none=True))
    return merged


def resolve_connections(mission: Mission, errs: Collector) -> list[list[tuple[str, int, int | None]]]:
    """Each vehicle's (url, system_id, port), defaults filled in; checks syntax and duplicates."""
    out: list[list[tuple[str, int, int | None]]] = []
    seen_url: dict[str, str] = {}
    defaulted: set[str] = set()
    seen_listen: dict[int, str] = {}
    seen_connect: dict[tuple[str, int], str] = {}
    seen_sysid: dict[int, str] = {}
    seen_icao: dict[int, str] = {}
    i = 0
    for s, swarm in enumerate(mission.swarms):
        row = []
        for v, vehicle in enumerate(swarm.vehicles):
            base = f"swarms[{s}].vehicles[{v}]"
            url = vehicle.url if vehicle.url is not None else f"udpin:127.0.0.1:{PX4_SITL_BASE_PORT + i}"
            sysid = vehicle.system_id if vehicle.system_id is not None else i + 1
            i += 1
            if sysid > 255:
                errs.add(f"{base}.system_id", f"the default system id {sysid} exceeds 255; give system_id")
            url_field = f"{base}.url"
            endpoint = checks.parse_url(url)
            port = None
            if isinstance(endpoint, str):
                errs.add(url_field, endpoint)
            else:
                port = endpoint.port
                norm = url.strip()
                if norm in seen_url:
                    # One endpoint, several vehicles (a radio, a router): told apart by system id,
                    # within one swarm (one planner process binds it) and on udpin only.
                    other = seen_url[norm]
                    if vehicle.url is None or other in defaulted:
                        which = "this vehicle's" if vehicle.url is None else f"{other}'s"
                        errs.add(url_field, f"duplicate URL {short_repr(norm)} (also {other}; {which} by default)")
                    elif endpoint.kind != "listen" or not norm.startswith("udpin:"):
                        errs.add(
                            url_field,
                            f"{short_repr(norm)} is also {other}: only a udpin: endpoint can carry several "
                            "vehicles (told apart by system id); give each vehicle its own url",
                        )
                    elif not other.startswith(f"swarms[{s}]."):
                        errs.add(
                            url_field,
                            f"{short_repr(norm)} is also {other}, of another swarm: each swarm's planner is a process "
                            "of its own and binds its own endpoint; route each swarm to an endpoint of its own",
                        )
                else:
                    seen_url[norm] = url_field
                    if vehicle.url is None:
                        defaulted.add(url_field)  # a PX4 SITL default is nobody's shared endpoint
                    if endpoint.kind == "listen" and port is not None:
                        if port in seen_listen:
                            errs.add(url_field, f"duplicate port {port} (also {seen_listen[port]})")
                        seen_listen.setdefault(port, url_field)
                    elif endpoint.kind == "connect" and port is not None and endpoint.host is not None:
                        key = (endpoint.host, port)
                        if key in seen_connect:
                            errs.add(
                                url_field, f"duplicate host and port {endpoint.host}:{port} (also {seen_connect[key]})"
                            )
                        seen_connect.setdefault(key, url_field)
            icao = vehicle.icao_address if vehicle.icao_address is not None else SITL_ICAO_BASE + sysid
            if icao in seen_icao:
                errs.add(
                    f"{base}.icao_address",
                    f"duplicate ICAO address 0x{icao:X} (also {seen_icao[icao]}): "
                    f"the other swarms could not tell the two apart",
                )
            else:
                seen_icao[icao] = f"{base}.icao_address"
            sid_field = f"{base}.system_id"
            if sysid in seen_sysid:
                errs.add(sid_field, f"duplicate system id {sysid} (also {seen_sysid[sysid]})")
            else:
                seen_sysid[sysid] = sid_field
            row.append((url, sysid, port))
        out.append(row)
    # Observe feeds: valid URLs, not binding a port a vehicle link (or another feed) binds.
    for s, swarm in enumerate(mission.swarms):
        for k, url in enumerate(swarm.observe):
            field = f"swarms[{s}].observe[{k}]"
            endpoint = checks.parse_url(url)
            if isinstance(endpoint, str):
                errs.add(field, endpoint)
                continue
            if url.strip() in seen_url and seen_url[url.strip()].endswith(".url"):
                errs.add(
                    field, f"is a vehicle's own link ({seen_url[url.strip()]}); observe feeds are extra read-only links"
                )
                continue
            if endpoint.kind == "listen" and endpoint.port is not None:
                if endpoint.port in seen_listen:
                    errs.add(field, f"port {endpoint.port} is already bound by {seen_listen[endpoint.port]}")
                    continue
                seen_listen[endpoint.port] = field
            seen_url.setdefault(url.strip(), field)
    if mission.sitl is not None and mission.sitl.gcs_port is not None:
        gcs = mission.sitl.gcs_port
        owner = next((f for p, f in seen_listen.items() if p == gcs and f.endswith(".url")), None)
        if owner is not None:
            errs.add("sitl.gcs_port", f"port {gcs} is also a vehicle link ({owner})")
    return out


def read_signing_key(mission: Mission, base_dir: Path, errs: Collector) -> str | None:
    from bridge.mavlink.signing import read_key_file

    if mission.signing is None:
        return None
    path = Path(mission.signing.key_file)
    if not path.is_absolute():
        path = base_dir / path
    try:
        # 64 hex digits or Mission Planner's base64; refused when group/others may read it.
        # Errors never echo the file's content: it is a secret.
        return read_key_file(path).hex()
    except ConfigError as exc:
        errs.add(exc.field, exc.reason)
        return None
