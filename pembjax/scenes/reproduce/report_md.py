"""The text of ``report.md``, the report of ``pembjax reproduce`` (:mod:`pembjax.scenes.reproduce.report`
builds the report dict and writes the files): :func:`markdown` renders the sections (biaxial test,
trapdoor cases with the external failure surface's criteria, arching models, fit, the study beside
pembjax, timing) from the report dict; :func:`fmt` formats a number that may be missing (also used by
the CLI's summary).
"""

from __future__ import annotations

from typing import Any

from pembjax.scenes.reproduce.config import DATA_LABEL


def fmt(x: Any, spec: str = ".4g") -> str:
    """``x`` formatted by ``spec``; None is ``n/a``, text stays text."""
    if x is None:
        return "n/a"
    if isinstance(x, str):
        return x
    return format(x, spec)


def study_comparison_md(rows: list[dict]) -> list[str]:
    """report.md's table of :func:`pembjax.scenes.reproduce.report.study_comparison`'s rows."""
    if not rows:
        return []

    def cell(v):
        if isinstance(v, bool):
            return "yes" if v else "no"
        return fmt(v, ".3g") if not isinstance(v, str) else v

    L = [
        "## The study beside pembjax",
        "",
        "Every number of the study that this run measures (the values of `pembjax.study`), with the seed "
        "or packing scatter that benchmarks/trapdoor.md and benchmarks/biaxial.md measured for the same setting "
        "(n/a: not measured there).",
        "",
        "| quantity | case | study | pembjax | scatter | agrees | note |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        ag = "" if r["agrees"] is None else ("yes" if r["agrees"] else "**no**")
        L.append(
            f"| {r['quantity']} | {r['case'] or ''} | {cell(r['study'])} | {cell(r['pembjax'])} | "
            f"{cell(r['scatter'])} | {ag} | {r['note']} |"
        )
    return L + [""]


def external_criteria_md(c: dict | None) -> list[str]:
    """report.md's lines of the external failure surface's criteria (the numbers that decided
    ``external_failure_surface``; criteria as stated in
    :func:`pembjax.scenes.trapdoor.analysis.failure_surfaces`), each beside its threshold."""
    if not c:
        return ["External failure surface criteria: not recorded (trapdoor stage stored by an older version).", ""]

    def mm(v):
        return "n/a" if v is None else f"{v * 1e3:.0f} mm"

    fe = f"{c['f_external']:g}"
    one = c["moving_row_y"] is not None
    two = one and c["rows_above_w_max_min"] is not None and c["rows_above_w_max_min"] < c["f_external"]
    verdict = "external failure surface accepted" if c["accepted"] else "no external failure surface"
    return [
        "External failure surface, criteria of `pembjax.scenes.trapdoor.analysis.failure_surfaces` "
        f"(zone measure {c['measure']}; reference {c['reference']}): **{verdict}** ({c['reason']}).",
        "",
        "| criterion | number | threshold | holds |",
        "| --- | --- | --- | --- |",
        f"| 1. a moving zone: largest w of the lowest moving row (y = {mm(c['moving_row_y'])}) | "
        f"{fmt(c['moving_row_w_max'], '.3f')} | >= f_external = {fe} | {'yes' if one else 'no'} |",
        f"| 2. a stable row above it: smallest row maximum of w over the {c['rows_above_moving']} rows above "
        f"(at y = {mm(c['rows_above_w_max_min_y'])}) | {fmt(c['rows_above_w_max_min'], '.3f')} | < f_external = {fe} | "
        f"{'yes' if two else 'no'} |",
        "",
        f"Candidate points {c['n_candidate_points']} (one per moving row), accepted {c['n_accepted_points']} (below "
        f"the first stable row, y = {mm(c['stable_row_y'])}); largest w of the top row "
        f"{fmt(c['top_row_w_max'], '.3f')}; theta {fmt(c['theta_deg'], '.1f')} deg and the outward reach "
        f"{mm(c['outward_reach'])} describe the surface and decide nothing (internal surface: w >= "
        f"{c['f_internal']:g}).",
        "",
    ]


def markdown(rep: dict) -> str:
    """report.md's text from the report dict."""
    from pembjax import study as S

    L = [
        f"# pembjax reproduce ({rep['scale']} scale)",
        "",
        f"Command: `{rep['command'].strip()}`. Liu, Xu & Zhou (2022) pipeline on pembjax's DEM; all efficacies "
        f"below are **{DATA_LABEL}**. SI units, angles in degrees.",
        "",
    ]
    b = rep["biaxial"]
    if b:
        L += [
            "## 1. Biaxial test",
            "",
            f"{b['n_particles']} disks, porosity {fmt(b['porosity'], '.3f')} after consolidation.",
            "",
            "| sigma_3 [kPa] | peak q [kPa] | phi by eq. 4 [deg] |",
            "| --- | --- | --- |",
        ]
        for c, q, p in zip(b["confining_pa"], b["peak_q_pa"], b["friction_angle_eq4_deg"]):
            L.append(f"| {c / 1e3:g} | {q / 1e3:.2f} | {p:.2f} |")
        L += [
            "",
            f"Friction angle (the study's definition: eq. 4 with c = 0, the envelope through the origin of "
            f"the three peak circles): {fmt(b.get('friction_angle_deg'), '.2f')} +- "
            f"{fmt(b.get('friction_angle_se_deg'), '.2f')} deg (study: {S.FRICTION_ANGLE_DEG:g} deg by eq. 4); "
            f"mean of eq. 4 over the pressures: {b['friction_angle_eq4_mean_deg']:.2f} deg; "
            f"Mohr-Coulomb fit with a free cohesion "
            f"(not the study's definition): {fmt(b['mohr_coulomb_friction_angle_deg'], '.2f')} +- "
            f"{fmt(b['mohr_coulomb_friction_angle_se_deg'], '.2f')} deg, "
            f"c = {fmt(b['cohesion_pa'] / 1e3, '.2f')} kPa. "
            f"Local damping frame: {b.get('damping_frame', 'absolute')}. Inertial "
            f"number of the shearing {fmt(b['inertial_number'][0] if b.get('inertial_number') else None, '.2g')} "
            f"(see benchmarks/biaxial.md: the local damping's drag on the platen grows with it).",
            "",
            "![biaxial](biaxial_curves.png) ![mohr](biaxial_mohr.png)",
            "",
        ]
    for i, t in enumerate(rep.get("cases") or []):
        held = t["held"]
        f = t.get("files") or {}
        rel = ">" if t["h"] > t["s"] - t["b"] else "<="
        L += [
            f"## 2.{i + 1} Trapdoor case s = {t['s'] * 1e3:.0f}, b = {t['b'] * 1e3:.0f}, h = {t['h'] * 1e3:.0f} mm",
            "",
            f"h {rel} s - b = {(t['s'] - t['b']) * 1e3:.0f} mm; {t['n_particles']} disks "
            f"({t.get('sample_method')} sample, seed {t.get('seed', 0)}), delta = {t['delta_max'] * 1e3:.2f} mm.",
            "",
            "| quantity | value |",
            "| --- | --- |",
            f"| unit weight (sigma_zz-depth slope) | {t['unit_weight'] / 1e3:.2f} kN/m^3 (W / s h: "
            f"{t['unit_weight_mean'] / 1e3:.2f}; study {S.UNIT_WEIGHT_SLOPE / 1e3:.2f}) |",
            f"| trapdoor speed, inertial number I | {t['speed'] * 1e3:.2f} mm/s, I = {t['inertial_number']:.2g} |",
            f"| E at delta = 0 (b / s = {t['area_ratio']:.3f}) | {t['efficacy_initial']:.4f} |",
            f"| E at delta_max (door held) | {t['efficacy']:.4f} (scatter of the held plateau "
            f"{fmt(t['sigma_E'], '.2g')}) |",
            f"| pile / soil stress | {t['pile_stress_initial'] / 1e3:.1f} -> {t['pile_stress_final'] / 1e3:.1f} "
            f"kPa / {t['soil_stress_initial'] / 1e3:.1f} -> {t['soil_stress_final'] / 1e3:.1f} kPa |",
            f"| external failure surface | {'yes' if t['external_failure_surface'] else 'no'}"
            f"{': ' + t['external_reason'] if t.get('external_reason') else ''} |",
            f"| theta (straight fit O-B, from the horizontal; 90 = vertical) | {fmt(t['theta_deg'], '.1f')} deg |",
            f"| k along the external surface | {fmt(t['k_external'], '.3f')} (Rankine ka at DEM phi: "
            f"{fmt(t.get('ka_rankine_dem_phi'), '.3f')}; study {S.K_EXTERNAL} vs {S.KA_STUDY}) |",
            "",
            *external_criteria_md(t.get("external_criteria")),
            "Held E(delta): "
            + ", ".join(f"{d * 1e3:.2f} mm: {e:.4f}" for d, e in zip(held["delta"], held["efficacy"])),
            "",
        ]
        if f:
            L += [
                f"![E]({f['efficacy_png']}) ![displacement]({f['displacement_png']})",
                "",
                f"![stress]({f['stress_png']})",
                "",
            ]
    m = rep["models"]
    if m:
        L += [
            "## 3. Arching models at these geometries",
            "",
            f"DEM friction angle {m['phi_deg']:.2f} deg ({m['phi_source']}); each case at its own DEM unit weight.",
            "",
            f"| case | DEM E | model | E at DEM phi | E at phi = {m['study_phi_deg']:g} deg |",
            "| --- | --- | --- | --- | --- |",
        ]
        for c in m["cases"]:
            name = f"s = {c['s'] * 1e3:.0f}, h = {c['h'] * 1e3:.0f} mm"
            for k in c["at_dem_phi"]:
                L.append(
                    f"| {name} | {c['dem_efficacy']:.4f} | {k} | {fmt(c['at_dem_phi'][k])} | "
                    f"{fmt(c['at_study_phi'][k])} |"
                )
        L += ["", "![arching](arching_vs_dem.png)", ""]
    fi = rep["fit"]
    if fi:
        d = fi["data"]
        pts = "; ".join(
            f"E = {e:.4f} +- {fmt(sg, '.2g')} at s = {s:g}, b = {b:g}, h = {h:g} m"
            for e, sg, s, b, h in zip(d["E"], d["sigma_E"], d["s"], d["b"], d["h"])
        )
        L += [
            "## 4. Differentiable fit of the inclined model to the DEM efficacies",
            "",
            f"Data: {len(d['E'])} point(s), {DATA_LABEL}: {pts}. Method: {fi['method']}.",
            "",
            "| free parameter | fixed (gamma [N/m^3], phi [deg]) | value | SE | SE with the misfit | chi2 (p) | "
            "E model per case | residual per case | converged |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for k, r in fi["fits"].items():
            if "error" in r:
                L.append(f"| {k} | | {r['error']} | | | | | | |")
            else:
                fx = ", ".join(f"{a} = {fmt(v, '.4g')}" for a, v in r["fixed"].items())
                chi = "n/a" if "p_value" not in r else f"{r['chi2']:.3g} ({r['p_value']:.2g})"
                L.append(
                    f"| {r['parameter']} | {fx} | {r['value']:.4f} | {fmt(r['stderr'], '.2g')} | "
                    f"{fmt(r.get('stderr_with_misfit'), '.2g')} | {chi} | "
                    f"{', '.join(f'{e:.4f}' for e in r['efficacy_model'])} | "
                    f"{', '.join(f'{e:.2g}' for e in r['residual'])} | {r['success']} |"
                )
        carried = [r.get("model_carries_data") for r in fi["fits"].values() if "p_value" in r]
        L += [
            "",
            (
                "One data point and one parameter: the fit is exact by construction; the SE is the data's "
                "sigma (scatter of the held E plateau) propagated through dE/dparameter."
                if len(d["E"]) == 1
                else "The SE is the Gauss-Newton one with each case's held-plateau scatter as its absolute sigma "
                "(the residual variance where a case has none); p is the probability of a chi2 this large "
                "if the model with this one parameter were right, and the SE with the misfit is scaled by "
                "sqrt(chi2 / (N - 1)) where that exceeds 1."
            )
            + (
                " **One parameter of the inclined model does not carry these cases** (p < 0.05): the DEM's E "
                "changes with the geometry more than the model's does, so the fitted value describes neither "
                "case alone."
                if carried and not all(carried)
                else ""
            ),
            "",
        ]
    L += study_comparison_md(rep.get("study_comparison") or [])
    tm = rep["timing"]
    L += ["## Timing", "", "| stage | wall [s] | CPU [s] | this run |", "| --- | --- | --- | --- |"]
    for k, x in tm["stages"].items():  # in the pipeline's order
        L.append(f"| {k} | {x['wall_s']:.1f} | {x['cpu_s']:.1f} | {'skipped (stored)' if x['skipped'] else 'ran'} |")
    L += [
        "",
        f"Stages' total: {tm['stages_wall_s']:.1f} s wall, {tm['stages_cpu_s']:.1f} s CPU (as measured when "
        f"each stage ran); this invocation: {tm['this_run_wall_s']:.1f} s wall.",
        "",
    ]
    return "\n".join(L)
