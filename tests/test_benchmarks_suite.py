"""benchmarks/ as a suite: ``python -m benchmarks`` lists every script, each answers ``--help``, the scripts
stay small and share their helpers through benchmarks/common.py (no sys.path tricks, no private imports
from another script), and the results page (docs/results.md) is generated from the result files."""

import ast
import importlib.util
import json
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
HELPERS = {"__init__", "__main__", "common"}
SCRIPTS = sorted(p.stem for p in BENCH.glob("*.py") if p.stem not in HELPERS and not p.stem.endswith("_lib"))
MODULES = {p.stem for p in BENCH.glob("*.py")}


def _run(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "benchmarks", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


def test_the_entry_point_lists_every_benchmark_script():
    r = _run()
    assert r.returncode == 0, r.stderr
    listed = {ln.split()[0] for ln in r.stdout.splitlines() if ln.startswith("  ")}
    assert listed == set(SCRIPTS), sorted(listed ^ set(SCRIPTS))
    assert _run("--list").stdout == r.stdout
    assert _run("no_such_benchmark").returncode == 2


@pytest.mark.parametrize("name", SCRIPTS)
def test_each_benchmark_answers_help(name):
    r = _run(name, "--help", timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "usage:" in r.stdout


@pytest.mark.parametrize("name", sorted(MODULES))
def test_scripts_are_small_and_import_no_private_names_of_another(name):
    text = (BENCH / f"{name}.py").read_text()
    assert len(text.splitlines()) <= 450, f"benchmarks/{name}.py: {len(text.splitlines())} lines (at most 450)"
    assert not re.search(r"sys\.path\s*(\.\s*(insert|append|extend)|\[|\+?=)", text), f"{name}: sys.path changed"
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.ImportFrom) and node.module:
            mod = node.module.removeprefix("benchmarks.")
            if mod in MODULES:
                private = [a.name for a in node.names if a.name.startswith("_")]
                assert not private, f"{name}: from {node.module} import {private}"


def test_machine_info_is_defined_once():
    for p in BENCH.glob("*.py"):
        if p.stem != "common":
            assert "/proc/cpuinfo" not in p.read_text() and "model name" not in p.read_text(), p.name


def _hook():
    spec = importlib.util.spec_from_file_location("pembjax_results_hook", ROOT / "docs" / "hooks" / "results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_results_page_is_current_and_lists_every_result_file():
    hook = _hook()
    page = (ROOT / "docs" / "results.md").read_text()
    assert hook.fill(page) == page, "docs/results.md is stale: run python docs/hooks/results.py"
    ok, raw = hook.load()
    assert {d["benchmark"] for _, d in ok} >= {"dem_throughput", "trapdoor", "calibration_targets"}
    for name, d in ok:
        assert set(d["machine"]) >= {"cpu", "cores"}, name
        for h in d["headline"]:
            assert set(h) == {"quantity", "value", "unit", "peer", "peer_value", "ratio"}, name
    for name in [n for n, _ in ok] + raw:
        assert f"`{name}`" in page


def test_the_hook_skips_a_file_without_the_schema(tmp_path, monkeypatch):
    hook = _hook()
    (tmp_path / "old.json").write_text(json.dumps([{"case": "A"}]))
    (tmp_path / "broken.json").write_text("{")
    spec = importlib.util.spec_from_file_location("bench_common", BENCH / "common.py")
    common = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(common)
    common.write_result(
        "demo",
        "python -m benchmarks demo",
        [common.headline("speed", 2.0, "x/s", "peer", 1.0)],
        raw={"a": 1},
        path=tmp_path / "demo.json",
    )
    monkeypatch.setattr(hook, "RESULTS", tmp_path)
    ok, raw = hook.load()
    assert [n for n, _ in ok] == ["demo.json"] and raw == ["broken.json", "old.json"]
    text = hook.table()
    assert "**2 x/s**" in text and "peer: 1 x/s" in text and "| 2x |" in text and "`old.json`" in text


def test_every_number_the_readme_quotes_is_on_the_results_page():
    readme = (ROOT / "README.md").read_text()
    page = (ROOT / "docs" / "results.md").read_text()
    for num in re.findall(r"\*\*([\d.]+)(?: %|x| deg| min| of \d+)?", readme):
        assert num in page, f"README quotes {num}, which docs/results.md does not show"
    for bad in ("EPYC", "Xeon", " VM", "Dec 20", " Dec "):
        assert bad not in readme, bad
