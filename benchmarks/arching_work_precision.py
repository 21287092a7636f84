"""Work-precision study of the inclined arching model (eq. 13): diffrax solvers vs scipy vs closed form.

    python benchmarks/arching_work_precision.py [--quick] [--json] [--out DIR]

For each solver and tolerance (rtol = tol, atol = tol / 100 on the dimensionless stress Ps / (gamma h)),
on the study's case (phi = 24 deg) and the stiff cases (29.5, 29.9 deg; the full run adds an extreme case
phi = 29.99 deg with b / s = 2/3): the relative error of E against the closed form, the number of steps
and the wall time per jitted solve (after warm-up; best of several timed batches). scipy's solve_ivp
(RK45, DOP853, Radau, LSODA) and the jitted closed form run in the same process as peers.

Writes DIR/work_precision.csv, DIR/work_precision.png and DIR/work_precision.json, prints a Markdown table
and a recommended default (the solver/tolerance that reaches 1e-10 relative error in E on every case at
the lowest worst-case wall time), then the throughput of a vmapped sweep of 1e5 parameter sets and of
the gradient of E with respect to (phi, gamma, h).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import pathlib
import platform
import sys
import time

try:
    from benchmarks import common
except ImportError:  # run as a file: python benchmarks/arching_work_precision.py (its folder is on sys.path)
    import common

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from pembjax.arching import inclined, inclined_closed_form  # noqa: E402
from pembjax.arching.model import inclined_coefficients  # noqa: E402

GEOM = dict(s=0.45, b=0.10, h=0.60, gamma=62e3)
CASES = {  # name -> (phi in degrees, overrides)
    "phi=24": (24.0, {}),
    "phi=29.5": (29.5, {}),
    "phi=29.9": (29.9, {}),
}
EXTREME = {"phi=29.99,b/s=2/3": (29.99, {"b": 0.30})}
EXPLICIT = ["Bosh3", "Tsit5", "Dopri5", "Dopri8"]
IMPLICIT = ["Kvaerno3", "Kvaerno4", "Kvaerno5"]
TARGET = 1e-10


def timeit(fn, min_time=0.05, batches=3):
    """Best-of-batches seconds per call of fn() (fn must block)."""
    fn()
    n = 1
    while True:
        t = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t
        if dt > min_time / batches or n > 10000:
            break
        n *= 2
    best = dt / n
    for _ in range(batches - 1):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t) / n)
    return best


def case_params(case):
    phi_deg, over = case
    p = dict(GEOM)
    p.update(over)
    p["phi"] = math.radians(phi_deg)
    return p


def diffrax_runs(solvers, tols, cases, ref):
    rows = []
    for name in solvers:
        solver = getattr(diffrax, name)()

        @jax.jit
        def f(s, b, h, phi, gamma, rtol, atol, solver=solver):
            r = inclined(
                s, b, h, phi, gamma, solver=solver, rtol=rtol, atol=atol, check=False, max_steps=20000, n_profile=2
            )
            return r.efficacy, r.num_steps, r.valid

        for cname, case in cases.items():
            p = case_params(case)
            args = (p["s"], p["b"], p["h"], p["phi"], p["gamma"])
            for tol in tols:
                E, steps, ok = f(*args, tol, tol / 100)
                err = abs(float(E) / ref[cname] - 1.0) if bool(ok) else float("nan")
                wall = timeit(lambda: f(*args, tol, tol / 100)[0].block_until_ready())
                rows.append(
                    dict(
                        case=cname,
                        method=name,
                        kind="implicit" if name in IMPLICIT else "explicit",
                        tol=tol,
                        rel_err=err,
                        steps=int(steps),
                        ok=bool(ok),
                        wall_s=wall,
                    )
                )
                print(
                    f"  {cname:18s} {name:9s} tol={tol:.0e} err={err:.2e} steps={int(steps):5d} {wall * 1e6:9.1f} us",
                    file=sys.stderr,
                )
    return rows


def scipy_runs(methods, tols, cases, ref):
    from scipy.integrate import solve_ivp

    rows = []
    for cname, case in cases.items():
        p = case_params(case)
        co = inclined_coefficients(p["phi"])
        t, kappa = float(co.t), float(co.kappa)
        z0 = p["b"] / (2 * t)
        zst = min(p["h"], z0)
        P = p["gamma"] * p["h"]
        L = p["s"]
        w0 = (p["s"] - p["b"]) / L
        g = p["gamma"] * L / P
        u1 = zst / L
        y0 = p["gamma"] * (p["h"] - zst) / P
        m = p["b"] / p["s"]

        def rhs(u, y):
            return -(2 * kappa * y / (w0 + 2 * t * (u1 - u)) - g)

        def jac(u, y):
            return np.array([[-2 * kappa / (w0 + 2 * t * (u1 - u))]])

        for meth in methods:
            for tol in tols:
                kw = dict(jac=jac) if meth in ("Radau", "BDF", "LSODA") else {}

                def solve():
                    return solve_ivp(rhs, (0.0, u1), [y0], method=meth, rtol=tol, atol=tol / 100, **kw)

                sol = solve()
                E = 1 - (1 - m) * sol.y[0, -1]
                err = abs(E / ref[cname] - 1.0) if sol.success else float("nan")
                wall = timeit(solve, min_time=0.1, batches=2)
                rows.append(
                    dict(
                        case=cname,
                        method="scipy-" + meth,
                        kind="scipy",
                        tol=tol,
                        rel_err=err,
                        steps=int(len(sol.t) - 1),
                        ok=bool(sol.success),
                        wall_s=wall,
                    )
                )
                print(
                    f"  {cname:18s} scipy-{meth:6s} tol={tol:.0e} err={err:.2e} steps={len(sol.t) - 1:5d} "
                    f"{wall * 1e6:9.1f} us",
                    file=sys.stderr,
                )
    return rows


def closed_rows(cases, ref):
    f = jax.jit(
        lambda s, b, h, phi, gamma: inclined_closed_form(s, b, h, phi, gamma, check=False, n_profile=2).efficacy
    )
    rows = []
    for cname, case in cases.items():
        p = case_params(case)
        args = (p["s"], p["b"], p["h"], p["phi"], p["gamma"])
        wall = timeit(lambda: f(*args).block_until_ready())
        rows.append(
            dict(
                case=cname,
                method="closed-form",
                kind="closed",
                tol=float("nan"),
                rel_err=abs(float(f(*args)) / ref[cname] - 1.0),
                steps=0,
                ok=True,
                wall_s=wall,
            )
        )
    return rows


def recommend(rows, cases, target=TARGET):
    """Per diffrax solver: the loosest tolerance meeting `target` on every case; rank by worst wall time."""
    best = []
    for meth in sorted({r["method"] for r in rows if r["kind"] in ("explicit", "implicit")}):
        tols = sorted({r["tol"] for r in rows if r["method"] == meth}, reverse=True)
        for tol in tols:
            sel = [r for r in rows if r["method"] == meth and r["tol"] == tol]
            if len(sel) == len(cases) and all(r["ok"] and r["rel_err"] <= target for r in sel):
                best.append(
                    dict(
                        method=meth,
                        tol=tol,
                        worst_wall_s=max(r["wall_s"] for r in sel),
                        max_steps=max(r["steps"] for r in sel),
                        worst_err=max(r["rel_err"] for r in sel),
                    )
                )
                break
    best.sort(key=lambda d: d["worst_wall_s"])
    return best


def throughput(n_sweep, n_grad, seed=0):
    rng = np.random.default_rng(seed)
    s = rng.uniform(0.3, 3.0, n_sweep)
    b = s * rng.uniform(0.1, 0.5, n_sweep)
    h = rng.uniform(0.1, 10.0, n_sweep)
    phi = np.radians(rng.uniform(15.0, 28.0, n_sweep))
    gamma = rng.uniform(15e3, 65e3, n_sweep)
    args = [jnp.asarray(a) for a in (s, b, h, phi, gamma)]
    out = {"n_sweep": n_sweep, "n_grad": n_grad}

    # the library path: array inputs, vmapped in chunks of 1024 (lax.map(..., batch_size=1024))
    ode = jax.jit(lambda s, b, h, p, g: inclined(s, b, h, p, g, check=False, n_profile=2).efficacy)
    # one plain 1e5-wide vmap of the scalar solve, for comparison
    ode_plain = jax.jit(jax.vmap(lambda s, b, h, p, g: inclined(s, b, h, p, g, check=False, n_profile=2).efficacy))
    cf = jax.jit(lambda s, b, h, p, g: inclined_closed_form(s, b, h, p, g, check=False, n_profile=2).efficacy)
    t = time.perf_counter()
    E = ode(*args).block_until_ready()
    out["sweep_compile_and_first_s"] = time.perf_counter() - t
    out["sweep_ode_chunked_s"] = timeit(lambda: ode(*args).block_until_ready(), min_time=0.5, batches=3)
    out["sweep_ode_plain_vmap_s"] = timeit(lambda: ode_plain(*args).block_until_ready(), min_time=0.5, batches=2)
    out["sweep_closed_s"] = timeit(lambda: cf(*args).block_until_ready(), min_time=0.2, batches=3)
    Ec = cf(*args)
    out["sweep_max_rel_err_vs_closed"] = float(jnp.max(jnp.abs(E / Ec - 1)))

    def e_of(x, s, b):
        return inclined(s, b, x[2], x[0], x[1], check=False, n_profile=2).efficacy

    g1 = jax.jit(jax.grad(e_of))
    x0 = jnp.array([math.radians(24.0), 62e3, 0.6])
    g1(x0, 0.45, 0.1).block_until_ready()
    out["grad_single_s"] = timeit(lambda: g1(x0, 0.45, 0.1).block_until_ready(), min_time=0.2)
    # per-set gradients of a batch: grad of sum(E) w.r.t. the (phi, gamma, h) arrays (sets independent)
    gv = jax.jit(
        jax.grad(
            lambda p, g, h, s, b: jnp.sum(inclined(s, b, h, p, g, check=False, n_profile=2).efficacy), argnums=(0, 1, 2)
        )
    )
    sl = slice(0, n_grad)
    gargs = (args[3][sl], args[4][sl], args[2][sl], args[0][sl], args[1][sl])
    t = time.perf_counter()
    jax.block_until_ready(gv(*gargs))
    out["grad_batch_compile_and_first_s"] = time.perf_counter() - t
    out["grad_batch_s"] = timeit(lambda: jax.block_until_ready(gv(*gargs)), min_time=0.5, batches=2)
    return out


def markdown_table(rows, cases):
    tols = sorted({r["tol"] for r in rows if not math.isnan(r["tol"])}, reverse=True)
    methods = list(dict.fromkeys(r["method"] for r in rows))
    lines = []
    for cname in cases:
        lines.append(f"\n#### {cname}\n")
        lines.append("| method | " + " | ".join(f"tol {t:.0e}" for t in tols) + " |")
        lines.append("| --- |" + " --- |" * len(tols))
        for meth in methods:
            cells = []
            for tol in tols:
                sel = [
                    r
                    for r in rows
                    if r["case"] == cname
                    and r["method"] == meth
                    and (r["tol"] == tol or (math.isnan(r["tol"]) and tol == tols[0]))
                ]
                if not sel:
                    cells.append("")
                    continue
                r = sel[0]
                err = "fail" if not r["ok"] else f"{r['rel_err']:.1e}"
                cells.append(f"{err} / {r['steps']} / {r['wall_s'] * 1e6:.0f} us")
            lines.append(f"| {meth} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(rows, cases, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(cases), figsize=(5 * len(cases), 4.2), squeeze=False)
    methods = list(dict.fromkeys(r["method"] for r in rows))
    for ax, cname in zip(axes[0], cases):
        for meth in methods:
            sel = [r for r in rows if r["case"] == cname and r["method"] == meth and r["ok"]]
            if not sel:
                continue
            x = [r["wall_s"] for r in sel]
            y = [max(r["rel_err"], 1e-17) for r in sel]
            style = {"explicit": "o-", "implicit": "s--", "scipy": "^:", "closed": "k*"}[sel[0]["kind"]]
            ax.loglog(x, y, style, label=meth, ms=5 if meth != "closed-form" else 12)
        ax.axhline(TARGET, color="gray", lw=0.8)
        ax.set_title(cname)
        ax.set_xlabel("wall time per solve [s]")
        ax.set_ylabel("relative error in E (floor 1e-17)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="few tolerances and solvers, small sweeps")
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout (no table)")
    ap.add_argument("--out", default="pembjax-out/arching", help="output folder (CSV, PNG, JSON)")
    a = ap.parse_args(argv)
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.quick:
        tols = [1e-4, 1e-8, 1e-12]
        solvers = ["Tsit5", "Dopri8", "Kvaerno5"]
        methods = ["RK45", "LSODA"]
        cases = dict(CASES)
        n_sweep, n_grad = 10_000, 1_000
    else:
        tols = [10.0**-k for k in range(3, 13)]
        solvers = EXPLICIT + IMPLICIT
        methods = ["RK45", "DOP853", "Radau", "LSODA"]
        cases = {**CASES, **EXTREME}
        n_sweep, n_grad = 100_000, 100_000
    ref = {}
    for cname, case in cases.items():
        p = case_params(case)
        ref[cname] = float(inclined_closed_form(p["s"], p["b"], p["h"], p["phi"], p["gamma"]).efficacy)
    rows = diffrax_runs(solvers, tols, cases, ref) + scipy_runs(methods, tols, cases, ref) + closed_rows(cases, ref)
    rec = recommend(rows, cases)
    thr = throughput(n_sweep, n_grad)
    machine = common.machine_info(
        platform=platform.platform(), jax=jax.__version__, diffrax=diffrax.__version__, device=str(jax.devices()[0])
    )
    result = dict(
        machine=machine, reference_E=ref, rows=rows, recommendation=rec, throughput=thr, target_rel_err=TARGET
    )
    with open(out / "work_precision.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (out / "work_precision.json").write_text(json.dumps(result, indent=1))
    plot(rows, cases, out / "work_precision.png")
    if a.json:
        print(json.dumps(result))
        return 0
    print(f"machine: {machine}")
    print("cells: relative error in E / steps / wall time per jitted solve (scipy: per solve_ivp call)")
    print(markdown_table(rows, cases))
    print(f"\nrecommendation (loosest tolerance reaching {TARGET:g} on every case, ranked by worst wall time):")
    for r in rec:
        print(
            f"  {r['method']:9s} tol={r['tol']:.0e}  worst wall {r['worst_wall_s'] * 1e6:8.1f} us  "
            f"max steps {r['max_steps']:5d}  worst err {r['worst_err']:.1e}"
        )
    print("\nthroughput:", json.dumps(thr, indent=1))
    print(f"\nwrote {out / 'work_precision.csv'}, {out / 'work_precision.png'}, {out / 'work_precision.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
