r"""The study's inclined-failure-surface arching model (Liu, Xu & Zhou 2022, section 3, eqs. 8-16).

Geometry and conventions
------------------------
Plane strain, one repeating cell of width ``s`` (pile spacing): a pile cap of width ``b`` and a
clear span (the "trapdoor", the soft soil) of width ``s - b``. ``z`` is the height above the pile-top
plane (upward positive, as in the study), ``0 <= z <= h``. Two straight failure surfaces start at the cap
edges and lean outwards by ``alpha`` from the vertical (default ``alpha = pi/4 + phi/2``), so the sliding
soil above the clear span has the width (eq. 11)

    D(z) = s - b + 2 z tan(alpha).

The surfaces of neighbouring spans meet over the pile centre at ``z0 = b / (2 tan alpha)``, where the
width is ``s``. Above ``z0`` the fill is taken as geostatic; eq. 14 is the boundary condition
``Ps(z0) = q + gamma (h - z0)``. If ``h < z0`` (a thin embankment, outside the study's eq. 14, which
assumes ``h > b / (2 tan alpha)``) the surfaces reach the ground surface first and the integration starts
there, ``Ps(h) = q``. In both cases

    z_start = min(h, z0),   Ps(z_start) = q + gamma (h - z_start),

which is continuous in ``h`` across ``h = z0``. The slice balance is integrated *downward* from
``z_start`` to the pile-top plane ``z = 0``; ``p_soil = Ps(0)``.

The ODE (eq. 13)
----------------
Vertical balance of a slice (eq. 8, with the weight term's missing ``dz`` restored; the printed
``P(z) D`` on the left is ``Ps(z) D``) and the horizontal balance (eq. 9) give ``Fn = c Ps`` with

    published (eq. 10, default):        c = ka / a1
    projection-consistent (below):      c = ka cos(alpha) / a1
    a1 = cos(alpha) - tan(phi) sin(alpha)

(eq. 9 equates the horizontal component of the surface traction per unit *inclined length*
``Fn (cos alpha - tan phi sin alpha)`` to ``ka Ps`` acting per unit *vertical height*; the length of the
inclined segment is ``dz / cos(alpha)``, so a consistent balance reads
``Fn a1 dz / cos(alpha) = ka Ps dz``.) Substitution gives eq. 13 in the linear first-order form

    D(z) Ps'(z) = 2 kappa Ps(z) - gamma D(z),     kappa = c (tan alpha + tan phi) - tan alpha.

Closed form (used as the test oracle)
-------------------------------------
With ``t = tan(alpha)``, ``D' = 2 t`` and ``n = kappa / t`` the integrating factor is ``D^-n``:
``(Ps D^-n)' = -gamma D^-n``. Integrating from ``z_start`` (width ``Dst``) to ``z`` (width ``D``),
``r = D / Dst``:

    n != 1:  Ps(z) = Ps_st r^n + gamma / (2 t (1 - n)) (Dst r^n - D)
    n == 1:  Ps(z) = Ps_st r   - gamma D ln(r) / (2 t)              (degenerate exponent)

Both are the single expression ``Ps = Ps_st r^n - gamma D ln(r) exprel((n - 1) ln r) / (2 t)`` with
``exprel(x) = (e^x - 1) / x`` (``= 1`` at 0), which is evaluated smoothly through ``n = 1``.
``n = 1`` occurs inside the valid domain (at phi ~= 17.91 degrees for the published model with
default ``ka`` and ``alpha``, 25.12 degrees for the projected one; see :func:`degenerate_phi`).

Outputs (eqs. 15-16)
--------------------
With ``m = b / s`` and the total vertical load ``P = gamma h + q`` per unit area,
``p_soil (1 - m) + p_pile m = P`` (eq. 15) and ``E = p_pile m / P = 1 - (1 - m) p_soil / P`` (eq. 16).

Limits (documented and tested): ``h -> 0``: ``E -> m`` (no arching). ``h -> inf`` (q fixed):
``E -> 1 - (1 - m)^(n + 1)`` (only the fixed height ``z0`` arches). ``b -> 0``: ``E -> 0``,
``p_soil -> P``, ``p_pile -> (1 + n) P``. ``s - b -> 0`` (for ``n > 0``): ``p_soil -> 0``, ``E -> 1``.

Precision: every function works in the active JAX precision. The 1e-10 relative agreement of the ODE
solve with the closed form needs float64 (``pembjax.enable_x64()``); in float32 expect ~1e-6.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from pembjax.arching import validate as _v

# ArchingResult (the result type of every model) lives in grid, beside finish that builds it; imported here for
# the annotations (and so that pembjax.arching.model.ArchingResult still names it)
from pembjax.arching.grid import ArchingResult, as_float, finish, map_batch, prepare, zgrid

if TYPE_CHECKING:
    from jax.typing import ArrayLike

VARIANTS = ("published", "projected")

#: default solver settings, chosen from benchmarks/arching.md (work-precision study)
DEFAULT_RTOL = 1e-12
DEFAULT_ATOL = 1e-14
DEFAULT_MAX_STEPS = 16384
DEFAULT_DTMAX = 0.125  # largest step, as a fraction of the integration interval [z_start, 0]


def default_solver() -> diffrax.AbstractSolver:
    """The default diffrax solver of :func:`inclined` (see benchmarks/arching.md for the choice)."""
    return diffrax.Dopri8()


class InclinedCoefficients(NamedTuple):
    """Coefficients of eq. 13 (all dimensionless): ``D Ps' = 2 kappa Ps - gamma D``."""

    alpha: jax.Array
    ka: jax.Array
    t: jax.Array  # tan(alpha)
    a1: jax.Array  # cos(alpha) - tan(phi) sin(alpha)
    c: jax.Array  # Fn / Ps
    kappa: jax.Array
    n: jax.Array  # kappa / tan(alpha), the exponent of the closed form


