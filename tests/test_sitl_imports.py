"""Imports point one way and go round no circle (DESIGN.md "Layout").

- A vehicle process imports only what a vehicle needs: never the ground station, the viewer
  or the bus (zenoh comes in with ``--lockstep`` only), so it starts fast.
- protocol imports neither gcs nor sitl; gcs and sitl never import each other.
- No import circle among the project's own modules.

The static checks read every module's imports with ``ast``: those at the top, under
``if TYPE_CHECKING:`` and inside functions alike (a type-only or deferred import still ties
two modules together).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest
from mavclient import ROOT, Gcs, free_udp_port, stop_process

FORBIDDEN = ("gcs", "rerun", "zenoh", "matplotlib")
PARTS = ("protocol", "sitl", "gcs", "plumefleet")
# what each part may import of the others (DESIGN.md: sitl and gcs use protocol, never each other)
MAY_IMPORT = {
    "protocol": set(),
    "sitl": {"protocol"},
    "gcs": {"protocol"},
    "plumefleet": {"protocol", "sitl", "gcs"},
}  # the command line that joins them


def imported_packages(importtime_log: str) -> set[str]:
    """Top-level package names from ``python -X importtime`` lines (``... | name``)."""
    names = set()
    for line in importtime_log.splitlines():
        if line.startswith("import time:") and "|" in line:
            names.add(line.rsplit("|", 1)[1].strip().split(".")[0])
    return names


def project_modules(root: Path = ROOT) -> dict[str, Path]:
    """Every module of the parts (``protocol``, ``sitl``, ``gcs``): dotted name -> file; a
    package is named by its ``__init__.py``."""
    modules = {}
    for part in PARTS:
        for path in sorted((root / part).rglob("*.py")):
            names = list(path.relative_to(root).with_suffix("").parts)
            if names[-1] == "__init__":
                names.pop()
            modules[".".join(names)] = path
    return modules


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The project modules that module ``name`` (file ``path``) imports anywhere in its file.

    ``import a.b`` and ``from a.b import c`` name the module a.b, or a.b.c when c is a module
    itself; a name that is no module is cut back to the package that holds it. Relative
    imports are resolved against the module's package. Imports of other distributions are
    left out."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    named = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            named += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parents = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parents, base] if base else parents)
            named += [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                      for a in node.names]  # fmt: skip
    found = set()
    for target in named:
        while target and target not in modules:
            target = target.rpartition(".")[0]
        if target and target != name:
            found.add(target)
    return found


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """module -> the project modules it imports (:func:`imports_of`), for every module."""
    modules = project_modules(root)
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The groups of modules that import each other round a circle (the strongly connected
    components of more than one module, by Tarjan's algorithm, iterative), each sorted, the
    groups sorted by their first name."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[list[str]] = []
    for start in sorted(graph):
        if start in index:
            continue
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        work = [(start, iter(sorted(graph[start])))]
        while work:
            node, edges = work[-1]
            step = next(edges, None)
            if step is not None:
                if step not in index:
                    index[step] = low[step] = len(index)
                    stack.append(step)
                    on_stack.add(step)
                    work.append((step, iter(sorted(graph[step]))))
                elif step in on_stack:
                    low[node] = min(low[node], index[step])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                group = []
                while not group or group[-1] != node:
                    group.append(stack.pop())
                    on_stack.discard(group[-1])
                if len(group) > 1:
                    groups.append(sorted(group))
    return sorted(groups)


def describe_cycle(group: list[str], graph: dict[str, set[str]]) -> str:
    """One line per module of ``group``: which modules of the group it imports."""
    return "\n".join(f"  {m} -> {', '.join(sorted(graph[m] & set(group)))}" for m in group)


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


@pytest.mark.parametrize(("part", "forbidden"), [("protocol", ("gcs", "sitl")), ("gcs", ("sitl",))])
def test_importing_every_module_of_a_part_loads_nothing_of_the_parts_it_must_not_use(
    part, forbidden
):
    """Import each module of ``part`` (but ``__main__``, which runs) in one fresh process;
    every import works, and afterwards no module of a ``forbidden`` part is loaded."""
    names = sorted(n for n in project_modules() if n.split(".")[0] == part
                   and not n.endswith("__main__"))  # fmt: skip
    code = textwrap.dedent(f"""
        import importlib, json, sys
        failed = {{}}
        for name in {names!r}:
            try:
                importlib.import_module(name)
            except Exception as exc:
                failed[name] = f"{{type(exc).__name__}}: {{exc}}"
        loaded = sorted(m for m in sys.modules if m.split(".")[0] in {forbidden!r})
        print(json.dumps({{"failed": failed, "loaded": loaded}}))
    """)
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, check=True)  # fmt: skip
    result = json.loads(done.stdout.splitlines()[-1])
    assert len(names) > 5  # the part's modules were found
    assert result["failed"] == {}
    assert result["loaded"] == [], f"importing {part} loaded {result['loaded']}"


def test_the_parts_import_one_way():
    """protocol imports neither gcs nor sitl, sitl and gcs never each other: every import of
    every module, deferred and type-only ones too (the command line that joins them lives
    in plumefleet/, outside the parts)."""
    graph = import_graph()
    assert "sitl.commands" in graph["sitl.vehicle"]  # the analysis sees imports at all
    assert "sitl.vehicle_services" in graph["sitl.guided_commands"]  # ... type-only ones
    assert "sitl.vehicle" in graph["sitl.cli"]  # ... and those inside functions
    crossings = {(importer, imported)
                 for importer, targets in graph.items() for imported in targets
                 if imported.split(".")[0] != importer.split(".")[0]
                 and imported.split(".")[0] not in MAY_IMPORT[importer.split(".")[0]]}  # fmt: skip
    assert crossings == set(), sorted(crossings)


def test_every_package_of_the_parts_is_in_the_distribution():
    """pyproject.toml lists its packages by hand: every package of the parts (a folder of
    modules, with or without an ``__init__.py``) is listed, and every listed one is one."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    listed = set(config["tool"]["setuptools"]["packages"])
    folders = {path.relative_to(ROOT).parent for path in project_modules().values()}
    packages = {".".join(folder.parts) for folder in folders}
    assert {"protocol.plume", "sitl.environment"} <= packages
    assert listed == packages, {"not listed": sorted(packages - listed),
                                "not a package": sorted(listed - packages)}  # fmt: skip


