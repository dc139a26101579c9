"""Plant + controller steps per second for one vehicle on one core, beside RotorPy's.

The task, the same for both simulators: hovering at 10 m, fly to a point 10 m higher and
1 m north and east (yaw 0.3 rad) for ``SIM_SECONDS``, physics stepped at 1 kHz with the
controller's output held between its updates at 500 Hz. Ours: :class:`sitl.simulation.
Simulation` (RK4 of (2.22), synergetic + PD control), advanced in the vehicle's batches of
``BATCH_STEPS`` (compiled, sitl/_flight.c; ``compiled`` says whether it was built), and
``ours_python``: the same task one :meth:`Simulation.step` at a time, the Python modules
alone (what the compiled batch repeats to the bit). RotorPy 3.0.0 (the ``bench`` extra):
``Multirotor.step`` (scipy's RK45 over each 1 ms step, the Hummingbird airframe, its defaults)
and ``SE3Control.update``. The two alternate ``ROUNDS`` times in one process; a round times
ours ``OURS_REPEATS`` times over (``BATCH_REPEATS`` times more when batched; it is that much
faster) and RotorPy once. Printed: per-round
steps/s of each and their ratio, the medians, and the distance each ended from its target (so
a fast run that flew somewhere else shows). ``plant_only_steps_per_s``: our plant alone with
fixed rotor speeds, in the same process. Steps/s are per CPU second of this process
(time.process_time): the time other processes hold the core counts for neither side. One
JSON object.
"""

from __future__ import annotations

import json
import math
import platform
import statistics
import time

from tqdm import tqdm

from sitl.control import Setpoint
from sitl.dynamics import Plant
from sitl.simulation import NATIVE, Simulation
from sitl.vehicle import SERVICE_S

# benchmarks/run_all.py: RESULTS.md's figures, (label, path into the JSON)
HEADLINE = [
    ("ours: steps per CPU s (compiled batch, median)", "steps_per_s"),
    ("RotorPy: steps per CPU s", "rotorpy_steps_per_s"),
    ("ours over RotorPy (median)", "ratio_median"),
    ("the Python modules over RotorPy (median)", "python_ratio_median"),
    ("real-time factor", "realtime_factor"),
    ("plant alone (Python): steps per s", "plant_only_steps_per_s"),
    ("ours: final error, m", "rounds.0.ours_final_error_m"),
    ("RotorPy: final error, m", "rounds.0.rotorpy_final_error_m"),
    ("compiled batch used", "compiled"),
]
SIM_SECONDS = 5.0
PHYSICS_HZ = 1000
CONTROL_EVERY = 2  # physics steps per controller update (500 Hz)
ROUNDS = 3
OURS_REPEATS = 10
BATCH_STEPS = round(SERVICE_S * PHYSICS_HZ)  # the vehicle's batch: 10 steps
BATCH_REPEATS = 5  # the compiled batch is that much faster again
START_ALT_M, CLIMB_M, ACROSS_M, YAW_RAD = 10.0, 10.0, 1.0, 0.3


