"""The trapdoor test of one case: :func:`trapdoor_test` (sample, settling, unit weight, staged lowering,
analysis), resumable from a checkpoint folder."""

from __future__ import annotations

import dataclasses
import json
import os
import time
from typing import Any

import jax.numpy as jnp
import numpy as np

from pembjax import checkpoints
from pembjax.dem import observables
from pembjax.scenes.trapdoor.analysis import (
    displacement_field,
    failure_surfaces,
    k_along,
    stress_depth,
    stress_field,
    unit_weight_from_slope,
)
from pembjax.scenes.trapdoor.case import TrapdoorCase, open_checkpoint_dir, sample_file_key
from pembjax.scenes.trapdoor.quasistatic import free_fall_lag, inertial_number, speed_for_inertial_number, speed_for_lag
from pembjax.scenes.trapdoor.result import TrapdoorResult
from pembjax.scenes.trapdoor.scene import build_trapdoor, lower_trapdoor, settle, trapdoor_sample, weight

_POSITIONAL = ("s", "h", "b")


def make_case(*args, **options) -> TrapdoorCase:
    """The case of a :func:`trapdoor_test` call: ``(case, **overrides)`` or ``(s, h, b, **options)``
    (positional s, h, b optional); an unknown option is a TypeError naming it."""
    if args and isinstance(args[0], TrapdoorCase):
        if len(args) > 1:
            raise TypeError("trapdoor_test(case, ...): give the other options by keyword")
        unknown = sorted(set(options) - {f.name for f in dataclasses.fields(TrapdoorCase)})
        if unknown:
            TrapdoorCase.from_options(**{k: options[k] for k in unknown})  # raises, naming them
        return dataclasses.replace(args[0], **options) if options else args[0]
    if len(args) > len(_POSITIONAL):
        raise TypeError(
            f"trapdoor_test takes at most {len(_POSITIONAL)} positional arguments (s, h, b); got {len(args)}"
        )
    for name, v in zip(_POSITIONAL, args):
        if name in options:
            raise TypeError(f"trapdoor_test got {name} both by position and by keyword")
        options[name] = v
    return TrapdoorCase.from_options(**options)


