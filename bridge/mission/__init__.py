"""The mission file: schema, loading, semantic checks, and resolution into a `MissionPlan`.

`load_mission(path) -> Mission` reads and validates the YAML (schema only);
`resolve_mission(mission, base_dir=...) -> MissionPlan` runs the semantic checks (area
convexity, coordinates, starts, connections) and turns the mission into planner inputs in
the mission's ENU frame; `load_and_resolve(path)` does both. All raise
`bridge.errors.ConfigError` (several problems at once as `MissionErrors`, a subclass)
naming the field and the reason.
"""

from __future__ import annotations

from bridge.mission.loading import MissionErrors, load_mission, parse_mission
from bridge.mission.connections import PX4_SITL_BASE_PORT
from bridge.mission.plan import MissionPlan, SwarmPlan, VehiclePlan
from bridge.mission.resolve import load_and_resolve, resolve_mission
from bridge.mission.schema import Mission

__all__ = [
    "PX4_SITL_BASE_PORT",
    "Mission",
    "MissionErrors",
    "MissionPlan",
    "SwarmPlan",
    "VehiclePlan",
    "load_and_resolve",
    "load_mission",
    "parse_mission",
    "resolve_mission",
]
