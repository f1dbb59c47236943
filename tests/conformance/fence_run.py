"""Run the geofence scenario (`fence_scripts`) on one backend, one vehicle.

`python -m tests.conformance.fence_run px4|sitl [--runs N] [--json FILE]` prints (and writes)
the measured quantities of each run; the tests use `run_fence` through a session fixture.
"""

from __future__ import annotations

import argparse
import json
import sys

from tests.conformance.client import Client
from tests.conformance.fence_scripts import fence_upload_breach


def run_fence(backend) -> dict:
    """The fence scenario on vehicle 0 of the started `backend`."""
    client = Client(backend.ports[0], backend.system_id(0))
    try:
        return fence_upload_breach(client, lambda: backend.truth(0))
    except Exception as exc:  # noqa: BLE001 - reported by the tests that need the figures
        return {"error": f"{type(exc).__name__}: {exc}"}
    finally:
        client.close()


def _backend(name: str):
    if name == "px4":
        from bridge.backends.px4 import find_px4
        from tests.conformance.backends import Px4Backend

        return Px4Backend(find_px4(None), 1)
    from tests.conformance.backends import SitlBackend

    return SitlBackend(1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("backend", choices=("px4", "sitl"))
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    runs = []
    for _ in range(args.runs):
        backend = _backend(args.backend)
        backend.start()
        try:
            runs.append(run_fence(backend))
        finally:
            backend.stop()
        print(json.dumps(runs[-1], default=str), flush=True)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(runs, f, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
