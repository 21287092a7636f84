"""Terzaghi's method: printed (eqs. 17-18) and classical forms."""

import math

import numpy as np
import pytest

from pembjax.arching import evaluate, terzaghi

D = math.radians


def _printed_by_hand(s, b, h, phi, gamma, K=1.0):
    B = s - b
    if h <= 2 * B:
        ps = gamma * B / (2 * K * math.tan(phi)) * (1 - math.exp(-2 * K * h / B * math.tan(phi)))
    else:
        ps = gamma * B / (2 * K * math.tan(phi)) * (1 - math.exp(-4 * K * math.tan(phi))) + gamma * (h - 2 * B)
    pp = (gamma * h * s - ps * B) / b
    return ps, pp, pp * b / (pp * b + ps * B)


def _classical_by_hand(s, b, h, phi, gamma, q=0.0, K=1.0):
    B = s - b
    He = min(h, 2 * B)
    e = math.exp(-2 * K * math.tan(phi) * He / B)
    return gamma * B / (2 * K * math.tan(phi)) * (1 - e) + (gamma * (h - He) + q) * e


@pytest.mark.parametrize("h", [0.1, 0.35, 0.7, 1.2, 3.0])
@pytest.mark.parametrize("K", [1.0, 0.6])
def test_printed_form_matches_eqs_17_18(h, K):
    s, b, phi, gamma = 0.45, 0.1, D(24.0), 62e3
    ps, pp, E = _printed_by_hand(s, b, h, phi, gamma, K)
    r = terzaghi(s, b, h, phi, gamma, K=K)
    assert abs(float(r.p_soil) / ps - 1) < 1e-13
    assert abs(float(r.p_pile) / pp - 1) < 1e-13
    assert abs(float(r.efficacy) / E - 1) < 1e-13
    assert abs(float(r.ps[0]) / ps - 1) < 1e-13


def test_classical_form_and_difference_from_printed():
    s, b, phi, gamma = 0.45, 0.1, D(24.0), 62e3
    hs = np.array([0.2, 0.6, 0.7, 1.2, 3.0])
    pr = terzaghi(s, b, hs, phi, gamma, form="printed")
    cl = terzaghi(s, b, hs, phi, gamma, form="classical")
    for i, h in enumerate(hs):
        assert abs(float(cl.p_soil[i]) / _classical_by_hand(s, b, h, phi, gamma) - 1) < 1e-13
    same = hs <= 2 * (s - b)
    np.testing.assert_allclose(pr.efficacy[same], cl.efficacy[same], rtol=1e-14)
    assert np.all(np.asarray(cl.efficacy)[~same] > np.asarray(pr.efficacy)[~same])
    # with a surcharge the classical form attenuates q, the printed one passes it through
    q = 1e4
    prq = terzaghi(s, b, 0.3, phi, gamma, q, form="printed")
    clq = terzaghi(s, b, 0.3, phi, gamma, q, form="classical")
    assert abs(float(prq.p_soil) - float(terzaghi(s, b, 0.3, phi, gamma).p_soil) - q) < 1e-8
    assert abs(float(clq.p_soil) / _classical_by_hand(s, b, 0.3, phi, gamma, q) - 1) < 1e-13


def test_continuity_at_plane_of_equal_settlement_and_limits():
    s, b, phi, gamma = 0.45, 0.1, D(24.0), 62e3
    He = 2 * (s - b)
    for form in ("printed", "classical"):
        r = terzaghi(s, b, np.array([He * (1 - 1e-10), He * (1 + 1e-10)]), phi, gamma, form=form)
        assert abs(float(r.efficacy[0] - r.efficacy[1])) < 1e-8
    # thin embankment: no arching, E -> m
    r = terzaghi(s, b, 1e-4, phi, gamma)
    assert abs(float(r.efficacy) - b / s) < 1e-3
    # equilibrium (eq. 15) and profile end points
    r = terzaghi(s, b, 1.2, phi, gamma, 5e3, form="classical")
    m = b / s
    assert abs(float(r.p_soil * (1 - m) + r.p_pile * m) / (gamma * 1.2 + 5e3) - 1) < 1e-13
    assert abs(float(r.ps[-1]) - 5e3) < 1e-8


def test_validation_and_dispatch():
    with pytest.raises(ValueError, match=r"^K "):
        terzaghi(0.45, 0.1, 0.6, D(24.0), 62e3, K=0.0)
    with pytest.raises(ValueError, match=r"^phi must be in \(0, 90\) degrees"):
        terzaghi(0.45, 0.1, 0.6, D(95.0), 62e3)
    with pytest.raises(ValueError, match=r"^s must be > b"):
        evaluate("terzaghi-classical", 0.1, 0.1, 0.6, D(24.0), 62e3)
    r = terzaghi(0.45, 0.1, np.array([0.6, -1.0]), D(24.0), 62e3, check=False)
    assert np.asarray(r.valid).tolist() == [True, False] and np.isnan(float(r.efficacy[1]))
    # phi above 30 degrees is fine for Terzaghi (only the inclined model needs a1 > 0)
    assert 0 < float(evaluate("terzaghi", 0.45, 0.1, 0.6, D(35.0), 62e3).efficacy) < 1
    with pytest.raises(ValueError, match="model must be one of"):
        evaluate("nope", 0.45, 0.1, 0.6, D(24.0), 62e3)


@pytest.mark.parametrize(
    "model, closed_form",
    [
        ("terzaghi", False),
        ("terzaghi-classical", False),
        ("inclined", True),
        ("inclined-projected", True),
        ("inclined", False),
    ],
)
def test_evaluate_refuses_unknown_options(model, closed_form):
    # a misspelt keyword was dropped without a word for the closed forms and Terzaghi (n_pofile -> 33 points)
    with pytest.raises(
        ValueError,
        match=r"^evaluate: unknown option 'n_pofile'; allowed: n_profile, solver, "
        r"rtol, .*chunk_size",
    ):
        evaluate(model, 0.45, 0.1, 0.6, D(24.0), 62e3, closed_form=closed_form, n_pofile=2)
    with pytest.raises(ValueError, match=r"unknown options 'foo', 'rtl'"):
        evaluate(model, 0.45, 0.1, 0.6, D(24.0), 62e3, closed_form=closed_form, rtl=1e-8, foo=1)
    # the known keywords still pass (n_profile sets the profile's points)
    r = evaluate(model, 0.45, 0.1, 0.6, D(24.0), 62e3, closed_form=True, n_profile=3)
    assert np.asarray(r.z).shape == (3,)
