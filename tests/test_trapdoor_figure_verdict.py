"""The displacement figure agrees with the failure-surface verdict (issue 26, item 3).

Hand-made displacement fields (no DEM run, well under a second each): an inclined external surface closed
from above by a stable zone (accepted), the same with the moving zone up to the surface (rejected), no
moving zone at all (rejected). The figure's legend is read through its matplotlib objects; the numbers
that decided the verdict must be in the result's summary, the trapdoor CLI's JSON and the reproduce report.
"""

import argparse
import json

import numpy as np
import pytest

from pembjax.scenes import trapdoor as T
from pembjax.scenes.reproduce import report as R
from pembjax.scenes.reproduce import report_md
from pembjax.scenes.trapdoor import cli as trapdoor_cli

S, B, TOP, DELTA = 0.32, 0.1, 0.2, 0.01
EXT = "external failure surface"


def _synthetic(y_stable, theta_deg=60.0, cell=0.01):
    """The field of tests/test_trapdoor.py::_synthetic: an outward-leaning moving zone (w = 0.5, its core
    w = 1) below ``y_stable``, at rest above."""
    x = (np.arange(int(round(S / cell))) + 0.5) * cell
    y = (np.arange(int(round(TOP / cell))) + 0.5) * cell
    X, Y = np.meshgrid(x, y)
    edge = 0.5 * B - Y / np.tan(np.radians(theta_deg))
    moving = (np.minimum(X, S - X) >= edge) & (Y < y_stable)
    core = np.minimum(X, S - X) >= 0.5 * B + 0.1 * Y
    w = np.where(moving, np.where(core, 1.0, 0.5), 0.0)
    return dict(x=x, y=y, ux=np.zeros_like(w), uy=-DELTA * w, count=np.ones_like(w))


def _result(disp):
    """A TrapdoorResult around ``disp`` whose verdict is failure_surfaces' (as trapdoor_test sets it)."""
    surf = T.failure_surfaces(disp, S, B, DELTA)
    n = 4
    z = np.zeros(n)
    return T.TrapdoorResult(
        s=S,
        b=B,
        h=TOP,
        n_particles=10,
        weight=1.0,
        surface=TOP,
        porosity=0.2,
        unit_weight=6e4,
        unit_weight_mean=6e4,
        equilibrium_imbalance=0.0,
        stress_y=z,
        stress_zz=z,
        stress_xx=z,
        speed=1e-3,
        inertial_number=1e-4,
        free_fall_lag=0.0,
        delta=np.linspace(0, DELTA, n),
        pile_force=z,
        trapdoor_force=z,
        efficacy=np.linspace(0.3, 0.5, n),
        pile_stress=z,
        soil_stress=z,
        support=np.ones(n),
        held_delta=np.linspace(0, DELTA, n),
        held_efficacy=np.linspace(0.3, 0.5, n),
        held_pile_stress=z,
        held_soil_stress=z,
        held_support=np.ones(n),
        positions_start=np.zeros((10, 2)),
        positions_end=np.zeros((10, 2)),
        radii=np.full(10, 0.002),
        displacement=disp,
        surfaces=surf,
        external_failure_surface=bool(surf["external_exists"]),
        theta_deg=surf["theta_deg"],
        k_external=None,
        field_initial=dict(k=z),
        field_final=dict(k=z),
        steps=dict(settle=1, lower=2, hold=3),
        wall_time_s=dict(total=1.0),
    )


def _accepted_with_a_stray_row():
    """Accepted (stable rows from y_stable = 60 mm) plus one stray moving cell pair at y = 125 mm."""
    d = _synthetic(0.06)
    d["uy"][12, [15, 16]] = -0.5 * DELTA
    return d


def _legend(result, tmp_path, name):
    fig, ax = T.plot_displacement(result, str(tmp_path / f"{name}.png"))
    assert (tmp_path / f"{name}.png").stat().st_size > 1000
    labels = T.legend_labels(ax)
    assert labels == [t.get_text() for t in fig.legends[0].get_texts()] == T.legend_labels(fig)
    return ax, labels


