"""Run the pembjax 2D disk physics in LAMMPS (peer engine for cross-checks and throughput ratios).

numpy only (no JAX). The physics is the one of ``shared/peers/lammps/in.bench``: ``units si``,
``dimension 2``, ``atom_style sphere``, ``pair_style gran/hooke/history``, ``fix nve/sphere disc``,
``fix enforce2d``, ``fix wall/gran hooke/history`` planes, optional ``fix gravity``.

Conventions of the LAMMPS build this was written against (Debian ``lmp``, 29 Sep 2021 - Update 2),
read from its sources and checked by ``tests/test_peers_lammps.py`` where they are observable:

* **Mass in 2D.** The ``density`` column of a ``read_data`` Atoms section (atom_style sphere) is
  always turned into ``4/3 pi r^3 rho`` -- also with ``dimension 2``. The unit-thickness disk mass
  ``rho pi r^2`` is obtained with ``set group all density/disc rho`` after ``read_data`` (it computes
  ``MY_PI*r*r*rho``, left to right, bit-identical to ``np.pi * r * r * rho``). Moment of inertia from
  ``fix nve/sphere disc``: ``I = 0.5 m r^2``.
* **Velocity Verlet and which velocity the contact law sees.** Each step: ``v += dt/2 F/m``,
  ``x += dt v``, ``w += dt/2 T/I`` (initial_integrate), then forces at ``x(n+1)`` with the
  **half-step** velocities ``v(n+1/2)``, ``w(n+1/2)``, then ``v += dt/2 F/m``, ``w += dt/2 T/I``.
  Damping and the tangential-spring increment therefore use half-step velocities.
  The force evaluation in ``run``'s set-up (before step 1) uses ``x(0), v(0), w(0)`` and does **not**
  increment the shear history (``update->setupflag``); all histories start at zero for a fresh run.
* **gran/hooke/history pair (i, j), del = x_i - x_j, r = |del|, contact iff r^2 < (R_i + R_j)^2.**
  ``meff = m_i m_j / (m_i + m_j)``; normal: ``F_n = [kn (R_i+R_j - r) - meff gamma_n (v_ij . del)/r] del/r``
  (no clamping of attractive damping force in this build). Relative tangential velocity at the
  contact, lever arms = the full radii (not ``R - overlap/2``):
  ``vtr = vt - del x (R_i w_i + R_j w_j)/r``. History: ``s += vtr dt`` *then* ``s -= (s.del) del/r^2``,
  i.e. the old spring is **projected** onto the current tangent plane (its length is not preserved, no
  rotation); ``vtr`` is already tangential, so ``s_new = P(n_new) s_old + vtr dt``.
  ``F_t = -(kt s + meff gamma_t vtr)``; if ``|F_t| > mu |kn overlap - meff gamma_n v_n|`` (note: the
  Coulomb limit uses the *damped* normal force, absolute value) then
  ``s = (fn/fs)(s + meff gamma_t vtr/kt) - meff gamma_t vtr/kt`` and ``F_t *= fn/fs`` (if the history
  magnitude before projection was 0, F_t = 0). Torque on i: ``-R_i (del/r) x F_t``; on j:
  ``-R_j (del/r) x F_t``. ``gamma_t = NULL`` means ``gamma_t = gamma_n / 2``; ``dampflag = 0`` sets
  ``gamma_t = 0`` (tangential *viscous* damping off; it has nothing to do with the normal damping);
  ``kt = NULL`` means ``kt = 2/7 kn``. kn, kt are the **contact** stiffnesses [N/m] (no series
  combination of particle stiffnesses).
* **fix wall/gran hooke/history** uses the same formulas with ``meff = m_i`` (particle mass, wall
  infinitely heavy), ``del`` = signed distance vector wall -> centre, overlap ``R_i - |del|``, lever arm
  ``R_i``; contact iff ``|del|^2 <= R_i^2`` (inclusive, the pair test is strict). An ``xplane lo hi``
  fix lets each particle interact only with the *nearer* of its two planes. One fix is created per
  wall entry, so a disk in a corner feels both the x and the y wall. Same kn, kt, gamma, mu as the
  pair; history is not updated during set-up either.
* Atoms are re-sorted in memory every 1000 steps by default (``atom_modify sort``), which changes the
  order of force summation (ulp-level differences); ``atom_sort=False`` switches that off.
* This build has no OPENMP package: ``threads`` only sets ``OMP_NUM_THREADS``; runs are single-core.
"""
from __future__ import annotations

