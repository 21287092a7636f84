"""The production calibration: the packing-sandwich intervals (coverage on a linear problem with a known
truth), the stored members, and ``pembjax calibrate`` end to end with a killed run resumed."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import pembjax

pembjax.enable_x64()

from pembjax.calibrate import intervals  # noqa: E402


def _linear_problem(rng, m=40, p=3):
    """A linear curve model c(z) = J z with packing scatter e_k correlated along the m points (smooth
    packing-to-packing differences, as the DEM curves have): J (m, p) and the scatter's Cholesky factor."""
    J = rng.normal(size=(m, p)) * np.array([1.0, 0.3, 0.1])  # one stiff, two weak directions
    x = np.linspace(0, 1, m)
    L = np.linalg.cholesky(np.exp(-(((x[:, None] - x[None]) / 0.2) ** 2)) + 1e-6 * np.eye(m))
    return J, L


def test_sandwich_intervals_hold_the_truth_95_percent_of_the_time_on_a_linear_problem():
    rng = np.random.default_rng(0)
    J, L = _linear_problem(rng)
    P, n_rep, n_t = 3, 6, 3
    z_true = np.array([0.1, -0.2, 0.05])
    hits = np.zeros(3)
    widths = []
    trials = 400
    for _ in range(trials):
        noise = lambda k: (L @ rng.normal(size=(L.shape[0], k))).T * 0.05  # noqa: E731  (k, m)
        target = J @ z_true + noise(n_t).mean(axis=0)  # the target: the true curve + its samples' scatter
        model = noise(P)  # the model's packings: c_k(z) = J z + e_k
        # least squares of the mean residuals r(z) = J z + mean(e_k) - target
        z_hat = np.linalg.lstsq(J, target - model.mean(axis=0), rcond=None)[0]
        R = np.vstack([model, noise(n_rep)]) + J @ z_hat - target  # single-packing residuals at the fit
        sw = intervals.sandwich(J, R, n_model=P, n_target=n_t)
        hits += np.abs(z_hat - z_true) <= sw["half_width"]
        widths.append(sw["half_width"])
    cover = hits / trials
    assert np.all((cover > 0.91) & (cover < 0.99)), cover
    # and not by being wide: the half-width is about t * the true std of the estimate
    A = np.linalg.pinv(J)
    true_sd = np.sqrt(np.diag(A @ (0.05**2 * L @ L.T) @ A.T) * (1 / P + 1 / n_t))
    np.testing.assert_allclose(np.median(widths, axis=0) / true_sd, intervals.t975(P + n_rep - 1), rtol=0.15)


def test_sandwich_fixed_parameters_and_bad_input():
    J = np.eye(4, 2)
    R = np.random.default_rng(1).normal(size=(5, 4))
    sw = intervals.sandwich(J, R, n_model=2, n_target=float("inf"), free=(True, False))
    assert sw["se"][1] == 0 and sw["se"][0] > 0 and sw["dof"] == 4
    with pytest.raises(ValueError, match="at least 3"):
        intervals.sandwich(J, R[:2], n_model=2, n_target=1)
    with pytest.raises(ValueError, match="n_target"):
        intervals.sandwich(J, R, n_model=2, n_target=0)
    assert intervals.t975(1) == pytest.approx(12.706, abs=1e-3)
    assert intervals.noise_loss(R, n_model=1, n_target=1) == pytest.approx(2 * R.var(axis=0, ddof=1).mean())


SIZE = 0.03


def test_evaluator_stores_each_member_and_reuses_it_only_under_its_key(tmp_path, caplog):
    from pembjax.calibrate import THETA_REF, make_packings
    from pembjax.calibrate.evaluations import Evaluator

    caplog.set_level(logging.INFO, logger="pembjax")
    packs = dict(zip((0,), make_packings(SIZE, (0,), cache_dir=str(tmp_path / "cache"))))
    lines = []
    ev = Evaluator(packs, SIZE, [20e3], 0.002, store_dir=str(tmp_path / "runs"), log=lines.append)
    a = ev.curves([THETA_REF], [0], label="evaluation 1")[0][0]
    assert ev.member_runs == 1 and ev.member_reused == 0 and len(os.listdir(tmp_path / "runs")) == 1
    # its progress: what is to do, then (bar or lines) the closing line with the stepping rate
    assert lines[0] == "evaluation 1: 1 of 1 production runs to do (0 stored), 1 worker(s)"
    assert lines[-1].startswith("[evaluation 1] 1 run(s) in") and "particle-steps/s per worker" in lines[-1]
    ev2 = Evaluator(packs, SIZE, [20e3], 0.002, store_dir=str(tmp_path / "runs"))
    b = ev2.curves([THETA_REF], [0])[0][0]
    assert ev2.member_runs == 0 and ev2.member_reused == 1
    for k in ("eps_a", "q", "eps_v", "peak_q"):
        np.testing.assert_array_equal(a[k], b[k])
    ev2.curves([THETA_REF * np.array([1.0, 1.0, 1.1])], [0])  # another mu: another run
    assert ev2.member_runs == 1 and len(os.listdir(tmp_path / "runs")) == 2
    # a member alone at sigma3 runs at the platen speed of the whole test (set at the smallest sigma3)
    ev3 = Evaluator(packs, SIZE, [20e3, 40e3], 0.002)
    assert ev3.member_options(40e3)["inertial_number"] == pytest.approx(
        ev3.member_options(20e3)["inertial_number"] / np.sqrt(2)
    )