def test_the_cycle_finder_finds_a_circle_and_names_it_along_its_imports(tmp_path):
    """On a made-up tree: gcs.a -> gcs.b (under TYPE_CHECKING) -> gcs.c (inside a function)
    -> gcs.a, and gcs.d -> gcs.a outside the circle."""
    (tmp_path / "gcs").mkdir()
    files = {
        "__init__.py": "",
        "a.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from gcs.b import B\n",
        "b.py": "def f():\n    from . import c\n",
        "c.py": "import gcs.a\nimport numpy\n",
        "d.py": "from gcs import a\n",
    }
    for name, text in files.items():
        (tmp_path / "gcs" / name).write_text(text)
    graph = import_graph(tmp_path)
    assert graph["gcs.d"] == {"gcs.a"}
    cycles = import_cycles(graph)
    assert cycles == [["gcs.a", "gcs.b", "gcs.c"]]
    lines = ["  gcs.a -> gcs.b", "  gcs.b -> gcs.c", "  gcs.c -> gcs.a"]
    assert describe_cycle(cycles[0], graph) == "\n".join(lines)


def test_no_import_circles_among_the_projects_modules():
    graph = import_graph()
    cycles = import_cycles(graph)
    found = "\n\n".join(describe_cycle(c, graph) for c in cycles)
    assert cycles == [], f"import circles (module -> what it imports of its circle):\n{found}"
