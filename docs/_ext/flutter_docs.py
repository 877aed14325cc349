"""The site's own Sphinx pieces: tables generated from the code and the results, docstrings' Markdown.

- ``{env-keywords}``: the keyword table of ``TwoPlateWing-v0`` from
  :func:`flutter_env.plant.config.arguments_table`, the declarations of ``EnvConfig``;
- ``{benchmark-headline} PATH``: one table per track from a committed results store
  (``results.json`` of ``flutter-env report``), by :func:`agents.benchmark.headline.headline_tables`;
- the docstrings' Gymnasium-style sections (``## Arguments``) and pipe tables become a rubric
  and a ``list-table`` before autodoc parses them as reStructuredText.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.application import Sphinx
from sphinx.util.docutils import SphinxDirective

_SEPARATOR = re.compile(r"^\|[\s:|-]+\|$")


class _Markdown(SphinxDirective):
    """A directive whose body is Markdown made at build time (parsed by MyST like the page)."""

    def markdown(self) -> str:
        raise NotImplementedError

    def run(self) -> list[nodes.Node]:
        container = nodes.container()
        self.state.nested_parse(StringList(self.markdown().splitlines()), 0, container, match_titles=True)
        return container.children


class EnvKeywords(_Markdown):
    """Every keyword of the environment, from ``EnvConfig``'s declarations."""

    def markdown(self) -> str:
        from flutter_env.plant.config import arguments_table

        return arguments_table(markdown=True)


class BenchmarkHeadline(_Markdown):
    """One headline table per track from the results store given as the argument (relative to the page)."""

    required_arguments = 1

    def markdown(self) -> str:
        from agents.benchmark.headline import headline_tables

        _, path = self.env.relfn2path(self.arguments[0], self.env.docname)
        self.env.note_dependency(path)
        return headline_tables(json.loads(Path(path).read_text(encoding="utf-8")), heading="###")


def _cell(value: Any) -> str:
    text = json.dumps(value, separators=(", ", ": ")) if isinstance(value, (dict, list)) else str(value)
    return text.replace("|", "\\|")


class BenchmarkTracks(_Markdown):
    """The tracks and the sets of the shipped ``configs/benchmark.yml``, as two tables."""

    def markdown(self) -> str:
        from agents.configs import config_path
        from agents.learning.config import read_yaml

        path = config_path(None, "benchmark.yml")
        self.env.note_dependency(str(path))
        data = read_yaml(path)
        lines = [
            "| track | what it is | env keywords (`eval_env`: evaluation only) | grid | test split |",
            "|---|---|---|---|---|",
        ]
        for name, t in data["tracks"].items():
            env = f"`{_cell(t.get('env', {}))}`"
            if t.get("eval_env"):
                env += f"; `eval_env`: `{_cell(t['eval_env'])}`"
            grid = f"`{_cell(t['grid'])}`" if t.get("grid") else "the set's"
            split = (
                ("none" if t["test_split"] is None else f"`{_cell(t['test_split'])}`")
                if "test_split" in t
                else "the set's"
            )
            lines.append(f"| `{name}` | {t.get('description', '')} | {env} | {grid} | {split} |")
        lines += [
            "",
            "| set | tracks | controllers | seeds | episodes | grid | test split |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, st in data["sets"].items():
            split = f"`{_cell(st['test_split'])}`" if st.get("test_split") else "–"
            lines.append(
                f"| `{name}` | {', '.join(st['tracks'])} | {', '.join(st.get('controllers', []))} | "
                f"{_cell(st.get('seeds', '-'))} | {st.get('episodes', '-')} | `{_cell(st.get('grid', {}))}` | {split} |"
            )
        return "\n".join(lines)


def pipe_tables_to_rst(lines: list[str]) -> list[str]:
    """Gymnasium-style docstring Markdown to reStructuredText: ``## Title`` lines and ``| a | b |`` tables."""
    out: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        stripped = line.strip()
        indent = line[: len(line) - len(line.lstrip())]
        heading = re.match(r"^#{2,4} (.+)$", stripped)
        if heading:
            out += [f"{indent}.. rubric:: {heading.group(1)}", ""]
            i += 1
            continue
        if stripped.startswith("|") and i + 1 < len(lines) and _SEPARATOR.match(lines[i + 1].strip()):
            rows = [stripped]
            i += 2
            while i < len(lines) and lines[i].strip().startswith("|"):
                rows.append(lines[i].strip())
                i += 1
            out += [f"{indent}.. list-table::", f"{indent}   :header-rows: 1", ""]
            for row in rows:
                cells = [c.strip() for c in row.strip("|").split("|")]
                for j, cell in enumerate(cells):
                    out.append(f"{indent}   {'* -' if j == 0 else '  -'} {cell}".rstrip())
            out.append("")
            continue
        out.append(line)
        i += 1
    return out


def _process_docstring(app: Sphinx, what: str, name: str, obj: Any, options: Any, lines: list[str]) -> None:
    lines[:] = pipe_tables_to_rst(lines)


def setup(app: Sphinx) -> dict[str, Any]:
    app.add_directive("env-keywords", EnvKeywords)
    app.add_directive("benchmark-headline", BenchmarkHeadline)
    app.add_directive("benchmark-tracks", BenchmarkTracks)
    app.connect("autodoc-process-docstring", _process_docstring, priority=400)  # before napoleon's
    return {"parallel_read_safe": True, "parallel_write_safe": True}
