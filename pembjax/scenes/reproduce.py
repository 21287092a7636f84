"""``pembjax reproduce``: the study's pipeline end to end at a reduced scale (the README's main job).

Stages (each one's result is written to ``<out>/stages/<name>.json`` the moment it exists; a rerun
with the same settings skips it, ``--force`` redoes everything, samples included). Stage files and
sample caches are :mod:`pembjax.store` files: keyed by every setting that changes their numbers, with a
checksum; a changed setting redoes the stage (or remakes the sample), a damaged file is redone with a
warning:

1. ``biaxial``  -- biaxial tests at sigma_3 = 20/30/40 kPa (one batch): peak friction angle per
   pressure by eq. 4 and the Mohr-Coulomb fit over the three peaks (:mod:`pembjax.scenes.biaxial`);
2. ``trapdoor`` -- one trapdoor case with an external failure surface (h > s - b): sample (cached in
   ``stages/trapdoor_sample.npz`` as soon as it is made), settling, unit weight, lowering with
   equilibrium holds, E(delta), displacement contours with the fitted surfaces, sigma_zz contours, k
   (:mod:`pembjax.scenes.trapdoor`);
3. ``models``   -- the arching models of :mod:`pembjax.arching` (inclined as published, its
   projection-consistent variant, Terzaghi printed and classical) at the case's geometry with the DEM
   friction angle and unit weight, beside the DEM efficacy (also at the study's phi = 24 deg);
4. ``fit``      -- the differentiable fit (:func:`pembjax.arching.fit.fit`, Levenberg-Marquardt with
   forward-mode Jacobians through diffrax) of the inclined model's one free parameter to pembjax's
   own DEM efficacy (*in-silico DEM data*, not experimental): phi with gamma fixed at the DEM unit
   weight, and, separately, ka_factor with phi fixed at the DEM friction angle. One DEM point and one
   parameter: the fit is exact (residual ~ 0); its standard error comes from the scatter of the held
   efficacy over the second half of the lowering stages, taken as the data's sigma.

Then ``report.md`` and ``report.json`` (and ``arching_vs_dem.png``) are (re)written from the stage
files. Scales: the default (100 mm biaxial sample; s = 160, b = 50, h = 200 mm trapdoor, multilayer
sample), ``--full`` (the study's sizes: 200 mm biaxial, case 1A s = 320, b = 100, h = 400 mm to
delta = 17.25 mm), ``--quick`` (tiny sizes: a smoke run of the whole pipeline in about a minute; its
numbers are not the study's scale). Units: SI in the JSON (m, Pa, N/m^3), degrees for angles.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time

import numpy as np

from pembjax import atomic, checkpoints, store
from pembjax.cli_common import add_json_option, add_out_option, save_outputs

logger = logging.getLogger("pembjax.reproduce")

DEFAULT_OUT = "pembjax-out/reproduce"
STAGES = ("biaxial", "trapdoor", "models", "fit")
DATA_LABEL = "in-silico DEM data (pembjax trapdoor run), not experimental"

SCALES = {
    # the test-suite's size (hidden option --scale tiny): the whole pipeline in well under a minute of CPU
    "tiny": dict(
        biaxial=dict(size=0.04, porosity=0.18, confining=[20e3, 30e3, 40e3], strain=0.02, records=10,
                     inertial_number=1e-3, chunk=300, sample_kwargs=dict(stages=6, steps_per_stage=400)),
        trapdoor=dict(s=0.06, b=0.03, h=0.045, delta=0.0015, stages=3, inertial_number=1e-3, records=12,
                      sample="radius_expansion", sample_kwargs=dict(stages=6, steps_per_stage=400)),
        fit=dict(closed_form=True), models=dict(closed_form=True)),
    "quick": dict(
        biaxial=dict(size=0.05, porosity=0.18, confining=[20e3, 30e3, 40e3], strain=0.03, records=20,
                     inertial_number=1e-3, sample_kwargs=dict(stages=10, steps_per_stage=500)),
        trapdoor=dict(s=0.08, b=0.04, h=0.06, delta=0.002, stages=4, inertial_number=1e-3, records=20,
                      sample="radius_expansion", sample_kwargs=dict(stages=10, steps_per_stage=500))),
    "default": dict(
        biaxial=dict(size=0.1, porosity=0.18, confining=[20e3, 30e3, 40e3], strain=0.06, records=60,
                     inertial_number=2.5e-4),
        trapdoor=dict(s=0.16, b=0.05, h=0.2, delta=0.01, stages=5, inertial_number=1e-4, records=50,
                      sample="multilayer", sample_kwargs={})),
    "full": dict(
        biaxial=dict(size=0.2, porosity=0.18, confining=[20e3, 30e3, 40e3], strain=0.1, records=100,
                     inertial_number=1.25e-4),
        trapdoor=dict(s=0.32, b=0.1, h=0.4, delta=0.01725, stages=5, inertial_number=1e-4, records=50,
                      sample="multilayer", sample_kwargs={})),
}
STUDY_PHI_DEG = 24.0
PHI_MAX_DEG = 30.0  # a1 = cos(alpha) - tan(phi) sin(alpha) = 0 at 30 deg (alpha = pi/4 + phi/2): undefined from there


# ------------------------------------------------------------------ small helpers

def _log(msg):
    logger.info("[reproduce] %s", msg)


def _clean(x):
    """JSON-ready: numpy -> python, non-finite floats -> None."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    return x


