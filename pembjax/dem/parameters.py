"""Building and checking :class:`~pembjax.dem.types.Params` against the Config that will use them.

:func:`make_params` validates values and ranges; :func:`check_params` refuses parameters that the Config
compiles out (a value the step would silently ignore), naming the Config flag and the parameter:

* ``gravity=False``: ``gravity`` other than (0, 0);
* ``local_damping=False``: ``damping`` other than 0;
* ``dashpots=False``: ``beta_n`` / ``beta_s`` other than 0;
* ``friction=False``: ``mu`` / ``wall_mu`` other than 0;
* ``uniform_stiffness=True``: per-particle (array) ``kn`` / ``ks`` / ``mu``;
* ``servo_stiffness="contacts"``: ``servo_contacts`` other than 1.

:func:`make_params` and :func:`pembjax.dem.run` call it; ``Params.replace`` cannot (a Params does not
know its Config), so a script that replaces leaves and steps with :func:`pembjax.dem.make_step` itself can
call ``check_params(config, params)``. Traced values (under jit/grad/vmap) cannot be checked and pass.
A derivative with respect to a compiled-out leaf is exactly 0: the leaf does not enter the program
(tests/test_dem_step_options.py).

Values the Config does not compile out but a wall's mode ignores (``servo_*`` of a non-servo wall,
``wall_velocity`` of a fixed or servo wall) are not checked.
"""

from __future__ import annotations

from typing import Optional

import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from pembjax.dem import stiffness
from pembjax.dem.types import Config, Params
from pembjax.precision import resolve_dtype
from pembjax.study import DAMPING, DT, GRAVITY, KN, KS, MU


def _concrete(x) -> Optional[np.ndarray]:
    """The host value of ``x``, or None for a traced value (which cannot be checked)."""
    if x is None:
        return None
    try:
        return np.asarray(x, dtype=float)
    except Exception:  # traced values cannot be checked
        return None


def _nonzero(x, neutral=0.0) -> bool:
    v = _concrete(x)
    return v is not None and bool(np.any(v != neutral))


def check_params(config: Config, params: Params, batched: bool = False) -> None:
    """Raise ``ValueError`` naming the Config flag and the parameter when ``params`` sets a parameter that
    ``config`` compiles out (list in the module docstring). ``batched``: every leaf of ``params`` has a
    leading batch axis (as in ``dem.run(..., batched=True)``)."""
    if not config.gravity and _nonzero(params.gravity):
        raise ValueError(
            f"gravity is {_concrete(params.gravity).tolist()} m/s^2 but the Config has gravity=False "
            f"(compiled out, it would be ignored): build the scene with gravity, or set gravity "
            f"to (0, 0)"
        )
    if not config.local_damping and _nonzero(params.damping):
        raise ValueError(
            f"damping is {_concrete(params.damping).tolist()} but the Config has local_damping=False "
            f"(compiled out, it would be ignored): build the scene with damping, or set damping "
            f"to 0"
        )
    if not config.friction and (_nonzero(params.mu) or _nonzero(params.wall_mu)):
        raise ValueError(
            "mu/wall_mu is non-zero but the Config has friction=False (tangential forces compiled "
            "out, it would be ignored): build the scene with friction, or set mu and wall_mu to 0"
        )
    if not config.dashpots and (_nonzero(params.beta_n) or _nonzero(params.beta_s)):
        raise ValueError("beta_n/beta_s given but the Config has dashpots=False (compiled out, they would be ignored)")
    b = 1 if batched else 0
    if config.uniform_stiffness:
        for name in stiffness.PROPERTIES:
            if np.ndim(getattr(params, name)) > b:
                raise ValueError(
                    f"{name} is per-particle (shape {np.shape(getattr(params, name))}) but the "
                    f"Config has uniform_stiffness=True (compiled for scalars)"
                )
    if config.servo_stiffness != "fixed" and _nonzero(params.servo_contacts, 1.0):
        raise ValueError(
            f"servo_contacts is {_concrete(params.servo_contacts).tolist()} but the Config has "
            f"servo_stiffness={config.servo_stiffness!r} (only 'fixed' uses it; it would be "
            f"ignored)"
        )


