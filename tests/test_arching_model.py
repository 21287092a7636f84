"""Inclined arching model: diffrax solve vs the closed form, validation, limits, gradients, stiffness."""

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

from pembjax.arching import degenerate_phi, inclined, inclined_closed_form, inclined_coefficients

D = math.radians
STUDY = dict(s=0.45, b=0.10, h=0.60, phi=D(24.0), gamma=62e3)


def _rel(a, b):
    return np.abs(np.asarray(a) / np.asarray(b) - 1.0)


def _draws(n, seed):
    rng = np.random.default_rng(seed)
    s = rng.uniform(0.2, 3.0, n)
    b = s * rng.uniform(0.02, 0.9, n)
    h = np.exp(rng.uniform(np.log(0.005), np.log(20.0), n))
    phi = np.radians(rng.uniform(1.0, 29.5, n))
    gamma = rng.uniform(10e3, 70e3, n)
    q = np.where(rng.uniform(size=n) < 0.5, 0.0, rng.uniform(0.0, 50e3, n))
    return s, b, h, phi, gamma, q


@pytest.mark.parametrize("variant", ["published", "projected"])
def test_ode_matches_closed_form_on_random_draws(variant):
    args = _draws(256, seed=11 if variant == "published" else 12)
    r = jax.jit(lambda *a: inclined(*a, variant=variant, check=False))(*args)
    c = inclined_closed_form(*args, variant=variant)
    assert bool(r.valid.all())
    assert _rel(r.efficacy, c.efficacy).max() < 1e-10
    assert _rel(r.p_soil, c.p_soil).max() < 1e-10
    assert _rel(r.p_pile, c.p_pile).max() < 1e-10
    ps_r, ps_c = np.asarray(r.ps), np.asarray(c.ps)
    scale = (args[4] * args[2] + args[5])[:, None]  # Ps(h) = q can be 0: compare where Ps > 0
    pos = ps_c > 1e-12 * scale
    assert np.max(np.abs(ps_r - ps_c)[pos] / ps_c[pos]) < 1e-10
    assert np.max(np.abs(ps_r - ps_c) / scale) < 1e-12


def test_closed_form_against_independent_scipy_solution():
    from scipy.integrate import solve_ivp

    for phi_deg, h, q in [(24.0, 0.6, 0.0), (10.0, 0.02, 5e3), (29.0, 3.0, 1e4)]:
        s, b, gamma, phi = 0.45, 0.1, 62e3, D(phi_deg)
        co = inclined_coefficients(phi)
        t, kappa = float(co.t), float(co.kappa)
        zst = min(h, b / (2 * t))
        # integrate eq. 13 in z directly (downward): D Ps' = 2 kappa Ps - gamma D
        sol = solve_ivp(
            lambda z, p: 2 * kappa * p / (s - b + 2 * z * t) - gamma,
            (zst, 0.0),
            [q + gamma * (h - zst)],
            method="DOP853",
            rtol=1e-13,
            atol=1e-10,
        )
        c = inclined_closed_form(s, b, h, phi, gamma, q)
        assert abs(float(c.p_soil) / sol.y[0, -1] - 1) < 1e-9


def test_degenerate_exponent_case():
    phi1 = degenerate_phi()
    assert abs(float(inclined_coefficients(phi1).n) - 1.0) < 1e-12
    s, b, h, gamma = 0.45, 0.1, 0.6, 62e3
    c = inclined_closed_form(s, b, h, phi1, gamma)
    t = float(inclined_coefficients(phi1).t)
    z0 = b / (2 * t)
    Dst, D0 = s, s - b
    r = D0 / Dst
    ps_direct = gamma * (h - z0) * r - gamma * D0 * math.log(r) / (2 * t)  # n = 1 branch, by hand
    assert abs(float(c.p_soil) / ps_direct - 1) < 1e-12
    # smooth through n = 1 and the ODE agrees there
    for dphi in (-1e-7, 1e-7):
        assert abs(float(inclined_closed_form(s, b, h, phi1 + dphi, gamma).efficacy) / float(c.efficacy) - 1) < 1e-6
    assert _rel(inclined(s, b, h, phi1, gamma).efficacy, c.efficacy) < 1e-10
    g = jax.grad(lambda p: inclined_closed_form(s, b, h, p, gamma).efficacy)(phi1)
    assert np.isfinite(float(g))


def test_vertical_equilibrium_and_area_ratio():
    r = inclined(0.45, 0.1, np.linspace(0.05, 2.0, 7), D(24.0), 62e3, 7e3)
    m = 0.1 / 0.45
    np.testing.assert_allclose(r.area_ratio, m)
    np.testing.assert_allclose(r.p_soil * (1 - m) + r.p_pile * m, 62e3 * r.z[..., -1] + 7e3, rtol=1e-13)
    np.testing.assert_allclose(r.efficacy, r.p_pile * m / (62e3 * r.z[..., -1] + 7e3), rtol=1e-13)
    # profile: geostatic above z_start, Ps(h) = q
    np.testing.assert_allclose(r.ps[..., -1], 7e3, rtol=1e-12)


