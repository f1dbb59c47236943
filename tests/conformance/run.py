"""Run every conformance script on one backend, one vehicle per script, at once.

`python -m tests.conformance.run px4|sitl [--json FILE]` prints (and writes) the measured
quantities; the tests use `run_scripts` through a session fixture.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

from tests.conformance.client import Client
from tests.conformance.mavsdk_script import mavsdk_offboard_start
from tests.conformance.scripts import SCRIPTS

#: Vehicles a backend needs: one per pymavlink script, one for the MAVSDK scenario.
VEHICLES = len(SCRIPTS) + 1


def run_scripts(backend) -> dict[str, dict]:
    """Every script of `SCRIPTS` and the MAVSDK scenario, each on its own vehicle of the started
    `backend` (`VEHICLES` of them), in threads."""
    results: dict[str, dict] = {}
    errors: dict[str, str] = {}
    clients = [Client(backend.ports[i], backend.system_id(i)) for i in range(len(SCRIPTS))]

    def one(i: int) -> None:
        script = SCRIPTS[i]
        try:
            results[script.__name__] = script(clients[i], lambda: backend.truth(i))
        except Exception as exc:  # noqa: BLE001 - reported by the tests that need the figures
            errors[script.__name__] = f"{type(exc).__name__}: {exc}"
            results[script.__name__] = {"error": errors[script.__name__]}

    def mavsdk_one() -> None:
        i = len(SCRIPTS)
        name = mavsdk_offboard_start.__name__
        try:
            results[name] = mavsdk_offboard_start(backend.ports[i], lambda: backend.truth(i))
        except Exception as exc:  # noqa: BLE001 - reported by the tests that need the figures
            errors[name] = f"{type(exc).__name__}: {exc}"
            results[name] = {"error": errors[name]}

    threads = [threading.Thread(target=one, args=(i,), name=f"conf-{s.__name__}") for i, s in enumerate(SCRIPTS)]
    threads.append(threading.Thread(target=mavsdk_one, name="conf-mavsdk"))
    t0 = time.monotonic()
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        for c in clients:
            c.close()
    results["_meta"] = {"backend": backend.name, "wall_s": time.monotonic() - t0, "errors": errors}
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("backend", choices=("px4", "sitl"))
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    n = VEHICLES
    if args.backend == "px4":
        from bridge.backends.px4 import find_px4
        from tests.conformance.backends import Px4Backend

        backend = Px4Backend(find_px4(None), n)
    else:
        from tests.conformance.backends import SitlBackend

        backend = SitlBackend(n)
    backend.start()
    try:
        results = run_scripts(backend)
    finally:
        backend.stop()
    text = json.dumps(results, indent=1, default=str)
    print(text)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            f.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