def _marker_lines(ax, label):
    return [ln for ln in ax.get_lines() if ln.get_label() == label]


def test_accepted_surface_is_labelled_and_stray_candidates_are_grey(tmp_path):
    res = _result(_accepted_with_a_stray_row())
    sf = res.surfaces
    assert res.external_failure_surface and sf["external_exists"]
    assert [p[1] for p in sf["external_rejected"]] == [pytest.approx(0.125)]  # above the stable row
    assert all(p[1] < 0.06 for p in sf["external_accepted"]) and len(sf["external_accepted"]) == 6
    assert sorted(sf["external_accepted"] + sf["external_rejected"]) == sorted(sf["external"])
    ax, labels = _legend(res, tmp_path, "accepted")
    ext = [lb for lb in labels if lb.startswith(EXT)]
    assert len(ext) == 1 and "accepted" in ext[0]
    assert any(lb.startswith("straight fit O-B") for lb in labels)
    rej = [lb for lb in labels if lb.startswith("candidate points, rejected")]
    assert len(rej) == 1 and "stable row (y = 65 mm)" in rej[0]
    assert not any("no external failure surface" in lb for lb in labels)
    # the accepted triangles are exactly the accepted points; the rejected ones are hollow
    (acc_line,) = _marker_lines(ax, ext[0])
    np.testing.assert_allclose(acc_line.get_xdata(), [1e3 * p[0] for p in sf["external_accepted"]])
    (rej_line,) = _marker_lines(ax, rej[0])
    assert rej_line.get_markerfacecolor() == "none"
    assert "verdict: external failure surface" in ax.get_title()
    c = res.summary()["external_criteria"]
    assert c["accepted"] is True and c["stable_row_y"] == pytest.approx(0.065)
    assert c["n_candidate_points"] == 7 and c["n_accepted_points"] == 6
    assert c["moving_row_y"] == pytest.approx(0.005) and c["moving_row_w_max"] == pytest.approx(1.0)
    assert c["rows_above_w_max_min"] == pytest.approx(0.0) and c["f_external"] == pytest.approx(0.1)
    assert c["theta_deg"] == pytest.approx(res.theta_deg) and c["point_b"] == pytest.approx(list(sf["point_b"]))


@pytest.mark.parametrize("y_stable, why", [(1.0, "the moving zone reaches the surface"), (0.0, "no moving zone")])
def test_rejected_surface_is_not_labelled_external(tmp_path, y_stable, why):
    res = _result(_synthetic(y_stable))
    assert not res.external_failure_surface and res.theta_deg is None
    ax, labels = _legend(res, tmp_path, "rejected")
    assert not any(lb.startswith(EXT) for lb in labels)
    assert not any(lb.startswith("straight fit") for lb in labels)
    (verdict,) = [lb for lb in labels if lb.startswith("no external failure surface (")]
    assert why in verdict.replace("\n", " ")
    assert "verdict: no external failure surface" in ax.get_title()
    cand = [lb for lb in labels if lb.startswith("candidate points")]
    if y_stable > 0:  # one candidate per row, all drawn grey and hollow
        assert len(cand) == 1 and cand[0].endswith("rejected")
        (line,) = _marker_lines(ax, cand[0])
        assert line.get_markerfacecolor() == "none" and len(line.get_xdata()) == int(round(TOP / 0.01))
    else:
        assert cand == []
    c = res.summary()["external_criteria"]
    assert c["accepted"] is False and why in c["reason"] and c["n_accepted_points"] == 0
    if y_stable > 0:
        assert c["moving_row_w_max"] >= c["f_external"] and c["rows_above_w_max_min"] >= c["f_external"]
        assert c["rows_above_moving"] == int(round(TOP / 0.01)) - 1
    else:
        assert c["moving_row_y"] is None and c["n_candidate_points"] == 0