def test_study_values_and_projected_variant_change():
    pub = inclined(**STUDY)
    proj = inclined(**STUDY, variant="projected")
    assert 0 < float(proj.efficacy) < float(pub.efficacy) < 1
    assert abs(float(pub.efficacy) - 0.5420358596) < 1e-9  # regression value of the closed form
    assert abs(float(inclined_closed_form(**STUDY).efficacy) - 0.5420358596) < 1e-9


@pytest.mark.parametrize(
    "bad,name,fragment",
    [
        (dict(phi=D(30.0)), "phi", "(0, 30) degrees"),
        (dict(phi=D(31.0)), "phi", "got 31 degrees"),
        (dict(phi=0.0), "phi", "(0, 30) degrees"),
        (dict(phi=-0.1), "phi", "(0, 30) degrees"),
        (dict(s=0.1), "s", "s must be > b"),
        (dict(s=0.05), "s", "s must be > b"),
        (dict(h=0.0), "h", "(0, inf) m"),
        (dict(h=-1.0), "h", "(0, inf) m"),
        (dict(gamma=0.0), "gamma", "(0, inf) N/m^3"),
        (dict(gamma=-5.0), "gamma", "(0, inf) N/m^3"),
        (dict(q=-1.0), "q", "[0, inf) Pa"),
        (dict(alpha=D(70.0)), "alpha", "(0, pi/2 - phi)"),
        (dict(ka=-0.2), "ka", "(0, inf)"),
    ],
)
def test_invalid_inputs_raise_eagerly(bad, name, fragment):
    kw = dict(STUDY)
    kw.update(bad)
    for fn in (inclined, inclined_closed_form):
        with pytest.raises(ValueError) as ei:
            fn(**kw)
        msg = str(ei.value)
        assert msg.startswith(name + " ") and fragment in msg


def test_invalid_inputs_traced_give_nan_and_mask():
    phis = jnp.array([D(24.0), D(30.0), D(31.0), -0.1, D(20.0)])
    hs = jnp.array([0.6, 0.6, 0.6, 0.6, -1.0])
    f = jax.jit(jax.vmap(lambda p, h: inclined(0.45, 0.1, h, p, 62e3, n_profile=2)))
    r = f(phis, hs)
    assert np.asarray(r.valid).tolist() == [True, False, False, False, False]
    assert np.isnan(np.asarray(r.efficacy)[1:]).all() and np.isnan(np.asarray(r.ps)[1:]).all()
    assert np.isnan(np.asarray(r.p_soil)[1:]).all() and np.isnan(np.asarray(r.p_pile)[1:]).all()
    assert abs(float(r.efficacy[0]) - float(inclined_closed_form(**STUDY).efficacy)) < 1e-12
    # check=False eagerly: same mask, no exception
    r2 = inclined(0.45, 0.1, hs, phis, 62e3, check=False, n_profile=2)
    assert np.asarray(r2.valid).tolist() == [True, False, False, False, False]
    np.testing.assert_array_equal(np.asarray(r2.efficacy), np.asarray(r.efficacy))
    # gradients stay finite for the valid lanes and are zero (not NaN) for the masked ones
    g = jax.grad(lambda p: jnp.nansum(inclined(0.45, 0.1, hs, p, 62e3, check=False, n_profile=2).efficacy))(phis)
    assert np.isfinite(np.asarray(g)).all() and float(g[0]) != 0.0 and float(g[2]) == 0.0
    # the closed form follows the same convention
    c = inclined_closed_form(0.45, 0.1, hs, phis, 62e3, check=False)
    assert np.asarray(c.valid).tolist() == [True, False, False, False, False]


def test_thin_embankment_threshold_continuity():
    s, b, phi, gamma = 0.45, 0.1, D(24.0), 62e3
    z0 = b / (2 * float(inclined_coefficients(phi).t))
    hs = np.array([z0 * (1 - 1e-9), z0, z0 * (1 + 1e-9), 0.5 * z0, 2 * z0])
    r = inclined(s, b, hs, phi, gamma)
    c = inclined_closed_form(s, b, hs, phi, gamma)
    assert _rel(r.efficacy, c.efficacy).max() < 1e-10
    E = np.asarray(r.efficacy)
    assert abs(E[0] - E[1]) < 1e-8 and abs(E[2] - E[1]) < 1e-8
    # below the threshold the surface is the start: Ps(h) = q and no geostatic part
    r_thin = inclined(s, b, 0.5 * z0, phi, gamma, 1e3)
    assert abs(float(r_thin.ps[-1]) - 1e3) < 1e-9


