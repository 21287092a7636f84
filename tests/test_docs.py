"""The documentation site (mkdocs.yml, docs/): its pages include README sections that exist, and every
module of pembjax that is not a CLI module has an API reference entry. The build itself
(``mkdocs build --strict``) runs in .ci/run after the tests, and here when mkdocs is installed."""
import importlib.util
import pathlib
import re
import shutil
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("pembjax_docs_hooks", ROOT / "docs" / "hooks.py")
hooks = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hooks)


class _Page:
    class file:
        src_path = "test.md"


def test_every_included_readme_section_exists():
    pages = sorted((ROOT / "docs").glob("*.md"))
    calls = [m for p in pages for m in hooks.CALL.finditer(p.read_text())]
    assert len(calls) >= 5
    for p in pages:
        out = hooks.on_page_markdown(p.read_text(), _Page, None, None)
        assert "{{ readme" not in out
    with pytest.raises(KeyError, match="no section"):
        hooks.on_page_markdown('{{ readme("No such heading") }}', _Page, None, None)


def test_the_home_page_is_the_whole_readme():
    intro, sections = hooks._sections((ROOT / "README.md").read_text())
    index = (ROOT / "docs" / "index.md").read_text()
    included = {m.group(2) for m in hooks.CALL.finditer(index) if not m.group(1)}
    assert "{{ readme_intro() }}" in index and included == set(sections), sorted(set(sections) ^ included)
    # the README's links to the site's pages are rewritten relative to the page that includes them
    out = hooks.on_page_markdown(index, _Page, None, None)
    assert "](docs/" not in out and "](img/reproduce_s320_h500_displacement.png)" in out
    assert hooks.relink("[a](docs/guides/calibrate.md)", "guides/sweeps.md") == "[a](calibrate.md)"


def test_every_library_module_has_an_api_entry():
    api = "\n".join(p.read_text() for p in (ROOT / "docs" / "api").glob("*.md"))
    documented = set(re.findall(r"^::: (pembjax[\w.]*)", api, re.M))
    modules = {".".join(p.relative_to(ROOT).with_suffix("").parts) for p in (ROOT / "pembjax").rglob("*.py")}
    modules = {m.removesuffix(".__init__") for m in modules if not m.endswith(("cli", "__main__"))}
    modules -= {"pembjax", "pembjax.peers", "pembjax.scenes.demo"}
    assert modules <= documented, sorted(modules - documented)


@pytest.mark.skipif(importlib.util.find_spec("mkdocs") is None or shutil.which("mkdocs") is None,
                    reason="mkdocs not installed (pip install -e '.[docs]')")
def test_mkdocs_build_strict(tmp_path):
    r = subprocess.run(["mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (tmp_path / "site" / "api" / "dem" / "index.html").exists()
