"""The tables, CSVs and figure of a ``trapdoor-grid`` folder, from its finished case summaries: one row per
case (:func:`table_row`), the scatter of each case over its sample seeds (:func:`seed_scatter`), the files
beside ``cases/`` (:func:`write_grid_outputs`) and E(h) against the arching models (:func:`plot_grid`).
The runner that produces the summaries: :mod:`pembjax.scenes.trapdoor.grid`.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from typing import TYPE_CHECKING

from pembjax import atomic

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


TABLE_COLUMNS = (
    "s",
    "b",
    "h",
    "seed",
    "s_minus_b",
    "n_particles",
    "E",
    "sigma_E",
    "E_initial",
    "external_failure_surface",
    "theta_deg",
    "k_external",
    "h_gt_s_minus_b",
    "agrees_with_study",
    "unit_weight",
    "inertial_number",
    "speed",
    "steps",
    "lower_steps",
    "wall_time_s",
    "E_inclined",
    "E_terzaghi",
)


def sigma_E(held_efficacy: ArrayLike) -> float:
    """Standard deviation of the held E over the second half of the stages (nan with fewer than 2)."""
    import numpy as np

    held = np.asarray(held_efficacy[1:], float)
    tail = held[len(held) // 2 :]
    return float(np.std(tail, ddof=1)) if tail.size > 1 else float("nan")


def case_seed(c: dict) -> int:
    """The sample seed of a finished case's summary (its ``grid_parameters``)."""
    return int((c.get("grid_parameters") or {}).get("seed", 0))


def table_row(c: dict) -> dict:
    """One row of the grid table (a dict keyed by TABLE_COLUMNS) from a case summary."""
    models = c.get("models") or {}
    m = lambda k: models.get(k) if isinstance(models.get(k), float) else None  # noqa: E731
    steps = c.get("steps") or {}
    return dict(
        s=c["s"],
        b=c["b"],
        h=c["h"],
        seed=case_seed(c),
        s_minus_b=c["s"] - c["b"],
        n_particles=c["n_particles"],
        E=c["efficacy"],
        sigma_E=c["sigma_E"],
        E_initial=c["efficacy_initial"],
        external_failure_surface=c["external_failure_surface"],
        theta_deg=c["theta_deg"],
        k_external=c["k_external"],
        h_gt_s_minus_b=c["h_gt_s_minus_b"],
        agrees_with_study=c["external_matches_study"],
        unit_weight=c["unit_weight"],
        inertial_number=c["inertial_number"],
        speed=c["speed"],
        steps=int(steps.get("settle", 0) + steps.get("lower", 0) + steps.get("hold", 0)),
        lower_steps=int(steps.get("lower", 0)),
        wall_time_s=(c.get("wall_time_s") or {}).get("total"),
        E_inclined=m("inclined"),
        E_terzaghi=m("terzaghi"),
    )


SEED_COLUMNS = (
    "s",
    "b",
    "h",
    "s_minus_b",
    "h_gt_s_minus_b",
    "seeds",
    "n_seeds",
    "n_external",
    "agrees_with_study",
    "E_mean",
    "E_std",
    "E_min",
    "E_max",
    "sigma_E_plateau_mean",
    "theta_deg_mean",
    "theta_deg_std",
    "k_external_mean",
    "k_external_std",
    "E_inclined",
    "E_terzaghi",
)


def _mean_std(values):
    """(mean, sample std with ddof = 1) of the finite values; None where there are too few."""
    import numpy as np

    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    return (float(v.mean()) if v.size else None), (float(v.std(ddof=1)) if v.size > 1 else None)


def seed_scatter(cases: list[dict]) -> list[dict]:
    """The scatter of each case (s, b, h) over its sample seeds: one dict keyed by :data:`SEED_COLUMNS`
    per (s, b, h), in order of first appearance.

    ``n_external``: seeds whose run found an external failure surface; ``agrees_with_study``: seeds
    whose verdict is the study's (external surface exactly when h > s - b); E mean, sample std (ddof 1,
    None with one seed), min and max over the seeds; ``sigma_E_plateau_mean``: the mean of the seeds'
    plateau scatter (:func:`sigma_E`), for comparison; theta and k along the surface: mean and std over
    the seeds that found one (None when none or, for the std, one did); the models' E (the same for
    every seed up to the unit weight): their mean.
    """
    groups: dict = {}
    for c in cases:
        groups.setdefault((c["s"], c["b"], c["h"]), []).append(c)
    rows = []
    for (s, b, h), cs in groups.items():
        rs = [table_row(c) for c in cs]
        ext = [r for r in rs if r["external_failure_surface"]]
        E_mean, E_std = _mean_std([r["E"] for r in rs])
        th_mean, th_std = _mean_std([r["theta_deg"] for r in ext])
        k_mean, k_std = _mean_std([r["k_external"] for r in ext])
        rows.append(
            dict(
                s=s,
                b=b,
                h=h,
                s_minus_b=s - b,
                h_gt_s_minus_b=rs[0]["h_gt_s_minus_b"],
                seeds=" ".join(str(r["seed"]) for r in rs),
                n_seeds=len(rs),
                n_external=len(ext),
                agrees_with_study=sum(bool(r["agrees_with_study"]) for r in rs),
                E_mean=E_mean,
                E_std=E_std,
                E_min=min(r["E"] for r in rs),
                E_max=max(r["E"] for r in rs),
                sigma_E_plateau_mean=_mean_std([r["sigma_E"] for r in rs])[0],
                theta_deg_mean=th_mean,
                theta_deg_std=th_std,
                k_external_mean=k_mean,
                k_external_std=k_std,
                E_inclined=_mean_std([r["E_inclined"] for r in rs])[0],
                E_terzaghi=_mean_std([r["E_terzaghi"] for r in rs])[0],
            )
        )
    return rows


