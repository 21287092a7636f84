"""The step's named choices (Config.damping_law, Config.servo_stiffness), parameters a Config compiles out
(pembjax.dem.parameters.check_params), and the one uniform/per-particle stiffness helper (dem.stiffness)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pembjax import calibrate, dem, store
from pembjax.dem import engine, run_checkpoints, stiffness, walls

from calibration_reference_cycle import make_batched_smooth_step  # the calibration's former copy

from dem_helpers import KN, KS, RHO, compressed_box, lattice_packing


def _smooth(v_eps, w_eps):
    """The calibration's choices as Config fields (tanh damping, fixed servo contact count)."""
    return dict(damping_law="tanh", damping_v_eps=v_eps, damping_w_eps=w_eps, servo_stiffness="fixed")


def _differing_leaves(a, b):
    return [
        f.name
        for f in dataclasses.fields(a)
        if not np.array_equal(np.asarray(getattr(a, f.name)), np.asarray(getattr(b, f.name)))
    ]


# ------------------------------------------------------------ the calibration's cycle, composed


@pytest.fixture(scope="module")
def biaxial():
    """A 36-disk biaxial problem of the calibration (two confining stresses: a batch of 2)."""
    pos, r = lattice_packing(6, 6, seed=2, jitter=3e-4)
    pos = pos - pos.min(0) + r.max()
    w, h = float((pos[:, 0] + r).max()), float((pos[:, 1] + r).max())
    return calibrate.make_problem(
        [(pos, r)], w, h, (20e3, 40e3), axial_strain=0.002, n_records=2, consolidation_steps=300
    )


def test_composed_step_is_the_calibrations_smooth_cycle_bit_for_bit(biaxial):
    pb = biaxial
    n_ref = jnp.asarray(pb.info["n_ref"])  # (B, W) fixed servo contact counts
    w_eps = pb.v_eps / float(pb.info["d_mean"] / 2)
    opts = _smooth(pb.v_eps, w_eps)
    run = lambda step, n: jax.jit(lambda s, p: engine.scan_steps(step, s, p, n))  # noqa: E731
    # consolidation (three servo walls), then shear (two servo walls and the moving platen)
    ref = run(make_batched_smooth_step(pb.cfg_c, n_ref, pb.v_eps, w_eps), 300)(pb.state0, pb.params_c)
    new = run(engine.make_batched_step(pb.cfg_c.replace(**opts)), 300)(
        pb.state0, pb.params_c.replace(servo_contacts=n_ref)
    )
    assert int(np.max(ref.n_rebuilds)) > 1 and float(jnp.max(ref.fn)) > 0  # contacts formed, lists rebuilt
    assert _differing_leaves(ref, new) == []
    ref_s = run(make_batched_smooth_step(pb.cfg_s, n_ref, pb.v_eps, w_eps), 300)(ref, pb.params_s)
    new_s = run(engine.make_batched_step(pb.cfg_s.replace(**opts)), 300)(new, pb.params_s.replace(servo_contacts=n_ref))
    assert _differing_leaves(ref_s, new_s) == []
    assert not np.array_equal(np.asarray(ref_s.wall_p0), np.asarray(ref.wall_p0))  # the platen moved
    # the engine's default cycle is another one (the test sees the options)
    plain = run(engine.make_batched_step(pb.cfg_c), 300)(pb.state0, pb.params_c)
    assert "pos" in _differing_leaves(ref, plain)


def test_servo_stiffness_rules():
    pos, r = lattice_packing(3, 3)
    sc = dem.Scene(pos, r, density=RHO)
    sc.add_wall((0, 0), (1, 0), kind="plane")
    sc.add_wall((0, 0.1), (0, 0), kind="plane", mode="servo", servo_stress=1e4, servo_length=0.1)
    cfg, st, pr = sc.build(kn=KN, ks=KS, gravity=None)
    kc = jnp.array([3.0e7, 5.0e7])
    assert walls.servo_stiffness(cfg, pr, kc) is kc
    fixed = cfg.replace(servo_stiffness="fixed")
    pr_f = pr.replace(servo_contacts=jnp.array([2.0, 3.0]))
    k = float(KN) * float(pr.wall_kn[0]) / (float(KN) + float(pr.wall_kn[0]))
    np.testing.assert_allclose(np.asarray(walls.servo_stiffness(fixed, pr_f, kc)), [2 * k, 3 * k], rtol=1e-15)
    # the fixed rule reads params.servo_contacts, the default rule does not trace it
    for c, p, used in ((cfg, pr, False), (fixed, pr_f, True)):
        jaxpr = jax.make_jaxpr(engine.make_step(c))(st, p).jaxpr
        var = jaxpr.invars[
            len(jax.tree_util.tree_leaves(st)) + list(dem.Params.__dataclass_fields__).index("servo_contacts")
        ]
        assert any(v is var for eq in jaxpr.eqns for v in eq.invars) is used


