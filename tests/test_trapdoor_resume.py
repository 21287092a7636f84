"""Resumable trapdoor runs: kill a grid run (SIGKILL) after a checkpoint appears, rerun, compare bit-for-bit.

The DEM test runs ``pembjax trapdoor-grid`` with one tiny case (s = 60 mm, b = 20 mm, h = 40 mm, ~170
disks from a short radius expansion, 1 mm in 2 held stages, a checkpoint every runner chunk) in
subprocesses: once uninterrupted, once killed as soon as the first lowering checkpoint is on disk, and
once more in the killed run's folder. The subprocesses share a JAX persistent compilation cache (in the
test's temporary folder) so that only the first one compiles; compiled programs are the same either way.
The grid bookkeeping (skipping finished cases, rows written as each case finishes, refusing a folder
written with other options) is tested in-process with a stand-in for the DEM run.
"""

import argparse
import csv
import dataclasses
import glob
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from dem_helpers import subprocess_env

from pembjax.scenes import trapdoor as T
from pembjax.scenes.trapdoor import grid_cli

CASE = [
    "--s",
    "0.06",
    "--h",
    "0.04",
    "--b",
    "0.02",
    "--delta",
    "0.001",
    "--inertial-number",
    "1e-3",
    "--records",
    "4",
    "--stages",
    "2",
    "--sample",
    "radius_expansion",
    "--sample-options",
    '{"stages": 6, "steps_per_stage": 400}',
    "--checkpoint-every",
    "1",
]
NAME = T.case_name(0.06, 0.02, 0.04)


def _cmd(out, command="trapdoor-grid"):
    return [sys.executable, "-m", "pembjax.cli", command, *CASE, "--no-plots", "--json", "--out", str(out)]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    return subprocess_env(tmp_path_factory.mktemp("jax_cache"))


def _run(out, env, command="trapdoor-grid", extra=()):
    p = subprocess.run(
        _cmd(out, command) + list(extra), env=env, capture_output=True, text=True, timeout=1800
    )  # a hang guard only (a busy machine is slow, not wrong)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout)


def test_killed_grid_run_resumes_bit_for_bit(tmp_path, env):
    ref_out, out = tmp_path / "uninterrupted", tmp_path / "killed"
    # the reference: one uninterrupted case without any checkpoint (also fills the compilation cache)
    ref = _run(ref_out, env, "trapdoor", ["--no-models"])
    # start again in another folder and kill it as soon as the first lowering checkpoint exists
    proc = subprocess.Popen(_cmd(out), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    target = out / "cases" / NAME / "checkpoint" / "lower_0.npz"
    # no time limit on the wait (a busy machine is slow, not wrong): the loop ends when the checkpoint
    # appears or the run ends without it
    while not target.exists():
        assert proc.poll() is None, "the run ended before its first lowering checkpoint"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "cases" / NAME / "summary.json").exists()  # killed before the case finished
    assert not (out / "trapdoor_grid_table.csv").exists()
    ckdir = out / "cases" / NAME / "checkpoint"
    from pembjax import store

    t_sample = store.peek_meta(str(ckdir / "sample.npz"))["info"]["case_wall_time_s"]
    from pembjax.dem.run_checkpoints import checkpoint_wall_time

    t_lower0 = checkpoint_wall_time(str(ckdir / "lower_0.npz"))
    got = _run(out, env)  # resume
    with open(out / "cases" / NAME / "summary.json") as f:
        sm = json.load(f)
    # the wall times count the phases done before the kill (read back from the checkpoint folder)
    wt = sm["wall_time_s"]
    assert t_sample > 0 and t_lower0 > 0
    # exact: a sample read back from the folder is credited with the time it took to make (no tolerance,
    # so the assertion does not depend on how busy the machine is)
    assert wt["sample"] == t_sample
    assert wt["lower"] >= t_lower0 and wt["total"] >= wt["sample"] + wt["settle"] + wt["lower"]
    # it resumed (sample, settled state and the first lowering stage read back), did not start over
    assert {"sample", "settle", "lower_0"} <= set(sm["resumed"])
    # every scalar and curve of the summary, and every array of the result (curves, positions,
    # displacement and stress fields), bit-for-bit those of the uninterrupted run
    common = set(ref) - {"wall_time_s", "files"}
    assert common <= set(sm) and len(common) > 30
    assert {k: sm[k] for k in common} == {k: ref[k] for k in common}
    with np.load(ref_out / "trapdoor_result.npz") as a, np.load(out / "cases" / NAME / "result.npz") as b:
        assert sorted(a.files) == sorted(b.files) and "positions_end" in a.files
        for k in a.files:
            assert np.array_equal(a[k], b[k], equal_nan=True), k
        assert len(a["held_efficacy"]) == 3 and np.all(a["held_efficacy"][1:] > a["held_efficacy"][0])
    row = got["cases"][0]
    assert row["E"] == ref["efficacy"] and row["h_gt_s_minus_b"] is False  # h = s - b = 40 mm


