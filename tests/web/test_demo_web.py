"""`swarmcover demo --web` end to end on the built-in simulator (vehicles on free ports): the
page and `/api/state` while two swarms fly, one vehicle's link cut mid-flight.

One demo run (a 5 m variant of the shipped Example 2, `--duration`) is watched from start to
end by three recorders at once: `/api/state` polled, the server-sent-event stream read, and
(when Debian's `chromium` is installed) the page itself in headless Chromium, its DOM sampled
over the DevTools protocol and a screenshot taken once the cut vehicle shows stale. The tests
judge the recordings after the flight against the simulator's ground truth.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bridge.apps.flown import read_ground_truth
from bridge.apps.netports import free_udp_port_block
from bridge.mission import load_and_resolve
from tests.integration.test_fly_mission_files import mission_variant, vehicle_count
from tests.web.chromium import Chromium, find_chromium

pytestmark = [pytest.mark.timeout(300), pytest.mark.long]

#: Simulator time of the link cut of vehicle 0 (S1-0): some seconds into OFFBOARD with a 5 m
#: takeoff, with seconds of flight left after it.
CUT_AT_S = 18.0
#: Seconds the swarms fly under the planner (then they land and the demo ends).
FLIGHT_S = 20.0
#: The issue's bounds: positions against ground truth at the same instant, and the page marking
#: a cut vehicle stale.
TRUTH_TOL_M = 0.2
STALE_MARK_BOUND_S = 2.0
#: How often the recorders sample, s.
API_PERIOD_S = 0.2
DOM_PERIOD_S = 0.2

DOM_PROBE = """JSON.stringify((() => {
  const bar = document.querySelector('#scalebar line');
  const barLen = bar ? parseFloat(document.getElementById('scalebar').dataset.lengthM) : null;
  const pxPerM = bar ? bar.getBoundingClientRect().width / barLen : null;
  return {
    seq: document.body.dataset.seq || null,
    link: document.getElementById('link').textContent,
    px_per_m: pxPerM,
    cells: document.querySelectorAll('#cells polygon').length,
    targets: document.querySelectorAll('#targets g.target').length,
    zones: document.querySelectorAll('#zones polygon').length,
    events: [...document.querySelectorAll('#events li')].map(li => li.textContent),
    clearance: (document.getElementById('min-clearance') || {}).textContent || null,
    vehicles: [...document.querySelectorAll('#vehicles g.vehicle')].map(g => {
      const r = g.querySelector('circle.disc').getBoundingClientRect();
      return {name: g.dataset.vehicle, drawn: g.dataset.drawn === 'true' && g.getAttribute('display') !== 'none'
                && r.width > 0, e: parseFloat(g.dataset.e), n: parseFloat(g.dataset.n),
              stale: g.classList.contains('stale'), px: [r.x + r.width / 2, r.y + r.height / 2], r_px: r.width / 2,
              detail: g.querySelector('text.detail').textContent};
    }),
  };
})())"""


@dataclass
class Recording:
    """What the recorders saw during one `demo --web` run."""

    mission: Path
    out: Path
    url: str
    returncode: int | None = None
    stderr: str = ""
    api: list[tuple[float, dict[str, Any]]] = field(default_factory=list)
    """(monotonic s when received, /api/state)."""
    sse: list[tuple[float, dict[str, Any]]] = field(default_factory=list)
    """(monotonic s when received, the state event)."""
    dom: list[tuple[float, dict[str, Any]]] = field(default_factory=list)
    """(monotonic s when read, the DOM probe's result)."""
    screenshot: Path | None = None
    browser_error: str | None = None


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _poll_api(rec: Recording, stop: threading.Event) -> None:
    while not stop.wait(API_PERIOD_S):
        try:
            with urllib.request.urlopen(rec.url + "api/state", timeout=2) as r:
                body = r.read()
            rec.api.append((time.monotonic(), json.loads(body)))
        except OSError:
            continue  # not up yet, or gone at the end


def _read_stream(rec: Recording, stop: threading.Event) -> None:
    while not stop.is_set():
        try:
            with urllib.request.urlopen(rec.url + "api/stream", timeout=5) as r:
                data: list[str] = []
                for raw in r:
                    line = raw.decode().rstrip("\n")
                    if line.startswith("data:"):
                        data.append(line[5:].strip())
                    elif not line and data:
                        rec.sse.append((time.monotonic(), json.loads("".join(data))))
                        data = []
                    if stop.is_set():
                        return
        except OSError:
            time.sleep(0.2)


def _watch_page(rec: Recording, stop: threading.Event, work: Path) -> None:
    """Sample the page's DOM; a screenshot 1.5 s after the cut vehicle first shows stale."""
    try:
        with Chromium(work / "chromium") as browser:
            page = browser.page()
            page.navigate(rec.url)
            stale_seen_s = None
            while not stop.wait(DOM_PERIOD_S):
                try:
                    dom = json.loads(page.evaluate(DOM_PROBE))
                except AssertionError:
                    continue  # the page still loading
                now_s = time.monotonic()
                rec.dom.append((now_s, dom))
                if stale_seen_s is None and any(
                    v["name"] == "S1-0" and v["stale"] and v["drawn"] for v in dom["vehicles"]
                ):
                    stale_seen_s = now_s
                if stale_seen_s is not None and rec.screenshot is None and now_s - stale_seen_s >= 1.5:
                    rec.screenshot = page.screenshot(rec.out / "web-view.png")
    except Exception as exc:  # noqa: BLE001 - judged by the browser test
        rec.browser_error = f"{type(exc).__name__}: {exc}"


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Recording]:
    tmp = tmp_path_factory.mktemp("demo-web")
    mission = mission_variant(tmp, free_udp_port_block(vehicle_count()), faults={0: {"link_cut_at_s": CUT_AT_S}})
    out = tmp / "out"
    out.mkdir()
    port = _free_tcp_port()
    rec = Recording(mission=mission, out=out, url=f"http://127.0.0.1:{port}/")
    stderr = (tmp / "demo.stderr").open("w+")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bridge.apps.cli",
            "demo",
            str(mission),
            "--out",
            str(out),
            "--no-live",
            "--timeout",
            "200",
            "--duration",
            str(FLIGHT_S),
            "--web",
            f"127.0.0.1:{port}",
        ],
        stdout=subprocess.DEVNULL,
        stderr=stderr,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
    )
    stop = threading.Event()
    recorders = [
        threading.Thread(target=_poll_api, args=(rec, stop), daemon=True),
        threading.Thread(target=_read_stream, args=(rec, stop), daemon=True),
    ]
    if find_chromium() is not None:
        recorders.append(threading.Thread(target=_watch_page, args=(rec, stop, tmp), daemon=True))
    try:
        for r in recorders:
            r.start()
        rec.returncode = proc.wait(timeout=260)
    finally:
        stop.set()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=60)
        for r in recorders:
            r.join(timeout=20)
        stderr.seek(0)
        rec.stderr = stderr.read()
        stderr.close()
    yield rec


