"""The four stages' computations of ``pembjax reproduce`` (each returns its JSON-ready result dict):

1. :func:`stage_biaxial`  -- biaxial tests at sigma_3 = 20/30/40 kPa (one batch): peak friction angle per
   pressure by eq. 4 and the Mohr-Coulomb fit over the three peaks (:mod:`pembjax.scenes.biaxial`);
2. :func:`stage_trapdoor` -- one trapdoor case (sample cached in ``stages/trapdoor_sample.npz``),
   settling, lowering with equilibrium holds, E(delta), figures (:mod:`pembjax.scenes.trapdoor`);
3. :func:`stage_models`   -- the arching models of :mod:`pembjax.arching` at the case's geometry with
   the DEM friction angle and unit weight (also at the study's phi = 24 deg);
4. :func:`stage_fit`      -- the differentiable fit of the inclined model's one free parameter to the
   DEM efficacy (:func:`pembjax.arching.fit.fit`).

The order, dependencies and storing of the stages are :mod:`pembjax.scenes.reproduce.pipeline`'s.
Units: SI (m, Pa, N/m^3), degrees for angles.
"""
from __future__ import annotations

import math
import os
import time
from typing import TYPE_CHECKING

import numpy as np

from pembjax import checkpoints
from pembjax.scenes.reproduce.config import (DATA_LABEL, PHI_MAX_DEG, STORE_VERSION, STUDY_PHI_DEG, clean,
                                             log, x64)
from pembjax.scenes.reproduce.figures import plot_stress

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def load_sample(path: str, key: dict, force: bool) -> tuple[np.ndarray, np.ndarray, dict] | None:
    """A cached sample (a :mod:`pembjax.store` file of exactly ``key``) or None: missing, other settings
    (made again), damaged (made again, with a StoreWarning), or ``force``."""
    if force:
        return None
    return checkpoints.load_sample(path, key, what="sample cache", on_mismatch="recompute")


# ------------------------------------------------------------------ stage 1: biaxial

def stage_biaxial(cfg: dict, out: str, progress: bool = True, force: bool = False) -> dict:
    """Biaxial tests of ``cfg`` (sample cached in ``<out>/stages/biaxial_sample.npz``; ``force`` remakes
    it); writes biaxial_curves.csv/.png and biaxial_mohr.png into ``out``; returns the stage's result."""
    from pembjax.scenes.biaxial import biaxial_sample, biaxial_test
    from pembjax.scenes.biaxial_output import write_outputs

    cache = os.path.join(out, "stages", "biaxial_sample.npz")
    key = dict(kind="pembjax.reproduce.biaxial_sample", version=STORE_VERSION, size=cfg["size"],
               porosity=cfg["porosity"], seed=cfg["seed"], sample_kwargs=cfg.get("sample_kwargs", {}),
               x64=x64())
    found = load_sample(cache, key, force)
    if found is not None:
        pos, r, por = found[0], found[1], found[2]["porosity"]
        por = float("nan") if por is None else float(por)
    else:
        if progress:
            log(f"biaxial: making a {cfg['size'] * 1e3:.0f} mm sample at porosity {cfg['porosity']}")
        pos, r, info = biaxial_sample(cfg["size"], cfg["porosity"], seed=cfg["seed"], **cfg.get("sample_kwargs", {}))
        por = float(info.get("porosity", float("nan")))
        checkpoints.save_sample(cache, key, pos, r, dict(porosity=clean(por)))
    if progress:
        log(f"biaxial: {len(r)} disks, sigma_3 = {', '.join(f'{c / 1e3:g}' for c in cfg['confining'])} kPa, "
            f"eps_a to {cfg['strain']:.0%}")
    res = biaxial_test(pos, r, cfg["size"], cfg["size"], cfg["confining"], axial_strain=cfg["strain"],
                       inertial_number=cfg["inertial_number"], n_records=cfg["records"],
                       chunk=cfg.get("chunk", 2000), damping_frame=cfg["damping_frame"], progress=progress)
    write_outputs(res, out)   # biaxial_curves.csv, biaxial_curves.png, biaxial_mohr.png
    return dict(
        n_particles=res.n_particles, size=cfg["size"], sample_porosity=por, porosity=res.porosity,
        confining_pa=res.confining, peak_q_pa=res.peak_q,
        friction_angle_eq4_deg=res.peak_friction_angle_deg,
        friction_angle_eq4_mean_deg=float(np.mean(res.peak_friction_angle_deg)),
        friction_angle_deg=res.friction_angle_deg, friction_angle_se_deg=res.friction_angle_se_deg,
        mohr_coulomb_friction_angle_deg=res.mohr_coulomb_friction_angle_deg,
        mohr_coulomb_friction_angle_se_deg=res.mohr_coulomb_friction_angle_se_deg,
        cohesion_pa=res.cohesion_pa, cohesion_se_pa=res.cohesion_se_pa,
        floor_over_top_to_peak=res.floor_over_top_to_peak, damping_frame=res.damping_frame,
        residual_q_pa=res.residual_q, e50_pa=res.initial_modulus, platen_speed_m_s=res.platen_speed,
        inertial_number=res.inertial_number, steps=res.steps,
        files=dict(curves_png="biaxial_curves.png", mohr_png="biaxial_mohr.png", curves_csv="biaxial_curves.csv"))


# ------------------------------------------------------------------ stage 2: trapdoor

