"""``plumefleet sweep`` (issue 23 item 4): a grid of searches on Dask distributed.

The grid's parsing and its bad input; the table (typed rows back, a row cut short by a kill
left out, resume, Parquet); and real sweeps on a LocalCluster of worker processes on
127.0.0.1: its rows are the in-process fleet model's own figures, a case whose scenario is
gone is a failed row (not a crash), ``--resume`` runs nothing twice, and one case flown as a
real mission (six sitl processes and the ground station in lockstep) agrees with the model.
"""

import subprocess
import sys

import pyarrow.parquet as pq
import pytest
from mavclient import ROOT

from plumefleet.sweep.fleet_model import fly_fleet_model
from plumefleet.sweep.grid import (
    SweepCase,
    SweepError,
    build_grid,
    case_scenario,
    parse_noises,
    parse_planners,
    parse_scenarios,
    parse_seeds,
)
from plumefleet.sweep.runner import dask_client, run_sweep
from plumefleet.sweep.table import COLUMNS, SweepTable, latest_rows, read_table, write_parquet

FIGURES = ("converged", "iterations", "samples", "estimate_error_m", "gbest_error_m",
           "fit_error_m", "close_samples", "min_separation_m")  # fmt: skip


def _sweep(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "plumefleet", "sweep", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)  # fmt: skip


def test_the_grid_is_every_combination_and_bad_items_are_named():
    scenarios = parse_scenarios(f"paper,moved={ROOT / 'scenarios/elsewhere-3d.toml'}")
    assert [label for label, _ in scenarios] == ["paper", "moved"]
    assert parse_seeds("0-2,7,1") == [0, 1, 2, 7]
    assert parse_noises("0, 0.01") == [0.0, 0.01]
    assert parse_planners("gradient,pso-gc,gradient") == ["gradient", "pso-gc"]
    grid = build_grid(scenarios, [0.0, 0.05], ["pso-gc", "gradient"], [0, 1, 2])
    assert len(grid) == 2 * 2 * 2 * 3 == len({c.key for c in grid})
    for bad, parse, said in [
        ("5-3", parse_seeds, "runs backwards"), ("x", parse_seeds, "not a seed"),
        ("0,,1", parse_seeds, "empty item"), ("1.5", parse_noises, "fraction in [0, 1)"),
        ("nan", parse_noises, "fraction"), ("oops", parse_noises, "not a number"),
        ("pso,nope", parse_planners, "unknown planner 'nope'"),
        ("nowhere.toml", parse_scenarios, "cannot read scenario"),
        ("a=paper,a=unsteady", parse_scenarios, "given twice"),
    ]:  # fmt: skip
        with pytest.raises(SweepError, match=said.replace("[", r"\[").replace(")", r"\)")):
            parse(bad)


def test_a_case_s_scenario_takes_its_noise_and_an_unsteady_plume_its_seed():
    paper = case_scenario(SweepCase("paper", "paper", 0.05, "pso-gc", 3))
    assert paper.sensor.noise_rel == 0.05
    unsteady = [case_scenario(SweepCase("u", "unsteady", 0.0, "pso-gc", k)) for k in (3, 4)]
    assert [s.plume.seed for s in unsteady] == [3, 4]  # another realisation of the meander


def test_the_table_reads_back_typed_keeps_what_a_kill_cut_and_resumes(tmp_path):
    path = tmp_path / "t.csv"
    a, b = SweepCase("paper", "paper", 0.01, "pso-gc", 1), SweepCase("paper", "paper", 0.0,
                                                                       "gradient", 2)  # fmt: skip
    table = SweepTable(path)
    table.add(a, {"converged": True, "iterations": 5, "estimate_error_m": 0.25,
                  "fit_error_m": None, "trace": [[1.0, 3.5], [2.0, 0.25]]}, None, 1.5)  # fmt: skip
    table.add(b, None, "the scenario\nis gone", 0.1)
    table.close()
    rows = read_table(path)
    assert rows[0]["converged"] is True and rows[0]["iterations"] == 5
    assert rows[0]["estimate_error_m"] == 0.25 and rows[0]["fit_error_m"] is None
    assert rows[0]["trace"] == [[1.0, 3.5], [2.0, 0.25]] and rows[0]["noise"] == 0.01
    assert rows[1]["status"] == "failed" and rows[1]["reason"] == "the scenario is gone"
    with path.open("a") as f:  # killed half-way through a row
        f.write("paper,paper,0.0,pso,3,model,o")
    assert len(read_table(path)) == 2
    with pytest.raises(SweepError, match="exists: give --resume"):
        SweepTable(path)
    again = SweepTable(path, resume=True)
    assert again.done == {a.key}  # the failed case runs again
    again.add(b, {"converged": False, "iterations": 2}, None, 0.2)
    again.close()
    latest = latest_rows(read_table(path))
    assert [(r["planner"], r["status"]) for r in latest] == [("pso-gc", "ok"), ("gradient", "ok")]
    write_parquet(latest, tmp_path / "t.parquet")
    back = pq.read_table(tmp_path / "t.parquet").to_pylist()
    assert [r["planner"] for r in back] == ["pso-gc", "gradient"] and list(back[0]) == list(COLUMNS)
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(SweepError, match="not a sweep table"):
        read_table(tmp_path / "bad.csv")