def several_seeds(rows: list[dict]) -> bool:
    """Whether some case of :func:`seed_scatter`'s rows ran with more than one seed."""
    return any(r["n_seeds"] > 1 for r in rows)


def pooled_seed_std(rows: list[dict]) -> float | None:
    """The root-mean-square of the seed std of the cases with at least two seeds (None without any)."""
    import numpy as np

    v = [r["E_std"] for r in rows if r["E_std"] is not None and r["n_seeds"] > 1]
    return float(np.sqrt(np.mean(np.square(v)))) if v else None


def _csv_text(columns, rows):
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(columns)
    for r in rows:
        w.writerow(["" if r[k] is None else (f"{r[k]:.10g}" if isinstance(r[k], float) else r[k]) for k in columns])
    return buf.getvalue()


#: the files a grid writes beside ``cases/``, by the key :func:`write_grid_outputs` returns them under
#: (``seeds`` and ``seed_mean_csv`` only with several seeds of one case; ``figure`` by :func:`plot_grid`)
GRID_FILES = dict(
    csv="trapdoor_grid.csv",
    table="trapdoor_grid_table.csv",
    json="trapdoor_grid.json",
    seeds="trapdoor_grid_seeds.csv",
    seed_mean_csv="trapdoor_grid_seed_mean.csv",
    figure="trapdoor_grid_efficacy.png",
)


def write_grid_outputs(out: str, cases: list[dict]) -> dict:
    """(Re)write the grid files from the finished case summaries; returns their paths.

    With several seeds of one case (s, b, h) also ``trapdoor_grid_seeds.csv`` (:func:`seed_scatter`)
    and ``trapdoor_grid_seed_mean.csv``: an efficacy CSV (:mod:`pembjax.arching.data`) of the seed
    mean of E per case, for ``arching-fit`` with the seed scatter as the error: sigma_E of every case is
    the pooled seed std (:func:`pooled_seed_std`, said in the CSV's comment). Not each case's own std:
    from three seeds that is itself uncertain by about 50 % and can come out near zero by chance (0.001
    at s = 320 mm, h = 600 mm in the study grid, against a pooled 0.014), which then decides the fit
    alone; the per-case stds are in ``trapdoor_grid_seeds.csv``.
    """
    from pembjax.arching.data import write_efficacy_csv

    files = {}
    files["csv"] = os.path.join(out, GRID_FILES["csv"])
    with atomic.atomic_path(files["csv"]) as tmp:
        write_efficacy_csv(
            tmp,
            [c["s"] for c in cases],
            [c["b"] for c in cases],
            [c["h"] for c in cases],
            [c["efficacy"] for c in cases],
            sigma_E=[c["sigma_E"] for c in cases],
            comment="pembjax trapdoor-grid: in-silico DEM efficacy E = F_p / W at delta_max (door held)",
        )
    files["table"] = os.path.join(out, GRID_FILES["table"])
    atomic.write_text(files["table"], _csv_text(TABLE_COLUMNS, [table_row(c) for c in cases]))
    files["json"] = os.path.join(out, GRID_FILES["json"])
    atomic.write_json(files["json"], cases)
    rows = seed_scatter(cases)
    if several_seeds(rows):
        files["seeds"] = os.path.join(out, GRID_FILES["seeds"])
        atomic.write_text(files["seeds"], _csv_text(SEED_COLUMNS, rows))
        pooled = pooled_seed_std(rows)
        several = sum(r["n_seeds"] > 1 for r in rows)
        # a zero spread (identical seeds) cannot be the error of a chi2: no seed-mean CSV then
        if pooled is not None and pooled > 0:
            files["seed_mean_csv"] = os.path.join(out, GRID_FILES["seed_mean_csv"])
            with atomic.atomic_path(files["seed_mean_csv"]) as tmp:
                write_efficacy_csv(
                    tmp,
                    [r["s"] for r in rows],
                    [r["b"] for r in rows],
                    [r["h"] for r in rows],
                    [r["E_mean"] for r in rows],
                    sigma_E=[pooled] * len(rows),
                    comment="pembjax trapdoor-grid: in-silico DEM efficacy, the mean over each case's "
                    f"sample seeds; sigma_E = the pooled seed std {pooled:.4g} (rms of the "
                    f"sample std of the {several} case(s) with several seeds; per case: "
                    "trapdoor_grid_seeds.csv)",
                )
    return files


