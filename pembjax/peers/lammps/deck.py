"""Input deck of a LAMMPS run (:mod:`pembjax.peers.lammps`): the checks of the inputs (a ValueError
naming the parameter), the walls, the default box, the data file (``data.pembjax``) and the input
script (``in.pembjax``). numpy only. Units SI (m, kg/m^3, N/m, s).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

FMT = "%.17g"  #: float format of the dumps LAMMPS writes (round-trips float64)
ZSLAB = 0.001  #: half thickness of the thin periodic z slab [m] (as in shared/peers/lammps/in.bench)


def as_float(name: str, value: Any) -> float:
    """``value`` as a finite float, or ValueError naming ``name``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not np.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


def validate(
    positions: ArrayLike,
    radii: ArrayLike,
    density: float,
    velocities: ArrayLike | None,
    omegas: ArrayLike | None,
    kn: float,
    kt: float,
    mu: float,
    dt: float,
    n_steps: int,
    gravity: float,
    gamma_n: float,
    gamma_t: float | None,
) -> tuple:
    """The checked inputs of :func:`pembjax.peers.lammps.run_lammps` as float64 arrays and floats:
    ``(pos, rad, rho, vel, om, kn, kt, mu, dt, n_steps, gravity, gamma_n, gamma_t)``; ValueError names a
    bad one."""
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 1:
        raise ValueError(f"positions must have shape (N, 2) with N >= 1, got {pos.shape}")
    n = pos.shape[0]
    if not np.all(np.isfinite(pos)):
        raise ValueError("positions must be finite")
    rad = np.asarray(radii, dtype=np.float64)
    if rad.shape != (n,):
        raise ValueError(f"radii must have shape ({n},), got {rad.shape}")
    if not np.all(np.isfinite(rad)) or np.any(rad <= 0):
        raise ValueError("radii must be finite and > 0 (negative or zero radius given)")
    rho = as_float("density", density)
    if rho <= 0:
        raise ValueError(f"density must be > 0, got {rho}")
    vel = np.zeros((n, 2)) if velocities is None else np.asarray(velocities, dtype=np.float64)
    if vel.shape != (n, 2) or not np.all(np.isfinite(vel)):
        raise ValueError(f"velocities must be finite with shape ({n}, 2), got {vel.shape}")
    om = np.zeros(n) if omegas is None else np.asarray(omegas, dtype=np.float64)
    if om.shape != (n,) or not np.all(np.isfinite(om)):
        raise ValueError(f"omegas must be finite with shape ({n},), got {om.shape}")
    kn = as_float("kn_contact", kn)
    if kn <= 0:
        raise ValueError(f"kn_contact must be > 0, got {kn}")
    kt = as_float("kt_contact", kt)
    if kt < 0:
        raise ValueError(f"kt_contact must be >= 0, got {kt}")
    mu = as_float("mu", mu)
    if mu < 0 or mu > 10000.0:
        raise ValueError(f"mu must be in [0, 1e4] (LAMMPS limit), got {mu}")
    dt = as_float("dt", dt)
    if dt <= 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    if int(n_steps) != n_steps or n_steps < 0:
        raise ValueError(f"n_steps must be a non-negative integer, got {n_steps!r}")
    g = as_float("gravity", gravity)
    if g < 0:
        raise ValueError(f"gravity is a magnitude along -y and must be >= 0, got {g}")
    gn = as_float("gamma_n", gamma_n)
    if gn < 0:
        raise ValueError(f"gamma_n must be >= 0, got {gn}")
    if gamma_t is not None:
        gamma_t = as_float("gamma_t", gamma_t)
        if gamma_t < 0:
            raise ValueError(f"gamma_t must be >= 0 or None, got {gamma_t}")
    return pos, rad, rho, vel, om, kn, kt, mu, dt, int(n_steps), g, gn, gamma_t


#: wall styles and the axis each one is normal to
#: the wall styles and the axis each one is normal to
WALL_KEYS = {"xplane": 0, "yplane": 1}


def validate_walls(walls: Mapping | None) -> list:
    """``walls`` (a dict ``{'xplane': (lo, hi), 'yplane': (lo, None)}`` [m], or None) as a list of
    ``(style, lo, hi)``; ValueError names a bad entry."""
    out = []
    if not walls:
        return out
    if not isinstance(walls, Mapping):
        raise ValueError("walls must be a dict like {'xplane': (lo, hi), 'yplane': (lo, None)}")
    for key, lohi in walls.items():
        if key not in WALL_KEYS:
            raise ValueError(f"walls: unknown wall style {key!r} (supported: xplane, yplane)")
        try:
            lo, hi = lohi
        except (TypeError, ValueError):
            raise ValueError(f"walls[{key!r}] must be a (lo, hi) pair, None for no plane") from None
        lo = None if lo is None else as_float(f"walls[{key!r}] lo", lo)
        hi = None if hi is None else as_float(f"walls[{key!r}] hi", hi)
        if lo is None and hi is None:
            raise ValueError(f"walls[{key!r}]: lo and hi cannot both be None")
        if lo is not None and hi is not None and not lo < hi:
            raise ValueError(f"walls[{key!r}]: need lo < hi, got {lo}, {hi}")
        out.append((key, lo, hi))
    return out


