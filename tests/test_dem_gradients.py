"""Derivatives through the DEM (kn, ks, mu): forward and reverse mode against central differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pembjax.dem import engine

from dem_helpers import compressed_box

N_STEPS = 500


@pytest.fixture(scope="module")
def scene():
    cfg, st, pr = compressed_box(5, 5, seed=2, mu=0.3, damping=0.0, dt=1e-5)
    # load the packing: the top wall moves down at 2 cm/s during the 500 steps
    pr = pr.replace(wall_velocity=pr.wall_velocity.at[2].set(jnp.array([0.0, -0.02])))
    return cfg, st, pr


def _observable(cfg, st, pr, checkpoint_every=0):
    step = engine.make_step(cfg)

    def f(theta):
        p = pr.replace(kn=theta[0], ks=theta[1], mu=theta[2])
        out = engine.scan_steps(step, st, p, N_STEPS, checkpoint_every=checkpoint_every)
        return out.wall_force[2, 1]  # vertical force on the moving top wall [N]

    return f


def test_forward_and_reverse_mode_match_central_differences(scene):
    cfg, st, pr = scene
    f = _observable(cfg, st, pr)
    theta = jnp.array([float(pr.kn), float(pr.ks), float(pr.mu)])
    val = float(jax.jit(f)(theta))
    assert abs(val) > 1.0  # the wall carries load
    jac_fwd = np.asarray(jax.jit(jax.jacfwd(f))(theta))
    grad_rev = np.asarray(jax.jit(jax.grad(f))(theta))
    fd = []
    fj = jax.jit(f)
    for k in range(3):
        h = 1e-6 * float(theta[k])
        e = jnp.zeros(3).at[k].set(h)
        fd.append((float(fj(theta + e)) - float(fj(theta - e))) / (2 * h))
    fd = np.array(fd)
    scale = np.abs(fd) * np.asarray(theta)  # sensitivities in "per relative change" units
    for k, name in enumerate(("kn", "ks", "mu")):
        tol = 1e-4 * max(abs(fd[k]), 1e-3 * np.max(scale) / float(theta[k]))
        assert abs(jac_fwd[k] - fd[k]) <= tol, (name, jac_fwd[k], fd[k])
        assert abs(grad_rev[k] - fd[k]) <= tol, (name, grad_rev[k], fd[k])
    np.testing.assert_allclose(jac_fwd, grad_rev, rtol=1e-9, atol=1e-12 * np.max(np.abs(fd)))


def test_checkpointed_reverse_mode_gives_the_same_gradient(scene):
    cfg, st, pr = scene
    theta = jnp.array([float(pr.kn), float(pr.ks), float(pr.mu)])
    g_plain = jax.jit(jax.grad(_observable(cfg, st, pr)))(theta)
    g_ck = jax.jit(jax.grad(_observable(cfg, st, pr, checkpoint_every=50)))(theta)
    np.testing.assert_allclose(np.asarray(g_ck), np.asarray(g_plain), rtol=1e-10)


def test_vmap_over_friction(scene):
    cfg, st, pr = scene
    step = engine.make_step(cfg)

    def fy(mu):
        return engine.scan_steps(step, st, pr.replace(mu=mu), 200).wall_force[2, 1]

    mus = jnp.array([0.1, 0.3, 0.6])
    batched = np.asarray(jax.jit(jax.vmap(fy))(mus))
    single = np.array([float(jax.jit(fy)(m)) for m in mus])
    np.testing.assert_allclose(batched, single, rtol=1e-12)
