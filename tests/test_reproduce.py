"""``pembjax reproduce`` at the hidden tiny scale (--scale tiny: 40 mm biaxial, 60 x 45 mm trapdoor cell).

One run per module (about 55 s of CPU); a second call must skip the stored stages, a lost stage is
redone from the cached sample to the same numbers (~20 s), bad options are refused.
"""
import json
import os

import pytest

from pembjax import cli
from pembjax.scenes import reproduce as R


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    rc = cli.main(["reproduce", "--scale", "tiny", "--out", str(out)])
    return rc, out


def test_report_files_and_keys(run):
    rc, out = run
    assert rc == 0
    for f in ("report.md", "report.json", "arching_vs_dem.png", "biaxial_curves.png", "biaxial_mohr.png",
              "trapdoor_efficacy.png", "trapdoor_displacement.png", "trapdoor_stress.png", "trapdoor_result.npz"):
        assert (out / f).stat().st_size > 0, f
    for st in R.STAGES:
        assert (out / "stages" / f"{st}.json").exists()
    rep = json.loads((out / "report.json").read_text())
    assert rep["scale"] == "tiny"
    assert set(("biaxial", "trapdoor", "models", "fit", "timing", "files")) <= set(rep)
    assert "in-silico" in rep["data_label"] and "not experimental" in rep["data_label"]
    md = (out / "report.md").read_text()
    assert "in-silico DEM data" in md and "## 4. Differentiable fit" in md
    t = rep["trapdoor"]
    for k in ("efficacy", "efficacy_initial", "external_failure_surface", "theta_deg", "unit_weight",
              "k_external", "inertial_number", "sigma_E", "held", "curve"):
        assert k in t, k
    for k in R.STAGES:
        tm = rep["timing"]["stages"][k]
        assert tm["wall_s"] > 0 and tm["cpu_s"] > 0 and tm["skipped"] is False


def test_physical_sanity(run):
    _, out = run
    rep = json.loads((out / "report.json").read_text())
    b, t, m, fi = rep["biaxial"], rep["trapdoor"], rep["models"], rep["fit"]
    # friction angles of a dense 3/4/5 mm disk packing at mu = 0.7
    assert len(b["friction_angle_eq4_deg"]) == 3
    assert all(15.0 < p < 45.0 for p in b["friction_angle_eq4_deg"])
    assert 5.0 < b["mohr_coulomb_friction_angle_deg"] < 45.0
    # efficacy: a fraction of the weight, starting near b / s, rising as the door moves (arching)
    assert 0.0 < t["efficacy_initial"] < 1.0 and 0.0 < t["efficacy"] < 1.0
    assert abs(t["efficacy_initial"] - t["area_ratio"]) < 0.1
    assert t["efficacy"] > t["efficacy_initial"] + 0.05
    # unit weight of rho = 7600 kg/m^3 disks at porosity ~0.18: about 61 kN/m^3
    assert 45e3 < t["unit_weight"] < 75e3
    assert 0.0 < t["inertial_number"] <= 1.1e-3
    assert m["dem_efficacy"] == t["efficacy"] and m["unit_weight"] == t["unit_weight"]
    for name in ("inclined", "terzaghi"):
        assert 0.0 < m["at_study_phi"][name] < 1.0
    f = fi["fits"]["phi"]
    assert f["success"] and abs(f["residual"]) < 1e-6
    assert 5.0 < f["value"] < 30.0
    assert f["stderr"] is None or f["stderr"] >= 0.0
    # the fitted model reproduces the DEM point it was fitted to
    assert abs(f["efficacy_model"] - t["efficacy"]) < 1e-6


def test_second_call_skips_finished_stages(run, capsys):
    _, out = run
    before = {st: (out / "stages" / f"{st}.json").read_text() for st in R.STAGES}
    capsys.readouterr()
    assert cli.main(["reproduce", "--scale", "tiny", "--out", str(out)]) == 0
    log = capsys.readouterr().err          # progress messages: the pembjax logger, on stderr
    for i, st in enumerate(R.STAGES):
        assert f"stage {i + 1}/4 {st}: done before" in log
        assert (out / "stages" / f"{st}.json").read_text() == before[st]
    rep = json.loads((out / "report.json").read_text())
    assert all(v["skipped"] for v in rep["timing"]["stages"].values())
    # a changed setting invalidates the affected stage (and the ones downstream) only
    cfg = R.make_config("tiny", stages=4)
    assert R.load_stage(str(out), "trapdoor", cfg["trapdoor"]) is None
    assert R.load_stage(str(out), "biaxial", cfg["biaxial"]) is not None


