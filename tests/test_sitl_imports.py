"""A vehicle process imports only what a vehicle needs: never the ground station, the viewer
or the bus (zenoh comes in with ``--lockstep`` only)."""

import subprocess
import sys

from mavclient import ROOT, Gcs, free_udp_port, stop_process

FORBIDDEN = ("gcs", "rerun", "zenoh", "matplotlib")


def imported_packages(importtime_log: str) -> set[str]:
    """Top-level package names from ``python -X importtime`` lines (``... | name``)."""
    names = set()
    for line in importtime_log.splitlines():
        if line.startswith("import time:") and "|" in line:
            names.add(line.rsplit("|", 1)[1].strip().split(".")[0])
    return names


def test_a_flying_vehicle_never_imports_the_ground_station_the_viewer_or_zenoh(tmp_path):
    port = free_udp_port()
    log = tmp_path / "sitl.log"
    cmd = [sys.executable, "-X", "importtime", "-m", "sitl", "--sysid", "7",
           "--mavlink", f"udpin:127.0.0.1:{port}", "--speedup", "5",
           "--params", str(tmp_path / "p.json")]  # fmt: skip
    with log.open("w") as out:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
        gcs = Gcs(port)
        try:
            gcs.connect()
            assert gcs.takeoff(3.0) is not None  # modes, arming, the controller: all loaded
        finally:
            gcs.close()
            stop_process(proc)
    names = imported_packages(log.read_text())
    assert {"sitl", "protocol", "pymavlink"} <= names  # the parse sees the imports at all
    assert not names & set(FORBIDDEN), sorted(names & set(FORBIDDEN))
