"""The fleet bus across machines, secured by zenoh's own TLS and access control (issue 11 item
10), on loopback: the documented configs (docs/zenoh-tls/) with certificates the test makes with
the documented script. A viewer with the right certificate follows the whole mission; a peer with
a certificate from the same CA but another name receives nothing (access control); a peer with
no certificate, or speaking plain TCP, never gets a session."""

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mavclient import ROOT, TWO_DRONES, stop_process

from gcs.launcher import free_tcp_port

TLS_DOCS = ROOT / "docs" / "zenoh-tls"
# a peer that counts what it receives on plumefleet/** and prints the count every 0.5 s
COUNTER = """
import sys, time, zenoh
conf = zenoh.Config.from_file(sys.argv[1]) if sys.argv[1].endswith(".json5") else None
if conf is None:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", '["' + sys.argv[1] + '"]')
    conf.insert_json5("connect/exit_on_failure", "false")
got = []
session = zenoh.open(conf)
session.declare_subscriber("plumefleet/**", lambda s: got.append(str(s.key_expr)))
while True:
    print(len(got), flush=True)
    time.sleep(0.5)
"""

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")


def _config(template: str, certs: Path, port: int, out: Path, name: str | None = None) -> Path:
    """A documented config with the test's certificate directory and port (and, for ``name``,
    another certificate than the viewer's)."""
    text = (TLS_DOCS / template).read_text()
    text = text.replace('"certs/', f'"{certs}/').replace(":7448", f":{port}")
    if name:
        text = text.replace("plumefleet-viewer.", f"{name}.")
    out.write_text(text)
    return out


def _last_count(proc: subprocess.Popen) -> int:
    stop_process(proc)
    lines = proc.stdout.read().split()
    return int(lines[-1]) if lines else -1


def test_a_tls_bus_admits_only_the_named_viewer(tmp_path):
    certs = tmp_path / "certs"
    made = subprocess.run(["bash", str(TLS_DOCS / "make-certs.sh"), str(certs), "plumefleet-gcs",
                           "plumefleet-viewer", "intruder"], capture_output=True, text=True,
                          timeout=60)  # fmt: skip
    assert made.returncode == 0, made.stderr
    assert (certs / "plumefleet-gcs.key").stat().st_mode & 0o077 == 0  # keys owner-only
    port = free_tcp_port()
    gcs_conf = _config("gcs.json5", certs, port, tmp_path / "gcs.json5")
    viewer_conf = _config("viewer.json5", certs, port, tmp_path / "viewer.json5")
    intruder_conf = _config("viewer.json5", certs, port, tmp_path / "intruder.json5", "intruder")
    # a peer whose certificate no CA of ours signed: its own self-signed one
    stranger = tmp_path / "stranger"
    subprocess.run(["bash", str(TLS_DOCS / "make-certs.sh"), str(stranger), "plumefleet-viewer"],
                   capture_output=True, check=True, timeout=60)  # fmt: skip
    stranger_conf = _config("viewer.json5", stranger, port, tmp_path / "stranger.json5")
    scenario = tmp_path / "two.toml"
    scenario.write_text(TWO_DRONES)
    specs = {"intruder": str(intruder_conf), "stranger": str(stranger_conf),
             "plain tcp": f"tcp/127.0.0.1:{port}"}  # fmt: skip
    peers = {who: subprocess.Popen([sys.executable, "-c", COUNTER, spec], stdout=subprocess.PIPE,
                                   stderr=subprocess.DEVNULL, text=True)
             for who, spec in specs.items()}  # fmt: skip
    view = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "view", "--zenoh", str(viewer_conf), "--rerun",
         f"save:{tmp_path / 'view.rrd'}", "--out", str(tmp_path / "view")],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        run = subprocess.run(
            [sys.executable, "-m", "gcs.cli", "run", "--drones", "2", "--scenario", str(scenario),
             "--speedup", "10", "--zenoh", str(gcs_conf), "--rerun", "off",
             "--out", str(tmp_path / "out")],
            cwd=ROOT, capture_output=True, text=True, timeout=400)  # fmt: skip
        view_out, view_err = view.communicate(timeout=90)
        time.sleep(1.0)  # what the peers received is printed every 0.5 s
    finally:
        stop_process(view)
        counts = {who: _last_count(p) for who, p in peers.items()}
    assert run.returncode == 0, run.stderr[-3000:]
    # the named viewer followed the mission to its summary
    assert view.returncode == 0, (view_out + view_err)[-3000:]
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["converged"] is True
    assert "mission converged: True" in view_out, view_out + view_err[-2000:]
    assert (tmp_path / "view" / "recording.rrd").stat().st_size > 10_000
    # everyone else: nothing at all (each peer printed a count, so each ran the whole time)
    assert counts == {"intruder": 0, "stranger": 0, "plain tcp": 0}, counts
