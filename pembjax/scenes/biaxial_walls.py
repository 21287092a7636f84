"""The four walls of the biaxial test (:mod:`pembjax.scenes.biaxial`) and the engine's scene of one phase.

Walls numbered :data:`FLOOR`, :data:`RIGHT`, :data:`TOP`, :data:`LEFT` (plane walls, no gravity):
:func:`build_phase` gives the ``(config, state, params)`` of one sample in the consolidation or the shear
phase, with the local damping's frame (:data:`DAMPING_FRAMES`); :func:`stack_members` stacks copies on a
batch axis; :func:`observe_walls` records the walls' positions and forces of a state and
:func:`wall_stresses` turns those records into sigma_1, sigma_3 and the sample's current size (unit
thickness, compression positive). Used by :func:`pembjax.scenes.biaxial.biaxial_test` and by the
calibration's forward model (:mod:`pembjax.calibrate.forward`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp

from pembjax import dem

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from pembjax.dem.types import Config, Params, State

FLOOR, RIGHT, TOP, LEFT = 0, 1, 2, 3


def _walls(scene, width, height, phase):
    servo_side = dict(kind="plane", mode="servo", servo_length_walls=(TOP, FLOOR))
    scene.add_wall((0.0, 0.0), (width, 0.0), kind="plane", name="floor")
    scene.add_wall((width, 0.0), (width, height), name="right", **servo_side)
    if phase == "consolidate":
        scene.add_wall(
            (width, height), (0.0, height), kind="plane", mode="servo", servo_length_walls=(RIGHT, LEFT), name="top"
        )
    else:
        scene.add_wall((width, height), (0.0, height), kind="plane", mode="velocity", name="top")
    scene.add_wall((0.0, height), (0.0, 0.0), name="left", **servo_side)


DAMPING_FRAMES = {"affine": (LEFT, RIGHT, FLOOR, TOP), "absolute": None}


def build_phase(
    pos: ArrayLike,
    radii: ArrayLike,
    width: float,
    height: float,
    phase: str,
    *,
    kn: float,
    ks: float,
    mu: float,
    wall_mu: float,
    density: float,
    damping: float,
    dt: float,
    box: tuple,
    servo_vmax: float,
    nbr_capacity: int | None = None,
    cell_capacity: int | None = None,
    pair_capacity: int | None = None,
    wall_capacity: int | None = None,
    damping_frame: str = "absolute",
    contact_dtype: str | None = None,
) -> tuple[Config, State, Params]:
    """The engine's ``(config, state, params)`` of one sample in one phase of the biaxial test.

    ``pos`` (N, 2), ``radii`` (N,) [m] fill 0 <= x <= width, 0 <= y <= height; ``phase`` is
    ``"consolidate"`` (top platen a servo wall) or ``"shear"`` (top platen at a prescribed velocity);
    walls numbered :data:`FLOOR`, :data:`RIGHT`, :data:`TOP`, :data:`LEFT`, no gravity. kn, ks [N/m], mu,
    wall_mu [-], density [kg/m^3], damping [-], dt [s], box (x0, x1, y0, y1) [m], servo_vmax [m/s]; the
    capacities default to the engine's estimate (give them to share one config between samples/phases).
    damping_frame: ``"absolute"`` (PFC's local damping on the absolute velocity; the default here, which
    the calibration's forward model uses) or ``"affine"`` (on the velocity relative to the four walls'
    affine field, :data:`DAMPING_FRAMES`; :func:`pembjax.scenes.biaxial.biaxial_test`'s default).
    contact_dtype: None (float64 throughout) or ``"float32"``, the mixed-precision mode
    (:class:`pembjax.dem.types.Config`).
    """
    if phase not in ("consolidate", "shear"):
        raise ValueError(f"phase must be 'consolidate' or 'shear'; got {phase!r}")
    if damping_frame not in DAMPING_FRAMES:
        raise ValueError(f"damping_frame must be one of {sorted(DAMPING_FRAMES)}; got {damping_frame!r}")
    sc = dem.Scene(pos, radii, density=density)
    _walls(sc, width, height, phase)
    return sc.build(
        kn=kn,
        ks=ks,
        mu=mu,
        damping=damping,
        gravity=None,
        dt=dt,
        box=box,
        servo_vmax=servo_vmax,
        nbr_capacity=nbr_capacity,
        cell_capacity=cell_capacity,
        pair_capacity=pair_capacity,
        wall_capacity=wall_capacity,
        max_overlap=0.5,
        damping_frame=DAMPING_FRAMES[damping_frame],
        contact_dtype=contact_dtype,
    )


def stack_members(tree: Any, n: int) -> Any:
    """``n`` copies of a pytree (a State or Params) stacked on a new leading batch axis."""
    return jax.tree_util.tree_map(lambda x: jnp.stack([x] * n), tree)


def observe_walls(s: State) -> dict:
    """The record of one (unbatched) state: wall positions ``top``, ``floor`` (y), ``right``, ``left`` (x)
    [m] and the compressive wall forces ``f_top``, ``f_floor``, ``f_right``, ``f_left`` [N/m] (unit
    thickness, compression positive). Traceable (an ``observe`` for :func:`pembjax.dem.run`; vmap it for a
    batch)."""
    return dict(
        top=s.wall_p0[TOP, 1],
        floor=s.wall_p0[FLOOR, 1],
        right=s.wall_p0[RIGHT, 0],
        left=s.wall_p0[LEFT, 0],
        f_top=s.wall_force[TOP, 1],
        f_floor=-s.wall_force[FLOOR, 1],
        f_right=s.wall_force[RIGHT, 0],
        f_left=-s.wall_force[LEFT, 0],
    )


def wall_stresses(rec: dict) -> tuple[Any, Any, Any, Any]:
    """``(sigma_1, sigma_3, width, height)`` from records of :func:`observe_walls` (any shape, numpy or
    jax): sigma_1 = F_top / width, sigma_3 = mean side force / height [Pa], compression positive; width,
    height [m] the current gaps between the walls."""
    w = rec["right"] - rec["left"]
    h = rec["top"] - rec["floor"]
    s1 = rec["f_top"] / w
    s3 = 0.5 * (rec["f_right"] + rec["f_left"]) / h
    return s1, s3, w, h
