"""Validation of the DEM physics against analytic results."""

import jax
import jax.numpy as jnp
import numpy as np

from pembjax import dem
from pembjax.dem import engine, observables
from pembjax.dem.contact import pair_forces

from dem_helpers import KN, KS, RHO, disk_mass, lattice_packing


def _two_disks(v0, r=0.002, gap=1e-5, damping=0.0, dt=None, rotation=True):
    pos = np.array([[0.0, 0.0], [2 * r + gap, 0.0]])
    vel = np.array([[v0, 0.0], [-v0, 0.0]])
    sc = dem.Scene(pos, np.array([r, r]), density=RHO, velocities=vel)
    m = disk_mass(r)
    k = KN / 2  # series combination of two equal particle stiffnesses
    T = np.pi * np.sqrt(0.5 * m / k)
    dt = T / 2000 if dt is None else dt
    cfg, st, pr = sc.build(
        kn=KN, ks=KS, mu=0.5, damping=damping, gravity=None, dt=dt, rotation=rotation, box=(-0.02, 0.02, -0.02, 0.02)
    )
    return cfg, st, pr, m, k


def _collide(cfg, st, pr, n_steps):
    step = engine.make_step(cfg)

    def body(s, _):
        s = step(s, pr)
        gap = jnp.linalg.norm(s.pos[1] - s.pos[0]) - 2 * s.radius[0]
        return s, (gap, s.vel[0, 0], s.time)

    _, (gap, v, t) = jax.jit(lambda s: jax.lax.scan(body, s, None, length=n_steps))(st)
    return np.asarray(gap), np.asarray(v), np.asarray(t)


def _contact_interval(gap, t):
    """Times (linearly interpolated) where the gap goes negative and positive again."""
    neg = np.flatnonzero(gap < 0)
    a, b = neg[0], neg[-1]
    t_in = t[a - 1] + (t[a] - t[a - 1]) * gap[a - 1] / (gap[a - 1] - gap[a])
    t_out = t[b] + (t[b + 1] - t[b]) * gap[b] / (gap[b] - gap[b + 1])
    return t_in, t_out


def test_head_on_collision_duration_and_restitution():
    v0 = 0.05
    cfg, st, pr, m, k = _two_disks(v0)
    T = np.pi * np.sqrt(0.5 * m / k)
    gap, v, t = _collide(cfg, st, pr, 5000)
    # the gap is sampled at step ends; positions x_{n+1} pair with time t_{n+1}
    t_in, t_out = _contact_interval(gap, t)
    assert abs((t_out - t_in) - T) / T < 1e-3
    e = -v[-1] / v0
    assert abs(e - 1.0) < 1e-3


def test_head_on_collision_with_local_damping():
    """Local damping 0.7: loading with (1+a)k, unloading with (1-a)k (independent closed form)."""
    v0, a = 0.05, 0.7
    cfg, st, pr, m, k = _two_disks(v0, damping=a)
    me = 0.5 * m
    gap, v, t = _collide(cfg, st, pr, 8000)
    e_exact = np.sqrt((1 - a) / (1 + a))
    T_exact = 0.5 * np.pi * (np.sqrt(me / ((1 + a) * k)) + np.sqrt(me / ((1 - a) * k)))
    t_in, t_out = _contact_interval(gap, t)
    assert abs(-v[-1] / v0 - e_exact) / e_exact < 2e-3
    assert abs((t_out - t_in) - T_exact) / T_exact < 2e-3