def _flying(rec: Recording, samples: list[tuple[float, dict[str, Any]]]) -> list[tuple[float, dict[str, Any]]]:
    return [(t, s) for t, s in samples if any(sw["phase"] == "flying" for sw in s["swarms"])]


def _boot_to_monotonic_s(rec: Recording) -> float:
    """The monotonic time of simulator time 0: a sample's receive time minus its own time stamp
    (the median over every sample; the link's latency, milliseconds, is in it)."""
    offsets = [
        v["pos_time_s"] - v["pos_time_boot_s"]
        for _, s in rec.api
        for v in s["vehicles"]
        if v["pos_time_s"] is not None and v["pos_time_boot_s"] is not None
    ]
    assert offsets, "no position carried its time"
    return float(np.median(offsets))


def test_demo_with_web_flies_and_says_where_the_page_is(recording: Recording) -> None:
    assert recording.returncode == 0, recording.stderr[-3000:]
    assert f"web view: {recording.url}" in recording.stderr
    summary = json.loads((recording.out / "summary.json").read_text())
    assert summary["collisions"] == 0


def test_api_state_has_every_vehicle_at_its_ground_truth_position(recording: Recording) -> None:
    plan = load_and_resolve(recording.mission)
    names = [f"{v.swarm}-{v.index}" for v in plan.vehicles]
    flying = _flying(recording, recording.api)
    assert len(flying) >= 0.5 * FLIGHT_S / API_PERIOD_S, f"only {len(flying)} states while flying"
    truth = read_ground_truth(recording.out / "truth.csv", plan)
    t_truth, pos_truth = truth["time_s"], truth["pos_enu_m"][..., :2]
    offset_s = _boot_to_monotonic_s(recording)
    errors, errors_now = [], []
    for received_s, state in flying:
        assert [v["name"] for v in state["vehicles"]] == names
        assert {"cells_enu_m", "cost", "converged"} <= set(state["swarms"][0])
        for i, v in enumerate(state["vehicles"]):
            assert {"swarm", "name", "pos_enu_m", "mode", "armed", "link_age_s"} <= set(v)
            assert v["swarm"] == plan.vehicles[i].swarm
            if v["pos_enu_m"] is None or v["pos_time_boot_s"] is None:
                continue
            at = [np.interp(v["pos_time_boot_s"], t_truth, pos_truth[:, i, k]) for k in (0, 1)]
            errors.append(float(np.hypot(v["pos_enu_m"][0] - at[0], v["pos_enu_m"][1] - at[1])))
            # For the record: against the truth when the page had it (the telemetry's and the
            # status file's age in it), the cut vehicle left out.
            if not v["stale"]:
                now = [np.interp(received_s - offset_s, t_truth, pos_truth[:, i, k]) for k in (0, 1)]
                errors_now.append(float(np.hypot(v["pos_enu_m"][0] - now[0], v["pos_enu_m"][1] - now[1])))
    errors_a = np.array(errors)
    print(
        f"/api/state vs ground truth at the sample's instant: {errors_a.size} positions, max "
        f"{errors_a.max():.3f} m, p95 {np.percentile(errors_a, 95):.3f} m, mean {errors_a.mean():.3f} m; "
        f"vs truth at the moment the state was read: max {max(errors_now):.3f} m, "
        f"p95 {np.percentile(errors_now, 95):.3f} m"
    )
    assert errors_a.size >= len(names) * 0.5 * len(flying)
    assert errors_a.max() < TRUTH_TOL_M