def default_alpha(phi: ArrayLike) -> jax.Array:
    """alpha = pi/4 + phi/2 (radians)."""
    return jnp.pi / 4 + jnp.asarray(phi) / 2


def default_ka(phi: ArrayLike) -> jax.Array:
    """Rankine active coefficient ka = tan^2(pi/4 - phi/2) (phi in radians)."""
    return jnp.tan(jnp.pi / 4 - jnp.asarray(phi) / 2) ** 2


def inclined_coefficients(
    phi: ArrayLike,
    alpha: ArrayLike | None = None,
    ka: ArrayLike | None = None,
    ka_factor: ArrayLike = 1.0,
    variant: str = "published",
) -> InclinedCoefficients:
    """Coefficients of eq. 13 for friction angle ``phi`` (rad); ``alpha``/``ka`` default as published."""
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}; got {variant!r}")
    phi = jnp.asarray(phi)
    alpha = default_alpha(phi) if alpha is None else jnp.asarray(alpha)
    ka = (default_ka(phi) if ka is None else jnp.asarray(ka)) * ka_factor
    t = jnp.tan(alpha)
    tp = jnp.tan(phi)
    a1 = jnp.cos(alpha) - tp * jnp.sin(alpha)
    c = ka / a1 if variant == "published" else ka * jnp.cos(alpha) / a1
    kappa = c * (t + tp) - t
    return InclinedCoefficients(alpha, ka, t, a1, c, kappa, kappa / t)


def degenerate_phi(variant: str = "published") -> float:
    """The friction angle (rad) where the closed-form exponent n equals 1 (default ka and alpha)."""
    from scipy.optimize import brentq

    def f(p):
        return float(inclined_coefficients(p, variant=variant).n) - 1.0

    return brentq(f, math.radians(0.5), math.radians(29.0), xtol=1e-15)


def _exprel(x):
    """(exp(x) - 1) / x, smooth (and differentiable) through x = 0."""
    small = jnp.abs(x) < 1e-5
    xs = jnp.where(small, 1.0, x)
    return jnp.where(small, 1.0 + x / 2 + x * x / 6, jnp.expm1(xs) / xs)


