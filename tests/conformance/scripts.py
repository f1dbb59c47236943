"""The conformance scenarios: client scripts run unchanged against either backend.

Each script drives one vehicle through a sequence of client actions (pymavlink, as a user or
the bridge would send them) and returns what came back as a flat dict of measured quantities
(acks, modes, times, rates, step-response figures from ground truth). The test modules compare
the two backends' dicts, quantity by quantity, with the tolerances they state.

Two scripts, so that two vehicles of a backend run at once (the whole suite runs in about two
minutes): `ground_rules_takeoff_steps_loss` (mode and arming rules on the ground, takeoff, the
velocity steps, offboard loss to Hold and to Land, landing and auto-disarm) and
`telemetry_params_adsb_rtl` (message rates and SET_MESSAGE_INTERVAL, parameters, the ADS-B relay,
offboard loss with PX4's default parameters, RTL).
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from tests.conformance.backends import Truth
from tests.conformance.client import Client, Received, mode_name, param_number

INT32 = mavlink2.MAV_PARAM_TYPE_INT32
REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
OFFBOARD_MAIN = 6
AUTO_MAIN, LOITER_SUB = 4, 3
#: A main mode PX4 does not have (its custom main modes are 1..7 plus 8..9 for legacy).
UNKNOWN_MAIN = 15
#: The velocity steps (name, NED setpoint m/s, seconds held); the metrics use the steps' axes.
STEPS: tuple[tuple[str, tuple[float, float, float], float], ...] = (
    ("zero0", (0.0, 0.0, 0.0), 3.0),
    ("n0.5", (0.5, 0.0, 0.0), 5.0),
    ("zero1", (0.0, 0.0, 0.0), 4.0),
    ("n1", (1.0, 0.0, 0.0), 5.0),
    ("rev1", (-1.0, 0.0, 0.0), 5.0),
    ("turn1", (0.0, 1.0, 0.0), 5.0),
    ("zero2", (0.0, 0.0, 0.0), 4.0),
    ("n3", (3.0, 0.0, 0.0), 5.0),
    ("zero3", (0.0, 0.0, 0.0), 5.0),
)
#: ADS-B test report: a foreign aircraft as a transponder receiver hears it.
ADSB_ICAO = 0xABC123
ADSB_CALLSIGN = b"CONF01"

TruthFn = Callable[[], Truth | None]


class Recorder:
    """Ground truth sampled in a thread (50 Hz polling; a backend's own rate may be lower)."""

    def __init__(self, truth: TruthFn) -> None:
        self._truth = truth
        self.samples: list[Truth] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="conf-truth")
        self._thread.start()

    def _run(self) -> None:
        last = None
        while not self._stop.wait(0.02):
            t = self._truth()
            if t is not None and (last is None or t.t_s != last.t_s):
                self.samples.append(t)
                last = t

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def latest(self) -> Truth | None:
        return self.samples[-1] if self.samples else None

    def arrays(self, t0_s: float = -math.inf, t1_s: float = math.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rows = [s for s in list(self.samples) if t0_s <= s.t_s <= t1_s]
        t = np.array([s.t_s for s in rows])
        pos = np.array([s.pos_ned_m for s in rows]).reshape(-1, 3)
        vel = np.array([s.vel_ned_m_s for s in rows]).reshape(-1, 3)
        return t, pos, vel

    def height_m(self) -> float:
        s = self.latest()
        return -s.pos_ned_m[2] if s is not None else float("nan")


def step_metrics(t_s: np.ndarray, v: np.ndarray, *, t0_s: float, v_from: float, v_to: float) -> dict[str, float]:
    """Rise times (10-90 % and 10-63 %), delay to 10 %, the fraction of the step reached after 1 s
    and 3 s, overshoot (fraction of the step) and steady-state error (m/s, mean of the step's last
    second) of one velocity step along one axis."""
    delta = v_to - v_from
    y = (v - v_from) / delta
    rel = t_s - t0_s

    def first(level: float) -> float:
        idx = np.nonzero(y >= level)[0]
        return float(rel[idx[0]]) if idx.size else float("nan")

    end = rel[-1]
    last = y[rel >= end - 1.0]
    return {
        "delay_s": first(0.1),
        "rise_s": first(0.9) - first(0.1),
        # PX4 often takes longer than a 5 s step to reach 90 % (its integrator works off the
        # airframe's drag): 10-63 % is reached in every run and is what the tests compare.
        "rise_10_63_s": first(0.63) - first(0.1),
        "frac_at_1s": float(np.interp(1.0, rel, y)),
        "frac_at_3s": float(np.interp(3.0, rel, y)),
        "overshoot": float(max(0.0, y.max() - 1.0)),
        "sse_m_s": float(abs(np.mean(last) - 1.0) * abs(delta)),
    }


def _mode_change_s(
    client: Client, name_is: Callable[[str], bool], since_s: float, timeout_s: float
) -> tuple[float, str] | tuple[None, None]:
    r = client.wait_for(
        "HEARTBEAT",
        timeout_s,
        lambda m: m.get_srcComponent() == 1 and name_is(mode_name(m.custom_mode)),
        since_s=since_s,
    )
    if r is None:
        return None, None
    return r.t_s, mode_name(r.msg.custom_mode)


def _modes_after(client: Client, window_s: float) -> list[str]:
    """The modes the heartbeats show in the `window_s` after now (polled at 10 Hz)."""
    t0 = time.monotonic()
    time.sleep(window_s)
    return client.modes_seen(t0 + 0.05, t0 + window_s)


#: Windows of autopilot time checked for a local stall (s): a whole-script factor hides a few
#: seconds of starved SIH, and those are the seconds a timing would be measured in.
REALTIME_WINDOW_S = 8.0


def realtime_factor(client: Client) -> tuple[float, float] | None:
    """The autopilot's clock (LOCAL_POSITION_NED.time_boot_ms) over the wall clock: over the whole
    script, and the worst over windows of `REALTIME_WINDOW_S` (PX4's SIH slows below real time
    on a starved machine, `sitl/` skips ticks)."""
    msgs = client.messages("LOCAL_POSITION_NED")
    if len(msgs) < 2 or msgs[-1].t_s - msgs[0].t_s < REALTIME_WINDOW_S:
        return None
    wall_s = np.array([m.t_s for m in msgs])
    boot_s = np.array([m.msg.time_boot_ms for m in msgs], dtype=float) / 1000.0
    whole = (boot_s[-1] - boot_s[0]) / (wall_s[-1] - wall_s[0])
    end = np.searchsorted(wall_s, wall_s + REALTIME_WINDOW_S)
    starts = np.nonzero(end < len(wall_s))[0]
    worst = min(((boot_s[end[i]] - boot_s[i]) / (wall_s[end[i]] - wall_s[i]) for i in starts[::10]), default=whole)
    return float(whole), float(worst)


def _wait(pred: Callable[[], bool], timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return False


def _fast_heartbeat(client: Client) -> int | None:
    """Heartbeats at 10 Hz, so a mode change is seen within 0.1 s (both autopilots honour it)."""
    return client.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, float(mavlink2.MAVLINK_MSG_ID_HEARTBEAT), 100_000.0)


def _landed_state(client: Client) -> int | None:
    r = client.messages("EXTENDED_SYS_STATE", since_s=time.monotonic() - 2.0)
    return int(r[-1].msg.landed_state) if r else None


def autopilot_clock_s(client: Client, wall_s: float) -> float | None:
    """The autopilot's clock (s since its boot) at monotonic `wall_s`, from the LOCAL_POSITION_NED
    that arrived nearest to it (its time_boot_ms, plus the wall time since it arrived)."""
    msgs = client.messages("LOCAL_POSITION_NED", since_s=wall_s - 1.0)
    near = [r for r in msgs if abs(r.t_s - wall_s) <= 1.0]
    if not near:
        return None
    r = min(near, key=lambda r: abs(r.t_s - wall_s))
    return r.msg.time_boot_ms / 1000.0 + (wall_s - r.t_s)


#: A LOCAL_POSITION_NED stream silent this much longer than its usual period (s, on the client's
#: receive clock) while an offboard-loss timer runs makes that timing unmeasured: a stall below
#: it moves the measured time by less than the 0.5 s tolerance minus PX4's own spread (1.05-1.21 s).
MAX_TELEMETRY_STALL_S = 0.25


def telemetry_stall_s(client: Client, t0_s: float, t1_s: float) -> float | None:
    """How much longer than its median interval the longest gap between LOCAL_POSITION_NED
    arrivals was over [t0_s, t1_s] (with the messages either side of it), on the client's clock;
    None with fewer than three."""
    arrivals = sorted(r.t_s for r in client.messages("LOCAL_POSITION_NED", since_s=t0_s - 1.0))
    before = [t for t in arrivals if t < t0_s][-1:]
    after = [t for t in arrivals if t > t1_s][:1]
    span = before + [t for t in arrivals if t0_s <= t <= t1_s] + after
    if len(span) < 3:
        return None
    gaps = np.diff(span)
    return float(np.max(gaps) - np.median(gaps))


def _offboard_loss(client: Client, out: dict, key: str, timeout_s: float = 6.0) -> float | None:
    """Stop the stream; time from the last setpoint to the first heartbeat out of OFFBOARD, on
    the autopilot's clock (`<key>_time_s`: the clock COM_OF_LOSS_T runs on; a starved `sitl/`
    skips ticks and PX4's SIH slows, either of which stretched the wall time by 0.4 s in CI
    runs) and on the wall clock (`<key>_wall_s`)."""
    client.poll_heartbeats(True)
    client.stream_velocity(None)
    time.sleep(0.06)  # let the streaming thread see it
    last_sp = client.last_setpoint_s
    t, mode = _mode_change_s(client, lambda n: n != "OFFBOARD", last_sp, timeout_s)
    client.poll_heartbeats(False)
    out[f"{key}_wall_s"] = None if t is None else t - last_sp
    a, b = (None, None) if t is None else (autopilot_clock_s(client, last_sp), autopilot_clock_s(client, t))
    stall_s = None if t is None else telemetry_stall_s(client, last_sp, t)
    out[f"{key}_telemetry_stall_s"] = stall_s
    if stall_s is not None and stall_s > MAX_TELEMETRY_STALL_S:
        # The autopilot or this client stalled while the timer ran: the wall-to-autopilot clock
        # mapping is off by up to the stall (a CI run read 1.64 s for `sitl/`'s 1.0-1.07 s). Not
        # measured, so the run counts as starved and is repeated alone (conftest.REQUIRED).
        a = b = None
    out[f"{key}_time_s"] = None if a is None or b is None else b - a
    out[f"{key}_mode"] = mode
    return t


# --- script 1 ---------------------------------------------------------------------------------
def ground_rules_takeoff_steps_loss(client: Client, truth: TruthFn) -> dict:
    out: dict = {}
    rec = Recorder(truth)
    try:
        client.wait_heartbeat()
        out["boot_mode"] = client.mode()
        out["ack_fast_heartbeat"] = _fast_heartbeat(client)
        client.command(
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, float(mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED), 1e6 / 30.0
        )  # PX4's default on this link; the step figures use it
        for unused in (mavlink2.MAVLINK_MSG_ID_ATTITUDE, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
            # Not used here: PX4 sends them at 100 and 50 Hz, and parsing them costs the suite CPU.
            client.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, float(unused), -1.0)
        # Mode and arming rules on the ground, disarmed, no setpoint ever sent.
        client.poll_heartbeats(True)
        out["ack_offboard_ground_no_setpoint"] = client.set_mode(OFFBOARD_MAIN)
        out["modes_after_offboard_ground_no_setpoint"] = _modes_after(client, 1.5)
        t = time.monotonic()
        out["ack_arm_offboard_no_setpoint"] = client.arm()
        time.sleep(0.5)
        out["armed_after_arm_offboard_no_setpoint"] = client.armed()
        out["arm_refusal_texts"] = client.statustexts(t)
        out["ack_hold_ground"] = client.set_mode(AUTO_MAIN, LOITER_SUB)
        out["ack_unknown_mode"] = client.set_mode(UNKNOWN_MAIN)
        out["ack_takeoff_disarmed"] = client.command(
            mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan
        )
        out["ack_land_disarmed"] = client.command(
            mavlink2.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan
        )
        # One setpoint, then OFFBOARD at once (MAVSDK's Offboard.start() after one set_velocity_ned).
        client.send_velocity(0.0, 0.0, 0.0)
        time.sleep(0.1)
        out["ack_offboard_one_setpoint"] = client.set_mode(OFFBOARD_MAIN)
        # The lone setpoint becomes older than COM_OF_LOSS_T: disarmed, the vehicle stays.
        out["modes_after_offboard_one_setpoint"] = _modes_after(client, 1.8)
        out["ack_arm_offboard_stale_setpoint"] = client.arm()
        time.sleep(0.3)
        out["armed_after_arm_stale"] = client.armed()
        if client.armed():
            client.arm(False)
        out["ack_hold_ground_2"] = client.set_mode(AUTO_MAIN, LOITER_SUB)
        client.poll_heartbeats(False)

        # Takeoff from Hold: PX4's MIS_TAKEOFF_ALT at MPC_TKO_SPEED.
        out["ack_arm_hold"] = client.arm()
        t_cmd = time.monotonic()
        out["ack_takeoff"] = client.command(
            mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan
        )
        _mode_change_s(client, lambda n: n == "AUTO.TAKEOFF", t_cmd - 0.05, 3.0)
        t_done, mode = _mode_change_s(client, lambda n: n != "AUTO.TAKEOFF", t_cmd + 0.2, 30.0)
        out["mode_after_takeoff"] = mode
        time.sleep(3.0)
        tt, pos, _ = rec.arrays(t_cmd)
        h = -pos[:, 2]
        final = float(np.median(h[tt >= tt[-1] - 1.0]))
        out["takeoff_final_height_m"] = final
        above = np.nonzero(h > 0.3)[0]
        out["takeoff_delay_s"] = float(tt[above[0]] - t_cmd) if above.size else None
        lo, hi = np.nonzero(h >= 0.25 * final)[0], np.nonzero(h >= 0.75 * final)[0]
        if lo.size and hi.size and tt[hi[0]] > tt[lo[0]]:
            out["takeoff_climb_rate_m_s"] = float(0.5 * final / (tt[hi[0]] - tt[lo[0]]))
        out["takeoff_duration_s"] = None if t_done is None else t_done - t_cmd

        # OFFBOARD in the air without a recent setpoint, then with a stream.
        client.poll_heartbeats(True)
        out["ack_offboard_air_no_setpoint"] = client.set_mode(OFFBOARD_MAIN)
        out["modes_after_offboard_air_no_setpoint"] = _modes_after(client, 1.5)
        client.poll_heartbeats(False)
        client.set_mode(AUTO_MAIN, LOITER_SUB)
        client.stream_velocity((0.0, 0.0, 0.0))
        time.sleep(0.3)
        out["ack_offboard_air_stream"] = client.set_mode(OFFBOARD_MAIN)
        client.wait_mode("OFFBOARD", 2.0)

        # Velocity steps, measured against ground truth.
        starts: list[tuple[str, float, float, tuple[float, float, float]]] = []
        for name, vel, hold_s in STEPS:
            t0 = time.monotonic()
            client.stream_velocity(vel)
            starts.append((name, t0, t0 + hold_s, vel))
            time.sleep(hold_s)
        prev = (0.0, 0.0, 0.0)
        # The step figures come from the velocity the autopilot reports (LOCAL_POSITION_NED), the
        # one its loop tracks; PX4's estimate wanders from the truth by up to 0.5 m/s (below).
        # They are timed on the autopilot's own clock (time_boot_ms; each step's start mapped onto
        # it by `autopilot_clock_s`), not on when the client happened to read them: on a loaded
        # machine it reads in bursts (a CI run read a 1.33 s rise of `sitl/`, 0.6-0.7 s otherwise).
        lpn = client.messages("LOCAL_POSITION_NED", since_s=starts[0][1])
        est = [(r.t_s, r.msg.time_boot_ms / 1000.0, r.msg.vx, r.msg.vy) for r in lpn]
        est_t = np.array([e[0] for e in est])
        est_ap_t = np.array([e[1] for e in est])
        est_v = np.array([[e[2], e[3], 0.0] for e in est]).reshape(-1, 3)
        for name, t0, t1, vel in starts:
            if not name.startswith("zero"):
                axis = 1 if vel[1] != 0.0 else 0
                sel = (est_t >= t0) & (est_t <= t1)
                ap_t0 = autopilot_clock_s(client, t0)
                tt, vv = est_ap_t[sel] - (t0 if ap_t0 is None else ap_t0) + t0, est_v[sel]
                if ap_t0 is not None and tt.size > 10:
                    m = step_metrics(tt, vv[:, axis], t0_s=t0, v_from=prev[axis], v_to=vel[axis])
                    for k, v in m.items():
                        out[f"step_{name}_{k}"] = v
                    out[f"series_{name}"] = [[round(a - t0, 3), round(b, 3)] for a, b in zip(tt, vv[:, axis])]
                    if name == "turn1":
                        # The old (north) velocity's decay: time until it is below 30 % of 1 m/s
                        # (PX4's estimate wanders by 0.1-0.2 m/s, so 10 % is not reached reliably).
                        below = np.nonzero(np.abs(vv[:, 0]) < 0.3)[0]
                        out["step_turn1_north_decay_s"] = float(tt[below[0]] - t0) if below.size else None
            prev = vel
        tt, _, vv = rec.arrays(starts[0][1], starts[-1][2])
        if tt.size and est_t.size:
            diff = np.hypot(np.interp(tt, est_t, est_v[:, 0]) - vv[:, 0], np.interp(tt, est_t, est_v[:, 1]) - vv[:, 1])
            out["steps_truth_minus_estimate_p95_m_s"] = float(np.percentile(diff, 95))
        out["series_est"] = [
            [round(a - starts[0][1], 3), round(b, 3), round(c, 3)] for a, b, c in zip(est_t, est_v[:, 0], est_v[:, 1])
        ]
        out["series_all"] = [
            [round(a - starts[0][1], 3), round(b, 3), round(c, 3)] for a, b, c in zip(tt, vv[:, 0], vv[:, 1])
        ]

        # Offboard loss with COM_OBL_RC_ACT = 5 (Hold).
        p = client.param_set("COM_OBL_RC_ACT", 5, INT32)
        out["obl_set_hold_echo"] = None if p is None else param_number(p)
        _offboard_loss(client, out, "loss_hold")
        time.sleep(1.0)

        # Again with COM_OBL_RC_ACT = 4 (Land): the landing and the auto-disarm after it.
        client.stream_velocity((0.0, 0.0, 0.0))
        time.sleep(0.3)
        client.set_mode(OFFBOARD_MAIN)
        client.wait_mode("OFFBOARD", 2.0)
        client.param_set("COM_OBL_RC_ACT", 4, INT32)
        time.sleep(0.5)
        h0 = rec.height_m()
        t_loss = _offboard_loss(client, out, "loss_land")
        if t_loss is not None:
            _wait(lambda: _landed_state(client) == mavlink2.MAV_LANDED_STATE_ON_GROUND, 40.0)
            t_ground = time.monotonic()
            _wait(lambda: client.armed() is False, 15.0)
            t_disarm = time.monotonic()
            tt, pos, vel = rec.arrays(t_loss, t_ground)
            h = -pos[:, 2]
            mid = (h < 0.8 * h0) & (h > 0.3)
            out["land_descent_rate_m_s"] = float(np.median(vel[mid, 2])) if mid.any() else None
            # On the autopilot's clock, as the offboard-loss times: a CI run read PX4's as 3.17 s of
            # wall time (2.0-2.6 s when PX4 keeps real time).
            ap_ground_s, ap_disarm_s = autopilot_clock_s(client, t_ground), autopilot_clock_s(client, t_disarm)
            out["land_ground_to_disarm_wall_s"] = t_disarm - t_ground
            out["land_ground_to_disarm_s"] = (
                None if ap_ground_s is None or ap_disarm_s is None else ap_disarm_s - ap_ground_s
            )
            out["land_disarmed"] = client.armed() is False
        out["texts"] = client.statustexts(-math.inf)
        out["realtime_factor"] = realtime_factor(client)
    finally:
        client.stream_velocity(None)
        rec.stop()
    return out


# --- script 2 ---------------------------------------------------------------------------------
#: Messages whose default rates on the offboard link are measured (the bridge relies on them).
RATE_MESSAGES = (
    "HEARTBEAT",
    "SYS_STATUS",
    "EXTENDED_SYS_STATE",
    "LOCAL_POSITION_NED",
    "GLOBAL_POSITION_INT",
    "ATTITUDE",
    "HOME_POSITION",
    "GPS_RAW_INT",
    "BATTERY_STATUS",
)


def _rate_hz(client: Client, kind: str, t0_s: float, t1_s: float) -> float:
    """Messages a second of `kind` between monotonic t0_s and t1_s, counted on the autopilot's
    clock: a message stamped with it (time_boot_ms) by its own stamp, any other (HEARTBEAT,
    SYS_STATUS) by the stamp of the last LOCAL_POSITION_NED read before it (the reader keeps the
    link's order). A reader thread starved for half a second on a loaded machine reads a backlog
    late, and counted on arrival times that made sitl's 5 Hz look like 5.75 Hz in a CI run."""
    lpn = client.messages("LOCAL_POSITION_NED", since_s=t0_s - 5.0)
    lpn_t = [r.t_s for r in lpn]

    def clock_of(r: Received) -> float | None:
        if hasattr(r.msg, "time_boot_ms"):
            return r.msg.time_boot_ms / 1000.0
        k = bisect.bisect_right(lpn_t, r.t_s) - 1
        return None if k < 0 else lpn[k].msg.time_boot_ms / 1000.0

    a0, a1 = autopilot_clock_s(client, t0_s), autopilot_clock_s(client, t1_s)
    if a0 is None or a1 is None or a1 <= a0:  # no position stream: arrival times it is
        got = [r for r in client.messages(kind, since_s=t0_s) if r.t_s <= t1_s]
        return len(got) / (t1_s - t0_s)
    stamps = [clock_of(r) for r in client.messages(kind, since_s=t0_s - 5.0)]
    return sum(1 for a in stamps if a is not None and a0 <= a < a1) / (a1 - a0)


def telemetry_params_adsb_rtl(client: Client, truth: TruthFn) -> dict:
    out: dict = {}
    rec = Recorder(truth)
    try:
        client.wait_heartbeat()
        time.sleep(1.0)
        t0 = time.monotonic()
        time.sleep(5.0)
        t1 = time.monotonic()
        for kind in RATE_MESSAGES:
            out[f"rate_default_{kind}_hz"] = _rate_hz(client, kind, t0, t1)
        # SET_MESSAGE_INTERVAL: 5 Hz LOCAL_POSITION_NED, 20 Hz GLOBAL_POSITION_INT, an unknown id.
        out["ack_interval_lpn"] = client.command(
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, float(mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED), 200_000.0
        )
        out["ack_interval_gpi"] = client.command(
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, float(mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT), 50_000.0
        )
        out["ack_interval_unknown"] = client.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 9999.0, 100_000.0)
        time.sleep(0.5)
        t0 = time.monotonic()
        time.sleep(4.0)
        t1 = time.monotonic()
        out["rate_set_LOCAL_POSITION_NED_hz"] = _rate_hz(client, "LOCAL_POSITION_NED", t0, t1)
        out["rate_set_GLOBAL_POSITION_INT_hz"] = _rate_hz(client, "GLOBAL_POSITION_INT", t0, t1)
        out["ack_fast_heartbeat"] = _fast_heartbeat(client)
        out["ack_request_home"] = client.command(
            mavlink2.MAV_CMD_REQUEST_MESSAGE, float(mavlink2.MAVLINK_MSG_ID_HOME_POSITION)
        )

        # Parameters: read types, byte-wise INT32, PARAM_SET echoes, an unknown name.
        for name in (
            "COM_OF_LOSS_T",
            "COM_OBL_RC_ACT",
            "NAV_RCL_ACT",
            "MIS_TAKEOFF_ALT",
            "MPC_TKO_SPEED",
            "COM_DISARM_LAND",
            "RTL_RETURN_ALT",
            "MPC_XY_VEL_P_ACC",
            "MPC_XY_VEL_I_ACC",
            "MPC_XY_VEL_D_ACC",
            "MPC_TILTMAX_AIR",
            "MPC_LAND_SPEED",
            "RTL_CONE_ANG",
            "COM_DISARM_PRFLT",
        ):
            p = client.param_read(name)
            out[f"param_{name}_type"] = None if p is None else int(p.param_type)
            out[f"param_{name}_value"] = None if p is None else param_number(p)
        out["param_unknown_answered"] = client.param_read("NOT_A_PARAM", timeout_s=1.5) is not None
        p = client.param_set("COM_OF_LOSS_T", 1.5, REAL32)
        out["param_set_real_echo"] = None if p is None else (int(p.param_type), param_number(p))
        p = client.param_set("COM_OBL_RC_ACT", 4, INT32)
        out["param_set_int_echo"] = None if p is None else (int(p.param_type), param_number(p))
        client.param_set("COM_OF_LOSS_T", 1.0, REAL32)
        client.param_set("COM_OBL_RC_ACT", 0, INT32)
        out["param_after_restore"] = param_number(client.param_read("COM_OBL_RC_ACT"))
        # The loss below is timed against this value (a CI run timed PX4's at 1.57 s, as if the
        # restore to 1.0 had not landed).
        p = client.param_read("COM_OF_LOSS_T")
        out["param_of_loss_t_after_restore"] = None if p is None else param_number(p)

        # ADS-B relay: a transponder report sent to the vehicle comes back under its system id.
        t_sent = time.monotonic()
        for k in range(5):
            client.conn.mav.adsb_vehicle_send(
                ADSB_ICAO,
                int(47.40 * 1e7),
                int(8.55 * 1e7),
                mavlink2.ADSB_ALTITUDE_TYPE_GEOMETRIC,
                520_000,
                9000,
                1500,
                50,
                ADSB_CALLSIGN,
                mavlink2.ADSB_EMITTER_TYPE_UAV,
                1,
                mavlink2.ADSB_FLAGS_VALID_COORDS
                | mavlink2.ADSB_FLAGS_VALID_ALTITUDE
                | mavlink2.ADSB_FLAGS_VALID_CALLSIGN
                | mavlink2.ADSB_FLAGS_VALID_VELOCITY
                | mavlink2.ADSB_FLAGS_VALID_HEADING,
                0,
            )
            time.sleep(0.2)
        time.sleep(0.5)
        relayed = [
            r
            for r in client.messages("ADSB_VEHICLE", since_s=t_sent, from_vehicle=False)
            if r.msg.ICAO_address == ADSB_ICAO
        ]
        out["adsb_relayed_count"] = len(relayed)
        if relayed:
            m = relayed[0].msg
            out["adsb_relay_sysid_is_vehicle"] = m.get_srcSystem() == client.system_id
            out["adsb_relay_compid"] = m.get_srcComponent()
            out["adsb_relay_callsign"] = m.callsign if isinstance(m.callsign, str) else m.callsign.decode()
            out["adsb_relay_lat_lon_alt"] = (m.lat, m.lon, m.altitude)
            out["adsb_relay_latency_s"] = relayed[0].t_s - t_sent

        # Offboard loss with PX4's default COM_OBL_RC_ACT (0) and NAV_RCL_ACT (2), no RC: RTL.
        client.param_set("RTL_RETURN_ALT", 10.0, REAL32)
        client.stream_velocity((0.0, 0.0, 0.0))
        time.sleep(0.3)
        out["ack_offboard_ground_stream"] = client.set_mode(OFFBOARD_MAIN)
        out["ack_arm_offboard_stream"] = client.arm()
        client.stream_velocity((0.0, 0.0, -1.5))
        _wait(lambda: rec.height_m() > 3.0, 15.0)
        client.stream_velocity((2.0, 0.0, 0.0))
        time.sleep(5.0)
        client.stream_velocity((0.0, 0.0, 0.0))
        time.sleep(2.0)
        s = rec.latest()
        out["rtl_start_dist_m"] = math.hypot(s.pos_ned_m[0], s.pos_ned_m[1])
        out["rtl_start_height_m"] = -s.pos_ned_m[2]
        t_loss = _offboard_loss(client, out, "loss_default")
        if t_loss is not None:
            _wait(lambda: client.armed() is False, 60.0)
            out["rtl_disarmed"] = client.armed() is False
            out["rtl_loss_to_disarm_s"] = time.monotonic() - t_loss
            tt, pos, _ = rec.arrays(t_loss)
            h = -pos[:, 2]
            out["rtl_max_height_m"] = float(h.max())
            out["rtl_end_dist_m"] = float(math.hypot(pos[-1, 0], pos[-1, 1]))
            # When it left the climb: first time the horizontal distance dropped by 1 m.
            d = np.hypot(pos[:, 0], pos[:, 1])
            moved = np.nonzero(d < d[0] - 1.0)[0]
            out["rtl_height_when_returning_m"] = float(h[moved[0]]) if moved.size else None
        out["texts"] = client.statustexts(-math.inf)
        out["realtime_factor"] = realtime_factor(client)
    finally:
        client.stream_velocity(None)
        rec.stop()
    return out


SCRIPTS = (ground_rules_takeoff_steps_loss, telemetry_params_adsb_rtl)
