"""Pour scene: polydisperse disks released from a loose jittered lattice into a box under gravity."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from pembjax import dem
from pembjax.study import DAMPING, DENSITY, DT, KN, KS, MU, polydisperse_radii

if TYPE_CHECKING:
    from pembjax.dem.types import Config, Params, State


def pour_scene(
    n: int = 2000,
    width: float = 0.2,
    *,
    seed: int = 0,
    mu: float = MU,
    kn: float = KN,
    ks: float = KS,
    damping: float = DAMPING,
    dt: float = DT,
    density: float = DENSITY,
    dtype: str = "float64",
) -> tuple[Config, State, Params]:
    """A box of width ``width`` [m] (floor and two side walls, particle stiffness and friction) and
    ``n`` disks of the study's 3/4/5 mm mix on a jittered lattice above the floor, at rest.

    Returns ``(config, state, params)``; gravity -9.81 m/s^2, Table 1 contact parameters by default.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1; got {n}")
    if width <= 0.02:
        raise ValueError(f"width must be > 0.02 m; got {width}")
    rng = np.random.default_rng(seed)
    r = polydisperse_radii(n, seed=seed)
    a = 2 * r.max() * 1.2
    per_row = int((width - a) // a)
    rows = -(-n // per_row)
    ix = np.arange(n) % per_row
    iy = np.arange(n) // per_row
    x = a * (0.75 + ix + 0.25 * (iy % 2)) + rng.uniform(-0.08, 0.08, n) * a
    y = a * (0.75 + iy) + rng.uniform(-0.08, 0.08, n) * a
    pos = np.c_[x, y]
    height = a * (rows + 2)
    sc = dem.Scene(pos, r, density=density)
    sc.add_wall((0.0, 0.0), (width, 0.0), kind="plane", name="floor")
    sc.add_wall((width, 0.0), (width, height), kind="plane", name="right")
    sc.add_wall((0.0, height), (0.0, 0.0), kind="plane", name="left")
    box = (-0.01, width + 0.01, -0.01, height + 0.02)
    return sc.build(kn=kn, ks=ks, mu=mu, damping=damping, dt=dt, gravity=(0.0, -9.81), box=box, dtype=dtype)
