"""Critical time-step estimate for the linear contact law (host-side).

For every particle, with m its mass, I = m r^2 / 2, and the stiffest contact it can make
(series combination with the stiffest particle or wall):

    dt_crit = min_i min( sqrt(m_i / kn_c,max),  sqrt(I_i / (ks_c,max r_i^2)) )

This is PFC's single-contact estimate. For two equal disks in contact the leapfrog scheme is stable up
to 2 / omega with omega^2 = kn_c / m_eff (normal mode: sqrt(2) x the estimate) and
omega^2 = ks_c (2/m + 2 r^2 / I) = 6 ks_c / m (tangential mode coupled with rotation: 1.15 x the
estimate for ks = kn/1.5), so the estimate is 13-30 % below the single-pair limit, and a packing run at
twice the estimate is violently unstable
(``tests/test_dem_engine.py::test_twice_the_estimate_blows_up_and_the_estimate_is_stable``). Many-contact
modes of a dense packing can lower the true limit further; use a safety factor (the study's 2.1e-5 s is
0.35 x the estimate of its smallest disk).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from pembjax.dem.types import Config, Params, State


class TimeStepError(ValueError):
    """dt above the critical time-step estimate."""


def critical_timestep(config: Config, state: State, params: Params) -> float:
    """The estimate above [s] for ``state``'s particles and ``params``' stiffnesses (host floats)."""
    m = np.asarray(state.mass, dtype=np.float64)
    r = np.asarray(state.radius, dtype=np.float64)
    n = len(m)
    kn = np.broadcast_to(np.asarray(params.kn, np.float64), (n,))
    ks = np.broadcast_to(np.asarray(params.ks, np.float64), (n,))
    series = lambda a, b: a * b / (a + b)  # noqa: E731
    kn_c = series(kn, kn.max())
    ks_c = series(ks, ks.max())
    if config.n_walls:
        kn_c = np.maximum(kn_c, series(kn, np.asarray(params.wall_kn, np.float64).max()))
        ks_c = np.maximum(ks_c, series(ks, np.asarray(params.wall_ks, np.float64).max()))
    dt_n = np.sqrt(m / kn_c)
    if config.rotation:
        dt_r = np.sqrt(0.5 * m * r**2 / (ks_c * r**2))
        return float(min(dt_n.min(), dt_r.min()))
    return float(dt_n.min())


def check_timestep(config: Config, state: State, params: Params, allow_unstable: bool = False) -> float:
    """Raise :class:`TimeStepError` when params.dt exceeds the estimate (unless allowed).

    NaN, infinite or non-positive dt, stiffnesses, masses or radii raise ``ValueError`` naming the value
    (even with ``allow_unstable``): a NaN compares false with every bound and would pass otherwise.
    """
    dts = np.asarray(params.dt, dtype=np.float64)
    if not np.all(np.isfinite(dts) & (dts > 0)):
        raise ValueError(f"dt must be in (0, inf) s and finite; got {dts.tolist()!r}")
    for name, x, unit in (
        ("kn", params.kn, "N/m"),
        ("ks", params.ks, "N/m"),
        ("wall_kn", params.wall_kn, "N/m"),
        ("wall_ks", params.wall_ks, "N/m"),
        ("mass", state.mass, "kg"),
        ("radius", state.radius, "m"),
    ):
        a = np.asarray(x, dtype=np.float64)
        if not np.all(np.isfinite(a) & (a > 0)):
            raise ValueError(
                f"{name} must be in (0, inf) {unit} and finite for the time-step estimate; "
                f"got {float(a.reshape(-1)[np.argmax(~(np.isfinite(a) & (a > 0)).reshape(-1))])!r}"
            )
    est = critical_timestep(config, state, params)
    dt = float(np.max(dts))
    if not np.isfinite(est):
        raise ValueError(f"the critical time step is not finite ({est}); check masses and stiffnesses")
    if dt > est and not allow_unstable:
        raise TimeStepError(
            f"dt = {dt:.4g} s is above the critical time step {est:.4g} s "
            f"(sqrt(m_min/kn_c), sqrt(I/(ks_c r^2))); choose dt <= {est:.4g} s or pass "
            f"allow_unstable_dt=True"
        )
    return est
