"""A fleet split across two network namespaces on this machine (issue 10 item 8): the sitl
processes in one, the ground station in the other, MAVLink over UDP through a veth pair
between them, as between two hosts on one LAN; and the same with the bus and the lockstep
clock through a zenoh router (``plumefleet router``), as docs/design.md "Two hosts" runs it.

The test makes everything itself and everything goes with it: ``unshare -rn`` (a user and a
network namespace, no root needed where user namespaces are allowed) holds the ground
station's side; inside it ``unshare -n`` holds the fleet's, and a veth pair joins the two
(10.77.0.1 for the ground station, 10.77.0.2 for the fleet; neither namespace has any other
link, so nothing leaves the machine). When the script ends its namespaces, the veth pair and
every process in them are gone. Skipped, naming the reason, where ``unshare``/``ip`` are
missing or user namespaces are not allowed. The router, its errors and the ``connect:`` form
are also checked on loopback, which needs no namespace.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import zenoh
from mavclient import ROOT, run_plumefleet, stop_process

from gcs.child_process import stop_process_group
from gcs.launcher import free_tcp_port
from gcs.live.zenoh_session import BusError, bus_config, open_session
from protocol.bus import joiner_config

DRONES = 3
GCS_IP, FLEET_IP = "10.77.0.1", "10.77.0.2"
BUS = f"tcp/{GCS_IP}:7447"  # the router's, on the ground station's host (its own namespace)
SPEEDUP = 4.0
CONTROL_PERIOD_S = 1.0 / 500.0  # the vehicle's controller (sitl/control/gains.py rate_hz)

# $1: out dir, $2: scenario; the python is the one running the tests. Makes the fleet's
# namespace and the veth pair; $fleet is the process holding the fleet's namespace.
SETUP = r"""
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
wait_for() {{  # wait_for FILE TEXT PID: up to 30 s for TEXT in FILE, while PID runs
  for i in $(seq 600); do
    grep -q "$2" "$1" 2>/dev/null && return 0
    kill -0 "$3" 2>/dev/null || break
    sleep 0.05
  done
  echo "no '$2' in $1"; cat "$1"; exit 1
}}
"""

# the vehicles in the fleet's namespace ({clock}: their clock options), the ground station
# here ({bus}: its bus and clock options), each vehicle's URL udpout to it
FLIGHT = r"""
urls=""
for i in $(seq {drones}); do
  port=$((14540 + i))
  nsenter -t $fleet -n "$py" -m sitl --sysid $i --mavlink udpin:{fleet_ip}:$port \
      --scenario "$scenario" --spawn=1,$((10 * i)),0 {clock} \
      --params "$out/params-$i.json" > "$out/sitl-$i.log" 2>&1 &
  children="$children $!"
  echo "$!" > "$out/sitl-$i.pid"
  urls="$urls --vehicle udpout:{fleet_ip}:$port"
done
readlink /proc/$$/ns/net > "$out/gcs.netns"
for i in $(seq 100); do  # nsenter enters the namespace a moment after it starts
  [ "$(readlink /proc/$(cat "$out/sitl-1.pid")/ns/net)" != "$(cat "$out/gcs.netns")" ] && break
  sleep 0.05
done
readlink /proc/$(cat "$out/sitl-1.pid")/ns/net > "$out/fleet.netns"
"$py" -m gcs $urls --scenario "$scenario" {bus} --rerun off \
    --out "$out" > "$out/gcs.out" 2> "$out/gcs.err" &
gcs=$!
children="$children $gcs"
{during}
wait $gcs || echo "gcs exit $?" >> "$out/gcs.err"
"""

# the router here, listening only on the veth's address; a bus watcher on the fleet's side
ROUTER = r"""
"$py" -m gcs.cli router --listen {endpoint} 2> "$out/router.err" &
router=$!
children="$children $router"
wait_for "$out/router.err" "^-- router: listening" $router
nsenter -t $fleet -n "$py" -c "$WATCHER" {endpoint} "$out/watched.json" > "$out/watcher.out" 2>&1 &
watcher=$!
children="$children $watcher"
wait_for "$out/watcher.out" "^subscribed" $watcher
"""
WATCHED = r"""
wait $watcher || echo "watcher exit $?" >> "$out/watcher.out"
"""
# in flight (lockstep rounds with every vehicle have run): the TCP sockets of either side
LISTENERS = r"""
wait_for "$out/gcs.err" "^-- mission: guided" $gcs
cat /proc/net/tcp /proc/net/tcp6 > "$out/gcs.tcp"
nsenter -t $fleet -n cat /proc/net/tcp /proc/net/tcp6 > "$out/fleet.tcp"
"""

# An outside subscriber, a zenoh client of the router (plain eclipse-zenoh): every grant
# and answer of the lockstep clock and the vehicles whose state the ground station put,
# until the mission's summary, which it then also asks the router for.
WATCHER = r"""
import json, sys, threading, zenoh
endpoint, result = sys.argv[1], sys.argv[2]
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("listen/endpoints", "[]")
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
grants, readies, states, done, lock = {}, [], {}, threading.Event(), threading.Lock()
def on(sample):
    key, doc = str(sample.key_expr), json.loads(sample.payload.to_bytes())
    with lock:
        if key.endswith("/clock/grant"):
            grants[doc["seq"]] = [doc["from_s"], doc["until_s"]]
        elif "/clock/ready/" in key and doc["seq"] is not None:
            readies.append([doc["sysid"], doc["seq"], doc["t_s"]])
        elif key.endswith("/state") and "/vehicle/" in key:
            states[doc["sysid"]] = states.get(doc["sysid"], 0) + 1
        elif key.endswith("/mission/summary"):
            done.set()
