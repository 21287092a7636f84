"""A small builder that turns numpy inputs into ``(Config, State, Params)`` (the scripting surface).

    from pembjax import dem
    sc = dem.Scene(positions, radii, density=7600.0)
    sc.add_wall((0, 0), (0.2, 0), kind="plane")             # floor, inside = left of p0->p1 = above
    config, state, params = sc.build(mu=0.7, dt=2e-5)
    result = dem.run(config, state, params, 10_000, progress=True)

Capacities (neighbour slots, cell occupancy) are measured on the initial packing and padded, so the
neighbour list is tight; the runner grows them if the packing densifies.
"""

from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np
from numpy.typing import ArrayLike

from pembjax.dem import engine, initial_state, stiffness
from pembjax.dem.types import FIXED, PLANE, SEGMENT, SERVO, VELOCITY, Config, Params, State, WallSpec
from pembjax.study import DAMPING, DENSITY, DT, GRAVITY, KN, KS, MU

_KINDS = {"segment": SEGMENT, "plane": PLANE}
_MODES = {"fixed": FIXED, "velocity": VELOCITY, "servo": SERVO}


class Scene:
    """Collects particles and walls; :meth:`build` validates and returns (config, state, params)."""

    def __init__(
        self,
        positions: ArrayLike,
        radii: ArrayLike,
        *,
        density: float = DENSITY,
        velocities: Optional[ArrayLike] = None,
        omegas: Optional[ArrayLike] = None,
    ) -> None:
        self.positions = np.asarray(positions, dtype=np.float64)
        self.radii = np.asarray(radii, dtype=np.float64)
        self.density = density
        self.velocities = velocities
        self.omegas = omegas
        self.walls: list[dict] = []

    def add_wall(
        self,
        p0: ArrayLike,
        p1: ArrayLike,
        *,
        kind: str = "segment",
        mode: str = "fixed",
        velocity: ArrayLike = (0.0, 0.0),
        kn: Optional[float] = None,
        ks: Optional[float] = None,
        mu: Optional[float] = None,
        servo_stress: float = 0.0,
        servo_length: float = 1.0,
        servo_length_walls: Optional[Sequence[int]] = None,
        name: str = "",
    ) -> int:
        """Add a wall from p0 to p1 [m]; its inward side (and servo direction) is the left of p0->p1.

        kind: "segment" or "plane"; mode: "fixed", "velocity" (moves with ``velocity`` [m/s]) or
        "servo" (holds ``servo_stress`` [Pa] x length, the length being ``servo_length`` [m] or the gap
        between the walls ``servo_length_walls=(a, b)``). kn/ks/mu default to the particle values.
        Returns the wall index.
        """
        if kind not in _KINDS:
            raise ValueError(f"wall kind must be one of {sorted(_KINDS)}; got {kind!r}")
        if mode not in _MODES:
            raise ValueError(f"wall mode must be one of {sorted(_MODES)}; got {mode!r}")
        if servo_length_walls is not None and mode != "servo":
            raise ValueError("servo_length_walls only applies to servo walls")
        self.walls.append(
            dict(
                p0=np.asarray(p0, float),
                p1=np.asarray(p1, float),
                kind=_KINDS[kind],
                mode=_MODES[mode],
                velocity=np.asarray(velocity, float),
                kn=kn,
                ks=ks,
                mu=mu,
                servo_stress=servo_stress,
                servo_length=servo_length,
                servo_length_walls=None if servo_length_walls is None else tuple(int(i) for i in servo_length_walls),
                name=name,
            )
        )
        return len(self.walls) - 1

    def build(
        self,
        *,
        kn: ArrayLike = KN,
        ks: ArrayLike = KS,
        mu: ArrayLike = MU,
        damping: float = DAMPING,
        gravity: Optional[ArrayLike] = (0.0, -GRAVITY),
        dt: float = DT,
        beta_n: float = 0.0,
        beta_s: float = 0.0,
        skin: Optional[float] = None,
        box: Optional[Tuple[float, float, float, float]] = None,
        rotation: bool = True,
        dashpots: Optional[bool] = None,
        local_damping: Optional[bool] = None,
        friction: bool = True,
        dtype: str = "float64",
        rebuild_every: int = 0,
        servo_gain: ArrayLike = 0.8,
        servo_vmax: ArrayLike = 0.1,
        nbr_capacity: Optional[int] = None,
        cell_capacity: Optional[int] = None,
        pair_capacity: Optional[int] = None,
        wall_capacity: Optional[int] = None,
        max_overlap: float = 0.05,
        damping_frame: Optional[Tuple[int, int, int, int]] = None,
        contact_dtype: Optional[str] = None,
    ) -> Tuple[Config, State, Params]:
        """Validate and build ``(Config, State, Params)``.

        gravity=None (or zeros) compiles no gravity; damping=0 compiles no local damping; dashpots are
        compiled in when beta_n or beta_s is non-zero; friction=False compiles the tangential forces
        out (mu and every wall's mu must then be 0). skin defaults to 0.25 x the mean diameter.
        damping_frame: None (PFC's local damping on the absolute velocity) or the indices (left, right,
        floor, top) of four plane walls: damping on the velocity relative to their affine field
        (:class:`pembjax.dem.types.Config`).
        contact_dtype: None, or "float32" for the mixed-precision mode of float64 (Config.contact_dtype).
        box defaults to the bounding box of particles and walls with a margin of one cell.
        """
        pos, rad = self.positions, self.radii
        n = len(rad)
        if n == 0:
            raise ValueError("a scene needs at least one particle")
        if rad.shape != (n,) or np.any(~np.isfinite(rad)) or np.any(rad <= 0):
            raise ValueError(f"radius must be > 0 m and finite for every particle, shape ({n},)")
        if pos.shape != (n, 2):
            raise ValueError(f"positions must have shape ({n}, 2); got {pos.shape}")
        if not np.all(np.isfinite(pos)):
            i = int(np.argmax(~np.all(np.isfinite(pos), axis=1)))
            raise ValueError(f"positions must be finite [m]; particle {i} is at {pos[i]}")
        for w, wall in enumerate(self.walls):
            if not (np.all(np.isfinite(wall["p0"])) and np.all(np.isfinite(wall["p1"]))):
                raise ValueError(f"wall {w}: p0 and p1 must be finite [m]; got {wall['p0']}, {wall['p1']}")
        if skin is None:
            skin = 0.5 * float(np.mean(rad))
        if not (np.isfinite(skin) and skin > 0):
            raise ValueError(f"skin must be > 0 m and finite; got {skin}")
        if box is not None:
            b = np.asarray(box, dtype=float)
            if b.shape != (4,) or not np.all(np.isfinite(b)) or b[0] >= b[1] or b[2] >= b[3]:
                raise ValueError(f"box must be (xlo, xhi, ylo, yhi) [m], finite, xlo < xhi and ylo < yhi; got {box}")

        cell = 2.0 * float(rad.max()) + skin
        if box is None:
            pts = [pos]
            pts += [np.stack([w["p0"], w["p1"]]) for w in self.walls if w["kind"] == SEGMENT]
            pts = np.concatenate(pts)
            lo, hi = pts.min(axis=0) - cell, pts.max(axis=0) + cell
            box = (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))
        has_gravity = gravity is not None and bool(np.any(np.asarray(gravity) != 0))
        if dashpots is None:
            dashpots = bool(np.any(np.asarray(beta_n) != 0) or np.any(np.asarray(beta_s) != 0))
        if local_damping is None:
            local_damping = bool(np.any(np.asarray(damping) != 0))
        uniform = stiffness.is_uniform(kn, ks, mu)
        walls = tuple(
            WallSpec(kind=w["kind"], mode=w["mode"], servo_length_walls=w["servo_length_walls"], name=w["name"])
            for w in self.walls
        )
        probe = Config(n=n, nbr_capacity=1, cell_capacity=1, box=box, cell_size=cell, skin=skin, walls=walls)
        K, C, P = measure_capacities(probe, pos, rad)
        Cw = measure_wall_capacity(probe, pos, rad, [(w["p0"], w["p1"]) for w in self.walls])
        config = Config(
            n=n,
            nbr_capacity=nbr_capacity or K,
            cell_capacity=cell_capacity or C,
            pair_capacity=pair_capacity or P,
            wall_capacity=wall_capacity or Cw,
            box=box,
            cell_size=cell,
            skin=skin,
            walls=walls,
            gravity=has_gravity,
            rotation=rotation,
            dashpots=dashpots,
            local_damping=local_damping,
            friction=friction,
            uniform_stiffness=uniform,
            rebuild_every=rebuild_every,
            dtype=dtype,
            damping_frame=damping_frame,
            contact_dtype=contact_dtype,
        )

        def wall_vals(key, default):
            return [default if w[key] is None else w[key] for w in self.walls]

        params = engine.make_params(
            config,
            kn=kn,
            ks=ks,
            mu=mu,
            damping=damping,
            beta_n=beta_n,
            beta_s=beta_s,
            gravity=(0.0, 0.0) if gravity is None else gravity,
            dt=dt,
            wall_kn=wall_vals("kn", kn if uniform else float(np.mean(kn))) if self.walls else None,
            wall_ks=wall_vals("ks", ks if uniform else float(np.mean(ks))) if self.walls else None,
            wall_mu=wall_vals("mu", mu if uniform else float(np.mean(mu))) if self.walls else None,
            wall_velocity=np.array([w["velocity"] for w in self.walls]).reshape(len(self.walls), 2),
            servo_stress=[w["servo_stress"] for w in self.walls] or None,
            servo_length=[w["servo_length"] for w in self.walls] or None,
            servo_gain=servo_gain,
            servo_vmax=servo_vmax,
        )
        state = initial_state.init_state(
            config,
            pos,
            rad,
            density=self.density,
            vel=self.velocities,
            omega=self.omegas,
            wall_p0=np.array([w["p0"] for w in self.walls]).reshape(-1, 2) if self.walls else None,
            wall_p1=np.array([w["p1"] for w in self.walls]).reshape(-1, 2) if self.walls else None,
            max_overlap=max_overlap,
        )
        return config, state, params