@pytest.mark.parametrize("argv, option", [
    (["--stages", "0"], "--stages"),
    (["--delta", "-0.01"], "--delta"),
    (["--delta", "0.2"], "--delta"),
    (["--inertial-number", "0.01"], "--inertial-number"),
    (["--seed", "-1"], "--seed"),
])
def test_bad_options_name_the_option_and_range(argv, option, capsys, tmp_path):
    assert cli.main(["reproduce", "--out", str(tmp_path / "x")] + argv) == 2
    err = capsys.readouterr().err
    assert f"error: {option} must" in err
    assert not os.path.exists(tmp_path / "x")


def test_a_lost_stage_is_redone_from_the_cached_sample_bit_for_bit(run, capsys):
    # as after a run killed during the trapdoor stage: the biaxial stage and the samples are on disk
    _, out = run
    old = json.loads((out / "stages" / "trapdoor.json").read_text())["result"]
    for st in ("trapdoor", "models", "fit"):
        (out / "stages" / f"{st}.json").unlink()
    capsys.readouterr()
    assert cli.main(["reproduce", "--scale", "tiny", "--out", str(out)]) == 0
    log = capsys.readouterr().err          # progress messages: the pembjax logger, on stderr
    assert "stage 1/4 biaxial: done before" in log
    assert "trapdoor: sample read from" in log and "stage 2/4 trapdoor: running" in log
    new = json.loads((out / "stages" / "trapdoor.json").read_text())["result"]
    assert new["efficacy"] == old["efficacy"] and new["held"] == old["held"]


def test_damaged_stage_files_are_redone_with_a_warning(run, capsys):
    """A bit-flipped or truncated stage file is redone (with a StoreWarning), never reused or a traceback;
    a damaged sample cache of a stored stage is not even read."""
    import warnings

    from pembjax import store
    _, out = run
    old = {st: json.loads((out / "stages" / f"{st}.json").read_text())["result"] for st in ("models", "fit")}
    p = out / "stages" / "models.json"
    text = p.read_text()
    p.write_text(text.replace('"', "'", 1))                          # one character changed
    q = out / "stages" / "fit.json"
    q.write_text(q.read_text()[:100])                                 # truncated
    s = out / "stages" / "trapdoor_sample.npz"
    s.write_bytes(s.read_bytes()[:200])
    capsys.readouterr()
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        assert cli.main(["reproduce", "--scale", "tiny", "--out", str(out)]) == 0
    msgs = [str(w.message) for w in rec if issubclass(w.category, store.StoreWarning)]
    assert any("models.json" in m for m in msgs) and any("fit.json" in m for m in msgs), msgs
    log = capsys.readouterr().err   # progress lines go to stderr (logging)
    assert "stage 1/4 biaxial: done before" in log and "stage 2/4 trapdoor: done before" in log
    assert "stage 3/4 models: running" in log and "stage 4/4 fit: running" in log
    timing = ("compile_s", "wall_s")                    # the fits' own timings: the only things that change

    def numbers(x):
        if isinstance(x, dict):
            return {k: numbers(v) for k, v in x.items() if k not in timing}
        return x

    for st in ("models", "fit"):
        new = json.loads((out / "stages" / f"{st}.json").read_text())["result"]
        assert numbers(new) == numbers(old[st]) and len(str(new)) > 200
        assert R.load_stage(str(out), st, json.loads((out / "stages" / f"{st}.json").read_text())["config"])


def test_registry_order_dependencies_and_keys():
    # the runner walks REGISTRY: the four stages in order, models and fit keyed by what they read upstream
    assert R.STAGES == ("biaxial", "trapdoor", "models", "fit") == tuple(R.REGISTRY)
    assert R.REGISTRY["models"].needs == R.REGISTRY["fit"].needs == ("biaxial", "trapdoor")
    cfgs = R.make_config("tiny")
    up = dict(biaxial=dict(mc=22.0, eq4=23.0), trapdoor=dict(E=0.7))
    assert "upstream" not in R.REGISTRY["biaxial"].config(cfgs, up)
    cfg = R.REGISTRY["models"].config(cfgs, up)
    assert cfg["upstream"] == up and R.stage_key("models", cfg) != R.stage_key(
        "models", R.REGISTRY["models"].config(cfgs, dict(up, trapdoor=dict(E=0.71))))
    stage = R.REGISTRY["fit"]
    with pytest.raises(ValueError, match="'fit'"):           # registered before the stages it needs
        R.pipeline.build_registry(stage)
    with pytest.raises(ValueError, match="'biaxial'"):       # a duplicate name
        R.pipeline.build_registry(R.REGISTRY["biaxial"], R.REGISTRY["biaxial"])
