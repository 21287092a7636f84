"""The python code blocks of the README and of the documentation pages that hold the quickstarts run as
written (in this order, in one fresh interpreter), so they cannot drift from the package. The shell
commands of the same pages: tests/test_doc_commands.py."""

import os
import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
# the pages whose python blocks run, in order (the Dumper block of pse-case.md uses the quickstart's scene)
PAGES = ["README.md", "docs/quickstart-dem.md", "docs/arching.md", "docs/guides/pse-case.md"]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
BLOCKS = [b for p in PAGES for b in BLOCK.findall((ROOT / p).read_text())]


def test_readme_has_its_quickstarts():
    assert BLOCK.findall(README) and len(BLOCKS) >= 4
    every = {
        p.relative_to(ROOT).as_posix()
        for p in [ROOT / "README.md", *(ROOT / "docs").rglob("*.md")]
        if BLOCK.search(p.read_text())
    }
    assert every <= set(PAGES), sorted(every - set(PAGES))  # no python block goes unrun
    head = README.splitlines()[:6]  # the two commands stay the README's first lines
    assert 'python3 -m venv .venv && . .venv/bin/activate && pip install -e ".[test]" && pembjax reproduce' in head
    assert "python -m pytest -q" in head


def test_readme_python_blocks_run(tmp_path):
    script = tmp_path / "readme_blocks.py"
    script.write_text("\n\n".join(BLOCKS))
    env = dict(os.environ, MPLBACKEND="Agg")
    env.pop("PEMBJAX_CI_SMALL", None)
    r = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=1200, env=env
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "(300, 2) (300, 2)" in r.stdout  # the DEM quickstart's first print