# ----------------------------------------------------------------------------------------------------
# the inclined model's inputs (the shared plumbing -- dtype, broadcasting, validation, safe
# substitution, NaN masking -- is pembjax.arching.grid)
# ----------------------------------------------------------------------------------------------------

_NAMES = ("s", "b", "h", "phi", "gamma", "q", "alpha", "ka")
_SAFE = dict(
    s=1.0, b=0.25, h=1.0, phi=0.4, gamma=1.0, q=0.0, alpha=math.pi / 4 + 0.2, ka=math.tan(math.pi / 4 - 0.2) ** 2
)


def _inclined_inputs(s, b, h, phi, gamma, q, alpha, ka, ka_factor, check):
    phi_ = as_float(phi)
    alpha_v = default_alpha(phi_) if alpha is None else alpha
    ka_v = (default_ka(phi_) if ka is None else as_float(ka)) * as_float(ka_factor)
    checks = _v.inclined_checks(alpha is not None, ka is not None)
    return prepare(_NAMES, (s, b, h, phi, gamma, q, alpha_v, ka_v), checks, _SAFE, check)


def _geometry(p):
    """Start height, start stress and the width function, all for one scalar parameter set."""
    t = jnp.tan(p["alpha"])
    z0 = p["b"] / (2 * t)
    zst = jnp.minimum(p["h"], z0)
    P = p["gamma"] * p["h"] + p["q"]
    y_st = (p["q"] + p["gamma"] * (p["h"] - zst)) / P  # Ps(z_start) / P
    return t, zst, P, y_st


def _coeffs(p, variant):
    # ka already includes ka_factor; alpha already resolved
    return inclined_coefficients(p["phi"], alpha=p["alpha"], ka=p["ka"], variant=variant)


# ----------------------------------------------------------------------------------------------------
# closed form (eq. 13 integrated exactly)
# ----------------------------------------------------------------------------------------------------


def _closed_scalar(p, variant, n_profile):
    co = _coeffs(p, variant)
    t, zst, P, y_st = _geometry(p)
    z = zgrid(p["h"], n_profile)
    below = z < zst
    zz = jnp.where(below, z, 0.0)
    Dst = p["s"] - p["b"] + 2 * zst * t
    D = p["s"] - p["b"] + 2 * zz * t
    lr = jnp.log(D / Dst)
    g = p["gamma"] / P
    y_ode = y_st * jnp.exp(co.n * lr) - g * D * lr * _exprel((co.n - 1.0) * lr) / (2 * t)
    y_geo = (p["q"] + p["gamma"] * (p["h"] - z)) / P
    y = jnp.where(below, y_ode, y_geo)
    return y[0], y, z


def inclined_closed_form(
    s: ArrayLike,
    b: ArrayLike,
    h: ArrayLike,
    phi: ArrayLike,
    gamma: ArrayLike,
    q: ArrayLike = 0.0,
    *,
    alpha: ArrayLike | None = None,
    ka: ArrayLike | None = None,
    ka_factor: ArrayLike = 1.0,
    variant: str = "published",
    n_profile: int = 33,
    check: bool = True,
) -> ArchingResult:
    """Exact solution of the inclined model (eq. 13 with the boundary condition of eq. 14).

    Arguments are SI: ``s``, ``b``, ``h`` in m, ``phi`` and ``alpha`` in rad, ``gamma`` in N/m^3, ``q``
    in Pa; ``ka`` (default tan^2(pi/4 - phi/2)) is multiplied by ``ka_factor``. ``variant`` is
    ``"published"`` (eqs. 9-10 as printed) or ``"projected"`` (projection-consistent eq. 9). All
    continuous inputs broadcast and may be traced. See the module docstring for the derivation.
    """
    vals, valid, shape = _inclined_inputs(s, b, h, phi, gamma, q, alpha, ka, ka_factor, check)

    def one(p):
        y0, y, z = _closed_scalar(p, variant, n_profile)
        return y0, y, z

    y0, y, z = map_batch(one, vals, shape)
    return finish(
        y0,
        y,
        z,
        vals["s"],
        vals["b"],
        vals["h"],
        vals["gamma"],
        vals["q"],
        valid,
        jnp.zeros(shape, jnp.int32),
        jnp.asarray(True),
    )