@pytest.fixture(scope="module")
def loaded_box():
    cfg, st, pr = compressed_box(5, 5, seed=2, mu=0.3, damping=0.7, dt=1e-5)
    # the top wall moves down at 2 cm/s during the steps (as in tests/test_dem_gradients.py)
    return cfg, st, pr.replace(wall_velocity=pr.wall_velocity.at[2].set(jnp.array([0.0, -0.02])))


def test_tanh_damping_derivatives_match_central_differences(loaded_box):
    """With the smooth law, forward-mode derivatives of a wall force after 500 damped steps w.r.t. kn, ks,
    mu equal central differences (the default sign law's do not here: measured relative errors 0.4-1.7
    at any step h, the point of the smooth law)."""
    cfg, st, pr = loaded_box
    smooth = cfg.replace(damping_law="tanh", damping_v_eps=1e-3, damping_w_eps=0.5)
    step = engine.make_step(smooth)

    def f(theta):
        p = pr.replace(kn=theta[0], ks=theta[1], mu=theta[2])
        return engine.scan_steps(step, st, p, 500).wall_force[2, 1]

    theta = jnp.array([float(pr.kn), float(pr.ks), float(pr.mu)])
    fj = jax.jit(f)
    val = float(fj(theta))
    assert abs(val) > 1.0  # the wall carries load
    sign_val = float(jax.jit(lambda p: engine.scan_steps(engine.make_step(cfg), st, p, 500).wall_force[2, 1])(pr))
    assert val != sign_val  # the law is in effect
    jac = np.asarray(jax.jit(jax.jacfwd(f))(theta))
    for k, name in enumerate(("kn", "ks", "mu")):
        h = 1e-7 * float(theta[k])
        e = jnp.zeros(3).at[k].set(h)
        fd = (float(fj(theta + e)) - float(fj(theta - e))) / (2 * h)
        assert abs(jac[k] - fd) <= 1e-3 * abs(fd), (name, jac[k], fd)


# ------------------------------------------------------------ Config validation of the choices


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(damping_law="viscous"), r"damping_law must be one of \('sign', 'tanh'\)"),
        (dict(damping_law="tanh"), "damping_v_eps must be > 0 m/s"),
        (dict(damping_law="tanh", damping_v_eps=1e-3), "damping_w_eps must be > 0 rad/s"),
        (dict(damping_law="tanh", damping_v_eps=float("nan"), damping_w_eps=1.0), "damping_v_eps must be > 0"),
        (dict(damping_v_eps=1e-3), "damping_v_eps is the width of damping_law='tanh'"),
        (
            dict(damping_law="tanh", damping_v_eps=1e-3, damping_w_eps=1.0, local_damping=False),
            "needs local_damping=True",
        ),
        (dict(servo_stiffness="mean"), r"servo_stiffness must be one of \('contacts', 'fixed'\)"),
        (dict(servo_stiffness="fixed"), "servo_stiffness='fixed' needs a servo wall"),
    ],
)
def test_config_refuses_bad_or_compiled_out_choices(kw, match):
    with pytest.raises(ValueError, match=match):
        dem.Config(n=4, nbr_capacity=4, cell_capacity=4, box=(0, 1, 0, 1), cell_size=0.5, skin=0.01, **kw)


def test_config_with_choices_is_hashable_and_defaults_are_the_pfc_cycle():
    c = dem.Config(n=4, nbr_capacity=4, cell_capacity=4, box=(0, 1, 0, 1), cell_size=0.5, skin=0.01)
    assert (c.damping_law, c.damping_v_eps, c.damping_w_eps, c.servo_stiffness) == ("sign", 0.0, 0.0, "contacts")
    t = c.replace(damping_law="tanh", damping_v_eps=1e-3, damping_w_eps=1.0)
    assert hash(t) == hash(c.replace(damping_law="tanh", damping_v_eps=1e-3, damping_w_eps=1.0)) and t != c


# ------------------------------------------------------------ parameters the Config compiles out


@pytest.fixture(scope="module")
def bare():
    """A packing with overlaps (it pushes apart: contacts), a floor, no gravity, damping or dashpots."""
    pos, r = lattice_packing(4, 4, spacing=0.0046)
    sc = dem.Scene(pos, r, density=RHO)
    sc.add_wall((0, 0.003), (1, 0.003), kind="plane")
    cfg, st, pr = sc.build(kn=KN, ks=KS, gravity=None, damping=0.0, dt=1e-5, max_overlap=0.5)
    assert not (cfg.gravity or cfg.local_damping or cfg.dashpots) and cfg.uniform_stiffness
    return cfg, st, pr


