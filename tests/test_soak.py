"""The soak benchmark's short version (issue 11 item 11): one fleet flying back-to-back missions
with a new source each time for two minutes of wall time (benchmarks/soak.py; the 30-minute,
24-drone figures are in docs/faults-and-security.md, "Soak")."""

import json
import subprocess
import sys

import pytest
from mavclient import ROOT


@pytest.mark.timeout(900)
def test_back_to_back_missions_on_one_fleet(tmp_path):
    result = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "soak.py"), "--drones", "4", "--minutes", "2",
         "--speedup", "5", "--out", str(tmp_path)],
        cwd=ROOT, capture_output=True, text=True, timeout=800)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout)
    missions = report["missions"]
    assert missions["started"] >= 2, report
    assert missions["completed"] == missions["started"], (missions, result.stderr[-3000:])
    assert missions["error_m"]["max"] <= 0.5, missions
    # every vehicle heart-beat throughout, missions and the pauses between them alike
    beats = report["heartbeat_gap_wall_s"]
    assert beats["vehicles_heard"] == 4 and beats["max"] < 5.0, beats
    # the vehicles' memory does not grow with missions flown (the first mission is the baseline)
    assert report["sitl_rss_mb"]["growth_max"] < 8.0, report["sitl_rss_mb"]
    # every mission a different source: the true maxima differ
    maxima = {tuple(json.loads((tmp_path / f"mission-{k}" / "summary.json").read_text())
                    ["true_max_position_ned"]) for k in range(missions["started"])}  # fmt: skip
    assert len(maxima) == missions["started"]
