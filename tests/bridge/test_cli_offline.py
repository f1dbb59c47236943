"""`swarmcover simulate` and `montecarlo` write their files; the files say what the run did."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from bridge.apps import cli
from bridge.apps.cli import main
from bridge.apps.outputs import TRAJECTORY_COLUMNS, read_trajectory_csv
from bridge.web.scene import colour_of
from tests.support.config_helpers import paper_mission, write_yaml

ROOT = Path(__file__).resolve().parents[2]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def small_mission() -> dict:
    m = paper_mission()
    m["control"]["max_steps"] = 60
    return m


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_every_command_module_registers_and_a_missing_one_fails_loudly(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    code, stdout, _ = run(["--help"], capsys)
    assert code == 0
    for command in ("version", "validate", "simulate", "montecarlo", "fly", "demo", "sitl", "bench", "faults"):
        assert f" {command} " in stdout, command
    # A listed module that does not import is a broken install: building the CLI raises rather
    # than leaving its commands out of `--help`.
    monkeypatch.setattr(cli, "COMMAND_MODULES", (*cli.COMMAND_MODULES, "bridge.apps.commands.no_such_module"))
    with pytest.raises(ModuleNotFoundError, match="no_such_module"):
        cli.build_app()


def test_simulate_writes_summary_trajectory_and_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    code, stdout, err = run(
        ["simulate", str(write_yaml(tmp_path, small_mission())), "--out", str(out), "--max-steps", "40"], capsys
    )
    assert code == 0, err
    assert "40 steps" in stdout

    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "min_clearance_m",
        "min_clearance_sampled_m",
        "collisions",
        "boundary_violations",
        "converged",
        "steps",
        "infeasible_steps",
        "swarms",
        "mission",
    ):
        assert key in summary
    assert summary["steps"] == 40 and summary["max_steps"] == 40
    assert summary["avoidance"]["enabled"] is True
    assert set(summary["swarms"]) == {"S1", "S2"}
    for s in summary["swarms"].values():
        assert np.array(s["final_positions_enu_m"]).shape == (4, 2)
        assert {"final_cost", "max_centroid_distance_m"} <= set(s)
    assert summary["mission"]["name"] == "paper-example-2"
    # Sampled clearance can only be larger than the continuous one.
    assert summary["min_clearance_sampled_m"] >= summary["min_clearance_m"] - 1e-12

    with open(out / "trajectory.csv", newline="") as handle:
        header = next(csv.reader(handle))
    assert tuple(header) == TRAJECTORY_COLUMNS
    traj = read_trajectory_csv(out / "trajectory.csv")
    assert len(traj["step"]) == 41 * 8
    # The rows integrate: e[k] = e[k-1] + ve[k] dt for every vehicle.
    order = np.lexsort((traj["vehicle"], traj["swarm"].astype(str), traj["step"]))
    e = traj["e"][order].reshape(41, 8)
    n = traj["n"][order].reshape(41, 8)
    ve = traj["ve"][order].reshape(41, 8)
    vn = traj["vn"][order].reshape(41, 8)
    assert np.allclose(e[1:], e[:-1] + 0.1 * ve[1:], atol=1e-8)
    assert np.allclose(n[1:], n[:-1] + 0.1 * vn[1:], atol=1e-8)
    assert np.allclose(traj["time"][traj["step"] == 40], 4.0)
    # The final rows are the summary's final positions.
    s2 = traj["swarm"] == "S2"
    last = traj["step"] == 40
    assert np.allclose(
        np.column_stack([traj["e"][s2 & last], traj["n"][s2 & last]]),
        summary["swarms"]["S2"]["final_positions_enu_m"],
        atol=1e-8,
    )

    png = out / "trajectories.png"
    assert png.read_bytes()[:8] == PNG_MAGIC
    image = imread(png)
    assert image.shape[0] > 400 and image.shape[1] > 400
    # Not a blank canvas: each swarm is drawn in its web-view colour (S1 blue, S2 vermilion).
    rgb = image[..., :3]
    for colour in colour_of(0), colour_of(1):
        want = np.array([int(colour[k : k + 2], 16) / 255.0 for k in (1, 3, 5)])
        assert (np.abs(rgb - want).max(axis=-1) < 0.08).sum() > 100, colour
    stages = imread(out / "stages.png")
    assert stages.shape[1] > 2 * stages.shape[0]  # three panels side by side


def test_simulate_no_avoidance_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "plain"
    code, _, err = run(
        [
            "simulate",
            str(write_yaml(tmp_path, small_mission())),
            "--out",
            str(out),
            "--no-avoidance",
            "--max-steps",
            "5",
        ],
        capsys,
    )
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["avoidance"]["enabled"] is False and summary["steps"] == 5


def test_simulate_example1_shows_the_coincidence(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The shipped Example 1: without avoidance the swarms end on top of each other.
    out = tmp_path / "ex1"
    code, _, err = run(["simulate", str(ROOT / "configs/paper_example1.yaml"), "--out", str(out)], capsys)
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    s1 = np.array(summary["swarms"]["S1"]["final_positions_enu_m"])
    s2 = np.array(summary["swarms"]["S2"]["final_positions_enu_m"])
    closest = np.linalg.norm(s1[:, None, :] - s2[None, :, :], axis=2).min()
    assert closest < 0.01
    assert summary["collisions"] > 0 and summary["converged"]


def test_simulate_refuses_a_file_as_out_dir(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = run(["simulate", str(write_yaml(tmp_path, small_mission())), "--out", str(blocker)], capsys)
    assert code == 2 and "--out" in err


def _mc(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, seed: int, *extra: str
) -> tuple[dict, list[dict]]:
    out = tmp_path / name
    code, stdout, err = run(
        [
            "montecarlo",
            str(write_yaml(tmp_path, small_mission())),
            "--runs",
            "3",
            "--seed",
            str(seed),
            "--out",
            str(out),
            "--max-steps",
            "25",
            *extra,
        ],
        capsys,
    )
    assert code == 0, err
    assert "3 runs" in stdout
    summary = json.loads((out / "summary.json").read_text())
    with open(out / "runs.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    return summary, rows


def test_montecarlo_writes_summary_and_one_row_a_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    summary, rows = _mc(tmp_path, capsys, "mc", 7)
    assert summary["runs"] == 3 and summary["seed"] == 7
    for key in ("runs_with_collision", "min_clearance_m", "converged_runs", "mean_steps", "mean_cost_increase"):
        assert key in summary
    assert [int(r["run"]) for r in rows] == [0, 1, 2]
    assert all(int(r["steps"]) <= 25 for r in rows)
    assert summary["min_clearance_m"] == pytest.approx(min(float(r["min_clearance_m"]) for r in rows))
    assert (tmp_path / "mc" / "starts.png").read_bytes()[:8] == PNG_MAGIC


def test_montecarlo_is_reproducible_for_a_seed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, first = _mc(tmp_path, capsys, "a", 11, "--no-baseline")
    _, again = _mc(tmp_path, capsys, "b", 11, "--no-baseline", "--workers", "2")
    _, other = _mc(tmp_path, capsys, "c", 12, "--no-baseline")
    assert first == again
    assert [r["total_final_cost"] for r in first] != [r["total_final_cost"] for r in other]


def test_montecarlo_rejects_bad_counts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = str(write_yaml(tmp_path, small_mission()))
    code, _, err = run(["montecarlo", path, "--runs", "0", "--out", str(tmp_path / "x")], capsys)
    assert code == 2 and "--runs" in err
    code, _, err = run(["montecarlo", path, "--workers", "0", "--out", str(tmp_path / "x")], capsys)
    assert code == 2 and "--workers" in err


def test_validate_prints_the_geographic_summary(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(["validate", str(ROOT / "configs/plan_abraham_3swarms.yaml")], capsys)
    assert code == 0, err
    assert "swarms: 3, vehicles: 9" in out
    assert "46.8033000, -71.2180000" in out
    assert "plains_of_abraham.plan" in out


def test_simulate_geographic_mission_reports_final_latlon(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from bridge.mission.geo import MissionFrame

    out = tmp_path / "geo"
    code, _, err = run(
        ["simulate", str(ROOT / "configs/paper_example2_geo.yaml"), "--out", str(out), "--max-steps", "20"], capsys
    )
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    origin = summary["mission"]["origin"]
    assert origin["given"] and origin["lat_deg"] == 52.4735
    frame = MissionFrame.at(origin["lat_deg"], origin["lon_deg"], origin["alt_amsl_m"])
    for swarm in summary["swarms"].values():
        latlon = np.array(swarm["final_positions_latlon_deg"])
        back = frame.latlon_to_enu(latlon)
        assert np.allclose(back, swarm["final_positions_enu_m"], atol=1e-3)


@pytest.mark.slow
def test_paper_montecarlo_campaign_through_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The paper's 100-run Monte Carlo from the shipped config: no collision, no boundary violation."""
    out = tmp_path / "mc100"
    code, _, err = run(
        ["montecarlo", str(ROOT / "configs/paper_montecarlo.yaml"), "--runs", "100", "--seed", "1", "--out", str(out)],
        capsys,
    )
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 100
    assert summary["runs_with_collision"] == 0 and summary["min_clearance_m"] >= 0.0
    assert summary["boundary_violations"] == 0
    with open(out / "runs.csv", newline="") as handle:
        assert len(list(csv.DictReader(handle))) == 100
