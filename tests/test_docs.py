"""The documentation site (mkdocs.yml, docs/): its home page maps the pages, and every
module of pembjax that is not a CLI module has an API reference entry. The build itself
(``mkdocs build --strict``) runs in .ci/run after the tests, and here when mkdocs is installed."""

import importlib.util
import pathlib
import re
import shutil
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_the_home_page_maps_the_docs():
    """docs/index.md is the site's own home page (not a copy of the README): it links every page of the nav."""
    index = (ROOT / "docs" / "index.md").read_text()
    nav = re.findall(r":\s*([\w/.-]+\.md)\s*$", (ROOT / "mkdocs.yml").read_text(), re.M)
    assert len(nav) >= 10
    missing = [p for p in nav if p != "index.md" and f"]({p})" not in index]
    assert not missing, missing
    assert "{{ readme" not in index


def test_every_library_module_has_an_api_entry():
    api = "\n".join(p.read_text() for p in (ROOT / "docs" / "api").glob("*.md"))
    documented = set(re.findall(r"^::: (pembjax[\w.]*)", api, re.M))
    modules = {".".join(p.relative_to(ROOT).with_suffix("").parts) for p in (ROOT / "pembjax").rglob("*.py")}
    modules = {m.removesuffix(".__init__") for m in modules if not m.endswith(("cli", "__main__"))}
    modules -= {"pembjax", "pembjax.peers", "pembjax.scenes.demo"}
    assert modules <= documented, sorted(modules - documented)


@pytest.mark.skipif(
    importlib.util.find_spec("mkdocs") is None or shutil.which("mkdocs") is None,
    reason="mkdocs not installed (pip install -e '.[docs]')",
)
def test_mkdocs_build_strict(tmp_path):
    r = subprocess.run(
        ["mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert (tmp_path / "site" / "api" / "dem" / "index.html").exists()
