"""Running LAMMPS (:mod:`pembjax.peers.lammps`): finding the binary, one run of the 2D disk DEM
(:func:`run_lammps`: writes the deck of :mod:`~pembjax.peers.lammps.deck`, runs ``lmp``, reads the
final state back with :mod:`~pembjax.peers.lammps.parse`) and its :class:`LammpsResult`. numpy only.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Mapping, Optional, Sequence

import numpy as np

from pembjax.peers.lammps.deck import as_float, default_box, input_script, validate, validate_walls, write_data
from pembjax.peers.lammps.parse import ordered, parse_loop, read_dump

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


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

    positions: np.ndarray  # (N, 2) [m]
    velocities: np.ndarray  # (N, 2) [m/s]
    omegas: np.ndarray  # (N,) [rad/s], z component
    loop_time_s: float  # LAMMPS "Loop time of X on ..." of the run
    n_steps: int
    n_atoms: int
    particle_steps_per_s: float  # n_atoms * n_steps / loop_time_s
    log_text: str
    masses: Optional[np.ndarray] = None  # (N,) [kg] as LAMMPS holds them
    forces: Optional[np.ndarray] = None  # (N, 2) [N] last force evaluation (at x(n), v(n-1/2))
    torques: Optional[np.ndarray] = None  # (N,) [N m] idem, z component
    trajectory: Optional[dict] = None  # dump_every > 0: steps (F,), positions (F,N,2), velocities, omegas
    input_script: str = ""
    workdir: Optional[str] = None  # kept only with keep_files=True


def run_lmp(wd: str | Path, threads: int, pin_core: Optional[int] = None, extra_args: Sequence[str] = ()) -> tuple:
    """Run ``lmp -in in.pembjax`` in the folder ``wd`` (``OMP_NUM_THREADS=threads``, pinned to core
    ``pin_core`` with taskset when given); ``(log text, wall seconds)``, RuntimeError with the log's
    tail when LAMMPS fails."""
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
        raise RuntimeError(
            f"LAMMPS failed (exit code {proc.returncode}) in {wd}.\n--- log tail ---\n{tail}\n"
            f"--- stdout/stderr tail ---\n{(proc.stdout or '')[-1500:]}{(proc.stderr or '')[-1500:]}"
        )
    return log_text, wall


def run_lammps(
    positions: ArrayLike,
    radii: ArrayLike,
    density: float,
    *,
    velocities: ArrayLike | None = None,
    omegas: ArrayLike | None = None,
    kn_contact: float,
    kt_contact: float,
    mu: float,
    dt: float,
    n_steps: int,
    gravity: float = 0.0,
    walls: Mapping | None = None,
    gamma_n: float = 0.0,
    gamma_t: float | None = None,
    dampflag: int = 1,
    box: tuple | None = None,
    dump_every: int = 0,
    timing_only: bool = False,
    workdir: str | None = None,
    keep_files: bool = False,
    threads: int = 1,
    skin: float = 0.001,
    atom_sort: bool = True,
    thermo_every: int = 0,
    _pin_core: int | None = None,
) -> LammpsResult:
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
    pos, rad, rho, vel, om, kn, kt, mu, dt, n_steps, g, gn, gt = validate(
        positions,
        radii,
        density,
        velocities,
        omegas,
        kn_contact,
        kt_contact,
        mu,
        dt,
        n_steps,
        gravity,
        gamma_n,
        gamma_t,
    )
    if dampflag not in (0, 1):
        raise ValueError(f"dampflag must be 0 or 1, got {dampflag!r}")
    if int(threads) < 1:
        raise ValueError(f"threads must be >= 1, got {threads!r}")
    skin = as_float("skin", skin)
    if skin < 0:
        raise ValueError(f"skin must be >= 0, got {skin}")
    if int(dump_every) < 0:
        raise ValueError(f"dump_every must be >= 0, got {dump_every!r}")
    wl = validate_walls(walls)
    n = len(rad)
    if box is None:
        box_t = default_box(pos, rad, wl)
        box_given = False
    else:
        try:
            box_t = tuple(as_float("box", b) for b in box)
        except TypeError:
            raise ValueError("box must be (xlo, xhi, ylo, yhi)") from None
        if len(box_t) != 4 or not (box_t[0] < box_t[1] and box_t[2] < box_t[3]):
            raise ValueError(f"box must be (xlo, xhi, ylo, yhi) with xlo < xhi, ylo < yhi, got {box!r}")
        inside = (pos[:, 0] >= box_t[0]) & (pos[:, 0] < box_t[1]) & (pos[:, 1] >= box_t[2]) & (pos[:, 1] < box_t[3])
        if not np.all(inside):
            raise ValueError(f"box {box_t} does not contain all positions ({np.sum(~inside)} outside)")
        box_given = True

    script = input_script(
        rho=rho,
        kn=kn,
        kt=kt,
        mu=mu,
        dt=dt,
        n_steps=n_steps,
        gravity=g,
        walls=wl,
        gamma_n=gn,
        gamma_t=gt,
        dampflag=dampflag,
        box_given=box_given,
        dump_every=int(dump_every),
        timing_only=timing_only,
        skin=skin,
        atom_sort=atom_sort,
        thermo_every=thermo_every,
    )
    if workdir is None:
        wd = Path(tempfile.mkdtemp(prefix="pembjax_lmp_"))
        remove = not keep_files
    else:
        wd = Path(workdir)
        wd.mkdir(parents=True, exist_ok=True)
        remove = False
    try:
        write_data(wd / "data.pembjax", pos, rad, rho, vel, om, box_t)
        (wd / "in.pembjax").write_text(script)
        log_text, _ = run_lmp(wd, threads, pin_core=_pin_core)
        loop, steps, natoms = parse_loop(log_text)
        if natoms != n:
            raise RuntimeError(f"LAMMPS ran with {natoms} atoms, expected {n}:\n" + log_text[-2000:])
        res = LammpsResult(
            positions=None,
            velocities=None,
            omegas=None,
            loop_time_s=loop,
            n_steps=steps,
            n_atoms=natoms,
            particle_steps_per_s=(natoms * steps / loop) if loop > 0 else float("inf"),
            log_text=log_text,
            input_script=script,
            workdir=str(wd) if not remove else None,
        )
        if not timing_only:
            ((step, cols),) = read_dump(wd / "final.dump")
            o = ordered(cols, n)
            res.positions = np.c_[cols["x"], cols["y"]][o]
            res.velocities = np.c_[cols["vx"], cols["vy"]][o]
            res.omegas = cols["omegaz"][o]
            res.masses = cols["mass"][o]
            res.forces = np.c_[cols["fx"], cols["fy"]][o]
            res.torques = cols["tqz"][o]
            if dump_every:
                frames = read_dump(wd / "traj.dump")
                orders = [ordered(c, n) for _, c in frames]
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
