"""Soak: one fleet of sitl processes flying back-to-back missions for a long time (issue 11).

The vehicles start once and stay up; each mission is a new ``plumefleet gcs`` process on the
same vehicles with the source moved (seeded: a new crosswind offset and stack height each
time), flown with ``--sensor model`` (the vehicles' own gas sensors read the plume they were
started with, so the GCS evaluates the moved one). Between missions the vehicles sit landed and
disarmed. A passive monitor, a second MAVLink peer on every vehicle's port, records each HEARTBEAT
as it arrives (raw frame headers, no decoding) for the gaps. Prints one JSON document:

- ``missions``: started, completed (exit 0, converged), failed, error_m (median, max), each
  mission's wall time and GCS tick lateness (max of p99, max of max);
- ``heartbeat_gap_wall_s``: the largest gap between two heartbeats of any vehicle, and per vehicle;
- ``sitl_rss_mb``: each vehicle's resident memory after the first mission and at the end, and the
  largest growth; ``gcs_peak_rss_mb``: each mission's GCS peak (VmHWM) in start order.

Usage: ``python benchmarks/soak.py [--drones 24] [--minutes 30] [--speedup 1] [--out DIR]``.
Progress goes to stderr, a line per mission.
"""

from __future__ import annotations

import argparse
import json
import select
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gcs.launcher import SitlFleet  # noqa: E402
from gcs.search.starts import start_positions  # noqa: E402
from protocol.mavlink import frames_of, new_codec  # noqa: E402
from protocol.mavlink import mavlink as mav  # noqa: E402
from protocol.scenario import load_scenario  # noqa: E402

# benchmarks/run_all.py: RESULTS.md's figures, (label, path into the JSON)
HEADLINE = [
    ("drones", "drones"),
    ("minutes", "minutes"),
    ("missions started", "missions.started"),
    ("missions converged and landed", "missions.completed"),
    ("error of the estimate, median, m", "missions.error_m.median"),
    ("error of the estimate, max, m", "missions.error_m.max"),
    ("GCS tick lateness p99, worst mission, ms", "missions.tick_p99_ms_max"),
    ("GCS longest tick delay, ms", "missions.tick_max_ms"),
    ("longest heartbeat gap, wall s", "heartbeat_gap_wall_s.max"),
    ("a vehicle's memory growth, max, MB", "sitl_rss_mb.growth_max"),
]
MONITOR_SYSID = 250  # not SYSID_MYGCS: the monitor's heartbeats never feed a GCS failsafe
MISSION_WALL_LIMIT_S = 900.0


def mission_scenario(path: Path, rng: np.random.Generator) -> Path:
    """The paper scenario with its source moved: crosswind -40..40 m, stack 15..45 m."""
    east, height = rng.uniform(-40.0, 40.0), rng.uniform(15.0, 45.0)
    path.write_text(f"[plume]\nsource_ned = [0.0, {east:.2f}, 0.0]\nstack_height = {height:.2f}\n")
    return path


class HeartbeatMonitor:
    """A second peer on each vehicle's port: sends a heartbeat a second, notes the arrival of
    every HEARTBEAT frame of every datagram (MAVLink 2 header: sysid byte 5, message id bytes
    7-9)."""

    def __init__(self, ports: list[int]) -> None:
        self.ports = ports
        self.socks = []
        for _ in ports:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            self.socks.append(s)
        codec = new_codec(MONITOR_SYSID, mav.MAV_COMP_ID_MISSIONPLANNER)
        self._beat = mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
        ).pack(codec)
        self.last: dict[int, float] = {}
        self.gaps: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_beat = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_beat:
                next_beat = now + 1.0
                for s, port in zip(self.socks, self.ports, strict=True):
                    s.sendto(self._beat, ("127.0.0.1", port))
            ready, _, _ = select.select(self.socks, [], [], 0.2)
            now = time.monotonic()
            for s in ready:
                while True:
                    try:
                        data = s.recv(65535)
                    except BlockingIOError:
                        break
                    for f in frames_of(data):  # a vehicle packs a batch's frames into one
                        if len(f) > 10 and f[0] == 0xFD and f[7:10] == b"\0\0\0":
                            self._heard(f[5], now)

    def _heard(self, sysid: int, now: float) -> None:
        if sysid in self.last:
            self.gaps[sysid] = max(self.gaps.get(sysid, 0.0), now - self.last[sysid])
        self.last[sysid] = now

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for s in self.socks:
            s.close()