def _write_json(path, obj):
    """Atomic strict-JSON write (a killed run leaves either the old file or the new one, never half a file)."""
    atomic.write_json(path, _clean(obj))


def _stage_path(out, name):
    return os.path.join(out, "stages", f"{name}.json")


STORE_VERSION = 1   # of the stage files and sample caches below (their keys carry it)


def _stage_key(name, config):
    return dict(kind=f"pembjax.reproduce.stage.{name}", version=STORE_VERSION, config=_clean(config))


def _load_stage(out, name, config):
    """The stored stage result if it exists, is sound and was made with the same ``config``; else None.

    A stage file is a :mod:`pembjax.store` JSON file (keyed by the stage's settings, with a checksum); a
    changed setting redoes the stage, a damaged file is redone with a StoreWarning.
    """
    return store.load_json(_stage_path(out, name), _stage_key(name, config), what="stage file",
                           on_mismatch="recompute")


def _save_stage(out, name, config, data):
    os.makedirs(os.path.join(out, "stages"), exist_ok=True)
    store.save_json(_stage_path(out, name), _stage_key(name, config), _clean(data))


def _load_sample(path, key, force):
    """A cached sample (a :mod:`pembjax.store` file of exactly ``key``) or None: missing, other settings
    (made again), damaged (made again, with a StoreWarning), or ``force``."""
    if force:
        return None
    return checkpoints.load_sample(path, key, what="sample cache", on_mismatch="recompute")


def _x64():
    import jax.numpy as jnp
    return bool(jnp.zeros(()).dtype == jnp.float64)


class _Timer:
    def __enter__(self):
        self.w0, self.c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.w0, time.process_time() - self.c0


# ------------------------------------------------------------------ stage 1: biaxial

def stage_biaxial(cfg, out, progress=True, force=False):
    from pembjax.scenes.biaxial import biaxial_sample, biaxial_test
    from pembjax.scenes.biaxial_cli import write_outputs

    cache = os.path.join(out, "stages", "biaxial_sample.npz")
    key = dict(kind="pembjax.reproduce.biaxial_sample", version=STORE_VERSION, size=cfg["size"],
               porosity=cfg["porosity"], seed=cfg["seed"], sample_kwargs=cfg.get("sample_kwargs", {}),
               x64=_x64())
    found = _load_sample(cache, key, force)
    if found is not None:
        pos, r, por = found[0], found[1], found[2]["porosity"]
        por = float("nan") if por is None else float(por)
    else:
        if progress:
            _log(f"biaxial: making a {cfg['size'] * 1e3:.0f} mm sample at porosity {cfg['porosity']}")
        pos, r, info = biaxial_sample(cfg["size"], cfg["porosity"], seed=cfg["seed"], **cfg.get("sample_kwargs", {}))
        por = float(info.get("porosity", float("nan")))
        checkpoints.save_sample(cache, key, pos, r, dict(porosity=_clean(por)))
    if progress:
        _log(f"biaxial: {len(r)} disks, sigma_3 = {', '.join(f'{c / 1e3:g}' for c in cfg['confining'])} kPa, "
             f"eps_a to {cfg['strain']:.0%}")
    res = biaxial_test(pos, r, cfg["size"], cfg["size"], cfg["confining"], axial_strain=cfg["strain"],
                       inertial_number=cfg["inertial_number"], n_records=cfg["records"],
                       chunk=cfg.get("chunk", 2000), progress=progress)
    write_outputs(res, out)   # biaxial_curves.csv, biaxial_curves.png, biaxial_mohr.png
    return dict(
        n_particles=res.n_particles, sample_porosity=por, porosity=res.porosity,
        confining_pa=res.confining, peak_q_pa=res.peak_q,
        friction_angle_eq4_deg=res.peak_friction_angle_deg,
        friction_angle_eq4_mean_deg=float(np.mean(res.peak_friction_angle_deg)),
        friction_angle_mc_deg=res.friction_angle_deg, friction_angle_mc_se_deg=res.friction_angle_se_deg,
        friction_angle_origin_deg=res.friction_angle_origin_deg,
        friction_angle_origin_se_deg=res.friction_angle_origin_se_deg,
        cohesion_mc_pa=res.cohesion_pa, cohesion_mc_se_pa=res.cohesion_se_pa,
        residual_q_pa=res.residual_q, e50_pa=res.initial_modulus, platen_speed_m_s=res.platen_speed,
        inertial_number=res.inertial_number, steps=res.steps,
        files=dict(curves_png="biaxial_curves.png", mohr_png="biaxial_mohr.png", curves_csv="biaxial_curves.csv"))


# ------------------------------------------------------------------ stage 2: trapdoor