def plot_grid(
    cases: list[dict],
    path: str,
    *,
    phi_deg: float = 24.0,
    gamma: float | None = None,
    models: Iterable[str] = ("inclined", "terzaghi"),
) -> str:
    """E(h) per spacing: DEM (filled marker = external surface found) beside the analytic models.

    With several seeds of a case the marker is their mean E and its bar their std (:func:`seed_scatter`),
    filled when most seeds found an external surface; otherwise one marker per case, bar the plateau std.

    The models are evaluated with ``phi_deg`` and ``gamma`` (default: the median DEM unit weight of the
    cases; E of these models does not depend on it without surcharge) on a fine h grid per spacing.
    """
    import numpy as np
    from pembjax.arching import evaluate
    import matplotlib
    from pembjax.plotting import figure

    gamma = float(np.median([c["unit_weight"] for c in cases])) if gamma is None else float(gamma)
    fig, ax = figure(figsize=(10, 4.8))
    spacings = sorted({(c["s"], c["b"]) for c in cases})
    scatter = seed_scatter(cases)
    seeds = several_seeds(scatter)
    h_all = np.array([c["h"] for c in cases])
    colors = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = {"inclined": "-", "terzaghi": "--", "inclined-projected": "-.", "terzaghi-classical": ":"}
    for i, (s, b) in enumerate(spacings):
        col = colors[i % len(colors)]
        if seeds:  # one marker per case: the seed mean, bars the seeds' std, filled when most seeds found one
            rs = sorted((r for r in scatter if (r["s"], r["b"]) == (s, b)), key=lambda r: r["h"])
            h = np.array([r["h"] for r in rs])
            E = np.array([r["E_mean"] for r in rs])
            ext = np.array([2 * r["n_external"] > r["n_seeds"] for r in rs])
            sig = np.array([r["E_std"] or 0.0 for r in rs])
            note = "\n(filled: external surface\nin most seeds; bars: seed std)"
        else:
            cs = sorted((c for c in cases if (c["s"], c["b"]) == (s, b)), key=lambda c: c["h"])
            h = np.array([c["h"] for c in cs])
            E = np.array([c["efficacy"] for c in cs])
            ext = np.array([bool(c["external_failure_surface"]) for c in cs])
            sig = np.array([c["sigma_E"] if np.isfinite(c["sigma_E"]) else 0.0 for c in cs])
            note = "\n(filled: external surface;\nbars: plateau std)"
        ax.errorbar(
            h[ext] * 1e3,
            E[ext],
            yerr=sig[ext],
            fmt="o",
            color=col,
            ms=6,
            capsize=2,
            label=f"DEM s = {s * 1e3:.0f} mm" + (note if i == 0 else ""),
        )
        ax.errorbar(h[~ext] * 1e3, E[~ext], yerr=sig[~ext], fmt="o", mfc="none", color=col, ms=6, capsize=2)
        hh = np.linspace(0.5 * h_all.min(), 1.25 * h_all.max(), 60)
        for m in models:
            try:
                Em = np.asarray(
                    evaluate(
                        m,
                        np.full_like(hh, s),
                        np.full_like(hh, b),
                        hh,
                        np.radians(phi_deg),
                        gamma,
                        closed_form=m.startswith("inclined"),
                    ).efficacy,
                    float,
                )
            except Exception as e:  # noqa: BLE001 - a model outside its validity: say so, plot the rest
                print(f"[trapdoor-grid] model {m} not plotted for s = {s}: {e}", file=sys.stderr)
                continue
            ax.plot(hh * 1e3, Em, styles.get(m, "-"), color=col, lw=1, label=f"{m}, s = {s * 1e3:.0f} mm")
        ax.axvline((s - b) * 1e3, color=col, lw=0.5, ls=":")
    ax.set_xlabel("embankment height h [mm] (dotted: h = s - b)")
    ax.set_ylabel("efficacy E at $\\delta_{max}$")
    ax.set_ylim(0, 1)
    ax.set_title(
        f"trapdoor grid: DEM vs arching models ($\\varphi$ = {phi_deg:g}$^\\circ$, "
        f"$\\gamma$ = {gamma / 1e3:.1f} kN/m$^3$)",
        fontsize=10,
    )
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))  # beside the axes, off the data
    fig.savefig(path, dpi=130, bbox_inches="tight")
    return path
