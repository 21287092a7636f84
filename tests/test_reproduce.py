"""``pembjax reproduce`` at the hidden tiny scale (--scale tiny: 40 mm biaxial, 60 x 45 mm trapdoor cell).

One run per module (about 60 s of CPU), in a fresh process allowed every core of the machine, so that
the biaxial stage and the trapdoor case run side by side in two worker processes where the machine has
two cores; a second call (in this process, one core) must skip the stored stages, a lost stage is
redone to the same numbers bit for bit (~20 s), a case interrupted midway resumes from its checkpoint
to the same numbers, bad options are refused.
"""

import json
import os
import pathlib
import subprocess
import sys

import pytest

from pembjax import cli
from pembjax.scenes import reproduce as R

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY = R.make_config("tiny")
STAGES = tuple(R.registry(TINY))
CASE = STAGES[1]


# the child undoes the test worker's pinning (conftest) before JAX starts, so the pipeline sees every core
# (done in the child itself: a preexec_fn would fork this multithreaded JAX process)
ALL_CORES = (
    "import os, runpy, sys\n"
    "if hasattr(os, 'sched_setaffinity'): os.sched_setaffinity(0, range(os.cpu_count() or 1))\n"
    "sys.argv = ['pembjax'] + sys.argv[1:]\n"
    "runpy.run_module('pembjax', run_name='__main__')\n"
)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run(
        [sys.executable, "-c", ALL_CORES, "reproduce", "--scale", "tiny", "--out", str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
        cwd=ROOT,
    )
    return p.returncode, out, p


def test_report_files_and_keys(run):
    rc, out, p = run
    assert rc == 0, p.stderr[-3000:]
    for f in (
        "report.md",
        "report.json",
        "arching_vs_dem.png",
        "biaxial_curves.png",
        "biaxial_mohr.png",
        f"{CASE}/trapdoor_efficacy.png",
        f"{CASE}/trapdoor_displacement.png",
        f"{CASE}/trapdoor_stress.png",
        f"{CASE}/trapdoor_result.npz",
    ):
        assert (out / f).stat().st_size > 0, f
    assert STAGES == ("biaxial", "trapdoor_s60_b30_h45mm", "models", "fit")
    for st in STAGES:
        assert (out / "stages" / f"{st}.json").exists()
    assert not list((out / "stages").glob("*.checkpoint"))  # a finished case leaves no checkpoint
    rep = json.loads((out / "report.json").read_text())
    assert rep["scale"] == "tiny"
    assert set(("biaxial", "cases", "models", "fit", "timing", "files", "study_comparison")) <= set(rep)
    assert "in-silico" in rep["data_label"] and "not experimental" in rep["data_label"]
    md = (out / "report.md").read_text()
    assert "in-silico DEM data" in md and "## 4. Differentiable fit" in md and "## 2.1 Trapdoor case" in md
    assert f"]({CASE}/trapdoor_displacement.png)" in md
    (t,) = rep["cases"]
    for k in (
        "s",
        "b",
        "h",
        "n_particles",
        "efficacy",
        "efficacy_initial",
        "external_failure_surface",
        "theta_deg",
        "unit_weight",
        "k_external",
        "inertial_number",
        "sigma_E",
        "held",
        "curve",
        "name",
        "seed",
    ):
        assert k in t, k
    assert t["name"] == CASE and rep["files"][CASE]["npz"] == f"{CASE}/trapdoor_result.npz"
    for k in STAGES:
        tm = rep["timing"]["stages"][k]
        assert tm["wall_s"] > 0 and tm["cpu_s"] > 0 and tm["skipped"] is False
    assert rep["timing"]["this_run_wall_s"] > 0


def test_stages_without_upstream_run_side_by_side_where_two_cores_are(run):
    _, out, p = run
    rep = json.loads((out / "report.json").read_text())
    if (os.cpu_count() or 1) < 2:
        assert "side_by_side" not in rep["timing"]
        pytest.skip("one core: the stages ran one after the other")
    sbs = rep["timing"]["side_by_side"]
    assert sbs["backend"] == "local-pool" and sbs["workers"] == 2 and sorted(sbs["stages"]) == ["biaxial", CASE]
    assert len({tuple(c) for c in sbs["cores"]}) == 2  # one core each
    assert f"[{CASE}] [reproduce] {CASE}: starting" in p.stderr and "running side by side" in p.stderr


def test_physical_sanity(run):
    _, out, _ = run
    rep = json.loads((out / "report.json").read_text())
    b, (t,), m, fi = rep["biaxial"], rep["cases"], rep["models"], rep["fit"]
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
    (mc,) = m["cases"]
    assert mc["dem_efficacy"] == t["efficacy"] and mc["unit_weight"] == t["unit_weight"]
    for name in ("inclined", "terzaghi"):
        assert 0.0 < mc["at_study_phi"][name] < 1.0
    f = fi["fits"]["phi"]
    assert f["success"] and abs(f["residual"][0]) < 1e-6
    assert 5.0 < f["value"] < 30.0
    assert f["stderr"] is None or f["stderr"] >= 0.0
    # the fitted model reproduces the DEM point it was fitted to
    assert abs(f["efficacy_model"][0] - t["efficacy"]) < 1e-6


def test_second_call_skips_finished_stages(run, capsys):
    _, out, _ = run
    before = {st: (out / "stages" / f"{st}.json").read_text() for st in STAGES}
    capsys.readouterr()
    assert cli.main(["reproduce", "--scale", "tiny", "--out", str(out)]) == 0
    log = capsys.readouterr().err  # progress messages: the pembjax logger, on stderr
    for i, st in enumerate(STAGES):
        assert f"stage {i + 1}/4 {st}: done before" in log
        assert (out / "stages" / f"{st}.json").read_text() == before[st]
    rep = json.loads((out / "report.json").read_text())
    assert all(v["skipped"] for v in rep["timing"]["stages"].values())
    # a changed setting invalidates the affected stage (and the ones downstream) only
    cfg = R.make_config("tiny", stages=4)
    assert R.load_stage(str(out), CASE, cfg["cases"][CASE]) is None
    assert R.load_stage(str(out), "biaxial", cfg["biaxial"]) is not None


@pytest.mark.parametrize(
    "argv, option",
    [
        (["--stages", "0"], "--stages"),
        (["--delta", "-0.01"], "--delta"),
        (["--delta", "0.2"], "--delta"),
        (["--inertial-number", "0.01"], "--inertial-number"),
        (["--seed", "-1"], "--seed"),
        (["--jobs", "0"], "--jobs"),
        (["--jobs", "100000"], "--jobs"),
    ],
)
def test_bad_options_name_the_option_and_range(argv, option, capsys, tmp_path):
    assert cli.main(["reproduce", "--out", str(tmp_path / "x")] + argv) == 2
    err = capsys.readouterr().err
    assert f"error: {option} must" in err
    assert not os.path.exists(tmp_path / "x")


def test_a_lost_stage_is_redone_bit_for_bit(run, capsys):
    # as after a run killed during the trapdoor stage: the biaxial stage is on disk; the case, made in a
    # worker process before, is made again in this one to the same numbers
    _, out, _ = run
    old = json.loads((out / "stages" / f"{CASE}.json").read_text())["result"]
    for st in (CASE, "models", "fit"):
        (out / "stages" / f"{st}.json").unlink()
    capsys.readouterr()
    assert cli.main(["reproduce", "--scale", "tiny", "--out", str(out)]) == 0
    log = capsys.readouterr().err  # progress messages: the pembjax logger, on stderr
    assert "stage 1/4 biaxial: done before" in log and f"stage 2/4 {CASE}: running" in log
    new = json.loads((out / "stages" / f"{CASE}.json").read_text())["result"]
    assert new["efficacy"] == old["efficacy"] and new["held"] == old["held"] and new["curve"] == old["curve"]


def test_a_case_interrupted_midway_resumes_from_its_checkpoint(run, tmp_path):
    """A case stopped inside its second lowering stage (by a chunk hook raising KeyboardInterrupt, as
    Ctrl-C would) leaves its checkpoint folder; run again, it resumes from it to the uninterrupted numbers."""
    from pembjax.dem.runner import chunk_hook
    from pembjax.scenes.reproduce import stages as ST

    _, out, _ = run
    old = json.loads((out / "stages" / f"{CASE}.json").read_text())["result"]
    cfg = TINY["cases"][CASE]

    def stop(done, total, state):
        if done > 0:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt), chunk_hook(stop, labels="trapdoor:lower 2/"):
        ST.stage_case(cfg, str(tmp_path), CASE, progress=False)
    (ck,) = (tmp_path / "stages").glob(f"{CASE}.*.checkpoint")
    assert any(ck.iterdir())
    new = ST.stage_case(cfg, str(tmp_path), CASE, progress=False)
    assert new["resumed"], "nothing was taken from the checkpoint"
    assert new["efficacy"] == old["efficacy"] and new["held"] == old["held"] and new["curve"] == old["curve"]


