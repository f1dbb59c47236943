"""The benchmark suite behind `swarmcover bench`.

Times three planner stages, each side by side with a baseline on the *same* scene, in one run:

- `tessellation`: bounded Voronoi cells and their centroids for one swarm's generators in the
  paper's pentagon (scaled so the density stays sensible for large n), `planner.voronoi.tessellate`
  against shapely 2 vectorised (`voronoi_polygons(..., extend_to=area, ordered=True)` +
  `intersection` + `centroid`, the cells matched to their generators by `ordered=True`);
- `orca`: standard ORCA (half-planes from the current velocities, one LP per vehicle) over every
  vehicle, the planner's fast path (`planner.neighbours.neighbour_table` +
  `planner.fast_orca.orca_velocities_fast`, the neighbour query included as RVO2's `doStep`
  includes its k-d tree), against RVO2 through `pyrvo` (`do_step` alone, and `do_step` plus the
  Python calls that set preferred velocities).
  Same positions, velocities, preferred velocities, radius, tau, time step, neighbour distance and
  max neighbours; the harness checks that both give the same new velocities (float32 precision);
- `step`: the whole Algorithm 1 step as a flight runs it, `planner.algorithm.plan_step` (through the
  compiled step, `planner.step_dispatch`, for these uniform-density scenes), with its default
  parameters (tau and dt set to the scene's), for every swarm at once. No baseline.
- `fast_step`: the same step through the per-step fast path (`planner.fast_step.StepPlanner`,
  validated once, one compiled call per step), against the whole step a user of shapely and
  pyrvo would write (`ShapelyPyrvoStep`: shapely's cells and centroids for each swarm, Lloyd's
  law in numpy, the preferred velocities handed to pyrvo, `do_step`, the new velocities read
  back), and against `plan_step`'s own uncompiled fast path on the same scene (`reference_median_ms`,
  `ratio_reference`: the step the flights ran before `planner.step_dispatch`);
- `zones` (not per size): the step with a non-convex free space, `plan_step(..., free_space=)`
  on the L field of `configs/plan_l_field_zones.yaml` (the L, a shed and a tree) scaled to
  10 swarms x 100 vehicles (`make_zones_scene`, `benchmarks/bench_free_step.py`'s scene), against
  the same vehicles' step on the same area without the zones (the compiled step), interleaved;
  `ratio` with / without (issue 25's target: at most 2), `max_abs_diff` the step's free-cell
  centroids against the shapely path's (`planner.freecells`);
- `montecarlo` (not per size): the paper's Monte Carlo (`configs/paper_montecarlo.yaml`, 2 x 4,
  with its no-avoidance baseline flight per run) through `bridge.apps.campaign.run_rows`, `mc_runs`
  runs on 1 and 2 worker processes, in runs per minute, against the same campaign's first
  `mc_baseline_runs` runs flown through `plan_step`'s uncompiled fast path (serial); the rows of every worker count are
  checked identical to the serial ones (`rows_identical`), and the fast rows against the
  `plan_step` rows (`max_abs_diff`, over every numeric column).

Each size `SxN` (S swarms of N vehicles) gives a `step` row, a `tessellation` row for one swarm
of N generators and an `orca` row for all S*N vehicles, in a `dense` and a `sparse` scene.

Scenes (all vehicles alike: radius `RADIUS_M`, max speed `MAX_SPEED_M_S`, horizon `TAU_S`,
time step `DT_S`; the reach `2 r + 2 v tau` is RVO2's neighbour distance, so no vehicle that
could touch another within tau is left out):

- `dense`: a square grid of spacing `reach / 2.1` (the 12 grid neighbours at distances s,
  sqrt(2) s and 2 s lie within reach, the next ring at sqrt(5) s does not), jittered by
  2 % of the spacing (to break the grid's cocircular ties), 80 % of the points occupied: about
  10 neighbours each, like RVO2's dense benchmark;
- `sparse`: a grid of spacing `reach`, jittered by up to 30 % of it (so no two discs closer
  than 0.4 reach), 80 % occupied: about 1.6 neighbours within reach.
The area is the paper's pentagon scaled about its centroid until it holds the grid; vehicles are
assigned to swarms at random (swarms interleave, so every vehicle meets other swarms). Current
velocities have random directions and speeds up to the max speed; preferred velocities (for
`orca`) have random directions at the max speed, as RVO2's goal-seeking agents do.

Timing: `time.perf_counter`, one warm-up call excluded, then repeats until both a minimum count
and a time budget are reached (capped); medians reported with the number of repeats. The garbage
collector stays on (a control loop runs with it) and is emptied before each series. A call slower
than the budget gets only the repeats that fit in `max_call_s`. A size whose predicted cost
(extrapolated from the two largest sizes measured, growth exponent at least 1, or as n^2 from a
single one) exceeds `max_call_s` is skipped and reported as such, so a slow stage cannot stall
the run (or fill the memory with all-pairs arrays).

The package, one module a job: `scenes` (parameters, sizes, `make_scene`), `timing`
(`measure_interleaved`), `baselines` (shapely, pyrvo), `ours` (the planner's side), `rows`
(`BenchRow`, `BenchConfig`, `BenchReport`, targets, skipping), `stages` (one row of each stage),
`run` (`run_bench`, the growth exponents), `machine` (`machine_facts`), `markdown`
(`format_markdown`). Every name other code uses is imported here, so `from bridge.apps.bench
import X` reaches it. The package is I/O-free apart from reading machine facts; the CLI
(`bridge.apps.commands.bench`) prints the table and writes the JSON.
"""