# ------------------------------------------------------------------ grid bookkeeping (no DEM)


class _Fake:
    """Stand-in for trapdoor_test: a result whose E and external surface depend on (s, h)."""

    def __init__(self, template, fail_at=None):
        self.template, self.fail_at, self.calls = template, fail_at, []

    def __call__(self, case, **kw):  # the grid passes one TrapdoorCase per run
        s, h, b = case.s, case.h, case.b
        kw = dict(dataclasses.asdict(case), **kw)
        self.calls.append((s, h, b, kw))
        if self.fail_at is not None and len(self.calls) == self.fail_at:
            raise KeyboardInterrupt("simulated interruption")
        return dataclasses.replace(
            self.template,
            s=s,
            h=h,
            b=b,
            external_failure_surface=h > 0.5 * s,
            held_efficacy=self.template.held_efficacy * (1 + h),
            checkpoint={"dir": kw["checkpoint_dir"], "resumed": []},
        )


@pytest.fixture(scope="module")
def template():
    """A hand-made TrapdoorResult (no DEM run) as the stand-in's template."""
    rng = np.random.default_rng(0)
    n = 4
    z = np.zeros(n)
    return T.TrapdoorResult(
        s=0.1,
        b=0.02,
        h=0.1,
        n_particles=10,
        weight=1.0,
        surface=0.1,
        porosity=0.2,
        unit_weight=6e4,
        unit_weight_mean=6e4,
        equilibrium_imbalance=0.0,
        stress_y=z,
        stress_zz=z,
        stress_xx=z,
        speed=1e-3,
        inertial_number=1e-4,
        free_fall_lag=0.0,
        delta=np.linspace(0, 1e-3, n),
        pile_force=z,
        trapdoor_force=z,
        efficacy=np.linspace(0.2, 0.5, n),
        pile_stress=z,
        soil_stress=z,
        support=np.ones(n),
        held_delta=np.linspace(0, 1e-3, n),
        held_efficacy=np.array([0.2, 0.4, 0.45, 0.47]) + 0.01 * rng.random(n),
        held_pile_stress=z,
        held_soil_stress=z,
        held_support=np.ones(n),
        positions_start=np.zeros((10, 2)),
        positions_end=np.zeros((10, 2)),
        radii=np.ones(10),
        displacement=dict(x=z, y=z, ux=z, uy=z, count=z),
        surfaces=dict(zone=z, w=z, rows_stable=z, external=[], internal=[]),
        external_failure_surface=False,
        theta_deg=None,
        k_external=None,
        field_initial=dict(k=z),
        field_final=dict(k=z),
        steps=dict(settle=1, lower=2, hold=3),
        wall_time_s=dict(total=1.0),
    )


def _parser():
    p = argparse.ArgumentParser()
    grid_cli.register(p.add_subparsers(dest="command"))
    return p


def _table(out):
    with open(os.path.join(out, "trapdoor_grid_table.csv")) as f:
        return list(csv.DictReader(f))


