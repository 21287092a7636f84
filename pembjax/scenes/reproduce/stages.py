"""The stages' computations of ``pembjax reproduce`` (each returns its JSON-ready result dict):

1. :func:`stage_biaxial`  -- biaxial tests at sigma_3 = 20/30/40 kPa (one batch): peak friction angle per
   pressure by eq. 4 and the Mohr-Coulomb fit over the three peaks (:mod:`pembjax.scenes.biaxial`);
2. :func:`stage_case`     -- one trapdoor case (resumable from its checkpoint folder; multilayer lifts
   shared among the cases), settling, lowering with equilibrium holds, E(delta), figures
   (:mod:`pembjax.scenes.trapdoor`);
3. :func:`stage_models`   -- the arching models of :mod:`pembjax.arching` at each case's geometry with
   the DEM friction angle and unit weight (also at the study's phi = 24 deg);
4. :func:`stage_fit`      -- the differentiable fit of the inclined model's one free parameter to the
   cases' DEM efficacies (:func:`pembjax.arching.fit.fit`).

The order, dependencies and storing of the stages are :mod:`pembjax.scenes.reproduce.pipeline`'s.
Units: SI (m, Pa, N/m^3), degrees for angles.
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

import numpy as np

from pembjax import checkpoints
from pembjax.scenes.reproduce.config import DATA_LABEL, PHI_MAX_DEG, STORE_VERSION, STUDY_PHI_DEG, clean, log, x64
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


def stage_biaxial(
    cfg: dict, out: str, progress: bool = True, force: bool = False, inner_progress: bool | None = None
) -> dict:
    """Biaxial tests of ``cfg`` (sample cached in ``<out>/stages/biaxial_sample.npz``; ``force`` remakes
    it); writes biaxial_curves.csv/.png and biaxial_mohr.png into ``out``; returns the stage's result.
    ``inner_progress``: the DEM runs' own progress (default: ``progress``)."""
    from pembjax.scenes.biaxial import biaxial_sample, biaxial_test
    from pembjax.scenes.biaxial_output import OUTPUT_FILES, write_outputs

    cache = os.path.join(out, "stages", BIAXIAL_SAMPLE)
    key = dict(
        kind="pembjax.reproduce.biaxial_sample",
        version=STORE_VERSION,
        size=cfg["size"],
        porosity=cfg["porosity"],
        seed=cfg["seed"],
        sample_kwargs=cfg.get("sample_kwargs", {}),
        x64=x64(),
    )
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
        log(
            f"biaxial: {len(r)} disks, sigma_3 = {', '.join(f'{c / 1e3:g}' for c in cfg['confining'])} kPa, "
            f"eps_a to {cfg['strain']:.0%}"
        )
    res = biaxial_test(
        pos,
        r,
        cfg["size"],
        cfg["size"],
        cfg["confining"],
        axial_strain=cfg["strain"],
        inertial_number=cfg["inertial_number"],
        n_records=cfg["records"],
        chunk=cfg.get("chunk", 2000),
        damping_frame=cfg["damping_frame"],
        progress=progress if inner_progress is None else inner_progress,
    )
    write_outputs(res, out)  # biaxial_curves.csv, biaxial_curves.png, biaxial_mohr.png
    return dict(
        n_particles=res.n_particles,
        size=cfg["size"],
        sample_porosity=por,
        porosity=res.porosity,
        confining_pa=res.confining,
        peak_q_pa=res.peak_q,
        friction_angle_eq4_deg=res.peak_friction_angle_deg,
        friction_angle_eq4_mean_deg=float(np.mean(res.peak_friction_angle_deg)),
        friction_angle_deg=res.friction_angle_deg,
        friction_angle_se_deg=res.friction_angle_se_deg,
        mohr_coulomb_friction_angle_deg=res.mohr_coulomb_friction_angle_deg,
        mohr_coulomb_friction_angle_se_deg=res.mohr_coulomb_friction_angle_se_deg,
        cohesion_pa=res.cohesion_pa,
        cohesion_se_pa=res.cohesion_se_pa,
        floor_over_top_to_peak=res.floor_over_top_to_peak,
        damping_frame=res.damping_frame,
        residual_q_pa=res.residual_q,
        e50_pa=res.initial_modulus,
        platen_speed_m_s=res.platen_speed,
        inertial_number=res.inertial_number,
        steps=res.steps,
        files=dict(OUTPUT_FILES),
    )