def _incline(theta_deg, mu, n_steps=20000):
    r = 0.002
    th = np.radians(theta_deg)
    g = 9.81
    m = disk_mass(r)
    k = KN / 2
    delta0 = m * g * np.cos(th) / k  # static overlap
    pos = np.array([[0.0, r - delta0]])
    sc = dem.Scene(pos, np.array([r]), density=RHO)
    sc.add_wall((-1.0, 0.0), (1.0, 0.0), kind="plane")
    dt = 2e-6
    cfg, st, pr = sc.build(
        kn=KN, ks=KS, mu=mu, damping=0.0, dt=dt, gravity=(g * np.sin(th), -g * np.cos(th)), box=(-0.5, 0.5, -0.1, 0.1)
    )
    step = engine.make_step(cfg)

    def body(s, _):
        s = step(s, pr)
        return s, s.pos[0, 0]

    _, x = jax.jit(lambda s: jax.lax.scan(body, s, None, length=n_steps))(st)
    x = np.asarray(x)
    tt = dt * (1 + np.arange(n_steps))
    # fit x = c0 + c1 t + a/2 t^2 over the second half (the shear spring settles in the first)
    sel = slice(n_steps // 4, None)
    c = np.polyfit(tt[sel], x[sel], 2)
    return 2 * c[0], g, th


def test_disk_rolls_without_slipping_on_incline():
    a, g, th = _incline(20.0, 0.5)
    assert np.tan(th) < 3 * 0.5
    a_exact = 2.0 / 3.0 * g * np.sin(th)
    assert abs(a - a_exact) / a_exact < 1e-3


def test_disk_slides_on_steep_incline():
    mu = 0.1
    a, g, th = _incline(30.0, mu)
    assert np.tan(th) > 3 * mu
    a_exact = g * (np.sin(th) - mu * np.cos(th))
    assert abs(a - a_exact) / a_exact < 1e-3


def test_pressed_contact_shear_load_cap_unload():
    """Tangential displacement imposed on a pressed pair: ks_c u, then mu fn, then elastic unloading."""
    r = 0.002
    delta = 2e-6
    pos = np.array([[0.0, 0.0], [0.0, 2 * r - delta]])
    sc = dem.Scene(pos, np.array([r, r]), density=RHO)
    mu = 0.4
    dt = 1e-6
    cfg, st, pr = sc.build(
        kn=KN, ks=KS, mu=mu, damping=0.0, gravity=None, dt=dt, rotation=False, box=(-0.1, 0.1, -0.1, 0.1)
    )
    kn_c, ks_c = KN / 2, KS / 2
    fn = kn_c * delta
    u_slip = mu * fn / ks_c
    v = 1e-3  # particle 1 slides in +x relative to particle 0 (tangential relative motion)
    n_load = int(2.0 * u_slip / (v * dt))
    n_unload = int(0.5 * u_slip / (v * dt))
    vels = np.r_[np.full(n_load, v), np.full(n_unload, -v)]
    fpf = jax.jit(lambda s: pair_forces(cfg, pr, s))
    s = st
    u = 0.0
    rec = []
    for vi in vels:
        s = s.replace(vel=jnp.array([[0.0, 0.0], [vi, 0.0]]))
        force, _, shear, fnk = fpf(s)
        u += vi * dt
        n10 = np.array(s.pos[0] - s.pos[1])
        n10 /= np.linalg.norm(n10)
        t10 = np.array([-n10[1], n10[0]])
        rec.append((u, float(np.dot(np.asarray(force[1]), t10)), float(fnk.max())))  # one pair: one normal force
        # move particle 1 tangentially by exactly the increment used for the spring
        s = s.replace(shear=shear, pos=s.pos.at[1, 0].add(vi * dt))
    rec = np.array(rec)
    u, fx = rec[:, 0], rec[:, 1]
    fn_now = rec[:, 2]
    load = u < 0.9 * u_slip
    # elastic loading: |fs| = ks_c * u (to 1e-6: the tangent turns by u / 2r as particle 1 moves in x)
    np.testing.assert_allclose(np.abs(fx[:n_load][load[:n_load]]), ks_c * u[:n_load][load[:n_load]], rtol=1e-6)
    # capped at mu fn once u > u_slip
    cap = mu * fn_now[:n_load][u[:n_load] > 1.1 * u_slip]
    np.testing.assert_allclose(np.abs(fx[:n_load][u[:n_load] > 1.1 * u_slip]), cap, rtol=1e-9)
    # unloading is elastic with slope ks_c from the cap
    du = u[n_load:] - u[n_load - 1]
    np.testing.assert_allclose(np.abs(fx[n_load:]), np.abs(fx[n_load - 1]) + ks_c * du, rtol=1e-6)
    # the tangential force on particle 1 opposes its motion (+x); t10 = perp(n10) points along +x
    assert np.all(fx[:n_load][u[:n_load] > 0] < 0)


def _gas(n_side=12, seed=3, dt_frac=0.02, steps=10000):
    rng = np.random.default_rng(seed)
    pos, r = lattice_packing(n_side, n_side, seed=seed, spacing=0.008)
    vel = rng.normal(0, 0.5, pos.shape)
    sc = dem.Scene(pos, r, density=RHO, velocities=vel)
    probe_cfg, probe_st, probe_pr = sc.build(
        kn=KN, ks=KS, mu=0.0, damping=0.0, gravity=None, dt=1e-6, box=(-0.2, 0.3, -0.2, 0.3)
    )
    dt = dt_frac * dem.critical_timestep(probe_cfg, probe_st, probe_pr)
    return sc.build(kn=KN, ks=KS, mu=0.0, damping=0.0, gravity=None, dt=dt, box=(-0.2, 0.3, -0.2, 0.3))


def _gas_energy_error(dt_frac, steps=10000):
    cfg, st, pr = _gas(dt_frac=dt_frac)
    res = dem.run(cfg, st, pr, steps, chunk=steps // 4)
    s0 = engine.physics_step(cfg, st, pr)  # forces of the initial positions (synchronous energy)
    e0 = float(observables.total_energy(cfg, s0, pr))
    e1 = float(observables.total_energy(cfg, res.state, pr))
    return abs(e1 - e0) / e0, cfg, st, res.state


def test_frictionless_gas_conserves_energy_and_momentum():
    err, cfg, st, s1 = _gas_energy_error(0.008)
    assert int(s1.n_rebuilds) > 1  # the list was rebuilt on the way
    assert err < 1e-6
    p0 = np.asarray(observables.momentum(st))
    p1 = np.asarray(observables.momentum(s1))
    scale = float(np.sum(np.asarray(st.mass)[:, None] * np.abs(np.asarray(st.vel))))
    assert np.all(np.abs(p1 - p0) < 1e-13 * scale)


def test_gas_energy_error_is_a_second_order_collision_error():
    """The residual energy error comes from contact onsets between steps: it falls as dt^2 or faster."""
    e1 = _gas_energy_error(0.02)[0]
    e2 = _gas_energy_error(0.01)[0]
    assert e1 / e2 > 3.5


def test_settled_column_bottom_force_equals_weight():
    pos, r = lattice_packing(8, 14, seed=5, spacing=0.0055)
    W = pos[:, 0].max() + 0.004
    sc = dem.Scene(pos, r, density=RHO)
    sc.add_wall((0, 0), (W, 0), kind="plane", name="floor")
    sc.add_wall((W, 0), (W, 1), kind="plane", mu=0.0, name="right")
    sc.add_wall((0, 1), (0, 0), kind="plane", mu=0.0, name="left")
    cfg, st, pr = sc.build(kn=KN, ks=KS, mu=0.5, damping=0.7, dt=2.1e-5, box=(-0.01, W + 0.01, -0.01, 0.15))
    # the loose lattice collapses, then comes to rest; when it does depends on rounding-level detail
    # (its collapse is chaotic), so run until the kinetic energy has died out
    weight = float(np.sum(np.asarray(st.mass))) * 9.81
    res = dem.run(cfg, st, pr, 70000, chunk=35000)
    for _ in range(8):
        if float(dem.observables.kinetic_energy(res.state)) < 1e-9:
            break
        res = dem.run(res.config, res.state, pr, 17500, chunk=17500)
    assert float(dem.observables.kinetic_energy(res.state)) < 1e-9  # at rest
    fb = -float(res.state.wall_force[0, 1])
    assert abs(fb - weight) / weight < 1e-4
    assert abs(float(res.state.wall_force[1, 1])) < 1e-9 * weight  # frictionless side walls


def test_normal_dashpot_restitution_matches_an_independent_ode_solution():
    """Linear spring + normal dashpot (no tension): rebound speed vs scipy's solution of the same ODE."""
    from scipy.integrate import solve_ivp

    v0, beta, r = 0.05, 0.2, 0.002
    pos = np.array([[0.0, 0.0], [2 * r + 1e-6, 0.0]])
    vel = np.array([[v0, 0.0], [-v0, 0.0]])
    sc = dem.Scene(pos, np.array([r, r]), density=RHO, velocities=vel)
    m = disk_mass(r)
    k = KN / 2
    me = 0.5 * m
    T = np.pi * np.sqrt(me / k)
    cfg, st, pr = sc.build(
        kn=KN,
        ks=KS,
        mu=0.5,
        damping=0.0,
        gravity=None,
        dt=T / 4000,
        beta_n=beta,
        beta_s=0.0,
        box=(-0.02, 0.02, -0.02, 0.02),
    )
    assert cfg.dashpots
    gap, v, t = _collide(cfg, st, pr, 12000)
    c = 2 * beta * np.sqrt(me * k)

    # relative coordinate: overlap d, d'' = -(k d + c d') / m_eff while k d + c d' > 0 (no tension)
    def rhs(_, y):
        return [y[1], -max(k * y[0] + c * y[1], 0.0) / me]

    def release(_, y):
        return k * y[0] + c * y[1] if y[0] > 0 or y[1] > 0 else 1.0

    release.terminal, release.direction = True, -1
    sol = solve_ivp(rhs, (0, 5 * T), [0.0, 2 * v0], events=release, rtol=1e-11, atol=1e-16, max_step=T / 50)
    v_rel_out = -sol.y_events[0][0][1]  # d' < 0 when the force vanishes
    e_ode = v_rel_out / (2 * v0)
    e_dem = -v[-1] / v0
    print(f"restitution DEM {e_dem:.6f} ODE {e_ode:.6f}")
    assert abs(e_dem - e_ode) / e_ode < 2e-3
    assert e_ode < 0.6  # the dashpot dissipates
