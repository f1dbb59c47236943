"""Tracks of foreign vehicles: where another swarm's vehicles are, as far as we have observed.

A swarm process never talks to another swarm's planner; it learns the other vehicles only
from traffic reports (ADSB_VEHICLE relayed by its own vehicles, or read-only `observe:`
feeds). Each report updates one track keyed by the reporter's stable identity (the ICAO
address) and its constant-velocity Kalman filter (`bridge.flight.estimation`: noise measured, jumps
gated). Between reports a fresh track is predicted by its filter; a track
older than `stale_after_s` is treated conservatively: its velocity is unknown (taken as 0)
and its radius grows by how far it could have flown since, ``max_speed_m_s * age_s``, so the
planner keeps clear of everywhere it could be. Tracks unheard for `drop_after_s` are dropped.

Positions are already in the mission ENU frame (the caller converts through `bridge.mission.geo`);
the clock is the caller's (monotonic seconds), so tests drive time directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from bridge.flight.estimation import CvFilter, FilterParams


@dataclass(frozen=True)
class TrackingParams:
    """How tracks age."""

    stale_after_s: float = 1.5
    """A track older than this is stale (velocity unknown, radius inflated)."""
    drop_after_s: float = 15.0
    """A track older than this is forgotten: by then it could be `max_speed_m_s * drop_after_s`
    away (45 m at 3 m/s), and a radius grown past that claims a good part of a field for an
    aircraft nobody hears any more (a one-off report's radius grew to 178 m over 59 s)."""
    max_speed_m_s: float = 5.0
    """The fastest a foreign vehicle is assumed to fly, for the stale inflation."""
    max_inflation_m: float = 200.0
    """Cap on the stale inflation, so one lost track cannot claim the whole area."""
    confirm_reports: int = 2
    """A track is confirmed by this many accepted reports; an unconfirmed one (a single report:
    a real ADS-B transmitter repeats itself at 2 Hz, a one-off forgery does not) is forgotten as
    soon as it is stale instead of coasting with a growing radius. The copies of one broadcast
    that several own vehicles relay are one report (`bridge.flight.trust.RelayDedup` drops the
    rest before they reach the table); before it, a one-off heard by two vehicles confirmed itself."""

    def __post_init__(self) -> None:
        if not (0.0 < self.stale_after_s < self.drop_after_s):
            raise ValueError("need 0 < stale_after_s < drop_after_s")
        if self.max_speed_m_s <= 0.0 or self.max_inflation_m < 0.0:
            raise ValueError("max_speed_m_s must be positive and max_inflation_m non-negative")


@dataclass(frozen=True)
class TrackReport:
    """One observation of a foreign vehicle, in the mission ENU frame."""

    key: int
    """Stable identity (ICAO address)."""
    pos_enu_m: tuple[float, float]
    vel_enu_m_s: tuple[float, float]
    alt_m: float
    """Altitude above the mission origin (informative; the planner is 2-D)."""
    t_s: float
    """Monotonic time of the observation, seconds (already corrected by the report's own age)."""
    source: str = ""
    """Who relayed it (a vehicle name or an observe URL)."""


@dataclass(frozen=True)
class TrackView:
    """A track as the planner should see it at one instant."""

    key: int
    pos_enu_m: tuple[float, float]
    """Predicted position: dead-reckoned when fresh, last known when stale."""
    vel_enu_m_s: tuple[float, float]
    """Last velocity when fresh, (0, 0) when stale."""
    age_s: float
    stale: bool
    inflation_m: float
    """Extra radius to add: 0 when fresh, ``max_speed_m_s * age_s`` (capped) when stale."""
    alt_m: float | None = None
    """Last reported altitude above the mission origin, metres (None when unknown)."""
    pos_sigma_m: float = 0.0
    """1-sigma position uncertainty per axis of the filter predicted to now, metres."""


@dataclass
class TrackTable:
    """The foreign tracks of one swarm process (mutable: it is updated by every report)."""

    params: TrackingParams = field(default_factory=TrackingParams)
    filter_params: FilterParams = field(default_factory=FilterParams)
    _latest: dict[int, TrackReport] = field(default_factory=dict)
    _filters: dict[int, CvFilter] = field(default_factory=dict)
    _accepted: dict[int, int] = field(default_factory=dict)
    _reports: int = 0
    _dropped: int = 0
    _gated: int = 0

    def update(self, report: TrackReport) -> None:
        """Take a report unless it is older than the one already held for that key or the
        track's filter gates it out (a jump its noise cannot explain)."""
        held = self._latest.get(report.key)
        self._reports += 1
        if held is not None and report.t_s <= held.t_s:
            return  # reordered or duplicated by the relays; keep the newer one
        kf = self._filters.get(report.key)
        if kf is None:  # (not setdefault: that built a filter, arrays and all, for every report)
            kf = self._filters[report.key] = CvFilter(self.filter_params)
        if not kf.update(report.t_s, report.pos_enu_m, report.vel_enu_m_s):
            self._gated += 1
            return
        self._latest[report.key] = report
        self._accepted[report.key] = self._accepted.get(report.key, 0) + 1

    def views(self, now_s: float) -> list[TrackView]:
        """Every live track as seen at `now_s`, sorted by key; drops tracks past `drop_after_s`."""
        out: list[TrackView] = []
        for key in sorted(self._latest):
            report = self._latest[key]
            age_s = max(0.0, now_s - report.t_s)
            unconfirmed = self._accepted.get(key, 0) < self.params.confirm_reports
            if age_s > self.params.drop_after_s or (unconfirmed and age_s > self.params.stale_after_s):
                self.forget(key)
                continue
            out.append(self._view(report, age_s, now_s))
        return out

    def _view(self, report: TrackReport, age_s: float, now_s: float) -> TrackView:
        est = self._filters[report.key].estimate(max(now_s, report.t_s))
        if age_s <= self.params.stale_after_s:
            return TrackView(
                key=report.key,
                pos_enu_m=(float(est.pos_m[0]), float(est.pos_m[1])),
                vel_enu_m_s=(float(est.vel_m_s[0]), float(est.vel_m_s[1])),
                age_s=age_s,
                stale=False,
                inflation_m=0.0,
                alt_m=report.alt_m,
                pos_sigma_m=est.pos_sigma_m,
            )
        pos = self._filters[report.key].estimate(report.t_s).pos_m  # the last filtered position
        inflation = min(self.params.max_speed_m_s * age_s, self.params.max_inflation_m)
        return TrackView(
            key=report.key,
            pos_enu_m=(float(pos[0]), float(pos[1])),
            vel_enu_m_s=(0.0, 0.0),
            age_s=age_s,
            stale=True,
            inflation_m=float(inflation),
            alt_m=report.alt_m,
            pos_sigma_m=self._filters[report.key].estimate(report.t_s).pos_sigma_m,
        )

    def latest(self, key: int) -> TrackReport | None:
        """The newest report taken for `key`, if it is held."""
        return self._latest.get(key)

    def forget(self, key: int) -> None:
        """Drop track `key` now (the caller's bound on the table: `bridge.flight.trust.MAX_TRACKS`)."""
        if self._latest.pop(key, None) is not None:
            self._dropped += 1
        self._filters.pop(key, None)
        self._accepted.pop(key, None)

    @property
    def keys(self) -> list[int]:
        """Keys of the tracks held (live or not yet dropped)."""
        return sorted(self._latest)

    @property
    def reports_seen(self) -> int:
        """Reports taken in, including reordered ones ignored."""
        return self._reports

    @property
    def reports_gated(self) -> int:
        """Reports refused by a track's innovation gate (jumps its noise cannot explain)."""
        return self._gated

    def max_pos_sigma_m(self, now_s: float, keys: list[int]) -> float:
        """The largest filter position uncertainty (1 sigma) among tracks `keys` at `now_s`."""
        return max(
            (
                self._filters[k].position_sigma_m(max(now_s, self._filters[k].t_s or now_s))
                for k in keys
                if k in self._filters and self._filters[k].started
            ),
            default=0.0,
        )

    @property
    def tracks_dropped(self) -> int:
        """Tracks forgotten after `drop_after_s`."""
        return self._dropped


@dataclass(frozen=True)
class MarginModel:
    """Avoidance margin of one swarm's vehicles from their position uncertainty.

    Pinned (``measured`` False, the mission's `auto_margin`):
    ``margin_m(age_s) = base_m + min(max_auto_m, k_sigma * pos_noise_m + speed_m_s * (latency_s + age_s))``:
    the fixed `safety_margin_m`, plus the reported position's noise (k standard deviations) and
    how far the vehicle may have flown since the position was measured (the link latency the
    receive time does not show, plus the telemetry's age at planning time).

    Measured (``measured`` True, the default in flight): the noise and the age are the
    vehicles' Kalman filters' (`bridge.flight.estimation`), whose position uncertainty predicted to the
    planning instant grows with the age of the last good sample, and the latency is the link's,
    from TIMESYNC round trips:
    ``margin_m(age_s, sigma_m, latency_s) = base_m + min(max_auto_m, k_sigma * sigma_m + speed_m_s * latency_s)``.
    """

    base_m: float = 0.0
    """The swarm's fixed `safety_margin_m`, metres."""
    k_sigma: float = 0.0
    pos_noise_m: float = 0.0
    """Standard deviation of a reported horizontal position per axis, metres (pinned model)."""
    latency_s: float = 0.0
    speed_m_s: float = 0.0
    """The fastest the vehicle flies (its swarm's max speed), m/s."""
    max_auto_m: float = float("inf")
    """Cap on the automatic part, metres."""
    measured: bool = False
    """Noise, age and latency measured in flight (see the class docstring) instead of pinned."""

    def __post_init__(self) -> None:
        values = (self.base_m, self.k_sigma, self.pos_noise_m, self.latency_s, self.speed_m_s, self.max_auto_m)
        if any(not (v >= 0.0) for v in values):
            raise ValueError(f"margin model values must be non-negative, got {values}")

    def noise_m(self, sigma_m: float = 0.0) -> float:
        """The age-independent part: fixed margin plus k sigma (capped); `sigma_m` is the
        filter's uncertainty, used by the measured model."""
        sigma = sigma_m if self.measured else self.pos_noise_m
        return self.base_m + min(self.max_auto_m, self.k_sigma * sigma)

    def margin_m(self, age_s: float, *, sigma_m: float = 0.0, latency_s: float | None = None) -> float:
        """The margin for a position measured `age_s` seconds ago (negative ages count as 0).

        The measured model takes the filter's uncertainty `sigma_m` predicted to now (the age is
        in it) and the measured one-way `latency_s` (the pinned `latency_s` while unmeasured).
        """
        if self.measured:
            lat = self.latency_s if latency_s is None else latency_s
            auto = self.k_sigma * sigma_m + self.speed_m_s * lat
        else:
            auto = self.k_sigma * self.pos_noise_m + self.speed_m_s * (self.latency_s + max(0.0, float(age_s)))
        return self.base_m + min(self.max_auto_m, auto)
