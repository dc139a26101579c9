"""The unsteady (filament) plume, the sensor's lag and threshold, and their scenario keys,
against derivations made here independently of protocol/plume/filament.py."""

import math
import queue
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import rerun as rr
from mavclient import ROOT, run_plumefleet, sitl_and_gcs

from gcs.live.recording_reader import read_recording
from gcs.live.rerun_logger import FILAMENT_RATE_HZ, RerunLogger
from gcs.live.rerun_process import log_batches
from protocol.plume import FilamentPlume, GaussianPlume, plume_from_section
from protocol.scenario import ScenarioError, load_scenario, parse_scenario, scenario_to_dict
from sitl.environment import GasSensor

Q, U, H = 20.0, 3.0, 20.0


def taylor_plume(x0, sigma0, k, sigma_deg, tau):
    """(peak, sigma_y, sigma_z, U_mean) of (3.6) in the plane x0 m downwind: a filament of age
    a = x0 / U_mean has the kernel variance s0^2 + 2 K a; the meander adds, in the
    small-angle limit, Taylor's (1921) 2 U^2 sigma^2 T^2 (a/T - 1 + exp(-a/T)) crosswind."""
    s = math.radians(sigma_deg)
    u_mean = U * math.exp(-s * s / 2)  # E[cos theta] for theta ~ N(0, s^2)
    a = x0 / u_mean
    sz2 = sigma0**2 + 2 * k * a
    sy2 = sz2 + 2 * U**2 * s**2 * tau**2 * (a / tau - 1 + math.exp(-a / tau))
    sy, sz = math.sqrt(sy2), math.sqrt(sz2)
    return Q / (2 * math.pi * sy * sz * u_mean), sy, sz, u_mean


def test_time_average_approaches_the_gaussian_plume_with_meander_plus_diffusion_sigmas():
    x0, sigma0, k, sigma_deg, tau = 40.0, 1.0, 0.5, 10.0, 2.0
    peak, sy, sz, _ = taylor_plume(x0, sigma0, k, sigma_deg, tau)
    ys = np.linspace(-2 * sy, 2 * sy, 21)
    zs = H + np.linspace(-2 * sz, 2 * sz, 21)
    pts = np.concatenate([np.stack([np.full(21, x0), ys, np.full(21, -H)], 1),
                          np.stack([np.full(21, x0), np.zeros(21), -zs], 1)])  # fmt: skip
    sums = np.zeros(len(pts))
    times = np.arange(30.0, 1530.0, 0.5)  # after the first filaments have passed x0
    for seed in range(4):
        plume = FilamentPlume(q=Q, wind_speed=U, stack_height=H, filament_sigma_m=sigma0,
                              diffusivity_m2_s=k, meander_sigma_deg=sigma_deg,
                              meander_tau_s=tau, lifetime_s=30.0, seed=seed)  # fmt: skip
        sums += sum(plume.concentration_at(pts, t) for t in times)
    avg = sums / (4 * len(times))
    across, up = avg[:21], avg[21:]
    # the profiles' second moments over +-2 sigma of a Gaussian: 0.7737 sigma^2
    moment = 1 - 4 * math.exp(-2) / (math.sqrt(2 * math.pi) * math.erf(math.sqrt(2)))
    fit_sy = math.sqrt((across * ys**2).sum() / across.sum() / moment)
    fit_sz = math.sqrt((up * (zs - H) ** 2).sum() / up.sum() / moment)
    assert avg[10] == pytest.approx(peak, rel=0.05)
    assert avg[31] == pytest.approx(peak, rel=0.05)
    assert fit_sy == pytest.approx(sy, rel=0.05)
    assert fit_sz == pytest.approx(sz, rel=0.03)
    # the model's own time-averaged field says the same; 6000 s of averaging still leave the
    # plume's centre sigma_theta x0 sqrt(2 T / 6000 s) = 0.18 m off: 10 % at 2 sigma_y
    np.testing.assert_allclose(plume.mean_concentration(pts), avg, rtol=0.12)
    g = plume.gaussian_at(x0)
    assert (g.sigma_y, g.sigma_z) == pytest.approx((sy, sz), rel=0.02)
    # a meander-free, diffusion-only plume has no crosswind excess at all
    still = FilamentPlume(q=Q, wind_speed=U, stack_height=H, diffusivity_m2_s=k,
                          meander_sigma_deg=0.0)  # fmt: skip
    assert still.gaussian_at(x0).sigma_y == pytest.approx(math.sqrt(1 + 2 * k * x0 / U), 1e-9)


