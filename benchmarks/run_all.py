"""Run every benchmark in benchmarks/, keep each one's JSON in benchmarks/results/ and write
benchmarks/RESULTS.md from them.

A benchmark is any ``benchmarks/*.py`` but this file and names starting with ``_``; each is
run as ``python benchmarks/NAME.py [ARGS]`` from the project root, one after the other (never
two at once: they measure the machine), and must end its stdout with one JSON object (on
one line or indented). ARGS: a script may hold a module-level ``RUN_ALL_ARGS = ["--flag",
"value"]`` (a literal list, read without importing it); ``RUN_ALL_ARGS = None`` means it
runs only when named (a long soak, say), as do the names in ``--skip`` (default: soak).
Its medians and same-run baselines are its own; this only collects them, with the machine
described (CPU model, cores, memory, Python, and the load average before and after each
benchmark, since figures here are only comparable within one run).

Each benchmark's record goes to ``benchmarks/results/NAME.json`` as soon as it ends: its
arguments, wall time, load averages, the machine, when the run started and its whole JSON
under ``result`` (or ``error``: why there is none). RESULTS.md is then rendered from every
record in that directory (those of earlier runs too, each with its own date): the machine,
and per benchmark its command, a short table of headline figures, its plot and a link to
its JSON. The headline figures are the script's module-level ``HEADLINE = [("label",
"path"), ...]``, a path being the keys and list indices into its JSON joined by dots
(``results.6.lockstep.drone_s_per_wall_s``; a key may itself hold dots); its plot is
``RUN_ALL_PLOT = "docs/NAME.png"``, a file it writes; both are literals read as RUN_ALL_ARGS is.

``python benchmarks/run_all.py [NAME ...] [--skip NAME ...] [--out FILE] [--results DIR]
[--timeout S] [--render-only]``: only those names (``physics`` or ``physics.py``), the file to
write (default benchmarks/RESULTS.md), the records' directory (default benchmarks/results),
the longest one benchmark may take (default 1800 s; one that takes longer is stopped and
reported as such); ``--render-only`` runs nothing and renders FILE from DIR's records. Exit
code 1 when any benchmark failed, 2 for an unknown name, 0 otherwise.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import datetime as dt
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def literal(script: Path, name: str, default: Any) -> Any:
    """The value of the script's module-level ``name = <literal>`` (read, not imported);
    ``default`` when it has none."""
    for node in ast.parse(script.read_text()).body:
        if isinstance(node, ast.Assign):
            targets = node.targets
        elif isinstance(node, ast.AnnAssign) and node.value is not None:
            targets = [node.target]
        else:
            continue
        if any(isinstance(t, ast.Name) and t.id == name for t in targets):
            return ast.literal_eval(node.value)
    return default


def run_all_args(script: Path) -> list[str] | None:
    """The script's ``RUN_ALL_ARGS`` (a list of strings, or None: only when named); []."""
    value = literal(script, "RUN_ALL_ARGS", [])
    return None if value is None else [str(v) for v in value]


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


def lookup(value: Any, path: str) -> Any:
    """The figure at ``path`` in a benchmark's JSON: dict keys (the longest that matches,
    since a key may hold dots) and list indices joined by dots. KeyError, IndexError or
    ValueError when there is none."""
    if not path:
        return value
    if isinstance(value, list):
        head, _, rest = path.partition(".")
        return lookup(value[int(head)], rest)
    if not isinstance(value, dict):
        raise KeyError(path)
    key = max((k for k in value if path == k or path.startswith(f"{k}.")), key=len, default=None)
    if key is None:
        raise KeyError(path)
    return lookup(value[key], path[len(key) + 1 :])


def fmt(value: Any) -> str:
    """A figure as a table cell: four significant digits, thousands grouped, yes/no, "-"."""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:,.0f}" if abs(value) >= 1e4 else f"{value:.4g}"
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, list):
        return ", ".join(fmt(v) for v in value)
    return str(value).replace("|", "\\|")


def headline_rows(record: dict, script: Path) -> list[str]:
    """The table of the script's HEADLINE figures in the record's result ([] without one)."""
    headline = literal(script, "HEADLINE", []) if script.exists() else []
    if not headline or "result" not in record:
        return []
    rows = ["| figure | value |", "| --- | --- |"]
    for label, path in headline:
        try:
            cell = fmt(lookup(record["result"], path))
        except (KeyError, IndexError, ValueError):
            cell = f"not in this result (`{path}`)"
        rows.append(f"| {label} | {cell} |")
    return [*rows, ""]