@pytest.mark.parametrize(
    "leaf, value, match",
    [
        ("gravity", [0.0, -9.81], r"gravity is \[0.0, -9.81\] m/s\^2 but the Config has gravity=False"),
        ("damping", 0.7, "damping is 0.7 but the Config has local_damping=False"),
        ("beta_n", 0.1, "beta_n/beta_s given but the Config has dashpots=False"),
        ("kn", np.full(16, KN), r"kn is per-particle \(shape \(16,\)\) but the Config has uniform_stiffness=True"),
        ("servo_contacts", [3.0], "servo_contacts is \\[3.0\\] but the Config has servo_stiffness='contacts'"),
        ("mu", 0.5, "mu/wall_mu is non-zero but the Config has friction=False"),
        ("wall_mu", [0.5], "mu/wall_mu is non-zero but the Config has friction=False"),
    ],
)
def test_a_compiled_out_parameter_is_refused(bare, leaf, value, match):
    cfg, st, pr = bare
    if leaf in ("mu", "wall_mu"):
        cfg, pr = cfg.replace(friction=False), pr.replace(mu=jnp.zeros_like(pr.mu), wall_mu=jnp.zeros_like(pr.wall_mu))
    bad = pr.replace(**{leaf: jnp.asarray(value, pr.dt.dtype)})
    with pytest.raises(ValueError, match=match):
        dem.run(cfg, st, bad, 10, chunk=10)  # before any step
    with pytest.raises(ValueError, match=match):
        dem.check_params(cfg, bad)
    if leaf != "kn":  # (kn arrays: make_params's own message)
        with pytest.raises(ValueError, match=match):
            dem.make_params(cfg, **{leaf: value})


def test_friction_compiled_out_gives_the_mu_0_run(bare):
    """friction=False: the frictionless cycle without the tangential spring is the mu = 0 cycle, bit for
    bit (positions, velocities, normal forces, wall forces), and keeps no shear history."""
    cfg, st, pr = bare
    zero = pr.replace(mu=jnp.zeros_like(pr.mu), wall_mu=jnp.zeros_like(pr.wall_mu))
    for steps in (20, 150):  # in contact; then flown apart (no damping, no gravity), relisted
        a = dem.run(cfg, st, zero, steps, chunk=10).state
        b = dem.run(cfg.replace(friction=False), st, zero, steps, chunk=10).state
        for name in ("pos", "vel", "omega", "fn", "wall_force", "wall_fn"):
            np.testing.assert_array_equal(np.asarray(getattr(b, name)), np.asarray(getattr(a, name)), err_msg=name)
        assert float(jnp.max(jnp.abs(b.shear))) == 0.0 and float(jnp.max(jnp.abs(b.wall_shear))) == 0.0
        assert float(jnp.max(a.fn)) > 0 if steps == 20 else int(a.n_rebuilds) > int(st.n_rebuilds)
    # the default stays out of the checkpoint key (old checkpoints resume); the choice is named
    assert "friction" not in run_checkpoints.checkpoint_key(cfg, st, zero)["config"]
    assert run_checkpoints.checkpoint_key(cfg.replace(friction=False), st, zero)["config"]["friction"] is False


def test_make_params_defaults_follow_the_config(bare):
    cfg, st, pr = bare
    p = dem.make_params(cfg)  # no gravity, no damping: zeros, no error
    assert np.all(np.asarray(p.gravity) == 0) and float(p.damping) == 0.0
    on = dem.make_params(cfg.replace(gravity=True, local_damping=True))
    np.testing.assert_array_equal(np.asarray(on.gravity), [0.0, -9.81])
    assert float(on.damping) == 0.7
    with pytest.raises(ValueError, match="per-particle kn/ks/mu need Config\\(uniform_stiffness=False\\); ks"):
        dem.make_params(cfg, ks=np.full(cfg.n, KS))
    with pytest.raises(ValueError, match=r"servo_contacts must be in \[1.0, inf\)"):
        dem.make_params(cfg, servo_contacts=0.5)
    # a batch of uniform parameters is not per-particle
    stack = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), pr)
    dem.check_params(cfg, stack, batched=True)
    with pytest.raises(ValueError, match="kn is per-particle"):
        dem.check_params(cfg, stack)


