"""Least-squares fitting of arching models to (synthetic, model-generated) efficacy data."""

import math

import numpy as np
import pytest

from pembjax.arching.data import load_efficacy_csv, synthetic_efficacy, write_efficacy_csv
from pembjax.arching.fit import fit

CS = np.array([0.22, 0.35, 0.55])
H = np.linspace(0.1, 0.6, 6)
S = (CS[:, None] + 0.1) * np.ones_like(H)
HH = np.ones_like(CS)[:, None] * H
TRUE = dict(phi=math.radians(20.0), ka_factor=1.1)


@pytest.fixture(scope="module")
def clean():
    return synthetic_efficacy("inclined", s=S, b=0.1, h=HH, phi=TRUE["phi"], ka_factor=TRUE["ka_factor"])


@pytest.mark.parametrize("method", ["optimistix-lm", "optimistix-gn"])
def test_recover_phi_and_ka_factor_from_30_percent_off(clean, method):
    init = dict(phi=TRUE["phi"] * 1.3, ka_factor=TRUE["ka_factor"] * 0.7)
    r = fit(clean, "inclined", ("phi", "ka_factor"), init=init, method=method)
    assert r.success
    for k, v in TRUE.items():
        assert abs(r.values[k] / v - 1) < 1e-6, (k, r.values[k])
    assert r.chi2 < 1e-20 and all(se < 1e-8 for se in r.stderr.values())


def test_optax_lbfgs_recovers_phi(clean):
    data = synthetic_efficacy("inclined", s=S, b=0.1, h=HH, phi=TRUE["phi"])
    r = fit(data, "inclined", ("phi",), init=dict(phi=TRUE["phi"] * 0.7), method="optax-lbfgs")
    assert r.success and abs(r.values["phi"] / TRUE["phi"] - 1) < 1e-6


def test_recover_terzaghi_K_and_alpha():
    data = synthetic_efficacy("terzaghi", s=S, b=0.1, h=HH, phi=math.radians(24.0), K=0.8)
    r = fit(data, "terzaghi", ("K",), init=dict(K=0.8 * 1.3), fixed=dict(phi=math.radians(24.0)))
    assert r.success and abs(r.values["K"] / 0.8 - 1) < 1e-6
    alpha = math.radians(52.0)
    data = synthetic_efficacy("inclined", s=S, b=0.1, h=HH, phi=math.radians(22.0), alpha=alpha)
    r = fit(data, "inclined", ("alpha",), init=dict(alpha=alpha * 0.85), fixed=dict(phi=math.radians(22.0)))
    assert r.success and abs(r.values["alpha"] / alpha - 1) < 1e-6


def test_noisy_fit_has_honest_error_bars():
    """Gaussian noise of known sigma: the Gauss-Newton standard error must match the scatter of the
    fitted values over noise realisations (closed form used for the repetitions, for speed), and the
    diffrax fit of one realisation must agree with the closed-form fit."""
    sigma = 0.01
    fits = []
    for seed in range(24):
        d = synthetic_efficacy("inclined", s=S, b=0.1, h=HH, phi=TRUE["phi"], noise=sigma, seed=seed)
        fits.append(fit(d, "inclined", ("phi",), init=dict(phi=TRUE["phi"] * 1.3), closed_form=True))
    vals = np.array([f.values["phi"] for f in fits])
    se = np.array([f.stderr["phi"] for f in fits])
    assert all(f.success and f.absolute_sigma for f in fits)
    z = (vals - TRUE["phi"]) / se
    assert np.all(np.abs(z) < 4)
    ratio = np.std(vals, ddof=1) / np.mean(se)
    assert 0.6 < ratio < 1.5, ratio
    chi2r = np.mean([f.chi2_reduced for f in fits])
    assert 0.7 < chi2r < 1.3
    d0 = synthetic_efficacy("inclined", s=S, b=0.1, h=HH, phi=TRUE["phi"], noise=sigma, seed=0)
    r = fit(d0, "inclined", ("phi",), init=dict(phi=TRUE["phi"] * 1.3))
    assert abs(r.values["phi"] - fits[0].values["phi"]) < 1e-9 and abs(r.stderr["phi"] / se[0] - 1) < 1e-6


def test_csv_roundtrip_and_errors(tmp_path):
    d = synthetic_efficacy("inclined", s=S, b=0.1, h=HH, phi=TRUE["phi"], noise=0.01, seed=1)
    p = write_efficacy_csv(tmp_path / "d.csv", d["s"], d["b"], d["h"], d["E"], d["sigma_E"], comment=d["comments"][0])
    back = load_efficacy_csv(p)
    for k in ("s", "b", "h", "E", "sigma_E"):
        np.testing.assert_array_equal(back[k], d[k])
    assert "SYNTHETIC" in back["comments"][0]
    (tmp_path / "bad.csv").write_text("s,b,E\n0.45,0.1,0.5\n")
    with pytest.raises(ValueError, match="missing column"):
        load_efficacy_csv(tmp_path / "bad.csv")
    with pytest.raises(ValueError, match="cannot fit"):
        fit(d, "terzaghi", ("ka_factor",))


def test_parameter_ranges_and_bound_check():
    from pembjax.arching.fit import _bound_check, parameter_range

    assert parameter_range("inclined", "phi") == (0.0, math.pi / 6)  # a1 > 0 with the default alpha
    assert parameter_range("inclined", "phi", {"alpha": 0.5}) == (0.0, math.pi / 2)
    assert parameter_range("terzaghi", "K") == (0.0, math.inf)
    assert abs(parameter_range("inclined", "alpha", {"phi": math.radians(20)})[1] - math.radians(70)) < 1e-12
    theta0 = np.array([math.radians(24.0), 1.0])
    names = ("phi", "ka_factor")
    assert _bound_check("inclined", names, {"phi": math.radians(20), "ka_factor": 1.1}, theta0, None) == ((), ())
    at, msgs = _bound_check("inclined", names, {"phi": math.radians(29.999), "ka_factor": 1.1}, theta0, None)
    assert at == ("phi",) and "upper bound" in msgs[0] and "30 deg" in msgs[0]
    at, msgs = _bound_check("inclined", names, {"phi": -0.1, "ka_factor": 1e-9}, theta0, None)
    assert at == ("phi", "ka_factor") and "outside its range" in msgs[0] and "lower bound" in msgs[1]


STUDY_CSV = __import__("pathlib").Path(__file__).resolve().parents[1] / "benchmarks/results/trapdoor_grid_study.csv"


def test_fit_that_ends_at_a_bound_says_so():
    # the 18 full-size DEM cases ask for more arching than the inclined model gives: phi runs to 0
    data = load_efficacy_csv(STUDY_CSV)
    from pembjax.arching.fit import FitBoundWarning

    with pytest.warns(FitBoundWarning, match="phi = .* ended at the lower bound of its range"):
        r = fit(data, "inclined", ("phi", "ka_factor"), closed_form=True)
    assert r.at_bound == ("phi",) and r.values["phi"] < 1e-6 and len(r.warnings) == 1
