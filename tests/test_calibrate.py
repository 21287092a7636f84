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


@pytest.mark.parametrize(
    "text, match",
    [
        ("", "empty"),
        ("sigma3,axial_strain\n20000,0.01\n", r"missing column\(s\) \['q'\]"),
        ("sigma3,axial_strain,q\n", "no data rows"),
        ("sigma3,axial_strain,q\n20000,0.0,0\n20000,abc,1\n", r":3: column 'axial_strain' is not a number"),
        ("sigma3,axial_strain,q\n20000,0.0,0\n20000,0.01,nan\n", "not finite"),
        ("sigma3,axial_strain,q\n-5,0.0,0\n-5,0.01,1\n", "sigma3 must be > 0"),
        ("sigma3,axial_strain,q\n4e300,0.0,0\n4e300,0.01,1\n", r":2: column 'sigma3' must be in \[0, 1e\+08\] Pa"),
        ("sigma3,axial_strain,q,volumetric_strain\n2e4,0.0,0,0\n2e4,0.01,1,5\n", r":3: column 'volumetric_strain'"),
        ("sigma3,axial_strain,q\n2e4,0.0,0\n2e4,0.01,1e12\n", r":3: column 'q' must be in"),
        ("sigma3,axial_strain,q\n20000,0.0,0\n", "need at least 2"),
        ("sigma3,axial_strain,q\n20000,0.0,0\n20000,0.0,1\n", "repeated axial_strain"),
        ("sigma3,axial_strain,q\n20000,0.0\n", "2 fields, the header has 3"),
        ("sigma3,axial_strain,q\n20000,0.0,0,7\n20000,0.01,1\n", r":2: 4 fields, the header has 3"),
        ("sigma3,axial_strain,q,q\n20000,0.0,0,0\n20000,0.01,1,2\n", r":1: the header repeats the column\(s\) \['q'\]"),
        (
            "sigma3,axial_strain,q\n20000,0.0,0\n20000,0.02,2\n20000,0.01,1\n",
            r":4: column 'axial_strain' must increase",
        ),
        ("sigma3,axial_strain,q\n20000,0.02,2\n20000,0.01,1\n", r":3: column 'axial_strain' must increase"),
    ],
)
def test_target_csv_errors(tmp_path, text, match):
    with pytest.raises(cal.TargetError, match=match):
        cal.load_target_csv(_write(tmp_path, text))


REPLICATE_HEAD = "sigma3,axial_strain,q,volumetric_strain\n"


def _curves(stresses, strains=(0.0, 0.005, 0.01), vol=True):
    rows = "".join(
        f"{s:g},{e!r},{s * e * 50!r}" + (f",{e / 10!r}" if vol else "") + "\n" for s in stresses for e in strains
    )
    return (REPLICATE_HEAD if vol else "sigma3,axial_strain,q\n") + rows


@pytest.mark.parametrize(
    "rep, match",
    [
        (_curves([20e3]), r"no curve at sigma3 = 40000 Pa"),
        (_curves([20e3, 40e3, 30e3]), r"a curve at sigma3 = 30000 Pa, which the target has not"),
        (_curves([20e3, 40e3], vol=False), r"no volumetric_strain column"),
        (
            _curves([20e3, 40e3], strains=(0.0, 0.004, 0.008)),
            r"ends at axial strain 0.008, before the fitted range's 0.01",
        ),
        ("sigma3,axial_strain,q\n20000,0,0\n", r"need at least 2"),
    ],
)
def test_replicates_must_be_the_targets_test(tmp_path, rep, match):
    """A replicate (the same test on another packing) is read with the target's checks and must be at the
    target's stresses, with its columns, covering its strains; one TargetError naming the replicate's file."""
    tgt = cal.load_target_csv(_write(tmp_path, _curves([20e3, 40e3])))
    path = _write(tmp_path, rep, "rep.csv")
    with pytest.raises(cal.TargetError, match=match) as e:
        cal.load_replicates([str(path)], tgt)
    assert "rep.csv" in str(e.value)
    ok = _write(tmp_path, _curves([40e3, 20e3], strains=(0.0, 0.003, 0.006, 0.012)), "ok.csv")
    assert len(cal.load_replicates([str(ok)], tgt)) == 1
    short = _write(tmp_path, _curves([20e3, 40e3], strains=(0.0, 0.004, 0.008)), "short.csv")
    assert len(cal.load_replicates([str(short)], tgt, strain=0.008)) == 1  # covers the fitted range


