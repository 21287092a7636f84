"""Tests of the LAMMPS peer interface (pembjax.peers.lammps). Need the ``lmp`` binary (Debian lammps).

Each LAMMPS run here is a handful of atoms and takes well under a second.
"""

import numpy as np
import pytest

from pembjax.peers.lammps import lammps_available, run_lammps

needs_lmp = pytest.mark.skipif(not lammps_available(), reason="LAMMPS binary 'lmp' not found (set PEMBJAX_LMP)")
pytestmark = [pytest.mark.lammps]

RHO = 7600.0
KN, KT = 2.25e7, 1.5e7


@needs_lmp
def test_disk_masses_are_rho_pi_r2():
    r = np.array([0.0015, 0.002, 0.0025, 0.00123456789])
    pos = np.c_[0.01 * np.arange(4), np.zeros(4)]
    res = run_lammps(pos, r, RHO, kn_contact=KN, kt_contact=KT, mu=0.7, dt=1e-5, n_steps=0)
    expected = np.pi * r * r * RHO  # unit-thickness disk mass; LAMMPS 'set density/disc' does MY_PI*r*r*rho
    np.testing.assert_allclose(res.masses, expected, rtol=1e-15, atol=0)
    # not the 3D sphere mass LAMMPS would use for the data-file density
    assert not np.allclose(res.masses, 4.0 / 3.0 * np.pi * r**3 * RHO, rtol=1e-3)
    # positions/velocities untouched by a 0-step run, input order kept
    np.testing.assert_array_equal(res.positions, pos)
    assert res.n_atoms == 4 and res.n_steps == 0


@needs_lmp
def test_free_fall_matches_velocity_verlet():
    y0, vx0, vy0, g, dt, n = 0.5, 0.01, 0.2, 9.81, 1e-4, 1000
    res = run_lammps(
        [[0.1, y0]],
        [0.002],
        RHO,
        velocities=[[vx0, vy0]],
        omegas=[3.0],
        kn_contact=KN,
        kt_contact=KT,
        mu=0.7,
        dt=dt,
        n_steps=n,
        gravity=g,
        box=(0.0, 0.2, 0.0, 1.0),
    )
    t = n * dt
    assert abs(res.positions[0, 1] - (y0 + vy0 * t - 0.5 * g * t * t)) < 1e-12
    assert abs(res.positions[0, 0] - (0.1 + vx0 * t)) < 1e-12
    assert abs(res.velocities[0, 1] - (vy0 - g * t)) < 1e-11
    assert res.omegas[0] == 3.0
    assert res.loop_time_s > 0 and res.particle_steps_per_s > 0


def _contact_duration(trajectory, overlap, dt):
    t = trajectory["steps"] * dt
    ix = np.where(overlap > 0)[0]
    i0, i1 = ix[0], ix[-1]
    assert np.all(np.diff(ix) == 1), "single contact expected"
    ta = t[i0 - 1] - overlap[i0 - 1] / (overlap[i0] - overlap[i0 - 1]) * dt
    tb = t[i1] - overlap[i1] / (overlap[i1 + 1] - overlap[i1]) * dt
    return tb - ta


@needs_lmp
def test_head_on_collision_elastic_and_contact_time():
    R, v = 0.002, 0.1
    m = RHO * np.pi * R * R
    meff = m / 2
    tc = np.pi * np.sqrt(meff / KN)
    dt = tc / 100
    gap = 2 * v * dt * 5.5
    pos = [[0.1 - R - gap / 2, 0.1], [0.1 + R + gap / 2, 0.1]]
    n = int(1.3 * tc / dt) + 10
    res = run_lammps(
        pos,
        [R, R],
        RHO,
        velocities=[[v, 0.0], [-v, 0.0]],
        kn_contact=KN,
        kt_contact=KT,
        mu=0.7,
        dt=dt,
        n_steps=n,
        dump_every=1,
    )
    e = (res.velocities[1, 0] - res.velocities[0, 0]) / (2 * v)
    assert abs(e - 1.0) < 1e-3
    np.testing.assert_allclose(res.velocities[:, 1], 0.0, atol=1e-15)
    tr = res.trajectory
    overlap = 2 * R - (tr["positions"][:, 1, 0] - tr["positions"][:, 0, 0])
    assert abs(_contact_duration(tr, overlap, dt) / tc - 1) < 1e-2