session = zenoh.open(conf)
sub = session.declare_subscriber("plumefleet/default/**", on)
print("subscribed", flush=True)
done.wait(120)
queried = [json.loads(r.ok.payload.to_bytes()) for r in
           session.get("plumefleet/default/mission/summary", timeout=5.0) if r.ok is not None]
with lock, open(result, "w") as f:
    json.dump({"grants": grants, "readies": readies, "states": states,
               "queried": queried}, f)
sub.undeclare()
session.close()
"""


def _tcp(proc_net_tcp: str, state: str) -> list[tuple[str, str]]:
    """(local, remote) ``IP:PORT`` of the sockets in ``state`` (``0A`` listening, ``01``
    established) in the text of /proc/net/tcp (IPv6 addresses show as ``[v6]``)."""

    def address(field: str) -> str:
        addr, port = field.split(":")
        raw = bytes.fromhex(addr)[::-1]  # an IPv4 address is one little-endian word
        return f"{'.'.join(map(str, raw)) if len(raw) == 4 else '[v6]'}:{int(port, 16)}"

    rows = [line.split() for line in proc_net_tcp.splitlines()]
    return [(address(r[1]), address(r[2])) for r in rows if len(r) > 3 and r[3] == state]


def _namespaces_or_skip() -> None:
    for tool in ("unshare", "nsenter", "ip"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} is not installed (util-linux / iproute2)")
    probe = subprocess.run(["unshare", "-rn", "ip", "link", "add", "pf-a", "type", "veth",
                            "peer", "name", "pf-b"], capture_output=True, text=True)  # fmt: skip
    if probe.returncode != 0:
        reason = (probe.stderr.strip().splitlines() or ["no output"])[-1]
        pytest.skip(f"cannot make a user + network namespace with a veth pair here: {reason}")


def _fly_split(tmp_path: Path, script: str, env: dict[str, str] | None = None) -> dict:
    """Run ``script`` (SETUP + ...) in a new user + network namespace; the summary.json."""
    _namespaces_or_skip()
    scenario = tmp_path / "short.toml"
    scenario.write_text('[pso]\nmax_iterations = 4\n[mission]\nfinal_action = "hold"\n')
    cmd = ["unshare", "-rn", "sh", "-c", script, "sh", str(tmp_path), str(scenario)]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)  # fmt: skip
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
    return summary


def _format(*parts: str, **fields: str) -> str:
    common = {"py": sys.executable, "gcs_ip": GCS_IP, "fleet_ip": FLEET_IP, "drones": DRONES}
    return "".join(part.format(**common, **fields) for part in parts)


def test_fleet_and_ground_station_in_two_network_namespaces(tmp_path):
    script = _format(SETUP, FLIGHT, clock=f"--speedup {SPEEDUP}",
                     bus=f"--speedup {SPEEDUP} --zenoh off", during="")  # fmt: skip
    _fly_split(tmp_path, script)


def test_bus_and_lockstep_clock_through_a_zenoh_router_across_namespaces(tmp_path):
    # the ground station and the vehicles both connect to the router; neither listens
    script = _format(SETUP, ROUTER, FLIGHT, WATCHED, endpoint=BUS, during=LISTENERS,
                     clock=f"--lockstep --zenoh {BUS}",
                     bus=f"--lockstep --speedup max --zenoh connect:{BUS}")  # fmt: skip
    summary = _fly_split(tmp_path, script, env={**os.environ, "WATCHER": WATCHER})
    # in flight the router's was the only listening TCP socket on either side, and every
    # vehicle's clock and the watcher had their own connection to it across the veth
    gcs_tcp, fleet_tcp = (tmp_path / "gcs.tcp").read_text(), (tmp_path / "fleet.tcp").read_text()
    assert [local for local, _ in _tcp(gcs_tcp, "0A")] == [f"{GCS_IP}:7447"]
    assert _tcp(fleet_tcp, "0A") == []
    to_router = [remote for _, remote in _tcp(fleet_tcp, "01")]
    assert to_router == [f"{GCS_IP}:7447"] * (DRONES + 1)
    clock = summary["clock"]
    assert clock["lockstep"] and clock["joins"] == DRONES
    assert clock["drops"] == 0 and clock["lost_messages"] == 0
    assert clock["skew_max_s"] <= CONTROL_PERIOD_S

    # what a subscriber on the fleet's side of the veth saw through the router
    watched = json.loads((tmp_path / "watched.json").read_text())
    assert sorted(watched["states"]) == [str(i) for i in range(1, DRONES + 1)]
    assert [q["iterations"] for q in watched["queried"]] == [summary["iterations"]]
    grants = {int(seq): span for seq, span in watched["grants"].items()}
    seqs = sorted(grants)
    assert seqs == list(range(1, seqs[-1] + 1))  # every round's grant crossed, none skipped
    assert len(seqs) >= clock["rounds"] > 50
    spans = [grants[seq] for seq in seqs]
    assert all(a[1] == b[0] for a, b in itertools.pairwise(spans))  # back to back
    steps = [(until_s - from_s) / clock["step_s"] for from_s, until_s in spans]
    odd = [n for n in steps if round(n) < 1 or abs(n - round(n)) > 1e-6]
    assert not odd, odd  # each grant is a whole number of steps
    t_end = summary["sim_time_s"]  # the mission ended inside a round the fleet was granted
    assert any(from_s - 1e-9 <= t_end <= until_s + 1e-9 for from_s, until_s in spans)
    by_seq: dict[int, dict[int, float]] = {}
    for sysid, seq, t_s in watched["readies"]:
        assert t_s == pytest.approx(grants[seq][1], abs=1e-9)  # each stepped to the round's end
        by_seq.setdefault(seq, {})[sysid] = t_s
    full = [list(ts.values()) for ts in by_seq.values() if len(ts) == DRONES]
    assert len(full) >= clock["rounds"] - 1  # every vehicle answered (nearly) every round
    assert max(max(ts) - min(ts) for ts in full) <= CONTROL_PERIOD_S  # the sims in step


def test_router_command_and_the_connect_form_on_loopback():
    """``plumefleet router`` and ``--zenoh connect:``, without namespaces: bad input is one
    line and exit 2; a ground station (connect:), a vehicle's clock (a client) and a viewer
    (a peer) meet through the router, which stops on SIGTERM with exit 0."""
    bad = run_plumefleet("router", "--listen", "tcp/127.0.0.1:70000")
    assert bad.returncode == 2
    assert bad.stderr.splitlines() == ["plumefleet router: error: --listen "
                                       "tcp/127.0.0.1:70000: port must be 1-65535"]  # fmt: skip
    with pytest.raises(BusError, match="expected tcp/HOST:PORT"):
        bus_config("connect:udp:127.0.0.1", "listen")
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    conf = json.loads(str(bus_config(f"connect:{endpoint}", "listen")))
    assert conf["mode"] == "client" and conf["scouting"]["multicast"]["enabled"] is False
    assert conf["listen"]["endpoints"] == [] and conf["connect"]["endpoints"] == [endpoint]

    router = subprocess.Popen([sys.executable, "-m", "gcs.cli", "router", "--listen", endpoint],
                              cwd=ROOT, stderr=subprocess.PIPE, text=True)  # fmt: skip
    sessions = []
    try:
        assert router.stderr.readline().startswith(f"-- router: listening on {endpoint} ")
        taken = run_plumefleet("router", "--listen", endpoint)
        assert taken.returncode == 2 and "port is taken" in taken.stderr, taken.stderr
        gcs = open_session(f"connect:{endpoint}", "listen")
        viewer = open_session(endpoint, "connect")
        vehicle_conf = zenoh.Config()
        for key, value in joiner_config(endpoint).items():
            vehicle_conf.insert_json5(key, value)
        vehicle = zenoh.open(vehicle_conf)
        sessions += [gcs, viewer, vehicle]
        # who must hear what: the vehicle the grants, the ground station the answers, the
        # viewer everything (a peer: the router forwards its clients' messages to it)
        wants = {"vehicle": (vehicle, "clock/grant"), "gcs": (gcs, "clock/ready/*"),
                 "viewer": (viewer, "**")}  # fmt: skip
        got = {name: threading.Event() for name in wants}
        subs = [session.declare_subscriber(f"plumefleet/t/{key}", lambda _, e=got[name]: e.set())
                for name, (session, key) in wants.items()]  # fmt: skip
        for _ in range(100):  # until the subscriptions have reached the router
            gcs.put("plumefleet/t/clock/grant", b"{}")
            vehicle.put("plumefleet/t/clock/ready/1", b"{}")
            if all(event.wait(0.1) for event in got.values()):
                break
        assert [name for name, event in got.items() if not event.is_set()] == []
        for sub in subs:
            sub.undeclare()
        router.send_signal(signal.SIGTERM)
        assert router.wait(timeout=30) == 0
    finally:
        for session in sessions:
            session.close()
        stop_process(router)