def test_target_csv_missing_file(tmp_path):
    with pytest.raises(cal.TargetError, match="no such file"):
        cal.load_target_csv(tmp_path / "nope.csv")


def test_target_csv_round_trip_any_column_order_interleaved_stresses(tmp_path):
    p = _write(
        tmp_path,
        "# comment\nq,sigma3,axial_strain,volumetric_strain\n"
        "100,40000,0.01,0.0005\n50,20000,0.01,0.0\n200,40000,0.02,0.001\n80,20000,0.02,-0.001\n",
    )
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
    pb = cal.make_problem(
        packs,
        SIZE,
        SIZE,
        (20e3, 40e3),
        axial_strain=0.002,
        n_records=2,
        consolidation_steps=50,
        tangent_decay=1.0,
        preconsolidation_steps=3000,
    )
    tgt = cal.target_from_simulation(pb)
    res = cal.make_residuals(pb, tgt)
    return pb, tgt, res, cal.make_value(res), cal.make_value_and_grad(res, "fwd")


def test_forward_model_consolidates_and_loads(tiny):
    pb, tgt, *_ = tiny
    out = cal.simulate(pb)
    np.testing.assert_allclose(out["sigma3_c"], np.tile(pb.confining, pb.n_packings), rtol=0.01)
    assert np.all(out["q"][:, -1] > 0.05 * pb.confining)  # the platen loads the sample
    assert np.all(np.diff(out["eps_a"], axis=1) > 0)


def test_loss_is_zero_at_the_true_parameters(tiny):
    _, _, _, val, _ = tiny
    L, r, _ = val(jnp.zeros(3))
    assert float(L) < 1e-20  # same graph, same parameters (up to the jit's roundoff)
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


def test_broyden_calibration_needs_one_jacobian_and_improves_the_loss(tiny):
    """jacobian="first": one forward-mode Jacobian at the start, then primal trials with secant updates;
    jacobian="secant": the start's Jacobian by forward differences, no forward-mode derivative at all."""
    pb, tgt, res, _, vg = tiny
    theta0 = cal.THETA_REF * np.array([0.7, 1.3, 0.7])
    calls = []
    counted = lambda z: calls.append(1) or vg(z)  # noqa: E731
    out = cal.calibrate(pb, tgt, theta0, method="lm", iters=6, residuals=res, value_and_grad=counted, jacobian="first")
    assert len(calls) == 1 and out.n_evals > 1
    assert out.loss < 0.1 * out.loss0, out.history
    assert np.all(np.isfinite([h["grad_norm"] for h in out.history])) and np.all(np.isfinite(out.se_rel))
    calls.clear()
    sec = cal.calibrate(
        pb, tgt, theta0, method="lm", iters=6, residuals=res, value_and_grad=counted, jacobian="secant", restarts=1
    )
    assert not calls and sec.n_evals > 4  # 1 + 3 forward differences, then primal trials
    assert sec.loss < 0.1 * sec.loss0, sec.history
    with pytest.raises(ValueError, match="jacobian"):
        cal.calibrate(pb, tgt, theta0, method="lm", jacobian="sometimes", residuals=res, value_and_grad=vg)
    with pytest.raises(ValueError, match="restarts"):
        cal.calibrate(pb, tgt, theta0, method="lm", jacobian="first", restarts=1, residuals=res, value_and_grad=vg)
    with pytest.raises(ValueError, match="fd_step"):
        cal.calibrate(pb, tgt, theta0, method="lm", jacobian="secant", fd_step=0.0, residuals=res, value_and_grad=vg)
    with pytest.raises(ValueError, match="broyden"):
        cal.calibrate(pb, tgt, theta0, method="lm", jacobian="first", broyden=False, residuals=res, value_and_grad=vg)