def plot_stress(field0, field1, s, b, path=None, title=""):
    """sigma_zz contours [kPa] before and after lowering and k = sigma_xx / sigma_zz after."""
    from pembjax.plotting import figure
    # height from the cell's aspect (equal-aspect axes): no empty band between the title and the axes
    ytop = max(float(np.max(field0["y"])) if np.size(field0["y"]) else 0.0, 1e-3) * 1e3 * 1.15 + 5
    fig, axs = figure(1, 3, figsize=(14, 1.6 + 3.7 * ytop / (s * 1e3)))
    vmax = max(float(np.nanmax(field0["szz"])), float(np.nanmax(field1["szz"]))) / 1e3 if np.size(field0["szz"]) else 1
    for ax, fld, name in ((axs[0], field0, "$\\sigma_{zz}$ before lowering"),
                          (axs[1], field1, "$\\sigma_{zz}$ after lowering")):
        _field(fig, ax, fld, np.asarray(fld["szz"]) / 1e3, (0.0, vmax), "viridis", "$\\sigma_{zz}$ [kPa]")
        ax.set_title(name, fontsize=10)
    _field(fig, axs[2], field1, np.asarray(field1["k"]), (0.0, 2.0), "magma",
           "k = $\\sigma_{xx}$ / $\\sigma_{zz}$")
    axs[2].set_title("k after lowering", fontsize=10)
    for ax in axs:
        ax.plot([0, 0.5 * b * 1e3], [0, 0], "k-", lw=4)
        ax.plot([(s - 0.5 * b) * 1e3, s * 1e3], [0, 0], "k-", lw=4)
        ax.set_xlim(0, s * 1e3)
        ax.set_ylim(bottom=-5)
        ax.set_aspect("equal")
        ax.set_xlabel("x (across the unit cell) [mm]")
    axs[0].set_ylabel("y (above the pile tops) [mm]")
    # equal-aspect axes are shorter than their layout cell: put the title just above the drawn axes
    fig.canvas.draw()
    top = max(ax.get_position().y1 for ax in axs)
    fig.suptitle(title + " (measurement circles, eq. 6; compression positive)", fontsize=11,
                 y=min(top + 0.5 / fig.get_figheight(), 0.99), va="bottom")
    if path:
        fig.savefig(path, dpi=130, bbox_inches="tight")
    return fig


def _field(fig, ax, fld, z, lim, cmap, label):
    """Circle values as cells around the circle centres, with contour lines where the grid allows."""
    if not np.size(z):
        return
    x, y = np.asarray(fld["x"]) * 1e3, np.asarray(fld["y"]) * 1e3
    zm = np.ma.masked_invalid(z)
    from pembjax.plotting import colorbar
    pm = ax.pcolormesh(x, y, zm, shading="nearest", cmap=cmap, vmin=lim[0], vmax=lim[1])
    colorbar(fig, pm, ax, label=label)
    if zm.shape[0] > 1 and zm.shape[1] > 1:
        cs = ax.contour(x, y, zm, levels=np.linspace(lim[0], lim[1], 9), colors="k", linewidths=0.5)
        ax.clabel(cs, fmt="%.2g", fontsize=7)