@pytest.mark.parametrize("reflection", [False, True])
def test_each_filament_carries_q_over_rate_and_the_mean_flux_is_q(reflection):
    plume = FilamentPlume(q=Q, wind_speed=U, stack_height=3.0, release_rate_hz=2.0,
                          diffusivity_m2_s=3.0, meander_sigma_deg=20.0, reflection=reflection,
                          seed=5)  # fmt: skip
    t = 7.3
    centres, _ = plume.filaments(t)
    assert len(centres) == math.floor(t * 2.0) + 1  # released at 0, 0.5, ..., 7.0 s
    # midpoint sum over 1 m cells above the ground (d < 0): sigmas are >= 1 m
    n = np.arange(-40.5, 60.0, 1.0)
    e = np.arange(-50.5, 50.0, 1.0)
    d = np.arange(-39.5, 0.0, 1.0) if reflection else np.arange(-44.5, 40.0, 1.0)
    grid = np.stack(np.meshgrid(n, e, d, indexing="ij"), -1)
    total = plume.concentration_at(grid, t).sum()
    assert total == pytest.approx(len(centres) * Q / 2.0, rel=2e-3)
    # the time-averaged field carries Q through a plane downwind at the mean speed
    y = np.arange(-60.0, 60.0, 0.5)
    z = np.arange(0.25, 60.0, 0.5) if reflection else np.arange(-60.0, 60.0, 0.5)
    yy, zz = np.meshgrid(y, z, indexing="ij")
    plane = np.stack([np.full_like(yy, 25.0), yy, -zz], -1)
    flux = plume.mean_concentration(plane).sum() * 0.25 * plume.mean_downwind_speed
    assert flux == pytest.approx(Q, rel=0.02)


