"""Gradient calibration of (kn, ks, mu) on biaxial curves (pembjax.calibrate): loader, loss, gradients, fit."""
import numpy as np
import pytest
import jax
import jax.numpy as jnp

from pembjax import calibrate as cal
from pembjax.scenes import biaxial as bx

SIZE = 0.03


# ------------------------------------------------------------------------------------------ CSV loader

def _write(tmp_path, text, name="t.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, match", [
    ("", "empty"),
    ("sigma3,axial_strain\n20000,0.01\n", r"missing column\(s\) \['q'\]"),
    ("sigma3,axial_strain,q\n", "no data rows"),
    ("sigma3,axial_strain,q\n20000,0.0,0\n20000,abc,1\n", r":3: column 'axial_strain' is not a number"),
    ("sigma3,axial_strain,q\n20000,0.0,0\n20000,0.01,nan\n", "not finite"),
    ("sigma3,axial_strain,q\n-5,0.0,0\n-5,0.01,1\n", "sigma3 must be > 0"),
    ("sigma3,axial_strain,q\n20000,0.0,0\n", "need at least 2"),
    ("sigma3,axial_strain,q\n20000,0.0,0\n20000,0.0,1\n", "repeated axial_strain"),
    ("sigma3,axial_strain,q\n20000,0.0\n", "2 fields, the header has 3"),
])
def test_target_csv_errors(tmp_path, text, match):
    with pytest.raises(cal.TargetError, match=match):
        cal.load_target_csv(_write(tmp_path, text))


def test_target_csv_missing_file(tmp_path):
    with pytest.raises(cal.TargetError, match="no such file"):
        cal.load_target_csv(tmp_path / "nope.csv")


def test_target_csv_round_trip_and_sorting(tmp_path):
    p = _write(tmp_path, "# comment\nq,sigma3,axial_strain,volumetric_strain\n"
                         "200,40000,0.02,0.001\n100,40000,0.01,0.0005\n50,20000,0.01,0.0\n80,20000,0.02,-0.001\n")
    t = cal.load_target_csv(p)
    np.testing.assert_array_equal(t.confining, [20000.0, 40000.0])
    e, q, v = t.curves[40000.0]
    np.testing.assert_array_equal(e, [0.01, 0.02])
    np.testing.assert_array_equal(q, [100, 200])
    np.testing.assert_array_equal(v, [0.0005, 0.001])
    t.to_csv(tmp_path / "out.csv", comment="in-silico")
    t2 = cal.load_target_csv(tmp_path / "out.csv")
    for s3 in t.confining:
        for a, b in zip(t.curves[s3], t2.curves[s3]):
            np.testing.assert_array_equal(a, b)


# --------------------------------------------------------------------------------------- DEM problems

@pytest.fixture(scope="module")
def tiny():
    """A 64-disk sample pre-consolidated on the host, a short horizon (50 re-consolidation + 108 shear
    steps: the exact-AD regime, tangent_decay=1) and its in-silico Table 1 target."""
    packs = [bx.biaxial_sample(SIZE, seed=0, stages=8, steps_per_stage=500)[:2]]
    pb = cal.make_problem(packs, SIZE, SIZE, (20e3, 40e3), axial_strain=0.002, n_records=2,
                          consolidation_steps=50, tangent_decay=1.0, preconsolidation_steps=3000)
    tgt = cal.target_from_simulation(pb)
    res = cal.make_residuals(pb, tgt)
    return pb, tgt, res, cal.make_value(res), cal.make_value_and_grad(res, "fwd")


def test_forward_model_consolidates_and_loads(tiny):
    pb, tgt, *_ = tiny
    out = cal.simulate(pb)
    np.testing.assert_allclose(out["sigma3_c"], np.tile(pb.confining, pb.n_packings), rtol=0.01)
    assert np.all(out["q"][:, -1] > 0.05 * pb.confining)       # the platen loads the sample
    assert np.all(np.diff(out["eps_a"], axis=1) > 0)


def test_loss_is_zero_at_the_true_parameters(tiny):
    _, _, _, val, _ = tiny
    L, r, _ = val(jnp.zeros(3))
    assert float(L) < 1e-20     # same graph, same parameters (up to the jit's roundoff)
    assert float(val(jnp.log(jnp.array([1.1, 1.0, 1.0])))[0]) > 1e-6