def make_params(
    config: Config,
    *,
    kn: ArrayLike = KN,
    ks: ArrayLike = KS,
    mu: ArrayLike = MU,
    damping: Optional[ArrayLike] = None,
    beta_n: ArrayLike = 0.0,
    beta_s: ArrayLike = 0.0,
    gravity: Optional[ArrayLike] = None,
    dt: ArrayLike = DT,
    wall_kn: Optional[ArrayLike] = None,
    wall_ks: Optional[ArrayLike] = None,
    wall_mu: Optional[ArrayLike] = None,
    wall_velocity: Optional[ArrayLike] = None,
    servo_stress: Optional[ArrayLike] = None,
    servo_length: Optional[ArrayLike] = None,
    servo_gain: ArrayLike = 0.8,
    servo_vmax: ArrayLike = 0.1,
    servo_contacts: Optional[ArrayLike] = None,
) -> Params:
    """Build a :class:`Params` with validated values (defaults: the study's Table 1, SI units).

    damping defaults to the study's 0.7 with ``local_damping`` and to 0 without; gravity to (0, -9.81)
    m/s^2 with ``gravity`` and to (0, 0) without; servo_contacts (W,) [-] (the fixed contact counts of
    ``Config(servo_stiffness="fixed")``, >= 1) to 1. Wall values default to the particle values (kn, ks,
    mu; the mean of per-particle values) for every wall. Raises ``ValueError`` naming the parameter and
    its range for out-of-range values (negative stiffness, friction, damping outside [0, 1), non-positive
    dt) and for NaN or infinity in any parameter, and (:func:`check_params`) for a parameter that the
    Config compiles out. Traced values (under jit/grad/vmap) cannot be checked and are passed through.
    """
    dtype = resolve_dtype(config.dtype)
    W = config.n_walls
    if damping is None:
        damping = DAMPING if config.local_damping else 0.0
    if gravity is None:
        gravity = (0.0, -GRAVITY) if config.gravity else (0.0, 0.0)

    def arr(x, shape=None):
        a = jnp.asarray(x, dtype=dtype)
        return a if shape is None else jnp.broadcast_to(a, shape)

    def check(name, x, lo=-np.inf, hi=np.inf, lo_open=False, hi_open=True, unit=""):
        """Refuse values outside the range, and NaN/inf anywhere (traced values cannot be checked)."""
        v = _concrete(x)
        if v is None:
            return
        bad = ~np.isfinite(v)
        bad = bad | ((v <= lo) if lo_open else (v < lo))
        bad = bad | ((v >= hi) if hi_open else (v > hi))
        if np.any(bad):
            lo_b = "(" if lo_open or not np.isfinite(lo) else "["
            hi_b = ")" if hi_open or not np.isfinite(hi) else "]"
            first = float(v.reshape(-1)[np.argmax(bad.reshape(-1))])
            raise ValueError(
                f"{name} must be in {lo_b}{lo}, {hi}{hi_b}{unit} and finite; got "
                f"{first!r}" + ("" if v.ndim == 0 else f" (in {name} of shape {v.shape})")
            )

    stiffness.check_shapes(config, kn, ks, mu)
    wall_kn, wall_ks, wall_mu = (
        stiffness.wall_default(kn) if wall_kn is None else wall_kn,
        stiffness.wall_default(ks) if wall_ks is None else wall_ks,
        stiffness.wall_default(mu) if wall_mu is None else wall_mu,
    )
    check("kn", kn, 0.0, lo_open=True, unit=" N/m")
    check("ks", ks, 0.0, lo_open=True, unit=" N/m")
    check("mu", mu, 0.0)
    check("damping", damping, 0.0, 1.0)
    check("beta_n", beta_n, 0.0)
    check("beta_s", beta_s, 0.0)
    check("gravity", gravity, unit=" m/s^2")
    check("dt", dt, 0.0, lo_open=True, unit=" s")
    check("wall_kn", wall_kn, 0.0, lo_open=True, unit=" N/m")
    check("wall_ks", wall_ks, 0.0, lo_open=True, unit=" N/m")
    check("wall_mu", wall_mu, 0.0)
    check("wall_velocity", wall_velocity, unit=" m/s")
    check("servo_stress", servo_stress, unit=" Pa")
    check("servo_length", servo_length, 0.0, lo_open=True, unit=" m")
    check("servo_gain", servo_gain, 0.0, 1.0, lo_open=True, hi_open=False)
    check("servo_vmax", servo_vmax, 0.0, lo_open=True, unit=" m/s")
    check("servo_contacts", servo_contacts, 1.0)
    params = Params(
        kn=arr(kn),
        ks=arr(ks),
        mu=arr(mu),
        damping=arr(damping),
        beta_n=arr(beta_n),
        beta_s=arr(beta_s),
        gravity=arr(gravity, (2,)),
        dt=arr(dt),
        wall_kn=arr(wall_kn, (W,)),
        wall_ks=arr(wall_ks, (W,)),
        wall_mu=arr(wall_mu, (W,)),
        wall_velocity=arr(0.0 if wall_velocity is None else wall_velocity, (W, 2)),
        servo_stress=arr(0.0 if servo_stress is None else servo_stress, (W,)),
        servo_length=arr(1.0 if servo_length is None else servo_length, (W,)),
        servo_gain=arr(servo_gain, (W,)),
        servo_vmax=arr(servo_vmax, (W,)),
        servo_contacts=arr(1.0 if servo_contacts is None else servo_contacts, (W,)),
    )
    check_params(config, params)
    return params