def test_grid_writes_each_case_when_it_finishes_and_skips_finished_cases(template, tmp_path, monkeypatch, capsys):
    argv = [
        "trapdoor-grid",
        "--s",
        "0.1,0.2",
        "--h",
        "0.05,0.15",
        "--b",
        "0.02",
        "--stages",
        "3",
        "--json",
        "--jobs",
        "1",
        "--out",
        str(tmp_path),
    ]  # in this process: the stand-in replaces the DEM run
    fake = _Fake(template, fail_at=3)
    monkeypatch.setattr(T, "trapdoor_test", fake)
    args = _parser().parse_args(argv)
    with pytest.raises(KeyboardInterrupt):
        args.func(args)
    # two cases had finished: their summaries and table rows are on disk already
    rows = _table(tmp_path)
    assert [(float(r["s"]), float(r["h"])) for r in rows] == [(0.1, 0.05), (0.1, 0.15)]
    assert [r["h_gt_s_minus_b"] for r in rows] == ["False", "True"]  # s - b = 0.08
    assert [r["external_failure_surface"] for r in rows] == ["False", "True"]  # h > s / 2 in the stand-in
    assert [r["agrees_with_study"] for r in rows] == ["True", "True"]
    assert float(rows[0]["E"]) == pytest.approx(template.held_efficacy[-1] * 1.05)
    assert len(glob.glob(str(tmp_path / "cases" / "*" / "summary.json"))) == 2
    # --report runs nothing: the finished cases are tabulated, the others listed as missing
    capsys.readouterr()
    never = _Fake(template, fail_at=0)
    monkeypatch.setattr(T, "trapdoor_test", never)
    args = _parser().parse_args(argv + ["--report"])
    assert args.func(args) == 0 and never.calls == []
    rep = json.loads(capsys.readouterr().out)
    assert [(r["s"], r["h"]) for r in rep["cases"]] == [(0.1, 0.05), (0.1, 0.15)]
    assert rep["missing"] == [dict(s=0.2, h=0.05, seed=0), dict(s=0.2, h=0.15, seed=0)]
    assert rep["case_wall_time_s"] == pytest.approx(sum(r["wall_time_s"] for r in rep["cases"]))
    assert len(_table(tmp_path)) == 2
    # the rerun skips the finished cases and runs the rest, each in its own checkpoint folder
    fake2 = _Fake(template)
    monkeypatch.setattr(T, "trapdoor_test", fake2)
    args = _parser().parse_args(argv)
    assert args.func(args) == 0
    assert [(c[0], c[1]) for c in fake2.calls] == [(0.2, 0.05), (0.2, 0.15)]
    assert fake2.calls[0][3]["checkpoint_dir"] == str(tmp_path / "cases" / T.case_name(0.2, 0.02, 0.05) / "checkpoint")
    assert fake2.calls[0][3]["checkpoint_dir"] == fake.calls[2][3]["checkpoint_dir"]
    out = json.loads(capsys.readouterr().out)
    assert len(out["cases"]) == 4 and out["agrees_with_study"] == "3/4"  # s = 0.2, h = 0.15: not
    rows = _table(tmp_path)
    assert [r["agrees_with_study"] for r in rows] == ["True", "True", "True", "False"]
    assert all(r["E_inclined"] and r["E_terzaghi"] for r in rows)
    assert os.path.getsize(out["files"]["figure"]) > 1000
    # other options in the same folder are refused, not mixed in
    args = _parser().parse_args(argv[:-2] + ["--stages", "4", "--out", str(tmp_path)])
    assert args.func(args) == 2
    assert "other options" in capsys.readouterr().err


def test_a_failed_case_is_reported_and_the_others_go_on(template, tmp_path, monkeypatch, capsys):
    fake = _Fake(template)

    def breaks_at_second(case, **kw):
        if len(fake.calls) == 1:
            fake.calls.append((case.s, case.h, case.b, kw))
            raise RuntimeError("the DEM run broke")
        return fake(case, **kw)

    monkeypatch.setattr(T, "trapdoor_test", breaks_at_second)
    argv = [
        "trapdoor-grid",
        "--s",
        "0.1",
        "--h",
        "0.05,0.1,0.15",
        "--b",
        "0.02",
        "--json",
        "--no-plots",
        "--jobs",
        "1",
        "--out",
        str(tmp_path),
    ]
    args = _parser().parse_args(argv)
    assert args.func(args) == 1
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    assert [(r["s"], r["h"]) for r in out["cases"]] == [(0.1, 0.05), (0.1, 0.15)]  # the third still ran
    assert out["failed"] == [
        dict(s=0.1, h=0.1, seed=0, case=T.case_name(0.1, 0.02, 0.1), error="RuntimeError: the DEM run broke")
    ]
    assert "s100_b20_h100mm (s = 0.1, h = 0.1) failed: RuntimeError: the DEM run broke" in cap.err
    assert len(_table(tmp_path)) == 2
    # the rerun runs only the failed case
    monkeypatch.setattr(T, "trapdoor_test", fake)
    args = _parser().parse_args(argv)
    assert args.func(args) == 0 and [c[1] for c in fake.calls[-1:]] == [0.1] and len(fake.calls) == 4
    assert len(_table(tmp_path)) == 3