def machine_tables(records: list[dict]) -> list[str]:
    """The machine table; one per machine, each naming its benchmarks, when they differ."""
    groups: dict[str, list[dict]] = {}
    for rec in records:
        groups.setdefault(json.dumps(rec["machine"], sort_keys=True), []).append(rec)
    lines = ["## Machine", ""]
    for recs in groups.values():
        if len(groups) > 1:
            lines += [f"{', '.join(r['benchmark'] for r in recs)}:", ""]
        lines += [
            "| | |",
            "| --- | --- |",
            *(f"| {k} | {v} |" for k, v in recs[0]["machine"].items()),
            "",
        ]
    return lines


def benchmark_section(record: dict, out: Path, results_dir: Path) -> list[str]:
    """One benchmark: its command, wall time and loads, headline figures, plot, JSON link."""
    name = record["benchmark"]
    script = HERE / f"{name}.py"
    command = " ".join([f"python benchmarks/{name}.py", *record["args"]])
    json_link = os.path.relpath(results_dir / f"{name}.json", out.parent)
    lines = [f"## {name}", "",
             f"`{command}`: {record['wall_s']:.1f} s wall (run of {record['run_started_utc']} "
             f"UTC), load average {record['load_before']} before, {record['load_after']} "
             f"after. Every figure: [{json_link}]({json_link}).", ""]  # fmt: skip
    if "error" in record:
        lines += [f"**Failed**: {record['error']}", ""]
    lines += headline_rows(record, script)
    plot = literal(script, "RUN_ALL_PLOT", None) if script.exists() else None
    if plot and (ROOT / plot).exists():
        lines += [f"![{name}]({os.path.relpath(ROOT / plot, out.parent)})", ""]
    return lines


def render(records: list[dict], out: Path, results_dir: Path) -> str:
    """RESULTS.md from the records, sorted by benchmark name."""
    runs = ", ".join(sorted({r["run_started_utc"] for r in records}))
    lines = [
        "# Benchmark results",
        "",
        "Written by `python benchmarks/run_all.py` from its records in `benchmarks/results/`",
        f"(runs started {runs} UTC). Each benchmark ran alone, one after the other. Below each",
        "is a short table of its headline figures; its whole JSON, with every median and",
        "same-run baseline, is the file linked beside it (the docstring of each script says",
        "what it measures). Absolute figures on a shared machine swing between runs: compare",
        "the ratios measured in the same run.",
        "",
        *machine_tables(records),
    ]
    for rec in records:
        lines += benchmark_section(rec, out, results_dir)
    return "\n".join(lines)


def load_records(results_dir: Path) -> list[dict]:
    """Every record in ``results_dir``, by benchmark name."""
    return [json.loads(p.read_text()) for p in sorted(results_dir.glob("*.json"))]


def time_left(scripts: list[Path], results_dir: Path) -> str:
    """How long ``scripts`` took the last time (their records' wall times): the time left."""
    took = []
    for script in scripts:
        path = results_dir / f"{script.stem}.json"
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
            took.append(float(json.loads(path.read_text())["wall_s"]))
    unknown = len(scripts) - len(took)
    text = f"about {sum(took) / 60:.0f} min left by the last run's times"
    return text + (f", {unknown} of them never timed" if unknown else "")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python benchmarks/run_all.py")
    parser.add_argument("names", nargs="*", metavar="NAME")
    parser.add_argument("--skip", nargs="*", default=["soak"], metavar="NAME")
    parser.add_argument("--out", type=Path, default=HERE / "RESULTS.md")
    parser.add_argument("--results", type=Path, default=HERE / "results", metavar="DIR")
    parser.add_argument("--timeout", type=float, default=1800.0, metavar="S")
    parser.add_argument("--render-only", action="store_true", help="run nothing; render --out")
    args = parser.parse_args(argv)
    failed = False
    if not args.render_only:
        started = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M")
        args.results.mkdir(parents=True, exist_ok=True)
        scripts = discover(args.names, args.skip)
        for k, script in enumerate(scripts, 1):
            left = time_left(scripts[k - 1 :], args.results)
            print(f"run_all: [{k}/{len(scripts)}] {script.name} ... ({left})", file=sys.stderr,
                  flush=True)  # fmt: skip
            res = run(script, args.timeout)
            record = {"benchmark": script.stem, "args": run_all_args(script) or [],
                      "run_started_utc": started, "machine": machine(), **res}  # fmt: skip
            (args.results / f"{script.stem}.json").write_text(json.dumps(record, indent=1) + "\n")
            failed |= "error" in res
            print(f"run_all: {script.name} {res.get('error', 'ok')} ({res['wall_s']:.1f} s)",
                  file=sys.stderr, flush=True)  # fmt: skip
    out, results_dir = args.out.resolve(), args.results.resolve()
    out.write_text(render(load_records(results_dir), out, results_dir) + "\n")
    print(f"run_all: wrote {args.out}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
