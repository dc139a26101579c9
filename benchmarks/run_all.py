"""Run every benchmark in benchmarks/ and write benchmarks/RESULTS.md.

A benchmark is any ``benchmarks/*.py`` but this file and names starting with ``_``; each is
run as ``python benchmarks/NAME.py [ARGS]`` from the project root, one after the other (never
two at once: they measure the machine), and must end its stdout with one JSON object (on
one line or indented). ARGS: a script may hold a module-level ``RUN_ALL_ARGS = ["--flag",
"value"]`` (a literal list, read without importing it); ``RUN_ALL_ARGS = None`` means it
runs only when named (a long soak, say), as do the names in ``--skip`` (default: soak).
Its medians and same-run baselines are its own; this only collects them, with the machine
described (CPU model, cores, memory, Python, and the load average before and after each
benchmark, since figures here are only comparable within one run).

``python benchmarks/run_all.py [NAME ...] [--skip NAME ...] [--out FILE] [--timeout S]``:
only those names (``physics`` or ``physics.py``), the file to write (default
benchmarks/RESULTS.md), the longest one benchmark may take (default 1800 s; one that takes
longer is stopped and reported as such). Exit code 1 when any benchmark failed, 2 for an
unknown name, 0 otherwise.
"""

from __future__ import annotations

import argparse
import ast
import datetime as dt
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def run_all_args(script: Path) -> list[str] | None:
    """The script's ``RUN_ALL_ARGS`` (a list of strings, or None: only when named); []."""
    for node in ast.parse(script.read_text()).body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "RUN_ALL_ARGS" for t in node.targets
        ):
            value = ast.literal_eval(node.value)
            return None if value is None else [str(v) for v in value]
    return []


def discover(names: list[str], skip: list[str]) -> list[Path]:
    """The benchmark scripts to run, sorted by name: ``names`` if given (an unknown one:
    exit 2), else every one but ``skip`` and those whose RUN_ALL_ARGS is None."""
    found = sorted(
        p for p in HERE.glob("*.py") if p.name != Path(__file__).name and not p.name.startswith("_")
    )
    if not names:
        skipped = {n.removesuffix(".py") for n in skip}
        return [p for p in found if p.stem not in skipped and run_all_args(p) is not None]
    by_name = {p.stem: p for p in found}
    wanted = [n.removesuffix(".py") for n in names]
    unknown = [n for n in wanted if n not in by_name]
    if unknown:
        print(f"run_all: no benchmark named {', '.join(unknown)} (have {', '.join(by_name)})",
              file=sys.stderr)  # fmt: skip
        sys.exit(2)
    return [by_name[n] for n in wanted]


def machine() -> dict[str, str]:
    """What the figures were measured on."""
    cpu = platform.processor() or "unknown"
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    mem = "unknown"
    meminfo = Path("/proc/meminfo")
    if meminfo.exists():
        kib = int(meminfo.read_text().split("MemTotal:", 1)[1].split()[0])
        mem = f"{kib / 1024**2:.1f} GiB"
    return {
        "CPU": cpu,
        "cores (logical)": str(os.cpu_count()),
        "memory": mem,
        "Python": f"{platform.python_implementation()} {platform.python_version()}",
        "OS": f"{platform.system()} {platform.release()}",
    }


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def last_json(stdout: str) -> dict | None:
    """The JSON object that ends ``stdout``, on one line or indented over several (it
    starts on the last line that begins with "{" and parses to the end); None if none."""
    lines = stdout.rstrip().splitlines()
    for i in range(len(lines) - 1, -1, -1):
        if lines[i].startswith("{"):
            try:
                value = json.loads("\n".join(lines[i:]))
            except json.JSONDecodeError:
                continue
            return value if isinstance(value, dict) else None
    return None


def run(script: Path, timeout_s: float) -> dict:
    """Run one benchmark; its JSON (or why there is none), wall time and load averages."""
    started, load_before = time.monotonic(), load()
    try:
        cmd = [sys.executable, str(script), *(run_all_args(script) or [])]
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"error": f"stopped after {timeout_s:g} s", "wall_s": timeout_s,
                "load_before": load_before, "load_after": load()}  # fmt: skip
    out = {"wall_s": time.monotonic() - started, "load_before": load_before, "load_after": load()}
    result = last_json(proc.stdout)
    if result is not None:
        out["result"] = result
    else:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        out["error"] = f"exit {proc.returncode}, no JSON on stdout: {tail}"
        return out
    if proc.returncode != 0:
        out["error"] = f"exit {proc.returncode}"
    return out


def flatten(value: object, prefix: str = "") -> list[tuple[str, str]]:
    """(dotted key, value) rows; lists of objects become one row per item."""
    if isinstance(value, dict):
        rows = []
        for key, item in value.items():
            rows += flatten(item, f"{prefix}.{key}" if prefix else str(key))
        return rows
    if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        rows = []
        for i, item in enumerate(value):
            rows += flatten(item, f"{prefix}[{i}]")
        return rows
    text = json.dumps(value) if isinstance(value, (list, bool)) or value is None else str(value)
    return [(prefix, text)]


def render(results: dict[str, dict], started: str) -> str:
    lines = [
        "# Benchmark results",
        "",
        f"Written by `python benchmarks/run_all.py` on {started} (UTC). Each benchmark ran",
        "alone, one after the other; its medians and same-run baselines are in its own rows (the",
        "docstring of each script says what it measures). Absolute figures on a shared machine",
        "swing between runs: compare the ratios measured in the same run.",
        "",
        "## Machine",
        "",
        "| | |",
        "| --- | --- |",
        *(f"| {k} | {v} |" for k, v in machine().items()),
        "",
    ]
    for name, res in results.items():
        lines += [f"## {name}", ""]
        command = " ".join([f"python benchmarks/{name}.py", *res["args"]])
        lines.append(f"`{command}`: {res['wall_s']:.1f} s wall, load average "
                     f"{res['load_before']} before, {res['load_after']} after.")  # fmt: skip
        lines.append("")
        if "error" in res:
            lines += [f"**Failed**: {res['error']}", ""]
        if "result" in res:
            lines += ["| figure | value |", "| --- | --- |"]
            lines += [f"| {k} | {v} |" for k, v in flatten(res["result"]) if k != "benchmark"]
            lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python benchmarks/run_all.py")
    parser.add_argument("names", nargs="*", metavar="NAME")
    parser.add_argument("--skip", nargs="*", default=["soak"], metavar="NAME")
    parser.add_argument("--out", type=Path, default=HERE / "RESULTS.md")
    parser.add_argument("--timeout", type=float, default=1800.0, metavar="S")
    args = parser.parse_args(argv)
    started = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M")
    results = {}
    for script in discover(args.names, args.skip):
        print(f"run_all: {script.name} ...", file=sys.stderr, flush=True)
        results[script.stem] = res = run(script, args.timeout)
        res["args"] = run_all_args(script) or []
        print(f"run_all: {script.name} {res.get('error', 'ok')} ({res['wall_s']:.1f} s)",
              file=sys.stderr, flush=True)  # fmt: skip
    args.out.write_text(render(results, started) + "\n")
    print(f"run_all: wrote {args.out}", file=sys.stderr)
    return 1 if any("error" in r for r in results.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
