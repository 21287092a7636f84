"""Numerical biaxial test (study section 2.2.5): servo-confined sample, platen at constant velocity.

The sample (width x height [m]) sits between four plane walls (0 floor, 1 right, 2 top platen, 3 left),
frictionless by default (``wall_mu=0``), without gravity. Two phases, each one compiled program for the
whole batch of confining stresses on an accelerator, one program per stress on a CPU
(:func:`pembjax.dem.members.run_members`):

1. isotropic consolidation: the side walls and the top platen are servo walls holding sigma_3;
2. shear: the top platen moves down at constant speed, the side walls keep sigma_3 (servo, the length
   being the current gap between the platens).

Stresses come from the wall forces (unit thickness): sigma_1 = F_top / width, sigma_3 = mean side force /
height; compression positive. Volumetric (area) strain eps_v = 1 - A / A_0 (compression positive).
The platen speed follows from a target inertial number I = (v / H) d_mean / sqrt(sigma_3 / rho) at the
smallest sigma_3. The friction angle (``friction_angle_deg``) is the study's: eq. 4 with c = 0, the
envelope through the origin of the peak circles; the Mohr-Coulomb fit with a free cohesion is kept
under ``mohr_coulomb_friction_angle_deg`` / ``cohesion_pa``.

Local damping (one departure from PFC's convention, named ``damping_frame``): PFC's local damping
opposes every particle's *absolute* velocity; in a sample compressed by a moving platen that velocity
is the imposed deformation itself, so the damping pushes the particles towards the platen, the floor
carries less than the platen pushes and sigma_1 = F_top / width over-states the strength in proportion
to the speed (at 200 mm: 37.8 deg at I = 1e-3, 25.1 deg at 1.25e-4, benchmarks/biaxial.md). By default
(``damping_frame="affine"``) the damping acts on the velocity relative to the affine field of the four
walls, i.e. on the particles' non-affine motion, which is what local damping is for (removing the
kinetic energy of unbalanced motion); the imposed deformation is not damped. Measured at 200 mm
(benchmarks/biaxial.md, three packings): floor / top force 0.99-1.00 over the loading to the peak from
I = 2.5e-4 down, and a c = 0 angle that converges as I -> 0 (23.3 +- 0.2 deg extrapolated). Default
I = 1.25e-4: the c = 0 angle is then within 0.5 deg of that limit (seed 0: 23.5 deg; three packings:
23.8 +- 0.3 deg). ``damping_frame="absolute"`` is PFC's
convention. ``sigma1_floor`` and ``floor_over_top_to_peak`` tell how quasi-static a run was.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from pembjax.dem import observables
from pembjax.dem.members import batch_mode, run_members
from pembjax.scenes.biaxial_analysis import (
    friction_angle_through_origin,
    mohr_coulomb_fit,
    unload_branch_moduli,
)
from pembjax.scenes.biaxial_result import BiaxialResult
from pembjax.scenes.biaxial_walls import build_phase, observe_walls, stack_members, wall_stresses
from pembjax.study import CONFINING_PA, DAMPING, DENSITY, DT, KN, KS, MU, POROSITY

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

logger = logging.getLogger("pembjax.scenes.biaxial")


#: the defaults of :func:`biaxial_test`'s ``unload_reload`` loop: from 0.5 % axial strain, unload by 0.1 %
#: at the platen's speed, 10 records each way (at 200 mm the loop's nu_ur then moves with ks by about
#: a packing std per 10 %; a smaller, slower loop near the peak sees the plastic flow instead:
#: benchmarks/calibration.md, "What sees ks")
UNLOAD_RELOAD = dict(at=0.005, strain=1e-3, speed=1.0, records=10)


def biaxial_sample(
    size: float = 0.2, porosity: float = POROSITY, *, seed: int = 0, **kw: Any
) -> tuple[np.ndarray, np.ndarray, dict]:
    """A square sample [m] at ``porosity`` by radius expansion (g = 0, mu = 0); returns (pos, radii, info)."""
    from pembjax.samples import radius_expansion

    return radius_expansion(size, size, n_target=porosity, seed=seed, **kw)


def biaxial_test(
    pos: ArrayLike,
    radii: ArrayLike,
    width: float,
    height: float,
    confining: ArrayLike = CONFINING_PA,
    *,
    kn: float = KN,
    ks: float = KS,
    mu: float = MU,
    wall_mu: float = 0.0,
    density: float = DENSITY,
    damping: float = DAMPING,
    dt: float = DT,
    axial_strain: float = 0.1,
    inertial_number: float = 1.25e-4,
    n_records: int = 100,
    consolidation_steps: int = 20000,
    consolidation_tol: float = 0.01,
    chunk: int = 2000,
    servo_vmax: float = 0.5,
    ramp_records: int = 5,
    damping_frame: str = "affine",
    members: str = "auto",
    progress: bool = False,
    unload_reload: dict | None = None,
    contact_dtype: str | None = None,
) -> BiaxialResult:
    """Run the biaxial test on a sample (pos (N,2), radii (N,) [m], occupying [0,width] x [0,height]).

    confining: sigma_3 values [Pa], run as one batch. axial_strain: final eps_a. Consolidation runs in
    chunks until sigma_1 and sigma_3 are within ``consolidation_tol`` of the target (at most
    ``consolidation_steps``). The platen speed ramps up linearly over the first ``ramp_records``
    records (0: start at full speed). Returns a :class:`~pembjax.scenes.biaxial_result.BiaxialResult`.

    damping_frame: ``"affine"`` (default): the local damping acts on each particle's velocity relative
    to the affine field of the four walls (the homogeneous deformation they impose), so that it damps
    the particles' non-affine motion and puts no drag on the imposed deformation; ``"absolute"``: PFC's
    convention, damping on the absolute velocity, which drags the sample against the moving platen in
    proportion to the platen speed (benchmarks/biaxial.md: the floor then carries 56-89 % of the platen
    force at 200 mm and the friction angle rises with the rate).

    members: how the confining stresses advance (:func:`pembjax.dem.members.run_members`): ``"auto"``
    (default: one single-scene program per stress on a CPU, one batched program on an accelerator),
    ``"sequential"`` or ``"batched"``. The two agree to roundoff per step and in distribution over a run.

    unload_reload: None (default) or ``dict(at=eps, strain=d, speed=f, records=n)`` (defaults
    :data:`UNLOAD_RELOAD`): at axial strain ``at`` the platen reverses for an axial strain ``d`` at ``f`` x
    its speed, then reloads as far, recording ``n`` records each way, and the test goes on to
    ``axial_strain``. The unloading branch gives the
    elastic moduli E_ur and nu_ur (:func:`unload_branch_moduli`; ``unload_reload`` of the result), in
    which ks shows (benchmarks/calibration.md); the loop's records stay in the curves
    (:func:`~pembjax.scenes.biaxial_result.monotonic` takes them out).

    contact_dtype: None (default: float64 throughout) or ``"float32"``: the mixed-precision mode
    (:class:`pembjax.dem.types.Config`; its error: benchmarks/mixed_precision.md).
    """
    confining = np.atleast_1d(np.asarray(confining, float))
    if np.any(confining <= 0):
        raise ValueError(f"confining stresses must be > 0 Pa; got {confining.tolist()}")
    if not 0 < axial_strain < 0.5:
        raise ValueError(f"axial_strain must be in (0, 0.5); got {axial_strain}")
    if not 0 < inertial_number <= 1e-2:
        raise ValueError(f"inertial_number must be in (0, 1e-2]; got {inertial_number}")
    batch_mode(members)  # refuses an unknown value before any work
    loop = None
    if unload_reload is not None:
        extra = set(unload_reload) - {"at", "strain", "speed", "records"}
        if extra:
            raise ValueError(f"unload_reload takes at, strain, speed, records; got {sorted(extra)}")
        loop = {k: float(unload_reload.get(k, d)) for k, d in UNLOAD_RELOAD.items()}
        loop["records"] = int(loop["records"])
        if not (
            0 < loop["at"] < axial_strain
            and 0 < loop["strain"] < loop["at"]
            and 0 < loop["speed"] <= 1
            and loop["records"] >= 2
            and all(np.isfinite(list(loop.values())))
        ):
            raise ValueError(
                f"unload_reload needs 0 < at < axial_strain, 0 < strain < at, 0 < speed <= 1 and "
                f"records >= 2; got {unload_reload}"
            )
    nP = len(confining)
    margin = 0.25 * max(width, height)
    box = (-margin, width + margin, -margin, height + margin)
    kw = dict(
        kn=kn,
        ks=ks,
        mu=mu,
        wall_mu=wall_mu,
        density=density,
        damping=damping,
        dt=dt,
        box=box,
        servo_vmax=servo_vmax,
        damping_frame=damping_frame,
        contact_dtype=contact_dtype,
    )
    cfg_c, st, pr_c = build_phase(pos, radii, width, height, "consolidate", **kw)
    pr_c = pr_c.replace(wall_mu=jnp.full_like(pr_c.wall_mu, wall_mu))
    t0 = time.perf_counter()
    sts = stack_members(st, nP)
    prs = stack_members(pr_c, nP)
    prs = prs.replace(servo_stress=jnp.asarray(np.outer(confining, [0.0, 1.0, 1.0, 1.0])))
    done = 0
    conv = False
    while done < consolidation_steps:
        res = run_members(cfg_c, sts, prs, chunk, members=members, label="biaxial:consolidate")
        cfg_c, sts = res.config, res.state
        done += chunk
        rec = {k: np.asarray(v) for k, v in jax.vmap(observe_walls)(sts).items()}
        s1, s3, _, _ = wall_stresses(rec)
        err = max(np.max(np.abs(s1 / confining - 1)), np.max(np.abs(s3 / confining - 1)))
        if progress:
            logger.info("[biaxial] consolidation step %d: max |sigma/sigma3 - 1| = %.3g", done, err)
        if err < consolidation_tol and done >= 2 * chunk:
            conv = True
            break
    t_cons = time.perf_counter() - t0
    if not conv:
        raise RuntimeError(
            f"consolidation did not reach sigma_3 within {consolidation_tol:.0%} in "
            f"{consolidation_steps} steps (last error {err:.3g}); raise consolidation_steps"
        )
    # --- shear phase: same state, top platen now prescribed
    d_mean = float(np.mean(2 * np.asarray(radii)))
    h0 = float(np.mean(rec["top"] - rec["floor"]))
    v = inertial_number * h0 * np.sqrt(confining.min() / density) / d_mean
    ramp = int(min(max(ramp_records, 0), n_records - 1))
    # records during the ramp advance at half the speed on average
    every = max(1, int(round(axial_strain * h0 / (v * dt) / (n_records - 0.5 * ramp))))
    n_steps = every * n_records
    chunk_s = every * max(1, chunk // every)
    cfg_s, _, pr_s = build_phase(
        pos,
        radii,
        width,
        height,
        "shear",
        nbr_capacity=cfg_c.nbr_capacity,
        cell_capacity=cfg_c.cell_capacity,
        pair_capacity=cfg_c.pair_capacity,
        wall_capacity=cfg_c.wall_capacity,
        **kw,
    )
    pr_s = pr_s.replace(wall_mu=jnp.full_like(pr_s.wall_mu, wall_mu))
    prs_s = stack_members(pr_s, nP).replace(
        servo_stress=jnp.asarray(np.outer(confining, [0.0, 1.0, 0.0, 1.0])),
        wall_velocity=jnp.asarray(np.tile(np.array([[0, 0], [0, 0], [0, -v], [0, 0]], float), (nP, 1, 1))),
    )
    sts = sts.replace(wall_vel=jnp.zeros_like(sts.wall_vel))
    st_cons = sts
    rec0 = {k: np.asarray(v_) for k, v_ in jax.vmap(observe_walls)(sts).items()}
    t1 = time.perf_counter()
    # the platen accelerates linearly over the first ``ramp_records`` records: starting at full speed
    # sends a stress wave through the sample (an artificial jump of q at ~0.1 % strain, measured)
    parts = []
    for k in range(ramp):
        frac = (k + 0.5) / ramp
        pr_k = prs_s.replace(wall_velocity=prs_s.wall_velocity * frac)
        r_k = run_members(
            cfg_s,
            sts,
            pr_k,
            every,
            chunk=every,
            observe=observe_walls,
            observe_every=every,
            members=members,
            label="biaxial:ramp",
        )
        cfg_s, sts = r_k.config, r_k.state
        parts.append(r_k.records)
    left = n_steps - ramp * every
    loop_idx = None
    if loop is not None:
        # loading to the loop's start (whole records; the ramp advanced at half speed), then the loop
        to_at = int(round((loop["at"] * h0 / (v * dt) + 0.5 * ramp * every) / every)) * every - ramp * every
        to_at = min(max(to_at, every), left - every)
        res = run_members(
            cfg_s,
            sts,
            prs_s,
            to_at,
            chunk=chunk_s,
            observe=observe_walls,
            observe_every=every,
            members=members,
            progress=progress,
            label="biaxial:shear",
        )
        cfg_s, sts = res.config, res.state
        parts.append(res.records)
        i_start = 1 + sum(len(p_["top"]) for p_ in parts) - 1
        n_loop = max(1, int(round(loop["strain"] * h0 / (loop["speed"] * v * dt) / loop["records"])))
        for sgn, lab in ((-1.0, "biaxial:unload"), (1.0, "biaxial:reload")):
            pr_l = prs_s.replace(wall_velocity=prs_s.wall_velocity * (sgn * loop["speed"]))
            r_l = run_members(
                cfg_s,
                sts,
                pr_l,
                n_loop * loop["records"],
                chunk=n_loop * loop["records"],
                observe=observe_walls,
                observe_every=n_loop,
                members=members,
                label=lab,
            )
            cfg_s, sts = r_l.config, r_l.state
            parts.append(r_l.records)
        loop_idx = (i_start, i_start + loop["records"], i_start + 2 * loop["records"])
        left -= to_at
        n_steps += 2 * n_loop * loop["records"]
    res = run_members(
        cfg_s,
        sts,
        prs_s,
        left,
        chunk=chunk_s,
        observe=observe_walls,
        observe_every=every,
        members=members,
        progress=progress,
        label="biaxial:shear",
    )
    parts.append(res.records)
    t_shear = time.perf_counter() - t1
    rec = {k: np.concatenate([rec0[k][None]] + [p_[k] for p_ in parts], axis=0).T for k in rec0}  # (P, R+1)
    s1, s3, w, h = wall_stresses(rec)
    w0, h0v = w[:, :1], h[:, :1]
    eps_a = 1 - h / h0v
    eps_v = 1 - (w * h) / (w0 * h0v)
    q = s1 - s3
    ur = None
    if loop_idx is not None:
        i0, it, i1 = loop_idx
        mods = np.array(
            [
                unload_branch_moduli(eps_a[k, i0 : it + 1], q[k, i0 : it + 1], 1 - w[k, i0 : it + 1] / w0[k, 0])
                for k in range(nP)
            ]
        )
        ur = dict(
            modulus=mods[:, 0],
            poisson=mods[:, 1],
            at=loop["at"],
            strain=loop["strain"],
            speed=loop["speed"],
            start=i0,
            turn=it,
            end=i1,
        )
    ip = np.argmax(q, axis=1)
    rows = np.arange(nP)
    peak_q = q[rows, ip]
    s1p, s3p = s1[rows, ip], s3[rows, ip]
    phi_peak = np.degrees(np.arcsin((s1p - s3p) / (s1p + s3p)))
    tail = max(1, q.shape[1] // 10)
    residual = q[:, -tail:].mean(axis=1)
    s3_res = s3[:, -tail:].mean(axis=1)
    phi_res = np.degrees(np.arcsin(residual / (residual + 2 * s3_res)))
    e50 = np.empty(nP)
    for k in range(nP):
        half = 0.5 * peak_q[k]
        j = int(np.argmax(q[k] >= half))
        e = np.interp(half, q[k, : j + 1], eps_a[k, : j + 1]) if j > 0 else eps_a[k, 1]
        e50[k] = half / max(e, 1e-12)
    phi, phi_se, c, c_se = mohr_coulomb_fit(s1p, s3p)
    phi0, phi0_se = friction_angle_through_origin(s1p, s3p)
    r0 = np.asarray(radii)
    inset = 3 * float(r0.max())
    # porosity at the start of shearing (after consolidation), same window logic
    st0 = _member(st_cons, 0)
    x0c, x1c = float(rec0["left"][0]), float(rec0["right"][0])
    y0c, y1c = float(rec0["floor"][0]), float(rec0["top"][0])
    por0 = observables.porosity(np.asarray(st0.pos), r0, (x0c + inset, x1c - inset, y0c + inset, y1c - inset))
    inertial = (v / h0) * d_mean / np.sqrt(confining / density)
    s1f = rec["f_floor"] / w
    to_peak = np.array(
        [s1f[k, 1 : ip[k] + 1].mean() / s1[k, 1 : ip[k] + 1].mean() if ip[k] > 0 else np.nan for k in range(nP)]
    )
    return BiaxialResult(
        confining=confining,
        axial_strain=eps_a,
        volumetric_strain=eps_v,
        sigma1=s1,
        sigma3=s3,
        q=q,
        peak_q=peak_q,
        peak_friction_angle_deg=phi_peak,
        residual_q=residual,
        initial_modulus=e50,
        friction_angle_deg=phi0,
        friction_angle_se_deg=phi0_se,
        mohr_coulomb_friction_angle_deg=phi,
        mohr_coulomb_friction_angle_se_deg=phi_se,
        cohesion_pa=c,
        cohesion_se_pa=c_se,
        porosity=por0,
        platen_speed=float(v),
        inertial_number=inertial,
        n_particles=int(len(radii)),
        steps={"consolidation": done, "shear": n_steps},
        wall_time_s={"consolidation": t_cons, "shear": t_shear},
        residual_friction_angle_deg=phi_res,
        sigma1_floor=s1f,
        floor_over_top_to_peak=to_peak,
        damping_frame=damping_frame,
        unload_reload=ur,
    )


def _member(tree, b):
    return jax.tree_util.tree_map(lambda x: x[b], tree)
