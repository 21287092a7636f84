"""Macro targets of the production calibration (a friction angle, E50, psi, nu_ur / E_ur), held parameters,
the laboratory's own uncertainty in the intervals, and the runs of an evaluation on a cluster.

Analytic checks: the macro values of synthetic curves against their closed forms; the interval with a
laboratory's sd against the true spread of the estimate on a linear problem with a known truth. End to
end: ``pembjax calibrate --phi`` and a macro file at 30 mm (tiny), and ``--dask-local 2`` against
``--jobs 2`` bit for bit."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

import pembjax

pembjax.enable_x64()

from dem_helpers import WIDEN, machine_cores  # noqa: E402

from pembjax import calibrate as cal  # noqa: E402
from pembjax import parallel  # noqa: E402
from pembjax.calibrate import intervals, macro  # noqa: E402

SIZE = 0.03


def _write(tmp_path, text, name="m.csv"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


# ------------------------------------------------------------------------------------- the file


def test_macro_csv_reads_what_it_writes(tmp_path):
    p = _write(
        tmp_path,
        "# a laboratory's values\nquantity,sigma3,value,sd\nphi,,24.4,0.5\n"
        "e50,20000,5.1e6,\nnu_ur,20000,0.21,0.02\nunload_at,,0.006,\n",
    )
    t = cal.load_macro_csv(p)
    assert t.confining == (20000.0,) and t.quantities == ["e50", "nu_ur", "phi"]
    assert t.sees == {"mu", "kn", "ks"} and t.loop == {"at": 0.006, "strain": 1e-3}
    assert [v.sd for v in t.values] == [0.5, None, 0.02]
    t.to_csv(str(tmp_path / "back.csv"))
    back = cal.load_macro_csv(str(tmp_path / "back.csv"))
    assert back.values == t.values and back.confining == t.confining and back.loop == t.loop
    # phi alone: measured at the study's stresses unless the file or --confining says otherwise
    assert cal.load_macro_csv(_write(tmp_path, "quantity,sigma3,value\nphi,,30\n")).confining == (2e4, 3e4, 4e4)
    assert cal.load_macro_csv(_write(tmp_path, "quantity,sigma3,value\nphi,,30\n"), [5e4]).confining == (5e4,)
    t = cal.load_macro_csv(
        _write(tmp_path, "quantity,sigma3,value\nconfining,10000,\nconfining,20000,\nphi,,30\ne50,20000,4e6\n")
    )
    assert t.confining == (1e4, 2e4) and t.sees == {"mu", "kn"}


@pytest.mark.parametrize(
    "text, match",
    [
        ("", "empty"),
        ("quantity,sigma3,value,value\nphi,,3,4\n", r":1: the header repeats the column\(s\) \['value'\]"),
        ("quantity,value\nphi,30\n", "header must be quantity,sigma3,value"),
        ("quantity,sigma3,value\n", "no values"),
        ("quantity,sigma3,value\nphi,,30,1\n", r":2: 4 fields, the header has 3"),
        ("quantity,sigma3,value\nfriction,,30\n", r":2: unknown quantity 'friction'"),
        ("quantity,sigma3,value\nphi,,nan\n", r":2: column 'value' is not finite"),
        ("quantity,sigma3,value\nphi,,abc\n", r":2: column 'value' is not a number"),
        ("quantity,sigma3,value\nphi,,95\n", r"phi must be in \(0, 89\) deg"),
        ("quantity,sigma3,value\ne50,20000,-5\n", r"e50 at 20 kPa must be in"),
        ("quantity,sigma3,value\ne50,,5e6\n", r"column 'sigma3' is empty"),
        ("quantity,sigma3,value\nphi,20000,30\n", "one value over all stresses"),
        ("quantity,sigma3,value\ne50,20000,5e6\ne50,20000,6e6\n", "given twice"),
        ("quantity,sigma3,value\nconfining,10000,\ne50,20000,5e6\n", "is not one of the target's stresses"),
        ("quantity,sigma3,value\nconfining,4e300,\nphi,,30\n", r"sigma3 must be in \[1, 1e8\] Pa"),
        ("quantity,sigma3,value,sd\nphi,,30,-1\n", "the sd of phi must be in"),
        ("quantity,sigma3,value\nunload_at,,0.006\nphi,,30\n", "without nu_ur or e_ur"),
        (
            "quantity,sigma3,value\nunload_at,,0.001\nunload_strain,,0.002\nnu_ur,20000,0.2\n",
            "unload_strain < unload_at",
        ),
        (
            "quantity,sigma3,value\nunload_at,,0.7\nnu_ur,20000,0.2\n",
            r"unload_at must be an axial strain in \(0, 0.5\)",
        ),
    ],
)
def test_bad_macro_files_are_refused_naming_what(tmp_path, text, match):
    with pytest.raises(cal.TargetError, match=match):
        cal.load_macro_csv(_write(tmp_path, text))


# ------------------------------------------------------------------------------ the quantities


def _curves():
    """Two synthetic runs at 20 / 40 kPa: q rises linearly to its peak at 1 %, then softens; eps_v
    contracts, then dilates at a known rate through the peak."""
    e = np.linspace(0.0, 0.03, 61)
    rows_q, rows_v = [], []
    for peak in (30e3, 55e3):
        rows_q.append(np.where(e <= 0.01, peak * e / 0.01, peak - 2e5 * (e - 0.01)))
        rows_v.append(np.where(e <= 0.005, 0.2 * e, 0.001 - 0.5 * (e - 0.005)))
    return dict(
        eps_a=np.array([e, e]),
        q=np.array(rows_q),
        eps_v=np.array(rows_v),
        unload_poisson=np.array([0.2, 0.25]),
        unload_modulus=np.array([8e6, 9e6]),
    )


def test_macro_values_of_synthetic_curves_match_their_closed_forms():
    from pembjax.scenes.biaxial_analysis import friction_angle_through_origin

    t = macro.MacroTarget(
        confining=(2e4, 4e4),
        values=(
            macro.MacroValue("phi", None, 25.0),
            macro.MacroValue("e50", 2e4, 3e6),
            macro.MacroValue("psi", 4e4, 10.0),
            macro.MacroValue("nu_ur", 4e4, 0.2),
            macro.MacroValue("e_ur", 2e4, 8e6),
        ),
    )
    m = macro.macro_values(t, _curves())
    s3 = np.array([2e4, 4e4])
    assert m[0] == pytest.approx(friction_angle_through_origin(s3 + np.array([30e3, 55e3]), s3)[0], rel=1e-12)
    assert m[1] == pytest.approx(15e3 / 0.005, rel=1e-9)  # q_peak / 2 at 0.5 %: E50 = 3 MPa
    d = -0.5  # d eps_v / d eps_a through the peak
    assert m[2] == pytest.approx(math.degrees(math.asin(-d / (2 - d))), rel=1e-9)
    assert m[3] == 0.25 and m[4] == 8e6
    assert not macro.peak_at_end(_curves())
    rising = dict(_curves(), q=np.cumsum(np.ones((2, 61)), axis=1))
    assert macro.peak_at_end(rising)
    r = macro.macro_residuals(t, _curves())
    np.testing.assert_allclose(
        r, [(m[i] - v.value) / max(abs(v.value), macro.QUANTITIES[v.quantity][3]) for i, v in enumerate(t.values)]
    )


# ------------------------------------------------------------------- the laboratory's uncertainty


def test_sandwich_with_the_laboratorys_sd_holds_the_truth_95_percent_of_the_time():
    """A linear model of 2 macro values in 2 parameters: the model's P packings scatter (known), the
    target's values carry the laboratory's own error of known sd (on one value) and the packing scatter of
    n_t samples (on the other). The interval with target_cov covers the truth ~95 % of the time; without
    the laboratory's sd it is too narrow."""
    rng = np.random.default_rng(3)
    J = np.array([[1.0, 0.2], [0.3, 0.8]])
    z_true = np.array([0.05, -0.1])
    P, n_rep, n_t, sd_pack = 3, 6, 1, 0.02
    lab_sd = np.array([0.06, 0.0])  # value 0 has the laboratory's sd; value 1 none
    rows = np.array([True, False])
    T = np.diag(lab_sd**2)
    hits, hits_naive, trials = np.zeros(2), np.zeros(2), 600
    for _ in range(trials):
        target = J @ z_true + rng.normal(size=2) * np.where(rows, lab_sd, sd_pack / math.sqrt(n_t))
        model = rng.normal(size=(P, 2)) * sd_pack
        z_hat = np.linalg.solve(J, target - model.mean(axis=0))
        R = np.vstack([model, rng.normal(size=(n_rep, 2)) * sd_pack]) + J @ z_hat - target
        sw = intervals.sandwich(J, R, n_model=P, n_target=n_t, target_cov=T, target_rows=rows)
        hits += np.abs(z_hat - z_true) <= sw["half_width"]
        naive = intervals.sandwich(J, R, n_model=P, n_target=n_t)
        hits_naive += np.abs(z_hat - z_true) <= naive["half_width"]
    cover = hits / trials
    assert np.all((cover > 0.92) & (cover < 0.995)), cover
    assert np.min(hits_naive / trials) < 0.85, hits_naive / trials
    # without any laboratory sd, target_cov=None and the old (1/P + 1/n_t) form agree
    R = rng.normal(size=(6, 2))
    a = intervals.sandwich(J, R, n_model=P, n_target=2.0)
    b = intervals.sandwich(J, R, n_model=P, n_target=2.0, target_cov=np.zeros((2, 2)), target_rows=[False, False])
    np.testing.assert_allclose(a["cov"], b["cov"], rtol=1e-12)
    assert intervals.noise_loss(R, n_model=P, n_target=2.0) == pytest.approx(
        intervals.noise_loss(R, n_model=P, n_target=2.0, target_cov=np.zeros((2, 2)), target_rows=[False, False])
    )