def trapdoor_test(
    *args: Any,
    sample: tuple | None = None,
    progress: bool = False,
    checkpoint_dir: str | None = None,
    checkpoint_every: int = 10,
    lift_store: str | None = None,
    **options: Any,
) -> TrapdoorResult:
    """Build, settle and run a trapdoor test of the unit cell ``s x h`` with pile caps ``b`` [m].

    Called as ``trapdoor_test(case)`` with a :class:`~pembjax.scenes.trapdoor.case.TrapdoorCase`
    (keywords then override its fields), or as ``trapdoor_test(s=0.32, h=0.4, b=0.1, **options)`` with
    the case's fields as keywords (unknown ones: TypeError). The options (fields of the case):

    sample_method ("multilayer", lifts of 0.1 m, or "radius_expansion"), seed, sample_kwargs: the sample
    made when ``sample`` is not given. speed [m/s]: trapdoor speed; default: the smaller of the speed
    giving ``inertial_number_target`` (with the measured unit weight) and the speed whose free-fall lag
    is ``lag_fraction`` x delta_max (see the module docstring). stages, hold: the door is lowered in
    ``stages`` equal stages and, with ``hold``, stopped after each and the fill cycled to equilibrium
    (see :func:`lower_trapdoor`; the equilibrium E is the reported one) until
    |sum F_y - W| / W < ``hold_tol`` and the largest speed is below ``hold_v_tol`` [m/s] (the initial
    settling uses the stricter ``eq_tol`` / ``v_tol``, within ``max_settle_steps``).
    settle_frictionless: settle under gravity with mu = 0 (fill and walls) first, then switch the
    friction on and settle again (see the module docstring). kn, ks, mu, density, damping, dt: the
    material and time step (Table 1). grid_cell (displacement grid, default 2 d_max), f_external,
    f_internal, reference: zone thresholds and reference of :func:`failure_surfaces`.

    sample: optional ``(positions, radii)`` occupying [0, s] x [0, ~h] (e.g. from
    :func:`trapdoor_sample`). Returns a :class:`TrapdoorResult`.

    checkpoint_dir: folder that makes the run resumable (see the checkpoint notes of
    :mod:`pembjax.scenes.trapdoor.scene`): the sample, the settling and every lowering stage are saved
    there (every ``checkpoint_every`` runner chunks of 1,000-2,000 steps and at each phase's end);
    calling again with the same folder and parameters after an interruption continues from the last
    save and returns bit-for-bit the result of an uninterrupted run (a finished folder returns it
    without stepping). A folder written with other parameters is refused (ValueError). The analysis
    options (``f_external``, ``f_internal``, ``reference``, ``grid_cell``) are not part of the
    checkpoint (:meth:`TrapdoorCase.key`).

    lift_store: folder of multilayer lifts shared with samples of other heights (the grid's
    ``lifts/``, :class:`pembjax.samples.LiftStore`); it changes no number, only what is computed
    (``info`` of the sample counts the ``shared_lifts``).
    """
    c = make_case(*args, **options)
    s, b, h, delta_max, speed = c.s, c.b, c.h, c.delta_max, c.speed
    t0 = time.perf_counter()
    times = {}
    ckinfo = {}
    key = None
    ck = lambda name: None  # noqa: E731
    if checkpoint_dir:
        key = c.key(sample)
        open_checkpoint_dir(checkpoint_dir, key)
        ck = lambda name: os.path.join(checkpoint_dir, name)  # noqa: E731
        ckinfo = dict(dir=str(checkpoint_dir), resumed=[])
    credited = 0.0  # wall time [s] of the phases (or parts) taken from the checkpoint folder
    sample_path = ck("sample.npz")
    stored_sample = (
        checkpoints.load_sample(sample_path, sample_file_key(key), what="checkpoint") if sample_path else None
    )
    sample_time = None
    if stored_sample is not None:
        pos, radii, info = stored_sample[0], stored_sample[1], stored_sample[2]["info"]
        ckinfo["resumed"].append("sample")
        sample_time = float(info["case_wall_time_s"])  # the time it took to make: read back exactly
        credited += sample_time
    elif sample is None:
        kw = dict(c.sample_kwargs or {})
        if sample_path and c.sample_method == "multilayer":  # per-lift checkpoint of the compaction
            kw["checkpoint"] = ck("sample_lifts.npz")
        if lift_store is not None and c.sample_method == "multilayer":
            kw["lift_store"] = lift_store
        pos, radii, info = trapdoor_sample(s, h, method=c.sample_method, seed=c.seed, **kw)
        n_resumed = info.pop("resumed_lifts", 0)
        credited += float(info.pop("resumed_wall_time_s", 0.0))
        if n_resumed:
            ckinfo["resumed"].append(f"sample lifts 1-{n_resumed}")
        info = {k: v for k, v in info.items() if np.isscalar(v)}
    else:
        pos, radii = (np.asarray(a, float) for a in sample)
        info = {"method": "given"}
    times["sample"] = time.perf_counter() - t0 + credited if sample_time is None else sample_time
    if sample_path and stored_sample is None:
        info = json.loads(json.dumps(dict(info, case_wall_time_s=times["sample"]), default=float))  # as read back
        checkpoints.save_sample(sample_path, sample_file_key(key), pos, radii, dict(info=info))
    config, state, params = build_trapdoor(
        pos,
        radii,
        s,
        b,
        delta_max=delta_max,
        kn=c.kn,
        ks=c.ks,
        mu=c.mu,
        density=c.density,
        damping=c.damping,
        dt=c.dt,
        contact_dtype=c.contact_dtype,
    )
    settle_steps = 0
    if c.settle_frictionless:
        p0 = params.replace(mu=jnp.zeros_like(params.mu), wall_mu=jnp.zeros_like(params.wall_mu))
        config, state, eq0 = settle(
            config,
            state,
            p0,
            eq_tol=c.eq_tol,
            v_tol=c.v_tol,
            max_steps=c.max_settle_steps,
            progress=progress,
            checkpoint=ck("settle_frictionless.npz"),
            checkpoint_every=checkpoint_every,
        )
        settle_steps += eq0["steps"]
        times["settle_frictionless"] = eq0["wall_time_s"]
        credited += eq0.get("resumed_wall_time_s", 0.0)
        if eq0.get("resumed"):
            ckinfo["resumed"].append("settle_frictionless")
    config, state, eq = settle(
        config,
        state,
        params,
        eq_tol=c.eq_tol,
        v_tol=c.v_tol,
        max_steps=c.max_settle_steps,
        progress=progress,
        checkpoint=ck("settle.npz"),
        checkpoint_every=checkpoint_every,
    )
    if eq.get("resumed"):
        ckinfo["resumed"].append("settle")
    credited += eq.get("resumed_wall_time_s", 0.0)
    eq["steps"] += settle_steps
    times["settle"] = eq["wall_time_s"]
    W = weight(state, params)
    y, szz, sxx, top = stress_depth(config, state, params, s)
    gamma = unit_weight_from_slope(y, szz)
    gamma_mean = W / (s * top)
    r = np.asarray(state.radius)
    p_start = np.asarray(state.pos)
    dmax = 2 * float(r.max())
    por = observables.porosity(p_start, r, (dmax, s - dmax, dmax, top - dmax))
    d_mean = float(np.mean(2 * r))
    field0 = stress_field(config, state, params, s, top)
    if speed is None:
        speed = min(
            speed_for_inertial_number(c.inertial_number_target, top, d_mean, gamma, c.density),
            speed_for_lag(c.lag_fraction * delta_max, c.damping),
        )
    config, state, rec, held, low = lower_trapdoor(
        config,
        state,
        params,
        delta_max,
        speed,
        n_records=c.n_records,
        stages=c.stages,
        hold=c.hold,
        eq_tol=c.hold_tol,
        v_tol=c.hold_v_tol,
        max_hold_steps=c.max_settle_steps,
        progress=progress,
        checkpoint_dir=checkpoint_dir,
        checkpoint_every=checkpoint_every,
    )
    if checkpoint_dir:
        ckinfo["resumed"] += [f"lower_{k}" for k in low["resumed_stages"]]
    hd = {
        k: np.concatenate([rec[k][:1], held[k]]) if held else rec[k][:1] for k in ("delta", "pile", "trapdoor", "total")
    }
    times["lower"] = low["wall_time_s"]
    credited += low["resumed_wall_time_s"]
    p_end = np.asarray(state.pos)
    disp = displacement_field(p_start, p_end, s, top, cell=c.grid_cell or 2 * dmax)
    surf = failure_surfaces(
        disp, s, b, delta_max, f_external=c.f_external, f_internal=c.f_internal, reference=c.reference
    )
    field1 = stress_field(config, state, params, s, top)
    k_ext = None
    if surf["external_exists"]:
        yb = surf["point_b"][1] if surf["point_b"] else top
        k_ext, _ = k_along(config, state, params, [p for p in surf["external"] if p[1] <= yb], s, top)
    times["total"] = time.perf_counter() - t0 + credited  # the case's wall time, over all its processes
    return TrapdoorResult(
        s=float(s),
        b=float(b),
        h=float(h),
        n_particles=int(config.n),
        weight=W,
        surface=top,
        porosity=por,
        unit_weight=gamma,
        unit_weight_mean=gamma_mean,
        equilibrium_imbalance=eq["imbalance"],
        stress_y=y,
        stress_zz=szz,
        stress_xx=sxx,
        speed=low["speed"],
        inertial_number=inertial_number(low["speed"], top, d_mean, gamma, c.density),
        free_fall_lag=free_fall_lag(low["speed"], c.damping),
        delta=rec["delta"],
        pile_force=rec["pile"],
        trapdoor_force=rec["trapdoor"],
        efficacy=rec["pile"] / W,
        pile_stress=rec["pile"] / b,
        soil_stress=rec["trapdoor"] / (s - b),
        support=rec["total"] / W,
        held_delta=hd["delta"],
        held_efficacy=hd["pile"] / W,
        held_pile_stress=hd["pile"] / b,
        held_soil_stress=hd["trapdoor"] / (s - b),
        held_support=hd["total"] / W,
        positions_start=p_start,
        positions_end=p_end,
        radii=r,
        displacement=disp,
        surfaces=surf,
        external_failure_surface=bool(surf["external_exists"]),
        theta_deg=surf["theta_deg"],
        k_external=k_ext,
        field_initial=field0,
        field_final=field1,
        steps=dict(settle=eq["steps"], lower=low["steps"], hold=low["hold_steps"], observe_every=low["observe_every"]),
        wall_time_s=times,
        sample_info=info,
        config=config,
        state=state,
        params=params,
        checkpoint=ckinfo,
    )
