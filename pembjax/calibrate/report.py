"""The files of a calibration: the optimiser's history (CSV) and the figures of a fit (PNG, matplotlib).

Used by both commands (``pembjax calibrate`` and ``pembjax calibrate-gradient``); the library's fits
return their results and write nothing.
"""

from __future__ import annotations

import csv
import os
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from pembjax import atomic

if TYPE_CHECKING:
    from pembjax.calibrate.macro import MacroTarget
    from pembjax.calibrate.production_result import ProductionCalibration
    from pembjax.calibrate.target import Target

HISTORY_FIELDS = ["iter", "evals", "loss", "kn", "ks", "mu", "grad_norm", "wall_s"]
PARAMETER_UNITS = (("kn", " N/m"), ("ks", " N/m"), ("mu", ""))


def write_history(path: str, history: Sequence[dict]) -> None:
    """The optimiser history as CSV (kn, ks [N/m], mu [-], wall_s [s])."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=HISTORY_FIELDS, extrasaction="ignore")
        w.writeheader()
        for h in history:
            w.writerow(h)


def write_result(folder: str, out: dict, files: Sequence[str], t0: float) -> None:
    """``result.json`` in ``folder``: ``out`` with the wall time since ``t0`` (time.perf_counter) and the
    paths of ``files`` (names in ``folder``, result.json among them), written atomically as valid JSON."""
    out["wall_time_s"] = time.perf_counter() - t0
    out["files"] = [os.path.join(folder, f) for f in files]
    atomic.write_json(os.path.join(folder, "result.json"), out, indent=1)


def bound(x, spec: str = ".4g") -> str:
    """An end of a range: the number, or 'open' (None: the data do not bound that side)."""
    return "open" if x is None else format(x, spec)


def parameter_lines(res: ProductionCalibration) -> list:
    """One line per parameter: value, interval or range, and what it is; a last line saying which estimate
    they are and where the curves were run."""
    lines = []
    for i, (n, unit) in enumerate(PARAMETER_UNITS):
        lo, hi = res.ci95[i]
        if res.held[i]:
            lines.append(f"{n} = {res.theta[i]:.3g}{unit} (held, not fitted)")
            continue
        flag = "" if res.identified[i] else " (not identified: the range the data leave)"
        lines.append(f"{n} = {res.theta[i]:.3g}{unit} [{bound(lo)}, {bound(hi)}]{flag}")
    est = res.estimates.get(res.estimate, {})
    if res.estimate != "model_packings" and "model_packings" in res.estimates:
        fit = res.estimates["model_packings"]["parameters"]
        lines.append(
            f"(the estimate of all {est.get('packings')} packings; the model's runs shown are the fit of "
            f"the model packings,"
        )
        lines.append(
            f" kn = {fit['kn']['value']:.3g} N/m, ks = {fit['ks']['value']:.3g} N/m, mu = {fit['mu']['value']:.3g})"
        )
    return lines


def plot_curves_fit(path: str, tgt: Target, res: ProductionCalibration) -> None:
    """The target (markers, with its packing band when it has one), the model's mean curves at the fit
    (lines), the check on the replicate packings (dashed, with their band) and the intervals (title)."""
    from pembjax.plotting import figure

    fig, ax = figure(figsize=(7, 5.4))
    for k, s3 in enumerate(res.confining):
        col = f"C{k}"
        e, q, _ = tgt.curves[float(s3)]
        ax.plot(
            100 * np.asarray(e),
            np.asarray(q) / 1e3,
            "o",
            ms=4,
            color=col,
            mfc="none",
            label=f"target, $\\sigma_3$ = {s3 / 1e3:g} kPa",
        )
        if float(s3) in tgt.spread:
            sd = tgt.spread[float(s3)][0]
            ax.fill_between(100 * np.asarray(e), (q - sd) / 1e3, (q + sd) / 1e3, color=col, alpha=0.12, lw=0)
        ax.plot(
            100 * res.curves["eps_a"][k],
            res.curves["q"][k] / 1e3,
            "-",
            color=col,
            lw=1.4,
            label=f"fit of the {len(res.seeds['model'])} model packings" if k == 0 else None,
        )
        if res.check:
            c = res.check
            ax.plot(
                100 * c["eps_a"][k],
                c["q_mean"][k] / 1e3,
                "--",
                color=col,
                lw=1,
                label=f"check: fit on {len(c['seeds'])} fresh packings, mean $\\pm$ 1 std" if k == 0 else None,
            )
            ax.fill_between(
                100 * c["eps_a"][k],
                (c["q_mean"][k] - c["q_std"][k]) / 1e3,
                (c["q_mean"][k] + c["q_std"][k]) / 1e3,
                color=col,
                alpha=0.2,
                lw=0,
                hatch="//",
            )
    ax.set_xlabel("axial strain $\\varepsilon_a$ [%]")
    ax.set_ylabel("deviatoric stress q [kPa]")
    ax.set_title(
        "fitted values and 95 % intervals (packing scatter):\n" + "\n".join(parameter_lines(res)),
        fontsize=8,
        loc="left",
    )
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=120)


def plot_macro_fit(path: str, tgt: MacroTarget, res: ProductionCalibration) -> None:
    """Each macro value: the target (with its sd when given), the model's mean at the fit and the check on
    the replicate packings (mean +- 1 std), relative to the target; the parameters in the title."""
    from pembjax.plotting import figure

    vals = res.macro["values"]
    fig, ax = figure(figsize=(8.5, 2.2 + 0.55 * len(vals) + 1.2))
    y = np.arange(len(vals))[::-1]
    for yi, v in zip(y, vals):
        t = v["target"]
        scale = abs(t) or 1.0
        if v["sd"] is not None:
            ax.errorbar(
                [0.0],
                [yi],
                xerr=[[100 * 1.96 * v["sd"] / scale]],
                fmt="o",
                color="k",
                mfc="none",
                capsize=3,
                label="target (95 % of its sd)" if yi == y[0] else None,
            )
        else:
            ax.plot([0.0], [yi], "o", color="k", mfc="none", label="target" if yi == y[0] else None)
        ax.plot(
            [100 * (v["model"] - t) / scale],
            [yi + 0.12],
            "s",
            color="C0",
            label=f"fit of the {len(res.seeds['model'])} model packings" if yi == y[0] else None,
        )
        if "check_mean" in v:
            ax.errorbar(
                [100 * (v["check_mean"] - t) / scale],
                [yi - 0.12],
                xerr=[[100 * v["check_std"] / scale]],
                fmt="d",
                color="C1",
                capsize=3,
                label=f"check: fit on {len(res.check.get('seeds', []))} fresh packings, mean $\\pm$ 1 std"
                if yi == y[0]
                else None,
            )
    ax.set_yticks(y)
    ax.set_yticklabels(
        [
            v["quantity"] + ("" if v["sigma3"] is None else f" at {v['sigma3'] / 1e3:g} kPa") + f"\n= {v['target']:.4g}"
            for v in vals
        ],
        fontsize=8,
    )
    ax.axvline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel("model - target [% of the target]")
    ax.set_title(
        "fitted values and 95 % intervals (packing scatter):\n" + "\n".join(parameter_lines(res)),
        fontsize=8,
        loc="left",
    )
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3, axis="x")
    fig.savefig(path, dpi=120)


def plot_gradient_fit(path: str, target: Target, curves: dict, confining: Sequence[float], title: str = "") -> None:
    """q(eps_a) of the target (markers) and of the differentiable model (lines), one colour per sigma_3."""
    from pembjax.plotting import figure

    fig, ax = figure(figsize=(6, 4.2))
    for k, s3 in enumerate(confining):
        match = [c for c in target.curves if abs(c - s3) <= 1e-6 * s3]
        col = f"C{k}"
        if match:
            e, q, _ = target.curves[match[0]]
            ax.plot(
                100 * np.asarray(e),
                np.asarray(q) / 1e3,
                "o",
                ms=4,
                color=col,
                mfc="none",
                label=f"target, $\\sigma_3$ = {s3 / 1e3:g} kPa",
            )
        ax.plot(
            100 * np.asarray(curves["eps_a"][k]),
            np.asarray(curves["q"][k]) / 1e3,
            "-",
            color=col,
            label=f"model, $\\sigma_3$ = {s3 / 1e3:g} kPa",
        )
    ax.set_xlabel("axial strain $\\varepsilon_a$ [%]")
    ax.set_ylabel("deviatoric stress q [kPa]")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=120)