def held_sigma(held_efficacy):
    """Scatter (sample std) of the held E over the second half of the stages (None if < 2 values)."""
    held = np.asarray(held_efficacy[1:], float)
    tail = held[len(held) // 2:]
    return float(np.std(tail, ddof=1)) if tail.size > 1 else None


def stage_trapdoor(cfg, out, progress=True, force=False):
    from pembjax.scenes import trapdoor as T

    s, b, h = cfg["s"], cfg["b"], cfg["h"]
    cache = os.path.join(out, "stages", "trapdoor_sample.npz")
    key = dict(kind="pembjax.reproduce.trapdoor_sample", version=STORE_VERSION, s=s, h=h, seed=cfg["seed"],
               method=cfg["sample"], sample_kwargs=cfg["sample_kwargs"], x64=_x64())
    sample = None
    found = _load_sample(cache, key, force)
    if found is not None:
        sample = (found[0], found[1])
        sample_s = float(found[2]["wall_time_s"])
        if progress:
            _log(f"trapdoor: sample read from {cache} ({len(sample[1])} disks)")
    if sample is None:
        if progress:
            _log(f"trapdoor: {cfg['sample']} sample of {s * 1e3:.0f} x {h * 1e3:.0f} mm")
        t0 = time.perf_counter()
        kw = dict(cfg["sample_kwargs"])
        if cfg["sample"] == "multilayer":
            kw["progress"] = progress
        pos, radii, _ = T.trapdoor_sample(s, h, method=cfg["sample"], seed=cfg["seed"], **kw)
        sample_s = time.perf_counter() - t0
        checkpoints.save_sample(cache, key, pos, radii, dict(wall_time_s=sample_s))
        sample = (pos, radii)
        if progress:
            _log(f"trapdoor: sample made, {len(radii)} disks ({sample_s:.0f} s); saved to {cache}")
    if progress:
        _log(f"trapdoor: settling, then lowering by {cfg['delta'] * 1e3:g} mm in {cfg['stages']} held stages "
             f"(target inertial number {cfg['inertial_number']:g})")
    res = T.trapdoor_test(s, h, b, delta_max=cfg["delta"], inertial_number_target=cfg["inertial_number"],
                          sample=sample, seed=cfg["seed"], n_records=cfg["records"], stages=cfg["stages"],
                          progress=progress)
    sm = res.summary()
    sm["sigma_E"] = held_sigma(res.held_efficacy)
    sm["wall_time_s"] = dict(sm["wall_time_s"], sample=sample_s)
    sm["sample_method"] = cfg["sample"]
    files = dict(efficacy_png="trapdoor_efficacy.png", displacement_png="trapdoor_displacement.png",
                 stress_png="trapdoor_stress.png", npz="trapdoor_result.npz")
    T.result_to_npz(res, os.path.join(out, files["npz"]))
    T.plot_efficacy(res, os.path.join(out, files["efficacy_png"]))
    T.plot_displacement(res, os.path.join(out, files["displacement_png"]))
    plot_stress(res.field_initial, res.field_final, s, b, os.path.join(out, files["stress_png"]),
                title=f"s = {s * 1e3:.0f} mm, b = {b * 1e3:.0f} mm, h = {h * 1e3:.0f} mm")
    sm["files"] = files
    sm["point_b"] = res.surfaces["point_b"]
    return sm


# ------------------------------------------------------------------ stage 3: models

MODEL_PHI = {"origin": "friction_angle_origin_deg", "mc": "friction_angle_mc_deg", "eq4": "friction_angle_eq4_mean_deg"}


def model_phi_deg(biax, which):
    return float(biax[MODEL_PHI[which]])


def _models_at(s, b, h, phi_deg, gamma, closed_form=False):
    from pembjax.arching import MODELS, evaluate
    out = {}
    for m in MODELS:
        try:
            out[m] = float(evaluate(m, s, b, h, math.radians(phi_deg), gamma, closed_form=closed_form,
                                    n_profile=2).efficacy)
        except (ValueError, RuntimeError) as e:
            out[m] = f"undefined: {e}"
    return out


def stage_models(cfg, trap, biax):
    s, b, h = trap["s"], trap["b"], trap["h"]
    gamma = float(trap["unit_weight"])
    phi = model_phi_deg(biax, cfg["model_phi"])
    cf = bool(cfg.get("closed_form", False))
    return dict(
        s=s, b=b, h=h, unit_weight=gamma, phi_deg=phi, phi_source=cfg["model_phi"],
        dem_efficacy=trap["efficacy"], dem_sigma_E=trap["sigma_E"],
        at_dem_phi=_models_at(s, b, h, phi, gamma, cf), closed_form=cf,
        at_study_phi=_models_at(s, b, h, STUDY_PHI_DEG, gamma, cf), study_phi_deg=STUDY_PHI_DEG)


# ------------------------------------------------------------------ stage 4: fit

def _one_fit(data, name, init, fixed, closed_form=False):
    from pembjax.arching.fit import fit
    from pembjax.arching import evaluate
    r = fit(data, "inclined", params=(name,), init={name: init}, fixed=fixed, closed_form=closed_form)
    v, se = r.values[name], r.stderr[name]
    p = dict(fixed)
    p[name] = v
    E_fit = float(evaluate("inclined", data["s"][0], data["b"][0], data["h"][0], p["phi"], p["gamma"],
                           ka_factor=p.get("ka_factor", 1.0)).efficacy)
    conv = (lambda x: math.degrees(x)) if name == "phi" else (lambda x: x)
    return dict(parameter=name if name != "phi" else "phi_deg", value=conv(v), stderr=conv(se),
                init=conv(init), fixed={k: (math.degrees(x) if k == "phi" else x) for k, x in fixed.items()},
                efficacy_model=E_fit, residual=E_fit - float(data["E"][0]), chi2=r.chi2,
                success=r.success, n_steps=r.n_steps, n_data=r.n_data, absolute_sigma=r.absolute_sigma,
                compile_s=r.compile_s, wall_s=r.wall_s)


# the expected ways a fit fails on its data: an input outside the model's range (ValueError), a solve that
# does not converge (RuntimeError, incl. equinox's), a singular normal matrix; MemoryError, KeyboardInterrupt
# and bugs (TypeError, KeyError, ...) propagate instead of being stored as a finished stage
FIT_FAILURES = (ValueError, RuntimeError, FloatingPointError, np.linalg.LinAlgError)


def stage_fit(cfg, trap, biax):
    s, b, h, E = trap["s"], trap["b"], trap["h"], float(trap["efficacy"])
    sig = trap["sigma_E"]
    data = dict(s=np.array([s]), b=np.array([b]), h=np.array([h]), E=np.array([E]),
                sigma_E=None if not sig else np.array([sig]),
                comments=[DATA_LABEL])
    gamma = float(trap["unit_weight"])
    phi_dem = model_phi_deg(biax, cfg["model_phi"])
    phi_ok = 0.0 < phi_dem < PHI_MAX_DEG - 0.5
    cf = bool(cfg.get("closed_form", False))
    out = dict(data_label=DATA_LABEL, data=dict(s=s, b=b, h=h, E=E, sigma_E=sig), model="inclined",
               method="optimistix-lm (forward-mode Jacobian through " + ("the closed form)" if cf else "diffrax)"),
               unit_weight=gamma,
               phi_dem_deg=phi_dem, fits={})
    init_phi = math.radians(phi_dem if phi_ok else STUDY_PHI_DEG)
    try:
        out["fits"]["phi"] = _one_fit(data, "phi", init_phi, dict(gamma=gamma), cf)
    except FIT_FAILURES as e:  # a fit that fails on this data is a result to report; anything else is a bug
        out["fits"]["phi"] = dict(error=str(e))
    if phi_ok:
        try:
            out["fits"]["ka_factor"] = _one_fit(data, "ka_factor", 1.0,
                                                dict(gamma=gamma, phi=math.radians(phi_dem)), cf)
        except FIT_FAILURES as e:
            out["fits"]["ka_factor"] = dict(error=str(e))
    else:
        out["fits"]["ka_factor"] = dict(error=f"DEM friction angle {phi_dem:.2f} deg is outside the inclined "
                                              f"model's range (0, {PHI_MAX_DEG:g}) deg")
    if sig is None:
        out["note"] = "no scatter of the held efficacy (fewer than 2 stages in the second half): SE undefined"
    return out


# ------------------------------------------------------------------ report

def plot_arching(models, fit, path=None):
    """E(h) of the arching models at the DEM phi and gamma (and the fitted phi) beside the DEM point."""
    from pembjax.arching import evaluate
    from pembjax.plotting import figure
    s, b, h, gamma = models["s"], models["b"], models["h"], models["unit_weight"]
    hs = np.linspace(0.02, max(3 * h, 2.5 * (s - b)), 60)
    fig, ax = figure(figsize=(6.8, 4.6))
    curves = [("inclined", models["phi_deg"], "-", f"inclined, DEM $\\varphi$ = {models['phi_deg']:.1f}$^\\circ$"),
              ("terzaghi", models["phi_deg"], "--",
               f"Terzaghi (printed), DEM $\\varphi$ = {models['phi_deg']:.1f}$^\\circ$"),
              ("terzaghi-classical", models["phi_deg"], ":", "Terzaghi (classical), DEM $\\varphi$"),
              ("inclined", STUDY_PHI_DEG, "-", f"inclined, study $\\varphi$ = {STUDY_PHI_DEG:g}$^\\circ$")]
    fp = (fit or {}).get("fits", {}).get("phi", {})
    if "value" in fp:
        curves.append(("inclined", fp["value"], "-.", f"inclined, fitted $\\varphi$ = {fp['value']:.2f}$^\\circ$"))
    for i, (m, phi, ls, lab) in enumerate(curves):
        try:
            E = np.asarray(evaluate(m, s, b, hs, math.radians(phi), gamma, n_profile=2,
                                    closed_form=bool(models.get("closed_form"))).efficacy)
        except (ValueError, RuntimeError):
            continue
        ax.plot(hs * 1e3, E, ls, color=f"C{i}", label=lab)
    sig = models.get("dem_sigma_E") or 0.0
    ax.errorbar([h * 1e3], [models["dem_efficacy"]], yerr=[sig], fmt="ko", capsize=3,
                label="pembjax DEM (in-silico), door held" + (" $\\pm$ plateau std" if sig else ""))
    ax.axhline(b / s, color="grey", lw=0.8, ls="--", label="b / s")
    ax.axvline((s - b) * 1e3, color="grey", lw=0.6, ls=":")
    ax.set_xlabel("embankment height h [mm] (dotted: h = s - b)")
    ax.set_ylabel("efficacy E")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"s = {s * 1e3:.0f} mm, b = {b * 1e3:.0f} mm, $\\gamma$ = {gamma / 1e3:.1f} kN/m$^3$", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    if path:
        fig.savefig(path, dpi=130, bbox_inches="tight")
    return fig


def _f(x, fmt=".4g"):
    if x is None:
        return "n/a"
    if isinstance(x, str):
        return x
    return format(x, fmt)


def _command_line(argv):
    """``pembjax`` + the full argument list (global options before the subcommand included), shell-quoted.

    Older callers passed only the arguments after ``reproduce``; those get the subcommand put back."""
    import shlex
    argv = [str(a) for a in argv]
    if "reproduce" not in argv:
        argv = ["reproduce"] + argv
    return "pembjax " + shlex.join(argv)


def build_report(out, scale, results, timing, argv):
    biax, trap, mod, fit = (results.get(k) for k in STAGES)
    rep = dict(scale=scale, command=_command_line(argv), data_label=DATA_LABEL,
               timing=timing, biaxial=biax, trapdoor=None, models=mod, fit=fit, files={})
    if trap:
        rep["trapdoor"] = {k: v for k, v in trap.items() if k not in ("curve",)}
        rep["trapdoor"]["curve"] = trap.get("curve")
        phi = mod["phi_deg"] if mod else None
        from pembjax.arching import default_ka
        rep["trapdoor"]["ka_rankine_dem_phi"] = float(default_ka(math.radians(phi))) if phi is not None else None
    if mod:
        plot_arching(mod, fit, os.path.join(out, "arching_vs_dem.png"))
    for st in (biax, trap):
        if st:
            rep["files"].update(st.get("files", {}))
    if mod:
        rep["files"]["arching_png"] = "arching_vs_dem.png"
    rep["files"].update(report_md="report.md", report_json="report.json")
    _write_json(os.path.join(out, "report.json"), rep)
    atomic.write_text(os.path.join(out, "report.md"), _markdown(rep))
    return rep


def _markdown(rep):
    L = [f"# pembjax reproduce ({rep['scale']} scale)", "",
         f"Command: `{rep['command'].strip()}`. Liu, Xu & Zhou (2022) pipeline on pembjax's DEM; all efficacies "
         f"below are **{DATA_LABEL}**. SI units, angles in degrees.", ""]
    b = rep["biaxial"]
    if b:
        L += ["## 1. Biaxial test", "",
              f"{b['n_particles']} disks, porosity {_f(b['porosity'], '.3f')} after consolidation.", "",
              "| sigma_3 [kPa] | peak q [kPa] | phi by eq. 4 [deg] |", "| --- | --- | --- |"]
        for c, q, p in zip(b["confining_pa"], b["peak_q_pa"], b["friction_angle_eq4_deg"]):
            L.append(f"| {c / 1e3:g} | {q / 1e3:.2f} | {p:.2f} |")
        L += ["", f"Mohr-Coulomb fit over the three peaks: phi = {_f(b['friction_angle_mc_deg'], '.2f')} +- "
              f"{_f(b['friction_angle_mc_se_deg'], '.2f')} deg, c = {_f(b['cohesion_mc_pa'] / 1e3, '.2f')} kPa; "
              f"mean of eq. 4: {b['friction_angle_eq4_mean_deg']:.2f} deg; c = 0 envelope (eq. 4 as the study "
              f"uses it): {_f(b.get('friction_angle_origin_deg'), '.2f')} +- "
              f"{_f(b.get('friction_angle_origin_se_deg'), '.2f')} deg (study: 24.4 deg by eq. 4). Inertial "
              f"number of the shearing {_f(b['inertial_number'][0] if b.get('inertial_number') else None, '.2g')} "
              f"(see benchmarks/biaxial.md: the local damping's drag on the platen grows with it).",
              "", "![biaxial](biaxial_curves.png) ![mohr](biaxial_mohr.png)", ""]
    t = rep["trapdoor"]
    if t:
        held = t["held"]
        L += ["## 2. Trapdoor case", "",
              f"s = {t['s'] * 1e3:.0f} mm, b = {t['b'] * 1e3:.0f} mm, h = {t['h'] * 1e3:.0f} mm "
              f"(h > s - b = {(t['s'] - t['b']) * 1e3:.0f} mm), {t['n_particles']} disks "
              f"({t.get('sample_method')} sample), delta = {t['delta_max'] * 1e3:.2f} mm.", "",
              "| quantity | value |", "| --- | --- |",
              f"| unit weight (sigma_zz-depth slope) | {t['unit_weight'] / 1e3:.2f} kN/m^3 (W / s h: "
              f"{t['unit_weight_mean'] / 1e3:.2f}; study 64.33) |",
              f"| trapdoor speed, inertial number I | {t['speed'] * 1e3:.2f} mm/s, I = {t['inertial_number']:.2g} |",
              f"| E at delta = 0 (b / s = {t['area_ratio']:.3f}) | {t['efficacy_initial']:.4f} |",
              f"| E at delta_max (door held) | {t['efficacy']:.4f} (scatter of the held plateau "
              f"{_f(t['sigma_E'], '.2g')}) |",
              f"| pile / soil stress | {t['pile_stress_initial'] / 1e3:.1f} -> {t['pile_stress_final'] / 1e3:.1f} kPa / "
              f"{t['soil_stress_initial'] / 1e3:.1f} -> {t['soil_stress_final'] / 1e3:.1f} kPa |",
              f"| external failure surface | {'yes' if t['external_failure_surface'] else 'no'} |",
              f"| theta (straight fit O-B, from the horizontal; 90 = vertical) | {_f(t['theta_deg'], '.1f')} deg |",
              f"| k along the external surface | {_f(t['k_external'], '.3f')} (Rankine ka at DEM phi: "
              f"{_f(t.get('ka_rankine_dem_phi'), '.3f')}; study 0.48 vs 0.42) |", "",
              "Held E(delta): " + ", ".join(f"{d * 1e3:.2f} mm: {e:.4f}" for d, e in
                                            zip(held["delta"], held["efficacy"])), "",
              "![E](trapdoor_efficacy.png) ![displacement](trapdoor_displacement.png)", "",
              "![stress](trapdoor_stress.png)", ""]
    m = rep["models"]
    if m:
        L += ["## 3. Arching models at this geometry", "",
              f"gamma = {m['unit_weight'] / 1e3:.2f} kN/m^3 (DEM), DEM efficacy {m['dem_efficacy']:.4f}.", "",
              f"| model | E at DEM phi = {m['phi_deg']:.2f} deg ({m['phi_source']}) | E at phi = {m['study_phi_deg']:g} deg |",
              "| --- | --- | --- |"]
        for k in m["at_dem_phi"]:
            L.append(f"| {k} | {_f(m['at_dem_phi'][k])} | {_f(m['at_study_phi'][k])} |")
        L += ["", "![arching](arching_vs_dem.png)", ""]
    fi = rep["fit"]
    if fi:
        L += ["## 4. Differentiable fit of the inclined model to the DEM efficacy", "",
              f"Data: one point, {DATA_LABEL}: E = {fi['data']['E']:.4f} +- {_f(fi['data']['sigma_E'], '.2g')} "
              f"at s = {fi['data']['s']}, b = {fi['data']['b']}, h = {fi['data']['h']} m. Method: {fi['method']}.", "",
              "| free parameter | fixed (gamma [N/m^3], phi [deg]) | value | SE | E model | residual | converged |", "| --- | --- | --- | --- | --- | --- | --- |"]
        for k, r in fi["fits"].items():
            if "error" in r:
                L.append(f"| {k} | | {r['error']} | | | | |")
            else:
                fx = ", ".join(f"{a} = {_f(v, '.4g')}" for a, v in r["fixed"].items())
                L.append(f"| {r['parameter']} | {fx} | {r['value']:.4f} | {_f(r['stderr'], '.2g')} | "
                         f"{r['efficacy_model']:.4f} | {r['residual']:.2g} | {r['success']} |")
        L += ["", "One data point and one parameter: the fit is exact by construction; the SE is the data's "
              "sigma (scatter of the held E plateau) propagated through dE/dparameter.", ""]
    tm = rep["timing"]
    L += ["## Timing", "", "| stage | wall [s] | CPU [s] | this run |", "| --- | --- | --- | --- |"]
    for k in STAGES:
        if k in tm["stages"]:
            x = tm["stages"][k]
            L.append(f"| {k} | {x['wall_s']:.1f} | {x['cpu_s']:.1f} | {'skipped (stored)' if x['skipped'] else 'ran'} |")
    L += ["", f"Stages' total: {tm['stages_wall_s']:.1f} s wall, {tm['stages_cpu_s']:.1f} s CPU (as measured when "
          f"each stage ran); this invocation: {tm['this_run_wall_s']:.1f} s wall.", ""]
    return "\n".join(L)


# ------------------------------------------------------------------ driver

def make_config(scale, *, seed=0, delta=None, stages=None, inertial_number=None, model_phi="origin"):
    sc = json.loads(json.dumps(SCALES[scale]))
    sc["biaxial"]["seed"] = seed
    tr = sc["trapdoor"]
    tr["seed"] = seed
    if delta is not None:
        tr["delta"] = float(delta)
    if stages is not None:
        tr["stages"] = int(stages)
    if inertial_number is not None:
        tr["inertial_number"] = float(inertial_number)
    sc["models"] = dict(dict(closed_form=False), **sc.get("models", {}), model_phi=model_phi)
    sc["fit"] = dict(dict(closed_form=False), **sc.get("fit", {}), model_phi=model_phi)
    return sc


def run(out=DEFAULT_OUT, scale="default", *, force=False, progress=True, argv=(), **overrides):
    """Run (or resume) the pipeline; returns the report dict (also written to ``out``)."""
    t_run = time.perf_counter()
    cfgs = make_config(scale, **overrides)
    os.makedirs(os.path.join(out, "stages"), exist_ok=True)
    results, timing = {}, {"stages": {}}
    where = out  # where the stage files and the report are written (a temporary folder if out fails)
    up = {}
    for i, name in enumerate(STAGES):
        cfg = dict(cfgs[name])
        # downstream stages depend on the upstream results: include them in the key
        if name in ("models", "fit"):
            cfg["upstream"] = dict(biaxial=up["biaxial"], trapdoor=up["trapdoor"])
        stored = None if force else _load_stage(out, name, cfg)
        if stored is not None:
            if progress:
                _log(f"stage {i + 1}/{len(STAGES)} {name}: done before, read {_stage_path(out, name)} "
                     f"(--force to redo)")
            results[name] = stored["result"]
            timing["stages"][name] = dict(stored["timing"], skipped=True)
        else:
            if progress:
                _log(f"stage {i + 1}/{len(STAGES)} {name}: running")
            with _Timer() as tm:
                if name == "biaxial":
                    r = stage_biaxial(cfg, out, progress, force)
                elif name == "trapdoor":
                    r = stage_trapdoor(cfg, out, progress, force)
                elif name == "models":
                    r = stage_models(cfg, results["trapdoor"], results["biaxial"])
                else:
                    r = stage_fit(cfg, results["trapdoor"], results["biaxial"])
            r = _clean(r)
            tmd = dict(wall_s=tm.wall, cpu_s=tm.cpu)
            # a stage that ran is never lost: if its file cannot be written in out, it goes to a temporary folder
            # (once moved, the later stages and the report follow into the same temporary folder)
            record = dict(config=cfg, result=r, timing=tmd)
            where, _, _ = save_outputs(where, lambda folder: _save_stage(folder, name, cfg, record), "reproduce")
            results[name] = r
            timing["stages"][name] = dict(tmd, skipped=False)
            if progress:
                _log(f"stage {name}: done in {tm.wall:.1f} s wall, {tm.cpu:.1f} s CPU; saved "
                     f"{_stage_path(out, name)}")
        fp = results[name]
        up[name] = _fingerprint(name, fp)
    timing["stages_wall_s"] = sum(v["wall_s"] for v in timing["stages"].values())
    timing["stages_cpu_s"] = sum(v["cpu_s"] for v in timing["stages"].values())
    timing["this_run_wall_s"] = time.perf_counter() - t_run
    _, rep, _ = save_outputs(where, lambda folder: build_report(folder, scale, results, timing, list(argv)),
                             "reproduce")
    if progress:
        _log(f"report written: {os.path.join(out, 'report.md')}, {os.path.join(out, 'report.json')}")
    return rep


def _fingerprint(name, r):
    if name == "biaxial":
        return dict(mc=r["friction_angle_mc_deg"], eq4=r["friction_angle_eq4_mean_deg"])
    if name == "trapdoor":
        return dict(s=r["s"], b=r["b"], h=r["h"], E=r["efficacy"], sigma_E=r["sigma_E"], gamma=r["unit_weight"])
    return None


# ------------------------------------------------------------------ CLI

def register(sub):
    p = sub.add_parser("reproduce", help="the study's pipeline at a reduced scale: biaxial phi, one trapdoor "
                                         "case, arching models, fit; figures + report.md/json")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--full", action="store_true",
                   help="the study's sizes (200 mm biaxial; case 1A s = 0.32, b = 0.1, h = 0.4 m, "
                        "delta 17.25 mm); estimated 30-40 min of CPU on a quiet 2-core machine")
    g.add_argument("--quick", action="store_true",
                   help="tiny sizes (50 mm biaxial, 80 x 60 mm trapdoor): a ~1 min smoke run of the pipeline")
    p.add_argument("--scale", choices=tuple(SCALES), default=None, help=argparse.SUPPRESS)  # tests: tiny
    add_out_option(p, None, help=f"output folder (default {DEFAULT_OUT}, "
                                               f"{DEFAULT_OUT}-full / -quick with --full / --quick)")
    p.add_argument("--force", action="store_true", help="redo every stage (default: skip stages stored in --out)")
    p.add_argument("--seed", type=int, default=0, help="sample seed, integer >= 0 (default 0)")
    p.add_argument("--delta", type=float, default=None,
                   help="trapdoor displacement [m], in (0, 0.05] (default: 0.01; --full 0.01725; --quick 0.002)")
    p.add_argument("--stages", type=int, default=None,
                   help="lowering stages with equilibrium holds, integer in [1, 50] (default 5; --quick 4)")
    p.add_argument("--inertial-number", type=float, default=None, dest="inertial_number",
                   help="target inertial number of the lowering [-], in (0, 1e-3] (default 1e-4; --quick 1e-3)")
    p.add_argument("--model-phi", choices=("origin", "mc", "eq4"), default="origin", dest="model_phi",
                   help="DEM friction angle for the arching models: the c = 0 envelope of the peak circles "
                        "(origin: eq. 4 as the study uses it), the Mohr-Coulomb fit with cohesion "
                        "(mc) or the mean of eq. 4 over the pressures (eq4)")
    add_json_option(p, "print report.json's content instead of progress lines")
    p.set_defaults(func=main, cpu_policy=lambda a: None)   # scenes of 700-9,500 disks: one core (--cpus auto)


