"""MkDocs hook: the benchmark tables of the docs, rendered from the JSON that ``apfnav bench --json`` writes.

A page asks for them with a marker line::

    <!-- apfnav-bench: bench.json -->
    <!-- apfnav-bench: bench_fleets.json fleets -->

(a file under docs/, then optionally the sections to render; none: all of them). The marker is
replaced by what the project's own renderer, ``apfnav.tools.bench.core.render_report``, makes of
that file, the same markdown ``apfnav bench`` prints, with its title dropped and its headings moved
one level down so they nest under the page's. A missing or unreadable file stops the build with
one line saying which and how to make it.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from mkdocs.exceptions import PluginError

MARKER = re.compile(r"^<!--\s*apfnav-bench:\s*(?P<file>\S+)(?P<sections>(?:\s+[a-z_]+)*)\s*-->\s*$", re.MULTILINE)


def _render(docs_dir: Path, file: str, sections: list[str], page: str) -> str:
    path = docs_dir / file
    try:
        results = json.loads(path.read_text())
    except FileNotFoundError:
        raise PluginError(f"{page}: docs/{file} is missing (apfnav bench --summary docs/{file} makes it)") from None
    except (OSError, ValueError) as exc:
        raise PluginError(f"{page}: docs/{file} cannot be read as JSON ({exc})") from None
    try:
        from apfnav.tools.bench.core import render_report
    except ImportError as exc:
        hint = "pip install -e '.[docs]'"
        raise PluginError(f"{page}: the bench renderer needs apfnav installed ({exc}): {hint}") from None
    if sections:
        unknown = [name for name in sections if name not in results.get("sections", {})]
        if unknown:
            raise PluginError(f"{page}: docs/{file} has no section {', '.join(unknown)}")
        results = {**results, "sections": {name: results["sections"][name] for name in sections}}
    try:
        markdown = render_report(results)
    except (KeyError, TypeError, ValueError) as exc:
        why = f"{type(exc).__name__}: {exc}"
        raise PluginError(f"{page}: docs/{file} is not what apfnav bench writes ({why})") from None
    lines = []
    for line in markdown.splitlines():
        if line.startswith("# "):
            continue  # the report's own title: the page has one
        lines.append("#" + line if line.startswith("#") else line)
    elapsed = results.get("elapsed_s")
    if elapsed is not None and not sections:
        lines += ["", f"_{results.get('mode', '')} run, {elapsed:.1f} s in all_"]
    return "\n".join(lines).strip() + "\n"


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ANN001 - MkDocs' hook signature
    if "apfnav-bench:" not in markdown:
        return markdown
    docs_dir = Path(config["docs_dir"])
    where = page.file.src_uri

    def replace(match: re.Match) -> str:
        return _render(docs_dir, match["file"], match["sections"].split(), where)

    return MARKER.sub(replace, markdown)