import dataclasses
import os
import re
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Mapping, Optional

import numpy as np

from pembjax.study import DT, GRAVITY, KN, KS, MU

__all__ = ["LammpsResult", "lammps_available", "lammps_binary", "run_lammps", "benchmark_lammps",
           "read_dump"]

_FMT = "%.17g"
_ZSLAB = 0.001  # thin periodic z slab (as in shared/peers/lammps/in.bench)


def lammps_binary() -> Optional[str]:
    """Path of the LAMMPS binary: ``$PEMBJAX_LMP`` if set, else ``lmp`` on PATH (None if neither)."""
    env = os.environ.get("PEMBJAX_LMP")
    if env:
        return shutil.which(env) or (env if os.path.isfile(env) and os.access(env, os.X_OK) else None)
    return shutil.which("lmp")


def lammps_available() -> bool:
    """Whether a LAMMPS binary can be found (``$PEMBJAX_LMP`` overrides ``lmp`` on PATH)."""
    return lammps_binary() is not None


@dataclasses.dataclass
class LammpsResult:
    """Final state of a LAMMPS run, arrays in the input order (atom ids 1..N)."""

    positions: np.ndarray          # (N, 2) [m]
    velocities: np.ndarray         # (N, 2) [m/s]
    omegas: np.ndarray             # (N,) [rad/s], z component
    loop_time_s: float             # LAMMPS "Loop time of X on ..." of the run
    n_steps: int
    n_atoms: int
    particle_steps_per_s: float    # n_atoms * n_steps / loop_time_s
    log_text: str
    masses: Optional[np.ndarray] = None    # (N,) [kg] as LAMMPS holds them
    forces: Optional[np.ndarray] = None    # (N, 2) [N] last force evaluation (at x(n), v(n-1/2))
    torques: Optional[np.ndarray] = None   # (N,) [N m] idem, z component
    trajectory: Optional[dict] = None      # dump_every > 0: steps (F,), positions (F,N,2), velocities, omegas
    input_script: str = ""
    workdir: Optional[str] = None          # kept only with keep_files=True


# ----------------------------------------------------------------------------------------------------
# input validation and file writing


