"""The mixed-precision mode (Config.contact_dtype="float32" with dtype="float64"): float64 geometry and
integration, float32 contact law and gather. Checked against the float64 step on a loaded frictional
packing: the state stays float64, the forces agree to float32's resolution of the contact forces, the
default Config is untouched, derivatives flow through the casts, and bad values are refused. Its error over
whole scenes (trajectories, the biaxial friction angle, a trapdoor E) is statistical:
benchmarks/mixed_precision.py, benchmarks/mixed_precision.md."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pembjax import dem
from pembjax.dem import contact, engine, run_checkpoints
from pembjax.dem.types import STEP_OPTION_DEFAULTS

from dem_helpers import compressed_box

F32_EPS = float(np.finfo(np.float32).eps)


@pytest.fixture(scope="module")
def box():
    """A jammed 64-disk packing in four plane walls, friction on, moving (velocities and spins)."""
    cfg, st, pr = compressed_box(8, 8, seed=3, mu=0.5, damping=0.0)
    rng = np.random.default_rng(0)
    st = st.replace(
        vel=jnp.asarray(1e-3 * rng.standard_normal(st.vel.shape)),
        omega=jnp.asarray(0.5 * rng.standard_normal(st.omega.shape)),
    )
    st = jax.jit(engine.make_advance(cfg), static_argnums=2)(st, pr, 20)  # the shear springs load
    return cfg, st, pr


def test_forces_agree_with_float64_to_float32_resolution(box):
    cfg, st, pr = box
    f64, t64, s64, fn64 = contact.pair_forces(cfg, pr, st)
    mixed = cfg.replace(contact_dtype="float32")
    f32, t32, s32, fn32 = contact.pair_forces(mixed, pr, st)
    assert f32.dtype == t32.dtype == s32.dtype == fn32.dtype == jnp.float64  # back in the state's dtype
    scale = float(jnp.max(fn64))  # the largest contact force [N]
    assert scale > 0 and int(jnp.sum(fn64 > 0)) > 100
    err = float(jnp.max(jnp.abs(f32 - f64)))
    # each particle's force is a sum of a few contact forces, each rounded to float32
    assert 0 < err < 16 * F32_EPS * scale, (err, scale)
    assert float(jnp.max(jnp.abs(fn32 - fn64))) < 4 * F32_EPS * scale
    assert float(jnp.max(jnp.abs(s32 - s64))) <= 4 * F32_EPS * float(jnp.max(jnp.abs(s64)))
    assert float(jnp.max(jnp.abs(t32 - t64))) < 16 * F32_EPS * scale * float(jnp.max(st.radius))


def test_state_stays_float64_and_follows_float64_for_a_few_steps(box):
    cfg, st, pr = box
    adv = lambda c: jax.jit(engine.make_advance(c), static_argnums=2)  # noqa: E731
    a = adv(cfg)(st, pr, 50)
    b = adv(cfg.replace(contact_dtype="float32"))(st, pr, 50)
    for f in ("pos", "vel", "omega", "shear", "fn", "wall_fn"):
        assert getattr(b, f).dtype == jnp.float64, f
    moved = float(jnp.max(jnp.abs(a.pos - st.pos)))
    assert moved > 1e-8
    # 50 steps: the float32 rounding of the forces (1e-7 relative) moves the disks by far less than they move
    assert float(jnp.max(jnp.abs(b.pos - a.pos))) < 1e-4 * moved
    assert not np.array_equal(np.asarray(a.pos), np.asarray(b.pos))  # and it is another computation


def test_default_config_is_float64_throughout_and_keys_unchanged(box):
    cfg, st, pr = box
    assert cfg.contact_dtype is None and STEP_OPTION_DEFAULTS["contact_dtype"] is None
    # checkpoint keys of the default cycle are those written before the mode existed; the mode is in its own
    assert "contact_dtype" not in run_checkpoints.checkpoint_key(cfg, st, pr)["config"]
    key = run_checkpoints.checkpoint_key(cfg.replace(contact_dtype="float32"), st, pr)
    assert key["config"]["contact_dtype"] == "float32"


def test_derivative_through_the_mixed_step_matches_float64(box):
    cfg, st, pr = box
    mixed = cfg.replace(contact_dtype="float32")

    def wall_force(c, kn):
        step = engine.make_step(c)
        s = engine.scan_steps(step, st, pr.replace(kn=kn), 10)
        return jnp.sum(s.wall_fn)

    g64 = jax.grad(lambda k: wall_force(cfg, k))(pr.kn)
    g32 = jax.grad(lambda k: wall_force(mixed, k))(pr.kn)
    assert np.isfinite(float(g32)) and float(g64) != 0
    assert abs(float(g32) / float(g64) - 1) < 1e-4


def test_bad_values_are_refused():
    cfg, _, _ = dem.Scene(np.array([[0.0, 0.0]]), np.array([0.002])).build(gravity=None)
    with pytest.raises(ValueError, match="contact_dtype must be None or 'float32'"):
        cfg.replace(contact_dtype="float16")
    with pytest.raises(ValueError, match="mixed mode of dtype='float64'"):
        cfg.replace(dtype="float32", contact_dtype="float32")


def test_the_shear_spring_keeps_increments_float32_would_drop():
    """A spring of 1e-7 m (1 N, below the Coulomb cap of 5 N) creeping by 2e-15 m per step, under half of
    float32's spacing at 1e-7 m (7.1e-15 m): the mixed law accumulates it in float64 like the float64 law;
    a float32 spring would not move."""
    f32, f64 = jnp.float32, jnp.float64
    one = lambda v, d: jnp.asarray([v], d)  # noqa: E731
    law = lambda d, shear: contact.linear_contact(  # noqa: E731
        one(1e-6, d),
        one(1.0, d),
        one(0.0, d),
        one(0.0, d),
        one(2e-15 / 1e-5, d),
        None,
        shear,
        jnp.asarray([True]),
        one(1e7, d),
        one(1e7, d),
        one(0.5, d),
        jnp.asarray(1e-5, d),
    )
    s64 = s32 = jnp.asarray([1e-7], f64)
    s_low = jnp.asarray([1e-7], f32)
    for _ in range(10):
        s64 = law(f64, s64)[4]
        s32 = law(f32, s32)[4]  # the mixed mode: float32 law, float64 spring
        s_low = law(f32, s_low)[4]  # a float32 spring
    assert s32.dtype == f64 and s_low.dtype == f32
    assert abs(float(s64[0]) - 1e-7 - 2e-14) < 1e-22
    assert abs(float(s32[0]) - float(s64[0])) < 1e-6 * 2e-14  # the increments' own float32 rounding
    assert float(s_low[0]) == float(jnp.asarray(1e-7, f32))  # float32 drops every one of them
