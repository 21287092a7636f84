"""Helpers of benchmarks/trapdoor.py: a case folder's summary and failure surfaces, the arching fits of a
grid's efficacy CSV, the cost estimate of missing cases and the markdown tables of each section."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

import pembjax

pembjax.enable_x64()

from pembjax.scenes import trapdoor as T  # noqa: E402


def speed_table(out):
    runs = out["runs"]
    c = out["case"]
    n = len(out["seeds"])
    lines = [f"case s = {c['s'] * 1e3:g} mm, b = {c['b'] * 1e3:g} mm, h = {c['h'] * 1e3:g} mm, "
             f"{runs[0]['n_particles']} disks ({c['sample_method']}, seeds {out['seeds']}), delta "
             f"{c['delta_max'] * 1e3:g} mm in {c['stages']} held stages; E at equilibrium after each stage", "",
             "| delta [mm] | " + " | ".join(f"E {r['name']}" for r in runs) +
             " | mean (half - default) | its std. error | seed-to-seed std of E (default) |",
             "|---" * (len(runs) + 4) + "|"]
    for k, dl in enumerate(runs[0]["held_delta"]):
        vals = " | ".join(f"{r['held_efficacy'][k]:.4f}" for r in runs)
        se = "-" if out["se_diff"] is None else f"{out['se_diff'][k]:.4f}"
        sd = "-" if out["seed_std_default"] is None else f"{out['seed_std_default'][k]:.4f}"
        lines.append(f"| {dl * 1e3:.2f} | {vals} | {out['mean_diff'][k]:+.4f} | {se} | {sd} |")
    lines += ["", "| run | disks | speed [mm/s] | I | lowering steps | hold steps | settle steps | "
              "wall: lowering + holds [s] | wall: settle [s] | wall: run [s] | load avg at end |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        st = r["steps"]
        lines.append(f"| {r['name']} | {r['n_particles']} | {r['speed'] * 1e3:.3g} | {r['inertial_number']:.2g} | "
                     f"{st['lower']} | {st['hold']} | {st['settle']} | {r['wall_parts']['lower']:.0f} | "
                     f"{r['wall_parts']['settle']:.0f} | {r['wall_time_s']:.0f} | {r['loadavg_end']} |")
    if n > 1:
        lines += ["", f"({n} seeds: the first run of the process includes JIT compilation.)"]
    return "\n".join(lines)


def grid_table(out):
    lines = [f"scale {out['scale']:g}: s = {[x * 1e3 for x in out['s']]} mm, b = {out['b'] * 1e3:g} mm, "
             f"delta = {out['delta'] * 1e3:g} mm, {out['stages']} held stages, {out['sample']} samples; "
             f"DEM vs 'h > s - b': {out['agrees_with_study']}", "",
             "| s [mm] | h [mm] | disks | E | E before | external | theta [deg] | h > s - b | agrees | "
             "E inclined | E Terzaghi | I | steps | wall [s] |", "|---" * 14 + "|"]
    f = lambda x, fmt: "-" if x is None else format(x, fmt)  # noqa: E731
    for c in out["cases"]:
        lines.append(f"| {c['s'] * 1e3:g} | {c['h'] * 1e3:g} | {c['n_particles']} | {c['E']:.4f} | "
                     f"{c['E_initial']:.4f} | {c['external_failure_surface']} | {f(c['theta_deg'], '.1f')} | "
                     f"{c['h_gt_s_minus_b']} | {c['agrees_with_study']} | {f(c['E_inclined'], '.4f')} | "
                     f"{f(c['E_terzaghi'], '.4f')} | {c['inertial_number']:.2g} | {c['steps']} | "
                     f"{f(c['wall_time_s'], '.0f')} |")
    e = out["estimate"]
    lines += ["", f"grid wall time {out['grid_wall_time_s']:.0f} s (load avg {out['machine_start']['loadavg']} "
              f"-> {out['machine_end']['loadavg']})", "",
              f"ESTIMATE for the study's full grid from {e['seconds_per_particle_step']:.3g} s per particle-step "
              f"(range {e['rate_range'][0]:.3g}-{e['rate_range'][1]:.3g}), {e['particles_per_m2']:.0f} disks/m^2, "
              f"{e['settle_hold_steps']:.0f} settle+hold steps per case: "
              f"total {e['total_wall_time_s'] / 3600:.1f} h", "",
              "| s [mm] | h [mm] | disks (est.) | steps (est.) | wall [h] (est.) |", "|---|---|---|---|---|"]
    for r in e["cases"]:
        lines.append(f"| {r['s'] * 1e3:g} | {r['h'] * 1e3:g} | {r['n_particles']} | {r['steps']} | "
                     f"{r['wall_time_s'] / 3600:.2f} |")
    return "\n".join(lines)


def summary(case_dir):
    """A case's summary.json; wall times from ``wall_time_reconstructed.json`` where the folder has one.

    That file is written by hand for a case resumed from checkpoints that did not yet keep their wall time
    (code before c0771dd): its summary counts only the last process. It gives the phase times and how they
    were reconstructed (``method``); the summary's own times are kept under ``wall_time_s_summary``.
    """
    with open(os.path.join(case_dir, "summary.json")) as f:
        sm = json.load(f)
    fix = os.path.join(case_dir, "wall_time_reconstructed.json")
    if os.path.exists(fix):
        with open(fix) as f:
            rec = json.load(f)
        sm["wall_time_s_summary"] = sm["wall_time_s"]
        sm["wall_time_s"] = {k: float(rec[k]) for k in ("sample", "settle", "lower", "total")}
        sm["wall_time_reconstructed"] = rec
    return sm


def outward_reach(case_dir, sm):
    """How far [m] the final stable / transition boundary reaches over the pile cap beyond the trapdoor edge.

    ``failure_surfaces``' outward_reach, recomputed from the boundary points in ``result.npz`` for summaries
    written before the key existed; None without points.
    """
    if sm.get("external_outward_reach") is not None:
        return sm["external_outward_reach"]
    with np.load(os.path.join(case_dir, "result.npz")) as z:
        return T.outward_reach(z["surfaces_external"], sm["b"])


def cost(sm):
    """Wall time per particle-step [s] of a case's DEM phases (settling, lowering and holds)."""
    w, st = sm["wall_time_s"], sm["steps"]
    return (w["settle"] + w["lower"]) / (sm["n_particles"] * (st["settle"] + st["lower"] + st["hold"]))


