"""The calibration's optimiser pieces (pembjax.calibrate.optim): the Levenberg-Marquardt transform and the
Gauss-Newton standard errors, on small closed-form problems (no DEM)."""

import numpy as np
import pytest

from pembjax.calibrate.optim import LMState, gauss_newton_se, levenberg_marquardt


def rosenbrock(p):
    """(loss, r, J) of r = (10 (y - x^2), 1 - x): minimum 0 at (1, 1)."""
    x, y = p
    r = np.array([10 * (y - x * x), 1 - x])
    J = np.array([[-20 * x, 10.0], [-1.0, 0.0]])
    return float(np.mean(r**2)), r, J


def linear(A, b):
    return lambda p: (float(np.mean((A @ p - b) ** 2)), A @ p - b, A)


def test_lm_converges_on_rosenbrock_and_counts_its_trials():
    lm = levenberg_marquardt(1e-3, max_step=None, secant=False)
    p = np.array([-1.2, 1.0])
    state = lm.init(p, rosenbrock(p))
    losses = [state.loss]
    for _ in range(50):
        updates, state = lm.update(rosenbrock, state, p)
        p = p + updates
        if not state.accepted:
            break
        assert 1 <= state.trials <= 6
        assert state.loss < losses[-1] and state.loss == rosenbrock(p)[0]  # params + updates = the trial
        losses.append(state.loss)
    np.testing.assert_allclose(p, [1.0, 1.0], atol=1e-6)


def test_lm_init_without_a_value_evaluates_at_the_first_update():
    A = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    b = np.array([1.0, 2.0, 3.0])
    f = linear(A, b)
    lm = levenberg_marquardt(1e-9, max_step=None)
    state = lm.init(np.zeros(2))
    assert state.residuals is None and state.loss == np.inf
    updates, state = lm.update(f, state, np.zeros(2))
    np.testing.assert_allclose(updates, np.linalg.lstsq(A, b, rcond=None)[0], rtol=1e-6)  # one GN step


def test_lm_step_cap_fixed_parameters_and_damping_schedule():
    A = np.eye(3)
    b = np.array([2.0, -3.0, 1.0])
    f = linear(A, b)
    lm = levenberg_marquardt(1e-3, max_step=0.3, free=(True, False, True))
    p = np.zeros(3)
    s0 = lm.init(p, f(p))
    dz = lm.propose(s0)
    assert dz[1] == 0 and np.max(np.abs(dz)) == pytest.approx(0.3)  # capped, fixed one stays
    assert dz[0] / dz[2] == pytest.approx(2.0)  # direction of the GN step
    up = lm.tell(s0, dz, f(p + dz))
    assert up.accepted and up.damping == pytest.approx(1e-3 / 3) and up.trials == 1
    assert s0.damping == 1e-3 and not s0.accepted  # pure: the old state unchanged
    down = lm.tell(s0, dz, (s0.loss + 1.0, *f(p + dz)[1:]))  # a worse loss is rejected
    assert not down.accepted and down.damping == pytest.approx(4e-3) and down.loss == s0.loss
    assert isinstance(down, LMState)
    # a loss that never decreases: max_trials trials, zero update
    lm2 = levenberg_marquardt(1e-3, max_trials=4, secant=False)
    updates, st = lm2.update(lambda q: (s0.loss + 1.0, *f(q)[1:]), lm2.init(p, f(p)), p)
    assert not st.accepted and st.trials == 4 and np.all(updates == 0)
    assert st.damping == pytest.approx(1e-3 * 4**4)


def test_lm_secant_correction_repairs_a_biased_jacobian():
    """A Jacobian off by a factor 3: with the Broyden correction LM still reaches the solution."""
    A = np.array([[2.0, 0.5], [0.3, 1.0], [1.0, 1.0]])
    b = np.array([1.0, -1.0, 0.5])
    exact = np.linalg.lstsq(A, b, rcond=None)[0]
    biased = lambda p: (float(np.mean((A @ p - b) ** 2)), A @ p - b, 3.0 * A)  # noqa: E731
    p = np.zeros(2)
    lm = levenberg_marquardt(1e-3, max_step=None, secant=True)
    state = lm.init(p, biased(p))
    dz = lm.propose(state)
    s1 = lm.tell(state, dz, biased(p + dz))  # the secant condition (J + C) dz = r(p + dz) - r(p)
    np.testing.assert_allclose((state.jacobian + s1.correction) @ dz, s1.residuals - state.residuals, rtol=1e-12)
    no = levenberg_marquardt(1e-3, max_step=None, secant=False)
    assert np.all(no.tell(state, dz, biased(p + dz)).correction == 0)
    for _ in range(30):
        updates, state = lm.update(biased, state, p)
        p = p + updates
        if not state.accepted:
            break
    np.testing.assert_allclose(p, exact, atol=1e-6)
    assert np.any(state.correction != 0)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(damping0=0.0), "damping0"),
        (dict(damping0=float("nan")), "damping0"),
        (dict(max_step=-1.0), "max_step"),
        (dict(max_trials=0), "max_trials"),
    ],
)
def test_lm_refuses_bad_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        levenberg_marquardt(**kw)


def test_gauss_newton_se_is_the_ols_standard_error():
    rng = np.random.default_rng(0)
    X = np.c_[np.ones(20), np.linspace(0, 1, 20)]
    y = X @ [1.0, 2.0] + 0.1 * rng.standard_normal(20)
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    r = X @ beta - y
    se, s2, JtJ = gauss_newton_se(r, X)
    assert s2 == pytest.approx(r @ r / 18)
    np.testing.assert_allclose(se, np.sqrt(np.diag(s2 * np.linalg.inv(X.T @ X))), rtol=1e-12)
    se_fixed, _, _ = gauss_newton_se(r, X * [1.0, 0.0])  # a fixed parameter: its column zeroed
    assert se_fixed[1] == 0.0


def test_lm_broyden_trials_without_a_jacobian_reach_the_solution():
    """Trials that carry no Jacobian (J = None): the secant correction alone updates the start's
    (here 3x wrong) Jacobian, and LM still converges; without secant the value is refused."""
    A = np.array([[2.0, 0.5], [0.3, 1.0], [1.0, 1.0], [0.2, -0.7]])
    b = np.array([1.0, -1.0, 0.5, 0.3])
    exact = np.linalg.lstsq(A, b, rcond=None)[0]
    full = lambda p: (float(np.mean((A @ p - b) ** 2)), A @ p - b, 3.0 * A)  # noqa: E731
    bare = lambda p: (float(np.mean((A @ p - b) ** 2)), A @ p - b, None)  # noqa: E731
    p = np.zeros(2)
    lm = levenberg_marquardt(1e-3, max_step=None, secant=True)
    state = lm.init(p, full(p))
    J0 = state.jacobian.copy()
    for _ in range(60):
        updates, state = lm.update(bare, state, p)
        p = p + updates
        if not state.accepted:
            break
    np.testing.assert_allclose(p, exact, atol=1e-6)
    np.testing.assert_array_equal(state.jacobian, J0)  # never recomputed
    no = levenberg_marquardt(1e-3, max_step=None, secant=False)
    s0 = no.init(np.zeros(2), full(np.zeros(2)))
    with pytest.raises(ValueError, match="secant"):
        no.tell(s0, no.propose(s0), bare(no.propose(s0)))
