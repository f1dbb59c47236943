"""The start of a flight, steps 1-5 of `bridge.flight.controller`: connect, telemetry rates,
preflight (with the planner's warm-up and timing), arming and takeoff, OFFBOARD."""

from __future__ import annotations

import logging
import time
from collections import Counter
from functools import partial

import numpy as np

from bridge.autopilots import Autopilot, autopilot_for
from bridge.errors import LinkTimeoutError, PreflightError
from bridge.flight.base import FlightParts
from bridge.flight.constants import (
    HOVER_SETPOINT_LIFE_S,
    PREARM_REASON_WAIT_S,
    UNSIGNED_EVIDENCE,
)
from bridge.flight.mission import (
    PLANNER_CHECK_ROUNDS,
)
from bridge.flight.state import (
    OwnVehicle,
    PositionSample,
    VehicleState,
)
from bridge.mavlink import codecs
from bridge.mavlink.codecs import MavLandedState, MessageId
from bridge.flight.fence import NO_FENCE_WARNING, describe_item, rally_items
from bridge.mavlink.link import VehicleLink
from bridge.mavlink.shared_port import shared_port
from bridge.mavlink.mission_items import MavMissionType, MissionItem
from bridge.mavlink.mission_transfer import MissionClient, MissionTransferError, type_name
from bridge.mavlink.streamer import SetpointStreamer
from bridge.mission.geo import VehicleFrame
from planner.algorithm import plan_step
from planner.warmup import timing_scene, warm_up

#: How long the links are watched after the heartbeats for a second sender of an own system id.
SECOND_SENDER_WATCH_S = 0.5

LOG = logging.getLogger(__name__)

#: Resends of the MISSION_CLEAR_ALL that asks whether a vehicle speaks the fence protocol at all
#: ("if_answered"): 2 tries of 1.5 s, the time added to a flight on an autopilot that does not.
FENCE_PROBE_RETRIES = 1