def test_several_workers_take_the_costliest_cases_first_and_the_table_keeps_grid_order(
    template, tmp_path, monkeypatch, capsys
):
    from pembjax import parallel

    class TwoWorkers(parallel.InProcess):  # runs here (the stand-in is seen), queues as two workers do
        workers = 2

    monkeypatch.setattr(parallel, "open_backend", lambda **kw: TwoWorkers())
    fake = _Fake(template)
    monkeypatch.setattr(T, "trapdoor_test", fake)
    args = _parser().parse_args(
        [
            "trapdoor-grid",
            "--s",
            "0.1,0.2",
            "--h",
            "0.05,0.15",
            "--b",
            "0.02",
            "--json",
            "--no-plots",
            "--out",
            str(tmp_path),
        ]
    )
    assert args.func(args) == 0
    # cost ~ disks x steps: s h x (settle/holds + lowering, slow at small h + multilayer lifts)
    assert [(c[0], c[1]) for c in fake.calls] == [(0.2, 0.15), (0.2, 0.05), (0.1, 0.15), (0.1, 0.05)]
    assert not any(c[3]["progress"] for c in fake.calls)  # no interleaved runner progress from workers
    # every case's multilayer sample can take its first lifts from the grid's lift store
    assert {c[3]["lift_store"] for c in fake.calls} == {str(tmp_path / "lifts")}
    out = json.loads(capsys.readouterr().out)
    assert [(r["s"], r["h"]) for r in out["cases"]] == [(0.1, 0.05), (0.1, 0.15), (0.2, 0.05), (0.2, 0.15)]
    assert [(float(r["s"]), float(r["h"])) for r in _table(tmp_path)] == [(r["s"], r["h"]) for r in out["cases"]]


def test_checkpoint_folder_of_another_run_is_refused(tmp_path):
    T.open_checkpoint_dir(str(tmp_path), dict(s=0.1, h=0.2))
    T.open_checkpoint_dir(str(tmp_path), dict(s=0.1, h=0.2))  # same run: accepted
    with pytest.raises(ValueError, match="other parameters .*h"):
        T.open_checkpoint_dir(str(tmp_path), dict(s=0.1, h=0.3))


def test_multilayer_sample_keeps_its_lift_checkpoint_in_the_run_folder(tmp_path, monkeypatch):
    """trapdoor_test hands the compaction a per-lift checkpoint inside checkpoint_dir (the compaction's
    own resume is tested in tests/test_samples.py); without a folder there is none."""
    seen = []

    def stop(s, h, **kw):
        seen.append(kw)
        raise KeyboardInterrupt("stop after the call")

    monkeypatch.setattr(T.run, "trapdoor_sample", stop)  # where trapdoor_test looks it up
    with pytest.raises(KeyboardInterrupt):
        T.trapdoor_test(0.1, 0.1, 0.03, checkpoint_dir=str(tmp_path))
    with pytest.raises(KeyboardInterrupt):
        T.trapdoor_test(0.1, 0.1, 0.03)
    with pytest.raises(KeyboardInterrupt):
        T.trapdoor_test(0.1, 0.1, 0.03, sample_method="radius_expansion", checkpoint_dir=str(tmp_path / "r"))
    assert seen[0]["checkpoint"] == str(tmp_path / "sample_lifts.npz")
    assert "checkpoint" not in seen[1] and "checkpoint" not in seen[2]


