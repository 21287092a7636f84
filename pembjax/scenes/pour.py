"""Pour scene: polydisperse disks released from a loose jittered lattice into a box under gravity."""
from __future__ import annotations

import numpy as np

from pembjax import dem

STUDY_DIAMETERS = (0.003, 0.004, 0.005)  # m, the study's fill (1:1:1 by area)


def polydisperse_radii(n: int, diameters=STUDY_DIAMETERS, area_fractions=None, seed: int = 0):
    """``n`` radii [m] drawn so that each diameter class holds the given share of the solid *area*.

    Equal area shares (the study's 1:1:1 "by volume" in 2D) mean number fractions proportional to
    1 / d^2. The counts are rounded deterministically and shuffled with ``seed``.
    """
    d = np.asarray(diameters, dtype=float)
    if np.any(d <= 0):
        raise ValueError(f"diameters must be > 0 m; got {diameters}")
    a = np.full(len(d), 1.0 / len(d)) if area_fractions is None else np.asarray(area_fractions, float)
    if a.shape != d.shape or np.any(a < 0) or not np.isclose(a.sum(), 1.0):
        raise ValueError("area_fractions must be non-negative, one per diameter, summing to 1")
    w = a / d ** 2
    frac = w / w.sum()
    counts = np.floor(frac * n).astype(int)
    rest = n - counts.sum()
    order = np.argsort(-(frac * n - counts))
    counts[order[:rest]] += 1
    r = np.repeat(d / 2, counts)
    np.random.default_rng(seed).shuffle(r)
    return r


def pour_scene(n: int = 2000, width: float = 0.2, *, seed: int = 0, mu: float = 0.7, kn: float = 2.25e7,
               ks: float = 1.5e7, damping: float = 0.7, dt: float = 2.1e-5, density: float = 7600.0,
               dtype: str = "float64"):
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
    return sc.build(kn=kn, ks=ks, mu=mu, damping=damping, dt=dt, gravity=(0.0, -9.81), box=box,
                    dtype=dtype)