CRITERIA = (("pile_column", 0.05), ("pile_column", 0.1), ("pile_column", 0.2), ("absolute", 0.1))


def stage_surfaces(case_dir, sm):
    """The failure-surface analysis at every held stage of a finished case (from its checkpoint folder).

    The held state after stage k is in ``checkpoint/hold_k.npz``; the displacement field from the start
    of lowering is binned as in the run (cells of 2 d_max = 4 r_max) and analysed with the default criterion and
    the variants in CRITERIA. Returns one row per stage (empty if the folder has no hold files).
    """
    path = os.path.join(case_dir, "result.npz")
    if not os.path.exists(path):
        return []
    z = np.load(path)
    p0, r = z["positions_start"], z["radii"]
    y = z["displacement_y"]
    top = float(y[-1] + 0.5 * (y[1] - y[0]))
    rows = []
    for k in range(len(sm["held"]["delta"]) - 1):
        hold = os.path.join(case_dir, "checkpoint", f"hold_{k}.npz")
        if not os.path.exists(hold):
            break
        with np.load(hold) as hz:
            pk = hz["state__pos"]
        dk = sm["held"]["delta"][k + 1]
        disp = T.displacement_field(p0, pk, sm["s"], top, cell=4 * float(r.max()))     # 2 d_max, as the run
        crit = {}
        for ref, fe in CRITERIA:
            fs = T.failure_surfaces(disp, sm["s"], sm["b"], dk, f_external=fe, reference=ref)
            crit[f"{ref} {fe:g}"] = [bool(fs["external_exists"]), fs["theta_deg"]]
            if ref == "absolute":
                wm = fs["w"]                     # settlement / delta, mirror-averaged
            if (ref, fe) == ("pile_column", 0.1):
                reach = fs["outward_reach"]      # the default criterion's curve OB
        rows.append(dict(delta=dk, E=sm["held"]["efficacy"][k + 1], w_top_pile=float(wm[-1, 0]),
                         w_top_centre=float(np.nanmax(wm[-1])), outward_reach=reach, criteria=crit))
    return rows