# ------------------------------------------------------------------ stage 2: trapdoor


def held_sigma(held_efficacy: ArrayLike) -> float | None:
    """Scatter (sample std) of the held E over the second half of the stages (None if < 2 values)."""
    held = np.asarray(held_efficacy[1:], float)
    tail = held[len(held) // 2 :]
    return float(np.std(tail, ddof=1)) if tail.size > 1 else None


def checkpoint_folder(out: str, name: str, case) -> str:
    """``<out>/stages/<name>.<hash>.checkpoint``: the trapdoor's own checkpoint folder of this case (its
    sample lifts, the settling, every lowering stage), named by a hash of the case's key so that other
    settings never meet a folder of their own (:meth:`TrapdoorCase.key`)."""
    from pembjax.store import key_digest

    digest = key_digest(case.key())[:10]
    return os.path.join(out, "stages", f"{name}.{digest}.checkpoint")


def lift_store(out: str) -> str:
    """``<out>/stages/lifts``: multilayer lifts shared by the cases of one width (and their seeds)."""
    return os.path.join(out, "stages", "lifts")


#: the files of a trapdoor case's stage in ``<out>/<name>/``
CASE_FILES = dict(
    efficacy_png="trapdoor_efficacy.png",
    displacement_png="trapdoor_displacement.png",
    stress_png="trapdoor_stress.png",
    npz="trapdoor_result.npz",
)
#: the biaxial stage's sample cache (in ``<out>/stages/``; its files in ``<out>``: biaxial_output.OUTPUT_FILES)
BIAXIAL_SAMPLE = "biaxial_sample.npz"


def stage_case(cfg: dict, out: str, name: str, progress: bool = True, inner_progress: bool | None = None) -> dict:
    """The trapdoor case ``cfg`` (:class:`~pembjax.scenes.trapdoor.case.TrapdoorCase` fields) as stage
    ``name``: the sample (multilayer lifts from :func:`lift_store`, shared with the other cases of the same
    width and seed), settling, lowering with equilibrium holds, E(delta), figures and ``trapdoor_result.npz``
    in ``<out>/<name>/``; resumable at any point from :func:`checkpoint_folder` (bit for bit, the trapdoor's
    own checkpoints). ``inner_progress``: the DEM runs' own progress (default: ``progress``). Returns the
    case's summary (:meth:`TrapdoorResult.summary`, its held plateau's scatter ``sigma_E`` and its files)."""
    from pembjax.scenes import trapdoor as T
    from pembjax.scenes.trapdoor.case import TrapdoorCase

    case = TrapdoorCase.from_options(**cfg)
    s, b, h = case.s, case.b, case.h
    folder = os.path.join(out, name)
    os.makedirs(folder, exist_ok=True)
    ck = checkpoint_folder(out, name, case)
    if progress:
        how = "resuming from " + ck if os.path.isdir(ck) and os.listdir(ck) else "starting"
        log(
            f"{name}: {how}; s = {s * 1e3:.0f}, b = {b * 1e3:.0f}, h = {h * 1e3:.0f} mm "
            f"(h {'>' if h > s - b else '<='} s - b = {(s - b) * 1e3:.0f} mm), {case.sample_method} sample, "
            f"lowering by {case.delta_max * 1e3:g} mm in {case.stages} held stages (target I = "
            f"{case.inertial_number_target:g})"
        )
    res = T.trapdoor_test(
        case,
        progress=progress if inner_progress is None else inner_progress,
        checkpoint_dir=ck,
        lift_store=lift_store(out) if case.sample_method == "multilayer" else None,
    )
    sm = res.summary()
    sm["sigma_E"] = held_sigma(res.held_efficacy)
    sm["sample_method"] = case.sample_method
    sm["seed"] = case.seed
    sm["name"] = name
    sm["resumed"] = list(res.checkpoint.get("resumed", []))
    files = {k: f"{name}/{v}" for k, v in CASE_FILES.items()}
    T.result_to_npz(res, os.path.join(out, files["npz"]))
    T.plot_efficacy(res, os.path.join(out, files["efficacy_png"]))
    T.plot_displacement(res, os.path.join(out, files["displacement_png"]))
    plot_stress(
        res.field_initial,
        res.field_final,
        s,
        b,
        os.path.join(out, files["stress_png"]),
        title=f"s = {s * 1e3:.0f} mm, b = {b * 1e3:.0f} mm, h = {h * 1e3:.0f} mm",
    )
    sm["files"] = files
    sm["point_b"] = res.surfaces["point_b"]
    if progress:
        log(
            f"{name}: {sm['n_particles']} disks, E {sm['efficacy_initial']:.4f} -> {sm['efficacy']:.4f}, "
            f"external failure surface {'yes' if sm['external_failure_surface'] else 'no'}"
        )
    return sm


# ------------------------------------------------------------------ stage 3: models

MODEL_PHI = {
    "origin": "friction_angle_deg",
    "mc": "mohr_coulomb_friction_angle_deg",
    "eq4": "friction_angle_eq4_mean_deg",
}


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
            out[m] = float(
                evaluate(m, s, b, h, math.radians(phi_deg), gamma, closed_form=closed_form, n_profile=2).efficacy
            )
        except (ValueError, RuntimeError) as e:
            out[m] = f"undefined: {e}"
    return out


def stage_models(cfg: dict, cases: list[dict], biax: dict) -> dict:
    """The arching models at each case's geometry and unit weight, at the DEM and the study's phi."""
    phi = model_phi_deg(biax, cfg["model_phi"])
    cf = bool(cfg.get("closed_form", False))
    rows = []
    for trap in cases:
        s, b, h = trap["s"], trap["b"], trap["h"]
        gamma = float(trap["unit_weight"])
        rows.append(
            dict(
                name=trap.get("name"),
                s=s,
                b=b,
                h=h,
                unit_weight=gamma,
                dem_efficacy=trap["efficacy"],
                dem_sigma_E=trap["sigma_E"],
                at_dem_phi=models_at(s, b, h, phi, gamma, cf),
                at_study_phi=models_at(s, b, h, STUDY_PHI_DEG, gamma, cf),
            )
        )
    return dict(phi_deg=phi, phi_source=cfg["model_phi"], closed_form=cf, study_phi_deg=STUDY_PHI_DEG, cases=rows)


# ------------------------------------------------------------------ stage 4: fit


def one_fit(data: dict, name: str, init: float, fixed: dict, closed_form: bool = False) -> dict:
    """Fit the inclined model's parameter ``name`` (phi [rad] or ka_factor) to ``data`` (arrays s, b, h, E
    and optionally sigma_E, one entry per case) with ``fixed``; the model's E and the residual per case."""
    from pembjax.arching.fit import fit
    from pembjax.arching import evaluate

    r = fit(data, "inclined", params=(name,), init={name: init}, fixed=fixed, closed_form=closed_form)
    v, se = r.values[name], r.stderr[name]
    p = dict(fixed)
    p[name] = v
    E_fit = [
        float(
            evaluate(
                "inclined", s, b, h, p["phi"], p["gamma"], ka_factor=p.get("ka_factor", 1.0), closed_form=closed_form
            ).efficacy
        )
        for s, b, h in zip(data["s"], data["b"], data["h"])
    ]
    conv = (lambda x: math.degrees(x)) if name == "phi" else (lambda x: x)
    out = dict(
        parameter=name if name != "phi" else "phi_deg",
        value=conv(v),
        stderr=conv(se),
        init=conv(init),
        fixed={k: (math.degrees(x) if k == "phi" else x) for k, x in fixed.items()},
        efficacy_model=E_fit,
        residual=[e - float(d) for e, d in zip(E_fit, data["E"])],
        chi2=r.chi2,
        chi2_reduced=r.chi2_reduced,
        success=r.success,
        n_steps=r.n_steps,
        n_data=r.n_data,
        absolute_sigma=r.absolute_sigma,
        compile_s=r.compile_s,
        wall_s=r.wall_s,
    )
    out.update(misfit(r.chi2, r.n_data - 1, out["stderr"], r.absolute_sigma))
    return out


def chi2_sf(chi2: float, dof: int) -> float:
    """P(X >= chi2) for X ~ chi-squared with ``dof`` >= 1 degrees of freedom (scipy's survival function)."""
    from scipy.stats import chi2 as chi2_dist

    return float(chi2_dist.sf(float(chi2), int(dof)))


def misfit(chi2: float, dof: int, stderr: float | None, absolute_sigma: bool) -> dict:
    """How well one parameter carries the data: with absolute sigmas and dof = N - 1 > 0, the probability
    of a chi2 at least this large if the model were right (``p_value``), and the standard error scaled
    by sqrt(chi2 / dof) where that exceeds 1 (``stderr_with_misfit``: the Birge ratio, so that a model
    that misses its data does not report the data's tight sigma as its uncertainty); else nothing."""
    if not absolute_sigma or dof < 1 or chi2 is None or not math.isfinite(chi2):
        return {}
    p = chi2_sf(chi2, dof)
    scale = math.sqrt(max(1.0, chi2 / dof))
    return dict(
        p_value=p, stderr_with_misfit=None if stderr is None else stderr * scale, model_carries_data=bool(p >= 0.05)
    )


# the expected ways a fit fails on its data: an input outside the model's range (ValueError), a solve that
# does not converge (RuntimeError, incl. equinox's), a singular normal matrix; MemoryError, KeyboardInterrupt
# and bugs (TypeError, KeyError, ...) propagate instead of being stored as a finished stage
FIT_FAILURES = (ValueError, RuntimeError, FloatingPointError, np.linalg.LinAlgError)


def stage_fit(cfg: dict, cases: list[dict], biax: dict) -> dict:
    """The differentiable fits of phi and of ka_factor to the cases' held efficacies (one point per case;
    sigma: each case's held-plateau scatter, absolute, when every case has one). gamma is fixed at the
    cases' mean DEM unit weight (the inclined model's E does not depend on it without a surcharge)."""
    E = [float(t["efficacy"]) for t in cases]
    sig = [t["sigma_E"] for t in cases]
    have_sigma = all(x for x in sig)
    data = dict(
        s=np.array([t["s"] for t in cases]),
        b=np.array([t["b"] for t in cases]),
        h=np.array([t["h"] for t in cases]),
        E=np.array(E),
        sigma_E=np.array(sig, float) if have_sigma else None,
        comments=[DATA_LABEL],
    )
    gamma = float(np.mean([t["unit_weight"] for t in cases]))
    phi_dem = model_phi_deg(biax, cfg["model_phi"])
    phi_ok = 0.0 < phi_dem < PHI_MAX_DEG - 0.5
    cf = bool(cfg.get("closed_form", False))
    out = dict(
        data_label=DATA_LABEL,
        data=dict(s=data["s"], b=data["b"], h=data["h"], E=E, sigma_E=sig, case=[t.get("name") for t in cases]),
        model="inclined",
        method="optimistix-lm (forward-mode Jacobian through " + ("the closed form)" if cf else "diffrax)"),
        unit_weight=gamma,
        phi_dem_deg=phi_dem,
        fits={},
    )
    init_phi = math.radians(phi_dem if phi_ok else STUDY_PHI_DEG)
    try:
        out["fits"]["phi"] = one_fit(data, "phi", init_phi, dict(gamma=gamma), cf)
    except FIT_FAILURES as e:  # a fit that fails on this data is a result to report; anything else is a bug
        out["fits"]["phi"] = dict(error=str(e))
    if phi_ok:
        try:
            out["fits"]["ka_factor"] = one_fit(data, "ka_factor", 1.0, dict(gamma=gamma, phi=math.radians(phi_dem)), cf)
        except FIT_FAILURES as e:
            out["fits"]["ka_factor"] = dict(error=str(e))
    else:
        out["fits"]["ka_factor"] = dict(
            error=f"DEM friction angle {phi_dem:.2f} deg is outside the inclined model's range (0, {PHI_MAX_DEG:g}) deg"
        )
    if not have_sigma:
        out["note"] = (
            "a case without a scatter of its held efficacy (fewer than 2 stages in the second half): "
            "the fit's sigma is the residual variance"
            if len(cases) > 1
            else "no scatter of the held efficacy (fewer than 2 stages in the second half): SE undefined"
        )
    return out
