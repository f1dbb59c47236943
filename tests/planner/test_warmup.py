"""Warm-up of the compiled planner: after `warm_up` no flight step compiles.

The strict check runs in a fresh interpreter (other tests in this process may have compiled the
kernels already): after `warm_up` every numba kernel a flight step calls from Python has its
machine code (their callees are compiled into them), and steps in every flight setting (both references, boundary on and off, either share, a stand-in
obstacle) add no new compiled signature, i.e. never compile mid-flight.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner.algorithm import AvoidanceParams, SwarmParams, plan_step
from planner.area import ConvexArea
from planner.density import UniformDensity
from planner.errors import PlannerInputError
from planner.warmup import timing_scene, warm_up

ROOT = Path(__file__).resolve().parents[2]
PENTAGON = ConvexArea.from_vertices([(10, 0), (60, 0), (80, 50), (50, 80), (0, 40)])

_PROBE = r"""
import json
import numpy as np
from dataclasses import replace
from numba.core.registry import CPUDispatcher
import planner.fast_cells, planner.fast_kernel, planner.fast_orca, planner.fast_safety, planner.neighbours
from planner.algorithm import AvoidanceParams, SwarmParams, plan_step
from planner.area import ConvexArea
from planner.density import UniformDensity
from planner.warmup import timing_scene, warm_up

def kernels():
    out = {}
    for module in (planner.fast_kernel, planner.fast_cells, planner.fast_safety, planner.fast_orca, planner.neighbours):
        for name, obj in vars(module).items():
            if isinstance(obj, CPUDispatcher):
                out[f"{module.__name__}.{name}"] = len(obj.signatures)
    return out

area = ConvexArea.from_vertices([(10, 0), (60, 0), (80, 50), (50, 80), (0, 40)])
swarms = (SwarmParams("S1", 2.0, 3.0, 1.0, safety_margin_m=0.5), SwarmParams("S2", 2.0, 3.0, 1.0))
params = AvoidanceParams(tau_s=1.0, dt_s=0.1)
before = kernels()
warm_up(area, density=UniformDensity(), swarms=swarms, params=params)
after_warm_up = kernels()
scene = timing_scene(area, [4, 4])
obstacle = SwarmParams("track", 2.0, 1e-4, 1.0, safety_margin_m=1.3)
for variant in (params, replace(params, reference="current"), replace(params, boundary=False),
                replace(params, foreign_responsibility=1.0), replace(params, estimated_gain=0.5)):
    plan_step([*scene, np.array([[40.0, 40.0]])], [np.ones((4, 2)), np.zeros((4, 2)), np.zeros((1, 2))],
              (*swarms, obstacle), area, density=UniformDensity(), params=variant, plan_for=[0])
print(json.dumps({"before": before, "warm": after_warm_up, "flight": kernels()}))
"""


def test_warm_up_compiles_every_kernel_and_flight_steps_compile_nothing_more() -> None:
    done = subprocess.run([sys.executable, "-c", _PROBE], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    counts = json.loads(done.stdout.strip().splitlines()[-1])
    assert counts["before"] and all(n == 0 for n in counts["before"].values())
    # Kernels called from Python get a signature; their callees are compiled into them. A flight's
    # cooperative step is the compiled step (`planner.step_dispatch`): one kernel.
    entry = sorted(name for name, n in counts["flight"].items() if n > 0)
    assert "planner.fast_kernel._step_kernel" in entry, entry
    not_warm = [name for name in entry if counts["warm"][name] == 0]
    assert not not_warm, f"kernels a flight step calls that warm_up never ran: {not_warm}"
    assert counts["flight"] == counts["warm"], "a flight step compiled a new signature after warm_up"


_ZONED_PROBE = r"""
import json
import numpy as np
from numba.core.registry import CPUDispatcher
import planner.fast_cells, planner.fast_freecells, planner.fast_kernel, planner.fast_obstacles
import planner.fast_orca, planner.fast_region, planner.fast_safety, planner.neighbours
from planner.algorithm import AvoidanceParams, SwarmParams, plan_step
from planner.density import UniformDensity
from planner.freespace import FreeSpace
from planner.warmup import timing_scene, warm_up

MODULES = (planner.fast_cells, planner.fast_freecells, planner.fast_kernel, planner.fast_obstacles,
           planner.fast_orca, planner.fast_region, planner.fast_safety, planner.neighbours)