def _cli(*args, timeout=900, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "pembjax", "calibrate", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def test_production_cli_default_writes_intervals_and_a_killed_run_resumes_bit_for_bit(tmp_path):
    """The default model end to end on a tiny problem (30 mm, one stress, 0.2 % strain): result.json holds
    parameters {value, ci95, identified}, evaluations, wall_time_s, loss and every seed; a run killed after
    some of its production runs were stored ends, when run again, exactly where an uninterrupted run ends."""
    cache = str(tmp_path / "cache")
    tgt = str(tmp_path / "t.csv")
    common = [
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
        "--jobs",
        "1",
        "--init",
        "2.6e7,1.3e7,0.8",
        "--cache",
        cache,
    ]
    r = _cli(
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
        "--out",
        str(tmp_path / "w"),
    )
    assert r.wait(timeout=900) == 0, r.stderr.read()
    full = _cli(tgt, *common, "--out", str(tmp_path / "full"), "--json")
    out, err = full.communicate(timeout=1800)
    assert full.returncode == 0, err
    res = json.loads(out)
    assert set(res["parameters"]) == {"kn", "ks", "mu"}
    for p in res["parameters"].values():
        lo, hi = p["ci95"]
        assert isinstance(p["identified"], bool)
        if p["identified"]:
            assert lo < p["value"] < hi and p["range"].startswith("95 % interval")
        else:  # the range the curves leave: the +-0.3 step in log where the loss rose, else open
            assert p["range"].startswith("not identified")
            for end, sgn in ((lo, -1), (hi, 1)):
                assert end is None or end == pytest.approx(p["value"] * np.exp(sgn * 0.3), rel=1e-9)
    assert res["seeds"] == {"model": [0], "replicate": [1, 2]} and res["evaluations"] >= 5
    assert res["format_version"] == 2 and res["target_kind"] == "curves"
    assert not any(p["held"] for p in res["parameters"].values())
    # the default estimate: all three packings run at the fit (one model + two replicates); the fit of the
    # model packing alone beside it, the same value and range where a parameter is not identified
    assert res["estimate"]["name"] == "all_packings"
    allp, fit = res["estimates"]["all_packings"], res["estimates"]["model_packings"]
    assert allp["packings"] == 3 and fit["packings"] == 1 and set(allp["parameters"]) == {"kn", "ks", "mu"}
    for n, p in res["parameters"].items():
        assert dict(value=p["value"], ci95=p["ci95"]) == allp["parameters"][n]
        if not p["identified"]:
            assert allp["parameters"][n] == fit["parameters"][n]
    assert res["history"][-1]["kn"] == fit["parameters"]["kn"]["value"]
    assert res["loss"] <= res["loss0"] and res["wall_time_s"] > 0 and res["member_reused"] == 0
    assert os.path.exists(tmp_path / "full" / "fit.png") and os.path.exists(tmp_path / "full" / "history.csv")
    # killed once its store holds a few runs, then run again
    runs = tmp_path / "part" / "runs"
    killed = _cli(tgt, *common, "--out", str(tmp_path / "part"), "--json")
    t0 = time.time()
    stored = lambda: [f for f in os.listdir(runs) if f.endswith(".npz")] if runs.exists() else []  # noqa: E731
    while len(stored()) < 3 and killed.poll() is None and time.time() - t0 < 1200:
        time.sleep(0.2)
    assert killed.poll() is None, "the run ended before it could be killed"
    os.kill(killed.pid, signal.SIGKILL)
    killed.wait()
    n_stored = len(stored())
    again = _cli(tgt, *common, "--out", str(tmp_path / "part"), "--json")
    out2, err2 = again.communicate(timeout=1800)
    assert again.returncode == 0, err2
    res2 = json.loads(out2)
    assert res2["member_reused"] >= n_stored >= 3
    assert res2["parameters"] == res["parameters"] and res2["loss"] == res["loss"]
    assert res2["history"][-1]["loss"] == res["history"][-1]["loss"]
