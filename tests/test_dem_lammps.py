"""Cross-check of the pembjax DEM against LAMMPS (peer engine) from an identical initial state.

Scene: 196 disks (r = 2 mm) on a hexagonal lattice compressed by 3 um per contact (normal force 34 N per
contact, 5.4 contacts per disk), boxed by four plane walls placed at the overlaps that balance the
lattice; synchronous start velocities random (10 mm/s and 50 rad/s rms, seed 0), so the tangential
springs load, contacts slide at the start (mu = 0.7) and the disks rotate. Both engines run the same
physics: linear contact, kn_c = 1.125e7 N/m, ks_c = 7.5e6 N/m (pembjax: particle kn = 2.25e7, ks = 1.5e7
combined in series, wall_kn = kn), mu = 0.7, **no damping and no gravity** (the walls confine the
packing), pembjax's first step ``dem.start_from_synchronous``, LAMMPS with ``atom_sort=False``.

What differs by design: LAMMPS projects the stored tangential spring onto the new tangent each step
(its length shrinks by cos(d theta)), pembjax keeps a scalar along the current tangent (exact
rotation). The position difference is therefore first order in dt at a fixed physical time.
Measured (2-vCPU x86-64 VM, jax 0.10.2 CPU, LAMMPS 29 Sep 2021): after 2,000 steps of 1e-5 s,
max |x_pembjax - x_lammps| = 4.7e-13 m (median 8e-14 m) for displacements of 5.5e-6 m; order 1.0 in dt
(test below); with mu = 0, 1e-16 m (round-off). Before the first step the engines agree bit for bit.

Why a lattice and not a cut-out of ``packing_n2600``: a ~200-disk corner of the settled packing,
compressed by walls and relaxed, contains disks that lose their contacts (rattlers); their collisions
amplify any perturbation exponentially (a 1e-15 m perturbation of pembjax alone grew to 7e-11 m in
2,000 steps), and the pembjax-LAMMPS difference after 2,000 steps of 1e-5 s was 3e-9 m to 3e-6 m
depending on the relaxation details, growing instead of shrinking when dt was halved; at 2 ms it was
first order (1e-13 m) and with mu = 0 round-off (3e-16 m). The lattice has no rattlers, so the
comparison measures the contact law, not the chaos.
"""

import functools

import jax
import numpy as np
import pytest

from pembjax import dem
from pembjax.dem import engine
from pembjax.peers.lammps import lammps_available, run_lammps

pytestmark = pytest.mark.skipif(not lammps_available(), reason="LAMMPS (lmp) not installed")

KN, KS, MU, RHO = 2.25e7, 1.5e7, 0.7, 7600.0
CHUNK = 100


def _walls(sc, X, Y):
    sc.add_wall((0, 0), (1, 0), kind="plane", name="floor")
    sc.add_wall((X, 0), (X, 1), kind="plane", name="right")
    sc.add_wall((1, Y), (0, Y), kind="plane", name="top")
    sc.add_wall((0, 1), (0, 0), kind="plane", name="left")
    return sc


def hex_box(nx=14, ny=14, r=0.002, delta=3e-6):
    """(pos, radius, X, Y): a hexagonal lattice with pair overlap ``delta`` in the box [0, X] x [0, Y]
    whose plane walls overlap the outer disks by 2 delta (sides) and sqrt(3) delta (floor, top): the
    overlaps at which the wall forces balance those of the missing neighbours."""
    d = 2 * r - delta
    h = d * np.sqrt(3) / 2
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    pos = np.c_[(i * d + (j % 2) * d / 2).ravel(), (j * h).ravel()]
    xl, xr = -(r - 2 * delta), (nx - 1) * d + d / 2 + (r - 2 * delta)
    yb, yt = -(r - np.sqrt(3) * delta), (ny - 1) * h + (r - np.sqrt(3) * delta)
    return pos - [xl, yb], np.full(len(pos), r), xr - xl, yt - yb


def initial_velocities(n, v_rms=0.01, w_rms=50.0, seed=0):
    rng = np.random.default_rng(seed)
    return v_rms * rng.standard_normal((n, 2)), w_rms * rng.standard_normal(n)


@functools.lru_cache(maxsize=4)
def _chunk_fn(cfg):
    step = engine.make_step(cfg)
    return jax.jit(lambda s, p: engine.scan_steps(step, s, p, CHUNK))