def test_limits_thin_high_small_b_small_span():
    s, phi, gamma = 0.45, D(24.0), 62e3
    n = float(inclined_coefficients(phi).n)
    # 1 mm embankment: finite, E -> m = b / s (no room for arching)
    r = inclined(s, 0.1, 1e-3, phi, gamma)
    assert np.isfinite(float(r.efficacy)) and abs(float(r.efficacy) - 0.1 / s) < 0.02
    assert _rel(r.efficacy, inclined_closed_form(s, 0.1, 1e-3, phi, gamma).efficacy) < 1e-10
    # 20 m: E -> 1 - (1 - m)^(n + 1) with a correction O(z0 / h)
    m = 0.1 / s
    r = inclined(s, 0.1, 20.0, phi, gamma)
    assert abs(float(r.efficacy) - (1 - (1 - m) ** (n + 1))) < 5e-3
    assert _rel(r.efficacy, inclined_closed_form(s, 0.1, 20.0, phi, gamma).efficacy) < 1e-10
    # b -> 0: E -> 0, p_soil -> gamma h, p_pile -> (1 + n) gamma h
    r = inclined(s, 1e-6, 0.6, phi, gamma)
    assert float(r.efficacy) < 1e-5
    assert abs(float(r.p_pile) / ((1 + n) * gamma * 0.6) - 1) < 1e-3
    # s - b -> 0: p_soil -> 0, E -> 1 (the ODE is singular at D = 0; still finite and accurate)
    for gap in (1e-3, 1e-5):
        r = inclined(0.1 + gap, 0.1, 0.6, phi, gamma)
        c = inclined_closed_form(0.1 + gap, 0.1, 0.6, phi, gamma)
        assert bool(r.valid) and float(r.efficacy) > 0.99 and _rel(r.efficacy, c.efficacy) < 1e-10
        assert int(r.num_steps) < 2000


