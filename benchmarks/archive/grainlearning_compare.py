"""GrainLearning's iterative Bayesian calibration beside ``pembjax calibrate`` (issue 24 item 8).

    python benchmarks/archive/grainlearning_compare.py run --gl-python GLENV/bin/python [--samples 20] [--iterations 4]
    python benchmarks/archive/grainlearning_compare.py summary [--out table.md]

GrainLearning (Cheng et al. 2019; ``pip install grainlearning``, 2.0.5 pins numpy 1.26) is a benchmark-only
tool, never a dependency of pembjax: it runs in its own environment (``--gl-python``), and its callback
calls pembjax as a command (``evaluate``, in pembjax's environment), one command per iteration with all of
that iteration's samples.

The model and the data are the production calibration's (benchmarks/calibration_production.py):
the target is the production biaxial test at Table 1 on seeds 101-103 (20/30/40 kPa, 0-2 % strain, q and
eps_v at 20 strains each), the model is the same test's mean curve over the model packings 0-2, run by
:class:`pembjax.calibrate.evaluations.Evaluator` (every member stored under its key, so a rerun resumes),
and the misfit is pembjax's residual vector (:func:`pembjax.calibrate.loss.grid_residuals`: each curve
scaled by the target's largest value). GrainLearning sees each of the six curves (q and eps_v per
stress) as an observable over the 20 strain "steps", shifted so that the target's largest value is 1
(y = 1 + (x - max x_t) / scale): with ``scale_cov_with_max`` its covariance is then sigma x the identity,
and its likelihood is exp(-|r|^2 / (2 sigma)) with r pembjax's residuals. Its parameter box is
0.6-1.4 x Table 1 in (kn, ks, mu), the box of the nine starts; its first iteration is a Halton design,
the next ones are drawn from a Gaussian mixture fitted to the posterior (its defaults, ``ess_target``
0.3, ``random_state`` 0 for a deterministic rerun).

``run`` writes every iteration's samples, posterior weights and sigma, the posterior mean, std and
weighted 2.5/97.5 % quantiles of the last iteration, and the number of production runs (members: one
packing at one stress) GrainLearning asked for, to ``benchmarks/results/archive/grainlearning.json``;
``summary`` puts them beside pembjax's fits on the same target (benchmarks/results/calibration_production.json).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
OUT = RESULTS / "grainlearning.json"
TARGET_SEEDS = (101, 102, 103)
MODEL_SEEDS = (0, 1, 2)
BOX = (0.6, 1.4)                       # x Table 1, every parameter
NAMES = ("kn", "ks", "mu")


def log(s):
    print(time.strftime("%H:%M:%S"), s, file=sys.stderr, flush=True)


# ---------------------------------------------------------------- pembjax's side (its own environment)

def _problem():
    """The target, its observables' layout and the Evaluator of the model (pembjax's environment)."""
    sys.path.insert(0, str(HERE))
    import pembjax
    pembjax.enable_x64()
    from calibration_production import CACHE, make_target
    from pembjax.calibrate.loss import grid_residuals
    tgt, _ = make_target(TARGET_SEEDS, np.ones(3), log)
    confining = tgt.confining
    window = float(min(np.max(c[0]) for c in tgt.curves.values()))
    # grid_residuals of all-zero curves is -(target / its scale) at the target's own points, in its order
    # (per stress: q, then eps_v): the scaled target without a second copy of the points and scales
    eps = np.array([np.asarray(tgt.curves[float(s3)][0]) for s3 in confining])
    zero = np.zeros_like(eps)
    scaled = -np.asarray(grid_residuals(tgt, confining, dict(eps_a=eps, q=zero, eps_v=zero), window, w_v=1.0))
    scaled = scaled.reshape(2 * len(confining), -1)
    obs = 1.0 + scaled - scaled.max(axis=1, keepdims=True)
    names = [f"{n}@{s3 / 1e3:g}kPa" for s3 in confining for n in ("q", "eps_v")]
    ctrl = eps[0][(eps[0] > 0) & (eps[0] <= window * (1 + 1e-9))]
    return tgt, confining, window, obs, names, ctrl, CACHE


def target_obs(path):
    """Write the observables GrainLearning fits (shifted target curves), their strains and Table 1 to
    ``path``."""
    from pembjax.calibrate.options import THETA_REF
    _, _, _, obs, names, ctrl, _ = _problem()
    Path(path).write_text(json.dumps(dict(obs=obs.tolist(), names=names, ctrl=ctrl.tolist(),
                                          theta_ref=np.asarray(THETA_REF).tolist())))


def evaluate(params_path, out_path, jobs):
    """The model's observables at each theta of ``params_path`` (JSON list of (kn, ks, mu)): the
    target's shifted curves plus pembjax's mean residuals over the model packings."""
    from pembjax import parallel
    from pembjax.calibrate.evaluations import Evaluator
    from pembjax.calibrate.loss import grid_residuals
    from pembjax.calibrate.production import _packings
    tgt, confining, window, obs, _, _, cache = _problem()
    thetas = json.loads(Path(params_path).read_text())
    backend = parallel.open_backend(jobs)
    try:
        packs = _packings(0.2, MODEL_SEEDS, str(cache / "packings"), backend, log)
        ev = Evaluator(packs, 0.2, confining, window * 1.02, {}, store_dir=str(cache / "members"),
                       backend=backend, log=log)
        per = ev.curves(thetas, MODEL_SEEDS, label=f"GrainLearning samples ({len(thetas)})")
    finally:
        backend.close()
    sims = []
    for p in per:
        r = np.mean([np.asarray(grid_residuals(tgt, confining, c, window, w_v=1.0)) for c in p], axis=0)
        sims.append(obs + r.reshape(obs.shape))        # per stress: q then eps_v, as grid_residuals orders them
    Path(out_path).write_text(json.dumps(dict(sim=np.array(sims).tolist(), member_runs=ev.member_runs,
                                              member_reused=ev.member_reused)))


# ---------------------------------------------------------------- GrainLearning's side (its environment)

def _weighted_quantile(x, w, q):
    i = np.argsort(x)
    c = np.cumsum(w[i]) - 0.5 * w[i]
    return float(np.interp(q, c / np.sum(w), x[i]))


def grainlearning(obs_path, out_path, pembjax_python, samples, iterations, jobs):
    """GrainLearning's loop (run by the GrainLearning environment's python)."""
    import grainlearning
    from grainlearning import BayesianCalibration
    from grainlearning.dynamic_systems import DynamicSystem
    o = json.loads(Path(obs_path).read_text())
    ref = np.array(o["theta_ref"])                  # Table 1, written by the driver (pembjax's side)
    counts = dict(member_runs=0, member_reused=0, members_asked=0, evaluate_wall_s=0.0)
    per_iter = []

    def callback(calib):
        thetas = np.asarray(calib.system.param_data)
        with tempfile.TemporaryDirectory() as d:
            pin, pout = os.path.join(d, "params.json"), os.path.join(d, "sim.json")
            Path(pin).write_text(json.dumps(thetas.tolist()))
            t0 = time.perf_counter()
            subprocess.run([pembjax_python, __file__, "evaluate", pin, pout, "--jobs", str(jobs)], check=True)
            counts["evaluate_wall_s"] += time.perf_counter() - t0
            got = json.loads(Path(pout).read_text())
        counts["member_runs"] += got["member_runs"]
        counts["member_reused"] += got["member_reused"]
        counts["members_asked"] += len(thetas) * len(MODEL_SEEDS) * (len(o["names"]) // 2)  # x stresses
        calib.system.set_sim_data(np.array(got["sim"]))

    calib = BayesianCalibration.from_dict(dict(
        num_iter=iterations, callback=callback, save_fig=-1,
        system=dict(system_type=DynamicSystem, param_names=list(NAMES), param_min=(BOX[0] * ref).tolist(),
                    param_max=(BOX[1] * ref).tolist(), num_samples=samples, obs_data=o["obs"],
                    obs_names=o["names"], ctrl_data=o["ctrl"], ctrl_name="axial strain"),
        inference=dict(Bayes_filter=dict(ess_target=0.3, scale_cov_with_max=True),
                       sampling=dict(random_state=0)),
    ))
    t0 = time.perf_counter()
    for it in range(iterations):
        log(f"GrainLearning iteration {it}")
        stop = calib.run_one_iteration()
        x = np.asarray(calib.system.param_data)
        w = np.asarray(calib.inference.posterior)
        mean = w @ x
        std = np.sqrt(w @ (x - mean) ** 2)
        r2 = [float(np.sum((np.asarray(s) - np.asarray(o["obs"])) ** 2) / np.size(o["obs"]))
              for s in calib.system.sim_data]
        per_iter.append(dict(samples=x.tolist(), weights=w.tolist(), sigma=float(np.ravel(calib.system.sigma_max)[0]),
                             loss=r2, ess=float(1.0 / np.sum(w ** 2) / len(w)),
                             mean=mean.tolist(), std=std.tolist(),
                             q025=[_weighted_quantile(x[:, j], w, 0.025) for j in range(3)],
                             q975=[_weighted_quantile(x[:, j], w, 0.975) for j in range(3)],
                             wall_s=time.perf_counter() - t0, **counts))
        Path(out_path).write_text(json.dumps(dict(iterations=per_iter, samples=samples, grainlearning=
                                                  getattr(grainlearning, "__version__", "2.0.5")), indent=1))
        if stop:
            break


# ---------------------------------------------------------------- the driver and the table

def run(a):
    with tempfile.TemporaryDirectory() as d:
        obs_path, gl_out = os.path.join(d, "obs.json"), os.path.join(d, "gl.json")
        target_obs(obs_path)
        o = json.loads(Path(obs_path).read_text())
        t0 = time.perf_counter()
        try:
            subprocess.run([a.gl_python, __file__, "gl", obs_path, gl_out, "--pembjax-python", sys.executable,
                            "--samples", str(a.samples), "--iterations", str(a.iterations), "--jobs", str(a.jobs)],
                           check=True)
        finally:
            if os.path.exists(gl_out):
                res = json.loads(Path(gl_out).read_text())
                res.update(date=time.strftime("%Y-%m-%d %H:%M"), machine=f"{os.cpu_count()} cores",
                           wall_s=time.perf_counter() - t0, target_seeds=list(TARGET_SEEDS),
                           model_seeds=list(MODEL_SEEDS), box=list(BOX), theta_ref=o["theta_ref"],
                           complete=len(res["iterations"]) == a.iterations)
                prev = json.loads(OUT.read_text()) if OUT.exists() else []
                prev.append(res)
                from pembjax import atomic
                atomic.write_json(str(OUT), prev, indent=1)
                log(f"GrainLearning: {len(res['iterations'])} iterations, {res['wall_s']:.0f} s; saved to {OUT}")


def summary(gl_entries, fits) -> str:
    """Markdown: GrainLearning's posterior per iteration and pembjax's fits on the same target."""
    sys.path.insert(0, str(HERE))
    from calibration_production import _pct
    e = gl_entries[-1]
    ref = np.array(e["theta_ref"])
    out = [f"GrainLearning {e['grainlearning']} ({e['samples']} samples per iteration, ess_target 0.3), "
           f"{e['date']}, {e['machine']}, {e['wall_s']:.0f} s of wall time:", "",
           "| iteration | sigma | ESS | best sample's loss | " + " | ".join(
               f"{n}: mean (2.5 %, 97.5 %)" for n in NAMES) + " | production runs asked (cumulative) |",
           "|---|---|---|---|---|---|---|---|"]
    for i, it in enumerate(e["iterations"]):
        cells = [f"{_pct(it['mean'][j] / ref[j] - 1)} ({_pct(it['q025'][j] / ref[j] - 1)}, "
                 f"{_pct(it['q975'][j] / ref[j] - 1)})" for j in range(3)]
        out.append(f"| {i} | {it['sigma']:.3g} | {it['ess']:.2f} | {min(it['loss']):.4g} | " + " | ".join(cells)
                   + f" | {it['members_asked']} |")
    out += ["", "pembjax on the same target (benchmarks/results/calibration_production.json, fresh fits only):", "",
            "| start (x truth) | kn | ks | mu | production runs made | loss |", "|---|---|---|---|---|---|"]
    for f in fits:
        r = f["result"]
        cells = []
        for j, n in enumerate(NAMES):
            p = r["parameters"][n]
            lo, hi = (None if x is None else x / ref[j] - 1 for x in p["ci95"])
            cells.append(f"{_pct(p['value'] / ref[j] - 1)} ({_pct(lo)}, {_pct(hi)})"
                         + ("" if p["identified"] else " *not identified*"))
        out.append(f"| {f['start']} | " + " | ".join(cells) + f" | {r['member_runs']} | {r['loss']:.4g} |")
    return "\n".join(out) + "\n"


def _fits_on_target():
    sys.path.insert(0, str(HERE))
    from calibration_production import _current
    p = RESULTS / "calibration_production.json"
    fits = _current(json.loads(p.read_text())) if p.exists() else []
    return [f for f in fits if f["target"]["seeds"] == list(TARGET_SEEDS) and f["target"]["truth"] == [1.0, 1.0, 1.0]
            and "unload_reload" not in f["target"]["key"] and f["result"]["member_runs"] > 0]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=["run", "summary", "gl", "evaluate"])
    ap.add_argument("paths", nargs="*")
    ap.add_argument("--gl-python", default=None, help="run: the python of GrainLearning's environment")
    ap.add_argument("--pembjax-python", default=None)
    ap.add_argument("--samples", type=int, default=20, help="GrainLearning's samples per iteration")
    ap.add_argument("--iterations", type=int, default=4, help="GrainLearning's iterations")
    ap.add_argument("--jobs", type=int, default=None, help="pembjax's workers (default: every core)")
    ap.add_argument("--out", default=None, help="summary: write the tables here (default: stdout)")
    a = ap.parse_args(argv)
    if a.jobs is None:
        a.jobs = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if a.what == "gl":
        grainlearning(a.paths[0], a.paths[1], a.pembjax_python, a.samples, a.iterations, a.jobs)
    elif a.what == "evaluate":
        evaluate(a.paths[0], a.paths[1], a.jobs)
    elif a.what == "run":
        if not a.gl_python:
            raise SystemExit("run needs --gl-python (the python of an environment with grainlearning installed)")
        run(a)
    else:
        text = summary(json.loads(OUT.read_text()), _fits_on_target())
        if a.out:
            Path(a.out).write_text(text)
        else:
            print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
