"""The report of ``pembjax reproduce``: ``report.json`` (the stages' results, the timing, the command
line, the files, the study beside pembjax) and ``report.md`` (its tables, whose text
:mod:`pembjax.scenes.reproduce.report_md` renders), plus ``arching_vs_dem.png``, written from the stage
results by :func:`build_report`. Units: SI in the JSON (m, Pa, N/m^3), degrees for angles.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

from pembjax import atomic
from pembjax.scenes.reproduce.config import DATA_LABEL, write_json
from pembjax.scenes.reproduce.figures import plot_arching
from pembjax.scenes.reproduce.report_md import markdown


def command_line(argv: Sequence[str]) -> str:
    """``pembjax`` + the full argument list (global options before the subcommand included), shell-quoted.

    Older callers passed only the arguments after ``reproduce``; those get the subcommand put back."""
    import shlex

    argv = [str(a) for a in argv]
    if "reproduce" not in argv:
        argv = ["reproduce"] + argv
    return "pembjax " + shlex.join(argv)


#: the seed scatter of the full-size cases that benchmarks/trapdoor.md measured over three seeds (section
#: 0b, 14-15 Dec 2026; raw: benchmarks/results/trapdoor_grid_seeds.csv), by (s, h) [m]: how many seeds
#: found an external surface, the seed std of E, theta [deg] and k (None: fewer than two surfaces)
MEASURED_SEED_SCATTER = {
    (0.32, 0.3): dict(n_seeds=3, n_external=0, E_std=0.0237, theta_deg_std=None, k_external_std=None),
    (0.32, 0.4): dict(n_seeds=3, n_external=1, E_std=0.0100, theta_deg_std=None, k_external_std=None),
    (0.32, 0.5): dict(n_seeds=3, n_external=3, E_std=0.0138, theta_deg_std=10.13, k_external_std=0.031),
    (0.32, 0.6): dict(n_seeds=3, n_external=3, E_std=0.0013, theta_deg_std=12.40, k_external_std=0.096),
    (0.45, 0.4): dict(n_seeds=3, n_external=0, E_std=0.0053, theta_deg_std=None, k_external_std=None),
    (0.45, 0.5): dict(n_seeds=3, n_external=0, E_std=0.0203, theta_deg_std=None, k_external_std=None),
    (0.45, 0.6): dict(n_seeds=3, n_external=3, E_std=0.0054, theta_deg_std=8.90, k_external_std=0.058),
    (0.65, 0.6): dict(n_seeds=3, n_external=0, E_std=0.0106, theta_deg_std=None, k_external_std=None),
}
#: the friction angle's packing scatter at 200 mm (benchmarks/biaxial.md: three packings, 23.8 +- 0.3 deg)
FRICTION_ANGLE_STD_200MM = 0.3


def _scatter(case: dict) -> dict | None:
    for (s, h), v in MEASURED_SEED_SCATTER.items():
        if abs(case["s"] - s) < 1e-9 and abs(case["h"] - h) < 1e-9 and abs(case["b"] - 0.1) < 1e-9:
            return v
    return None


def study_comparison(rep: dict) -> list[dict]:
    """Every number of the study (:mod:`pembjax.study`: the numbers its text states) that
    this run measures, beside pembjax's value: rows of ``quantity``, ``case`` (or None), ``study``,
    ``pembjax``, ``scatter`` (the seed or packing std that benchmarks measured for this setting, None
    where none was measured) and ``agrees`` (for verdicts and trends: True / False; None for a number,
    whose difference the reader weighs against the scatter)."""
    from pembjax import study as S

    rows = []
    b = rep.get("biaxial")
    if b:
        size = b.get("size")
        full = size is not None and abs(float(size) - 0.2) < 1e-9
        rows.append(
            dict(
                quantity="friction angle, eq. 4 with c = 0 [deg]",
                case=None,
                study=S.FRICTION_ANGLE_DEG,
                pembjax=b.get("friction_angle_deg"),
                scatter=FRICTION_ANGLE_STD_200MM if full else None,
                agrees=None,
                note="sample size not recorded"
                if size is None
                else f"{float(size) * 1e3:g} mm sample" + ("" if full else " (the study's is 200 mm)"),
            )
        )
    cases = rep.get("cases") or []
    for t in cases:
        name = f"s = {t['s'] * 1e3:.0f}, b = {t['b'] * 1e3:.0f}, h = {t['h'] * 1e3:.0f} mm"
        sc = _scatter(t)
        rows.append(
            dict(
                quantity="unit weight from the stress-depth slope [kN/m^3]",
                case=name,
                study=S.UNIT_WEIGHT_SLOPE / 1e3,
                pembjax=None if t.get("unit_weight") is None else t["unit_weight"] / 1e3,
                scatter=None,
                agrees=None,
                note="",
            )
        )
        verdict, source = S.study_external_surface(t["s"], t["b"], t["h"])
        rows.append(
            dict(
                quantity="external failure surface",
                case=name,
                study=verdict,
                pembjax=bool(t["external_failure_surface"]),
                scatter=None if sc is None else f"{sc['n_external']} of {sc['n_seeds']} seeds",
                agrees=bool(t["external_failure_surface"]) == verdict,
                note=source,
            )
        )
        if t.get("external_failure_surface"):
            rows.append(
                dict(
                    quantity="theta of the external surface [deg]",
                    case=name,
                    study=None,
                    pembjax=t.get("theta_deg"),
                    scatter=None if sc is None else sc["theta_deg_std"],
                    agrees=None,
                    note="the study gives no number (its Fig. 8); it falls as h grows",
                )
            )
            rows.append(
                dict(
                    quantity="k along the external surface",
                    case=name,
                    study=S.K_EXTERNAL,
                    pembjax=t.get("k_external"),
                    scatter=None if sc is None else sc["k_external_std"],
                    agrees=None,
                    note=f"Rankine Ka = {S.KA_STUDY} in the study",
                )
            )
        if abs(t["s"] - 0.32) < 1e-9 and abs(t["h"] - 0.4) < 1e-9 and abs(t["b"] - 0.1) < 1e-9:
            for part, key in (("pile", "pile_stress"), ("soil", "soil_stress")):
                a, z = S.CASE_1A_STRESS[part]
                got = (t.get(f"{key}_initial"), t.get(f"{key}_final"))
                rows.append(
                    dict(
                        quantity=f"{part} stress before -> after lowering [kPa] (case 1A)",
                        case=name,
                        study=f"{a / 1e3:g} -> {z / 1e3:g}",
                        pembjax=None if None in got else f"{got[0] / 1e3:.1f} -> {got[1] / 1e3:.1f}",
                        scatter=None,
                        agrees=None,
                        note="Fig. 10",
                    )
                )
        rows.append(
            dict(
                quantity="efficacy E = Fp / W",
                case=name,
                study=None,
                pembjax=t.get("efficacy"),
                scatter=None if sc is None else sc["E_std"],
                agrees=None,
                note="the study's values are in its figures only",
            )
        )
    # the study's trends, where the run has two cases that differ in one of h and s - b
    for i, t1 in enumerate(cases):
        for t2 in cases[i + 1 :]:
            same_sb = abs((t1["s"] - t1["b"]) - (t2["s"] - t2["b"])) < 1e-9
            if same_sb and abs(t1["h"] - t2["h"]) > 1e-9:
                lo, hi = sorted((t1, t2), key=lambda t: t["h"])
                rows.append(
                    dict(
                        quantity="E increases with h (same s - b)",
                        case=f"h = {lo['h'] * 1e3:.0f} -> "
                        f"{hi['h'] * 1e3:.0f} mm at s - b = {(lo['s'] - lo['b']) * 1e3:.0f} mm",
                        study=True,
                        pembjax=bool(hi["efficacy"] > lo["efficacy"]),
                        scatter=None,
                        agrees=bool(hi["efficacy"] > lo["efficacy"]),
                        note="",
                    )
                )
            elif abs(t1["h"] - t2["h"]) < 1e-9 and not same_sb:
                lo, hi = sorted((t1, t2), key=lambda t: t["s"] - t["b"])
                rows.append(
                    dict(
                        quantity="E decreases with s - b (same h)",
                        case=f"s - b = "
                        f"{(lo['s'] - lo['b']) * 1e3:.0f} -> {(hi['s'] - hi['b']) * 1e3:.0f} mm at h = "
                        f"{lo['h'] * 1e3:.0f} mm",
                        study=True,
                        pembjax=bool(hi["efficacy"] < lo["efficacy"]),
                        scatter=None,
                        agrees=bool(hi["efficacy"] < lo["efficacy"]),
                        note="",
                    )
                )
    return rows


def build_report(out: str, scale: str, results: dict, timing: dict, argv: Sequence[str]) -> dict:
    """Write report.json, report.md and arching_vs_dem.png into ``out`` from the stage ``results`` (by
    stage name: ``biaxial``, the trapdoor cases ``trapdoor_*`` in the pipeline's order, ``models``, ``fit``)
    and ``timing``; returns the report dict (the cases as the list ``cases``)."""
    biax, mod, fit = (results.get(k) for k in ("biaxial", "models", "fit"))
    cases = [dict(v) for k, v in results.items() if k.startswith("trapdoor") and v]
    rep = dict(
        scale=scale,
        command=command_line(argv),
        data_label=DATA_LABEL,
        timing=timing,
        biaxial=biax,
        cases=cases,
        models=mod,
        fit=fit,
        files={},
    )
    phi = mod["phi_deg"] if mod else None
    if phi is not None:
        from pembjax.arching import default_ka

        ka = float(default_ka(math.radians(phi)))
        for c in cases:
            c["ka_rankine_dem_phi"] = ka
    rep["study_comparison"] = study_comparison(rep)
    if mod:
        plot_arching(mod, fit, os.path.join(out, "arching_vs_dem.png"))
    if biax:
        rep["files"].update(biax.get("files", {}))
    for c in cases:
        rep["files"][c.get("name") or "trapdoor"] = c.get("files", {})
    if mod:
        rep["files"]["arching_png"] = "arching_vs_dem.png"
    rep["files"].update(report_md="report.md", report_json="report.json")
    write_json(os.path.join(out, "report.json"), rep)
    atomic.write_text(os.path.join(out, "report.md"), markdown(rep))
    return rep
