"""mkdocs hook: the results page (docs/results.md) is generated from benchmarks/results/*.json.

Each result file that follows the schema of benchmarks/common.py (``benchmark``, ``command``, ``machine``,
``date``, ``versions``, ``headline``) gives one table row per headline figure; a file without the schema
(or one that is not valid JSON) is listed under "Raw files" and gives no row. The page holds the table
between the markers ``<!-- results:begin -->`` and ``<!-- results:end -->``; the hook replaces what is
between them at build time, so the site always shows the measurements as stored. The committed page
holds the same text (``python docs/hooks/results.py`` rewrites it; tests/test_benchmarks_suite.py checks
that it is current), so that the page reads the same on GitHub.
"""

from __future__ import annotations

import json
import math
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[2]
RESULTS = ROOT / "benchmarks" / "results"
PAGE = ROOT / "docs" / "results.md"
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
SCHEMA_KEYS = ("benchmark", "command", "machine", "date", "versions", "headline")


def number(v) -> str:
    """A figure as a page shows it: 3 significant digits, exponent form from 1e5 on."""
    if v is None:
        return ""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    if isinstance(v, int) and abs(v) < 1e5:
        return f"{v:,}" if abs(v) >= 1e4 else str(v)
    if v == 0 or not math.isfinite(v):
        return str(v)
    if abs(v) >= 1e5:
        m, e = f"{v:.2e}".split("e")
        return f"{m}e{int(e)}"
    return f"{v:.4g}" if abs(v) >= 100 else f"{v:.3g}"


def _figure(value, unit) -> str:
    text = number(value)
    return f"{text} {unit}".strip() if text else ""


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def load():
    """(results that follow the schema, names of the other files), sorted by file name."""
    ok, raw = [], []
    for path in sorted(RESULTS.glob("*.json")):
        try:
            d = json.loads(path.read_text())
        except (OSError, ValueError):
            raw.append(path.name)
            continue
        if isinstance(d, dict) and all(k in d for k in SCHEMA_KEYS) and isinstance(d["headline"], list):
            ok.append((path.name, d))
        else:
            raw.append(path.name)
    return ok, raw


def table() -> str:
    ok, raw = load()
    lines = [
        "| benchmark | figure | peer figure | ratio | machine | date | command to rerun |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, d in ok:
        m = d.get("machine") or {}
        cores = m.get("cores")
        machine = (
            ", ".join(x for x in (m.get("cpu") or "", f"{cores} core{'s' if cores != 1 else ''}" if cores else "") if x)
            or "not recorded"
        )
        first = True
        for h in d["headline"]:
            if not isinstance(h, dict):
                continue
            peer = f"{h['peer']}: {_figure(h.get('peer_value'), h.get('unit', ''))}" if h.get("peer") else ""
            ratio = f"{number(h['ratio'])}x" if h.get("ratio") is not None else ""
            bench = f'<a id="{d["benchmark"]}"></a>**{d["benchmark"]}** (`{name}`)' if first else ""
            lines.append(
                "| "
                + " | ".join(
                    _cell(c)
                    for c in (
                        bench,
                        f"{h.get('quantity', '')}: **{_figure(h.get('value'), h.get('unit', ''))}**",
                        peer,
                        ratio,
                        machine if first else "",
                        (d.get("date") or "not recorded")[:12] if first else "",
                        f"`{d['command']}`" if first and d.get("command") else "",
                    )
                )
                + " |"
            )
            first = False
    out = "\n".join(lines) + "\n"
    if raw:
        out += (
            "\nRaw files (no headline; the detailed records in `benchmarks/*.md` cite them): "
            + ", ".join(f"`{n}`" for n in raw)
            + ".\n"
        )
    return out


def fill(markdown: str) -> str:
    """``markdown`` with the text between the markers replaced by the current table."""
    pat = re.compile(re.escape(BEGIN) + r".*?" + re.escape(END), re.S)
    if not pat.search(markdown):
        raise ValueError(f"docs/results.md has no {BEGIN} ... {END} markers")
    return pat.sub(lambda _: f"{BEGIN}\n{table()}{END}", markdown, count=1)


def on_page_markdown(markdown, page, config, files):
    if page.file.src_path == "results.md":
        return fill(markdown)
    return markdown


if __name__ == "__main__":
    PAGE.write_text(fill(PAGE.read_text()))
    print(f"wrote {PAGE.relative_to(ROOT)}")