def test_truncated_tangent_keeps_the_primal_and_cli_writes_outputs(tiny, tmp_path):
    """tangent_decay changes derivatives only; the CLI's pieces (CSV history, plot) work on the tiny case."""
    pb, tgt, res, val, _ = tiny
    res0 = cal.make_residuals(pb, tgt, tangent_decay=0.0)
    z = jnp.log(jnp.array([0.9, 1.1, 0.9]))
    np.testing.assert_allclose(
        np.asarray(jax.jit(lambda z_: res0(z_)[0])(z)), np.asarray(val(z)[1]), rtol=1e-9, atol=1e-12
    )
    from pembjax.calibrate import report

    hist = [dict(iter=0, evals=1, loss=1.0, kn=1.0, ks=2.0, mu=0.5, grad_norm=1.0, wall_s=0.1)]
    report.write_history(tmp_path / "h.csv", hist)
    assert (tmp_path / "h.csv").read_text().splitlines()[0].startswith("iter,evals,loss")
    out = cal.simulate(pb)
    report.plot_gradient_fit(tmp_path / "fit.png", tgt, out, pb.confining)
    assert (tmp_path / "fit.png").stat().st_size > 1000


# ------------------------------------------------------------------- targets from the production test


def test_curves_target_averages_other_packings_with_their_spread():
    """Two tiny packings through the production biaxial test: the mean curves on the common strain grid,
    their std and every packing's peak q, checked against the two runs themselves."""
    packs = [bx.biaxial_sample(SIZE, seed=s, stages=8, steps_per_stage=500)[:2] for s in (11, 12)]
    kw = dict(axial_strain=0.01, n_records=10, inertial_number=1e-3)
    tgt = cal.curves_target(packs, SIZE, SIZE, (40e3, 20e3), fit_strain=0.006, n_points=7, **kw)
    assert list(tgt.confining) == [20e3, 40e3] and "production biaxial" in tgt.label
    runs = [bx.biaxial_test(p, r, SIZE, SIZE, (20e3, 40e3), **kw) for p, r in packs]  # deterministic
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
        assert q[-1] > 0.1 * s3 and tgt.spread[s3][0][-1] > 0  # loaded; two packings differ
    with pytest.raises(ValueError, match="fit_strain"):
        cal.curves_target(packs, SIZE, SIZE, (20e3,), fit_strain=0.02, **kw)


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


