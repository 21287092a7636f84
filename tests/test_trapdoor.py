"""Trapdoor unit cell: geostatic efficacy, arching on lowering, equilibrium, loads, displacement field, CLI.

One tiny cell (s = 80 mm, b = 40 mm, h = 60 mm, ~350 disks, radius-expansion sample) is built, settled
and lowered by 2 mm in 4 stages with equilibrium holds once per module (~30 s on 2 cores).
"""

import argparse
import json
import os

import numpy as np
import pytest

from pembjax import cli
from pembjax.scenes import trapdoor as T
from pembjax.scenes.trapdoor import cli as trapdoor_cli
from pembjax.scenes.trapdoor import grid, grid_cli

S, B, H, DELTA = 0.08, 0.04, 0.06, 0.002


@pytest.fixture(scope="module")
def result():
    pos, radii, _ = T.trapdoor_sample(S, H, method="radius_expansion", seed=0, stages=10, steps_per_stage=500)
    return T.trapdoor_test(
        S, H, B, delta_max=DELTA, inertial_number_target=1e-3, sample=(pos, radii), n_records=20, stages=4
    )


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(s=0.08, b=0.08, h=0.06), "b"),
        (dict(s=0.08, b=0.1, h=0.06), "b"),
        (dict(s=0.08, b=0.02, h=0.0), "h"),
        (dict(s=0.08, b=0.02, h=-0.1), "h"),
        (dict(s=0.08, b=0.02, h=0.06, delta_max=0.0), "delta_max"),
        (dict(s=0.08, b=0.02, h=0.06, delta_max=-1e-3), "delta_max"),
        (dict(s=-0.08, b=0.02, h=0.06), "s"),
        (dict(s=0.08, b=0.0, h=0.06), "b"),
        (dict(s=0.08, b=0.02, h=0.06, speed=0.0), "speed"),
        (dict(s=0.08, b=0.02, h=0.06, lag_fraction=0.0), "lag_fraction"),
    ],
)
def test_bad_inputs_raise_naming_the_parameter(kw, name):
    with pytest.raises(ValueError, match=rf"^{name} must"):
        T.trapdoor_test(**kw)


def test_sum_of_wall_forces_equals_weight_at_equilibrium(result):
    W = result.weight
    total = result.pile_force[0] + result.trapdoor_force[0]
    assert abs(total - W) / W < 1e-3
    assert result.equilibrium_imbalance < 1e-3
    # after every stage the door is held until equilibrium: the walls carry the weight again
    assert len(result.held_support) == 5
    np.testing.assert_allclose(result.held_support, 1.0, atol=1e-3)
    np.testing.assert_allclose(result.support, (result.pile_force + result.trapdoor_force) / W, rtol=1e-12)
    # W is the weight of the disks: rho pi r^2 g per m of thickness
    np.testing.assert_allclose(W, np.sum(T.DENSITY * np.pi * result.radii**2) * T.GRAVITY, rtol=1e-12)


def test_geostatic_efficacy_equals_area_ratio(result):
    # before lowering the caps carry b/s of the weight; ~350 disks: force-chain scatter of a few percent
    assert abs(result.efficacy[0] / (B / S) - 1) < 0.08
    # pile and soil stresses both close to the mean overburden W / s
    p_mean = result.weight / S
    assert abs(result.pile_stress[0] / p_mean - 1) < 0.08
    assert abs(result.soil_stress[0] / p_mean - 1) < 0.08