FITS = (("inclined", "phi", ()), ("inclined", "ka_factor", ("--phi", "24")), ("terzaghi", "K", ("--phi", "24")),
        ("terzaghi", "phi,K", ()))


def arching_fits(csv_path, gamma):
    """``pembjax arching-fit`` of an efficacy CSV with each option set of FITS (its JSON per fit)."""
    rows = []
    for model, params, extra in FITS:
        cmd = [sys.executable, "-m", "pembjax.cli", "arching-fit", csv_path, "--gamma", f"{gamma:.0f}",
               "--model", model, "--params", params, *extra, "--json"]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode not in (0, 1, 3):
            sys.stderr.write(p.stderr[-2000:])
            raise SystemExit(p.returncode)
        r = json.loads(p.stdout)
        rows.append(dict(options=f"--model {model} --params {params}" + (" " + " ".join(extra) if extra else ""),
                         exit_status=p.returncode, values=r["values"], stderr=r["stderr"], chi2=r["chi2"],
                         chi2_reduced=r["chi2_reduced"], n_data=r["n_data"], at_bound=r["at_bound"],
                         wall_s=r["wall_s"], compile_s=r["compile_s"]))
    return rows


def seeds_table(out):
    f = lambda x, fmt: "-" if x is None else format(x, fmt)  # noqa: E731
    pm = lambda m, s, fmt: "-" if m is None else format(m, fmt) + ("" if s is None else " +- " + format(s, fmt))  # noqa: E731
    runs = {}
    for c in out["cases"]:
        runs.setdefault((c["s"], c["h"]), []).append(c)
    lines = ["| s [mm] | h [mm] | s - b [mm] | seeds | external (seeds) | agrees | theta [deg] | k ext. | E | "
             "E per seed | plateau sigma_E (mean) | E inclined | E Terzaghi |", "|---" * 13 + "|"]
    for r in out["seed_scatter"]:
        cs = runs[(r["s"], r["h"])]
        th = ", ".join(f(c["theta_deg"], ".0f") for c in cs)
        lines.append(f"| {r['s'] * 1e3:g} | {r['h'] * 1e3:g} | {r['s_minus_b'] * 1e3:g} | {r['seeds']} | "
                     f"{r['n_external']}/{r['n_seeds']} | {r['agrees_with_study']}/{r['n_seeds']} | "
                     f"{pm(r['theta_deg_mean'], r['theta_deg_std'], '.1f')} ({th}) | "
                     f"{pm(r['k_external_mean'], r['k_external_std'], '.2f')} | "
                     f"{pm(r['E_mean'], r['E_std'], '.3f')} | {', '.join(format(c['E'], '.3f') for c in cs)} | "
                     f"{f(r['sigma_E_plateau_mean'], '.3f')} | {f(r['E_inclined'], '.3f')} | "
                     f"{f(r['E_terzaghi'], '.3f')} |")
    for name, what in (("fits_seed_std", "seed-mean E, error = the pooled seed std"),
                       ("fits_plateau_std", "every run's E, error = its plateau std")):
        lines += ["", f"arching-fit ({what}; gamma = {out['unit_weight_mean']:.0f} N/m^3):", "",
                  "| options | fitted | chi2 / dof | data | exit |", "|---|---|---|---|---|"]
        for r in out[name]:
            vals = ", ".join(f"{k} = {v:.4g} +- {r['stderr'][k]:.2g}" for k, v in r["values"].items())
            lines.append(f"| `{r['options']}` | {vals} | {r['chi2_reduced']:.3g} | {r['n_data']} | "
                         f"{r['exit_status']} |")
    return "\n".join(lines)


