"""The mission file's schema: pydantic 2 models, frozen, unknown keys refused.

Every number is strict (a string such as ``"1.0"`` or a boolean is refused where a number
is expected) and finite (``.nan`` and ``.inf`` are refused). Ranges that are purely local to
one key live here; checks that relate several keys (convexity, starts inside the area,
duplicate ports) live in `bridge.mission.checks`, so that they can report several problems
at once and name the field of each.

Keys are the ones of the first mission version, extended with geography,
connections, simulator knobs, signing and failsafes.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Strict,
    Tag,
    field_validator,
    model_validator,
)

from bridge.mission.safe_io import MAX_AREA_HOLES, MAX_AREA_VERTICES, MAX_RASTER_CELLS

__all__ = [
    "Mission",
    "AreaSpec",
    "ExclusionSpec",
    "OriginSpec",
    "GaussianComponentSpec",
    "GaussianMixtureSpec",
    "RasterSpec",
    "DensityMapSpec",
    "ControlSpec",
    "FaultSpec",
    "VehicleSpec",
    "SwarmSpec",
    "SitlSpec",
    "SigningSpec",
    "FailsafeSpec",
    "FenceSpec",
    "UNION_TAGS",
]

#: A finite float; an int is accepted (YAML writes ``1`` for 1.0), a string or bool is not.
FiniteFloat = Annotated[float, Strict(), Field(allow_inf_nan=False)]
PositiveFloat = Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0)]
NonNegativeFloat = Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0.0)]
Probability = Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0.0, le=1.0)]
StrictInt = Annotated[int, Strict()]
StrictBool = Annotated[bool, Strict()]


# Strict, finite floats in (0, ceiling]: physical quantities with a sane ceiling. The ceilings are
# far beyond any multirotor (they only stop 1e308 and 2**64 from reaching the planner, where
# they overflow or make every step meaningless). Written out, not built by a function, so that
# type checkers see them as types.
Seconds = Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0, le=3600.0)]
Metres = Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0, le=100_000.0)]
Speed = Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0, le=1000.0)]
Gain = Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0, le=1000.0)]
RateHz = Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0, le=1000.0)]
Port = Annotated[int, Strict(), Field(ge=1, le=65535)]
SystemId = Annotated[int, Strict(), Field(ge=1, le=255)]

#: A point in the mission's local ENU frame: [east_m, north_m].
PointEnu = tuple[FiniteFloat, FiniteFloat]
#: A geodetic point: [lat_deg, lon_deg] (range-checked in checks.py, to name the swap case).
PointLatLon = tuple[FiniteFloat, FiniteFloat]
#: A polygon's vertices, at most MAX_AREA_VERTICES of them (the planner's bound, issue 24).
RingEnu = Annotated[tuple[PointEnu, ...], Field(max_length=MAX_AREA_VERTICES)]
RingLatLon = Annotated[tuple[PointLatLon, ...], Field(max_length=MAX_AREA_VERTICES)]

#: Swarm names appear on the command line (`fly --swarm NAME`), in CSV columns and file names.
SWARM_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,31}$"

#: Tags of the discriminated unions below; they are not keys of the file, so the error
#: formatter drops them from field paths.
UNION_TAGS = frozenset({"<named>", "<map>"})


class _Spec(BaseModel):
    """Base of every section: frozen, unknown keys are errors."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class ExclusionSpec(_Spec):
    """A no-fly zone inside the area: a polygon (exactly one of `enu_m` or
    `latlon_deg`) or a circle (exactly one of `center_enu_m` or `center_latlon_deg`, with
    `radius_m`)."""

    enu_m: RingEnu | None = None
    """Polygon vertices in the mission ENU frame, metres, ``[[east, north], ...]``."""
    latlon_deg: RingLatLon | None = None
    """Polygon vertices as ``[[lat, lon], ...]`` in degrees (WGS84)."""
    center_enu_m: PointEnu | None = None
    """Circle centre in the mission ENU frame, metres."""
    center_latlon_deg: PointLatLon | None = None
    """Circle centre as ``[lat, lon]`` in degrees (WGS84)."""
    radius_m: Metres | None = None
    """Circle radius, metres (a circle only)."""

    @model_validator(mode="after")
    def _one_shape(self) -> ExclusionSpec:
        given = [
            k for k in ("enu_m", "latlon_deg", "center_enu_m", "center_latlon_deg") if getattr(self, k) is not None
        ]
        if len(given) != 1:
            raise ValueError(
                "give exactly one of enu_m or latlon_deg (a polygon) or center_enu_m or "
                "center_latlon_deg with radius_m (a circle)" + (f" (got {', '.join(given)})" if given else "")
            )
        is_circle = given[0].startswith("center_")
        if is_circle and self.radius_m is None:
            raise ValueError(f"a circle zone ({given[0]}) needs radius_m")
        if not is_circle and self.radius_m is not None:
            raise ValueError("radius_m belongs to a circle zone (center_enu_m or center_latlon_deg), not a polygon")
        return self

    @property
    def kind(self) -> Literal["polygon", "circle"]:
        """`circle` or `polygon`."""
        return "circle" if self.radius_m is not None else "polygon"