class StartupSequence(FlightParts):
    """`SwarmFlight`'s steps before the control loop (a part of it: it uses the flight's state)."""

    # --- 1. connect ----------------------------------------------------------------------
    def _connect(self) -> None:
        self._phase = "connecting"
        sharing = Counter(target.url.strip() for target in self.mission.own_vehicles)
        for url, count in sharing.items():
            if count > 1:
                shared_port(url).expect(
                    frozenset(t.system_id for t in self.mission.own_vehicles if t.url.strip() == url)
                )
        for target in self.mission.own_vehicles:
            tlog = None if self.tlog_dir is None else self.tlog_dir / f"{target.name}.tlog"
            # Vehicles on one endpoint (a radio, a router) share its socket, told apart by system id.
            extra = {"shared": shared_port(target.url)} if sharing[target.url.strip()] > 1 else {}
            link = self._link_factory(
                target.name,
                target.url,
                system_id=target.system_id,
                clock=self.clock,
                tlog_path=tlog,
                signing=self.mission.signing,
                **extra,
            )
            link.add_traffic_listener(self._on_traffic)
            link.prioritise_traffic(frozenset(self._names_by_icao))
            self._own.append(OwnVehicle(target=target, link=link))
            link.open()
        for url in self.mission.observe:
            # An observe feed is read-only: it never sends (no streamer, no commands), and
            # its traffic reports are taken from whichever system sends them.
            observer = self._link_factory(
                f"observe:{url}", url, system_id=-1, clock=self.clock, signing=self.mission.signing
            )
            observer.accept_any_system = True
            observer.add_traffic_listener(self._on_traffic)
            self._observers.append(observer.open())
        self._streamer = SetpointStreamer(
            [o.link for o in self._own], rate_hz=self.mission.rate_hz, clock=self.clock
        ).start()
        missing = []
        deadline_s = self.clock() + self.settings.heartbeat_timeout_s
        require_signed = self.mission.signing is not None and self.mission.signing.require
        for own in self._own:
            remaining = max(0.1, deadline_s - self.clock())

            def answered(link: VehicleLink = own.link) -> bool:
                # An autopilot that cannot sign shows within a few of its heartbeats: stop
                # waiting then, and say so below, rather than time out on silence.
                return (
                    self.stop_event.is_set()
                    or link.latest("heartbeat") is not None
                    or (
                        require_signed
                        and link.stats.signing_rejected >= UNSIGNED_EVIDENCE
                        and link.stats.unsigned_in >= UNSIGNED_EVIDENCE
                    )
                )

            try:
                own.link.wait_until(answered, what="heartbeat", timeout_s=remaining)
            except LinkTimeoutError:
                pass
            if own.link.latest("heartbeat") is None and not answered():
                missing.append(f"{own.target.name} ({own.target.url}, system id {own.target.system_id})")
        if self.stop_event.is_set():
            return  # a stop while connecting: nothing was asked of any vehicle
        unsigned = [
            own
            for own in self._own
            if own.link.latest("heartbeat") is None
            and require_signed
            and own.link.stats.signing_rejected > 0
            and own.link.stats.unsigned_in > 0
        ]
        if unsigned:
            names = ", ".join(o.target.name for o in unsigned)
            raise PreflightError(
                f"preflight failed, nothing armed: {names} answer only unsigned MAVLink "
                f"({sum(o.link.stats.unsigned_in for o in unsigned)} unsigned datagrams rejected). The autopilot "
                f"does not sign (PX4 v1.17 has no MAVLink 2 signing; ArduPilot signs once the key is set on it, with "
                f"SETUP_SIGNING while disarmed), so signing.require: true cannot be honoured "
                f"on it; fly it with signing.require: false (signed out, unsigned in accepted) or without signing"
            )
        if missing:
            raise LinkTimeoutError("heartbeat of " + ", ".join(missing), self.settings.heartbeat_timeout_s)
        # Two vehicles configured with one system id (a classic field mistake) before anything is
        # asked of either: a command would go to whichever spoke first. Watched a moment, as the
        # second shows within a few of its frames (checked again in preflight).
        self._sleep(SECOND_SENDER_WATCH_S)
        twins = [f"{own.target.name}: {why}" for own in self._own if (why := own.link.second_sender()) is not None]
        if twins:
            raise PreflightError("preflight failed, nothing armed:\n  " + "\n  ".join(twins))
        # The firmware is known from the first heartbeat: refuse others before asking anything.
        foreign = []
        for own in self._own:
            first = own.link.latest("heartbeat")
            assert first is not None  # every vehicle without a heartbeat raised above
            hb = first.value
            own.firmware = _choose_autopilot(self.autopilot, hb)
            if own.firmware is None:
                wanted = "PX4 or ArduPilot" if self.autopilot is None else self.autopilot.name
                foreign.append(f"{own.target.name}: autopilot is {_autopilot_name(hb.autopilot)}, not {wanted}")
        if foreign:
            raise PreflightError("preflight failed, nothing armed:\n  " + "\n  ".join(foreign))
        self._log("all %d vehicles answered", len(self._own))

    # --- 2. telemetry rates ----------------------------------------------------------------
    def _configure_telemetry(self) -> None:
        self._phase = "telemetry"
        rate = max(self.mission.rate_hz, 5.0)
        requests = [
            (MessageId.GLOBAL_POSITION_INT, rate),
            (MessageId.LOCAL_POSITION_NED, rate),
            (MessageId.SYS_STATUS, 2.0),
            (MessageId.GPS_RAW_INT, 2.0),
            (MessageId.EXTENDED_SYS_STATE, 2.0),
            *self.settings.message_rates_hz,
        ]

        def configure(own: OwnVehicle) -> None:
            for msg_id, hz in requests:
                ack = own.link.command(
                    codecs.set_message_interval(int(msg_id), hz),
                    timeout_s=self.settings.command_timeout_s,
                    retries=self.settings.command_retries,
                    what=f"SET_MESSAGE_INTERVAL({_msg_name(msg_id)})",
                )
                if ack.result != codecs.MavResult.ACCEPTED:
                    # A rate we could not set is not fatal: the preflight below checks that
                    # the telemetry itself arrives.
                    self._event(
                        "warning", f"{own.target.name}: rate of {_msg_name(msg_id)} not set ({ack.result_name})"
                    )
            for msg_id in self.settings.unused_streams:
                # Not read by the planner: parsing them cost each swarm process of a real PX4
                # flight most of its CPU (PX4's onboard link sends ~400 messages/s per vehicle,
                # ~290 of them ATTITUDE, HIGHRES_IMU, ATTITUDE_QUATERNION, ODOMETRY, ...). Other
                # links (the ground station's) keep theirs; a refusal is harmless.
                ack = own.link.command(
                    codecs.stop_message(int(msg_id)),
                    timeout_s=self.settings.command_timeout_s,
                    retries=self.settings.command_retries,
                    what=f"SET_MESSAGE_INTERVAL({msg_id}, off)",
                )
                if ack.result != codecs.MavResult.ACCEPTED:
                    LOG.debug("%s: stream %d not stopped (%s)", own.target.name, msg_id, ack.result_name)
            own.link.command(
                codecs.request_message(int(MessageId.HOME_POSITION)),
                timeout_s=self.settings.command_timeout_s,
                retries=self.settings.command_retries,
                what="REQUEST_MESSAGE(HOME_POSITION)",
            )

        self._for_each(configure)

    # --- 3. preflight ----------------------------------------------------------------------
    def _prearm_reasons(self, own: OwnVehicle) -> list[str]:
        """The vehicle's own words for its failing pre-arm checks: those it said already, else
        what it says when asked (ArduPilot's MAV_CMD_RUN_PREARM_CHECKS), waiting up to
        PREARM_REASON_WAIT_S for them. Asking arms nothing."""
        reasons = _arming_reasons(own.link.statustexts())
        cmd = own.autopilot.run_prearm_checks()
        if reasons or cmd is None:
            return reasons
        asked_s = self.clock()
        try:
            own.link.command(cmd, timeout_s=self.settings.command_timeout_s, retries=1, what="RUN_PREARM_CHECKS")
        except LinkTimeoutError:
            return []
        while self.clock() < asked_s + PREARM_REASON_WAIT_S:
            reasons = _arming_reasons(own.link.statustexts(since_s=asked_s))
            if reasons or self.stop_event.is_set():
                break
            self._sleep(0.05)  # through stop_event: a stop ends the wait, a test clock can follow it
        return reasons

    def _preflight(self) -> None:
        self._phase = "preflight"
        problems: list[str] = []
        left_out: list[OwnVehicle] = []
        timeout_s = self.settings.telemetry_timeout_s
        for own in self._own:
            name = own.target.name
            heartbeat = own.link.latest("heartbeat")
            assert heartbeat is not None  # _connect raised for every vehicle without one
            hb: codecs.Heartbeat = heartbeat.value
            try:
                home: codecs.HomePosition = own.link.wait_for("home", timeout_s=timeout_s).value
                gps: codecs.GpsRaw = own.link.wait_for("gps", timeout_s=timeout_s).value
                status: codecs.SysStatus = own.link.wait_for("sys_status", timeout_s=timeout_s).value
                local: codecs.LocalPosition = own.link.wait_for("local", timeout_s=timeout_s).value
            except LinkTimeoutError as exc:
                problems.append(f"{name}: {exc}")
                continue
            twice = own.link.second_sender()
            if twice is not None:
                problems.append(f"{name}: {twice}")
            if not gps.has_3d_fix:
                problems.append(f"{name}: no 3-D GPS fix ({gps.fix_type.name})")
            required = int(codecs.PREFLIGHT_SENSORS)
            if not self.settings.check_prearm:
                required &= ~int(codecs.SysStatusSensor.PREARM_CHECK)
            bad = status.unhealthy_sensors(required)
            if self.settings.check_prearm and own.autopilot.prearm_in_health_only and not self._prearm_healthy(own):
                # PX4 v1.17 reports the pre-arm bit in SYS_STATUS health only (never in present),
                # and clears it while any arming check fails: absent means failing.
                bad = [b for b in bad if "PREARM" not in b] + ["PREARM_CHECK"]
            prearm_only = bad and all("PREARM" in b for b in bad)
            reasons = self._prearm_reasons(own) if any("PREARM" in b for b in bad) else []
            why = f" ({'; '.join(reasons)})" if reasons else ""
            if prearm_only and self.mission.on_command_refused == "continue":
                # It would refuse to arm: leave it out now (on the ground, never armed).
                left_out.append(own)
                self._event("warning", f"{name}: pre-arm checks failing{why}")
            elif bad:
                problems.append(f"{name}: failing checks: {', '.join(bad)}{why}")
            own.frame = VehicleFrame.from_home(home.lat_deg, home.lon_deg, home.alt_amsl_m, self.mission.frame)
            pos = own.frame.local_ned_to_mission_enu(np.array(local.pos_ned_m))
            own.last_pos_enu_m = pos[:2]
            latest_local = own.link.latest("local")
            assert latest_local is not None  # waited for above
            own.last_fresh_s = latest_local.received_s
            own.last_pos_sample = PositionSample(pos[:2], own.last_fresh_s, local.time_boot_s)
            inside = self.mission.area.contains(pos[None, :2], tol_m=self.settings.area_tol_m)
            if not bool(np.asarray(inside).reshape(-1)[0]):
                problems.append(f"{name}: at ENU ({pos[0]:.1f}, {pos[1]:.1f}) m, outside the area")
            ext = own.link.latest("ext_state")
            in_air = ext is not None and ext.value.landed_state == MavLandedState.IN_AIR
            if hb.armed and in_air:
                own.airborne_at_start = True  # a restarted planner takes it over without re-arming
                self._event("info", f"{name} already airborne: taken over without arming")
            elif hb.armed:
                problems.append(f"{name}: already armed on the ground")
        if not problems:
            problems += self._set_failsafe_params()
        if not problems:
            problems += self._set_fence()
        if problems:
            raise PreflightError("preflight failed, nothing armed:\n  " + "\n  ".join(problems))
        for own in self._own:
            own.state = VehicleState.READY
        for own in left_out:
            self._leave_out(own, "arm (pre-arm checks failing)")
        self._log("preflight passed for %d vehicles", len(self._own) - len(left_out))

    def _prearm_healthy(self, own: OwnVehicle) -> bool:
        """Wait (up to `telemetry_timeout_s`) for SYS_STATUS to report the pre-arm checks passing."""

        def healthy() -> bool:
            st = own.link.latest("sys_status")
            return st is not None and bool(st.value.sensors_health & codecs.SysStatusSensor.PREARM_CHECK)

        try:
            own.link.wait_until(healthy, what="pre-arm checks", timeout_s=self.settings.telemetry_timeout_s)
        except LinkTimeoutError:
            return False
        return True

    def _set_failsafe_params(self) -> list[str]:
        """Set the autopilot's own failsafe parameters from the mission and read them back."""
        problems: list[str] = []
        set_names: list[str] = []

        def configure(own: OwnVehicle) -> None:
            requests = own.autopilot.failsafe_params(
                offboard_loss_action=self.mission.offboard_loss_action,
                offboard_loss_timeout_s=self.mission.offboard_loss_timeout_s,
                control_period_s=self.period_s,
            )
            for req in requests:
                try:
                    got = own.link.param_set(
                        req.name,
                        req.value,
                        param_type=req.param_type,
                        timeout_s=self.settings.command_timeout_s,
                        retries=self.settings.command_retries,
                    )
                except LinkTimeoutError as exc:
                    problems.append(f"{own.target.name}: {req.name} could not be set ({exc})")
                    continue
                if abs(got - req.value) > req.tolerance:
                    problems.append(f"{own.target.name}: {req.name} reads back {got:g} after setting {req.value:g}")
                else:
                    own.events.append(f"{req.name} = {got:g}")
                    set_names.append(f"{own.target.name} {req.name}={got:g}")

        self._for_each(configure)
        if not problems:
            self._log("failsafe parameters set and read back: %s", ", ".join(sorted(set_names)))
        return problems

    def _set_fence(self) -> list[str]:
        """Upload the fence and the rally point to every vehicle, set the fence's parameters, and
        read all of it back, item by item and parameter by parameter (`bridge.flight.fence`);
        a problem per mismatch, naming the vehicle, the item and the field.

        `FlightSettings.autopilot_fence`: "required" refuses a vehicle whose fence cannot be
        uploaded and read back; "if_answered" first asks whether the vehicle speaks the fence
        protocol at all (`_answers_fence_protocol`) and flies one that does not with a loud warning
        in the log and the report (an autopilot without the protocol); "off" uploads nothing, said
        as loudly."""
        fence = self.mission.fence
        mode = self.settings.autopilot_fence
        if mode == "off" or fence is None or not fence.enabled:
            why = (
                "fence.enabled is false"
                if fence is not None and not fence.enabled
                else "the autopilot fence is off for this flight: fly --no-autopilot-fence, or an in-process flight's "
                "FlightSettings.autopilot_fence"
            )
            self.report.fence = {"enabled": False, "warning": f"{NO_FENCE_WARNING} ({why})"}
            self._event("warning", f"{NO_FENCE_WARNING} ({why})")
            LOG.warning("%s (%s)", NO_FENCE_WARNING, why)
            return []
        problems: list[str] = []
        records: dict[str, dict[str, object]] = {}
        items = self.mission.fence_items

        undeclared: list[str] = []

        def configure(own: OwnVehicle) -> None:
            name = own.target.name
            if mode == "if_answered" and not self._answers_fence_protocol(own):
                undeclared.append(name)
                return
            home_stamped = own.link.latest("home")
            if home_stamped is None:
                problems.append(f"{name}: no HOME_POSITION, so no fence ceiling or rally point")
                return
            home: codecs.HomePosition = home_stamped.value
            ceiling_above_home_m = self.mission.frame.origin.alt_amsl_m + fence.ceiling_m - home.alt_amsl_m
            alt_above_home_m = self.mission.target_alt_amsl_m - home.alt_amsl_m
            if ceiling_above_home_m <= alt_above_home_m:
                problems.append(
                    f"{name}: the fence ceiling is {ceiling_above_home_m:.1f} m above its home, not above the swarm's "
                    f"altitude there ({alt_above_home_m:.1f} m)"
                )
                return
            rally = rally_items(home_lat_deg=home.lat_deg, home_lon_deg=home.lon_deg, alt_above_home_m=alt_above_home_m)
            client = MissionClient(own.link, timeout_s=self.settings.mission_item_timeout_s)
            try:
                for mission_type, wanted in ((MavMissionType.FENCE, items), (MavMissionType.RALLY, rally)):
                    client.clear(mission_type)
                    client.upload(wanted, mission_type)
            except (MissionTransferError, LinkTimeoutError) as exc:
                hint = (
                    f" ({len(items)} fence items: PX4 keeps at most 64; fewer vertices in the area and its zones, or "
                    "fence.enabled: false)"
                    if "NO_SPACE" in str(exc)
                    else ""
                )
                problems.append(f"{name}: fence upload failed: {exc}{hint}")
                return
            requests = own.autopilot.fence_params(
                action=fence.action,
                ceiling_above_home_m=ceiling_above_home_m,
                radius_m=self.mission.own_params.radius_m,
            )
            params: dict[str, float] = {}
            for req in requests:
                try:
                    own.link.param_set(
                        req.name,
                        req.value,
                        param_type=req.param_type,
                        timeout_s=self.settings.command_timeout_s,
                        retries=self.settings.command_retries,
                    )
                except LinkTimeoutError as exc:
                    problems.append(f"{name}: fence parameter {req.name} could not be set ({exc})")
                    return
            # Read back only once everything is set: a later parameter may change an earlier one.
            for req in requests:
                try:
                    got = own.link.param_get(
                        req.name, timeout_s=self.settings.command_timeout_s, retries=self.settings.command_retries
                    )
                except LinkTimeoutError as exc:
                    problems.append(f"{name}: fence parameter {req.name} could not be read back ({exc})")
                    continue
                if abs(got - req.value) > req.tolerance:
                    problems.append(f"{name}: fence parameter {req.name} reads back {got:g}, set {req.value:g}")
                params[req.name] = got
            try:
                for mission_type, wanted in ((MavMissionType.FENCE, items), (MavMissionType.RALLY, rally)):
                    got_items = client.download(mission_type, max_items=len(wanted))
                    problems.extend(_item_mismatches(name, type_name(mission_type), wanted, got_items))
            except (MissionTransferError, LinkTimeoutError) as exc:
                problems.append(f"{name}: fence read-back failed: {exc}")
                return
            records[name] = {
                "items": len(items),
                "rally": [rally[0].lat_e7, rally[0].lon_e7, rally[0].alt_m],
                "ceiling_above_home_m": round(ceiling_above_home_m, 3),
                "params": params,
                "ignored_messages": client.stats.ignored,
                "retries": client.stats.retries,
            }
            own.events.append(
                f"fence: {len(items)} items, rally 1, " + ", ".join(f"{k}={v:g}" for k, v in params.items())
            )

        self._for_each(configure)
        if undeclared:
            warning = (
                f"{NO_FENCE_WARNING} on {', '.join(sorted(undeclared))}: the autopilot does not answer the mission "
                "protocol's fence list (MISSION_CLEAR_ALL unanswered)"
            )
            self._event("warning", warning)
            LOG.warning("%s", warning)
        self.report.fence = {
            "enabled": bool(records) or not undeclared,
            "unfenced": sorted(undeclared),
            "warning": warning if undeclared else None,
            "action": fence.action,
            "ceiling_m": fence.ceiling_m,
            "items": len(items),
            "summary": fence.summary(),
            "vehicles": records,
        }
        if not problems:
            self._log("autopilot fence uploaded and read back on %d vehicles: %s", len(records), fence.summary())
        return problems

    def _answers_fence_protocol(self, own: OwnVehicle) -> bool:
        """Whether the vehicle answers MISSION_CLEAR_ALL of its fence list (which clears it: the
        upload's first step anyway), with FENCE_PROBE_RETRIES resends. PX4 v1.17 does not declare
        MAV_PROTOCOL_CAPABILITY_MISSION_FENCE in AUTOPILOT_VERSION (measured: 0xe8ff) although it
        serves the fence list, so the answer itself is the test."""
        client = MissionClient(own.link, timeout_s=self.settings.mission_item_timeout_s, retries=FENCE_PROBE_RETRIES)
        try:
            client.clear(MavMissionType.FENCE)
        except LinkTimeoutError:
            return False
        return True

    def _warm_up_planner(self) -> None:
        """Compile (or load) the planner's kernels, then time steps of this mission's size;
        PreflightError, before anything is armed, when they do not fit in the control period."""
        self._phase = "planner warm-up"
        mission = self.mission
        t0 = time.perf_counter()
        warm_up(
            mission.area,
            density=mission.density,
            swarms=mission.swarms,
            params=self.params,
            free_space=mission.free_space,
        )
        self.report.warmup_s = time.perf_counter() - t0
        # Every planner runs every vehicle's LP ("safe" mode): the size is the whole mission's.
        counts = [sum(1 for v in mission.vehicles if v.swarm == s.name) for s in mission.swarms]
        scene = timing_scene(mission.area, counts)
        still = [np.zeros_like(p) for p in scene]
        own = [s.name for s in mission.swarms].index(mission.own)
        # Timed in up to PLANNER_CHECK_ROUNDS rounds a second apart, the best round counting: a
        # start-up load spike (autopilots booting, the other planners compiling) is not the steady
        # state, while a machine too slow in every round still refuses.
        times_s: list[float] = []
        typical_s = float("inf")
        for round_index in range(PLANNER_CHECK_ROUNDS):
            if round_index:
                time.sleep(1.0)
            round_s = []
            for _ in range(max(1, self.settings.planner_check_steps)):
                t1 = time.perf_counter()
                plan_step(
                    scene,
                    still,
                    mission.swarms,
                    mission.area,
                    density=mission.density,
                    params=self.params,
                    plan_for=[own],
                    free_space=mission.free_space,
                )
                round_s.append(time.perf_counter() - t1)
            if float(np.median(round_s)) < typical_s:
                times_s, typical_s = round_s, float(np.median(round_s))
            if typical_s <= self.period_s:
                break
        self.report.warmup_step_ms = [round(t * 1000.0, 3) for t in times_s]
        self._log(
            "planner warmed up in %.2f s; a step of %d vehicles takes %.1f ms (median of %d, worst %.1f ms), "
            "the control period is %.1f ms",
            self.report.warmup_s,
            sum(counts),
            typical_s * 1e3,
            len(times_s),
            max(times_s) * 1e3,
            self.period_s * 1e3,
        )
        if typical_s > self.period_s:
            raise PreflightError(
                f"preflight failed, nothing armed: the planner cannot keep up on this machine: a step of this "
                f"mission's size ({sum(counts)} vehicles) takes {typical_s * 1e3:.1f} ms (median of {len(times_s)} "
                f"timed steps after warm-up, worst {max(times_s) * 1e3:.1f} ms), longer than the control period of "
                f"{self.period_s * 1e3:.1f} ms (control.rate_hz {mission.rate_hz:g}); lower control.rate_hz or "
                f"free the CPU"
            )

    # --- 4. arm and take off ----------------------------------------------------------------
    def _arm_and_take_off(self) -> None:
        self._phase = "arming"
        on_ground = [o for o in self._own if not o.airborne_at_start and o.state != VehicleState.FAILED]
        for own in on_ground:
            # ArduCopter takes off only in GUIDED: in it before arming (PX4 takes off from any mode).
            if own.autopilot.takeoff_after_arming and not self._checked(
                own, own.autopilot.set_offboard(), "OFFBOARD", by_policy=True
            ):
                continue
            if self._checked(own, own.autopilot.arm(), "arm", by_policy=True):
                own.state = VehicleState.ARMED
                self._event("info", f"{own.target.name} armed")
        on_ground = [o for o in on_ground if o.state == VehicleState.ARMED]
        self._phase = "takeoff"
        alt = self.mission.target_alt_amsl_m
        for own in on_ground:
            if self._checked(
                own,
                own.autopilot.takeoff(alt_amsl_m=alt, home_alt_amsl_m=self._home_alt_amsl_m(own)),
                "takeoff",
                by_policy=True,
            ):
                own.state = VehicleState.TAKING_OFF
        on_ground = [o for o in on_ground if o.state == VehicleState.TAKING_OFF]
        deadline_s = self.clock() + self.settings.takeoff_timeout_s
        for own in on_ground:

            def reached(own: OwnVehicle = own) -> bool:
                if self.stop_event.is_set():
                    return True  # stopped: hold where it is now, do not finish the climb first
                gp = own.link.latest("global")  # re-entrant: the predicate runs under the link's lock
                return gp is not None and gp.value.alt_amsl_m >= alt - self.settings.altitude_tol_m

            own.link.wait_until(
                reached,
                what=f"takeoff to {self.mission.altitude_m:.1f} m",
                timeout_s=max(0.1, deadline_s - self.clock()),
            )
        if not self.stop_event.is_set():
            self._log("all vehicles at %.1f m above the origin", self.mission.altitude_m)

    # --- 4'. take off in OFFBOARD ------------------------------------------------------------
    def _offboard_takeoff(self) -> None:
        """Stream setpoints, switch to OFFBOARD, arm: the climb is flown by the planner.

        The horizontal velocity comes from the planner from the first period on, so avoidance
        acts during the climb too (an autopilot's own takeoff drifts half a metre and more on
        GNSS, ../shared/px4-sitl/README.md, which is contact for vehicles parked a metre apart);
        the vertical velocity is the altitude hold's, climbing at `max_climb_m_s`. Vehicles
        already airborne (a restarted planner) only go back to OFFBOARD.
        """
        self._phase = "offboard"
        now_s = self.clock()
        flying = [o for o in self._own if o.state != VehicleState.FAILED]
        for own in flying:
            if own.airborne_at_start:
                self._stream_hover(own)
            else:
                # On the ground: zero velocity, no climb, until every vehicle of the swarm is
                # armed; a refusal then finds the others still on the ground (and disarms them).
                own.link.set_stream_setpoint(
                    self._ground_setpoint(own),
                    expires_s=now_s + HOVER_SETPOINT_LIFE_S,
                    hold=partial(self._ground_setpoint, own),
                )
            own.streaming_since_s = now_s
            own.state = VehicleState.WARMING
        warm_until_s = now_s + self._warmup_s(flying) + 3 * self.period_s
        while not self.stop_event.is_set() and self.clock() < warm_until_s:
            self._feed_filters()
            self._sleep(min(self.period_s, max(0.0, warm_until_s - self.clock())))
        if self.stop_event.is_set():
            self.report.outcome = "stopped before arming"
            return
        ready: list[OwnVehicle] = []
        for own in flying:
            if not self._checked(own, own.autopilot.set_offboard(), "OFFBOARD", by_policy=True):
                continue
            own.offboard_on_ground = not own.airborne_at_start
            if not own.airborne_at_start:
                self._phase = "arming"
                own.state = VehicleState.ARMING
                if not self._checked(own, own.autopilot.arm(), "arm", by_policy=True):
                    continue
                own.state = VehicleState.ARMED
            ready.append(own)
        ready = self._autopilot_takeoffs(ready)
        for own in ready:
            if not own.airborne_at_start:
                self._event(
                    "info",
                    f"{own.target.name} armed in OFFBOARD: climbing to "
                    f"{self.mission.altitude_m:.1f} m under the planner",
                )
            self._stream_hover(own)
            own.state = VehicleState.ACTIVE
            own.active_since_s = self.clock()
            own.last_fresh_s = self.clock()
        self._flight_start_s = self.clock()
        self._event("info", "all vehicles in OFFBOARD")

    # --- 4''. the autopilot's own takeoff where velocity setpoints cannot leave the ground --------
    def _autopilot_takeoffs(self, ready: list[OwnVehicle]) -> list[OwnVehicle]:
        """Vehicles whose strategy says `takeoff_after_arming` (ArduCopter: GUIDED does not climb off
        the ground on setpoints, and a setpoint during its takeoff aborts it, back onto the ground) get
        no setpoints, MAV_CMD_NAV_TAKEOFF to the swarm altitude, and are handed to the planner once
        `takeover_alt_m` up; the others stream their hover meanwhile. Returns the vehicles that flew."""
        lifting = [
            o for o in ready if not o.airborne_at_start and o.firmware is not None and o.firmware.takeoff_after_arming
        ]
        if not lifting:
            return ready
        for own in ready:
            if own not in lifting:
                self._stream_hover(own)
        self._phase = "takeoff"
        alt = self.mission.target_alt_amsl_m
        refused: list[OwnVehicle] = []

        def lift(own: OwnVehicle) -> None:
            own.link.set_stream_setpoint(None)
            home_alt_m = self._home_alt_amsl_m(own)
            if not self._checked(
                own, own.autopilot.takeoff(alt_amsl_m=alt, home_alt_amsl_m=home_alt_m), "takeoff", by_policy=True
            ):
                refused.append(own)
                return
            own.state = VehicleState.TAKING_OFF
            handover_amsl_m = min(alt - self.settings.altitude_tol_m, home_alt_m + self.settings.takeover_alt_m)

            def up() -> bool:
                if self.stop_event.is_set():
                    return True
                gp = own.link.latest("global")
                return gp is not None and gp.value.alt_amsl_m >= handover_amsl_m

            own.link.wait_until(
                up,
                what=f"takeoff to {handover_amsl_m - home_alt_m:.1f} m above home",
                timeout_s=self.settings.takeoff_timeout_s,
            )

        self._for_each(lift)
        self._log("autopilot takeoffs done: %s handed to the planner", ", ".join(o.target.name for o in lifting))
        return [o for o in ready if o not in refused]

    def _home_alt_amsl_m(self, own: OwnVehicle) -> float:
        """Its home's altitude AMSL (HOME_POSITION, read at preflight), m."""
        home = own.link.latest("home")
        return self.mission.frame.origin.alt_amsl_m if home is None else float(home.value.alt_amsl_m)

    @staticmethod
    def _warmup_s(owns: list[OwnVehicle]) -> float:
        """The longest setpoint stream any of `owns`' autopilots needs before OFFBOARD, s."""
        return max((o.firmware.offboard_warmup_s for o in owns if o.firmware is not None), default=0.0)

    # --- 5. offboard ---------------------------------------------------------------------
    def _start_offboard(self) -> None:
        self._phase = "offboard"
        now_s = self.clock()
        flying = [o for o in self._own if o.state != VehicleState.FAILED]
        for own in flying:
            self._stream_hover(own)
            own.streaming_since_s = now_s
            own.state = VehicleState.WARMING
        # PX4 needs setpoints at > 2 Hz for about a second before it accepts OFFBOARD.
        self._sleep(self._warmup_s(flying) + 3 * self.period_s)
        for own in flying:
            if self._checked(own, own.autopilot.set_offboard(), "OFFBOARD", by_policy=True):
                own.state = VehicleState.ACTIVE
                own.active_since_s = self.clock()
                own.last_fresh_s = self.clock()
        self._flight_start_s = self.clock()
        self._event("info", "all vehicles in OFFBOARD")