def estimate_missing(cases, missing):
    """Wall time of the cases not finished, from the finished full-size cases (an ESTIMATE).

    Per finished case: cost per particle-step r (median), settle steps per m of height, hold steps per m
    of height (least squares through the origin), lowering steps = 17.25 mm / (v dt) with v = c h^1.5
    (c: median of the measured), disks per m^2 of cell, sample time per (disk x lift) (multilayer
    compaction: every lift cycles the disks below it).
    """
    if not cases or not missing:
        return dict(cases=[], total_wall_time_s=0.0)
    st = lambda c, k: c["steps"][k]  # noqa: E731
    hs = np.array([c["h"] for c in cases])
    rate = float(np.median([cost(c) for c in cases]))
    settle_per_m = float(np.sum(hs * [st(c, "settle") for c in cases]) / np.sum(hs * hs))
    hold_per_m = float(np.sum(hs * [st(c, "hold") for c in cases]) / np.sum(hs * hs))
    coef = float(np.median([c["speed"] / c["h"] ** 1.5 for c in cases]))
    per_area = float(np.median([c["n_particles"] / (c["s"] * c["h"]) for c in cases]))
    sample_rate = float(np.median([c["wall_time_s"]["sample"] / (c["n_particles"] * round(c["h"] / 0.1))
                                   for c in cases]))
    rows = []
    for m in missing:
        s, h = m["s"], m["h"]
        n = per_area * s * h
        steps = settle_per_m * h + hold_per_m * h + 0.01725 / (coef * h ** 1.5 * T.DT)
        wall = rate * n * steps + sample_rate * n * round(h / 0.1)
        rows.append(dict(s=s, h=h, n_particles=int(n), steps=int(steps), wall_time_s=float(wall)))
    return dict(seconds_per_particle_step=rate, settle_steps_per_m=settle_per_m, hold_steps_per_m=hold_per_m,
                speed_coefficient=coef, particles_per_m2=per_area, sample_s_per_disk_lift=sample_rate,
                cases=rows, total_wall_time_s=float(sum(r["wall_time_s"] for r in rows)))


