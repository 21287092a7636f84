"""In-silico targets: what pembjax computes in place of a laboratory's data (labelled in-silico).

- :func:`curves_target`: the production biaxial test on packings the calibrated model never uses,
  mean q and eps_v at fixed strains with their packing spread (and an unload-reload loop's values);
- :func:`macro_target`: the macroscopic values (:mod:`pembjax.calibrate.macro`) of the same test,
  measured on each packing's runs exactly as the calibration measures its model.

Both run at given parameters (default Table 1), so that a fit of them has a known truth.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from pembjax.calibrate.macro import QUANTITIES, MacroTarget, MacroValue, macro_values
from pembjax.calibrate.options import THETA_REF, biaxial_default
from pembjax.calibrate.target import Target
from pembjax.scenes import biaxial as bx
from pembjax.scenes.biaxial_result import monotonic

#: the packings of in-silico targets start at this seed (never a model or replicate seed of a fit)
IN_SILICO_SEEDS_FROM = 101


def curves_target(
    packings: Sequence,
    width: float,
    height: float,
    confining: Sequence[float],
    *,
    fit_strain: float = 0.01,
    n_points: int = 21,
    label: str = "",
    **biaxial_kw,
) -> Target:
    """In-silico target curves from the production biaxial test (:func:`pembjax.scenes.biaxial.biaxial_test`,
    its defaults unless ``biaxial_kw`` says otherwise, e.g. ``axial_strain``, ``kn``) run on each of
    ``packings`` (a list of (pos, radii) [m] filling width x height): the mean over the packings of q and
    eps_v at ``n_points`` axial strains from 0 to ``fit_strain`` (each run interpolated there), with their
    sample std (``spread``) and every packing's peak q over its whole run (``peak_q``). The packings should
    be ones the calibrated model never uses (other seeds), as a laboratory's samples are. With an
    ``unload_reload`` loop in ``biaxial_kw`` the curves leave the loop out and ``unload`` holds the mean of
    its nu_ur and E_ur over the packings (``unload_spread`` their std).
    """
    confining = np.asarray(sorted(float(s) for s in confining))
    if not packings:
        raise ValueError("give at least one packing")
    final = biaxial_kw.get("axial_strain", biaxial_default("axial_strain"))
    if not 0 < fit_strain < float(final):
        raise ValueError(f"fit_strain must be in (0, axial_strain); got {fit_strain}")
    grid = np.linspace(0.0, fit_strain, int(n_points))
    q_all, v_all, pk, ur = [], [], [], []
    for pos, r in packings:
        res = bx.biaxial_test(pos, r, width, height, confining, **biaxial_kw)
        ea, q, ev = (monotonic(res, n) for n in ("axial_strain", "q", "volumetric_strain"))
        q_all.append([np.interp(grid, ea[k], q[k]) for k in range(len(confining))])
        v_all.append([np.interp(grid, ea[k], ev[k]) for k in range(len(confining))])
        pk.append(res.peak_q)
        if res.unload_reload:
            ur.append((res.unload_reload["poisson"], res.unload_reload["modulus"]))
    q_all, v_all, pk = np.asarray(q_all), np.asarray(v_all), np.asarray(pk)  # (P, S, n), (P, S)
    ddof = 1 if len(packings) > 1 else 0
    curves = {float(s3): (grid.copy(), q_all[:, k].mean(0), v_all[:, k].mean(0)) for k, s3 in enumerate(confining)}
    spread = {
        float(s3): (q_all[:, k].std(0, ddof=ddof), v_all[:, k].std(0, ddof=ddof)) for k, s3 in enumerate(confining)
    }
    peak_q = {float(s3): pk[:, k].copy() for k, s3 in enumerate(confining)}
    unload, unload_spread = {}, {}
    if ur:
        loop = biaxial_kw["unload_reload"]
        nu, em = np.array([u[0] for u in ur]), np.array([u[1] for u in ur])  # (P, S)
        for k, s3 in enumerate(confining):
            unload[float(s3)] = dict(
                at=float(loop.get("at", bx.UNLOAD_RELOAD["at"])),
                strain=float(loop.get("strain", bx.UNLOAD_RELOAD["strain"])),
                poisson=float(nu[:, k].mean()),
                modulus=float(em[:, k].mean()),
            )
            unload_spread[float(s3)] = dict(
                poisson=float(nu[:, k].std(ddof=ddof)), modulus=float(em[:, k].std(ddof=ddof))
            )
    return Target(
        curves=curves,
        label=label or f"in-silico: production biaxial test on {len(packings)} packing(s)",
        spread=spread,
        peak_q=peak_q,
        unload=unload,
        unload_spread=unload_spread,
    )


def macro_target(
    packings: dict,
    size: float,
    confining: Sequence[float],
    quantities: Sequence[str],
    *,
    theta: Optional[Sequence[float]] = None,
    axial_strain: float = 0.03,
    loop: Optional[dict] = None,
    options: Optional[dict] = None,
    backend=None,
    log=None,
) -> tuple:
    """The macro values ``quantities`` (of :data:`pembjax.calibrate.macro.QUANTITIES`; the per-stress ones
    at every stress) of the production test at ``theta`` (default Table 1) on ``packings`` ({seed: (pos,
    radii)} [m], size [m]) to ``axial_strain``, each run measured as the calibration measures its model
    (:func:`pembjax.calibrate.macro.macro_values`): (the :class:`MacroTarget` of their means over the
    packings, without an sd -- fit it with ``target_samples`` = the number of packings --, and the (P, n)
    values of each packing). ``loop``: dict(at=, strain=) of the unload-reload loop (the test's default
    loop when nu_ur or e_ur is asked for)."""
    from pembjax.calibrate.evaluations import Evaluator

    conf = tuple(sorted(float(c) for c in confining))
    vals = []
    for q in quantities:  # the values are placeholders (inside each quantity's range) until measured
        x = 0.5 * sum(QUANTITIES[q][2])
        if QUANTITIES[q][1]:
            vals += [MacroValue(q, s3, x) for s3 in conf]
        else:
            vals.append(MacroValue(q, None, x))
    needs_loop = any(v.quantity in ("nu_ur", "e_ur") for v in vals)
    shape = MacroTarget(confining=conf, values=tuple(vals), loop=dict(loop or {}) if needs_loop else {})
    opts = dict(options or {})
    if needs_loop:
        opts["unload_reload"] = dict(shape.loop)
    th = np.array(THETA_REF if theta is None else theta, float)
    ev = Evaluator(packings, size, conf, axial_strain, opts, backend=backend, log=log)
    seeds = sorted(packings)
    per = ev.curves([th], seeds, label="in-silico macro target")[0]
    each = np.array([macro_values(shape, c) for c in per])  # (P, n)
    mean = each.mean(axis=0)
    target = MacroTarget(
        confining=conf,
        values=tuple(MacroValue(v.quantity, v.sigma3, float(m)) for v, m in zip(vals, mean)),
        loop=dict(shape.loop),
        label=f"in-silico: production biaxial test on {len(seeds)} packings",
    )
    return target, each
