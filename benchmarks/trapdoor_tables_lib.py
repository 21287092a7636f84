"""Helpers of benchmarks/trapdoor.py: the markdown tables of its sections (speed, grid, study, seeds)."""

from __future__ import annotations

import numpy as np

try:
    from benchmarks.trapdoor_lib import cost
except ImportError:  # run as a file: python benchmarks/trapdoor.py (its folder is on sys.path)
    from trapdoor_lib import cost


def speed_table(out):
    runs = out["runs"]
    c = out["case"]
    n = len(out["seeds"])
    lines = [
        f"case s = {c['s'] * 1e3:g} mm, b = {c['b'] * 1e3:g} mm, h = {c['h'] * 1e3:g} mm, "
        f"{runs[0]['n_particles']} disks ({c['sample_method']}, seeds {out['seeds']}), delta "
        f"{c['delta_max'] * 1e3:g} mm in {c['stages']} held stages; E at equilibrium after each stage",
        "",
        "| delta [mm] | "
        + " | ".join(f"E {r['name']}" for r in runs)
        + " | mean (half - default) | its std. error | seed-to-seed std of E (default) |",
        "|---" * (len(runs) + 4) + "|",
    ]
    for k, dl in enumerate(runs[0]["held_delta"]):
        vals = " | ".join(f"{r['held_efficacy'][k]:.4f}" for r in runs)
        se = "-" if out["se_diff"] is None else f"{out['se_diff'][k]:.4f}"
        sd = "-" if out["seed_std_default"] is None else f"{out['seed_std_default'][k]:.4f}"
        lines.append(f"| {dl * 1e3:.2f} | {vals} | {out['mean_diff'][k]:+.4f} | {se} | {sd} |")
    lines += [
        "",
        "| run | disks | speed [mm/s] | I | lowering steps | hold steps | settle steps | "
        "wall: lowering + holds [s] | wall: settle [s] | wall: run [s] | load avg at end |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        st = r["steps"]
        lines.append(
            f"| {r['name']} | {r['n_particles']} | {r['speed'] * 1e3:.3g} | {r['inertial_number']:.2g} | "
            f"{st['lower']} | {st['hold']} | {st['settle']} | {r['wall_parts']['lower']:.0f} | "
            f"{r['wall_parts']['settle']:.0f} | {r['wall_time_s']:.0f} | {r['loadavg_end']} |"
        )
    if n > 1:
        lines += ["", f"({n} seeds: the first run of the process includes JIT compilation.)"]
    return "\n".join(lines)


def grid_table(out):
    lines = [
        f"scale {out['scale']:g}: s = {[x * 1e3 for x in out['s']]} mm, b = {out['b'] * 1e3:g} mm, "
        f"delta = {out['delta'] * 1e3:g} mm, {out['stages']} held stages, {out['sample']} samples; "
        f"DEM vs 'h > s - b': {out['agrees_with_study']}",
        "",
        "| s [mm] | h [mm] | disks | E | E before | external | theta [deg] | h > s - b | agrees | "
        "E inclined | E Terzaghi | I | steps | wall [s] |",
        "|---" * 14 + "|",
    ]
    f = lambda x, fmt: "-" if x is None else format(x, fmt)  # noqa: E731
    for c in out["cases"]:
        lines.append(
            f"| {c['s'] * 1e3:g} | {c['h'] * 1e3:g} | {c['n_particles']} | {c['E']:.4f} | "
            f"{c['E_initial']:.4f} | {c['external_failure_surface']} | {f(c['theta_deg'], '.1f')} | "
            f"{c['h_gt_s_minus_b']} | {c['agrees_with_study']} | {f(c['E_inclined'], '.4f')} | "
            f"{f(c['E_terzaghi'], '.4f')} | {c['inertial_number']:.2g} | {c['steps']} | "
            f"{f(c['wall_time_s'], '.0f')} |"
        )
    e = out["estimate"]
    lines += [
        "",
        f"grid wall time {out['grid_wall_time_s']:.0f} s (load avg {out['machine_start']['loadavg']} "
        f"-> {out['machine_end']['loadavg']})",
        "",
        f"ESTIMATE for the study's full grid from {e['seconds_per_particle_step']:.3g} s per particle-step "
        f"(range {e['rate_range'][0]:.3g}-{e['rate_range'][1]:.3g}), {e['particles_per_m2']:.0f} disks/m^2, "
        f"{e['settle_hold_steps']:.0f} settle+hold steps per case: "
        f"total {e['total_wall_time_s'] / 3600:.1f} h",
        "",
        "| s [mm] | h [mm] | disks (est.) | steps (est.) | wall [h] (est.) |",
        "|---|---|---|---|---|",
    ]
    for r in e["cases"]:
        lines.append(
            f"| {r['s'] * 1e3:g} | {r['h'] * 1e3:g} | {r['n_particles']} | {r['steps']} | "
            f"{r['wall_time_s'] / 3600:.2f} |"
        )
    return "\n".join(lines)


def seeds_table(out):
    f = lambda x, fmt: "-" if x is None else format(x, fmt)  # noqa: E731
    pm = lambda m, s, fmt: "-" if m is None else format(m, fmt) + ("" if s is None else " +- " + format(s, fmt))  # noqa: E731
    runs = {}
    for c in out["cases"]:
        runs.setdefault((c["s"], c["h"]), []).append(c)
    lines = [
        "| s [mm] | h [mm] | s - b [mm] | seeds | external (seeds) | agrees | theta [deg] | k ext. | E | "
        "E per seed | plateau sigma_E (mean) | E inclined | E Terzaghi |",
        "|---" * 13 + "|",
    ]
    for r in out["seed_scatter"]:
        cs = runs[(r["s"], r["h"])]
        th = ", ".join(f(c["theta_deg"], ".0f") for c in cs)
        lines.append(
            f"| {r['s'] * 1e3:g} | {r['h'] * 1e3:g} | {r['s_minus_b'] * 1e3:g} | {r['seeds']} | "
            f"{r['n_external']}/{r['n_seeds']} | {r['agrees_with_study']}/{r['n_seeds']} | "
            f"{pm(r['theta_deg_mean'], r['theta_deg_std'], '.1f')} ({th}) | "
            f"{pm(r['k_external_mean'], r['k_external_std'], '.2f')} | "
            f"{pm(r['E_mean'], r['E_std'], '.3f')} | {', '.join(format(c['E'], '.3f') for c in cs)} | "
            f"{f(r['sigma_E_plateau_mean'], '.3f')} | {f(r['E_inclined'], '.3f')} | "
            f"{f(r['E_terzaghi'], '.3f')} |"
        )
    for name, what in (
        ("fits_seed_std", "seed-mean E, error = the pooled seed std"),
        ("fits_plateau_std", "every run's E, error = its plateau std"),
    ):
        lines += [
            "",
            f"arching-fit ({what}; gamma = {out['unit_weight_mean']:.0f} N/m^3):",
            "",
            "| options | fitted | chi2 / dof | data | exit |",
            "|---|---|---|---|---|",
        ]
        for r in out[name]:
            vals = ", ".join(f"{k} = {v:.4g} +- {r['stderr'][k]:.2g}" for k, v in r["values"].items())
            lines.append(
                f"| `{r['options']}` | {vals} | {r['chi2_reduced']:.3g} | {r['n_data']} | {r['exit_status']} |"
            )
    return "\n".join(lines)


def study_table(out, full):
    f = lambda x, fmt: "-" if x is None else format(x, fmt)  # noqa: E731
    lines = [
        f"the study's grid, finished cases {len(out['cases'])} of {len(out['cases']) + len(out['missing'])}; "
        f"DEM external surface == (h > s - b): {out['agrees_with_study']}; sum of case wall times "
        f"{out['case_wall_time_s'] / 3600:.2f} h",
        "",
        "| s [mm] | h [mm] | s - b [mm] | disks | E | sigma_E | E before | external | theta [deg] | k ext. | "
        "OB reach over cap [mm] | h > s - b | agrees | gamma [kN/m^3] | E inclined | E Terzaghi | "
        "steps (settle/lower/hold) | wall: sample / settle / lower+hold / total [s] | s per particle-step |",
        "|---" * 19 + "|",
    ]
    reach = out["outward_reach"]
    key = lambda c: f"{c['s']}_{c['h']}"  # noqa: E731
    for c in out["cases"]:
        sm = full[(c["s"], c["h"])]
        w, stp = sm["wall_time_s"], sm["steps"]
        lines.append(
            f"| {c['s'] * 1e3:g} | {c['h'] * 1e3:g} | {c['s_minus_b'] * 1e3:g} | {c['n_particles']} | "
            f"{c['E']:.4f} | {c['sigma_E']:.4f} | {c['E_initial']:.3f} | {c['external_failure_surface']} | "
            f"{f(c['theta_deg'], '.1f')} | {f(c['k_external'], '.2f')} | "
            f"{f(None if reach[key(c)] is None else 1e3 * reach[key(c)], '.0f')} | {c['h_gt_s_minus_b']} | "
            f"{c['agrees_with_study']} | {c['unit_weight'] / 1e3:.1f} | {f(c['E_inclined'], '.4f')} | "
            f"{f(c['E_terzaghi'], '.4f')} | {stp['settle']}/{stp['lower']}/{stp['hold']} | "
            f"{w['sample']:.0f} / {w['settle']:.0f} / {w['lower']:.0f} / {w['total']:.0f}"
            f"{' (rec.)' if 'wall_time_reconstructed' in sm else ''} | {cost(sm):.3g} |"
        )
    e = out["estimate_missing"]
    if e["cases"]:
        lines += [
            "",
            f"ESTIMATE for the {len(e['cases'])} cases not finished (from the finished ones: "
            f"{e['seconds_per_particle_step']:.3g} s per particle-step, {e['settle_steps_per_m']:.0f} settle "
            f"and {e['hold_steps_per_m']:.0f} hold steps per m of height, "
            f"{e['sample_s_per_disk_lift']:.3g} s of compaction per disk and lift): "
            f"{e['total_wall_time_s'] / 3600:.1f} h on one core",
            "",
            "| s [mm] | h [mm] | disks (est.) | steps (est.) | wall [h] (est.) |",
            "|---|---|---|---|---|",
        ]
        for r in e["cases"]:
            lines.append(
                f"| {r['s'] * 1e3:g} | {r['h'] * 1e3:g} | {r['n_particles']} | {r['steps']} | "
                f"{r['wall_time_s'] / 3600:.2f} |"
            )
    for key, rows in out["stages"].items():
        if not rows:
            continue
        s_, h_ = (float(x) for x in key.split("_"))
        names = list(rows[0]["criteria"])
        lines += [
            "",
            f"s = {s_ * 1e3:g} mm, h = {h_ * 1e3:g} mm (h > s - b): failure-surface analysis at every held "
            "stage (w = settlement / delta, mirror-averaged, top row of cells; external surface by "
            "reference and f_external, theta in deg)",
            "",
            "| delta [mm] | E | w top, pile column | w top, centre | OB reach over cap [mm] | "
            + " | ".join(names)
            + " |",
            "|---" * (5 + len(names)) + "|",
        ]
        for r in rows:
            cells = [
                ("yes" if v[0] else "no") + ("" if v[1] is None else f" ({v[1]:.0f})") for v in r["criteria"].values()
            ]
            ro = r.get("outward_reach")
            lines.append(
                f"| {r['delta'] * 1e3:.2f} | {r['E']:.3f} | {r['w_top_pile']:.2f} | {r['w_top_centre']:.2f} | "
                f"{'-' if ro is None else format(1e3 * ro, '.0f')} | " + " | ".join(cells) + " |"
            )
    pooled = []
    for sp in out.get("speed_pairs", []):
        d = np.asarray(sp["E_half"]) - np.asarray(sp["E_default"])
        sig = float(np.hypot(sp["sigma_E"][0], sp["sigma_E"][1]))  # scatter of a difference of two plateaus
        lines += [
            "",
            f"speed pair s = {sp['case'][0] * 1e3:.0f} mm, h = {sp['case'][1] * 1e3:.0f} mm: default "
            f"{sp['speed'][0] * 1e3:.3g} mm/s (I = {sp['inertial_number'][0]:.2g}), "
            f"half {sp['speed'][1] * 1e3:.3g} mm/s (I = {sp['inertial_number'][1]:.2g}); wall "
            f"{sp['wall_time_s'][0]['total']:.0f} s and {sp['wall_time_s'][1]['total']:.0f} s; "
            f"plateau scatter "
            f"sigma_E {sp['sigma_E'][0]:.4f} / {sp['sigma_E'][1]:.4f}, so sigma_diff = {sig:.4f}",
            "",
            "| delta [mm] | E default | E half speed | half - default | (half - default) / sigma_diff |",
            "|---|---|---|---|---|",
        ]
        for x, a, b, dd in zip(sp["delta"], sp["E_default"], sp["E_half"], d):
            lines.append(f"| {x * 1e3:.2f} | {a:.4f} | {b:.4f} | {dd:+.4f} | {dd / sig:+.2f} |")
        dd = d[1:]
        pooled.append(dd)
        lines += [
            "",
            f"over the {len(dd)} held stages after delta = 0: {mean_sd_se(dd)}; "
            f"E at delta = 0 {'identical' if d[0] == 0 else f'differs by {d[0]:+.2e}'}",
        ]
    if len(pooled) > 1:
        dd = np.concatenate(pooled)
        lines += ["", f"pooled over the {len(pooled)} pairs ({len(dd)} held stages): {mean_sd_se(dd)}"]
    return "\n".join(lines)


def mean_sd_se(d):
    """'mean difference .., std .., standard error ..' of the differences d (sample std, ddof = 1)."""
    sd = d.std(ddof=1)
    return f"mean difference {d.mean():+.4f}, std {sd:.4f}, standard error {sd / np.sqrt(len(d)):.4f}"