class AreaSpec(_Spec):
    """The coverage area: exactly one of `enu_m`, `latlon_deg` or `file`, minus `exclusions`."""

    enu_m: RingEnu | None = None
    """Vertices in the mission ENU frame, metres, ``[[east, north], ...]``."""
    latlon_deg: RingLatLon | None = None
    """Vertices as ``[[lat, lon], ...]`` in degrees (WGS84); note the order: latitude first."""
    file: Annotated[str, Field(min_length=1)] | None = None
    """A GeoJSON (``.geojson``/``.json``, lon-lat order), KML (``.kml``) or QGroundControl ``.plan`` file,
    relative to the mission file."""
    polygon: Literal["geofence", "survey"] | None = None
    """Which polygon of a ``.plan`` file: its geofence or its survey item (default: geofence
    if the plan has one, else the survey)."""
    index: Annotated[int, Strict(), Field(ge=0)] | None = None
    """Which inclusion geofence region (polygons, then circles) / survey item of a ``.plan``
    file (needed when it has several), or which Polygon feature of a GeoJSON FeatureCollection
    (counting Polygon features only; default the first), from 0."""
    part: Annotated[int, Strict(), Field(ge=0)] | None = None
    """Which part of a GeoJSON MultiPolygon or of a KML MultiGeometry holding several polygons
    (needed when there are several), from 0."""
    exclusions: Annotated[tuple[ExclusionSpec, ...], Field(max_length=MAX_AREA_HOLES)] = ()
    """No-fly zones inside the area, beside any of the file's own (at most MAX_AREA_HOLES)."""

    @model_validator(mode="after")
    def _exactly_one_source(self) -> AreaSpec:
        given = [k for k in ("enu_m", "latlon_deg", "file") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                "give exactly one of enu_m, latlon_deg or file" + (f" (got {', '.join(given)})" if given else "")
            )
        if self.polygon is not None and self.file is None:
            raise ValueError("polygon selects a polygon of a .plan file; it needs file")
        if self.part is not None and self.file is None:
            raise ValueError("part selects a part of a file's MultiPolygon; it needs file")
        return self


class OriginSpec(_Spec):
    """The geodetic origin of the mission's ENU frame (WGS84)."""

    lat_deg: Annotated[float, Strict(), Field(allow_inf_nan=False, ge=-90.0, le=90.0)]
    lon_deg: Annotated[float, Strict(), Field(allow_inf_nan=False, ge=-180.0, le=180.0)]
    alt_amsl_m: Annotated[float, Strict(), Field(allow_inf_nan=False, ge=-500.0, le=10000.0)] = 0.0
    """Altitude of the origin above mean sea level, metres; swarm altitudes are above it."""


class GaussianComponentSpec(_Spec):
    """One component of a Gaussian mixture density."""

    weight: PositiveFloat
    mean_enu_m: PointEnu
    cov_enu_m2: tuple[PointEnu, PointEnu]
    """2x2 covariance, m^2, symmetric positive definite."""

    @field_validator("cov_enu_m2")
    @classmethod
    def _spd(cls, cov: tuple[PointEnu, PointEnu]) -> tuple[PointEnu, PointEnu]:
        (a, b), (c, d) = cov
        if abs(b - c) > 1e-9 * max(1.0, abs(b), abs(c)):
            raise ValueError("covariance must be symmetric")
        if not (a > 0.0 and a * d - b * c > 0.0):
            raise ValueError("covariance must be positive definite")
        return cov


