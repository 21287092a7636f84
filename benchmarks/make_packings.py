"""Generate the settled polydisperse 3/4/5 mm disk packings used by the benchmarks (computed with LAMMPS).

The LAMMPS input below is a copy of ``shared/peers/lammps/in.settle`` (the peer-engine reference input;
``shared/`` is read-only, so its logic lives here as a template string). Differences from the original,
none of which changes the physics:

- the final dump is written with ``%.17g`` (full double precision, round-trips exactly) instead of
  ``%.15g``, is sorted by atom id, and also holds ``vx vy omegaz`` of the settled state;
- no restart file is written (the ``.npz`` is the product).

Usage::

    python benchmarks/make_packings.py            # both packings (the 25k settle takes several CPU minutes)
    python benchmarks/make_packings.py n2600      # only one of them

Writes ``benchmarks/data/packing_<tag>.npz`` with arrays ``positions`` (N,2) [m], ``radii`` (N,) [m],
``density`` (scalar, 7600 kg/m^3; disk mass = rho*pi*r^2, unit thickness), ``box`` (xlo, xhi, ylo, yhi)
[m], ``velocities`` (N,2) [m/s] and ``omegas`` (N,) [rad/s] of the settled state, ``stats`` (JSON:
porosity, contacts per particle, computed with the logic of ``shared/peers/lammps/analyze_packing.py``)
and ``metadata`` (JSON: how it was generated).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DATA = HERE / "data"

# Copied from shared/peers/lammps/in.settle (see module docstring for the differences).
IN_SETTLE = r"""# 2D polydisperse disk packing: generate on a hex lattice, settle under gravity.
# Template copied from shared/peers/lammps/in.settle (pembjax benchmarks/make_packings.py).
units           si
dimension       2
atom_style      sphere
boundary        f f p
comm_modify     vel yes
newton          off

variable        a     equal 0.0051                         # hex-lattice spacing > max diameter
variable        Hins  equal ${N}*${a}*${a}*sqrt(3)/2/(${W}-${a})+${a}
variable        Hbox  equal v_Hins+0.01                         # initial (tall) box; shrunk to H after settling
region          box   block 0 ${W} 0 ${Hbox} -0.001 0.001 units box
create_box      3 box
lattice         hex ${a}
region          ins   block $(0.5*v_a) $(v_W-0.5*v_a) $(0.5*v_a) ${Hins} -0.001 0.001 units box
create_atoms    1 region ins

# 3/4/5 mm disks with equal total AREA per class: number fractions proportional to 1/d^2
# f(3mm)=0.52016, f(4mm)=0.29259, f(5mm)=0.18726
set             type 1 type/fraction 2 0.47984 12345
set             type 2 type/fraction 3 0.39025 23456
set             type 1 diameter 0.003
set             type 2 diameter 0.004
set             type 3 diameter 0.005
set             group all density/disc 7600.0       # mass = rho*pi*r^2 (unit thickness); set AFTER diameter

variable        rvx atom 0.05*random(-1,1,777)
variable        rvy atom 0.05*random(-1,1,778)
velocity        all set v_rvx v_rvy 0.0 units box

neighbor        0.001 bin
neigh_modify    delay 0 every 1 check yes
timestep        2.1e-5

variable        mu_s index 0.7
variable        S1   index 24000
pair_style      gran/hooke/history 2.25e7 1.5e7 2.0e4 NULL ${mu_s} 1
pair_coeff      * *
fix             nve all nve/sphere disc
fix             grav all gravity 9.81 vector 0 -1 0
fix             wx all wall/gran hooke/history 2.25e7 1.5e7 2.0e4 NULL ${mu_s} 1 xplane 0.0 ${W}
fix             wy all wall/gran hooke/history 2.25e7 1.5e7 2.0e4 NULL ${mu_s} 1 yplane 0.0 NULL
fix             e2d all enforce2d
compute         cn all contact/atom
compute         zmean all reduce ave c_cn
compute         ymax all reduce max y
thermo_style    custom step atoms ke c_ymax c_zmean
thermo          2000
run             ${S1}
fix             visc all viscous 0.5
run             10000
unfix           visc