# ------------------------------------------------------------------------------------- end to end


def _cli(*args, cwd=None, timeout=1500):
    env = dict(os.environ)
    env.pop("PEMBJAX_CPUS", None)
    return subprocess.run(
        [
            sys.executable,
            "-c",
            WIDEN + "import runpy\nrunpy.run_module('pembjax.cli', run_name='__main__', alter_sys=True)\n",
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=env,
    )


TINY = [
    "--size",
    str(SIZE),
    "--seeds",
    "1",
    "--replicate-packings",
    "2",
    "--iters",
    "2",
    "--restarts",
    "0",
    "--confining",
    "20000",
    "--strain",
    "0.003",
    "--no-plots",
]


def test_phi_fits_mu_alone_and_holds_kn_ks(tmp_path):
    """pembjax calibrate --phi: mu is the free parameter (a value and an interval or a range), kn and ks
    held at the start (no interval, held: true); the macro section lists the value against the target."""
    cache = str(tmp_path / "cache")
    r = _cli(
        "calibrate",
        "--phi",
        "20",
        "--phi-sd",
        "1",
        *TINY[:-1],
        "--jobs",
        "1",
        "--cache",
        cache,
        "--out",
        str(tmp_path / "out"),
        "--json",
        "--init",
        "2.25e7,1.5e7,0.5",
    )
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(r.stdout)
    assert res["format_version"] == 2 and res["target_kind"] == "macro" and res["target"] == "--phi 20"
    p = res["parameters"]
    assert p["kn"]["held"] and p["ks"]["held"] and not p["mu"]["held"]
    assert p["kn"]["value"] == 2.25e7 and p["ks"]["value"] == 1.5e7 and p["kn"]["ci95"] == [None, None]
    assert not p["kn"]["identified"] and p["kn"]["range"].startswith("held")
    assert res["history"][-1]["kn"] == 2.25e7 and res["history"][-1]["ks"] == 1.5e7
    (v,) = res["macro"]["values"]
    assert v["quantity"] == "phi" and v["target"] == 20.0 and v["sd"] == 1.0 and math.isfinite(v["model"])
    assert res["macro_target"]["values"][0]["sd"] == 1.0
    assert (tmp_path / "out" / "fit.png").stat().st_size > 1000 and res["files"][1].endswith("fit.png")
    assert all(h["kn"] == 2.25e7 and h["ks"] == 1.5e7 for h in res["history"])
    # runs: (start + one difference column (mu only) + trials + the +-fd_final pair along mu) x 1 packing x
    # 1 stress, and the 2 replicate packings
    assert res["member_runs"] + res["member_reused"] == res["evaluations"] + 2 and res["evaluations"] >= 5


def test_macro_file_in_silico_written_and_fitted_with_fix(tmp_path):
    """--write-in-silico --macro at a truth other than Table 1 writes a file the loader reads; fitting it
    with --fix holds what --fix names even where the quantities see it."""
    cache = str(tmp_path / "cache")
    m = str(tmp_path / "m.csv")
    r = _cli(
        "calibrate",
        "--write-in-silico",
        "--macro",
        m,
        "--quantities",
        "phi,e50",
        "--truth",
        "2.0e7,1.5e7,0.6",
        "--size",
        str(SIZE),
        "--seeds",
        "2",
        "--confining",
        "20000",
        "--strain",
        "0.003",
        "--jobs",
        "1",
        "--cache",
        cache,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    t = cal.load_macro_csv(m)
    assert [v.quantity for v in t.values] == ["phi", "e50"] and t.confining == (20000.0,)
    assert "kn=2e+07" in open(m).read() and "--target-samples 2" in open(m).read()
    r = _cli(
        "calibrate",
        "--macro",
        m,
        *TINY,
        "--jobs",
        "1",
        "--cache",
        cache,
        "--fix",
        "kn=2e7",
        "--target-samples",
        "2",
        "--out",
        str(tmp_path / "out"),
        "--json",
    )
    assert r.returncode == 0, r.stderr[-3000:]
    p = json.loads(r.stdout)["parameters"]
    assert p["kn"]["held"] and p["kn"]["value"] == 2e7 and p["ks"]["held"] and not p["mu"]["held"]


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--phi", "24", "t.csv"], "give one target"),
        (["--macro", "m.csv", "--phi", "24"], "give one target"),
        (["--write-in-silico", "--phi", "24"], "--write-in-silico writes a target"),
        (["--phi", "24", "--fix", "mu=0.5"], "no parameter is free"),
    ],
)
def test_macro_option_combinations_refused_in_one_line(argv, match, tmp_path, capsys, monkeypatch):
    from pembjax import cli

    monkeypatch.chdir(tmp_path)
    (tmp_path / "t.csv").write_text("sigma3,axial_strain,q\n20000,0,0\n20000,0.01,1\n")
    (tmp_path / "m.csv").write_text("quantity,sigma3,value\nphi,,24\n")
    rc = cli.main(
        [
            "calibrate",
            *argv,
            "--size",
            str(SIZE),
            "--cache",
            str(tmp_path / "c"),
            "--jobs",
            "1",
            "--out",
            str(tmp_path / "out"),
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and match in err[0], err


# ---------------------------------------------------------------------------------------- cluster


class _RecordingBackend:
    """A backend that runs nothing until the caller waits: it records how many tasks were submitted
    before the first result was asked for."""

    kind = "recording"

    def __init__(self, workers):
        self.workers = workers
        self.submitted, self.in_flight_at_first_wait = [], None

    def submit(self, fn, *args, name=None, priority=0):
        import concurrent.futures as cf

        f = cf.Future()
        self.submitted.append((f, fn, args, name))
        return f

    def as_completed(self, futures):
        self.in_flight_at_first_wait = len(self.submitted)
        for f, fn, args, _ in self.submitted:
            f.set_result(fn(*args))
            yield f

    def close(self):
        pass


def test_an_evaluation_of_nine_runs_submits_nine_tasks_at_once(monkeypatch):
    """3 packings x 3 stresses of one parameter point: all nine production runs go to the backend before
    the first result is awaited (a cluster of nine workers runs them all at once)."""
    from pembjax.calibrate import evaluations

    calls = []

    def fake_member(pos, radii, size, sigma3, theta, axial_strain, options):
        calls.append(sigma3)
        e = np.linspace(0, axial_strain, 5)
        return dict(eps_a=e, q=e * 1e6, eps_v=0 * e, peak_q=float(e[-1] * 1e6), steps=10, wall_s=0.0, compile_s=0.0)

    monkeypatch.setattr(evaluations, "run_member", fake_member)
    packs = {s: (np.random.default_rng(s).random((4, 2)) * 0.01, np.full(4, 1e-3)) for s in (0, 1, 2)}
    b = _RecordingBackend(workers=9)
    ev = evaluations.Evaluator(packs, 0.01, [2e4, 3e4, 4e4], 0.001, backend=b, progress=False)
    (per,) = ev.curves([cal.THETA_REF], [0, 1, 2])
    assert b.in_flight_at_first_wait == 9 and len(calls) == 9 and len(per) == 3
    assert sorted({n for *_, n in b.submitted}) == sorted(
        {f"member-{s}-{k}" for s in (0, 1, 2) for k in (20000, 30000, 40000)}
    )


needs_dask = pytest.mark.skipif(not parallel.dask_available(), reason="needs dask.distributed (pembjax[cluster])")


@needs_dask
@pytest.mark.skipif(len(machine_cores()) < 2, reason="needs 2 cores")
def test_dask_local_gives_the_jobs_result_bit_for_bit(tmp_path):
    """The same tiny calibration with --jobs 2 and with --dask-local 2: the same parameters, intervals,
    losses and history (the optimiser decides only from the runs' values, which do not depend on where
    they ran)."""
    cache = str(tmp_path / "cache")
    tgt = str(tmp_path / "t.csv")
    r = _cli(
        "calibrate",
        tgt,
        "--write-in-silico",
        "--size",
        str(SIZE),
        "--seeds",
        "1",
        "--strain",
        "0.002",
        "--confining",
        "20000",
        "--cache",
        cache,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    runs = {}
    for opt in (["--jobs", "2"], ["--dask-local", "2"]):
        r = _cli(
            "calibrate",
            tgt,
            *TINY[:10],
            "--no-plots",
            *opt,
            "--cache",
            cache,
            "--out",
            str(tmp_path / opt[0].strip("-")),
            "--json",
            "--init",
            "2.6e7,1.3e7,0.8",
        )
        assert r.returncode == 0, r.stderr[-3000:]
        runs[opt[0]] = json.loads(r.stdout)
    a, b = runs["--jobs"], runs["--dask-local"]
    assert a["parameters"] == b["parameters"] and a["loss"] == b["loss"] and a["member_runs"] == b["member_runs"]
    assert [(h["kn"], h["ks"], h["mu"], h["loss"]) for h in a["history"]] == [
        (h["kn"], h["ks"], h["mu"], h["loss"]) for h in b["history"]
    ]
