"""Input validation for the arching models: eager ``ValueError`` or a traced validity mask.

Every model function accepts plain numbers, NumPy arrays or JAX arrays (possibly traced under
``jit``/``vmap``/``grad``). Two behaviours are offered:

* **Eager** (all inputs concrete, ``check=True``, the default): the first parameter outside its valid
  range raises :class:`ValueError` naming the parameter, the allowed range and the offending value.
* **Traced** (any input is a JAX tracer, or ``check=False``): nothing is raised. The model evaluates
  invalid entries at a safe substitute point (so values *and gradients* stay finite), then returns
  NaN for them and ``valid = False`` in the result's validity mask. An invalid entry never comes back as
  a plausible number.

Units are SI: lengths in m, stresses in Pa, unit weight in N/m^3, angles in **radians**.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

PHI_MAX_DEFAULT_ALPHA = math.pi / 6.0  # a1 = cos(alpha) - tan(phi) sin(alpha) = 0 at phi = 30 deg


class Check(NamedTuple):
    name: str
    ok: Callable  # (xp, params) -> bool array
    message: Callable  # (params, index) -> str


def is_concrete(*xs) -> bool:
    """True when no leaf of ``xs`` is a JAX tracer (i.e. we are not inside jit/vmap/grad)."""
    for leaf in jax.tree_util.tree_leaves(xs):
        if isinstance(leaf, jax.core.Tracer):
            return False
    return True


def _fmt(x) -> str:
    return f"{float(x):.6g}"


def _deg(x) -> str:
    return f"{math.degrees(float(x)):.6g} degrees ({float(x):.6g} rad)"


def _common_checks():
    return [
        Check(
            "s",
            lambda xp, p: xp.isfinite(p["s"]) & (p["s"] > 0),
            lambda p, i: f"s (pile spacing) must be a finite length > 0 m; got {_fmt(p['s'][i])}",
        ),
        Check(
            "b",
            lambda xp, p: xp.isfinite(p["b"]) & (p["b"] > 0),
            lambda p, i: f"b (pile cap width) must be > 0 m (b -> 0 is a limit, see the docs); got {_fmt(p['b'][i])}",
        ),
        Check(
            "s",
            lambda xp, p: p["s"] > p["b"],
            lambda p, i: (
                f"s must be > b (clear span s - b > 0), i.e. s in ({_fmt(p['b'][i])}, inf) m "
                f"for b = {_fmt(p['b'][i])} m; got s = {_fmt(p['s'][i])} m"
            ),
        ),
        Check(
            "h",
            lambda xp, p: xp.isfinite(p["h"]) & (p["h"] > 0),
            lambda p, i: f"h (embankment height) must be in (0, inf) m; got {_fmt(p['h'][i])}",
        ),
        Check(
            "gamma",
            lambda xp, p: xp.isfinite(p["gamma"]) & (p["gamma"] > 0),
            lambda p, i: f"gamma (unit weight) must be in (0, inf) N/m^3; got {_fmt(p['gamma'][i])}",
        ),
        Check(
            "q",
            lambda xp, p: xp.isfinite(p["q"]) & (p["q"] >= 0),
            lambda p, i: f"q (surcharge) must be in [0, inf) Pa; got {_fmt(p['q'][i])}",
        ),
    ]


def inclined_checks(alpha_given: bool, ka_given: bool) -> list[Check]:
    checks = _common_checks()
    if not alpha_given:
        checks.append(
            Check(
                "phi",
                lambda xp, p: (p["phi"] > 0) & (p["phi"] < PHI_MAX_DEFAULT_ALPHA),
                lambda p, i: (
                    "phi must be in (0, 30) degrees for the inclined model "
                    "(a1 = cos(alpha) - tan(phi) sin(alpha) > 0 with alpha = pi/4 + phi/2); got " + _deg(p["phi"][i])
                ),
            )
        )
    else:
        checks.append(
            Check(
                "phi",
                lambda xp, p: (p["phi"] > 0) & (p["phi"] < math.pi / 2),
                lambda p, i: "phi must be in (0, 90) degrees; got " + _deg(p["phi"][i]),
            )
        )
        checks.append(
            Check(
                "alpha",
                lambda xp, p: (p["alpha"] > 0) & (p["alpha"] < math.pi / 2 - p["phi"]),
                lambda p, i: (
                    "alpha (failure-surface inclination from the vertical) must be in "
                    f"(0, pi/2 - phi) = (0, {math.degrees(math.pi / 2 - float(p['phi'][i])):.6g}) "
                    "degrees so that a1 = cos(alpha) - tan(phi) sin(alpha) > 0; got " + _deg(p["alpha"][i])
                ),
            )
        )
    checks.append(
        Check(
            "ka",
            lambda xp, p: xp.isfinite(p["ka"]) & (p["ka"] > 0),
            lambda p, i: (
                "ka (lateral earth-pressure coefficient, times ka_factor) must be in (0, inf); got " + _fmt(p["ka"][i])
            ),
        )
    )
    return checks


def terzaghi_checks() -> list[Check]:
    checks = _common_checks()
    checks.append(
        Check(
            "phi",
            lambda xp, p: (p["phi"] > 0) & (p["phi"] < math.pi / 2),
            lambda p, i: "phi must be in (0, 90) degrees for Terzaghi's method; got " + _deg(p["phi"][i]),
        )
    )
    checks.append(
        Check(
            "K",
            lambda xp, p: xp.isfinite(p["K"]) & (p["K"] > 0),
            lambda p, i: f"K (Terzaghi's lateral stress ratio) must be in (0, inf); got {_fmt(p['K'][i])}",
        )
    )
    return checks


def raise_if_invalid(checks: Sequence[Check], params: dict) -> None:
    """Eager check: raise ValueError for the first failing check (parameters are concrete)."""
    arrs = {k: np.asarray(v, dtype=np.float64) for k, v in params.items()}
    shape = np.broadcast_shapes(*(a.shape for a in arrs.values()))
    arrs = {k: np.broadcast_to(a, shape).reshape(-1) for k, a in arrs.items()}
    with np.errstate(invalid="ignore"):
        for c in checks:
            ok = np.asarray(c.ok(np, arrs))
            ok = np.broadcast_to(ok, arrs["s"].shape)
            if not ok.all():
                i = int(np.flatnonzero(~ok)[0])
                where = f" (at flat index {i} of the broadcast inputs)" if ok.size > 1 else ""
                raise ValueError(c.message(arrs, i) + where)


def validity_mask(checks: Sequence[Check], params: dict) -> jax.Array:
    """Traced validity mask: the AND of all checks (a JAX bool array)."""
    ok = jnp.asarray(True)
    for c in checks:
        ok = ok & c.ok(jnp, params)
    return ok