def test_gradient_matches_central_differences(tiny):
    _, _, _, val, vg = tiny
    z = jnp.log(jnp.array([0.8, 1.2, 0.85]))
    L, g, r, J, aux = vg(z)
    assert J.shape == (r.shape[0], 3)
    np.testing.assert_allclose(2 * J.T @ r / r.shape[0], g, rtol=1e-12)
    fd = []
    for k in range(3):
        e = jnp.zeros(3).at[k].set(1e-6)
        fd.append((float(val(z + e)[0]) - float(val(z - e)[0])) / 2e-6)
    np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-4, atol=1e-3 * np.max(np.abs(fd)))


def test_short_calibration_from_30_percent_off_improves_the_loss(tiny):
    pb, tgt, res, _, vg = tiny
    theta0 = cal.THETA_REF * np.array([0.7, 1.3, 0.7])
    out = cal.calibrate(pb, tgt, theta0, method="lm", iters=4, residuals=res, value_and_grad=vg)
    assert out.loss < 1e-2 * out.loss0, out.history
    assert abs(out.theta[0] / cal.TABLE1["kn"] - 1) < 0.05
    assert np.all(np.isfinite(out.se_rel))
    assert [h["iter"] for h in out.history] == list(range(len(out.history)))


def test_truncated_tangent_keeps_the_primal_and_cli_writes_outputs(tiny, tmp_path):
    """tangent_decay changes derivatives only; the CLI's pieces (CSV history, plot) work on the tiny case."""
    pb, tgt, res, val, _ = tiny
    res0 = cal.make_residuals(pb, tgt, tangent_decay=0.0)
    z = jnp.log(jnp.array([0.9, 1.1, 0.9]))
    np.testing.assert_allclose(np.asarray(jax.jit(lambda z_: res0(z_)[0])(z)), np.asarray(val(z)[1]), rtol=1e-9,
                               atol=1e-12)
    from pembjax.calibrate import cli
    hist = [dict(iter=0, evals=1, loss=1.0, kn=1.0, ks=2.0, mu=0.5, grad_norm=1.0, wall_s=0.1)]
    cli.write_history(tmp_path / "h.csv", hist)
    assert (tmp_path / "h.csv").read_text().splitlines()[0].startswith("iter,evals,loss")
    out = cal.simulate(pb)
    cli.plot_fit(tmp_path / "fit.png", tgt, out, pb.confining)
    assert (tmp_path / "fit.png").stat().st_size > 1000


# ------------------------------------------------------------------- targets from the production test