def test_gradient_with_respect_to_compiled_out_leaves_is_exactly_zero(bare):
    cfg, st, pr = bare
    step = engine.make_step(cfg)

    def f(p):
        s = engine.scan_steps(step, st, p, 50)
        return jnp.sum(s.pos**2) + jnp.sum(s.wall_force)

    # traced values are not checked: a gradient at a compiled-out leaf's non-zero value is allowed, and 0
    p = pr.replace(gravity=jnp.array([0.0, -9.81]), damping=jnp.asarray(0.7))
    g = jax.jit(jax.grad(f))(p)
    for leaf in ("gravity", "damping", "beta_n", "beta_s", "servo_contacts", "servo_gain"):
        assert np.all(np.asarray(getattr(g, leaf)) == 0.0), leaf
    assert float(g.kn) != 0.0  # the contacts are seen


# ------------------------------------------------------------ checkpoint keys of the choices


def test_checkpoint_keys_leave_default_choices_out_and_name_others(bare, tmp_path):
    cfg, st, pr = bare
    key = run_checkpoints.checkpoint_key(cfg, st, pr)
    for name in ("damping_law", "damping_v_eps", "damping_w_eps", "servo_stiffness"):
        assert name not in key["config"]
    assert "servo_contacts" not in key["params"]
    # the key of the default cycle is the Config's full canonical form before the choices existed
    old = {k: v for k, v in store.canonical(cfg).items() if k not in dem.types.STEP_OPTION_DEFAULTS}
    assert store.canonical(key["config"]) == old
    # a Config with a choice is another run: its checkpoint is refused for the default cycle
    on = cfg.replace(local_damping=True)
    smooth = on.replace(damping_law="tanh", damping_v_eps=1e-3, damping_w_eps=1.0)
    assert run_checkpoints.checkpoint_key(smooth, st, pr)["config"]["damping_law"] == "tanh"
    p = str(tmp_path / "ck.npz")
    dem.run(smooth, st, pr, 20, chunk=10, checkpoint=p)
    with pytest.raises(store.StoreMismatch, match="damping_law"):
        dem.run(on, st, pr, 20, chunk=10, checkpoint=p)
    again = dem.run(smooth, st, pr, 20, chunk=10, checkpoint=p)
    assert again.resumed and again.config.damping_law == "tanh"


# ------------------------------------------------------------ uniform or per-particle stiffness


def test_stiffness_helper_is_the_one_decision():
    cfg = dem.Config(n=3, nbr_capacity=4, cell_capacity=4, box=(0, 1, 0, 1), cell_size=0.5, skin=0.01)
    per = cfg.replace(uniform_stiffness=False)
    assert stiffness.is_uniform(1.0, 2.0, 0.5) and not stiffness.is_uniform(np.ones(3), 2.0, 0.5)
    pr = dem.make_params(per, kn=np.array([1e7, 2e7, 4e7]), ks=1e7, mu=np.array([0.1, 0.5, 0.3]))
    i, j = jnp.array([0, 1]), jnp.array([1, 2])
    kn_c, ks_c, mu_c = stiffness.pair_values(per, pr, i, j)
    np.testing.assert_allclose(np.asarray(kn_c), [1e7 * 2e7 / 3e7, 2e7 * 4e7 / 6e7], rtol=1e-15)
    np.testing.assert_allclose(np.asarray(ks_c), [5e6, 5e6], rtol=1e-15)
    np.testing.assert_array_equal(np.asarray(mu_c), [0.1, 0.3])
    uni = dem.make_params(cfg, kn=2e7, ks=1e7, mu=0.4)
    assert [float(x) for x in stiffness.pair_values(cfg, uni, i, j)] == [1e7, 5e6, 0.4]
    assert [float(x) for x in stiffness.particle_values(cfg, uni, i)] == [2e7, 1e7, 0.4]  # no gather
    with pytest.raises(ValueError, match=r"kn must be a scalar or have shape \(3,\)"):
        dem.make_params(per, kn=np.ones(4) * 1e7)


def test_per_particle_equal_values_give_the_uniform_run(bare):
    """Both forms of the kernels (pair, wall, runner's overlap check) agree to rounding."""
    cfg, st, pr = bare
    per = cfg.replace(uniform_stiffness=False)
    pp = pr.replace(kn=jnp.full(cfg.n, KN), ks=jnp.full(cfg.n, KS), mu=jnp.full(cfg.n, float(pr.mu)))
    a = dem.run(cfg, st, pr, 100, chunk=100).state
    b = dem.run(per, st, pp, 100, chunk=100).state
    np.testing.assert_allclose(np.asarray(b.pos), np.asarray(a.pos), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(b.fn), np.asarray(a.fn), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(
        float(dem.observables.strain_energy(per, b, pp)), float(dem.observables.strain_energy(cfg, a, pr)), rtol=1e-12
    )