def default_box(pos: np.ndarray, rad: np.ndarray, walls: list) -> tuple:
    """``(xlo, xhi, ylo, yhi)`` [m]: the disks' and walls' bounding box padded by 2 r_max + 1 mm."""
    rmax = float(rad.max())
    lo = (pos - rad[:, None]).min(axis=0)
    hi = (pos + rad[:, None]).max(axis=0)
    for key, wlo, whi in walls:
        ax = WALL_KEYS[key]
        if wlo is not None:
            lo[ax] = min(lo[ax], wlo)
            hi[ax] = max(hi[ax], wlo)
        if whi is not None:
            lo[ax] = min(lo[ax], whi)
            hi[ax] = max(hi[ax], whi)
    pad = 2.0 * rmax + 0.001
    return (float(lo[0] - pad), float(hi[0] + pad), float(lo[1] - pad), float(hi[1] + pad))


def write_data(
    path: str | Path, pos: np.ndarray, rad: np.ndarray, rho: float, vel: np.ndarray, om: np.ndarray, box: tuple
) -> None:
    """The LAMMPS data file (atom_style sphere, ids 1..N in input order, velocities) at ``path``."""
    n = len(rad)
    lines = [
        "LAMMPS data file written by pembjax.peers.lammps (atom_style sphere, dimension 2)",
        "",
        f"{n} atoms",
        "1 atom types",
        "",
        f"{box[0]:.17g} {box[1]:.17g} xlo xhi",
        f"{box[2]:.17g} {box[3]:.17g} ylo yhi",
        f"{-ZSLAB:.17g} {ZSLAB:.17g} zlo zhi",
        "",
        # density column: LAMMPS 2021 turns it into 4/3 pi r^3 rho even in 2D; the disk mass is
        # reset by 'set group all density/disc' in the input script.
        "Atoms # sphere",
        "",
    ]
    diam = 2.0 * rad  # exact in binary: radius = 0.5 * diameter is recovered bit for bit
    for i in range(n):
        lines.append(f"{i + 1} 1 {diam[i]:.17g} {rho:.17g} {pos[i, 0]:.17g} {pos[i, 1]:.17g} 0")
    lines += ["", "Velocities", ""]
    for i in range(n):
        lines.append(f"{i + 1} {vel[i, 0]:.17g} {vel[i, 1]:.17g} 0 0 0 {om[i]:.17g}")
    Path(path).write_text("\n".join(lines) + "\n")


def num(v: float | None) -> str:
    """``NULL`` for None, else the float with 17 significant digits."""
    return "NULL" if v is None else f"{v:.17g}"


def input_script(
    *,
    rho: float,
    kn: float,
    kt: float,
    mu: float,
    dt: float,
    n_steps: int,
    gravity: float,
    walls: list,
    gamma_n: float,
    gamma_t: float | None,
    dampflag: int | bool,
    box_given: bool,
    dump_every: int,
    timing_only: bool,
    skin: float,
    atom_sort: bool,
    thermo_every: int,
) -> str:
    """The text of the LAMMPS input script (the physics of shared/peers/lammps/in.bench)."""
    gran = f"{kn:.17g} {kt:.17g} {gamma_n:.17g} {num(gamma_t)} {mu:.17g} {int(dampflag)}"
    bnd = "f f p" if box_given else "fm fm p"
    s = [
        "# written by pembjax.peers.lammps (same physics as shared/peers/lammps/in.bench)",
        "units           si",
        "dimension       2",
        "atom_style      sphere",
        f"boundary        {bnd}",
        "newton          off",
        "comm_modify     vel yes",
        "read_data       data.pembjax",
        # mass = rho*pi*r^2 (unit thickness); data-file density is a 3D density in this LAMMPS
        f"set             group all density/disc {rho:.17g}",
    ]
    if not atom_sort:
        s.append("atom_modify     sort 0 0.0")
    s += [
        f"neighbor        {skin:.17g} bin",
        "neigh_modify    delay 0 every 1 check yes",
        f"timestep        {dt:.17g}",
        f"pair_style      gran/hooke/history {gran}",
        "pair_coeff      * *",
        "fix             nve all nve/sphere disc",
    ]
    if gravity > 0:
        s.append(f"fix             grav all gravity {gravity:.17g} vector 0 -1 0")
    for k, (key, lo, hi) in enumerate(walls):
        s.append(f"fix             w{k} all wall/gran hooke/history {gran} {key} {num(lo)} {num(hi)}")
    s.append("fix             e2d all enforce2d")
    if timing_only:
        s += ["thermo_style    custom step atoms", f"thermo          {max(int(thermo_every), 0)}"]
    else:
        s += [
            "thermo_style    custom step atoms ke",
            f"thermo          {max(int(thermo_every), 0)}",
            "thermo_modify   norm no",
        ]
    if dump_every and not timing_only:
        s += [
            f"dump            traj all custom {int(dump_every)} traj.dump id x y vx vy omegaz",
            f"dump_modify     traj format float {FMT} sort id",
        ]
    s.append(f"run             {int(n_steps)}")
    if not timing_only:
        s.append(
            "write_dump      all custom final.dump id mass radius x y vx vy omegaz fx fy tqz "
            f"modify format float {FMT} sort id"
        )
    return "\n".join(s) + "\n"