def held_sigma(held_efficacy: ArrayLike) -> float | None:
    """Scatter (sample std) of the held E over the second half of the stages (None if < 2 values)."""
    held = np.asarray(held_efficacy[1:], float)
    tail = held[len(held) // 2:]
    return float(np.std(tail, ddof=1)) if tail.size > 1 else None


def stage_trapdoor(cfg: dict, out: str, progress: bool = True, force: bool = False) -> dict:
    """The trapdoor case of ``cfg`` (sample cached in ``<out>/stages/trapdoor_sample.npz``; ``force``
    remakes it); writes the trapdoor figures and trapdoor_result.npz into ``out``; returns the summary."""
    from pembjax.scenes import trapdoor as T

    s, b, h = cfg["s"], cfg["b"], cfg["h"]
    cache = os.path.join(out, "stages", "trapdoor_sample.npz")
    key = dict(kind="pembjax.reproduce.trapdoor_sample", version=STORE_VERSION, s=s, h=h, seed=cfg["seed"],
               method=cfg["sample"], sample_kwargs=cfg["sample_kwargs"], x64=x64())
    sample = None
    found = load_sample(cache, key, force)
    if found is not None:
        sample = (found[0], found[1])
        sample_s = float(found[2]["wall_time_s"])
        if progress:
            log(f"trapdoor: sample read from {cache} ({len(sample[1])} disks)")
    if sample is None:
        if progress:
            log(f"trapdoor: {cfg['sample']} sample of {s * 1e3:.0f} x {h * 1e3:.0f} mm")
        t0 = time.perf_counter()
        kw = dict(cfg["sample_kwargs"])
        if cfg["sample"] == "multilayer":
            kw["progress"] = progress
        pos, radii, _ = T.trapdoor_sample(s, h, method=cfg["sample"], seed=cfg["seed"], **kw)
        sample_s = time.perf_counter() - t0
        checkpoints.save_sample(cache, key, pos, radii, dict(wall_time_s=sample_s))
        sample = (pos, radii)
        if progress:
            log(f"trapdoor: sample made, {len(radii)} disks ({sample_s:.0f} s); saved to {cache}")
    if progress:
        log(f"trapdoor: settling, then lowering by {cfg['delta'] * 1e3:g} mm in {cfg['stages']} held stages "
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

MODEL_PHI = {"origin": "friction_angle_deg", "mc": "mohr_coulomb_friction_angle_deg", "eq4": "friction_angle_eq4_mean_deg"}


def model_phi_deg(biax: dict, which: str) -> float:
    """The DEM friction angle [deg] of the biaxial stage's result ``biax`` chosen by --model-phi."""
    return float(biax[MODEL_PHI[which]])


def models_at(s: float, b: float, h: float, phi_deg: float, gamma: float, closed_form: bool = False) -> dict:
    """Efficacy of every arching model at (s, b, h) [m], phi [deg], gamma [N/m^3]; an undefined one is
    the error's text."""
    from pembjax.arching import MODELS, evaluate
    out = {}
    for m in MODELS:
        try:
            out[m] = float(evaluate(m, s, b, h, math.radians(phi_deg), gamma, closed_form=closed_form,
                                    n_profile=2).efficacy)
        except (ValueError, RuntimeError) as e:
            out[m] = f"undefined: {e}"
    return out


def stage_models(cfg: dict, trap: dict, biax: dict) -> dict:
    """The arching models at the trapdoor's geometry and unit weight, at the DEM and the study's phi."""
    s, b, h = trap["s"], trap["b"], trap["h"]
    gamma = float(trap["unit_weight"])
    phi = model_phi_deg(biax, cfg["model_phi"])
    cf = bool(cfg.get("closed_form", False))
    return dict(
        s=s, b=b, h=h, unit_weight=gamma, phi_deg=phi, phi_source=cfg["model_phi"],
        dem_efficacy=trap["efficacy"], dem_sigma_E=trap["sigma_E"],
        at_dem_phi=models_at(s, b, h, phi, gamma, cf), closed_form=cf,
        at_study_phi=models_at(s, b, h, STUDY_PHI_DEG, gamma, cf), study_phi_deg=STUDY_PHI_DEG)


# ------------------------------------------------------------------ stage 4: fit

def one_fit(data: dict, name: str, init: float, fixed: dict, closed_form: bool = False) -> dict:
    """Fit the inclined model's parameter ``name`` (phi [rad] or ka_factor) to ``data`` with ``fixed``."""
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


def stage_fit(cfg: dict, trap: dict, biax: dict) -> dict:
    """The differentiable fits of phi and of ka_factor to the trapdoor's held efficacy."""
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
        out["fits"]["phi"] = one_fit(data, "phi", init_phi, dict(gamma=gamma), cf)
    except FIT_FAILURES as e:  # a fit that fails on this data is a result to report; anything else is a bug
        out["fits"]["phi"] = dict(error=str(e))
    if phi_ok:
        try:
            out["fits"]["ka_factor"] = one_fit(data, "ka_factor", 1.0,
                                                dict(gamma=gamma, phi=math.radians(phi_dem)), cf)
        except FIT_FAILURES as e:
            out["fits"]["ka_factor"] = dict(error=str(e))
    else:
        out["fits"]["ka_factor"] = dict(error=f"DEM friction angle {phi_dem:.2f} deg is outside the inclined "
                                              f"model's range (0, {PHI_MAX_DEG:g}) deg")
    if sig is None:
        out["note"] = "no scatter of the held efficacy (fewer than 2 stages in the second half): SE undefined"
    return out