def _as_float(name, value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not np.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


def _validate(positions, radii, density, velocities, omegas, kn, kt, mu, dt, n_steps, gravity, gamma_n,
              gamma_t):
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
    rho = _as_float("density", density)
    if rho <= 0:
        raise ValueError(f"density must be > 0, got {rho}")
    vel = np.zeros((n, 2)) if velocities is None else np.asarray(velocities, dtype=np.float64)
    if vel.shape != (n, 2) or not np.all(np.isfinite(vel)):
        raise ValueError(f"velocities must be finite with shape ({n}, 2), got {vel.shape}")
    om = np.zeros(n) if omegas is None else np.asarray(omegas, dtype=np.float64)
    if om.shape != (n,) or not np.all(np.isfinite(om)):
        raise ValueError(f"omegas must be finite with shape ({n},), got {om.shape}")
    kn = _as_float("kn_contact", kn)
    if kn <= 0:
        raise ValueError(f"kn_contact must be > 0, got {kn}")
    kt = _as_float("kt_contact", kt)
    if kt < 0:
        raise ValueError(f"kt_contact must be >= 0, got {kt}")
    mu = _as_float("mu", mu)
    if mu < 0 or mu > 10000.0:
        raise ValueError(f"mu must be in [0, 1e4] (LAMMPS limit), got {mu}")
    dt = _as_float("dt", dt)
    if dt <= 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    if int(n_steps) != n_steps or n_steps < 0:
        raise ValueError(f"n_steps must be a non-negative integer, got {n_steps!r}")
    g = _as_float("gravity", gravity)
    if g < 0:
        raise ValueError(f"gravity is a magnitude along -y and must be >= 0, got {g}")
    gn = _as_float("gamma_n", gamma_n)
    if gn < 0:
        raise ValueError(f"gamma_n must be >= 0, got {gn}")
    if gamma_t is not None:
        gamma_t = _as_float("gamma_t", gamma_t)
        if gamma_t < 0:
            raise ValueError(f"gamma_t must be >= 0 or None, got {gamma_t}")
    return pos, rad, rho, vel, om, kn, kt, mu, dt, int(n_steps), g, gn, gamma_t


_WALL_KEYS = {"xplane": 0, "yplane": 1}


def _validate_walls(walls):
    out = []
    if not walls:
        return out
    if not isinstance(walls, Mapping):
        raise ValueError("walls must be a dict like {'xplane': (lo, hi), 'yplane': (lo, None)}")
    for key, lohi in walls.items():
        if key not in _WALL_KEYS:
            raise ValueError(f"walls: unknown wall style {key!r} (supported: xplane, yplane)")
        try:
            lo, hi = lohi
        except (TypeError, ValueError):
            raise ValueError(f"walls[{key!r}] must be a (lo, hi) pair, None for no plane") from None
        lo = None if lo is None else _as_float(f"walls[{key!r}] lo", lo)
        hi = None if hi is None else _as_float(f"walls[{key!r}] hi", hi)
        if lo is None and hi is None:
            raise ValueError(f"walls[{key!r}]: lo and hi cannot both be None")
        if lo is not None and hi is not None and not lo < hi:
            raise ValueError(f"walls[{key!r}]: need lo < hi, got {lo}, {hi}")
        out.append((key, lo, hi))
    return out


def _default_box(pos, rad, walls):
    rmax = float(rad.max())
    lo = (pos - rad[:, None]).min(axis=0)
    hi = (pos + rad[:, None]).max(axis=0)
    for key, wlo, whi in walls:
        ax = _WALL_KEYS[key]
        if wlo is not None:
            lo[ax] = min(lo[ax], wlo)
            hi[ax] = max(hi[ax], wlo)
        if whi is not None:
            lo[ax] = min(lo[ax], whi)
            hi[ax] = max(hi[ax], whi)
    pad = 2.0 * rmax + 0.001
    return (float(lo[0] - pad), float(hi[0] + pad), float(lo[1] - pad), float(hi[1] + pad))


def _write_data(path, pos, rad, rho, vel, om, box):
    n = len(rad)
    lines = ["LAMMPS data file written by pembjax.peers.lammps (atom_style sphere, dimension 2)", "",
             f"{n} atoms", "1 atom types", "",
             f"{box[0]:.17g} {box[1]:.17g} xlo xhi",
             f"{box[2]:.17g} {box[3]:.17g} ylo yhi",
             f"{-_ZSLAB:.17g} {_ZSLAB:.17g} zlo zhi", "",
             # density column: LAMMPS 2021 turns it into 4/3 pi r^3 rho even in 2D; the disk mass is
             # reset by 'set group all density/disc' in the input script.
             "Atoms # sphere", ""]
    diam = 2.0 * rad  # exact in binary: radius = 0.5 * diameter is recovered bit for bit
    for i in range(n):
        lines.append(f"{i + 1} 1 {diam[i]:.17g} {rho:.17g} {pos[i, 0]:.17g} {pos[i, 1]:.17g} 0")
    lines += ["", "Velocities", ""]
    for i in range(n):
        lines.append(f"{i + 1} {vel[i, 0]:.17g} {vel[i, 1]:.17g} 0 0 0 {om[i]:.17g}")
    Path(path).write_text("\n".join(lines) + "\n")


def _num(v):
    return "NULL" if v is None else f"{v:.17g}"


def _input_script(*, rho, kn, kt, mu, dt, n_steps, gravity, walls, gamma_n, gamma_t, dampflag, box_given,
                  dump_every, timing_only, skin, atom_sort, thermo_every):
    gran = f"{kn:.17g} {kt:.17g} {gamma_n:.17g} {_num(gamma_t)} {mu:.17g} {int(dampflag)}"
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
        s.append(f"fix             w{k} all wall/gran hooke/history {gran} {key} {_num(lo)} {_num(hi)}")
    s.append("fix             e2d all enforce2d")
    if timing_only:
        s += ["thermo_style    custom step atoms", f"thermo          {max(int(thermo_every), 0)}"]
    else:
        s += ["thermo_style    custom step atoms ke", f"thermo          {max(int(thermo_every), 0)}",
              "thermo_modify   norm no"]
    if dump_every and not timing_only:
        s += [f"dump            traj all custom {int(dump_every)} traj.dump id x y vx vy omegaz",
              f"dump_modify     traj format float {_FMT} sort id"]
    s.append(f"run             {int(n_steps)}")
    if not timing_only:
        s.append("write_dump      all custom final.dump id mass radius x y vx vy omegaz fx fy tqz "
                 f"modify format float {_FMT} sort id")
    return "\n".join(s) + "\n"


# ----------------------------------------------------------------------------------------------------
# output parsing


def read_dump(path):
    """Read a LAMMPS custom dump (one or more snapshots). Returns a list of (step, {column: array})."""
    frames = []
    with open(path) as f:
        lines = f.read().splitlines()
    k = 0
    while k < len(lines):
        if not lines[k].startswith("ITEM: TIMESTEP"):
            k += 1
            continue
        step = int(lines[k + 1])
        n = int(lines[k + 3])
        j = k + 4
        while not lines[j].startswith("ITEM: ATOMS"):
            j += 1
        cols = lines[j].split()[2:]
        data = np.array([[float(v) for v in ln.split()] for ln in lines[j + 1:j + 1 + n]]).reshape(n, len(cols))
        frames.append((step, {c: data[:, i] for i, c in enumerate(cols)}))
        k = j + 1 + n
    return frames


_LOOP_RE = re.compile(r"Loop time of\s+([0-9.eE+-]+)\s+on\s+(\d+)\s+procs\s+for\s+(\d+)\s+steps\s+with\s+(\d+)\s+atoms")


def _parse_loop(log_text):
    m = list(_LOOP_RE.finditer(log_text))
    if not m:
        raise RuntimeError("could not find 'Loop time of ...' in the LAMMPS log:\n" + log_text[-3000:])
    last = m[-1]
    return float(last.group(1)), int(last.group(3)), int(last.group(4))


def _ordered(cols, n):
    ids = cols["id"].astype(np.int64)
    if ids.shape != (n,) or not np.array_equal(np.sort(ids), np.arange(1, n + 1)):
        raise RuntimeError(f"LAMMPS dump does not hold atoms 1..{n} (atoms lost?)")
    return np.argsort(ids)


# ----------------------------------------------------------------------------------------------------
# running


def _run_lmp(wd, threads, pin_core=None, extra_args=()):
    lmp = lammps_binary()
    if lmp is None:
        raise RuntimeError("LAMMPS binary not found: install 'lmp' (Debian package lammps) or set PEMBJAX_LMP")
    cmd = [lmp, "-in", "in.pembjax", "-log", "log.pembjax", "-screen", "none", "-nocite", *extra_args]
    if pin_core is not None and shutil.which("taskset"):
        cmd = ["taskset", "-c", str(pin_core)] + cmd
    env = dict(os.environ, OMP_NUM_THREADS=str(int(threads)))
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=wd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    log_path = Path(wd) / "log.pembjax"
    log_text = log_path.read_text(errors="replace") if log_path.exists() else ""
    if proc.returncode != 0 or "ERROR" in log_text:
        tail = "\n".join(log_text.splitlines()[-40:])
        raise RuntimeError(f"LAMMPS failed (exit code {proc.returncode}) in {wd}.\n--- log tail ---\n{tail}\n"
                           f"--- stdout/stderr tail ---\n{(proc.stdout or '')[-1500:]}{(proc.stderr or '')[-1500:]}")
    return log_text, wall


def run_lammps(positions, radii, density, *, velocities=None, omegas=None, kn_contact, kt_contact, mu, dt,
               n_steps, gravity=0.0, walls=None, gamma_n=0.0, gamma_t=None, dampflag=1, box=None,
               dump_every=0, timing_only=False, workdir=None, keep_files=False, threads=1, skin=0.001,
               atom_sort=True, thermo_every=0, _pin_core=None) -> LammpsResult:
    """Run ``n_steps`` velocity-Verlet steps of the 2D disk DEM in LAMMPS and return the final state.

    Parameters
    ----------
    positions : (N, 2) [m]; radii : (N,) [m]; density : rho [kg/m^3], disk mass = rho*pi*r^2 (unit
        thickness). velocities : (N, 2) [m/s]; omegas : (N,) [rad/s] (z). Atom ids are 1..N in input order.
    kn_contact, kt_contact : contact stiffnesses [N/m], passed unchanged to gran/hooke/history and
        wall/gran (no series combination).
    mu : Coulomb coefficient (pairs and walls). dt : time step [s].
    gravity : magnitude [m/s^2] along -y; 0 = no gravity fix at all.
    walls : e.g. ``{"xplane": (0.0, W), "yplane": (0.0, None)}`` -> one ``fix wall/gran hooke/history``
        per entry with the pair's kn, kt, gamma, mu (wall meff = particle mass). None = no plane.
    gamma_n : normal viscous damping [1/s]; gamma_t : tangential one [1/s], None -> LAMMPS ``NULL`` =
        gamma_n/2; dampflag : 0 switches the tangential viscous damping off.
    box : (xlo, xhi, ylo, yhi) with ``boundary f f p`` (atoms leaving it are lost -> RuntimeError);
        default: bounding box padded by 2 r_max + 1 mm, with ``boundary fm fm p`` (grows if needed).
    dump_every : > 0 also records a trajectory every that many steps (step 0 included).
    timing_only : skip all dumps (positions etc. in the result are then None).
    workdir : run there (created); default a temp dir, removed unless keep_files.
    threads : OMP_NUM_THREADS (this build has no OPENMP package: effectively 1).
    skin : neighbour skin [m] (``neighbor skin bin``); atom_sort : False -> ``atom_modify sort 0 0.0``.

    Raises ValueError for bad inputs (naming the parameter) and RuntimeError (with the LAMMPS log tail)
    when LAMMPS fails.
    """
    pos, rad, rho, vel, om, kn, kt, mu, dt, n_steps, g, gn, gt = _validate(
        positions, radii, density, velocities, omegas, kn_contact, kt_contact, mu, dt, n_steps, gravity,
        gamma_n, gamma_t)
    if dampflag not in (0, 1):
        raise ValueError(f"dampflag must be 0 or 1, got {dampflag!r}")
    if int(threads) < 1:
        raise ValueError(f"threads must be >= 1, got {threads!r}")
    skin = _as_float("skin", skin)
    if skin < 0:
        raise ValueError(f"skin must be >= 0, got {skin}")
    if int(dump_every) < 0:
        raise ValueError(f"dump_every must be >= 0, got {dump_every!r}")
    wl = _validate_walls(walls)
    n = len(rad)
    if box is None:
        box_t = _default_box(pos, rad, wl)
        box_given = False
    else:
        try:
            box_t = tuple(_as_float("box", b) for b in box)
        except TypeError:
            raise ValueError("box must be (xlo, xhi, ylo, yhi)") from None
        if len(box_t) != 4 or not (box_t[0] < box_t[1] and box_t[2] < box_t[3]):
            raise ValueError(f"box must be (xlo, xhi, ylo, yhi) with xlo < xhi, ylo < yhi, got {box!r}")
        inside = ((pos[:, 0] >= box_t[0]) & (pos[:, 0] < box_t[1]) & (pos[:, 1] >= box_t[2])
                  & (pos[:, 1] < box_t[3]))
        if not np.all(inside):
            raise ValueError(f"box {box_t} does not contain all positions ({np.sum(~inside)} outside)")
        box_given = True

    script = _input_script(rho=rho, kn=kn, kt=kt, mu=mu, dt=dt, n_steps=n_steps, gravity=g, walls=wl,
                           gamma_n=gn, gamma_t=gt, dampflag=dampflag, box_given=box_given,
                           dump_every=int(dump_every), timing_only=timing_only, skin=skin,
                           atom_sort=atom_sort, thermo_every=thermo_every)
    if workdir is None:
        wd = Path(tempfile.mkdtemp(prefix="pembjax_lmp_"))
        remove = not keep_files
    else:
        wd = Path(workdir)
        wd.mkdir(parents=True, exist_ok=True)
        remove = False
    try:
        _write_data(wd / "data.pembjax", pos, rad, rho, vel, om, box_t)
        (wd / "in.pembjax").write_text(script)
        log_text, _ = _run_lmp(wd, threads, pin_core=_pin_core)
        loop, steps, natoms = _parse_loop(log_text)
        if natoms != n:
            raise RuntimeError(f"LAMMPS ran with {natoms} atoms, expected {n}:\n" + log_text[-2000:])
        res = LammpsResult(positions=None, velocities=None, omegas=None, loop_time_s=loop, n_steps=steps,
                           n_atoms=natoms,
                           particle_steps_per_s=(natoms * steps / loop) if loop > 0 else float("inf"),
                           log_text=log_text, input_script=script,
                           workdir=str(wd) if not remove else None)
        if not timing_only:
            (step, cols), = read_dump(wd / "final.dump")
            o = _ordered(cols, n)
            res.positions = np.c_[cols["x"], cols["y"]][o]
            res.velocities = np.c_[cols["vx"], cols["vy"]][o]
            res.omegas = cols["omegaz"][o]
            res.masses = cols["mass"][o]
            res.forces = np.c_[cols["fx"], cols["fy"]][o]
            res.torques = cols["tqz"][o]
            if dump_every:
                frames = read_dump(wd / "traj.dump")
                orders = [_ordered(c, n) for _, c in frames]
                res.trajectory = dict(
                    steps=np.array([s for s, _ in frames]),
                    positions=np.stack([np.c_[c["x"], c["y"]][oo] for (_, c), oo in zip(frames, orders)]),
                    velocities=np.stack([np.c_[c["vx"], c["vy"]][oo] for (_, c), oo in zip(frames, orders)]),
                    omegas=np.stack([c["omegaz"][oo] for (_, c), oo in zip(frames, orders)]),
                )
        return res
    finally:
        if remove:
            shutil.rmtree(wd, ignore_errors=True)


def benchmark_lammps(positions, radii, density, n_steps, *, velocities=None, omegas=None, kn_contact=KN,
                     kt_contact=KS, mu=MU, dt=DT, gravity=GRAVITY, walls="box", gamma_n=1.0e3,
                     box=None, repeats=3, warmup_steps=0, return_details=False, pin=True, skin=0.001):
    """Throughput of LAMMPS [particle-steps/s] on one packing: median over ``repeats`` runs.

    Follows ``shared/peers/lammps/README.md`` / ``in.bench``: one rank, one thread
    (``OMP_NUM_THREADS=1``, ``taskset -c 0`` when available and ``pin``), the benchmark contact law
    (defaults: kn 2.25e7, kt 1.5e7, gamma_n 1e3, gamma_t NULL, mu 0.7, dt 2.1e-5, gravity 9.81,
    ``walls="box"`` -> xplane (xlo, xhi) and yplane (ylo, None) of ``box``), no dumps, thermo only at
    the first/last step. Throughput = N * n_steps / LAMMPS "Loop time" (the set-up, reading the data
    file and process start are outside the loop). As a cross-check the differential whole-process
    wall-clock (t(n_steps) - t(0 steps)) is measured too (``return_details=True``).

    Fresh runs start without shear history (in.bench reads a restart that has it); irrelevant for timing.
    Time alone: two single-thread jobs at once slow each other down by 15-20 %.
    """
    pos = np.asarray(positions, dtype=np.float64)
    rad = np.asarray(radii, dtype=np.float64)
    if box is None:
        box = (float((pos[:, 0] - rad).min()), float((pos[:, 0] + rad).max()),
               float((pos[:, 1] - rad).min()), float((pos[:, 1] + rad).max()) + 0.01)
    if isinstance(walls, str) and walls == "box":
        walls = {"xplane": (box[0], box[1]), "yplane": (box[2], None)}
    if int(repeats) < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats!r}")
    kw = dict(velocities=velocities, omegas=omegas, kn_contact=kn_contact, kt_contact=kt_contact, mu=mu,
              dt=dt, gravity=gravity, walls=walls, gamma_n=gamma_n, box=box, timing_only=True, threads=1,
              skin=skin, _pin_core=0 if pin else None)
    loops, walls_s, walls0, cpu = [], [], [], []
    wd = Path(tempfile.mkdtemp(prefix="pembjax_lmpbench_"))
    try:
        for _ in range(int(repeats)):
            t0 = time.perf_counter()
            r = run_lammps(pos, rad, density, n_steps=int(n_steps), workdir=wd / "s", **kw)
            walls_s.append(time.perf_counter() - t0)
            loops.append(r.loop_time_s)
            m = re.search(r"([0-9.]+)% CPU use", r.log_text)
            cpu.append(float(m.group(1)) if m else None)
            t0 = time.perf_counter()
            run_lammps(pos, rad, density, n_steps=0, workdir=wd / "z", **kw)
            walls0.append(time.perf_counter() - t0)
    finally:
        shutil.rmtree(wd, ignore_errors=True)
    n = len(rad)
    rates = [n * int(n_steps) / t for t in loops]
    med = float(statistics.median(rates))
    if not return_details:
        return med
    diff = [a - b for a, b in zip(walls_s, walls0)]
    # cpu_use_percent: LAMMPS's own "% CPU use" of each timed run; well below 100 means the core was shared
    return dict(particle_steps_per_s=med, rates=rates, loop_times_s=loops, cpu_use_percent=cpu,
                wall_s=walls_s, wall0_s=walls0,
                differential_particle_steps_per_s=float(statistics.median(
                    [n * int(n_steps) / d for d in diff if d > 0])) if any(d > 0 for d in diff) else None,
                n_atoms=n, n_steps=int(n_steps), lammps=lammps_binary())