def study_table(out, full):
    f = lambda x, fmt: "-" if x is None else format(x, fmt)  # noqa: E731
    lines = [f"the study's grid, finished cases {len(out['cases'])} of {len(out['cases']) + len(out['missing'])}; "
             f"DEM external surface == (h > s - b): {out['agrees_with_study']}; sum of case wall times "
             f"{out['case_wall_time_s'] / 3600:.2f} h", "",
             "| s [mm] | h [mm] | s - b [mm] | disks | E | sigma_E | E before | external | theta [deg] | k ext. | "
             "OB reach over cap [mm] | h > s - b | agrees | gamma [kN/m^3] | E inclined | E Terzaghi | "
             "steps (settle/lower/hold) | wall: sample / settle / lower+hold / total [s] | s per particle-step |",
             "|---" * 19 + "|"]
    reach = out["outward_reach"]
    key = lambda c: f"{c['s']}_{c['h']}"  # noqa: E731
    for c in out["cases"]:
        sm = full[(c["s"], c["h"])]
        w, stp = sm["wall_time_s"], sm["steps"]
        lines.append(f"| {c['s'] * 1e3:g} | {c['h'] * 1e3:g} | {c['s_minus_b'] * 1e3:g} | {c['n_particles']} | "
                     f"{c['E']:.4f} | {c['sigma_E']:.4f} | {c['E_initial']:.3f} | {c['external_failure_surface']} | "
                     f"{f(c['theta_deg'], '.1f')} | {f(c['k_external'], '.2f')} | "
                     f"{f(None if reach[key(c)] is None else 1e3 * reach[key(c)], '.0f')} | {c['h_gt_s_minus_b']} | "
                     f"{c['agrees_with_study']} | {c['unit_weight'] / 1e3:.1f} | {f(c['E_inclined'], '.4f')} | "
                     f"{f(c['E_terzaghi'], '.4f')} | {stp['settle']}/{stp['lower']}/{stp['hold']} | "
                     f"{w['sample']:.0f} / {w['settle']:.0f} / {w['lower']:.0f} / {w['total']:.0f}"
                     f"{' (rec.)' if 'wall_time_reconstructed' in sm else ''} | {cost(sm):.3g} |")
    e = out["estimate_missing"]
    if e["cases"]:
        lines += ["", f"ESTIMATE for the {len(e['cases'])} cases not finished (from the finished ones: "
                      f"{e['seconds_per_particle_step']:.3g} s per particle-step, {e['settle_steps_per_m']:.0f} settle "
                      f"and {e['hold_steps_per_m']:.0f} hold steps per m of height, "
                      f"{e['sample_s_per_disk_lift']:.3g} s of compaction per disk and lift): "
                      f"{e['total_wall_time_s'] / 3600:.1f} h on one core", "",
                  "| s [mm] | h [mm] | disks (est.) | steps (est.) | wall [h] (est.) |", "|---|---|---|---|---|"]
        for r in e["cases"]:
            lines.append(f"| {r['s'] * 1e3:g} | {r['h'] * 1e3:g} | {r['n_particles']} | {r['steps']} | "
                         f"{r['wall_time_s'] / 3600:.2f} |")
    for key, rows in out["stages"].items():
        if not rows:
            continue
        s_, h_ = (float(x) for x in key.split("_"))
        names = list(rows[0]["criteria"])
        lines += ["", f"s = {s_ * 1e3:g} mm, h = {h_ * 1e3:g} mm (h > s - b): failure-surface analysis at every held "
                      "stage (w = settlement / delta, mirror-averaged, top row of cells; external surface by "
                      "reference and f_external, theta in deg)", "",
                  "| delta [mm] | E | w top, pile column | w top, centre | OB reach over cap [mm] | "
                  + " | ".join(names) + " |", "|---" * (5 + len(names)) + "|"]
        for r in rows:
            cells = [("yes" if v[0] else "no") + ("" if v[1] is None else f" ({v[1]:.0f})")
                     for v in r["criteria"].values()]
            ro = r.get("outward_reach")
            lines.append(f"| {r['delta'] * 1e3:.2f} | {r['E']:.3f} | {r['w_top_pile']:.2f} | {r['w_top_centre']:.2f} | "
                         f"{'-' if ro is None else format(1e3 * ro, '.0f')} | " + " | ".join(cells) + " |")
    pooled = []
    for sp in out.get("speed_pairs", []):
        d = np.asarray(sp["E_half"]) - np.asarray(sp["E_default"])
        sig = float(np.hypot(sp["sigma_E"][0], sp["sigma_E"][1]))  # scatter of a difference of two plateaus
        lines += ["", f"speed pair s = {sp['case'][0] * 1e3:.0f} mm, h = {sp['case'][1] * 1e3:.0f} mm: default "
                      f"{sp['speed'][0] * 1e3:.3g} mm/s (I = {sp['inertial_number'][0]:.2g}), "
                      f"half {sp['speed'][1] * 1e3:.3g} mm/s (I = {sp['inertial_number'][1]:.2g}); wall "
                      f"{sp['wall_time_s'][0]['total']:.0f} s and {sp['wall_time_s'][1]['total']:.0f} s; "
                      f"plateau scatter "
                      f"sigma_E {sp['sigma_E'][0]:.4f} / {sp['sigma_E'][1]:.4f}, so sigma_diff = {sig:.4f}", "",
                  "| delta [mm] | E default | E half speed | half - default | (half - default) / sigma_diff |",
                  "|---|---|---|---|---|"]
        for x, a, b, dd in zip(sp["delta"], sp["E_default"], sp["E_half"], d):
            lines.append(f"| {x * 1e3:.2f} | {a:.4f} | {b:.4f} | {dd:+.4f} | {dd / sig:+.2f} |")
        dd = d[1:]
        pooled.append(dd)
        lines += ["", f"over the {len(dd)} held stages after delta = 0: {mean_sd_se(dd)}; "
                      f"E at delta = 0 {'identical' if d[0] == 0 else f'differs by {d[0]:+.2e}'}"]
    if len(pooled) > 1:
        dd = np.concatenate(pooled)
        lines += ["", f"pooled over the {len(pooled)} pairs ({len(dd)} held stages): {mean_sd_se(dd)}"]
    return "\n".join(lines)


def mean_sd_se(d):
    """'mean difference .., std .., standard error ..' of the differences d (sample std, ddof = 1)."""
    sd = d.std(ddof=1)
    return f"mean difference {d.mean():+.4f}, std {sd:.4f}, standard error {sd / np.sqrt(len(d)):.4f}"


def portable(obj):
    """The record without paths of this machine: absolute paths relative to the working directory."""
    if isinstance(obj, dict):
        return {k: portable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [portable(v) for v in obj]
    if isinstance(obj, str) and obj == sys.executable:
        return "python"
    if isinstance(obj, str) and os.path.isabs(obj):
        return os.path.relpath(obj)
    return obj