def ours(batch: int | None) -> tuple[float, float]:
    """Steps/s of our plant + controller on the task, and the final distance to the target.

    ``batch``: steps per :meth:`Simulation.advance` call (the vehicle's ``BATCH_STEPS``;
    compiled where sitl/_flight.c is built); None: one :meth:`Simulation.step` call per step,
    the Python modules alone (the reference the compiled batch repeats)."""
    steps = round(SIM_SECONDS * PHYSICS_HZ)
    target = (ACROSS_M, ACROSS_M, -(START_ALT_M + CLIMB_M))
    setpoint = Setpoint(position_ned=target, yaw_rad=YAW_RAD)
    repeats = OURS_REPEATS * (1 if batch is None else BATCH_REPEATS)
    elapsed = 0.0
    for _ in range(repeats):
        sim = Simulation(initial_state=(0.0, 0.0, -START_ALT_M) + (0.0,) * 9)
        assert sim.physics_rate_hz == PHYSICS_HZ
        assert round(PHYSICS_HZ / sim.gains.rate_hz) == CONTROL_EVERY
        t0 = time.process_time()
        if batch is None:
            for _ in range(steps):
                sim.step(setpoint)
        else:
            for _ in range(steps // batch):
                sim.advance(batch, setpoint)
        elapsed += time.process_time() - t0
    return repeats * steps / elapsed, math.dist(sim.plant.state[:3], target)


def rotorpy() -> tuple[float, float]:
    """Steps/s of RotorPy's Multirotor.step + SE3Control.update on the task (ENU, z up)."""
    import numpy as np
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.vehicles.hummingbird_params import quad_params
    from rotorpy.vehicles.multirotor import Multirotor

    hover = math.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"]))
    state = {
        "x": np.array([0.0, 0.0, START_ALT_M]),
        "v": np.zeros(3),
        "q": np.array([0.0, 0.0, 0.0, 1.0]),
        "w": np.zeros(3),
        "wind": np.zeros(3),
        "rotor_speeds": np.full(4, hover),
    }
    vehicle = Multirotor(quad_params, initial_state=state)
    controller = SE3Control(quad_params)
    target = np.array([ACROSS_M, ACROSS_M, START_ALT_M + CLIMB_M])
    flat = {"x": target, "x_dot": np.zeros(3), "x_ddot": np.zeros(3), "x_dddot": np.zeros(3),
            "x_ddddot": np.zeros(3), "yaw": YAW_RAD, "yaw_dot": 0.0}  # fmt: skip
    steps = round(SIM_SECONDS * PHYSICS_HZ)
    dt = 1.0 / PHYSICS_HZ
    control = None
    t0 = time.process_time()
    for i in range(steps):
        if i % CONTROL_EVERY == 0:
            control = controller.update(i * dt, state, flat)
        state = vehicle.step(state, control, dt)
    elapsed = time.process_time() - t0
    return steps / elapsed, float(np.linalg.norm(state["x"] - target))


def plant_only() -> float:
    """Steps/s of our plant alone, rotor speeds fixed at hover."""
    plant = Plant(state=(0.0, 0.0, -10.0) + (0.0,) * 9)
    w = plant.params.hover_rotor_speed
    command = (w, w, w, w)
    steps = 20_000
    t0 = time.process_time()
    for _ in range(steps):
        plant.step(1e-3, command)
    return steps / (time.process_time() - t0)


def main() -> None:
    rounds = []
    for _ in tqdm(range(ROUNDS), desc="rounds", unit="round"):
        ours_sps, ours_err = ours(BATCH_STEPS)
        python_sps, python_err = ours(None)
        theirs_sps, theirs_err = rotorpy()
        rounds.append(
            {
                "ours_steps_per_s": round(ours_sps),
                "ours_python_steps_per_s": round(python_sps),
                "rotorpy_steps_per_s": round(theirs_sps),
                "ratio": round(ours_sps / theirs_sps, 1),
                "python_ratio": round(python_sps / theirs_sps, 1),
                "ours_final_error_m": round(ours_err, 3),
                "ours_python_final_error_m": round(python_err, 3),
                "rotorpy_final_error_m": round(theirs_err, 3),
            }
        )
    ours_median = statistics.median(r["ours_steps_per_s"] for r in rounds)
    print(
        json.dumps(
            {
                "benchmark": "physics",
                "task": f"hover at {START_ALT_M:g} m to {CLIMB_M:g} m higher, {ACROSS_M:g} m N "
                f"and E, yaw {YAW_RAD:g} rad, {SIM_SECONDS:g} sim s, physics {PHYSICS_HZ} Hz, "
                f"control {PHYSICS_HZ // CONTROL_EVERY} Hz",
                "rounds": rounds,
                "steps_per_s": ours_median,
                "realtime_factor": round(ours_median / PHYSICS_HZ, 1),
                "rotorpy_steps_per_s": statistics.median(r["rotorpy_steps_per_s"] for r in rounds),
                "ratio_median": statistics.median(r["ratio"] for r in rounds),
                "python_ratio_median": statistics.median(r["python_ratio"] for r in rounds),
                "compiled": NATIVE,
                "plant_only_steps_per_s": round(plant_only()),
                "python": platform.python_version(),
            }
        )
    )


if __name__ == "__main__":
    main()
