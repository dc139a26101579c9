"""The parameter store: checks, and what the file keeps across restarts."""

import json

import pytest

from sitl.autopilot import ParamError, ParamStore


def test_a_user_change_survives_a_restart_but_scenario_values_do_not_pin_later_runs(tmp_path):
    path = tmp_path / "params.json"
    first = ParamStore(path, {"SIM_NOISE_REL": 0.05})  # this run's scenario: 5 % noise
    first.set("PSC_KP", 1.5)
    assert json.loads(path.read_text()) == {"PSC_KP": 1.5}
    second = ParamStore(path, {"SIM_NOISE_REL": 0.0})  # the next run's scenario: none
    assert second["PSC_KP"] == 1.5
    assert second["SIM_NOISE_REL"] == 0.0
    second.set("SIM_NOISE_REL", 0.02)  # set by hand: now it sticks
    assert ParamStore(path, {"SIM_NOISE_REL": 0.0})["SIM_NOISE_REL"] == 0.02


def test_bad_values_in_the_file_are_reported_not_fatal(tmp_path):
    path = tmp_path / "params.json"
    path.write_text(json.dumps({"PSC_KP": "fast", "NO_SUCH": 1, "SYSID_THISMAV": 9, "PSC_KD": 0.8}))
    store = ParamStore(path, {"SYSID_THISMAV": 3})
    assert store["PSC_KD"] == 0.8 and store["PSC_KP"] == 2.0 and store["SYSID_THISMAV"] == 3
    assert len(store.load_problems) == 3
    (tmp_path / "junk.json").write_text("{not json")
    assert ParamStore(tmp_path / "junk.json").load_problems


def test_checks_refuse_with_a_reason():
    store = ParamStore(None)
    with pytest.raises(ParamError, match="outside"):
        store.set("FENCE_RADIUS", 1.0)
    # an integer parameter stores a fraction as ArduPilot's AP_Param::set_float does
    assert store.set("FENCE_ENABLE", 0.5) == 0.0
    assert store.set("ANGLE_MAX", 2999.995) == 3000.0
    with pytest.raises(ParamError, match="not finite"):
        store.set("PSC_KP", float("nan"))
    with pytest.raises(ParamError, match="unknown"):
        store.set("NOPE", 1.0)
    # the physics rate: a whole multiple of the controller's 500 Hz
    assert store.set("SIM_RATE_HZ", 1500) == 1500.0
    with pytest.raises(ParamError, match="not a whole multiple of 500"):
        store.set("SIM_RATE_HZ", 1200)


def test_fs_gcs_enable_takes_arducopters_0_to_7_and_defaults_to_0_only_when_stock(tmp_path):
    store = ParamStore(None)
    assert store["FS_GCS_ENABLE"] == 5.0 and store["FS_OPTIONS"] == 16.0
    assert store.set("FS_GCS_ENABLE", 7) == 7.0
    for value in (8, -1):
        with pytest.raises(ParamError, match=r"outside \[0, 7\]"):
            store.set("FS_GCS_ENABLE", value)
    assert ParamStore(None, stock=True)["FS_GCS_ENABLE"] == 0.0
    # a user's PARAM_SET still wins over the stock default at the next boot
    path = tmp_path / "params.json"
    ParamStore(path, stock=True).set("FS_GCS_ENABLE", 7)
    assert ParamStore(path, stock=True)["FS_GCS_ENABLE"] == 7.0