def kernels():
    return {f"{m.__name__}.{name}": len(obj.signatures) for m in MODULES for name, obj in vars(m).items()
            if isinstance(obj, CPUDispatcher)}

# configs/plan_l_field_zones.yaml's L: a non-convex area, a square zone and a circle.
free = FreeSpace.from_vertices([(0, 0), (80, 0), (80, 30), (30, 30), (30, 80), (0, 80)],
                               holes=[[(50.0, 9.0), (66.0, 9.0), (66.0, 21.0), (50.0, 21.0)]],
                               circles=[((15.0, 55.0), 6.0)])
area = free.hull_area
swarms = (SwarmParams("S1", 2.0, 3.0, 1.0, safety_margin_m=0.5), SwarmParams("S2", 2.0, 3.0, 1.0))
params = AvoidanceParams(tau_s=1.0, dt_s=0.1)
warm_up(area, density=UniformDensity(), swarms=swarms, params=params, free_space=free)
after_warm_up = kernels()
scene = timing_scene(area, [4, 4])
obstacle = SwarmParams("track", 2.0, 1e-4, 1.0, safety_margin_m=1.3)
for positions in (scene, [*scene, np.array([[20.0, 20.0]])]):
    k = len(positions)
    plan_step(positions, [np.zeros_like(p) for p in positions], (*swarms, obstacle)[:k], area,
              density=UniformDensity(), params=params, plan_for=[0], free_space=free)
print(json.dumps({"warm": after_warm_up, "flight": kernels()}))
"""


def test_warm_up_with_a_free_space_leaves_a_zoned_flight_step_nothing_to_compile() -> None:
    done = subprocess.run([sys.executable, "-c", _ZONED_PROBE], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    counts = json.loads(done.stdout.strip().splitlines()[-1])
    new = sorted(name for name, n in counts["flight"].items() if n != counts["warm"][name])
    assert not new, f"kernels a zoned flight step compiled after warm_up: {new}"


def test_every_kernel_keeps_its_machine_code_on_disk() -> None:
    from numba.core.registry import CPUDispatcher

    import planner.fast_cells
    import planner.fast_kernel
    import planner.fast_orca
    import planner.fast_safety
    import planner.neighbours

    kernels = [
        (m.__name__, name, obj)
        for m in (planner.fast_kernel, planner.fast_cells, planner.fast_safety, planner.fast_orca, planner.neighbours)
        for name, obj in vars(m).items()
        if isinstance(obj, CPUDispatcher)
    ]
    assert kernels
    # numba's on-disk cache (`cache=True`): a FunctionCache; without it, a NullCache.
    assert [f"{m}.{n}" for m, n, k in kernels if type(k._cache).__name__ == "NullCache"] == []


def test_warm_up_runs_on_one_swarm_and_paper_mode() -> None:
    one = (SwarmParams("solo", 0.2, 1.0, 1.0),)
    assert warm_up(PENTAGON, density=UniformDensity(), swarms=one, params=AvoidanceParams(mode="paper")) > 0
    assert warm_up(PENTAGON, density=UniformDensity(), swarms=one, params=AvoidanceParams(enabled=False)) > 0
    with pytest.raises(PlannerInputError):
        warm_up(PENTAGON, density=UniformDensity(), swarms=(), params=AvoidanceParams())


def test_timing_scene_has_the_mission_size_inside_the_area_and_is_repeatable() -> None:
    scene = timing_scene(PENTAGON, [4, 10, 1])
    assert [p.shape for p in scene] == [(4, 2), (10, 2), (1, 2)]
    assert np.all(PENTAGON.contains(np.concatenate(scene), tol_m=0.0))
    again = timing_scene(PENTAGON, [4, 10, 1])
    assert all(np.array_equal(a, b) for a, b in zip(scene, again))
    swarms = tuple(SwarmParams(f"S{k}", 2.0, 3.0, 1.0) for k in range(3))
    step = plan_step(
        scene,
        [np.zeros_like(p) for p in scene],
        swarms,
        PENTAGON,
        density=UniformDensity(),
        params=AvoidanceParams(tau_s=1.0),
        plan_for=[1],
    )
    assert step.velocities_enu_m_s[1].shape == (10, 2)
    with pytest.raises(PlannerInputError):
        timing_scene(PENTAGON, [3, 0])