def test_a_local_cluster_runs_the_model_as_in_process_and_a_lost_scenario_is_a_failed_row(
    tmp_path,
):
    gone = tmp_path / "gone.toml"
    gone.write_text((ROOT / "scenarios/elsewhere-3d.toml").read_text())
    cases = build_grid([("paper", "paper"), ("gone", str(gone))], [0.01],
                       ["pso-gc", "gradient"], [1])  # fmt: skip
    gone.unlink()  # after the grid was checked: each worker meets it missing
    table = SweepTable(tmp_path / "t.csv")
    try:
        with dask_client(None, workers=2) as client:
            counts = run_sweep(cases, client, table)
    finally:
        table.close()
    assert (counts.ok, counts.failed, counts.skipped) == (2, 2, 0)
    rows = {(r["scenario"], r["planner"]): r for r in read_table(tmp_path / "t.csv")}
    for planner in ("pso-gc", "gradient"):
        assert rows["gone", planner]["status"] == "failed"
        assert "cannot read scenario" in rows["gone", planner]["reason"]
        here = fly_fleet_model(case_scenario(cases[0]), planner, 1)
        row = rows["paper", planner]
        assert row["status"] == "ok" and row["wall_s"] > 0
        for key in FIGURES:  # a worker process flies exactly what this process flies
            assert row[key] == (pytest.approx(here[key], abs=1e-6)
                                if isinstance(here[key], float) else here[key]), key  # fmt: skip


def test_plumefleet_sweep_streams_rows_resumes_and_writes_parquet(tmp_path):
    out, parquet = tmp_path / "sweep.csv", tmp_path / "sweep.parquet"
    args = ["--scenarios", "paper", "--planners", "gradient", "--seeds", "0-1", "--noises",
            "0", "--workers", "2", "--out", str(out)]  # fmt: skip
    first = _sweep(*args, "--parquet", str(parquet))
    assert first.returncode == 0, first.stderr[-3000:]
    assert first.stdout.strip() == str(out)
    assert "-- sweep: 2 model case(s) on a local cluster of 2 worker process(es)" in first.stderr
    assert "paper, noise 0%, gradient: found 2/2" in first.stderr
    assert "100% 2/2" in first.stderr and "failed 0, left 0" in first.stderr
    assert "Traceback" not in first.stderr
    assert len(read_table(out)) == 2 == pq.read_table(parquet).num_rows
    again = _sweep(*args)
    assert again.returncode == 2 and "exists: give --resume" in again.stderr
    resumed = _sweep(*args, "--resume", "--seeds", "0-2")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "1 ok, 0 failed, 2 done before" in resumed.stderr
    assert sorted(r["seed"] for r in read_table(out)) == [0, 1, 2]


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["--seeds", "9-1"], "--seeds: the range '9-1' runs backwards"),
        (["--planners", "pso,nope"], "--planners: unknown planner 'nope'"),
        (["--noises", "5"], "--noises: '5' must be a fraction"),
        (["--scenarios", "missing.toml"], "cannot read scenario"),
        (["--workers", "0"], "--workers"),
        (["--scheduler", "tcp://127.0.0.1:9", "--workers", "2"], "--workers is for the local"),
        (["--kind", "real"], "--kind"),
    ],
)
def test_bad_sweep_arguments_are_one_line_and_run_nothing(tmp_path, args, said):
    result = _sweep(*args, "--out", str(tmp_path / "t.csv"), timeout=60)
    assert result.returncode == 2, result.stderr
    assert said in result.stderr and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert not (tmp_path / "t.csv").exists()


def test_a_scheduler_that_does_not_answer_is_a_clear_error(tmp_path):
    result = _sweep("--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "t.csv"),
                    timeout=120)  # fmt: skip
    assert result.returncode == 2, result.stderr[-2000:]
    assert "plumefleet sweep: error: --scheduler tcp://127.0.0.1:9" in result.stderr
    assert "Traceback" not in result.stderr


def test_a_mission_case_flies_real_sitl_processes_in_lockstep_like_the_model(tmp_path):
    out = tmp_path / "m.csv"
    result = _sweep("--scenarios", "paper", "--planners", "pso-gc", "--seeds", "0", "--noises",
                    "0", "--kind", "mission", "--workers", "1", "--out", str(out),
                    timeout=900)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    (row,) = read_table(out)
    assert row["kind"] == "mission" and row["status"] == "ok", row
    assert row["converged"] and row["failure"] is None
    assert row["samples"] > 1000 and row["iterations"] > 10
    model = fly_fleet_model(case_scenario(SweepCase("paper", "paper", 0.0, "pso-gc", 0)),
                            "pso-gc", 0)  # fmt: skip
    # both found it; the separation is the vehicles' own truth
    assert row["estimate_error_m"] <= 1.0 and model["estimate_error_m"] <= 1.0
    assert row["min_separation_m"] >= 0.5
