"""A stand-alone bus subscriber for the tests: plain eclipse-zenoh, no plumefleet imports.

Usage: python bus_subscriber.py ENDPOINT RESULT.json TIMEOUT_S

Connects to ENDPOINT (peer mode, multicast scouting off), records which vehicles sent
state and every key seen, waits for the mission summary to be put, then asks the
``mission/summary`` queryable for it (and ``mission/scenario``'s, when it connected after the
scenario was put) and writes everything to RESULT.json.
"""

import json
import sys
import threading
import time

import zenoh

endpoint, result_path, timeout_s = sys.argv[1], sys.argv[2], float(sys.argv[3])
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("listen/endpoints", "[]")
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("connect/exit_on_failure", "false")
conf.insert_json5("connect/retry", '{"period_init_ms": 200, "period_max_ms": 1000}')

states: dict[str, int] = {}
keys: dict[str, int] = {}
fleet: list[str] = []
summary_put = threading.Event()
lock = threading.Lock()


def on_sample(sample: zenoh.Sample) -> None:
    key = str(sample.key_expr)
    doc = json.loads(sample.payload.to_string())
    with lock:
        keys[key.split("/", 2)[2]] = keys.get(key.split("/", 2)[2], 0) + 1
        if key.endswith("/state") and "/vehicle/" in key:
            states[str(doc["sysid"])] = states.get(str(doc["sysid"]), 0) + 1
            assert doc["version"] == 1
        if key.endswith("mission/summary"):
            fleet.append(key.split("/")[1])
            summary_put.set()


session = zenoh.open(conf)
sub = session.declare_subscriber("plumefleet/**", on_sample)
print("subscribed", flush=True)
queried = None
if summary_put.wait(timeout_s):
    for reply in session.get(f"plumefleet/{fleet[0]}/mission/summary", timeout=5.0):
        if reply.ok is not None:
            queried = json.loads(reply.ok.payload.to_string())
scenario_queried = None  # a subscriber that connected after the scenario's put asks for it
if "mission/scenario" not in keys and fleet:
    for reply in session.get(f"plumefleet/{fleet[0]}/mission/scenario", timeout=5.0):
        if reply.ok is not None:
            scenario_queried = json.loads(reply.ok.payload.to_string())
with lock:
    result = {
        "states": states,
        "keys": keys,
        "queried_summary": queried,
        "queried_scenario": scenario_queried,
    }
with open(result_path, "w") as f:
    json.dump(result, f)
session.close()
time.sleep(0.1)