def status_mb(pid: int, field: str) -> float | None:
    """VmRSS or VmHWM of a process in MB, None once it has gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def fly_mission(urls: list[str], scenario: Path, out: Path, speedup: float, drones: int):
    """One ``plumefleet gcs`` mission; (exit code, summary or None, peak RSS MB)."""
    cmd = [sys.executable, "-m", "gcs.cli", "gcs", *(a for u in urls for a in ("--vehicle", u)),
           "--vehicles", str(drones), "--scenario", str(scenario), "--speedup", str(speedup),
           "--sensor", "model", "--rerun", "off", "--zenoh", "off", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    peak = 0.0
    end = time.monotonic() + MISSION_WALL_LIMIT_S
    while proc.poll() is None and time.monotonic() < end:
        peak = max(peak, status_mb(proc.pid, "VmHWM") or 0.0)
        time.sleep(0.5)
    if proc.poll() is None:
        proc.kill()
    code = proc.wait()
    path = out / "summary.json"
    return code, (json.loads(path.read_text()) if path.exists() else None), peak


def soak(drones: int, minutes: float, speedup: float, out: Path, seed: int) -> dict:
    """Fly missions back to back for ``minutes`` of wall time; the figures (module docstring)."""
    rng = np.random.default_rng(seed)
    first = mission_scenario(out / "mission-0.toml", rng)
    fleet = SitlFleet(str(first), out / "fleet", speedup, seed)
    urls = fleet.start(start_positions(load_scenario(str(first)), drones, seed))
    monitor = HeartbeatMonitor(fleet.ports)
    heard_by = time.monotonic() + 60.0
    while len(monitor.last) < drones and time.monotonic() < heard_by:
        if (why := fleet.exited()) is not None:
            monitor.close()
            fleet.stop()
            raise SystemExit(f"soak: {why}")
        time.sleep(0.1)
    rss_after_first: dict[int, float] = {}
    results = []
    start = time.monotonic()
    try:
        while not results or time.monotonic() - start < minutes * 60.0:
            k = len(results)
            scenario = first if k == 0 else mission_scenario(out / f"mission-{k}.toml", rng)
            t0 = time.monotonic()
            code, summary, peak = fly_mission(urls, scenario, out / f"mission-{k}", speedup,
                                              drones)  # fmt: skip
            ok = code == 0 and summary is not None and summary.get("converged") is True
            late = (summary or {}).get("gcs_tick_late_ms") or {}
            results.append({
                "exit": code, "converged": ok, "wall_s": time.monotonic() - t0,
                "error_m": (summary or {}).get("error_m"), "gcs_peak_rss_mb": peak,
                "tick_p99_ms": late.get("p99"), "tick_max_ms": late.get("max"),
            })  # fmt: skip
            if k == 0:
                rss_after_first = {i + 1: status_mb(p.pid, "VmRSS") for i, p in
                                   enumerate(fleet.procs)}  # fmt: skip
            if (why := fleet.exited()) is not None:
                results[-1]["fleet"] = why
                break
            r = results[-1]
            print(f"soak: mission {k} exit {code} converged {ok} error {r['error_m']} m "
                  f"in {r['wall_s']:.0f} s; {time.monotonic() - start:.0f} of "
                  f"{minutes * 60:.0f} s", file=sys.stderr, flush=True)  # fmt: skip
        rss_end = {i + 1: status_mb(p.pid, "VmRSS") for i, p in enumerate(fleet.procs)}
    finally:
        monitor.close()
        fleet.stop()
    growth = {s: rss_end[s] - rss_after_first[s] for s in rss_end
              if rss_end[s] is not None and rss_after_first.get(s) is not None}  # fmt: skip
    errors = [r["error_m"] for r in results if r["error_m"] is not None]
    return {
        "drones": drones, "minutes": minutes, "speedup": speedup, "seed": seed,
        "wall_s": round(time.monotonic() - start, 1),
        "missions": {
            "started": len(results),
            "completed": sum(r["converged"] for r in results),
            "failed": [k for k, r in enumerate(results) if not r["converged"]],
            "error_m": errors and {"median": statistics.median(errors), "max": max(errors)},
            "tick_p99_ms_max": max((r["tick_p99_ms"] or 0.0) for r in results),
            "tick_max_ms": max((r["tick_max_ms"] or 0.0) for r in results),
            "each": results,
        },
        "heartbeat_gap_wall_s": {
            "max": round(max(monitor.gaps.values(), default=float("nan")), 3),
            "per_vehicle": {s: round(g, 3) for s, g in sorted(monitor.gaps.items())},
            "vehicles_heard": len(monitor.last),
        },
        "sitl_rss_mb": {
            "after_first_mission": {s: round(v, 1) for s, v in rss_after_first.items() if v},
            "end": {s: round(v, 1) for s, v in rss_end.items() if v},
            "growth_max": round(max(growth.values(), default=float("nan")), 2),
        },
        "gcs_peak_rss_mb": [round(r["gcs_peak_rss_mb"], 1) for r in results],
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--drones", type=int, default=24)
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--speedup", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", type=Path, default=None, help="kept outputs (default: a temp dir)")
    args = p.parse_args(argv)
    if args.drones < 2 or args.minutes <= 0 or args.speedup <= 0:
        p.error("--drones must be at least 2, --minutes and --speedup positive")
    with tempfile.TemporaryDirectory(prefix="plumefleet-soak-") as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        print(json.dumps(soak(args.drones, args.minutes, args.speedup, out, args.seed), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