def _fd(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


POINTS = [
    dict(s=0.45, b=0.10, h=0.60, phi=D(24.0), gamma=62e3, q=0.0),
    dict(s=0.45, b=0.10, h=0.60, phi=D(29.9), gamma=62e3, q=0.0),
    dict(s=0.45, b=0.10, h=1e-3, phi=D(24.0), gamma=62e3, q=0.0),
    dict(s=0.45, b=0.10, h=20.0, phi=D(24.0), gamma=62e3, q=2e4),
    dict(s=0.45, b=1e-4, h=0.60, phi=D(24.0), gamma=62e3, q=0.0),
    dict(s=0.1001, b=0.10, h=0.60, phi=D(24.0), gamma=62e3, q=0.0),
]


NAMES = ("s", "b", "h", "phi", "gamma", "q", "alpha", "ka")


def _E8(x, adjoint="reverse"):
    return inclined(*x[:6], alpha=x[6], ka=x[7], adjoint=adjoint, check=False, n_profile=2).efficacy


_G_REV = jax.jit(jax.grad(_E8))
_G_FWD = jax.jit(jax.jacfwd(lambda x: _E8(x, "forward")))
_G_CF = jax.jit(
    jax.grad(lambda x: inclined_closed_form(*x[:6], alpha=x[6], ka=x[7], check=False, n_profile=2).efficacy)
)
_G_CF_DEFAULT = jax.jit(jax.grad(lambda x: inclined_closed_form(*x, check=False, n_profile=2).efficacy))
_E_CF = jax.jit(lambda x: inclined_closed_form(*x[:6], alpha=x[6], ka=x[7], check=False, n_profile=2).efficacy)


@pytest.mark.parametrize("pt", POINTS, ids=["study", "phi29.9", "h1mm", "h20m", "b_small", "span_small"])
def test_gradients_match_finite_differences(pt):
    """d E / d (s, b, h, phi, gamma, q, alpha, ka): reverse mode and forward mode through diffrax vs the
    closed form's autodiff gradient vs central finite differences of the closed form (float64)."""
    pt = dict(pt, alpha=math.pi / 4 + pt["phi"] / 2, ka=math.tan(math.pi / 4 - pt["phi"] / 2) ** 2)
    x0 = jnp.array([pt[k] for k in NAMES])
    g_rev, g_fwd, g_cf = (np.asarray(f(x0)) for f in (_G_REV, _G_FWD, _G_CF))
    assert np.isfinite(g_rev).all() and np.isfinite(g_fwd).all()
    Ecf = lambda x: float(_E_CF(x))  # noqa: E731
    E0 = Ecf(x0)
    scales = [pt["s"], pt["b"], pt["h"], 1.0, pt["gamma"], pt["gamma"] * pt["h"], 1.0, pt["ka"]]
    for i, name in enumerate(NAMES):
        step = 1e-5 * scales[i]
        if name == "s":
            step = min(step, 1e-3 * (pt["s"] - pt["b"]))
        if name == "h":
            step = min(step, 1e-3 * pt["h"])
        e = np.zeros(len(NAMES))
        e[i] = step
        if name == "q" and pt["q"] == 0.0:  # q >= 0: one-sided second-order difference
            fd = (-3 * E0 + 4 * Ecf(x0 + e) - Ecf(x0 + 2 * e)) / (2 * step)
        else:
            fd = (Ecf(x0 + e) - Ecf(x0 - e)) / (2 * step)
        tol = 1e-6 * abs(fd) + 1e-9 * abs(E0) / step
        assert abs(g_cf[i] - fd) < tol, (name, g_cf[i], fd)
        tol_ad = 1e-7 * abs(g_cf[i]) + 1e-12 * abs(E0) / scales[i]
        assert abs(g_rev[i] - g_cf[i]) < tol_ad, (name, g_rev[i], g_cf[i])
        assert abs(g_fwd[i] - g_cf[i]) < tol_ad, (name, g_fwd[i], g_cf[i])
    # with the default alpha(phi), ka(phi) the total derivative follows the chain rule
    gd = np.asarray(_G_CF_DEFAULT(x0[:6]))
    dka = -math.tan(math.pi / 4 - pt["phi"] / 2) / math.cos(math.pi / 4 - pt["phi"] / 2) ** 2
    assert abs(gd[3] - (g_rev[3] + 0.5 * g_rev[6] + dka * g_rev[7])) < 1e-7 * abs(gd[3]) + 1e-12
    np.testing.assert_allclose(gd[[0, 1, 2, 4, 5]], g_rev[[0, 1, 2, 4, 5]], rtol=1e-7, atol=1e-14)


# ---------------------------------------------------------------------------------------------------
# stiffness near phi = 30 deg
# ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("phi_deg", [29.5, 29.9])
def test_default_solver_near_30_degrees(phi_deg):
    r = inclined(0.45, 0.1, 0.6, D(phi_deg), 62e3)
    c = inclined_closed_form(0.45, 0.1, 0.6, D(phi_deg), 62e3)
    assert _rel(r.efficacy, c.efficacy) < 1e-8 and _rel(r.p_soil, c.p_soil) < 1e-8
    assert int(r.num_steps) <= 200


def test_stiff_fixed_step_explicit_blows_up_implicit_does_not():
    """At phi = 29.9 deg the decay rate in tau is lambda ~ 2 kappa z0 / (s - b) ~ 42: with 8 constant
    steps (dt lambda ~ 5) Euler (stable for dt lambda < 2) and Tsit5 (< ~3.5) amplify the error by
    |R(-dt lambda)| > 1 per step and blow up; implicit Euler (L-stable) does not."""
    args = (0.45, 0.1, 0.6, D(29.9), 62e3)
    exact = float(inclined_closed_form(*args).p_soil)
    cst = dict(stepsize_controller=diffrax.ConstantStepSize(), dt0=1 / 8, n_profile=2, check=False)
    for solver in (diffrax.Euler(), diffrax.Tsit5()):
        ps = float(inclined(*args, solver=solver, **cst).p_soil)
        assert not (abs(ps / exact - 1) < 10)  # off by orders of magnitude (or NaN)
    ie = diffrax.ImplicitEuler(root_finder=diffrax.VeryChord(rtol=1e-10, atol=1e-12, norm=optx.max_norm))
    ps = float(inclined(*args, solver=ie, **cst).p_soil)
    assert abs(ps / exact - 1) < 0.01


def test_extreme_stiffness_explicit_step_count_grows_implicit_bounded():
    """phi = 29.999 deg with b / s = 2/3 (lambda ~ 3e4): adaptive explicit solvers are stability-limited
    (thousands of steps; fail with max_steps = 1000), Kvaerno5 is not."""
    args = (0.45, 0.3, 0.6, D(29.999), 62e3)
    c = inclined_closed_form(*args)
    kw = dict(rtol=1e-8, atol=1e-10, n_profile=2)
    r = inclined(*args, solver=diffrax.Dopri8(), check=False, **kw)
    assert int(r.num_steps) > 2000 and bool(r.valid)
    with pytest.raises(RuntimeError, match="max_steps"):
        inclined(*args, solver=diffrax.Tsit5(), max_steps=1000, **kw)
    bad = inclined(*args, solver=diffrax.Tsit5(), max_steps=1000, check=False, **kw)
    assert not bool(bad.valid) and np.isnan(float(bad.efficacy))
    k = inclined(*args, solver=diffrax.Kvaerno5(), **kw)
    assert int(k.num_steps) < 300 and _rel(k.efficacy, c.efficacy) < 1e-10 and _rel(k.p_soil, c.p_soil) < 1e-8