class GaussianMixtureSpec(_Spec):
    """A Gaussian mixture density phi(q) (weights are normalised over the area)."""

    components: Annotated[tuple[GaussianComponentSpec, ...], Field(min_length=1)]


class RasterSpec(_Spec):
    """A raster density: `values[row][col]` covers the cell whose lower-left corner is
    ``origin_enu_m + (col, row) * cell_size_m`` (row 0 is the southernmost)."""

    origin_enu_m: PointEnu
    cell_size_m: PositiveFloat
    values: Annotated[
        tuple[Annotated[tuple[NonNegativeFloat, ...], Field(min_length=1)], ...],
        Field(min_length=1),
    ]

    @field_validator("values", mode="before")
    @classmethod
    def _bounded(cls, values: Any) -> Any:
        """At most MAX_RASTER_CELLS cells, counted from the rows' lengths before any value is
        validated (a row aliased many times in YAML is counted as often as it appears)."""
        if isinstance(values, list | tuple) and all(isinstance(row, list | tuple) for row in values):
            cells = sum(len(row) for row in values)
            if cells > MAX_RASTER_CELLS:
                raise ValueError(f"{cells} cells in {len(values)} rows (at most {MAX_RASTER_CELLS})")
        return values

    @field_validator("values")
    @classmethod
    def _rectangular(cls, values: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
        widths = {len(row) for row in values}
        if len(widths) != 1:
            raise ValueError("every row must have the same number of values")
        if not any(v > 0.0 for row in values for v in row):
            raise ValueError("at least one value must be positive")
        return values


class DensityMapSpec(_Spec):
    """A non-uniform density: exactly one of `gaussian_mixture` or `raster`."""

    gaussian_mixture: GaussianMixtureSpec | None = None
    raster: RasterSpec | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> DensityMapSpec:
        if (self.gaussian_mixture is None) == (self.raster is None):
            raise ValueError("give exactly one of gaussian_mixture or raster (or write: uniform)")
        return self


def _density_tag(value: Any) -> str:
    return "<named>" if isinstance(value, str) else "<map>"


DensityField = Annotated[
    Annotated[Literal["uniform"], Tag("<named>")] | Annotated[DensityMapSpec, Tag("<map>")],
    Discriminator(_density_tag),
]


class ControlSpec(_Spec):
    """Planner and control-loop parameters shared by every swarm."""

    dt_s: Seconds = 0.1
    """Planner step, seconds (the simulator's time step; one iteration of the paper)."""
    tau_s: Seconds = 0.1
    """ORCA time horizon, seconds (the paper uses one iteration)."""
    avoidance: StrictBool = True
    """ORCA avoidance on (Algorithm 1) or off (plain Lloyd, as the paper's Example 1)."""
    planner: Literal["safe", "paper"] = "safe"
    """`paper`: Algorithm 1 as stated; `safe`: with the post-LP safety pass."""
    reference: Literal["preferred", "current"] = "preferred"
    """Half-planes from estimated preferred velocities (Algorithm 1) or current ones (ORCA)."""
    foreign_responsibility: Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0, le=1.0)] = 0.5
    """Share of avoidance taken toward another swarm's vehicle (1/2: assumption 2)."""
    estimated_gain: Gain | None = None
    """Gain used to estimate other vehicles' preferred velocities; null: each swarm's own."""
    boundary: StrictBool = True
    """Keep vehicle centres inside the area with static boundary half-planes."""
    rate_hz: RateHz = 10.0
    """Setpoint rate when flying, Hz (PX4 needs more than 2 Hz in OFFBOARD)."""
    min_clearance_m: Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0.0, le=1000.0)] | None = None
    """Clearance floor the safety pass keeps between discs (radius plus safety margin), m;
    null: 5 % of the smallest radius in the mission; 0: discs may touch (`planner: safe` only)."""
    takeoff: Literal["offboard", "autopilot"] = "offboard"
    """How `fly` takes off: "offboard" arms in OFFBOARD and climbs under the planner (avoidance
    from the ground up); "autopilot" uses the autopilot's own takeoff (MAV_CMD_NAV_TAKEOFF) to the
    swarm's altitude, then switches to OFFBOARD."""
    measured_margin: StrictBool = True
    """In flight, a swarm without `auto_margin` grows its avoidance radius by what is measured:
    3 sigma of its vehicles' Kalman-filter position uncertainty (the telemetry's or traffic
    reports' noise, measured, and their age) plus its max speed times the link latency
    (TIMESYNC round trips). False: only `safety_margin_m` and the speed margin. A swarm's
    `auto_margin` pins the values instead."""
    tracking_margin_time_s: Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0.0, le=10.0)] = 0.7
    """In flight, each swarm's avoidance radius grows by its fastest vehicle's observed speed times
    this velocity response time, seconds (0: off): the distance a vehicle still covers while its
    autopilot follows a command to stop (PX4 SIH: a ~0.7 s time constant)."""
    max_steps: Annotated[int, Strict(), Field(ge=1, le=10_000_000)] = 3000
    """Step limit of `simulate` and of each Monte Carlo run."""


