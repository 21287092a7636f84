"""Sample generation: placement, radius expansion, single-platen and improved multilayer compaction."""

import jax
import numpy as np
import pytest

from pembjax.dem import observables
from pembjax.samples import (
    lattice_packing,
    min_gap,
    multilayer_compaction,
    porosity_profile,
    radius_expansion,
    random_packing,
    single_platen_compaction,
)
from pembjax.scenes import polydisperse_radii

W, H, LIFT = 0.08, 0.08, 0.04  # two lifts of 40 mm, ~470 disks


def _class_area_shares(r):
    return np.array([np.sum(np.pi * r[np.isclose(r, d / 2)] ** 2) for d in (0.003, 0.004, 0.005)]) / np.sum(
        np.pi * r**2
    )


def test_random_packing_reproducible_no_overlap_and_porosity():
    p1, r1 = random_packing(0.1, 0.06, 0.59, seed=3)
    p2, r2 = random_packing(0.1, 0.06, 0.59, seed=3)
    p3, _ = random_packing(0.1, 0.06, 0.59, seed=4)
    assert np.array_equal(p1, p2) and np.array_equal(r1, r2)
    assert not np.array_equal(p1, p3)
    assert min_gap(p1, r1) >= 0.0
    # inside the region, bulk porosity and the 1:1:1 area mix
    assert np.all(p1 - r1[:, None] >= 0) and np.all(p1[:, 0] + r1 <= 0.1) and np.all(p1[:, 1] + r1 <= 0.06)
    assert abs(1 - np.sum(np.pi * r1**2) / (0.1 * 0.06) - 0.59) < 0.005
    np.testing.assert_allclose(_class_area_shares(r1), 1 / 3, atol=0.03)
    # the radii are the scenes' polydisperse radii
    assert np.array_equal(np.sort(r1), np.sort(polydisperse_radii(len(r1), seed=3)))


def test_lattice_packing_vmaps_over_seeds():
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    P, R = jax.jit(jax.vmap(lambda k: lattice_packing(k, 0.08, 0.06, 0.59)))(keys)
    assert P.shape[0] == 3 and P.shape[2] == 2 and R.shape == P.shape[:2]
    P, R = np.asarray(P), np.asarray(R)
    for i in range(3):
        assert min_gap(P[i], R[i]) >= -1e-12
        assert abs(1 - float(np.sum(np.pi * np.asarray(R[i]) ** 2)) / (0.08 * 0.06) - 0.59) < 0.005
    assert not np.allclose(P[0], P[1])
    P2, _ = lattice_packing(keys[0], 0.08, 0.06, 0.59)
    np.testing.assert_allclose(np.asarray(P2), np.asarray(P[0]), rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: random_packing(0.1, 0.1, 1.2), "porosity"),
        (lambda: random_packing(0.1, 0.1, 0.0), "porosity"),
        (lambda: multilayer_compaction(0.1, 0.1, 0.05, n_initial=1.0), "n_initial"),
        (lambda: multilayer_compaction(0.1, 0.1, 0.05, n_target=-0.1), "n_target"),
        (lambda: multilayer_compaction(0.1, 0.1, 0.05, n_transitional=0.18), "n_transitional"),
        (lambda: multilayer_compaction(0.1, 0.1, 0.05, n_transitional=0.2), "n_transitional"),
        (lambda: multilayer_compaction(0.1, 0.1, 0.0), "lift"),
        (lambda: multilayer_compaction(0.1, 0.1, -0.05), "lift"),
        (lambda: multilayer_compaction(0.1, 0.1, 0.05, separators="x"), "separators"),
        (lambda: multilayer_compaction(0.1, 0.1, 0.05, mix_lifts="first"), "mix_lifts"),
        (lambda: multilayer_compaction(0.1, 0.1, 0.05, mix_time=-1.0), "mix_time"),
        (lambda: multilayer_compaction(0.1, 0.1, 0.05, mix_time=float("nan")), "mix_time"),
        (lambda: multilayer_compaction(0.1, 0.1, 0.05, skin=0.0), "skin"),
        (lambda: multilayer_compaction(0.1, 0.1, 0.05, platen_speed=float("inf")), "platen_speed"),
        (lambda: single_platen_compaction(0.1, 0.1, n_target=1.5), "n_target"),
        (lambda: radius_expansion(0.1, 0.1, n_initial=0.1, n_target=0.18), "n_target"),
        (lambda: lattice_packing(jax.random.PRNGKey(0), 0.1, 0.1, 0.1), "porosity"),
    ],
)
def test_bad_inputs_raise_value_error_naming_the_parameter(call, name):
    with pytest.raises(ValueError, match=name):
        call()


