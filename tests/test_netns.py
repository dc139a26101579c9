"""A fleet split across two network namespaces on this machine (issue 10 item 8): the sitl
processes in one, the ground station in the other, MAVLink over UDP through a veth pair
between them, as between two hosts on one LAN.

The test makes everything itself and everything goes with it: ``unshare -rn`` (a user and a
network namespace, no root needed where user namespaces are allowed) holds the ground
station's side; inside it ``unshare -n`` holds the fleet's, and a veth pair joins the two
(10.77.0.1 for the ground station, 10.77.0.2 for the fleet; neither namespace has any other
link, so nothing leaves the machine). When the script ends its namespaces, the veth pair and
every process in them are gone. Skipped, naming the reason, where ``unshare``/``ip`` are
missing or user namespaces are not allowed.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from gcs.child_process import stop_process_group

DRONES = 3
GCS_IP, FLEET_IP = "10.77.0.1", "10.77.0.2"
SPEEDUP = 4.0

# $1: out dir, $2: scenario; the python is the one running the tests
SCRIPT = r"""
set -eu
out=$1; scenario=$2; py={py}
ip link set lo up
unshare -n sleep 600 > /dev/null 2>&1 &   # the fleet's namespace, held by this process
fleet=$!
children=$fleet
trap 'kill $children 2>/dev/null || true' EXIT
for i in $(seq 100); do
  [ "$(readlink /proc/$fleet/ns/net)" != "$(readlink /proc/$$/ns/net)" ] && break
  sleep 0.05
done
ip link add pf-gcs type veth peer name pf-fleet
ip link set pf-fleet netns $fleet
ip addr add {gcs_ip}/24 dev pf-gcs
ip link set pf-gcs up
nsenter -t $fleet -n sh -c 'ip link set lo up; ip addr add {fleet_ip}/24 dev pf-fleet;
                            ip link set pf-fleet up'
urls=""
for i in $(seq {drones}); do
  port=$((14540 + i))
  nsenter -t $fleet -n "$py" -m sitl --sysid $i --mavlink udpin:{fleet_ip}:$port \
      --scenario "$scenario" --spawn=1,$((10 * i)),0 --speedup {speedup} \
      --params "$out/params-$i.json" > "$out/sitl-$i.log" 2>&1 &
  children="$children $!"
  echo "$!" > "$out/sitl-$i.pid"
  urls="$urls --vehicle udpout:{fleet_ip}:$port"
done
readlink /proc/$$/ns/net > "$out/gcs.netns"
readlink /proc/$(cat "$out/sitl-1.pid")/ns/net > "$out/fleet.netns"
"$py" -m gcs $urls --scenario "$scenario" --speedup {speedup} --rerun off --zenoh off \
    --out "$out" > "$out/gcs.out" 2> "$out/gcs.err" || echo "gcs exit $?" >> "$out/gcs.err"
"""


def _namespaces_or_skip() -> None:
    for tool in ("unshare", "nsenter", "ip"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} is not installed (util-linux / iproute2)")
    probe = subprocess.run(["unshare", "-rn", "ip", "link", "add", "pf-a", "type", "veth",
                            "peer", "name", "pf-b"], capture_output=True, text=True)  # fmt: skip
    if probe.returncode != 0:
        reason = (probe.stderr.strip().splitlines() or ["no output"])[-1]
        pytest.skip(f"cannot make a user + network namespace with a veth pair here: {reason}")


def test_fleet_and_ground_station_in_two_network_namespaces(tmp_path):
    _namespaces_or_skip()
    scenario = tmp_path / "short.toml"
    scenario.write_text('[pso]\nmax_iterations = 4\n[mission]\nfinal_action = "hold"\n')
    script = SCRIPT.format(py=sys.executable, gcs_ip=GCS_IP, fleet_ip=FLEET_IP,
                           drones=DRONES, speedup=SPEEDUP)  # fmt: skip
    cmd = ["unshare", "-rn", "sh", "-c", script, "sh", str(tmp_path), str(scenario)]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)  # fmt: skip
    try:
        output, _ = proc.communicate(timeout=300)
    finally:
        stop_process_group(proc)
    assert proc.returncode == 0, output
    gcs_ns = (tmp_path / "gcs.netns").read_text().strip()
    fleet_ns = (tmp_path / "fleet.netns").read_text().strip()
    assert gcs_ns != fleet_ns  # the vehicles really were in the other namespace
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["failure"] is None, (tmp_path / "gcs.err").read_text()[-2000:]
    assert summary["iterations"] == 4
    assert sorted(summary["vehicles"]) == [str(i) for i in range(1, DRONES + 1)]
    assert all(v["samples"] > 0 for v in summary["vehicles"].values())  # gas readings came
