"""Local (Cundall) damping laws of the step: F_d = -alpha |F| s(v) per degree of freedom.

The law is a static named choice of the :class:`~pembjax.dem.types.Config` (``damping_law``, with its
widths ``damping_v_eps`` / ``damping_w_eps``), read by :func:`pembjax.dem.engine.physics_step`, so every
step builder (``make_step``, ``make_advance``, ``make_batched_step``, ``start_from_synchronous``) and the
runner compose with it without further arguments (the way jax-md hands a ``force_fn`` to its
integrators, here by name so that the choice stays hashable and enters checkpoint keys):

* ``"sign"`` (default, PFC): s(v) = sign(v). The linearisation of this law has no dissipation (sign has
  zero derivative and the factor 1 -/+ alpha switches at every velocity reversal), so tangents of a
  quasi-static run grow exponentially (benchmarks/calibration.md);
* ``"tanh"``: s(v) = tanh(v / v_eps) for forces, tanh(omega / w_eps) for torques. Continuous; its
  linearisation holds a viscous term alpha |F| / v_eps near v = 0 (the calibration's smooth model).

``local_damping=False`` compiles no damping at all (``params.damping`` must then be 0, see
:func:`pembjax.dem.engine.check_params`).

A further law is one more name in :data:`pembjax.dem.types.DAMPING_LAWS` and one branch of
:func:`direction`. Other per-step choices plug in the same way: e.g. a reduced-precision mode
(contact forces in float32 while positions and velocities stay float64) would be a Config field such as
``force_dtype`` read by the force kernels the way ``damping_law`` is read here, defaulting to
``Config.dtype`` so that existing programs stay bit for bit.
"""

from __future__ import annotations

from typing import Tuple

import jax
import jax.numpy as jnp

from pembjax.dem.types import Config, Params, State
from pembjax.dem.walls import affine_velocity


def direction(config: Config, x: jax.Array, width: float) -> jax.Array:
    """The direction factor s(x) of the Config's damping law: sign(x), or tanh(x / width)."""
    if config.damping_law == "tanh":
        return jnp.tanh(x / width)
    return jnp.sign(x)


def damped(
    config: Config, params: Params, state: State, force: jax.Array, torque: jax.Array
) -> Tuple[jax.Array, jax.Array]:
    """``(force, torque)`` with the local damping of the Config added (unchanged without local damping;
    the torque only with rotation). Evaluated at the half-step velocities ``state.vel``/``omega``; with
    ``Config.damping_frame`` the force's law sees the velocity relative to the walls' affine field
    (:func:`pembjax.dem.walls.affine_velocity`), the torque's the absolute spin."""
    if not config.local_damping:
        return force, torque
    v_d = state.vel  # PFC: damping opposes the absolute velocity
    if config.damping_frame is not None:  # ... or the velocity relative to the walls' affine field
        v_d = state.vel - affine_velocity(config.damping_frame, state.pos, state.wall_p0, state.wall_vel)
    f_tot = force - params.damping * jnp.abs(force) * direction(config, v_d, config.damping_v_eps)
    t_tot = torque
    if config.rotation:
        t_tot = torque - params.damping * jnp.abs(torque) * direction(config, state.omega, config.damping_w_eps)
    return f_tot, t_tot