def test_matched_problem_takes_the_production_rate_frame_and_block_length():
    """matched_problem: biaxial_test's default inertial number and damping frame, and as many records
    as make the record blocks at most record_steps long; record_steps is checked."""
    import inspect

    packs = [bx.biaxial_sample(SIZE, seed=0, stages=8, steps_per_stage=500)[:2]]
    d = inspect.signature(bx.biaxial_test).parameters
    pb = cal.matched_problem(
        packs,
        SIZE,
        SIZE,
        (20e3, 40e3),
        axial_strain=0.002,
        record_steps=50,
        consolidation_steps=20,
        preconsolidation_steps=0,
    )
    assert pb.info["inertial_number"] == d["inertial_number"].default
    assert pb.info["damping_frame"] == d["damping_frame"].default
    ref = cal.make_problem(
        packs,
        SIZE,
        SIZE,
        (20e3, 40e3),
        axial_strain=0.002,
        n_records=1,
        inertial_number=d["inertial_number"].default,
        consolidation_steps=20,
    )
    n = ref.shear_steps  # one block: the steps the strain needs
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
    em = np.linspace(0.0, 0.012, 13)  # 1.1 and 1.2 % lie beyond 1 % + half a spacing (0.05 %): masked
    curves = dict(
        eps_a=np.stack([em, em]),
        q=np.stack([2e6 * em + 100.0, 4e6 * em]),
        eps_v=np.stack([-0.1 * em, -0.2 * em + 1e-4]),
    )
    r = np.asarray(cal.residuals_of_curves(tgt, (20e3, 40e3), curves))
    n = len(em)
    assert r.shape == (4 * n,)
    np.testing.assert_allclose(r[: n - 2], 100.0 / 2e4)  # q offset / max q (20 kPa)
    np.testing.assert_allclose(r[n : 2 * n], 0.0, atol=1e-12)  # eps_v on the target
    np.testing.assert_allclose(r[2 * n : 3 * n], 0.0, atol=1e-9)  # q on the target, extrapolated
    np.testing.assert_allclose(r[3 * n : 4 * n - 2], 1e-4 / 2e-3)  # eps_v offset / max |eps_v|
    assert not np.any(r[[n - 2, n - 1, 4 * n - 2, 4 * n - 1]])
    q_only = np.asarray(cal.residuals_of_curves(tgt, (20e3, 40e3), curves, w_v=0.0))
    np.testing.assert_allclose(q_only, np.concatenate([r[:n], r[2 * n : 3 * n]]))
    with pytest.raises(cal.TargetError, match="30000"):
        cal.residuals_of_curves(tgt, (30e3,), curves)


def test_grid_residuals_and_packing_whitening_on_synthetic_curves():
    """grid_residuals: the curves at the target's own strain points in (0, window], scaled as the loss
    scales; packing_whitening: W^T W is the inverse of the shrunk replicate covariance, and whitened
    replicate residuals have a sample covariance of about 1 without shrinkage."""
    e = np.linspace(0.0, 0.01, 11)
    tgt = cal.Target(curves={20e3: (e, 2e6 * e, -0.1 * e), 40e3: (e, 4e6 * e, -0.2 * e)}, label="synthetic")
    em = np.linspace(0.0, 0.012, 25)
    curves = dict(eps_a=np.stack([em, em]), q=np.stack([2e6 * em + 100.0, 4e6 * em]), eps_v=np.stack([-0.1 * em] * 2))
    r = np.asarray(cal.grid_residuals(tgt, (20e3, 40e3), curves, 0.005))
    assert r.shape == (10,)  # 5 points per stress in (0, 0.5 %], q only
    np.testing.assert_allclose(r[:5], 100.0 / 2e4)
    np.testing.assert_allclose(r[5:], 0.0, atol=1e-12)
    assert np.asarray(cal.grid_residuals(tgt, (20e3, 40e3), curves, 0.005, w_v=1.0)).shape == (20,)
    with pytest.raises(cal.TargetError, match="no strain point"):
        cal.grid_residuals(tgt, (20e3,), curves, 1e-5)
    rng = np.random.default_rng(1)
    reps = []
    for _ in range(40):  # replicates: a random offset and slope per stress (correlated) and point noise
        a, b = rng.normal(0, 200.0, 2), rng.normal(0, 2e5, 2)
        q = np.stack([2e6 * em + a[0] + b[0] * em, 4e6 * em + a[1] + b[1] * em]) + rng.normal(0, 20.0, (2, 25))
        reps.append(dict(eps_a=np.stack([em, em]), q=q, eps_v=np.stack([-0.1 * em] * 2)))
    R = np.array([np.asarray(cal.grid_residuals(tgt, (20e3, 40e3), c, 0.005)) for c in reps])
    W = cal.packing_whitening(tgt, (20e3, 40e3), reps, 0.005, shrinkage=0.0)
    np.testing.assert_allclose(np.cov((R @ W.T).T), np.eye(10), atol=1e-8)
    Ws = cal.packing_whitening(tgt, (20e3, 40e3), reps, 0.005, shrinkage=0.5)
    C = np.cov(R.T)
    Cs = 0.5 * C + 0.5 * np.diag(np.diag(C))
    np.testing.assert_allclose(Ws.T @ Ws, np.linalg.inv(Cs), rtol=1e-8)
    with pytest.raises(ValueError, match="at least 3"):
        cal.packing_whitening(tgt, (20e3, 40e3), reps[:2], 0.005)
    with pytest.raises(ValueError, match="shrinkage"):
        cal.packing_whitening(tgt, (20e3, 40e3), reps, 0.005, shrinkage=1.5)