def test_efficacy_increases_as_the_trapdoor_moves_down(result):
    E, d = result.efficacy, result.delta
    np.testing.assert_allclose(d[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(d[-1], DELTA, rtol=1e-9)
    assert np.all(np.diff(d) > 0)
    # equilibrium values (door held after each 0.5 mm): arching moves load onto the piles
    Eh = result.held_efficacy
    np.testing.assert_allclose(result.held_delta, np.linspace(0, DELTA, 5), rtol=1e-9, atol=1e-15)
    assert Eh[0] == E[0]
    assert np.all(Eh[1:] > Eh[0] + 0.15)
    assert np.all(Eh <= 1.0)
    assert result.summary()["efficacy"] == Eh[-1]
    # while the door moves E rises too (part of the moving fill is carried by the local damping)
    assert np.mean(E[1:]) > E[0] + 0.05
    assert np.all(result.support[1:] < 1.0)
    # load moves from the trapdoor (soil) to the piles
    assert result.held_soil_stress[-1] < 0.6 * result.held_soil_stress[0]
    assert result.held_pile_stress[-1] > 1.2 * result.held_pile_stress[0]


def test_study_rule_flags(result):
    # the study: external surfaces appear only when h > s - b (here 60 mm > 40 mm)
    sm = result.summary()
    assert result.h_exceeds_clear_span is (H > S - B) is True
    assert sm["h_gt_s_minus_b"] is True
    assert sm["external_matches_study"] is (result.external_failure_surface is True)
    import dataclasses

    low = dataclasses.replace(result, h=0.03)
    assert low.h_exceeds_clear_span is False
    assert low.external_matches_study is (not result.external_failure_surface)
    assert result.checkpoint == {}  # no checkpoint folder given


def test_quasi_static_speed_and_inertial_number(result):
    assert result.inertial_number <= 1e-3 * (1 + 1e-9)
    d_mean = float(np.mean(2 * result.radii))
    I = result.speed / result.surface * d_mean / np.sqrt(result.unit_weight * result.surface / T.DENSITY)
    np.testing.assert_allclose(result.inertial_number, I, rtol=1e-12)
    assert result.free_fall_lag <= 0.01 * DELTA * (1 + 1e-9)
    np.testing.assert_allclose(T.speed_for_lag(T.free_fall_lag(0.02)), 0.02, rtol=1e-12)
    np.testing.assert_allclose(
        T.inertial_number(T.speed_for_inertial_number(1e-4, 0.4, 0.004, 6e4), 0.4, 0.004, 6e4), 1e-4, rtol=1e-12
    )


def test_unit_weight_from_stress_depth_slope(result):
    # rho g (1 - n) for the interior porosity; the slope of a 350-disk cell is noisy
    gamma_solid = T.DENSITY * T.GRAVITY * (1 - result.porosity)
    assert abs(result.unit_weight_mean / gamma_solid - 1) < 0.05
    assert abs(result.unit_weight / gamma_solid - 1) < 0.2
    assert len(result.stress_y) >= 3 and np.all(result.stress_zz > 0)
    # the slope fit itself: exact on a linear profile
    y = np.linspace(0.01, 0.05, 5)
    assert abs(T.unit_weight_from_slope(y, 6e4 * (0.06 - y)) - 6e4) < 1e-6


def test_displacement_field(result):
    d = result.displacement
    assert d["count"].sum() == result.n_particles
    uy = -d["uy"] / DELTA
    ix_mid = len(d["x"]) // 2
    # the column over the trapdoor centre follows it near the base; the fill over the caps stays
    assert uy[0, ix_mid] > 0.5
    assert np.nanmax(np.abs(uy[:, 0])) < np.nanmax(uy[:, ix_mid])
    # binned means equal the per-particle mean in one cell
    u = result.positions_end - result.positions_start
    ny, nx = d["ux"].shape
    ix = np.clip((result.positions_start[:, 0] / S * nx).astype(int), 0, nx - 1)
    iy = np.clip((result.positions_start[:, 1] / result.surface * ny).astype(int), 0, ny - 1)
    sel = (ix == ix_mid) & (iy == 0)
    np.testing.assert_allclose(d["uy"][0, ix_mid], u[sel, 1].mean(), rtol=1e-12)


def test_plots_and_npz(result, tmp_path):
    p1, p2 = tmp_path / "d.png", tmp_path / "e.png"
    T.plot_displacement(result, str(p1))
    T.plot_efficacy(result, str(p2))
    T.result_to_npz(result, str(tmp_path / "r.npz"))
    assert p1.stat().st_size > 1000 and p2.stat().st_size > 1000
    with np.load(tmp_path / "r.npz") as z:
        np.testing.assert_array_equal(z["efficacy"], result.efficacy)


def _parser():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command")
    trapdoor_cli.register(sub)
    grid_cli.register(sub)
    return p


def test_cli_json_keys(result, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(T, "trapdoor_test", lambda *a, **k: result)
    args = _parser().parse_args(
        [
            "trapdoor",
            "--s",
            str(S),
            "--h",
            str(H),
            "--b",
            str(B),
            "--delta",
            str(DELTA),
            "--json",
            "--no-models",
            "--out",
            str(tmp_path),
        ]
    )
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["efficacy"] == pytest.approx(float(result.held_efficacy[-1]))
    assert out["unit_weight"] == pytest.approx(result.unit_weight)
    # failure-surface keys: present (null when there is no external surface)
    for k in ("external_failure_surface", "theta_deg", "k_external"):
        assert k in out
    assert out["external_failure_surface"] is result.external_failure_surface
    assert out["theta_deg"] == result.theta_deg and out["k_external"] == result.k_external
    assert "models" not in out
    # the analytic-model comparison at the same geometry (its own module, evaluated directly)
    m = grid.model_efficacies(0.32, 0.1, 0.4, 24.0, 6.2e4, models=("terzaghi",))
    assert isinstance(m["terzaghi"], float) and 0.3125 < m["terzaghi"] < 1
    for f in out["files"].values():
        assert os.path.exists(f)


@pytest.mark.parametrize(
    "argv, name",
    [
        (["--b", "0.4"], "b"),
        (["--h", "0"], "--h"),
        (["--delta", "-0.001"], "--delta"),
        (["--speed", "0"], "--speed"),
    ],
)
def test_cli_rejects_bad_inputs(argv, name, tmp_path, capsys):
    # through the entry point, which turns the UsageError into one line and exit status 2
    assert cli.main(["trapdoor", "--out", str(tmp_path / "out")] + argv) == 2
    assert f"{name} must" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "out")


def test_measurement_circles_match_region_stress(result):
    import jax.numpy as jnp
    from pembjax.dem import observables

    config, state, params = result.config, result.state, result.params
    r = result.radii
    m = T.particle_stress_moments(config, state, params)
    p = np.asarray(state.pos)
    band = (p[:, 1] > 0.01) & (p[:, 1] < 0.03)
    ref = np.asarray(observables.region_stress(config, state, params, jnp.asarray(band), S * 0.02))
    np.testing.assert_allclose(m[band].sum(0) / (S * 0.02), ref, rtol=1e-10, atol=1e-9)
    c = np.array([[0.04, 0.03]])
    R = 0.012
    inside = np.sum((p - c) ** 2, 1) < R * R
    ref_c = np.asarray(observables.region_stress(config, state, params, jnp.asarray(inside), np.pi * R * R))
    np.testing.assert_allclose(T.circle_stresses(m, p, r, c, R)[0], ref_c, rtol=1e-10, atol=1e-9)


def test_stress_fields_and_k(result):
    for fld in (result.field_initial, result.field_final):
        assert fld["k"].shape == (len(fld["y"]), len(fld["x"]))
        assert np.all(fld["szz"] > 0)
    k0 = np.nanmean(result.field_initial["k"])
    assert 0.1 < k0 < 2.0
    if result.external_failure_surface:
        assert result.k_external is None or 0.05 < result.k_external < 5
    else:
        assert result.theta_deg is None and result.k_external is None


def _synthetic(s, b, theta_deg, y_stable, top=0.4, cell=0.01):
    x = (np.arange(int(round(s / cell))) + 0.5) * cell
    y = (np.arange(int(round(top / cell))) + 0.5) * cell
    X, Y = np.meshgrid(x, y)
    edge = 0.5 * b - Y / np.tan(np.radians(theta_deg))  # outward-leaning external surface
    moving = (np.minimum(X, s - X) >= edge) & (Y < y_stable)
    core = np.minimum(X, s - X) >= 0.5 * b + 0.1 * Y  # active zone (internal surface)
    w = np.where(moving, np.where(core, 1.0, 0.5), 0.0)
    return dict(x=x, y=y, ux=np.zeros_like(w), uy=-0.01 * w, count=np.ones_like(w))


def test_failure_surfaces_on_synthetic_fields():
    s, b = 0.32, 0.1
    out = T.failure_surfaces(_synthetic(s, b, 60.0, 0.06), s, b, 0.01)
    assert out["external_exists"]
    assert abs(out["theta_deg"] - 60.0) < 8.0
    assert set(np.unique(out["zone"])) == {0, 1, 2}
    assert len(out["internal"]) > 0 and len(out["external"]) > 0
    # the outward reach: the boundary leans out over the cap up to y_stable = 0.06 m -> b/2 - x at that
    # height, within one cell; a vertical boundary at the trapdoor edge reaches less than one cell
    reach_exact = 0.06 / np.tan(np.radians(60.0))
    assert abs(out["outward_reach"] - reach_exact) <= 0.01 + 1e-12
    vertical = T.failure_surfaces(_synthetic(s, b, 89.9, 1.0), s, b, 0.01)
    assert -0.01 < vertical["outward_reach"] < 0.01
    assert T.failure_surfaces(_synthetic(s, b, 60.0, 0.0), s, b, 0.01)["outward_reach"] is None
    # the moving zone reaches the surface: no external surface, no theta
    for ref in ("pile_column", "absolute"):
        out = T.failure_surfaces(_synthetic(s, b, 60.0, 1.0), s, b, 0.01, reference=ref)
        assert not out["external_exists"] and out["theta_deg"] is None and out["point_b"] is None
    # a block settling uniformly over the whole cell counts as stable relative to the pile column
    d = _synthetic(s, b, 60.0, 0.06)
    d["uy"] = d["uy"] - 0.004
    assert T.failure_surfaces(d, s, b, 0.01)["external_exists"]
    assert not T.failure_surfaces(d, s, b, 0.01, reference="absolute")["external_exists"]
    with pytest.raises(ValueError, match="reference"):
        T.failure_surfaces(d, s, b, 0.01, reference="x")


def test_grid_cli_writes_an_efficacy_csv(result, tmp_path, monkeypatch, capsys):
    from pembjax.arching.data import load_efficacy_csv

    calls = []
    monkeypatch.setattr(T, "trapdoor_test", lambda *a, **k: calls.append((a, k)) or result)
    args = _parser().parse_args(
        [
            "trapdoor-grid",
            "--s",
            "0.08",
            "--h",
            "0.06,0.07",
            "--b",
            str(B),
            "--delta",
            str(DELTA),
            "--stages",
            "4",
            "--json",
            "--jobs",
            "1",
            "--out",
            str(tmp_path),
        ]
    )  # in this process: the stand-in is seen
    assert args.func(args) == 0
    cases = [c[0][0] for c in calls]  # the grid passes one TrapdoorCase per run
    assert [(c.s, c.h, c.b) for c in cases] == [(0.08, 0.06, B), (0.08, 0.07, B)]
    assert all(c.stages == 4 and c.hold and not c.settle_frictionless for c in cases)
    out = json.loads(capsys.readouterr().out)
    assert len(out["cases"]) == 2
    data = load_efficacy_csv(out["files"]["csv"])
    np.testing.assert_allclose(data["E"], result.held_efficacy[-1], rtol=1e-15)
    assert np.all(np.isfinite(data["sigma_E"]))
    # bad grid values are refused before any run
    assert (
        cli.main(["trapdoor-grid", "--s", "0.08", "--h", "0.06,-1", "--b", "0.02", "--out", str(tmp_path / "bad")]) == 2
    )
    assert "--h must" in capsys.readouterr().err and not os.path.exists(tmp_path / "bad")


def test_settle_frictionless_first(result, monkeypatch):
    seen = []

    class Stop(Exception):
        pass

    def fake_settle(config, state, params, **kw):
        seen.append((float(params.mu), np.asarray(params.wall_mu).tolist()))
        if len(seen) == 2:
            raise Stop
        return config, state, dict(steps=0, imbalance=0.0, vmax=0.0, wall_time_s=0.0)

    monkeypatch.setattr(T.run, "settle", fake_settle)  # where trapdoor_test looks it up
    with pytest.raises(Stop):
        T.trapdoor_test(
            S, H, B, delta_max=DELTA, sample=(result.positions_start, result.radii), settle_frictionless=True
        )
    assert seen[0] == (0.0, [0.0] * 7)
    assert seen[1][0] == T.MU and seen[1][1][:5] == [T.MU] * 5 and seen[1][1][5:] == [0.0, 0.0]