@needs_lmp
def test_wall_contact_uses_particle_mass():
    """fix wall/gran: meff = particle mass -> contact lasts pi*sqrt(m/kn)."""
    R, v = 0.002, 0.1
    m = RHO * np.pi * R * R
    tc = np.pi * np.sqrt(m / KN)
    dt = tc / 100
    y0 = R + v * dt * 5.5
    n = int(1.3 * tc / dt) + 10
    res = run_lammps(
        [[0.05, y0]],
        [R],
        RHO,
        velocities=[[0.0, -v]],
        kn_contact=KN,
        kt_contact=KT,
        mu=0.7,
        dt=dt,
        n_steps=n,
        walls={"yplane": (0.0, None)},
        box=(0.0, 0.1, 0.0, 0.1),
        dump_every=1,
    )
    tr = res.trajectory
    overlap = R - tr["positions"][:, 0, 1]
    assert abs(_contact_duration(tr, overlap, dt) / tc - 1) < 1e-2
    assert abs(res.velocities[0, 1] / v - 1) < 1e-3


# --- numpy re-implementation of LAMMPS's step (documents the conventions of pembjax.peers.lammps) ----


def _lammps_reference(x, v, w, R, rho, kn, kt, gn, gt, mu, dt, n, g, ywall):
    """gran/hooke/history + wall/gran yplane (lo only) + gravity + nve/sphere disc, 2D, as in LAMMPS."""
    x, v, w = x.copy(), v.copy(), w.copy()
    N = len(R)
    m = np.pi * R * R * rho
    shear, wshear = {}, np.zeros((N, 2))

    def forces(update):
        f = np.zeros((N, 2))
        t = np.zeros(N)
        for i in range(N):
            for j in range(i + 1, N):
                d = x[i] - x[j]
                rsq = d @ d
                if rsq >= (R[i] + R[j]) ** 2:
                    shear.pop((i, j), None)
                    continue
                s = shear.setdefault((i, j), np.zeros(2))
                r = np.sqrt(rsq)
                vr = v[i] - v[j]
                vnnr = vr @ d
                vt = vr - d * vnnr / rsq
                wr = (R[i] * w[i] + R[j] * w[j]) / r
                meff = m[i] * m[j] / (m[i] + m[j])
                ccel = kn * (R[i] + R[j] - r) / r - meff * gn * vnnr / rsq
                vtr = vt + np.array([d[1] * wr, -d[0] * wr])
                if update:
                    s += vtr * dt
                shrmag = np.hypot(*s)
                if update:
                    s -= (s @ d) / rsq * d  # projection onto the current tangent (no rotation)
                fs = -(kt * s + meff * gt * vtr)
                fsm, fn = np.hypot(*fs), mu * abs(ccel * r)
                if fsm > fn:
                    if shrmag != 0:
                        s[:] = fn / fsm * (s + meff * gt * vtr / kt) - meff * gt * vtr / kt
                        fs = fs * fn / fsm
                    else:
                        fs = np.zeros(2)
                F = d * ccel + fs
                f[i] += F
                f[j] -= F
                tor = (d[0] * fs[1] - d[1] * fs[0]) / r
                t[i] -= R[i] * tor
                t[j] -= R[j] * tor
        f[:, 1] -= m * g
        for i in range(N):  # wall y = ywall, meff = m_i, del = (0, y - ywall)
            d = np.array([0.0, x[i, 1] - ywall])
            rsq = d @ d
            if rsq > R[i] ** 2:
                wshear[i] = 0.0
                continue
            r = np.sqrt(rsq)
            vnnr = v[i] @ d
            vt = v[i] - d * vnnr / rsq
            wr = R[i] * w[i] / r
            ccel = kn * (R[i] - r) / r - m[i] * gn * vnnr / rsq
            vtr = vt + np.array([d[1] * wr, -d[0] * wr])
            s = wshear[i]
            if update:
                s += vtr * dt
            shrmag = np.hypot(*s)
            if update:
                s -= (s @ d) / rsq * d
            fs = -(kt * s + m[i] * gt * vtr)
            fsm, fn = np.hypot(*fs), mu * abs(ccel * r)
            if fsm > fn:
                if shrmag != 0:
                    s[:] = fn / fsm * (s + m[i] * gt * vtr / kt) - m[i] * gt * vtr / kt
                    fs = fs * fn / fsm
                else:
                    fs = np.zeros(2)
            f[i] += d * ccel + fs
            t[i] -= R[i] * (d[0] * fs[1] - d[1] * fs[0]) / r
        return f, t

    f, t = forces(update=False)  # run set-up: forces at x0, v0; history not incremented
    for _ in range(n):
        v += (0.5 * dt / m)[:, None] * f
        x += dt * v
        w += (0.5 * dt / 0.5) / (R * R * m) * t
        f, t = forces(update=True)  # at x(n+1) with half-step v, w
        v += (0.5 * dt / m)[:, None] * f
        w += (0.5 * dt / 0.5) / (R * R * m) * t
    return x, v, w