def test_a_grid_of_several_seeds_reports_each_cases_scatter_over_its_seeds(template, tmp_path, monkeypatch, capsys):
    from pembjax.arching.data import load_efficacy_csv
    from pembjax.scenes.trapdoor import grid_tables

    E_by_seed = {0: 0.50, 3: 0.56, 7: 0.59}

    def by_seed(case, **kw):  # E, the surface and its inclination depend on the sample seed
        fake.calls.append((case.s, case.h, case.seed, kw))
        E = E_by_seed[case.seed] * (1 + case.h)
        ext = case.h > 0.1 and case.seed != 7
        return dataclasses.replace(
            template,
            s=case.s,
            h=case.h,
            b=case.b,
            external_failure_surface=ext,
            theta_deg=(70.0 + case.seed) if ext else None,
            k_external=0.6 if ext else None,
            held_efficacy=np.array([0.3, E, E, E, E]),
            checkpoint={"dir": kw["checkpoint_dir"], "resumed": []},
        )

    fake = _Fake(template)
    monkeypatch.setattr(T, "trapdoor_test", by_seed)
    argv = [
        "trapdoor-grid",
        "--s",
        "0.2",
        "--h",
        "0.05,0.15",
        "--b",
        "0.02",
        "--seed",
        "0,3,7",
        "--json",
        "--jobs",
        "1",
        "--out",
        str(tmp_path),
    ]
    args = _parser().parse_args(argv)
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    # one run per (s, h, seed), each in its own folder; seed 0 keeps the one-seed name
    assert [(c[1], c[2]) for c in fake.calls] == [(h, k) for h in (0.05, 0.15) for k in (0, 3, 7)]
    assert fake.calls[1][3]["checkpoint_dir"] == str(tmp_path / "cases" / "s200_b20_h50mm_seed3" / "checkpoint")
    assert fake.calls[0][3]["checkpoint_dir"] == str(tmp_path / "cases" / T.case_name(0.2, 0.02, 0.05) / "checkpoint")
    assert [r["seed"] for r in out["cases"]] == [0, 3, 7, 0, 3, 7]
    assert [r["seed"] for r in _table(tmp_path)] == ["0", "3", "7", "0", "3", "7"]
    low, high = out["seed_scatter"]
    assert (low["h"], low["n_seeds"], low["n_external"], low["seeds"]) == (0.05, 3, 0, "0 3 7")
    # h = 150 mm < s - b = 180 mm: the study expects no external surface, so only seed 7 agrees
    assert (high["n_external"], high["agrees_with_study"], high["h_gt_s_minus_b"]) == (2, 1, False)
    Es = np.array(list(E_by_seed.values())) * 1.15
    assert high["E_mean"] == pytest.approx(Es.mean()) and high["E_std"] == pytest.approx(Es.std(ddof=1))
    assert (high["E_min"], high["E_max"]) == (pytest.approx(Es.min()), pytest.approx(Es.max()))
    assert high["theta_deg_mean"] == pytest.approx(71.5) and high["theta_deg_std"] == pytest.approx(
        np.std([70, 73], ddof=1)
    )
    assert high["k_external_mean"] == pytest.approx(0.6) and high["k_external_std"] == pytest.approx(0.0)
    assert low["theta_deg_mean"] is None and low["theta_deg_std"] is None  # no seed found a surface
    with open(out["files"]["seeds"]) as f:
        rows = list(csv.DictReader(f))
    assert [r["n_external"] for r in rows] == ["0", "2"] and rows[0]["theta_deg_mean"] == ""
    # the seed-mean efficacy CSV: what arching-fit reads, sigma_E the pooled seed std of the two cases
    data = load_efficacy_csv(out["files"]["seed_mean_csv"])
    pooled = np.sqrt((Es.std(ddof=1) ** 2 + low["E_std"] ** 2) / 2)
    assert list(data["h"]) == [0.05, 0.15] and list(data["E"]) == pytest.approx([low["E_mean"], high["E_mean"]])
    assert list(data["sigma_E"]) == pytest.approx([pooled, pooled]) and low["E_std"] != pytest.approx(pooled)
    assert os.path.getsize(out["files"]["figure"]) > 1000
    # a case with one seed takes the pooled std of the others too, said in the CSV's comment
    rows = grid_tables.seed_scatter(json.load(open(out["files"]["json"]))[:4])  # h = 50 mm x 3 seeds, 150 mm x 1
    assert [r["n_seeds"] for r in rows] == [3, 1] and rows[1]["E_std"] is None
    files = grid_tables.write_grid_outputs(str(tmp_path / "part"), json.load(open(out["files"]["json"]))[:4])
    data = load_efficacy_csv(files["seed_mean_csv"])
    assert data["sigma_E"][1] == pytest.approx(grid_tables.pooled_seed_std(rows)) == pytest.approx(rows[0]["E_std"])
    assert "pooled seed std" in " ".join(data["comments"])
    # a one-seed grid writes no seed files; a repeated seed is refused before any work
    files = grid_tables.write_grid_outputs(str(tmp_path / "one"), json.load(open(out["files"]["json"]))[::3])
    assert "seeds" not in files and "seed_mean_csv" not in files
    n = len(fake.calls)
    args = _parser().parse_args(argv[:8] + ["0,3,3"] + argv[9:])
    with pytest.raises(Exception, match="--seed"):
        args.func(args)
    assert len(fake.calls) == n