# ----------------------------------------------------------------------------------------------------
# diffrax solve
# ----------------------------------------------------------------------------------------------------


def _adjoint(adjoint):
    if isinstance(adjoint, diffrax.AbstractAdjoint):
        return adjoint
    if adjoint == "reverse":
        return diffrax.RecursiveCheckpointAdjoint()
    if adjoint == "forward":
        return diffrax.ForwardMode()
    if adjoint == "direct":
        return diffrax.DirectAdjoint()
    raise ValueError(f"adjoint must be 'reverse', 'forward', 'direct' or a diffrax adjoint; got {adjoint!r}")


def _rhs(tau, y, args):
    """dy/dtau of eq. 13 for y = Ps / (gamma h + q), tau = (z_start - z) / z_start (module level, so that
    diffrax's compilation cache is hit on repeated calls)."""
    w0, t, u1, two_kappa, g = args
    Dt = w0 + 2 * t * u1 * (1.0 - tau)  # D(z) / s
    return -u1 * (two_kappa * y / Dt - g)


_TERM = diffrax.ODETerm(_rhs)


def _ode_scalar(p, variant, solver, controller, rtol, atol, dtmax, max_steps, n_profile, adjoint, dt0):
    """Integrate y = Ps / P downward from z_start to 0 in tau = (z_start - z) / z_start in [0, 1]."""
    co = _coeffs(p, variant)
    t, zst, P, y_st = _geometry(p)
    L = p["s"]
    w0 = (p["s"] - p["b"]) / L
    g = p["gamma"] * L / P
    u1 = zst / L
    args = (w0, t, u1, 2 * co.kappa, g)
    z = zgrid(p["h"], n_profile)
    one = jnp.ones_like(u1)
    if n_profile > 2:
        # ascending in tau; points with z >= z_start are clipped to tau = 0
        tau_save = jnp.clip((zst - z[::-1]) / zst, 0.0, 1.0)
        saveat = diffrax.SaveAt(ts=tau_save)
    else:
        tau_save = None
        saveat = diffrax.SaveAt(t0=True, t1=True)
    if controller is None:
        # dtmax guards against the embedded error estimate of high-order pairs vanishing by accident
        # (seen with Dopri8 near phi = 24.66 deg: 5 steps, 5e-10 error); step_ts makes the steps land
        # on the profile points, so that the profile consists of step end-points (full accuracy)
        # rather than of the solver's lower-order dense interpolant
        controller = diffrax.PIDController(rtol=rtol, atol=atol, dtmax=dtmax, step_ts=tau_save)
    sol = diffrax.diffeqsolve(
        _TERM,
        solver,
        t0=0.0 * one,
        t1=one,
        dt0=dt0,
        y0=y_st,
        args=args,
        saveat=saveat,
        stepsize_controller=controller,
        max_steps=max_steps,
        adjoint=adjoint,
        throw=False,
    )
    y_ode = sol.ys[::-1]
    y_geo = (p["q"] + p["gamma"] * (p["h"] - z)) / P
    y = jnp.where(z < zst, y_ode, y_geo)
    ok = sol.result == diffrax.RESULTS.successful
    return y[0], y, z, sol.stats["num_steps"], ok


@eqx.filter_jit
def _inclined_impl(
    vals, valid, shape, variant, solver, controller, rtol, atol, dtmax, max_steps, n_profile, adjoint, dt0, chunk_size
):
    def one(p):
        return _ode_scalar(p, variant, solver, controller, rtol, atol, dtmax, max_steps, n_profile, adjoint, dt0)

    y0, y, z, steps, ok = map_batch(one, vals, shape, chunk_size)
    return finish(y0, y, z, vals["s"], vals["b"], vals["h"], vals["gamma"], vals["q"], valid, steps, ok)