@needs_lmp
def test_matches_numpy_reference_of_lammps_conventions():
    """Friction (sliding and sticking), rotation, damping, gravity and a wall: LAMMPS == numpy model."""
    R = np.array([0.002, 0.0025, 0.0015])
    x = np.array([[0.010, 0.00199], [0.01445, 0.0030], [0.0112, 0.00525]])
    v = np.array([[0.3, -0.05], [-0.2, 0.1], [0.05, -0.4]])
    w = np.array([20.0, -35.0, 50.0])
    kw = dict(kn=KN, kt=KT, gn=2.0e3, gt=1.0e3, mu=0.3, dt=2e-6, n=300, g=9.81, ywall=0.0)
    xr, vr, wr = _lammps_reference(x, v, w, R, RHO, **kw)
    res = run_lammps(
        x,
        R,
        RHO,
        velocities=v,
        omegas=w,
        kn_contact=KN,
        kt_contact=KT,
        mu=kw["mu"],
        dt=kw["dt"],
        n_steps=kw["n"],
        gravity=kw["g"],
        gamma_n=kw["gn"],
        walls={"yplane": (0.0, None)},
        box=(0.0, 0.03, 0.0, 0.03),
        atom_sort=False,
    )
    # (gamma_t is passed as NULL -> gamma_n/2 = 1e3, which the reference uses explicitly)
    assert np.max(np.abs(xr - x)) > 1e-5  # it did move
    # agreement is at round-off level (~1e-18 m here); projecting vs rotating the tangential spring
    # alone would differ by ~3e-12 m, half-step vs full-step velocities or a history update in the
    # set-up by > 1e-7 m
    np.testing.assert_allclose(res.positions, xr, rtol=0, atol=1e-15)
    np.testing.assert_allclose(res.velocities, vr, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.omegas, wr, rtol=0, atol=1e-9)


@needs_lmp
def test_lammps_error_is_runtime_error_with_log():
    # an atom leaving a fixed box is lost -> LAMMPS error
    with pytest.raises(RuntimeError, match="Lost atoms|LAMMPS failed"):
        run_lammps(
            [[0.05, 0.05]],
            [0.002],
            RHO,
            velocities=[[100.0, 0.0]],
            kn_contact=KN,
            kt_contact=KT,
            mu=0.5,
            dt=1e-4,
            n_steps=100,
            box=(0.0, 0.1, 0.0, 0.1),
        )


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(radii=[-0.001]), "radii"),
        (dict(radii=[0.0]), "radii"),
        (dict(kn_contact=0.0), "kn_contact"),
        (dict(kn_contact=-1.0), "kn_contact"),
        (dict(mu=-0.1), "mu"),
        (dict(dt=0.0), "dt"),
        (dict(dt=-1e-5), "dt"),
        (dict(density=-1.0), "density"),
        (dict(n_steps=-1), "n_steps"),
        (dict(positions=[[0.0, 0.0, 0.0]]), "positions"),
        (dict(walls={"zplane": (0, 1)}), "walls"),
    ],
)
def test_bad_inputs_raise_value_error(kwargs, name):
    args = dict(
        positions=[[0.05, 0.05]], radii=[0.002], density=RHO, kn_contact=KN, kt_contact=KT, mu=0.5, dt=1e-5, n_steps=10
    )
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        run_lammps(args.pop("positions"), args.pop("radii"), args.pop("density"), **args)