def measure_wall_capacity(config: Config, pos: ArrayLike, rad: ArrayLike, walls: Sequence, pad: float = 1.5) -> int:
    """Host estimate of the wall-candidate capacity (particles within radius + skin of one wall).

    The larger of ``pad`` x the most candidates of a wall now and one row of the smallest disks along the
    longest wall (a segment's length, or a plane's extent across the grid box), plus 16; ``n`` (every
    particle, no lists) when that is not well below n / 4, where lists would not pay.
    """
    n = len(rad)
    if not walls:
        return n
    xlo, xhi, ylo, yhi = config.box
    most, extent = 0, 0.0
    for (p0, p1), spec in zip(walls, config.walls):
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        e = p1 - p0
        L = float(np.linalg.norm(e))
        nw = np.array([-e[1], e[0]]) / L
        rel = pos - p0
        if spec.kind == PLANE:
            dist = rel @ nw
            corners = np.array([[xlo, ylo], [xhi, ylo], [xlo, yhi], [xhi, yhi]]) - p0
            along = corners @ (e / L)
            ext = float(along.max() - along.min())
        else:
            t = np.clip(rel @ e / (L * L), 0.0, 1.0)
            dist = np.linalg.norm(rel - t[:, None] * e, axis=1)
            ext = L + 2 * (float(rad.max()) + config.skin)
        most = max(most, int(np.sum(dist < rad + config.skin)))
        extent = max(extent, ext)
    cw = max(int(np.ceil(pad * most)), int(np.ceil(extent / (2 * float(rad.min()))))) + 16
    return cw if cw < n // 4 else n


