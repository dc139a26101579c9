"""The user-facing commands of the flight core, run as a user runs them."""

import csv
import tomllib

import pytest
from mavclient import run_plumefleet

from protocol.scenario import load_scenario

REQUIRED = [
    "t",
    "n",
    "e",
    "d",
    "vn",
    "ve",
    "vd",
    "roll",
    "pitch",
    "yaw",
    "p",
    "q",
    "r",
    "w1",
    "w2",
    "w3",
    "w4",
]


def plumefleet(*args, cwd=None):
    return run_plumefleet(*args, cwd=cwd)


def test_simulate_writes_the_csv_design_md_names(tmp_path):
    out = tmp_path / "flight.csv"
    result = plumefleet(
        "simulate",
        "--target",
        "1,1,-20",
        "--yaw",
        "0.3",
        "--duration",
        "15",
        "--csv",
        str(out),
        "--plot",
        str(tmp_path / "f.png"),
    )
    assert result.returncode == 0, result.stderr
    with out.open() as f:
        rows = list(csv.DictReader(f))
    assert set(REQUIRED) <= set(rows[0])
    assert {"psi1", "psi2", "psi3", "psi4"} <= set(rows[0])
    assert len(rows) == 1501
    last = rows[-1]
    assert float(last["t"]) == pytest.approx(15.0)
    assert abs(float(last["d"]) + 20.0) < 0.02 and abs(float(last["yaw"]) - 0.3) < 0.01
    assert (tmp_path / "f.png").stat().st_size > 10_000


def test_simulate_with_a_disturbance_spec(tmp_path):
    result = plumefleet(
        "simulate",
        "--target",
        "0,0,-5",
        "--duration",
        "20",
        "--disturbance",
        "constant:fe:amplitude=1",
    )
    assert result.returncode == 0, result.stderr
    assert "position" in result.stdout


@pytest.mark.parametrize(
    "args",
    [
        ["simulate", "--target", "1,1", "--duration", "5"],
        ["simulate", "--target", "1,1,nan", "--duration", "5"],
        ["simulate", "--target", "1,1,-5", "--duration", "-1"],
        ["simulate", "--target", "1,1,-5", "--duration", "5", "--disturbance", "wobble:fx:a=1"],
        ["simulate", "--target", "1,1,-5", "--duration", "5", "--ki", "9"],
        ["plume", "--scenario", "nowhere.toml", "--at", "1,0,-20"],
        ["fly"],
    ],
)
def test_bad_arguments_give_one_line_and_exit_2(args):
    result = plumefleet(*args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0], result.stderr
    assert "Traceback" not in result.stderr


def test_plume_at_prints_the_paper_maximum():
    result = plumefleet("plume", "--scenario", "paper", "--at", "1,0,-20")
    assert result.returncode == 0
    assert float(result.stdout) == pytest.approx(1.7684e-3, abs=1e-7)


def test_plume_grid_covers_the_search_plane(tmp_path):
    result = plumefleet("plume", "--grid", "21", "--plot", str(tmp_path / "p.png"))
    assert result.returncode == 0, result.stderr
    rows = list(csv.DictReader(result.stdout.splitlines()))
    assert len(rows) == 21 * 21
    assert {float(r["n"]) for r in rows} == {1.0}
    best = max(rows, key=lambda r: float(r["concentration"]))
    assert (float(best["e"]), float(best["d"])) == (0.0, pytest.approx(-20.0, abs=2.5))


def test_scenario_paper_round_trips():
    result = plumefleet("scenario", "paper")
    assert result.returncode == 0
    data = tomllib.loads(result.stdout)
    assert len(data["fleet"]["start_ned"]) == 6
    assert data["plume"]["sigma_y"] == 30.0


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ("[plume]\nqq = 3\n", "[plume] qq: unknown key"),
        ("[plume]\nq = 'a lot'\n", "[plume] q: must be a number"),
        ("[fleet]\nstart_ned = [[1.0, 0.0, -20.0], [1.0, 500.0, -20.0]]\n", "start_ned[1]"),
        ("[fleet]\nstart_ned = [[1.0, 0.0, -20.0]]\n", "at least 2 drones"),
        ("[weather]\nrain = true\n", "[weather]: unknown section"),
        ("[plume\n", "not valid TOML"),
        ("[plume]\nstability_class = 'Q'\n", "stability_class"),
    ],
)
def test_bad_scenario_files_name_file_key_and_reason(tmp_path, body, needle):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    result = plumefleet("plume", "--scenario", str(path), "--at", "1,0,-20")
    assert result.returncode == 2
    assert str(path) in result.stderr and needle in result.stderr, result.stderr


def test_paper_scenario_holds_tables_4_4_to_4_6():
    s = load_scenario("paper")
    assert [(p[1], -p[2]) for p in s.fleet.start_ned] == [
        (70, 25),
        (30, 50),
        (40, 40),
        (5, 45),
        (10, 15),
        (60, 40),
    ]
    assert (
        s.plume.stack_height,
        s.plume.wind_speed,
        s.plume.sigma_y,
        s.plume.sigma_z,
        s.plume.q,
    ) == (20, 3, 30, 20, 20)
    assert (
        s.pso.inertia_kp,
        s.pso.inertia_kc,
        s.pso.morse_alpha,
        s.pso.morse_beta,
        s.pso.b1,
        s.pso.b2,
        s.pso.max_iterations,
        s.pso.rs,
    ) == (1.1, 0.85, 4, 0.3, 1.5, 1.5, 200, 1)