def test_damaged_stage_files_are_redone_with_a_warning(run, capsys):
    """A bit-flipped or truncated stage file is redone (with a StoreWarning), never reused or a traceback;
    a damaged sample cache of a stored stage is not even read."""
    import warnings

    from pembjax import store

    _, out, _ = run
    old = {st: json.loads((out / "stages" / f"{st}.json").read_text())["result"] for st in ("models", "fit")}
    p = out / "stages" / "models.json"
    text = p.read_text()
    p.write_text(text.replace('"', "'", 1))  # one character changed
    q = out / "stages" / "fit.json"
    q.write_text(q.read_text()[:100])  # truncated
    s = out / "stages" / "biaxial_sample.npz"
    s.write_bytes(s.read_bytes()[:200])
    capsys.readouterr()
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        assert cli.main(["reproduce", "--scale", "tiny", "--out", str(out)]) == 0
    msgs = [str(w.message) for w in rec if issubclass(w.category, store.StoreWarning)]
    assert any("models.json" in m for m in msgs) and any("fit.json" in m for m in msgs), msgs
    log = capsys.readouterr().err  # progress lines go to stderr (logging)
    assert "stage 1/4 biaxial: done before" in log and f"stage 2/4 {CASE}: done before" in log
    assert "stage 3/4 models: running" in log and "stage 4/4 fit: running" in log
    timing = ("compile_s", "wall_s")  # the fits' own timings: the only things that change

    def numbers(x):
        if isinstance(x, dict):
            return {k: numbers(v) for k, v in x.items() if k not in timing}
        return x

    for st in ("models", "fit"):
        new = json.loads((out / "stages" / f"{st}.json").read_text())["result"]
        assert numbers(new) == numbers(old[st]) and len(str(new)) > 200
        assert R.load_stage(str(out), st, json.loads((out / "stages" / f"{st}.json").read_text())["config"])