def test_production_target_averages_other_packings_with_their_spread():
    """Two tiny packings through the production biaxial test: the mean curves on the common strain grid,
    their std and every packing's peak q, checked against the two runs themselves."""
    packs = [bx.biaxial_sample(SIZE, seed=s, stages=8, steps_per_stage=500)[:2] for s in (11, 12)]
    kw = dict(axial_strain=0.01, n_records=10, inertial_number=1e-3)
    tgt = cal.production_target(packs, SIZE, SIZE, (40e3, 20e3), fit_strain=0.006, n_points=7, **kw)
    assert list(tgt.confining) == [20e3, 40e3] and "production biaxial" in tgt.label
    runs = [bx.biaxial_test(p, r, SIZE, SIZE, (20e3, 40e3), **kw) for p, r in packs]   # deterministic
    grid = np.linspace(0, 0.006, 7)
    for k, s3 in enumerate((20e3, 40e3)):
        e, q, v = tgt.curves[s3]
        qs = np.array([np.interp(grid, b.axial_strain[k], b.q[k]) for b in runs])
        vs = np.array([np.interp(grid, b.axial_strain[k], b.volumetric_strain[k]) for b in runs])
        np.testing.assert_allclose(e, grid)
        np.testing.assert_allclose(q, qs.mean(0), rtol=1e-12)
        np.testing.assert_allclose(v, vs.mean(0), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(tgt.spread[s3][0], qs.std(0, ddof=1), rtol=1e-12)
        np.testing.assert_allclose(tgt.peak_q[s3], [b.peak_q[k] for b in runs])
        assert q[-1] > 0.1 * s3 and tgt.spread[s3][0][-1] > 0          # loaded; two packings differ
    with pytest.raises(ValueError, match="fit_strain"):
        cal.production_target(packs, SIZE, SIZE, (20e3,), fit_strain=0.02, **kw)


def test_forward_model_takes_the_production_damping_frame():
    packs = [bx.biaxial_sample(SIZE, seed=0, stages=8, steps_per_stage=500)[:2]]
    kw = dict(axial_strain=0.002, n_records=2, consolidation_steps=50, preconsolidation_steps=500)
    absolute = cal.simulate(cal.make_problem(packs, SIZE, SIZE, (20e3,), **kw))
    pb = cal.make_problem(packs, SIZE, SIZE, (20e3,), damping_frame="affine", **kw)
    assert pb.info["damping_frame"] == "affine"
    affine = cal.simulate(pb)
    assert np.all(np.isfinite(affine["q"])) and not np.allclose(affine["q"], absolute["q"])
    with pytest.raises(ValueError, match="damping_frame"):
        cal.make_problem(packs, SIZE, SIZE, (20e3,), damping_frame="lab", **kw)


def test_production_problem_takes_the_production_rate_frame_and_block_length():
    """production_problem: biaxial_test's default inertial number and damping frame, and as many records
    as make the record blocks at most record_steps long; record_steps is checked."""
    import inspect
    packs = [bx.biaxial_sample(SIZE, seed=0, stages=8, steps_per_stage=500)[:2]]
    d = inspect.signature(bx.biaxial_test).parameters
    pb = cal.production_problem(packs, SIZE, SIZE, (20e3, 40e3), axial_strain=0.002, record_steps=50,
                                consolidation_steps=20, preconsolidation_steps=0)
    assert pb.info["inertial_number"] == d["inertial_number"].default
    assert pb.info["damping_frame"] == d["damping_frame"].default
    ref = cal.make_problem(packs, SIZE, SIZE, (20e3, 40e3), axial_strain=0.002, n_records=1,
                           inertial_number=d["inertial_number"].default, consolidation_steps=20)
    n = ref.shear_steps                                  # one block: the steps the strain needs
    assert pb.every <= 50 and pb.n_records == -(-n // 50) and pb.shear_steps >= n
    assert np.isclose(pb.platen_speed, ref.platen_speed)
    with pytest.raises(ValueError, match="record_steps"):
        cal.make_problem(packs, SIZE, SIZE, (20e3,), record_steps=0)


def test_residuals_of_curves_scale_mask_and_order():
    """The loss's residuals of given curves: zero on the target itself, an offset scaled by the target's
    max |q| (q) and max |eps_v| (eps_v), points beyond the target's range (by more than half a record
    spacing) weighted 0, per stress q then eps_v; a missing stress is refused."""
    e = np.linspace(0.0, 0.01, 11)
    tgt = cal.Target(curves={20e3: (e, 2e6 * e, -0.1 * e), 40e3: (e, 4e6 * e, -0.2 * e)}, label="synthetic")
    em = np.linspace(0.0, 0.012, 13)       # 1.1 and 1.2 % lie beyond 1 % + half a spacing (0.05 %): masked
    curves = dict(eps_a=np.stack([em, em]), q=np.stack([2e6 * em + 100.0, 4e6 * em]),
                  eps_v=np.stack([-0.1 * em, -0.2 * em + 1e-4]))
    r = np.asarray(cal.residuals_of_curves(tgt, (20e3, 40e3), curves))
    n = len(em)
    assert r.shape == (4 * n,)
    np.testing.assert_allclose(r[:n - 2], 100.0 / 2e4)                     # q offset / max q (20 kPa)
    np.testing.assert_allclose(r[n:2 * n], 0.0, atol=1e-12)                 # eps_v on the target
    np.testing.assert_allclose(r[2 * n:3 * n], 0.0, atol=1e-9)              # q on the target, extrapolated
    np.testing.assert_allclose(r[3 * n:4 * n - 2], 1e-4 / 2e-3)             # eps_v offset / max |eps_v|
    assert not np.any(r[[n - 2, n - 1, 4 * n - 2, 4 * n - 1]])
    q_only = np.asarray(cal.residuals_of_curves(tgt, (20e3, 40e3), curves, w_v=0.0))
    np.testing.assert_allclose(q_only, np.concatenate([r[:n], r[2 * n:3 * n]]))
    with pytest.raises(cal.TargetError, match="30000"):
        cal.residuals_of_curves(tgt, (30e3,), curves)