def test_summary_json_is_strict_and_carries_the_criteria():
    for disp, accepted in ((_synthetic(0.06), True), (_synthetic(1.0), False), (_synthetic(0.0), False)):
        sm = _result(disp).summary()
        text = json.dumps(sm["external_criteria"], allow_nan=False)  # no NaN: null where n/a
        c = json.loads(text)
        assert c["accepted"] is sm["external_failure_surface"] is accepted
        assert sm["external_reason"] == c["reason"] and c["reason"]
        for k in (
            "f_external",
            "f_internal",
            "reference",
            "measure",
            "moving_row_y",
            "moving_row_w_max",
            "rows_above_moving",
            "rows_above_w_max_min",
            "rows_above_w_max_min_y",
            "stable_row_y",
            "stable_row_w_max",
            "top_row_w_max",
            "n_candidate_points",
            "n_accepted_points",
            "theta_deg",
            "point_b",
            "outward_reach",
        ):
            assert k in c, k
        assert (c["stable_row_y"] is not None) is accepted and (c["theta_deg"] is not None) is accepted
    # a surfaces dict made without the criteria (older stored results) still summarises and plots
    res = _result(_synthetic(0.06))
    res.surfaces = {
        k: v
        for k, v in res.surfaces.items()
        if k not in ("external_criteria", "external_accepted", "external_rejected")
    }
    assert res.summary()["external_criteria"] is None and res.summary()["external_reason"] is None
    assert any(lb.startswith(EXT) for lb in T.legend_labels(T.plot_displacement(res)[1]))


def test_trapdoor_cli_json_and_reproduce_report_carry_the_criteria(tmp_path, monkeypatch, capsys):
    res = _result(_synthetic(1.0))
    monkeypatch.setattr(T, "trapdoor_test", lambda *a, **k: res)
    p = argparse.ArgumentParser()
    trapdoor_cli.register(p.add_subparsers(dest="command"))
    args = p.parse_args(
        [
            "trapdoor",
            "--s",
            str(S),
            "--h",
            str(TOP),
            "--b",
            str(B),
            "--delta",
            str(DELTA),
            "--json",
            "--no-models",
            "--out",
            str(tmp_path / "td"),
        ]
    )
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    stored = json.loads((tmp_path / "td" / "trapdoor_summary.json").read_text())
    for o in (out, stored):
        assert o["external_failure_surface"] is False
        assert o["external_criteria"]["accepted"] is False and o["external_criteria"]["stable_row_y"] is None
        assert "reaches the surface" in o["external_reason"]
    assert (tmp_path / "td" / "trapdoor_displacement.png").stat().st_size > 1000
    # the reproduce report (report.json and report.md) from a trapdoor stage result
    sm = dict(res.summary(), sigma_E=None, sample_method="radius_expansion")
    timing = dict(stages={}, stages_wall_s=0.0, stages_cpu_s=0.0, this_run_wall_s=0.0)
    R.build_report(str(tmp_path), "tiny", {"trapdoor_x": sm}, timing, ["reproduce"])
    rep = json.loads((tmp_path / "report.json").read_text())
    c = rep["cases"][0]["external_criteria"]
    assert c["accepted"] is False and c["rows_above_w_max_min"] == pytest.approx(
        sm["external_criteria"]["rows_above_w_max_min"]
    )
    md = (tmp_path / "report.md").read_text()
    assert "**no external failure surface**" in md and "< f_external = 0.1 | no |" in md
    assert f"| {c['moving_row_w_max']:.3f} | >= f_external = 0.1 | yes |" in md
    assert "| external failure surface | no: the moving zone reaches the surface" in md
    acc = report_md.external_criteria_md(_result(_synthetic(0.06)).summary()["external_criteria"])
    assert "**external failure surface accepted**" in acc[0] and "< f_external = 0.1 | yes |" in "\n".join(acc)
