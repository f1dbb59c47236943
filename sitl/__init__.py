"""swarmcover sitl: a stand-in PX4 autopilot with first-order kinematics, speaking MAVLink 2.

It imports nothing from `bridge` or `planner`, so that a frame or scaling bug in the
bridge cannot hide itself by being shared with the simulator.
"""

from sitl.manifest import Faults, Manifest, ManifestError, VehicleConfig, load_manifest, manifest_for_count
from sitl.simulator import Simulator, SimulatorHandle
from sitl.vehicle import TruthSample

__all__ = [
    "Faults",
    "Manifest",
    "ManifestError",
    "Simulator",
    "SimulatorHandle",
    "TruthSample",
    "VehicleConfig",
    "load_manifest",
    "manifest_for_count",
]
