"""MkDocs hooks (``hooks:`` in mkdocs.yml): pages made at build time from files outside docs/,
so that none of them is kept twice by hand.

- ``index.md`` is README.md, its links into docs/ made relative to the site;
- ``benchmarks.md`` is benchmarks/RESULTS.md (written by benchmarks/run_all.py), its links
  into docs/ likewise, and the records it links, benchmarks/results/NAME.json, are published
  beside it as ``results/NAME.json``;
- in the API pages, the docstrings' Sphinx roles (``:class:`~a.B```) show as code (``B``).
"""

from __future__ import annotations

import re
from pathlib import Path

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parent
# a Sphinx role as Python-Markdown renders it: `:class:<code>~gcs.planners.base.Planner</code>`
SPHINX_ROLE = re.compile(r":(?:class|mod|meth|func|attr|data|obj|exc):<code>(~?)([^<]*)</code>")


def relinked(source: Path, links: dict[str, str]) -> str:
    """The Markdown in ``source`` with each link target prefix in ``links`` replaced."""
    text = source.read_text("utf-8")
    for old, new in links.items():
        text = text.replace(f"]({old}", f"]({new}")
    return text


def on_files(files: Files, config: MkDocsConfig) -> Files:
    """Add the README as the home page, RESULTS.md as the benchmark page, and its JSON."""
    readme = relinked(ROOT / "README.md", {"docs/": "", "benchmarks/RESULTS.md": "benchmarks.md"})
    files.append(File.generated(config, "index.md", content=readme))
    results = relinked(ROOT / "benchmarks" / "RESULTS.md", {"../docs/": ""})
    files.append(File.generated(config, "benchmarks.md", content=results))
    for path in sorted((ROOT / "benchmarks" / "results").glob("*.json")):
        files.append(File.generated(config, f"results/{path.name}", abs_src_path=str(path)))
    return files


def _role_as_code(match: re.Match[str]) -> str:
    """A role's target as code; ``~`` keeps only its last name, as Sphinx shows it."""
    tilde, target = match.groups()
    return f"<code>{target.rsplit('.', 1)[-1] if tilde else target}</code>"


def on_page_content(html: str, **_: object) -> str:
    """Sphinx roles in rendered docstrings as plain code."""
    return SPHINX_ROLE.sub(_role_as_code, html)