def test_stream_delivers_live_updates_a_few_times_a_second(recording: Recording) -> None:
    flying = _flying(recording, recording.sse)
    assert len(flying) >= 2
    duration_s = flying[-1][0] - flying[0][0]
    rate_hz = (len(flying) - 1) / duration_s
    seqs = [s["seq"] for _, s in flying]
    gaps = np.diff([t for t, _ in flying])
    print(
        f"stream: {len(flying)} states in {duration_s:.1f} s of flight ({rate_hz:.2f} Hz), "
        f"largest gap {gaps.max():.2f} s"
    )
    assert rate_hz > 3.0 and gaps.max() < 1.0
    assert seqs == sorted(seqs)
    first, last = flying[0][1]["vehicles"], flying[-1][1]["vehicles"]
    moved = [
        np.hypot(a["pos_enu_m"][0] - b["pos_enu_m"][0], a["pos_enu_m"][1] - b["pos_enu_m"][1])
        for a, b in zip(first, last)
        if a["pos_enu_m"] and b["pos_enu_m"]
    ]
    assert max(moved) > 1.0


def test_page_in_chromium_draws_every_vehicle_moving_and_marks_the_cut_one_stale(recording: Recording) -> None:
    if find_chromium() is None:
        if os.environ.get("CI") == "true":
            pytest.fail("chromium is not installed in CI (apt-get install -y chromium)")
        pytest.skip("chromium is not installed: the headless-browser test needs it (apt-get install -y chromium)")
    assert recording.browser_error is None, recording.browser_error
    dom = recording.dom
    assert len(dom) > 20, f"only {len(dom)} DOM samples"
    plan = load_and_resolve(recording.mission)
    names = [f"{v.swarm}-{v.index}" for v in plan.vehicles]
    radius_of = {f"{v.swarm}-{v.index}": s.params.radius_m for s in plan.swarms for v in s.vehicles}
    live = [(t, d) for t, d in dom if d["link"] == "live"]
    assert live, "the page never said it was live"
    # Every vehicle drawn, to scale, and moving on screen while the swarms fly.
    drawn = [(t, d) for t, d in live if all(v["drawn"] for v in d["vehicles"])]
    assert drawn, "never every vehicle drawn at once"
    assert sorted(v["name"] for v in drawn[0][1]["vehicles"]) == sorted(names)
    px_per_m = drawn[-1][1]["px_per_m"]
    for v in drawn[-1][1]["vehicles"]:
        assert v["r_px"] / px_per_m == pytest.approx(radius_of[v["name"]], rel=0.05)
    for name in names:
        track = [next(v for v in d["vehicles"] if v["name"] == name) for _, d in drawn]
        moved_px = max(np.hypot(a["px"][0] - track[0]["px"][0], a["px"][1] - track[0]["px"][1]) for a in track)
        assert moved_px > 0.5 * px_per_m, f"{name} never moved on the page"
    assert max(d["cells"] for _, d in drawn) == len(names) and max(d["targets"] for _, d in drawn) == len(names)
    assert any(d["clearance"] for _, d in drawn)
    # The cut vehicle marked stale within STALE_MARK_BOUND_S of the cut, and only it.
    cut_s = _boot_to_monotonic_s(recording) + CUT_AT_S
    marked = [t for t, d in live if t >= cut_s - 1.0 and any(v["name"] == "S1-0" and v["stale"] for v in d["vehicles"])]
    assert marked, "S1-0 never shown stale"
    delay_s = marked[0] - cut_s
    print(
        f"page: S1-0 shown stale {delay_s:.2f} s after its link was cut; {len(dom)} DOM samples; "
        f"screenshot {recording.screenshot}"
    )
    assert 0.0 < delay_s <= STALE_MARK_BOUND_S
    before = [d for t, d in live if cut_s - 5.0 <= t < cut_s]
    assert before and not any(v["stale"] for d in before for v in d["vehicles"])
    after = [d for t, d in live if marked[0] <= t <= marked[0] + 3.0]
    assert all(v["stale"] == (v["name"] == "S1-0") for d in after for v in d["vehicles"])
    assert any("S1-0" in e and "stale" in e for _, d in live for e in d["events"])
    shot = recording.screenshot
    assert shot is not None and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 10_000
