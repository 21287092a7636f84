"""mkdocs hook: the home page takes its text from README.md, so the site and the README cannot drift.

A page line ``{{ readme("Heading") }}`` is replaced by the README's section under ``## Heading`` (up to
the next ``## `` heading); ``{{ readme_intro() }}`` by the text before the first ``## `` heading (without
the title). The README links to the site's pages by their paths in the repository (``docs/guides/...``,
``docs/img/...``), so that the links work on GitHub too; here they are rewritten relative to the page
that includes them. Links into the rest of the repository (``benchmarks/...``) are written as plain code
in the README and the pages, so they need no rewriting.
"""
import pathlib
import posixpath
import re

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"
CALL = re.compile(r"\{\{ *readme(_intro)?\((?:\"([^\"]*)\")?\) *\}\}")
DOCS_LINK = re.compile(r"\]\(docs/([^)\s]+)\)")


def _sections(text):
    parts = re.split(r"^## ", text, flags=re.M)
    return parts[0], {p.splitlines()[0].strip(): "## " + p for p in parts[1:]}


def relink(text, src_path):
    """README links ``](docs/X)`` as links from the page ``src_path`` (relative to docs/)."""
    here = posixpath.dirname(src_path)
    return DOCS_LINK.sub(lambda m: "](" + posixpath.relpath(m.group(1), here or ".") + ")", text)


def on_page_markdown(markdown, page, config, files):
    intro, sections = _sections(README.read_text())

    def sub(m):
        if m.group(1):
            return re.sub(r"^# .*\n", "", intro, count=1)
        name = m.group(2)
        if name not in sections:
            raise KeyError(f"README.md has no section '## {name}' (page {page.file.src_path})")
        return sections[name]

    return relink(CALL.sub(sub, markdown), page.file.src_path)