class FaultSpec(_Spec):
    """Fault knobs of the built-in simulator, for one vehicle (or a default for all)."""

    loss_in: Probability | None = None
    """Probability that a message to the vehicle is dropped."""
    loss_out: Probability | None = None
    """Probability that a message from the vehicle is dropped."""
    latency_s: Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0.0, le=10.0)] | None = None
    pos_noise_m: Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0.0, le=100.0)] | None = None
    vel_estimate_error_m_s: Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0.0, le=10.0)] | None = None
    """Standard deviation (m/s, per horizontal axis) of the vehicle's velocity-estimate error, which
    its velocity loop flies on (PX4 SIH's EKF2 wanders by about that much from the truth)."""
    vel_estimate_tau_s: Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0, le=600.0)] | None = None
    """Correlation time (s) of that error (default 2 s)."""
    link_cut_at_s: NonNegativeFloat | None = None
    """Simulation time at which the vehicle's link goes dead both ways."""
    link_cut_for_s: Seconds | None = None
    """How long the cut lasts, seconds (default: for good)."""
    silent_at_s: NonNegativeFloat | None = None
    """Simulation time at which the vehicle stops sending (it still listens)."""
    refuse_arm: StrictBool | None = None
    """Pre-arm checks fail, so arming is denied."""
    reboot_at_s: NonNegativeFloat | None = None
    """Simulation time of an autopilot reboot."""
    refuse_modes_after_s: NonNegativeFloat | None = None
    """Simulation time from which every mode command (DO_SET_MODE, SET_MODE) is DENIED."""


class VehicleSpec(_Spec):
    """One vehicle: where the simulator spawns it and how to reach it over MAVLink."""

    start_enu_m: PointEnu | None = None
    start_latlon_deg: PointLatLon | None = None
    url: Annotated[str, Field(min_length=1)] | None = None
    """pymavlink connection string; default ``udpin:127.0.0.1:(14540+i)`` for global index i."""
    system_id: SystemId | None = None
    """MAVLink system id; default i+1 (PX4 multi-vehicle SITL)."""
    icao_address: Annotated[int, Strict(), Field(ge=1, le=0xFFFFFFFF)] | None = None
    """The ICAO address its ADS-B transponder (or Remote ID) reports carry, how the other swarms
    recognise it; default ``0xC0FFEE00 + system_id`` (the built-in simulator's and the px4
    backend's convention; 32-bit, so it can never name a real aircraft)."""
    faults: FaultSpec | None = None

    @model_validator(mode="after")
    def _exactly_one_start(self) -> VehicleSpec:
        if (self.start_enu_m is None) == (self.start_latlon_deg is None):
            raise ValueError("give exactly one of start_enu_m or start_latlon_deg")
        return self


class AutoMarginSpec(_Spec):
    """Automatic avoidance margin from position noise and telemetry age.

    When flying, each vehicle's avoidance radius grows by
    ``k_sigma * pos_noise_m + max_speed_m_s * (latency_s + telemetry age)``, capped at `max_m`,
    on top of `safety_margin_m`; the same model is applied to this swarm's vehicles as seen by
    the other swarms (from their traffic reports' age).
    """

    k_sigma: NonNegativeFloat = 3.0
    """Standard deviations of position noise covered."""
    pos_noise_m: NonNegativeFloat = 0.0
    """Standard deviation of a reported horizontal position per axis, metres."""
    latency_s: Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0.0, le=10.0)] = 0.0
    """Link latency not visible in the receive time (telemetry age starts at reception), s."""
    max_m: PositiveFloat | None = None
    """Cap on the automatic part, metres (default: no cap)."""