def validate_args(args):
    """Raise ValueError naming the bad option and its allowed range."""
    if args.seed < 0:
        raise ValueError(f"--seed must be an integer >= 0; got {args.seed}")
    if args.delta is not None and not (math.isfinite(args.delta) and 0 < args.delta <= 0.05):
        raise ValueError(f"--delta must be in (0, 0.05] m; got {args.delta!r}")
    if args.stages is not None and not 1 <= args.stages <= 50:
        raise ValueError(f"--stages must be an integer in [1, 50]; got {args.stages}")
    if args.inertial_number is not None and not (math.isfinite(args.inertial_number)
                                                 and 0 < args.inertial_number <= 1e-3):
        raise ValueError(f"--inertial-number must be in (0, 1e-3]; got {args.inertial_number!r}")



def main(args) -> int:
    from pembjax.cli_common import prepare_out
    try:
        validate_args(args)
    except ValueError as e:
        print(f"pembjax reproduce: error: {e}", file=sys.stderr)
        return 2
    scale = "full" if args.full else "quick" if args.quick else (args.scale or "default")
    out = prepare_out(args.out or (DEFAULT_OUT if scale == "default" else f"{DEFAULT_OUT}-{scale}"))
    argv = getattr(args, "argv", None) or ["reproduce"]
    if not args.json:
        _log(f"{scale} scale -> {out} (stages stored in {os.path.join(out, 'stages')}; rerun to resume)")
    rep = run(out, scale, force=args.force, progress=not args.json, argv=argv, seed=args.seed, delta=args.delta,
              stages=args.stages, inertial_number=args.inertial_number, model_phi=args.model_phi)
    if args.json:
        print(atomic.dumps_json(_clean(rep)))
    else:
        _print_summary(rep, out)
    return 0