def run_pembjax(pos, rad, vel, om, X, Y, box, dt, n_steps, mu=MU):
    """pembjax: start_from_synchronous, then n_steps - 1 regular steps (chunks of CHUNK + remainder)."""
    sc = _walls(dem.Scene(pos, rad, density=RHO, velocities=vel, omegas=om), X, Y)
    cfg, st, pr = sc.build(kn=KN, ks=KS, mu=mu, damping=0.0, gravity=None, dt=dt, box=box, max_overlap=1.0)
    st = dem.start_from_synchronous(cfg, st, pr)
    rest = n_steps - 1
    f = _chunk_fn(cfg)
    for _ in range(rest // CHUNK):
        st = f(st, pr)
    if rest % CHUNK:
        step = engine.make_step(cfg)
        st = jax.jit(lambda s, p: engine.scan_steps(step, s, p, rest % CHUNK))(st, pr)
    assert not bool(st.overflow)
    return np.asarray(st.pos), st


def run_peer(pos, rad, vel, om, X, Y, box, dt, n_steps, mu=MU):
    return run_lammps(
        pos,
        rad,
        RHO,
        velocities=vel,
        omegas=om,
        kn_contact=KN / 2,
        kt_contact=KS / 2,
        mu=mu,
        dt=dt,
        n_steps=n_steps,
        gravity=0.0,
        walls={"xplane": (0.0, X), "yplane": (0.0, Y)},
        gamma_n=0.0,
        dampflag=0,
        box=box,
        atom_sort=False,
    ).positions


@pytest.fixture(scope="module")
def scene():
    pos, rad, X, Y = hex_box()
    vel, om = initial_velocities(len(rad))
    box = (-0.005, X + 0.005, -0.005, Y + 0.005)
    return pos, rad, vel, om, X, Y, box


def test_scene_is_a_loaded_frictional_packing(scene):
    pos, rad = scene[:2]
    _, st = run_pembjax(*scene, dt=1e-5, n_steps=1)
    assert 2 * np.sum(np.asarray(st.fn) > 0) / len(rad) > 5.0  # contacts per disk (fn is per pair)
    assert np.all(np.sum(np.asarray(st.wall_fn) > 0, axis=0) >= 7)  # every wall carries load
    # friction is active: contacts reach the Coulomb limit in the first steps
    _, st = run_pembjax(*scene, dt=1e-5, n_steps=3)
    fn, fs = np.asarray(st.fn), KS / 2 * np.abs(np.asarray(st.shear))
    assert np.sum((fn > 0) & (fs >= MU * fn * (1 - 1e-9))) >= 10


def test_positions_match_lammps_after_2000_steps(scene):
    dt, n = 1e-5, 2000
    xp, st = run_pembjax(*scene, dt=dt, n_steps=n)
    xl = run_peer(*scene, dt=dt, n_steps=n)
    pos = scene[0]
    print(f"max displacement {np.max(np.abs(xp - pos)):.3e} m")
    assert np.max(np.abs(xp - pos)) > 2e-6  # it moved (by more than the overlaps)
    assert np.max(np.abs(np.asarray(st.omega))) > 1.0  # and rotates
    err = np.max(np.abs(xp - xl))
    print(f"max |x_pembjax - x_lammps| = {err:.3e} m, median {np.median(np.abs(xp - xl)):.3e} m")
    assert err < 1e-8, f"max position difference {err:.3e} m"


def test_difference_is_first_order_in_dt(scene):
    """At t = 5 ms, dt = 1e-5, 5e-6, 2.5e-6: the difference (projection vs rotation of the spring)
    halves with dt; with mu = 0 (no shear history) it is round-off.

    Measured: max |dx| 2.30e-13, 1.04e-13, 5.04e-14 m (orders 1.15, 1.04), rms 5.7e-14, 2.7e-14,
    1.4e-14 m (orders 1.07, 0.99); dt = 1.25e-6 continues at order 1.02. At 20 ms the same sequence
    (4.7e-13, 1.6e-13, 7.0e-14 m) is not yet asymptotic (orders 1.58, 1.17; rms 1.2, 0.97).
    """
    T = 5e-3
    mx, rms = [], []
    for dt in (1e-5, 5e-6, 2.5e-6):
        n = int(round(T / dt))
        d = run_pembjax(*scene, dt=dt, n_steps=n)[0] - run_peer(*scene, dt=dt, n_steps=n)
        mx.append(np.max(np.abs(d)))
        rms.append(np.sqrt(np.mean(d * d)))
    o_max = np.log2(np.array(mx[:-1]) / np.array(mx[1:]))
    o_rms = np.log2(np.array(rms[:-1]) / np.array(rms[1:]))
    print("max", mx, "orders", o_max, "rms", rms, "orders", o_rms)
    assert mx[-1] > 1e-14, mx  # well above round-off: a real, measured difference
    assert np.all((o_rms > 0.8) & (o_rms < 1.25)), (rms, o_rms)
    assert np.all((o_max > 0.8) & (o_max < 1.3)), (mx, o_max)
    e0 = np.max(
        np.abs(run_pembjax(*scene, dt=1e-5, n_steps=500, mu=0.0)[0] - run_peer(*scene, dt=1e-5, n_steps=500, mu=0.0))
    )
    print("mu = 0:", e0)
    assert e0 < 1e-15, e0  # no friction -> no history -> round-off only
