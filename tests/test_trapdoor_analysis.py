"""The trapdoor analysis on a hand-made stored state (positions written to an .npz by numpy; no DEM run),
against hand-computed values."""

import numpy as np
import pytest

from pembjax.scenes import trapdoor as T

S, B, TOP, CELL, DELTA = 0.2, 0.08, 0.1, 0.01, 0.01  # 20 x 10 cells of 10 mm; b/2 = 40 mm
NX, NY = 20, 10
#: the settlement w = -u_y / delta per cell: an inclined external boundary leaning out over the cap
#: (first moving column 3, 2, 1 in rows 0, 1, 2: 45 degrees, one cell per row), an active core two
#: columns further in, rows 3-9 at rest; mirror-symmetric about x = s/2
EDGE = {0: 3, 1: 2, 2: 1}


def _w():
    w = np.zeros((NY, NX))
    for j, i0 in EDGE.items():
        for i in range(NX):
            k = min(i, NX - 1 - i)  # column counted from the nearer pile centre line
            w[j, i] = 1.0 if k >= i0 + 2 else 0.5 if k >= i0 else 0.0
    return w


def _stored_state(tmp_path):
    """One disk at each cell centre (reference positions) and its position after lowering: the disks of
    each cell move down by w delta; four more disks test the binning edges. Stored and read back."""
    xc, yc = (np.arange(NX) + 0.5) * CELL, (np.arange(NY) + 0.5) * CELL
    X, Y = np.meshgrid(xc, yc)
    p0 = np.c_[X.ravel(), Y.ravel()]
    p1 = p0 + np.c_[np.zeros(p0.shape[0]), -DELTA * _w().ravel()]
    np.savez(tmp_path / "state.npz", positions_start=p0, positions_end=p1, radii=np.full(len(p0), 0.004))
    with np.load(tmp_path / "state.npz") as z:
        return z["positions_start"], z["positions_end"], z["radii"]


def test_displacement_field_of_a_rigid_shift(tmp_path):
    p0, _, _ = _stored_state(tmp_path)
    shift = np.array([0.003, -0.002])
    d = T.displacement_field(p0, p0 + shift, S, TOP, cell=CELL)
    np.testing.assert_allclose(d["x"], (np.arange(NX) + 0.5) * CELL, rtol=1e-12)
    np.testing.assert_allclose(d["y"], (np.arange(NY) + 0.5) * CELL, rtol=1e-12)
    assert np.all(d["count"] == 1)
    np.testing.assert_allclose(d["ux"], 0.003, rtol=1e-12)
    np.testing.assert_allclose(d["uy"], -0.002, rtol=1e-12)
    # disks above the top go to the top row, below the base to the bottom row; an empty cell is NaN
    extra = np.array([[0.005, 0.15], [0.005, -0.01], [0.195, 0.0999], [0.105, 0.055]])
    q0 = np.r_[p0[:-1], extra]  # the last cell (top right) loses its disk ...
    u = np.r_[np.zeros((len(p0) - 1, 2)), [[0.0, -0.004], [0.0, -0.002], [0.001, 0.0], [0.0, 0.0]]]
    d = T.displacement_field(q0, q0 + u, S, TOP, cell=CELL)
    assert d["count"][NY - 1, 0] == 2 and d["uy"][NY - 1, 0] == pytest.approx(-0.002)
    assert d["count"][0, 0] == 2 and d["uy"][0, 0] == pytest.approx(-0.001)
    assert d["count"][NY - 1, NX - 1] == 1 and d["ux"][NY - 1, NX - 1] == pytest.approx(0.001)  # ... gets one
    assert d["count"][5, 10] == 2
    d = T.displacement_field(p0[:-1], p0[:-1], S, TOP, cell=CELL)
    assert d["count"][NY - 1, NX - 1] == 0 and np.isnan(d["ux"][NY - 1, NX - 1])


@pytest.mark.parametrize("reference", ["pile_column", "absolute"])
def test_failure_surfaces_of_a_known_inclined_boundary(tmp_path, reference):
    p0, p1, _ = _stored_state(tmp_path)
    d = T.displacement_field(p0, p1, S, TOP, cell=CELL)
    np.testing.assert_allclose(-d["uy"] / DELTA, _w(), rtol=1e-12, atol=1e-15)
    out = T.failure_surfaces(d, S, B, DELTA, reference=reference)  # column 0 at rest: the same either way
    np.testing.assert_allclose(out["external"], [(0.035, 0.005), (0.025, 0.015), (0.015, 0.025)], rtol=1e-12)
    np.testing.assert_allclose(out["internal"], [(0.055, 0.005), (0.045, 0.015), (0.035, 0.025)], rtol=1e-12)
    assert out["external_exists"]  # rows 3-9 at rest span the cell above the moving zone
    assert out["rows_stable"].tolist() == [False] * 3 + [True] * 7
    np.testing.assert_allclose(out["point_b"], (0.015, 0.025), rtol=1e-12)  # farthest over the cap: row 2, column 1
    assert out["theta_deg"] == pytest.approx(45.0, abs=1e-9)  # O = (b/2, 0) = (0.04, 0) to B
    assert out["outward_reach"] == pytest.approx(0.04 - 0.015)
    zone = out["zone"]
    expected = np.where(_w() >= 0.9, 2, np.where(_w() >= 0.1, 1, 0))
    np.testing.assert_array_equal(zone, expected)
    assert (zone == 2).sum() == 2 * (10 - 5) + 2 * (10 - 4) + 2 * (10 - 3) and (zone == 1).sum() == 3 * 2 * 2


def test_moving_zone_up_to_the_surface_has_no_external_surface(tmp_path):
    p0, _, _ = _stored_state(tmp_path)
    w = np.tile(_w()[2], (NY, 1))  # every row moves like row 2
    p1 = p0 - np.c_[np.zeros(len(p0)), DELTA * w.ravel()]
    out = T.failure_surfaces(T.displacement_field(p0, p1, S, TOP, cell=CELL), S, B, DELTA)
    assert not out["external_exists"] and out["theta_deg"] is None and out["point_b"] is None
    assert out["outward_reach"] == pytest.approx(0.04 - 0.015) and len(out["external"]) == NY


def test_surface_height_unit_weight_and_circle_stresses_by_hand():
    # two columns of 2 d_max (4 r_max = 16 mm) over s = 32 mm: tops 0.050 + 0.004 and 0.030 + 0.004
    pos = np.array([[0.004, 0.05], [0.004, 0.01], [0.02, 0.03], [0.028, 0.02]])
    r = np.full(4, 0.004)
    assert T.surface_height(pos, r, 0.032) == pytest.approx(0.5 * (0.054 + 0.034))
    y = np.array([0.05, 0.1, 0.15, 0.2])
    assert T.unit_weight_from_slope(y, 6e4 * (0.3 - y)) == pytest.approx(6e4, rel=1e-12)
    with pytest.raises(ValueError, match="two stress bands"):
        T.unit_weight_from_slope(y[:1], y[:1])
    m = np.arange(16, dtype=float).reshape(4, 2, 2)
    sig = T.circle_stresses(m, pos, r, [[0.004, 0.03], [0.1, 0.1]], 0.021)
    np.testing.assert_allclose(sig[0], (m[0] + m[1] + m[2]) / (np.pi * 0.021**2), rtol=1e-12)  # 4th: 0.026 away
    assert np.all(sig[1] == 0.0)
    assert T.outward_reach([(0.01, 0.0), (0.03, 0.02)], 0.08) == pytest.approx(0.03)
    assert T.outward_reach([], 0.08) is None