def _print_summary(rep, out):
    b, t, m, fi = rep["biaxial"], rep["trapdoor"], rep["models"], rep["fit"]
    print(f"biaxial: phi (c = 0) = {_f(b.get('friction_angle_origin_deg'), '.2f')} deg, "
          f"phi (MC) = {_f(b['friction_angle_mc_deg'], '.2f')} +- {_f(b['friction_angle_mc_se_deg'], '.2f')} deg, "
          f"eq. 4 per sigma_3: {', '.join(f'{x:.2f}' for x in b['friction_angle_eq4_deg'])} deg")
    print(f"trapdoor: {t['n_particles']} disks, gamma = {t['unit_weight'] / 1e3:.2f} kN/m^3, I = {t['inertial_number']:.2g}, "
          f"E {t['efficacy_initial']:.4f} -> {t['efficacy']:.4f}, external surface {t['external_failure_surface']}, "
          f"theta {_f(t['theta_deg'], '.1f')} deg, k {_f(t['k_external'], '.3f')}")
    print("models at DEM phi: " + ", ".join(f"{k} {_f(v)}" for k, v in m["at_dem_phi"].items()))
    for k, r in fi["fits"].items():
        if "error" in r:
            print(f"fit {k}: {r['error']}")
        else:
            print(f"fit {r['parameter']} ({DATA_LABEL}): {r['value']:.4f} +- {_f(r['stderr'], '.2g')}, "
                  f"residual {r['residual']:.2g}")
    tm = rep["timing"]
    print(f"time: stages {tm['stages_wall_s']:.0f} s wall / {tm['stages_cpu_s']:.0f} s CPU; this run "
          f"{tm['this_run_wall_s']:.0f} s; report: {os.path.join(out, 'report.md')}")
