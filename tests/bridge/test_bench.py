"""`swarmcover bench`: the command runs on tiny sizes and writes the documented JSON.

No timing is asserted (speed belongs in the benchmark itself); what is checked is that the
harness measures the same problem on both sides (our standard ORCA equals pyrvo's step within
float32 precision, our centroids equal shapely's), that the scenes are what the docs say, and
that the output has the documented shape.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from bridge.apps import bench
from bridge.apps.cli import main

pytest.importorskip("pyrvo")

ROW_KEYS = {
    "stage",
    "scene",
    "swarms",
    "vehicles_per_swarm",
    "vehicles",
    "median_ms",
    "repeats",
    "per_vehicle_us",
    "baseline",
    "baseline_median_ms",
    "ratio",
}


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    status = main(
        [
            "bench",
            "--quick",
            "--sizes",
            "2x4,3x10",
            "--json",
            str(out),
            "--markdown",
            str(out.with_suffix(".md")),
        ]
    )
    return status, out


def test_bench_quick_exits_zero_and_writes_rows_with_documented_keys(quick_run) -> None:
    status, out = quick_run
    assert status == 0
    rows = json.loads(out.read_text())
    assert isinstance(rows, list) and rows
    for row in rows:
        assert ROW_KEYS <= row.keys()
        assert row["stage"] in ("tessellation", "orca", "step", "fast_step")
        assert row["scene"] in ("dense", "sparse")
        assert row["median_ms"] is None or row["median_ms"] > 0
        assert row["repeats"] >= 1 or row["median_ms"] is None
    seen = {(r["stage"], r["scene"]) for r in rows}
    assert seen == {(s, k) for s in ("tessellation", "orca", "step", "fast_step") for k in ("dense", "sparse")}
    step_sizes = {(r["swarms"], r["vehicles_per_swarm"]) for r in rows if r["stage"] == "step"}
    assert step_sizes == {(2, 4), (3, 10)}


def test_bench_baselines_named_and_ratios_consistent(quick_run) -> None:
    _, out = quick_run
    for row in json.loads(out.read_text()):
        expected = {
            "tessellation": "shapely",
            "orca": "pyrvo",
            "step": None,
            "fast_step": "shapely+pyrvo",
        }[row["stage"]]
        assert row["baseline"] == expected
        if expected is not None and row["median_ms"] is not None:
            assert row["ratio"] == pytest.approx(row["median_ms"] / row["baseline_median_ms"])
        if row["stage"] == "orca":
            assert row["baseline_median_ms"] >= row["baseline_do_step_ms"]


def test_bench_compares_the_same_problem_on_both_sides(quick_run) -> None:
    _, out = quick_run
    rows = json.loads(out.read_text())
    for row in rows:
        if row["stage"] == "orca" and row["median_ms"] is not None:
            # m/s: RVO2 works in float32 (on the same float32-representable inputs).
            assert row["max_abs_diff_feasible"] < 1e-5
            assert row["max_abs_diff"] < 1e-3
        if row["stage"] == "tessellation" and row["median_ms"] is not None:
            assert row["max_abs_diff"] < 1e-9  # m
        if row["stage"] == "fast_step" and row["median_ms"] is not None:
            assert row["max_abs_diff"] < 1e-9  # m: our centroids against shapely's
            assert row["max_abs_diff_reference"] < 1e-9  # m/s: against plan_step
            assert row["ratio_reference"] == pytest.approx(row["median_ms"] / row["reference_median_ms"])


def test_bench_sidecar_records_machine_facts(quick_run) -> None:
    _, out = quick_run
    meta = json.loads(out.with_suffix(".meta.json").read_text())
    machine = meta["machine"]
    assert machine["cpu_count"] >= 1
    assert machine["numpy"] == np.__version__
    assert "OPENBLAS_CORETYPE" in machine["env"]
    assert meta["config"]["sizes"] == [[2, 4], [3, 10]]


def test_bench_markdown_has_one_line_per_row(quick_run) -> None:
    _, out = quick_run
    rows = json.loads(out.read_text())
    table = [line for line in out.with_suffix(".md").read_text().splitlines() if line.startswith("| ")]
    assert len(table) == len(rows) + 1  # header + rows (the separator starts with "|-")
    assert table[1].startswith(f"| {rows[0]['stage']} | {rows[0]['scene']} |")


@pytest.fixture(scope="module")
def zones_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_zones") / "zones.json"
    status = main(
        ["bench", "--quick", "--stages", "zones", "--json", str(out), "--markdown", str(out.with_suffix(".md"))]
    )
    return status, out


def test_bench_zones_row_times_the_step_with_zones_against_the_same_vehicles_without(zones_run) -> None:
    status, out = zones_run
    assert status == 0
    (row,) = json.loads(out.read_text())
    assert ROW_KEYS <= row.keys()
    assert (row["stage"], row["scene"], row["swarms"], row["vehicles_per_swarm"], row["vehicles"]) == (
        "zones",
        "l_field",
        10,
        100,
        1000,
    )
    assert row["baseline"] == "convex"
    assert row["median_ms"] > 0 and row["baseline_median_ms"] > 0 and row["repeats"] >= 1
    assert row["ratio"] == pytest.approx(row["median_ms"] / row["baseline_median_ms"])
    assert row["target"] == "ratio<=2" and row["target_met"] == (row["ratio"] <= 2.0)
    assert row["max_abs_diff"] < 1e-9  # m: the compiled cut's centroids against the shapely path's
    table = [line for line in out.with_suffix(".md").read_text().splitlines() if line.startswith("| zones ")]
    assert len(table) == 1 and "| convex |" in table[0]


def test_quick_leaves_the_zones_row_out_and_the_full_run_has_it() -> None:
    assert "zones" not in bench.BenchConfig.quick().stages
    assert "zones" in bench.BenchConfig().stages


def test_zones_scene_is_the_free_step_benchmarks_scene() -> None:
    """The L field scaled to 10 x 100: every disc in F, centres more than 2.2 m apart, ten
    swarms of 100 mixed over the field in three views of the gains."""
    import shapely

    scene = bench.make_zones_scene(seed=0)
    pos = np.concatenate(scene.positions_enu_m)
    assert [len(p) for p in scene.positions_enu_m] == [100] * 10
    assert scene.free_space.area_m2 == pytest.approx(3594.57 * 1000 / 11, rel=1e-4)
    radius = max(s.radius_m for s in scene.swarms)
    # After one step of 0.1 s the discs are still in F (the step keeps them there).
    assert shapely.covers(scene.free_space.inflated(radius - 1e-9), shapely.points(pos)).all()
    dist, _ = cKDTree(pos).query(pos, k=2)
    assert dist[:, 1].min() > 2.2 - 2 * 0.1 * max(s.max_speed_m_s for s in scene.swarms)
    assert sorted({s.gain for s in scene.swarms}) == [0.5, 0.6, 0.7]


def test_bench_rejects_bad_sizes_with_usage_status(tmp_path, capsys) -> None:
    status = main(["bench", "--quick", "--sizes", "10by100", "--json", str(tmp_path / "x.json")])
    assert status == 2
    assert "--sizes" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


@pytest.mark.parametrize("kind", ["dense", "sparse"])
def test_orca_stage_fast_path_equals_per_vehicle_reference(kind: str) -> None:
    scene = bench.make_scene(kind, 2, 60, seed=1)
    args = (scene.positions_enu_m, scene.velocities_enu_m_s, scene.pref_velocities_enu_m_s)
    fast = bench.standard_orca(*args).velocities_enu_m_s
    reference = bench.standard_orca_velocities_reference(*args)
    assert np.max(np.abs(fast - reference)) < 1e-9


def test_parse_sizes_reads_swarms_by_vehicles() -> None:
    assert bench.parse_sizes("2x4, 10X100") == ((2, 4), (10, 100))
    with pytest.raises(ValueError, match="3x1"):
        bench.parse_sizes("3x1")


@pytest.mark.parametrize("kind", ["dense", "sparse"])
def test_scenes_are_inside_the_area_without_overlap(kind: str) -> None:
    scene = bench.make_scene(kind, 4, 50, seed=3)
    pos = scene.positions_enu_m
    assert pos.shape == (200, 2)
    dist, _ = cKDTree(pos).query(pos, k=2)
    assert dist[:, 1].min() > 2 * bench.RADIUS_M
    inside = bench._inside_margin(scene.area_vertices_enu_m, pos, bench.RADIUS_M)
    assert inside.all()
    assert np.all(np.linalg.norm(scene.velocities_enu_m_s, axis=1) <= bench.MAX_SPEED_M_S + 1e-12)
    # The documented neighbour counts within reach (dense ~10, sparse ~1-2), interior effects aside.
    low, high = (7.0, 12.0) if kind == "dense" else (0.8, 2.5)
    assert low <= scene.mean_neighbors <= high


def test_scene_is_reproducible_for_a_seed() -> None:
    a = bench.make_scene("dense", 2, 30, seed=7)
    b = bench.make_scene("dense", 2, 30, seed=7)
    c = bench.make_scene("dense", 2, 30, seed=8)
    assert np.array_equal(a.positions_enu_m, b.positions_enu_m)
    assert not np.array_equal(a.positions_enu_m, c.positions_enu_m)


def test_measure_excludes_warmup_and_respects_repeat_bounds() -> None:
    calls = []

    def run():
        calls.append(1)
        return (0.001 * len(calls), 0.0)  # durations as reported by the run itself

    timing = bench.measure(run, min_repeats=3, max_repeats=4, budget_s=10.0)
    assert timing.repeats == 4 and len(calls) == 5
    # Warm-up (0.001) excluded: the median of 0.002, 0.003, 0.004, 0.005.
    assert timing.median_s == pytest.approx(0.0035)
    assert timing.part_medians_s[1] == 0.0


def test_fit_exponents_recovers_power_law() -> None:
    rows = [
        bench.BenchRow(
            stage="step",
            scene="dense",
            swarms=10,
            vehicles_per_swarm=n,
            vehicles=10 * n,
            median_ms=0.5 * n * math.log(n),
            repeats=3,
            per_vehicle_us=None,
        )
        for n in (100, 1000, 3000, 10000)
    ]
    (fit,) = bench.fit_exponents(rows)
    assert (fit["n_from"], fit["n_to"], fit["points"]) == (1000, 10000, 3)
    # n log n between 1,000 and 10,000 fits a slope of about 1.1.
    assert 1.05 < fit["exponent"] < 1.2