from __future__ import annotations

from bridge.apps.bench.baselines import PyrvoScene, ShapelyPyrvoStep, shapely_centroids
from bridge.apps.bench.machine import machine_facts
from bridge.apps.bench.markdown import format_markdown
from bridge.apps.bench.ours import (
    our_centroids,
    standard_orca,
    standard_orca_velocities_reference,
    step_avoidance_params,
)
from bridge.apps.bench.rows import BenchConfig, BenchReport, BenchRow
from bridge.apps.bench.run import fit_exponents, run_bench
from bridge.apps.bench.scenes import (
    DEFAULT_SIZES,
    DENSE_SPACING_M,
    DT_S,
    GAIN,
    GROWTH_RANGE,
    MAX_NEIGHBORS,
    MAX_SPEED_M_S,
    MONTECARLO_MISSION,
    PENTAGON_ENU_M,
    PER_SIZE_STAGES,
    QUICK_SIZES,
    RADIUS_M,
    REACH_M,
    SCENE_KINDS,
    SPARSE_SPACING_M,
    STAGES,
    TAU_S,
    ZONES_MISSION,
    ZONES_PER_SWARM,
    ZONES_SWARMS,
    Scene,
    ZonesScene,
    make_scene,
    make_zones_scene,
    parse_sizes,
)
from bridge.apps.bench.scenes import _inside_margin as _inside_margin  # tests/bridge/test_bench.py
from bridge.apps.bench.stages import paper_campaign_setup
from bridge.apps.bench.timing import Timing, measure, measure_interleaved

__all__ = [
    "BenchConfig",
    "BenchReport",
    "BenchRow",
    "DEFAULT_SIZES",
    "DENSE_SPACING_M",
    "DT_S",
    "GAIN",
    "GROWTH_RANGE",
    "MAX_NEIGHBORS",
    "MAX_SPEED_M_S",
    "MONTECARLO_MISSION",
    "PENTAGON_ENU_M",
    "PER_SIZE_STAGES",
    "PyrvoScene",
    "QUICK_SIZES",
    "RADIUS_M",
    "REACH_M",
    "SCENE_KINDS",
    "SPARSE_SPACING_M",
    "STAGES",
    "Scene",
    "ShapelyPyrvoStep",
    "TAU_S",
    "Timing",
    "ZONES_MISSION",
    "ZONES_PER_SWARM",
    "ZONES_SWARMS",
    "ZonesScene",
    "fit_exponents",
    "format_markdown",
    "machine_facts",
    "make_scene",
    "make_zones_scene",
    "measure",
    "measure_interleaved",
    "our_centroids",
    "paper_campaign_setup",
    "parse_sizes",
    "run_bench",
    "shapely_centroids",
    "standard_orca",
    "standard_orca_velocities_reference",
    "step_avoidance_params",
]