def test_grid_residuals_peak_term_compares_the_peaks_on_the_target_points():
    """peak_window: one residual per stress, (max of the model's q at the target's points in (0, peak_window]
    - max of the target's q there) / max |q_t|, after the grid residuals; a peak outside the window does
    not count; make_residuals refuses a peak window beyond the model's strain."""
    e = np.linspace(0.0, 0.02, 21)
    tq = 3e4 * np.minimum(e / 0.01, 1.0) - 5e5 * np.maximum(e - 0.01, 0.0)  # peak 30 kPa at 1 %
    tgt = cal.Target(curves={20e3: (e, tq, -0.1 * e)}, label="synthetic")
    em = np.linspace(0.0, 0.02, 81)
    qm = 3.3e4 * np.minimum(em / 0.015, 1.0) - 5e5 * np.maximum(em - 0.015, 0.0)  # peak 33 kPa at 1.5 %
    curves = dict(eps_a=em[None], q=qm[None], eps_v=-0.1 * em[None])
    r = np.asarray(cal.grid_residuals(tgt, (20e3,), curves, 0.005, peak_window=0.02, w_peak=4.0))
    base = np.asarray(cal.grid_residuals(tgt, (20e3,), curves, 0.005))
    assert r.shape == (base.shape[0] + 1,)
    np.testing.assert_allclose(r[:-1], base)
    np.testing.assert_allclose(r[-1], 2.0 * (3.3e4 - 3e4) / 3e4, rtol=1e-12)
    r8 = np.asarray(cal.grid_residuals(tgt, (20e3,), curves, 0.005, peak_window=0.008))
    np.testing.assert_allclose(r8[-1], (3.3e4 * 0.8 / 1.5 - 2.4e4) / 3e4, rtol=1e-12)  # maxima at 0.8 %


def test_whitened_residuals_are_w_times_the_grid_residuals(tiny):
    pb, tgt, _, _, _ = tiny
    m = int(np.asarray(cal.grid_residuals(tgt, pb.confining, cal.simulate(pb), pb.axial_strain)).shape[0])
    W = np.diag(np.arange(1.0, m + 1))
    res = cal.make_residuals(pb, tgt, checkpoint=False, whiten=W)
    z = jnp.log(jnp.array([1.1, 0.9, 1.05]))
    r, aux = jax.jit(res)(z)
    g = np.asarray(
        cal.grid_residuals(tgt, pb.confining, {k: np.asarray(v) for k, v in aux["curves"].items()}, pb.axial_strain)
    )
    np.testing.assert_allclose(np.asarray(r), W @ g, rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="whiten must be"):
        cal.make_residuals(pb, tgt, whiten=np.eye(m + 1))
    with pytest.raises(ValueError, match="peak_window"):
        cal.make_residuals(pb, tgt, whiten=np.eye(m + 1), peak_window=2 * pb.axial_strain)
    Wp = np.eye(m + len(pb.confining))
    rp, _ = jax.jit(cal.make_residuals(pb, tgt, checkpoint=False, whiten=Wp, peak_window=pb.axial_strain))(z)
    gp = np.asarray(
        cal.grid_residuals(
            tgt,
            pb.confining,
            {k: np.asarray(v) for k, v in aux["curves"].items()},
            pb.axial_strain,
            peak_window=pb.axial_strain,
        )
    )
    np.testing.assert_allclose(np.asarray(rp), gp, rtol=1e-9, atol=1e-12)


