"""What a saved frame holds: per-particle, per-wall and per-contact arrays of one state (host numpy, SI).

Both writers (:mod:`~pembjax.output.vtk`, :mod:`~pembjax.output.lammps_dump`) write these arrays; the
tests compare the files with them. Vectors are 2D here; the writers add z = 0.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from pembjax.dem.types import State


def _per_slot(state):
    """Per-pair normal forces seen from every slot of the full neighbour list, (K,N) (0 for empty slots)."""
    fn = np.concatenate([np.asarray(state.fn, dtype=np.float64), [0.0]])
    return fn[np.asarray(state.pair_slot)]


def particle_fields(state: State, reference: ArrayLike | None = None) -> dict:
    """Per-particle arrays of one (unbatched) state.

    Keys: ``id`` (0-based index), ``pos`` (N,2) [m], ``radius`` (N,) [m], ``velocity`` (N,2) [m/s] and
    ``omega`` (N,) [rad/s] (the state's half-step values, t - dt/2), ``force`` (N,2) [N] (resultant of
    the last step), ``displacement`` (N,2) [m] (pos - reference; zero without a reference),
    ``fn_sum`` (N,) [N] (sum of the normal-force magnitudes of the particle's contacts with particles
    and walls, the quantity the packing PNGs are coloured by), ``coordination`` (N,) (contacts with
    particles and walls).
    """
    pos = np.asarray(state.pos, dtype=np.float64)
    n = pos.shape[0]
    fn = _per_slot(state)  # (K,N): each contact seen from both particles
    wall_fn = np.asarray(state.wall_fn, dtype=np.float64).reshape(n, -1)
    touch = fn > 0
    fn_sum = fn.sum(axis=0) + wall_fn.sum(axis=1)
    coord = touch.sum(axis=0) + (wall_fn > 0).sum(axis=1)
    if reference is None:
        disp = np.zeros_like(pos)
    else:
        ref = np.asarray(reference, dtype=np.float64)
        if ref.shape != pos.shape:
            raise ValueError(f"reference positions have shape {ref.shape}, the state {pos.shape}")
        disp = pos - ref
    return dict(
        id=np.arange(n, dtype=np.int64),
        pos=pos,
        radius=np.asarray(state.radius, dtype=np.float64),
        velocity=np.asarray(state.vel, dtype=np.float64),
        omega=np.asarray(state.omega, dtype=np.float64),
        force=np.asarray(state.force, dtype=np.float64),
        displacement=disp,
        fn_sum=fn_sum,
        coordination=coord.astype(np.int64),
    )


def wall_fields(state: State) -> dict:
    """Per-wall arrays: ``p0``, ``p1`` (W,2) [m] (end points; a plane is drawn as its segment p0 -> p1),
    ``id`` (W,), ``force`` (W,2) [N] (exerted by the particles on the wall), ``velocity`` (W,2) [m/s]."""
    p0 = np.asarray(state.wall_p0, dtype=np.float64).reshape(-1, 2)
    return dict(
        id=np.arange(p0.shape[0], dtype=np.int64),
        p0=p0,
        p1=np.asarray(state.wall_p1, dtype=np.float64).reshape(-1, 2),
        force=np.asarray(state.wall_force, dtype=np.float64).reshape(-1, 2),
        velocity=np.asarray(state.wall_vel, dtype=np.float64).reshape(-1, 2),
    )


def contact_fields(state: State) -> dict:
    """Particle-particle contacts with a normal force > 0, each pair once (i < j), in the order of
    particle i then j (the pair list's order): ``i``, ``j`` (C,), ``fn`` (C,) [N] normal force, ``shear`` (C,)
    [m] tangential spring displacement (the stored contact history)."""
    n = int(np.asarray(state.pos).shape[0])
    pairs = np.asarray(state.pairs)
    fn = np.asarray(state.fn, dtype=np.float64)
    keep = np.flatnonzero((pairs[0] < n) & (fn > 0))
    return dict(
        i=pairs[0, keep].astype(np.int64),
        j=pairs[1, keep].astype(np.int64),
        fn=fn[keep],
        shear=np.asarray(state.shear, dtype=np.float64)[keep],
    )
