"""Packaging and documentation hygiene: licence, single-source version, declared dependencies, and
documents that cite only files of the repository (never paths of a machine)."""

import ast
import importlib.metadata as md
import pathlib
import re
import subprocess
import sys

import pytest

import pembjax

ROOT = pathlib.Path(__file__).resolve().parents[1]
PYPROJECT = (ROOT / "pyproject.toml").read_text()


def _toml():
    try:
        import tomllib
    except ImportError:  # Python 3.10
        tomllib = pytest.importorskip("tomli")
    return tomllib.loads(PYPROJECT)


def test_license_file_matches_pyproject():
    proj = _toml()["project"]
    assert proj["license"] == "MIT" and "LICENSE" in proj["license-files"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "pembjax developers" in text


def test_version_has_one_source():
    assert pembjax.__version__ == md.version("pembjax") == _toml()["project"]["version"]
    assert not re.search(r"__version__ = \"\d+\.\d", (ROOT / "pembjax" / "__init__.py").read_text())


def _third_party_imports():
    names = set()
    for f in (ROOT / "pembjax").rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return {n for n in names if n not in sys.stdlib_module_names and n not in ("pembjax", "__future__")}


def test_every_imported_package_is_a_declared_dependency():
    toml = _toml()
    declared = {re.split(r"[<>=!~\[ ;]", d, maxsplit=1)[0].lower() for d in toml["project"]["dependencies"]}
    # optional features import their library only when used (progress bars, the dask cluster backend)
    optional = {
        re.split(r"[<>=!~\[ ;]", d, maxsplit=1)[0].lower()
        for extra in ("progress", "cluster")
        for d in toml["project"]["optional-dependencies"][extra]
    }
    declared |= optional
    dist_of = md.packages_distributions()
    missing = []
    for mod in sorted(_third_party_imports()):
        dists = {d.lower() for d in dist_of.get(mod, [mod])}
        if not dists & declared:
            missing.append((mod, sorted(dists)))
    assert not missing, missing
    assert {"equinox", "optimistix", "diffrax", "optax", "scipy"} <= declared


def test_extras_and_metadata():
    proj = _toml()["project"]
    extras = proj["optional-dependencies"]
    assert any(d.startswith("jax[cuda12]") for d in extras["cuda12"])
    assert any(d.startswith("mkdocs") for d in extras["docs"])
    assert any(d.startswith("mkdocstrings[python]") for d in extras["docs"])
    assert any(c.startswith("Programming Language :: Python :: 3") for c in proj["classifiers"])
    assert all(u.startswith("https://") for u in proj.get("urls", {}).values())


def _tracked_files():
    try:
        out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
        files = [ROOT / f for f in out.splitlines()]
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [
        f
        for f in files
        if f.is_file()
        and f.suffix in (".py", ".md", ".ipynb", ".json", ".toml", ".yml", "")
        and "tests" not in f.relative_to(ROOT).parts
    ]


def test_no_paths_of_a_machine_outside_tests():
    pat = re.compile(r"(/work/|/tmp/|/root/|/home/)")
    bad = [
        f"{f.relative_to(ROOT)}:{i}"
        for f in _tracked_files()
        for i, line in enumerate(f.read_text(errors="replace").splitlines(), 1)
        if pat.search(line)
    ]
    assert not bad, bad


CITED = re.compile(r"(?<![\w/.-])((?:tests|benchmarks|notebooks|pembjax|docs)/[\w/.-]+\.(?:py|md|ipynb|csv|json|png))")


def test_documents_cite_only_files_that_exist():
    bad = []
    for f in _tracked_files() + sorted((ROOT / "tests").glob("*.py")):
        text = f.read_text(errors="replace")
        if "NOTES.md" in text and f.name != "test_packaging.py":
            bad.append(f"{f.relative_to(ROOT)}: NOTES.md (outside the repository)")
        for m in CITED.finditer(text):
            if not (ROOT / m.group(1)).exists():
                bad.append(f"{f.relative_to(ROOT)}: {m.group(1)}")
    assert not bad, bad
