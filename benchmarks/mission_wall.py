"""The paper mission's wall time in lockstep, whole command and by phase (issue 10's figure).

``plumefleet run --lockstep --speedup max`` on the paper scenario (six drones, start-up and
landing included) for each of ``--seeds`` (default SEEDS). Each seed runs twice, one right
after the other: as shipped (rounds merge several 20 ms steps while nothing waits on a message,
gcs/link/lockstep.py) and, as the same-run baseline, with every round one step
(``MERGE_MAX_S = 0``, set in the command's own process). Per run: the whole command's wall
time, its phases from the progress lines' arrival (start-up: launch to the mission having its
vehicles; take-off: configure, arm, climb and go to the starts; search; landing: final action
to done; exit: done to the process's end), the mission's sim seconds, the barrier's rounds,
and whether the two runs of a seed left byte-identical samples.csv (merging must change
nothing). Medians over the seeds, the load average before and after. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs.launcher import free_tcp_port  # noqa: E402

RUN_ALL_ARGS: list[str] = []
# benchmarks/run_all.py: RESULTS.md's figures, (label, path into the JSON)
HEADLINE = [
    ("merged rounds: whole command, s (median of seeds)", "median.merged.command_wall_s"),
    ("merged: start-up, s", "median.merged.phases_wall_s.start_up_s"),
    ("merged: search, s", "median.merged.phases_wall_s.search_s"),
    ("merged: landing, s", "median.merged.phases_wall_s.landing_s"),
    ("merged: rounds", "median.merged.rounds"),
    ("single 20 ms steps: whole command, s", "median.single_steps.command_wall_s"),
    ("single steps: rounds", "median.single_steps.rounds"),
    ("single steps over merged (per seed, median)", "speedup_vs_single_steps"),
    ("same samples.csv merged and single-step", "same_samples_as_single_steps"),
    ("every seed under the target", "under_target"),
    ("target, s", "target_wall_s"),
]
SEEDS = "1,2,3,4,5"
TARGET_WALL_S = 8.0  # issue 10: the whole command under this
SCENARIO = "paper, 6 drones, --lockstep --speedup max, take-off and landing included"
# the progress line that opens each phase (stderr, as it arrives); "exit" ends at the exit
PHASES = {
    "start_up_s": "-- vehicles:",
    "take_off_s": "-- mission: configure",
    "search_s": "-- mission: search",
    "landing_s": "-- mission: final action",
    "exit_s": "-- mission: done",
}
SINGLE_STEPS = "import sys, gcs.link.lockstep as m; m.MERGE_MAX_S = 0.0; import gcs.cli as c; "


def fly(out: Path, seed: int, merged: bool) -> dict:
    """One ``plumefleet run`` of the paper mission; its figures."""
    args = ["run", "--lockstep", "--speedup", "max", "--drones", "6", "--scenario", "paper",
            "--seed", str(seed), "--rerun", "off", "--zenoh",
            f"tcp/127.0.0.1:{free_tcp_port()}", "--out", str(out)]  # fmt: skip
    cmd = ([sys.executable, "-m", "gcs.cli", *args] if merged else
           [sys.executable, "-c", SINGLE_STEPS + f"sys.exit(c.main({args!r}))"])  # fmt: skip
    start = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    seen: dict[str, float] = {}
    for line in proc.stderr:
        for phase, opening in PHASES.items():
            if line.startswith(opening) and phase not in seen:
                seen[phase] = time.monotonic() - start
    proc.wait(timeout=600)
    wall = time.monotonic() - start
    names = list(PHASES)
    ends = [seen.get(n) for n in names[1:]] + [wall]
    starts = [0.0] + [seen.get(n) for n in names[1:]]
    phases = {n: None if a is None or b is None else round(b - a, 2)
              for n, a, b in zip(names, starts, ends, strict=True)}  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    clock = summary["clock"]
    return {
        "exit": proc.returncode,
        "command_wall_s": round(wall, 2),
        "phases_wall_s": phases,
        "sim_time_s": summary["sim_time_s"],
        "iterations": summary["iterations"],
        "rounds": clock["rounds"],
        "early_wakes": clock.get("early_wakes"),
        "lost_messages": clock["lost_messages"],
        "round_wall_ms_median": (clock["round_wall_ms"] or {}).get("median"),
        "samples_sha1": hashlib.sha1((out / "samples.csv").read_bytes()).hexdigest()[:12],
    }


def medians(runs: list[dict]) -> dict:
    def med(values):
        values = [v for v in values if v is not None]
        return round(statistics.median(values), 2) if values else None

    return {
        "command_wall_s": med(r["command_wall_s"] for r in runs),
        "phases_wall_s": {p: med(r["phases_wall_s"][p] for r in runs) for p in PHASES},
        "sim_time_s": med(r["sim_time_s"] for r in runs),
        "rounds": med(r["rounds"] for r in runs),
        "round_wall_ms": med(r["round_wall_ms_median"] for r in runs),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default=SEEDS, help=f"comma-separated (default {SEEDS})")
    seeds = [int(s) for s in parser.parse_args().seeds.split(",")]
    load_before = os.getloadavg()
    runs: dict[str, list[dict]] = {"merged": [], "single_steps": []}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in tqdm(seeds, desc="seeds", unit="seed"):
            for name in runs:
                runs[name].append(fly(Path(tmp) / f"{name}-{seed}", seed, name == "merged"))
    pairs = list(zip(runs["merged"], runs["single_steps"], strict=True))
    median = {name: medians(rs) for name, rs in runs.items()}
    print(
        json.dumps(
            {
                "machine": {
                    "cpus": os.cpu_count(),
                    "python": platform.python_version(),
                    "load_before": [round(x, 2) for x in load_before],
                    "load_after": [round(x, 2) for x in os.getloadavg()],
                },
                "scenario": SCENARIO,
                "seeds": seeds,
                "median": median,
                "speedup_vs_single_steps": round(
                    statistics.median(s["command_wall_s"] / m["command_wall_s"] for m, s in pairs),
                    2,
                ),
                "same_samples_as_single_steps": all(
                    m["samples_sha1"] == s["samples_sha1"] for m, s in pairs
                ),
                "under_target": median["merged"]["command_wall_s"] < TARGET_WALL_S,
                "target_wall_s": TARGET_WALL_S,
                "runs": runs,
            },
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