def test_cli_whitened_broyden_fit_end_to_end(tmp_path):
    """pembjax calibrate with --replicates (three in-silico targets of other packing ensembles) and
    --jacobian first: runs, records the whitening in result.json (valid JSON) and writes its files."""
    import json
    import subprocess
    import sys

    common = [
        "--size",
        "0.03",
        "--strain",
        "0.002",
        "--records",
        "4",
        "--consolidation",
        "50",
        "--preconsolidation",
        "500",
        "--cache",
        str(tmp_path / "cache"),
    ]

    def run(*a):
        return subprocess.run(
            [sys.executable, "-m", "pembjax", "-q", "calibrate-gradient", *a, *common],
            capture_output=True,
            text=True,
            timeout=600,
        )

    paths = []
    for n in (1, 2, 3):
        p = str(tmp_path / f"t{n}.csv")
        r = run(p, "--write-in-silico", "--seeds", str(n), "--out", str(tmp_path / f"w{n}"))
        assert r.returncode == 0, r.stderr
        paths.append(p)
    r = run(
        paths[0],
        "--replicates",
        ",".join(paths),
        "--jacobian",
        "secant",
        "--iters",
        "2",
        "--init",
        "2.5e7,1.5e7,0.6",
        "--peak-window",
        "0.002",
        "--devices",
        "2",
        "--out",
        str(tmp_path / "fit"),
        "--json",
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["whitened"]["shrinkage"] == 0.5 and len(out["whitened"]["replicates"]) == 3
    assert out["whitened"]["peak_window"] == 0.002
    assert out["loss"] <= out["loss0"] and out["n_evals"] >= 2
    saved = json.loads((tmp_path / "fit" / "result.json").read_text())
    assert saved["fit"] == "curves" and saved["interval"] is None and "se_rel" not in saved
    assert saved["research_model"].startswith("research model")


SHARD_SCRIPT = """
import json, numpy as np, pembjax
pembjax.enable_x64()
import jax, jax.numpy as jnp
from pembjax import calibrate as cal
from pembjax.scenes import biaxial as bx
packs = [bx.biaxial_sample(0.03, seed=0, stages=8, steps_per_stage=500)[:2]]
pb = cal.make_problem(packs, 0.03, 0.03, (20e3, 30e3, 40e3), axial_strain=0.002, n_records=2,
                      consolidation_steps=50, tangent_decay=1.0, preconsolidation_steps=500)
th = jnp.asarray(cal.THETA_REF * np.array([1.1, 0.9, 1.05]))
one = cal.make_forward(pb, checkpoint=False)
two = cal.make_forward(pb, checkpoint=False, devices=jax.devices())
c1, c2 = jax.jit(one)(th)[0], jax.jit(two)(th)[0]
J1 = jax.jacfwd(lambda t: one(t)[0]["q"])(th)
J2 = jax.jacfwd(lambda t: two(t)[0]["q"])(th)
print(json.dumps(dict(n_dev=len(jax.devices()), batch=pb.batch,
                      rel_diff=max(float(np.max(np.abs(c1[k] - c2[k]) / (np.max(np.abs(c1[k])) + 1e-300))) for k in c1),
                      jac_rel_diff=float(np.max(np.abs(J1 - J2)) / np.max(np.abs(J1))))))
"""


def test_forward_split_over_two_host_devices_equals_one_device():
    """make_forward(devices=...) on 2 host devices (3 members: padded to 4) gives the one-device curves and
    forward-mode Jacobian to roundoff (different compiled shapes, so not bit for bit)."""
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, "-c", SHARD_SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["n_dev"] == 2 and res["batch"] == 3
    assert res["rel_diff"] < 1e-10 and res["jac_rel_diff"] < 1e-10, res