def _item_mismatches(name: str, what: str, wanted: tuple[MissionItem, ...], got: list[MissionItem]) -> list[str]:
    """Every difference between the list sent and the list read back, naming the item and field."""
    out: list[str] = []
    if len(got) != len(wanted):
        out.append(f"{name}: the {what} list reads back {len(got)} items, {len(wanted)} uploaded")
    for seq, (mine, theirs) in enumerate(zip(wanted, got)):
        diffs = mine.differences(theirs)
        if diffs:
            out.append(f"{name}: {what} {describe_item(seq, mine)} reads back {'; '.join(diffs)}")
    return out


def _arming_reasons(texts: list[str]) -> list[str]:
    """The vehicle's own words for a failing pre-arm check (PX4: "Preflight Fail: ...")."""
    keys = ("preflight fail", "arming denied", "prearm", "pre-arm")
    out: list[str] = []
    for text in texts:
        if any(k in text.lower() for k in keys) and text not in out:
            out.append(text)
    return out[-3:]


def _autopilot_name(autopilot: int) -> str:
    try:
        return f"MAV_AUTOPILOT_{codecs.MavAutopilot(autopilot).name}"
    except ValueError:
        return f"MAV_AUTOPILOT {autopilot}"


def _choose_autopilot(forced: Autopilot | None, heartbeat: codecs.Heartbeat) -> Autopilot | None:
    """The strategy of a vehicle: `forced` if given and it fits the heartbeat, else the registry's."""
    if forced is not None:
        return forced if forced.detects(heartbeat) else None
    return autopilot_for(heartbeat)


def _msg_name(msg_id: int) -> str:
    try:
        return MessageId(int(msg_id)).name
    except ValueError:
        return str(msg_id)