def test_same_field_whatever_the_sampling_order_instance_or_process():
    pts = np.array([[10.0, 0.0, -20.0], [10.0, 4.0, -24.0], [25.0, -3.0, -18.0]])
    times = np.round(np.arange(0.0, 300.0, 0.2), 6)
    a = FilamentPlume(seed=3)
    forward = [a.concentration_at(pts, t) for t in times]
    b = FilamentPlume(seed=3)
    order = np.random.default_rng(0).permutation(len(times))  # late times first, then early
    shuffled = {int(i): b.concentration_at(pts, times[i]) for i in order}
    assert all(np.array_equal(forward[i], shuffled[i]) for i in range(len(times)))
    assert len({float(v[0]) for v in forward}) > 100  # it does change in time
    # the state at the step at or before t: every t inside one 0.1 s step gives one field
    assert np.array_equal(a.concentration_at(pts, 12.3), a.concentration_at(pts, 12.3999))
    assert not np.array_equal(a.concentration_at(pts, 12.3), a.concentration_at(pts, 12.4))
    assert not np.array_equal(FilamentPlume(seed=4).concentration_at(pts, 50.0), forward[250])
    code = textwrap.dedent(f"""
        import numpy as np
        from protocol.plume import FilamentPlume
        print(repr(float(FilamentPlume(seed=3).concentration_at(np.array({pts[1].tolist()}),
                                                                 {times[1234]}))))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, timeout=60, check=True)  # fmt: skip
    assert float(out.stdout) == forward[1234][1]


BAD_PLUME = [
    ('model = "puff"', '[plume] model: must be "gaussian" or "filament"'),
    ("release_rate_hz = 2.0", '[plume] release_rate_hz: applies only to model = "filament"'),
    ('model = "filament"\nmeander_sigma_deg = 60.0', "[plume] meander_sigma_deg: must lie in"),
    ('model = "filament"\nstep_s = 0.0', "[plume] step_s: must be positive"),
    ('model = "filament"\nstep_s = 2.0', "[plume] step_s: must be at most 1 s"),
    ('model = "filament"\ndiffusivity_m2_s = -1.0', "[plume] diffusivity_m2_s: must be >= 0"),
    ('model = "filament"\nlifetime_s = 50000.0', "[plume] lifetime_s: release_rate_hz x"),
    ('model = "filament"\nseed = 1.5', "[plume] seed: must be an integer"),
    ('model = "filament"\nstability_class = "C"', "[plume] stability_class: not for model"),
]


@pytest.mark.parametrize(("body", "needle"), BAD_PLUME)
def test_bad_filament_settings_name_file_key_and_reason(tmp_path, body, needle):
    path = tmp_path / "bad.toml"
    path.write_text(f"[plume]\n{body}\n")
    with pytest.raises(ScenarioError) as err:
        load_scenario(str(path))
    assert str(err.value).startswith(f"{path}: {needle}")


@pytest.mark.parametrize(
    ("body", "needle"),
    [("response_s = -0.5", "[sensor] response_s: must lie in [0, 60] s"),
     ("threshold = -1e-3", "[sensor] threshold: must be >= 0")],
)  # fmt: skip
def test_bad_sensor_lag_or_threshold_is_refused(tmp_path, body, needle):
    path = tmp_path / "bad.toml"
    path.write_text(f"[sensor]\n{body}\n")
    with pytest.raises(ScenarioError, match=f"^{path}: " + needle.replace("[", r"\[")):
        load_scenario(str(path))
    done = run_plumefleet("plume", "--scenario", str(path), "--at", "1,0,-20", timeout=60)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and needle in done.stderr


def test_built_in_unsteady_scenario_prints_loads_and_round_trips(tmp_path):
    done = run_plumefleet("scenario", "unsteady", timeout=60)
    assert done.returncode == 0
    (tmp_path / "u.toml").write_text(done.stdout)
    copied, built_in = load_scenario(str(tmp_path / "u.toml")), load_scenario("unsteady")
    assert copied.plume == built_in.plume and copied.sensor == built_in.sensor
    assert parse_scenario(scenario_to_dict(built_in), "x").plume == built_in.plume
    plume = plume_from_section(built_in.plume)
    assert isinstance(plume, FilamentPlume) and plume.seed == 0 and plume.reflection
    # the paper scenario's dump has no filament keys: old files and dumps keep working
    assert "release_rate_hz" not in scenario_to_dict(load_scenario("paper"))["plume"]
    truth, value = plume.true_maximum(built_in.search.min_ned, built_in.search.max_ned)
    assert truth == pytest.approx((10.0, 0.0, -20.0), abs=1e-3)  # symmetric about y 0, z H
    peak, _, _, _ = taylor_plume(10.0, 1.0, 3.0, 20.0, 1.0)
    assert value == pytest.approx(peak, rel=0.05)  # 10 m is not yet a slender plume
    # `plumefleet plume`: the time average, or the field at --time
    for extra, expected in (
        ((), value),
        (("--time", "33.3"), plume.concentration(10.0, 0.0, -20.0, 33.3)),
    ):
        done = run_plumefleet("plume", "--scenario", "unsteady", "--at", "10,0,-20", *extra)
        assert done.returncode == 0 and float(done.stdout) == pytest.approx(expected, rel=1e-6)


def test_sensor_lag_follows_one_minus_exp_and_the_threshold_reports_zero():
    plume = GaussianPlume()
    c = plume.concentration(1.0, 0.0, -20.0)
    tau = 0.8
    sensor = GasSensor(plume, response_s=tau)
    assert sensor.read(-5.0, 0.0, -20.0, 0.0) == 0.0  # clean air since switch-on
    sensor.read(1.0, 0.0, -20.0, 1e-9)  # into the plume: a step at t = 0
    for k in range(1, 21):
        t = 0.2 * k
        assert sensor.read(1.0, 0.0, -20.0, t) == pytest.approx(c * (1 - math.exp(-t / tau)), 1e-6)
    assert GasSensor(plume).read(1.0, 0.0, -20.0, 0.0) == pytest.approx(c, rel=1e-12)  # no lag
    # irregular reading intervals: the same curve (the lag is exact for a steady input)
    irregular = GasSensor(plume, response_s=tau)
    irregular.read(-5.0, 0.0, -20.0, 0.0)
    irregular.read(1.0, 0.0, -20.0, 1e-9)
    for t in (0.05, 0.37, 0.4, 1.9, 2.0, 4.4):
        got = irregular.read(1.0, 0.0, -20.0, t)
        assert got == pytest.approx(c * (1 - math.exp(-t / tau)), 1e-6)
    edge = plume.concentration(1.0, 60.0, -20.0)  # exp(-2) of the peak: 2.39e-4
    assert GasSensor(plume, threshold=2.5e-4).read(1.0, 60.0, -20.0, 0.0) == 0.0
    assert GasSensor(plume, threshold=2.3e-4).read(1.0, 60.0, -20.0, 0.0) == pytest.approx(edge)


def test_rerun_draws_the_filaments_live_from_the_scenario(tmp_path):
    scenario = load_scenario("unsteady")
    rrd = tmp_path / "f.rrd"
    rec = rr.RecordingStream("plumefleet-test", recording_id="filaments")
    rec.set_sinks(rr.FileSink(str(rrd)))
    events: queue.Queue = queue.Queue()
    events.put([("scenario", {"scenario": scenario_to_dict(scenario), "source": "unsteady"})])
    state = {"velocity_ned": [0, 0, 0], "attitude_rpy": [0, 0, 0], "armed": True, "mode": 4,
             "concentration": 0.0, "battery": None, "rotor_speeds": [300.0] * 4}  # fmt: skip
    for step in range(101):  # 10 s of two drones at 10 Hz, drone 2's clock 0.05 s behind
        for sysid, lag in ((1, 0.0), (2, 0.05)):
            t = max(0.0, step * 0.1 - lag)
            events.put([("vehicle", {**state, "sysid": sysid, "t": t,
                                     "position_ned": [10.0, 2.0 * sysid, -20.0]})])  # fmt: skip
    events.put(None)
    log_batches(iter(events.get, None), RerunLogger(rec))
    rec.flush()
    rec.set_sinks()
    rows = read_recording(rrd).rows["/world/filaments"]
    times = [r["sim_time"] for r in rows]
    assert times == pytest.approx(np.arange(0.0, 10.01, 1.0 / FILAMENT_RATE_HZ), abs=1e-6)
    plume = plume_from_section(scenario.plume)
    for row in rows[::5]:
        centres, sigmas = plume.filaments(row["sim_time"])
        np.testing.assert_allclose(row["Points3D:positions"], centres, atol=1e-4)
        np.testing.assert_allclose(row["Points3D:radii"], 0.5 * sigmas, rtol=1e-6)


def test_a_hovering_sitl_vehicle_streams_readings_that_follow_the_filament_field(tmp_path):
    """One sitl process on the built-in unsteady scenario, hovering at (10, 0, -20), the
    time-averaged maximum: its PLUME readings change from one to the next, and they are the
    field this test computes at the reading's sim time, through the 0.5 s lag."""
    scenario = load_scenario("unsteady")
    extra = ["--scenario", "unsteady", "--spawn=10,0,0"]
    with sitl_and_gcs(tmp_path, speedup=4.0, extra=extra) as (_, gcs):
        gcs.connect()
        assert gcs.takeoff(20.0) is not None
        gcs.goto(10.0, 0.0, -20.0)
        # settle, then 20 sim s of readings (5 Hz)
        assert gcs.recv("LOCAL_POSITION_NED", 30.0,
                        lambda m: m.time_boot_ms > 0 and abs(m.z + 20) < 0.1
                        and abs(m.x - 10) < 0.1 and abs(m.y) < 0.1) is not None  # fmt: skip
        readings = []
        while len(readings) < 100:
            msg = gcs.recv("NAMED_VALUE_FLOAT", 10.0, lambda m: m.name.rstrip("\x00") == "PLUME")
            assert msg is not None, "the PLUME stream stopped"
            readings.append((msg.time_boot_ms / 1000.0, msg.value))
        position = gcs.position()
    assert position is not None and math.dist((position.x, position.y, position.z),
                                              (10.0, 0.0, -20.0)) < 0.3  # fmt: skip
    t = np.array([r[0] for r in readings])
    got = np.array([r[1] for r in readings])
    assert np.all(np.diff(t) > 0) and t[-1] - t[0] > 15.0
    assert got.min() > 0.0 and got.std() / got.mean() > 0.02  # unsteady, never below threshold
    plume = plume_from_section(scenario.plume)
    field = np.array([plume.concentration_at(np.array([10.0, 0.0, -20.0]), ti) for ti in t])
    tau = scenario.sensor.response_s
    expected = [got[0]]  # the sensor's first-order lag (exact for a linear input), from here
    for i in range(1, len(t)):
        a = math.exp(-(t[i] - t[i - 1]) / tau)
        ramp = (field[i] - field[i - 1]) * tau / (t[i] - t[i - 1]) * (1 - a)
        expected.append(field[i] + (expected[-1] - field[i - 1]) * a - ramp)
    expected = np.array(expected)
    assert np.corrcoef(got[5:], expected[5:])[0, 1] > 0.99  # measured: 0.99999
    np.testing.assert_allclose(got[5:], expected[5:], rtol=0.02)  # measured: 0.1 %


def test_the_ground_stations_model_sensor_reads_the_field_at_the_vehicles_sim_time():
    """``--sensor model``: each LOCAL_POSITION_NED is sampled at its own time_boot."""
    from gcs.link.clock import MissionClock
    from gcs.link.vehicle_link import VehicleLink
    from protocol.mavlink import mavlink as mav
    from protocol.mavlink import new_codec

    plume = plume_from_section(load_scenario("unsteady").plume)
    link = VehicleLink(1, None, ("127.0.0.1", 1), new_codec(255, 190), MissionClock(),
                       (0.0, 0.0, 0.0))  # fmt: skip
    link.sensor_model, link.sensor_rate_hz = plume, 5.0
    vehicle, ground = new_codec(1, 1), new_codec(255, 190)
    for k in range(100):  # 10 Hz positions, sampled at 5 Hz
        msg = mav.MAVLink_local_position_ned_message(30_000 + 100 * k, 10.0, 0.05 * k, -20.0,
                                                     0.0, 0.0, 0.0)  # fmt: skip
        link.handle(ground.parse_buffer(msg.pack(vehicle))[0])
    assert len(link.samples) >= 30
    for s in link.samples:
        expected = plume.concentration_at(np.array(s.position_ned), s.t)
        assert s.concentration == pytest.approx(float(expected), rel=1e-12)
    assert len({s.concentration for s in link.samples}) == len(link.samples)
