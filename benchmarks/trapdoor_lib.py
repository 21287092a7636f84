"""Helpers of benchmarks/trapdoor.py: the study's grid (STUDY_S, STUDY_B, STUDY_H), a case folder's summary
and failure surfaces, the arching fits of a grid's efficacy CSV and the cost estimates (of the full grid from
reduced cases, of missing cases from finished ones); the markdown tables are in trapdoor_tables_lib.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

import pembjax

pembjax.enable_x64()

from pembjax.scenes import trapdoor as T  # noqa: E402

STUDY_S = (0.32, 0.45, 0.65)
STUDY_B = 0.1
STUDY_H = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6)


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
        disp = T.displacement_field(p0, pk, sm["s"], top, cell=4 * float(r.max()))  # 2 d_max, as the run
        crit = {}
        for ref, fe in CRITERIA:
            fs = T.failure_surfaces(disp, sm["s"], sm["b"], dk, f_external=fe, reference=ref)
            crit[f"{ref} {fe:g}"] = [bool(fs["external_exists"]), fs["theta_deg"]]
            if ref == "absolute":
                wm = fs["w"]  # settlement / delta, mirror-averaged
            if (ref, fe) == ("pile_column", 0.1):
                reach = fs["outward_reach"]  # the default criterion's curve OB
        rows.append(
            dict(
                delta=dk,
                E=sm["held"]["efficacy"][k + 1],
                w_top_pile=float(wm[-1, 0]),
                w_top_centre=float(np.nanmax(wm[-1])),
                outward_reach=reach,
                criteria=crit,
            )
        )
    return rows


FITS = (
    ("inclined", "phi", ()),
    ("inclined", "ka_factor", ("--phi", "24")),
    ("terzaghi", "K", ("--phi", "24")),
    ("terzaghi", "phi,K", ()),
)


def arching_fits(csv_path, gamma):
    """``pembjax arching-fit`` of an efficacy CSV with each option set of FITS (its JSON per fit)."""
    rows = []
    for model, params, extra in FITS:
        cmd = [
            sys.executable,
            "-m",
            "pembjax.cli",
            "arching-fit",
            csv_path,
            "--gamma",
            f"{gamma:.0f}",
            "--model",
            model,
            "--params",
            params,
            *extra,
            "--json",
        ]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode not in (0, 1, 3):
            sys.stderr.write(p.stderr[-2000:])
            raise SystemExit(p.returncode)
        r = json.loads(p.stdout)
        rows.append(
            dict(
                options=f"--model {model} --params {params}" + (" " + " ".join(extra) if extra else ""),
                exit_status=p.returncode,
                values=r["values"],
                stderr=r["stderr"],
                chi2=r["chi2"],
                chi2_reduced=r["chi2_reduced"],
                n_data=r["n_data"],
                at_bound=r["at_bound"],
                wall_s=r["wall_s"],
                compile_s=r["compile_s"],
            )
        )
    return rows


def estimate(cases, args):
    """Cost per particle-step from the measured cases, applied to the full grid (an ESTIMATE).

    Particle count ~ s h (the measured disks per m^2); lowering steps = 17.25 mm / (v dt) with the
    default speed v = min(c h^1.5, lag limit) (I = 1e-4 gives v ~ h^1.5; c fitted to the measured
    cases); settle + hold steps per case = the measured mean (they depend weakly on size here). The cost
    per particle-step of small cells is inflated by per-chunk overheads, so this errs high.
    """
    rate = [c["wall_time_s"] / (c["n_particles"] * c["steps"]) for c in cases if c["wall_time_s"]]
    per_area = float(np.mean([c["n_particles"] / (c["s"] * c["h"]) for c in cases]))
    other = float(np.mean([c["steps"] - c["lower_steps"] for c in cases]))
    coef = float(np.median([c["speed"] / c["h"] ** 1.5 for c in cases]))
    v_lag = T.speed_for_lag(0.01 * 0.01725)
    rows = []
    for s in STUDY_S:
        for h in STUDY_H:
            n = per_area * s * h
            v = min(coef * h**1.5, v_lag)
            steps = 0.01725 / (v * T.DT) + other
            rows.append(
                dict(
                    s=s,
                    h=h,
                    n_particles=int(n),
                    speed=v,
                    steps=int(steps),
                    wall_time_s=float(np.median(rate) * n * steps),
                )
            )
    return dict(
        seconds_per_particle_step=float(np.median(rate)),
        rate_range=[float(min(rate)), float(max(rate))],
        particles_per_m2=per_area,
        settle_hold_steps=other,
        speed_coefficient=coef,
        cases=rows,
        total_wall_time_s=float(sum(r["wall_time_s"] for r in rows)),
    )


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
    sample_rate = float(
        np.median([c["wall_time_s"]["sample"] / (c["n_particles"] * round(c["h"] / 0.1)) for c in cases])
    )
    rows = []
    for m in missing:
        s, h = m["s"], m["h"]
        n = per_area * s * h
        steps = settle_per_m * h + hold_per_m * h + 0.01725 / (coef * h**1.5 * T.DT)
        wall = rate * n * steps + sample_rate * n * round(h / 0.1)
        rows.append(dict(s=s, h=h, n_particles=int(n), steps=int(steps), wall_time_s=float(wall)))
    return dict(
        seconds_per_particle_step=rate,
        settle_steps_per_m=settle_per_m,
        hold_steps_per_m=hold_per_m,
        speed_coefficient=coef,
        particles_per_m2=per_area,
        sample_s_per_disk_lift=sample_rate,
        cases=rows,
        total_wall_time_s=float(sum(r["wall_time_s"] for r in rows)),
    )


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