class SwarmSpec(_Spec):
    """One swarm: identical vehicles running the same planner."""

    name: Annotated[str, Field(pattern=SWARM_NAME_PATTERN)]
    radius_m: Metres
    max_speed_m_s: Speed
    gain: Gain = 1.0
    """Lloyd gain c of u = c (CM - x), 1/s."""
    altitude_m: Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0, le=5000.0)] = 10.0
    """Flight altitude above the origin, metres."""
    safety_margin_m: NonNegativeFloat = 0.0
    """Added to the radius in avoidance (not in the clearance metrics)."""
    auto_margin: AutoMarginSpec | None = None
    """Automatic margin from noise and telemetry age, added when flying (not in `simulate`)."""
    vehicles: Annotated[tuple[VehicleSpec, ...], Field(min_length=1)]
    start_region_enu_m: tuple[PointEnu, ...] | None = None
    """Polygon where `montecarlo` draws this swarm's starts, ENU metres."""
    observe: tuple[Annotated[str, Field(min_length=1)], ...] = ()
    """Read-only MAVLink feeds this swarm's planner may watch for traffic."""


class SitlSpec(_Spec):
    """Knobs of the built-in simulator (passed through as plain data to `sitl`)."""

    gcs_port: Port | None = None
    adsb_range_m: NonNegativeFloat | None = None
    """Traffic (ADSB_VEHICLE) reports cover other vehicles within this distance; 0: off."""
    adsb_rate_hz: RateHz | None = None
    adsb_pos_noise_m: NonNegativeFloat | None = None
    adsb_loss: Probability | None = None
    physics_rate_hz: Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0, le=10000.0)] | None = None
    telemetry_rate_hz: Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0, le=1000.0)] | None = None
    seed: Annotated[int, Strict(), Field(ge=0)] | None = None
    """Seed of the simulator's noise and loss draws."""
    faults: FaultSpec | None = None
    """Default fault knobs for every vehicle; a vehicle's own `faults` override them."""


class SigningSpec(_Spec):
    """MAVLink 2 message signing."""

    key_file: Annotated[str, Field(min_length=1)]
    require: StrictBool = True


class FailsafeSpec(_Spec):
    """What a swarm process does when a vehicle is lost or refuses a command."""

    on_vehicle_lost: Literal["hold", "continue"] = "hold"
    on_command_refused: Literal["hold_all", "continue"] = "hold_all"
    offboard_loss_action: Literal["hold", "land", "return"] = "hold"
    """What the autopilot itself does when the setpoints stop (PX4: COM_OBL_RC_ACT), set and
    read back on every vehicle before arming. "return" climbs to the autopilot's return altitude
    and flies home across the area, through whatever is in the way."""
    offboard_loss_timeout_s: Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0.1, le=60.0)] = 1.0
    """Seconds without setpoints before that action (PX4: COM_OF_LOSS_T)."""


class FenceSpec(_Spec):
    """The autopilot's own fence, uploaded to every vehicle and read back before arming: the area
    as an inclusion polygon, every no-fly zone as an exclusion, an altitude ceiling, the rally
    point (each vehicle's home), and the action on a breach (docs/FENCE.md)."""

    enabled: StrictBool = True
    """False: no autopilot fence protects the flight (the log and the report say so)."""
    action: Literal["hold", "land"] = "hold"
    """What the autopilot does on a breach (PX4 GF_ACTION Hold / Land; ArduCopter FENCE_ACTION
    Brake-or-Land / Land)."""
    ceiling_m: Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0.0, le=5000.0)] | None = None
    """The altitude ceiling, metres above the origin (as `swarms[*].altitude_m`); default the highest
    swarm altitude plus 10 m. Refused at or below a swarm's altitude."""


class Mission(_Spec):
    """A whole mission file."""

    name: Annotated[str, Field(min_length=1, max_length=200)]
    area: AreaSpec
    origin: OriginSpec | None = None
    density: DensityField = "uniform"
    control: ControlSpec = ControlSpec()
    swarms: Annotated[tuple[SwarmSpec, ...], Field(min_length=1)]
    sitl: SitlSpec | None = None
    signing: SigningSpec | None = None
    failsafe: FailsafeSpec = FailsafeSpec()
    fence: FenceSpec = FenceSpec()