@pytest.fixture(scope="module")
def multilayer():
    return multilayer_compaction(W, H, LIFT, seed=0)


def test_multilayer_reaches_target_with_uniform_profile(multilayer):
    pos, r, info = multilayer
    assert info["n_lifts"] == 2 and len(r) > 300
    assert abs(info["porosity"] - 0.18) <= 0.005, info["porosity"]
    assert np.max(np.abs(info["band_porosity"] - 0.18)) <= 0.02, info["band_porosity"]
    # over-compaction happened (the platen carried load) and the result is at rest inside the box
    assert all(l["platen_stress_over"] > 1e4 for l in info["lifts"])
    assert np.all(pos[:, 0] - r > -1e-4) and np.all(pos[:, 0] + r < W + 1e-4) and np.all(pos[:, 1] - r > -1e-4)
    assert info["top"] <= H + 1e-3
    # the profile helper agrees with the raw porosity of the window
    m = 2 * r.max()
    assert info["porosity"] == pytest.approx(observables.porosity(pos, r, (m, W - m, m, H - m)))


def test_multilayer_reproducible(multilayer):
    pos, r, _ = multilayer
    pos2, r2, _ = multilayer_compaction(W, H, LIFT, seed=0)
    np.testing.assert_array_equal(r, r2)
    np.testing.assert_allclose(pos, pos2, rtol=0, atol=1e-12)


def test_multilayer_resumes_from_its_lift_checkpoint_bit_for_bit(multilayer, tmp_path, monkeypatch):
    """A run killed while generating lift 2 restarts at lift 2 and ends where an uninterrupted run ends."""
    from pembjax.samples import multilayer as compaction

    ck = str(tmp_path / "lifts.npz")
    real = compaction.random_packing

    def killed_at_lift_2(*a, origin=(0.0, 0.0), **kw):
        if origin[1] > 0:
            raise KeyboardInterrupt("killed during lift 2")
        return real(*a, origin=origin, **kw)

    monkeypatch.setattr(compaction, "random_packing", killed_at_lift_2)
    with pytest.raises(KeyboardInterrupt):
        multilayer_compaction(W, H, LIFT, seed=0, checkpoint=ck)
    from pembjax import store

    assert store.peek_meta(ck)["lifts_done"] == 1
    monkeypatch.setattr(compaction, "random_packing", real)
    pos, r, info = multilayer_compaction(W, H, LIFT, seed=0, checkpoint=ck)
    assert info["resumed_lifts"] == 1
    np.testing.assert_array_equal(r, multilayer[1])
    np.testing.assert_array_equal(pos, multilayer[0])
    assert info["steps"] == multilayer[2]["steps"]
    assert [l["n_particles"] for l in info["lifts"]] == [l["n_particles"] for l in multilayer[2]["lifts"]]
    # a checkpoint of other parameters is refused, naming the file
    with pytest.raises(ValueError, match="lifts.npz"):
        multilayer_compaction(W, H, LIFT, seed=1, checkpoint=ck)


@pytest.fixture(scope="module")
def single_platen():
    return single_platen_compaction(W, H, seed=0)


def test_single_platen_profile_is_computed(single_platen):
    pos, r, info = single_platen
    assert info["band_porosity"].shape == info["band_centres"].shape and len(info["band_porosity"]) >= 3
    assert np.all((info["band_porosity"] > 0.05) & (info["band_porosity"] < 0.5))
    assert 0.1 < info["porosity"] < 0.3
    c, b = porosity_profile(pos, r, 0, W, 0, H)[1:]
    np.testing.assert_allclose(b, info["band_porosity"])


def test_single_platen_is_less_uniform_than_multilayer(single_platen, multilayer):
    """The study's point: straight compaction leaves a dense layer under the platen (and, with mu = 0,
    a loose one at the floor); over-compaction and release in lifts does not (measured: 20 mm bands
    0.209 / 0.155 / 0.162 vs 0.181 / 0.184 / 0.175 on this sample, seed 0)."""
    sp, ml = single_platen[2]["band_porosity"], multilayer[2]["band_porosity"]
    assert np.ptp(sp) > 0.03 and np.ptp(sp) > 2 * np.ptp(ml)
    assert sp[-1] < sp[0]  # denser near the platen than at the floor


def test_radius_expansion_reaches_target():
    pos, r, info = radius_expansion(W, H, seed=0)
    assert np.array_equal(np.unique(r), [0.0015, 0.002, 0.0025])  # grown back to the study's mix
    assert abs(info["porosity"] - 0.18) <= 0.005, info["porosity"]
    assert np.max(np.abs(info["band_porosity"] - 0.18)) <= 0.02, info["band_porosity"]
    assert min_gap(pos, r) > -0.01 * r.min()