def inclined(
    s: ArrayLike,
    b: ArrayLike,
    h: ArrayLike,
    phi: ArrayLike,
    gamma: ArrayLike,
    q: ArrayLike = 0.0,
    *,
    alpha: ArrayLike | None = None,
    ka: ArrayLike | None = None,
    ka_factor: ArrayLike = 1.0,
    variant: str = "published",
    solver: diffrax.AbstractSolver | None = None,
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
    max_steps: int = DEFAULT_MAX_STEPS,
    dtmax: float = DEFAULT_DTMAX,
    stepsize_controller: diffrax.AbstractStepSizeController | None = None,
    dt0: float | None = None,
    n_profile: int = 33,
    adjoint: str = "reverse",
    chunk_size: int = 1024,
    check: bool = True,
) -> ArchingResult:
    """The inclined-failure-surface model, eq. 13 solved numerically with diffrax.

    Parameters (SI units):
        s: pile spacing (m); b: pile cap width (m), ``0 < b < s``; h: embankment height (m), ``> 0``;
        phi: friction angle (rad), ``(0, pi/6)`` with the default alpha; gamma: unit weight (N/m^3);
        q: surcharge on the embankment surface (Pa), default 0.
        alpha: failure-surface inclination from the vertical (rad), default ``pi/4 + phi/2``; must keep
            ``a1 = cos(alpha) - tan(phi) sin(alpha) > 0``.
        ka: lateral earth-pressure coefficient, default ``tan^2(pi/4 - phi/2)``; ka_factor multiplies it.
        variant: ``"published"`` (default; eqs. 9-10 as printed) or ``"projected"`` (projection-consistent
            eq. 9, ``Fn = ka cos(alpha) Ps / a1``).
        solver: a diffrax solver, default :func:`default_solver` (Dopri8); rtol/atol: tolerances of the
            PID step-size controller on the dimensionless stress Ps / (gamma h + q), defaults
            1e-12 / 1e-14 (these give ~1e-12 relative error in float64; see benchmarks/arching.md).
            The independent variable is tau = (z_start - z) / z_start in [0, 1]; ``dtmax`` (default
            1/8) caps the step in tau.
            The PID controller is told to step exactly onto the profile points (``step_ts``), so the
            profile has the accuracy of the step end-points. ``stepsize_controller`` and ``dt0``
            override the controller (e.g. ``diffrax.ConstantStepSize()`` with a ``dt0``).
        n_profile: number of profile points, uniformly spaced in z from 0 to h.
        adjoint: ``"reverse"`` (RecursiveCheckpointAdjoint; jax.grad/vjp), ``"forward"`` (ForwardMode;
            jax.jvp/jacfwd), ``"direct"`` (both, slower), or a diffrax adjoint instance.
        chunk_size: array inputs are solved one adaptive solve per parameter set, vmapped in chunks of
            this many sets (``lax.map(..., batch_size=chunk_size)``; cache-friendly: 1e5 sets take ~4x
            less time than one 1e5-wide vmap on a 2-core CPU). 0 means one plain vmap.
        check: raise ValueError for invalid concrete inputs (default). Traced inputs, or check=False,
            give NaN plus ``valid = False`` instead (the validity mask also flags solver failures, e.g.
            ``max_steps`` reached).

    All continuous inputs broadcast against each other and may be traced, so the function jits,
    vmaps and differentiates with respect to any of them.
    """
    vals, valid, shape = _inclined_inputs(s, b, h, phi, gamma, q, alpha, ka, ka_factor, check)
    solver = default_solver() if solver is None else solver
    adj = _adjoint(adjoint)

    res = _inclined_impl(
        vals,
        valid,
        shape,
        variant,
        solver,
        stepsize_controller,
        rtol,
        atol,
        dtmax,
        max_steps,
        n_profile,
        adj,
        dt0,
        chunk_size,
    )
    if check and _v.is_concrete(res.valid) and not bool(jnp.all(res.valid | ~valid)):
        raise RuntimeError(
            f"diffrax did not reach z = 0 within max_steps = {max_steps} for "
            f"{int(jnp.sum(valid & ~res.valid))} parameter set(s); raise max_steps or use an implicit "
            "solver (e.g. diffrax.Kvaerno5()) near phi = 30 degrees"
        )
    return res