def test_registry_order_dependencies_and_keys():
    # the runner walks the registry: biaxial, the cases, then models and fit, keyed by what they read upstream
    reg = R.registry(TINY)
    assert STAGES == tuple(reg)
    assert reg["models"].needs == reg["fit"].needs == ("biaxial", CASE)
    assert reg["biaxial"].needs == reg[CASE].needs == ()
    up = {"biaxial": dict(mc=22.0, eq4=23.0), CASE: dict(E=0.7)}
    assert "upstream" not in reg["biaxial"].config(TINY, up)
    assert reg[CASE].config(TINY, up) == TINY["cases"][CASE]
    cfg = reg["models"].config(TINY, up)
    assert cfg["upstream"] == up and R.stage_key("models", cfg) != R.stage_key(
        "models", reg["models"].config(TINY, dict(up, **{CASE: dict(E=0.71)}))
    )
    stage = reg["fit"]
    with pytest.raises(ValueError, match="'fit'"):  # registered before the stages it needs
        R.pipeline.build_registry(stage)
    with pytest.raises(ValueError, match="'biaxial'"):  # a duplicate name
        R.pipeline.build_registry(reg["biaxial"], reg["biaxial"])


def test_default_scale_is_the_studys_size():
    """The default: the production 200 mm biaxial test and two full-size cases with b = 100 mm, one each
    side of h = s - b (an external surface in each of three seeds, and none); --full adds case 1A."""
    cfg = R.make_config("default")
    assert cfg["biaxial"]["size"] == 0.2 and cfg["biaxial"]["inertial_number"] == 1.25e-4
    cases = list(cfg["cases"].values())
    assert [c["b"] for c in cases] == [0.1, 0.1]
    assert any(c["h"] > c["s"] - c["b"] for c in cases) and any(c["h"] < c["s"] - c["b"] for c in cases)
    from pembjax.scenes.reproduce.report import MEASURED_SEED_SCATTER

    ext = [c for c in cases if c["h"] > c["s"] - c["b"]][0]
    sc = MEASURED_SEED_SCATTER[(ext["s"], ext["h"])]
    assert sc["n_external"] == sc["n_seeds"] == 3
    full = R.make_config("full")["cases"]
    assert R.case_stage_name(dict(R.CASE_1A, seed=0)) in full and len(full) == 3
    over = R.make_config("default", seed=2, delta=0.01, stages=4, inertial_number=5e-5)["cases"]
    assert all(
        c["seed"] == 2 and c["delta_max"] == 0.01 and c["stages"] == 4 and c["inertial_number_target"] == 5e-5
        for c in over.values()
    )
    assert all(n.endswith("_seed2") for n in over)


def test_chi2_tail_and_a_fit_that_one_parameter_does_not_carry():
    scipy_stats = pytest.importorskip("scipy.stats")
    from pembjax.scenes.reproduce import stages as ST

    for chi2, dof in ((46.77, 1), (1.0, 1), (3.2, 2), (7.1, 3), (12.0, 6), (0.0, 4), (30.0, 11)):
        assert ST.chi2_sf(chi2, dof) == pytest.approx(scipy_stats.chi2.sf(chi2, dof), rel=1e-12, abs=1e-300)
    assert ST.misfit(4.0, 1, 0.5, True)["stderr_with_misfit"] == pytest.approx(1.0)
    assert ST.misfit(0.5, 1, 0.5, True)["stderr_with_misfit"] == 0.5  # never narrowed below the data's
    assert ST.misfit(4.0, 0, 0.5, True) == {} and ST.misfit(4.0, 2, 0.5, False) == {}
    # two cases whose E differ far more than the inclined model's with one phi: flagged, SE widened
    cases = [
        dict(name="a", s=0.32, b=0.1, h=0.5, efficacy=0.70, sigma_E=0.02, unit_weight=6.2e4),
        dict(name="b", s=0.32, b=0.1, h=0.2, efficacy=0.46, sigma_E=0.026, unit_weight=6.0e4),
    ]
    out = ST.stage_fit(dict(model_phi="origin", closed_form=True), cases, dict(friction_angle_deg=23.5))
    f = out["fits"]["phi"]
    assert f["n_data"] == 2 and len(f["residual"]) == 2 and f["model_carries_data"] is False
    assert f["p_value"] < 1e-6 and f["stderr_with_misfit"] > 3 * f["stderr"]
    assert out["data"]["case"] == ["a", "b"] and out["unit_weight"] == pytest.approx(6.1e4)