pair_style      gran/hooke/history 2.25e7 1.5e7 1.0e3 NULL 0.7 1
pair_coeff      * *
unfix           wx
unfix           wy
fix             wx all wall/gran hooke/history 2.25e7 1.5e7 1.0e3 NULL 0.7 1 xplane 0.0 ${W}
fix             wy all wall/gran hooke/history 2.25e7 1.5e7 1.0e3 NULL 0.7 1 yplane 0.0 NULL
fix             visc all viscous 0.2
run             6000
unfix           visc
run             4000
change_box      all y final 0.0 ${H} units box
write_dump      all custom settled_${tag}.dump id type radius x y vx vy omegaz modify format float %.17g sort id
"""

CASES = {
    "n2600": dict(W=0.2, N=2600, H=0.2, S1=24000),
    "n25k": dict(W=0.65, N=25000, H=0.6, S1=50000),
}
DENSITY = 7600.0


def read_dump(fn):
    """Read a ``write_dump ... custom`` file: returns (box bounds 3x2, dict column -> array)."""
    with open(fn) as f:
        lines = f.readlines()
    i = next(k for k, l in enumerate(lines) if l.startswith("ITEM: BOX"))
    bounds = np.array([[float(v) for v in lines[i + 1 + k].split()[:2]] for k in range(3)])
    j = next(k for k, l in enumerate(lines) if l.startswith("ITEM: ATOMS"))
    cols = lines[j].split()[2:]
    a = np.loadtxt(lines[j + 1 :], ndmin=2)
    return bounds, {c: a[:, k] for k, c in enumerate(cols)}


def packing_stats(positions, radii, W, seed=0):
    """Porosity and contacts per particle (logic of shared/peers/lammps/analyze_packing.py)."""
    from scipy.spatial import cKDTree

    p, r = np.asarray(positions), np.asarray(radii)
    x, y = p[:, 0], p[:, 1]
    N = len(r)
    tree = cKDTree(p)
    pairs = tree.query_pairs(2 * r.max(), output_type="ndarray")
    d = np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1)
    ov = r[pairs[:, 0]] + r[pairs[:, 1]] - d
    c = pairs[ov > 0]
    z = np.bincount(c.ravel(), minlength=N)
    nwall = int(np.sum(x - r < 0) + np.sum(x + r > W) + np.sum(y - r < 0))
    top = float(np.max(y + r))
    lo, hi = 0.1 * top, 0.8 * top
    x0, x1 = 0.05 * W, 0.95 * W
    g = np.random.default_rng(seed).uniform([x0, lo], [x1, hi], size=(400000, 2))
    dd, ii = tree.query(g, k=8, distance_upper_bound=r.max())
    ok = np.isfinite(dd)
    inside = np.zeros(len(g), bool)
    for k in range(8):
        m = ok[:, k]
        inside[m] |= dd[m, k] < r[ii[m, k]]
    phi = float(inside.mean())
    return dict(
        N=int(N),
        top=top,
        overall_phi=float(np.sum(np.pi * r * r) / (W * top)),
        bulk_phi=phi,
        porosity=1.0 - phi,
        pair_contacts=int(len(c)),
        wall_contacts=nwall,
        contacts_per_particle_pairs=float(2 * len(c) / N),
        contacts_per_particle_incl_walls=float((2 * len(c) + nwall) / N),
        rattler_fraction=float(np.mean(z < 2)),
        max_overlap_over_mean_diam=float(ov.max() / np.mean(2 * r)),
        mean_overlap_m=float(ov[ov > 0].mean()),
        number_fractions_3_4_5mm=[float(np.mean(np.isclose(2 * r, dd_))) for dd_ in (0.003, 0.004, 0.005)],
    )


def lmp_binary():
    return os.environ.get("PEMBJAX_LMP") or shutil.which("lmp")


def make(tag, keep_dir=None):
    case = CASES[tag]
    lmp = lmp_binary()
    if lmp is None:
        raise RuntimeError("LAMMPS binary 'lmp' not found (set PEMBJAX_LMP)")
    wd = Path(keep_dir) if keep_dir else Path(tempfile.mkdtemp(prefix=f"pembjax_settle_{tag}_"))
    wd.mkdir(parents=True, exist_ok=True)
    (wd / "in.settle").write_text(IN_SETTLE)
    cmd = [lmp, "-in", "in.settle", "-log", f"settle_{tag}.log"]
    for k, v in (("W", case["W"]), ("N", case["N"]), ("H", case["H"]), ("tag", tag), ("S1", case["S1"])):
        cmd += ["-var", k, str(v)]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    t0 = time.time()
    proc = subprocess.run(cmd, cwd=wd, env=env, capture_output=True, text=True)
    wall = time.time() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"lmp failed ({proc.returncode}) in {wd}:\n{proc.stdout[-3000:]}\n{proc.stderr[-2000:]}")
    bounds, cols = read_dump(wd / f"settled_{tag}.dump")
    ids = cols["id"].astype(int)
    order = np.argsort(ids)
    pos = np.c_[cols["x"], cols["y"]][order]
    rad = cols["radius"][order]
    vel = np.c_[cols["vx"], cols["vy"]][order]
    om = cols["omegaz"][order]
    box = np.array([bounds[0, 0], bounds[0, 1], bounds[1, 0], bounds[1, 1]])
    stats = packing_stats(pos, rad, case["W"])
    version = proc.stdout.splitlines()[0].strip() if proc.stdout else "LAMMPS"
    meta = dict(
        generated_by="benchmarks/make_packings.py (template copied from shared/peers/lammps/in.settle)",
        lammps=version,
        lammps_command=" ".join(cmd[1:]),
        parameters=dict(
            case,
            tag=tag,
            density=DENSITY,
            diameters_m=[0.003, 0.004, 0.005],
            number_fractions=[0.52016, 0.29259, 0.18726],
            dt=2.1e-5,
            settle=(
                "stage 1: gran/hooke/history kn=2.25e7 kt=1.5e7 gamma_n=2e4 mu=0.7, S1 steps, "
                "then 10000 steps with fix viscous 0.5; stage 2: gamma_n=1e3, mu=0.7, 6000 steps "
                "with fix viscous 0.2 + 4000 free steps; gravity 9.81 along -y; walls x=0, x=W, "
                "y=0; box shrunk to height H"
            ),
        ),
        wall_clock_s=wall,
        note="computed data (settled with LAMMPS), not measured; velocities/omegas are the settled residuals",
    )
    out = DATA / f"packing_{tag}.npz"
    DATA.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        out,
        positions=pos,
        radii=rad,
        density=np.float64(DENSITY),
        box=box,
        velocities=vel,
        omegas=om,
        stats=json.dumps(stats),
        metadata=json.dumps(meta),
    )
    (DATA / f"settle_{tag}.log").write_text(Path(wd / f"settle_{tag}.log").read_text())
    if not keep_dir:
        shutil.rmtree(wd, ignore_errors=True)
    print(f"{tag}: wrote {out} in {wall:.0f} s")
    print(json.dumps(stats, indent=1))
    return out


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("tags", nargs="*", help=f"packings to make (default: all of {', '.join(CASES)})")
    tags = ap.parse_args().tags or list(CASES)
    if set(tags) - set(CASES):
        ap.error(f"unknown packing(s) {sorted(set(tags) - set(CASES))}; the packings: {', '.join(CASES)}")
    for t in tags:
        make(t)