def measure_capacities(
    config: Config, pos: ArrayLike, rad: ArrayLike, pad: float = 1.5, pair_pad: float = 1.1, pairs_dense: float = 3.0
) -> Tuple[int, int, int]:
    """Host estimate of (neighbour, cell, pair capacity) for a packing.

    Neighbour and cell capacities are padded by ``pad``; the pair capacity by ``pair_pad`` and never
    below ``pairs_dense`` pairs per disk (a dense 3/4/5 mm packing lists 2.7 per disk with a skin of
    half the mean radius), so that a dilute sample that settles rarely outgrows it.
    """
    xlo, xhi, ylo, yhi = config.box
    c = config.cell_size
    nx, ny = config.grid_shape
    cx = np.clip(np.floor((pos[:, 0] - xlo) / c).astype(int), 0, nx - 1)
    cy = np.clip(np.floor((pos[:, 1] - ylo) / c).astype(int), 0, ny - 1)
    occ = np.bincount(cx * ny + cy, minlength=nx * ny)
    cmax = int(occ.max())
    # neighbour counts via the same grid
    order = np.argsort(cx * ny + cy, kind="stable")
    buckets = {}
    for i in order:
        buckets.setdefault((cx[i], cy[i]), []).append(i)
    kmax = 0
    listed = 0
    for (a, b), members in buckets.items():
        cand = np.array([j for dx in (-1, 0, 1) for dy in (-1, 0, 1) for j in buckets.get((a + dx, b + dy), ())])
        mem = np.array(members)
        d = np.linalg.norm(pos[mem][:, None] - pos[cand][None], axis=-1)
        cut = rad[mem][:, None] + rad[cand][None] + config.skin
        cnt = np.sum((d < cut) & (mem[:, None] != cand[None]), axis=1)
        kmax = max(kmax, int(cnt.max()))
        listed += int(cnt.sum())
    # a dilute initial state may densify: never below what a dense packing of equal disks needs
    r_ratio = rad.max() / rad.min()
    k_dense = int(np.ceil(6 * r_ratio))
    K = max(int(np.ceil(pad * kmax)) + 1, k_dense, 4)
    C = max(int(np.ceil(pad * cmax)) + 1, 4)
    P = max(int(np.ceil(pair_pad * listed / 2)) + 16, int(np.ceil(pairs_dense * len(rad))), 1)
    return K, C, P
