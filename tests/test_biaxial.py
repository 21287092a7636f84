"""Biaxial test scene: servo confinement, shearing, stresses and the Mohr-Coulomb fit."""

import json
import subprocess
import sys

import numpy as np
import pytest

from pembjax.scenes.biaxial import biaxial_sample, biaxial_test, friction_angle_through_origin, mohr_coulomb_fit
from pembjax.scenes.biaxial_walls import build_phase, observe_walls, stack_members, wall_stresses

SIZE = 0.06


@pytest.fixture(scope="module")
def sample():
    return biaxial_sample(SIZE, 0.18, seed=1)


@pytest.fixture(scope="module")
def result(sample):
    pos, r, info = sample
    return biaxial_test(pos, r, SIZE, SIZE, (20e3, 40e3), axial_strain=0.03, n_records=20, inertial_number=1e-3), info


@pytest.fixture(scope="module")
def result_absolute(sample):
    pos, r, _ = sample
    return biaxial_test(
        pos,
        r,
        SIZE,
        SIZE,
        (20e3, 40e3),
        axial_strain=0.03,
        n_records=20,
        inertial_number=1e-3,
        damping_frame="absolute",
    )


def test_mohr_coulomb_fit_recovers_a_known_envelope():
    phi, c = np.radians(24.0), 5e3
    s3 = np.array([20e3, 30e3, 40e3])
    # peak states on the envelope: (s1 - s3)/2 = c cos(phi) + (s1 + s3)/2 sin(phi)
    s1 = (s3 * (1 + np.sin(phi)) + 2 * c * np.cos(phi)) / (1 - np.sin(phi))
    phi_f, phi_se, c_f, c_se = mohr_coulomb_fit(s1, s3)
    assert phi_f == pytest.approx(24.0, abs=1e-9)
    assert c_f == pytest.approx(c, rel=1e-9)
    assert phi_se < 1e-6 and c_se < 1e-3
    noisy = s1 * (1 + np.array([0.02, -0.01, 0.015]))
    assert mohr_coulomb_fit(noisy, s3)[1] > 0.1  # honest error bars from the residuals


def test_friction_angle_through_origin_closed_form():
    # on an envelope through the origin every circle touches it: phi exact, zero error
    phi = np.radians(24.4)
    s3 = np.array([20e3, 30e3, 40e3])
    s1 = s3 * (1 + np.sin(phi)) / (1 - np.sin(phi))
    phi_f, se = friction_angle_through_origin(s1, s3)
    assert phi_f == pytest.approx(24.4, abs=1e-9) and se < 1e-9
    # one circle: eq. 4 itself
    assert friction_angle_through_origin([3.0], [1.0])[0] == pytest.approx(30.0, abs=1e-9)
    # two circles with sin(phi_i) = 0.5 and 0.3 and centres s = 2 and 1 (t = 1 and 0.3):
    # sin(phi) = (1 * 2 + 0.3 * 1) / (2^2 + 1^2) = 0.46
    s1, s3 = np.array([3.0, 1.3]), np.array([1.0, 0.7])
    phi_f, se = friction_angle_through_origin(s1, s3)
    assert phi_f == pytest.approx(np.degrees(np.arcsin(0.46)), abs=1e-9)
    # residuals 1 - 0.92 = 0.08 and 0.3 - 0.46 = -0.16, 1 dof: se(sin) = sqrt(0.032 / 5)
    assert se == pytest.approx(np.degrees(np.sqrt(0.032 / 5) / np.sqrt(1 - 0.46**2)), rel=1e-9)
    # with a cohesive envelope the c = 0 fit is steeper than the Mohr-Coulomb phi
    c = 10e3
    s1 = (s3_ := np.array([20e3, 30e3, 40e3])) * (1 + np.sin(phi)) / (1 - np.sin(phi)) + 2 * c * np.cos(phi) / (
        1 - np.sin(phi)
    )
    assert friction_angle_through_origin(s1, s3_)[0] > mohr_coulomb_fit(s1, s3_)[0] + 5


def test_confinement_is_held_and_the_sample_shears(result):
    res, info = result
    assert res.q.shape == (2, 21)
    # the servo holds sigma_3 during shearing: on average within 3 %; single records of this tiny
    # (260-disk) sample fluctuate more (force-chain collapse) but stay within 8 %
    rel = np.abs(res.sigma3[:, 1:] / res.confining[:, None] - 1)
    assert np.mean(rel) < 0.03
    assert np.max(rel) < 0.08
    # consolidated isotropically: q ~ 0 at the start, then a clear peak
    assert np.all(np.abs(res.q[:, 0]) < 0.02 * res.confining)
    assert np.all(res.peak_q > 0.5 * res.confining)
    # higher confinement, higher strength
    assert res.peak_q[1] > res.peak_q[0]
    # eq. 4 at the peak
    k = 0
    ip = int(np.argmax(res.q[k]))
    s1, s3 = res.sigma1[k, ip], res.sigma3[k, ip]
    assert res.peak_friction_angle_deg[k] == pytest.approx(np.degrees(np.arcsin((s1 - s3) / (s1 + s3))))
    # friction_angle_deg is the study's eq. 4 with c = 0, the envelope through the origin; a weighted
    # mean of the per-pressure sin(phi): between their extremes
    rows = np.arange(len(res.confining))
    ipk = np.argmax(res.q, axis=1)
    s1p, s3p = res.sigma1[rows, ipk], res.sigma3[rows, ipk]
    assert res.peak_friction_angle_deg.min() - 1e-9 <= res.friction_angle_deg
    assert res.friction_angle_deg <= res.peak_friction_angle_deg.max() + 1e-9
    assert (res.friction_angle_deg, res.friction_angle_se_deg) == friction_angle_through_origin(s1p, s3p)
    np.testing.assert_array_equal(
        [
            res.mohr_coulomb_friction_angle_deg,
            res.mohr_coulomb_friction_angle_se_deg,
            res.cohesion_pa,
            res.cohesion_se_pa,
        ],
        mohr_coulomb_fit(s1p, s3p),
    )  # nan: 2 points
    # eq. 4 at the residual state (tail means of q and sigma_3)
    tail = max(1, res.q.shape[1] // 10)
    qr, s3r = res.q[:, -tail:].mean(axis=1), res.sigma3[:, -tail:].mean(axis=1)
    np.testing.assert_allclose(res.residual_friction_angle_deg, np.degrees(np.arcsin(qr / (qr + 2 * s3r))))
    # sigma_1 from the floor: equal to the platen's in the consolidated state
    assert res.sigma1_floor.shape == res.sigma1.shape
    np.testing.assert_allclose(res.sigma1_floor[:, 0], res.sigma1[:, 0], rtol=0.03)
    for k in rows:  # the ratio over the loading to the peak, as reported
        assert res.floor_over_top_to_peak[k] == pytest.approx(
            res.sigma1_floor[k, 1 : ipk[k] + 1].mean() / res.sigma1[k, 1 : ipk[k] + 1].mean()
        )
    assert res.damping_frame == "affine"
    assert np.all(res.inertial_number <= 1e-3 + 1e-12)
    assert 10 < res.mohr_coulomb_friction_angle_deg < 45
    assert abs(res.porosity - 0.18) < 0.02
    # strain bookkeeping
    assert res.axial_strain[0, 0] == 0 and res.axial_strain[0, -1] == pytest.approx(0.03, rel=0.05)


def test_affine_damping_frame_removes_the_drag_on_the_platen(result, result_absolute):
    """PFC's local damping opposes every particle's absolute velocity, which in a sample compressed by a
    moving platen points towards the floor: the damping pushes the particles towards the platen, and the
    floor carries less than the platen pushes (sigma_1 over-stated, benchmarks/biaxial.md). Relative to
    the walls' affine field (the default) the drag is gone: the floor carries what the platen pushes, to
    the sample's inertia, and the strength is lower."""
    res, _ = result
    ab = result_absolute
    assert ab.damping_frame == "absolute"
    assert np.all(ab.sigma1_floor[:, 1:].mean(axis=1) < 0.97 * ab.sigma1[:, 1:].mean(axis=1))
    assert np.all(res.floor_over_top_to_peak > ab.floor_over_top_to_peak)
    assert np.all(np.abs(res.floor_over_top_to_peak - 1) < 0.05)
    assert res.friction_angle_deg < ab.friction_angle_deg
    # the same sample and the same consolidation target: only the damping's frame differs
    np.testing.assert_array_equal(res.confining, ab.confining)


def test_bad_inputs():
    pos = np.zeros((1, 2))
    r = np.ones(1) * 0.002
    with pytest.raises(ValueError, match="confining"):
        biaxial_test(pos, r, 0.1, 0.1, (-1.0,))
    with pytest.raises(ValueError, match="axial_strain"):
        biaxial_test(pos, r, 0.1, 0.1, axial_strain=0.9)
    with pytest.raises(ValueError, match="inertial_number"):
        biaxial_test(pos, r, 0.1, 0.1, inertial_number=0.5)


def test_phase_set_up_and_wall_records():
    """The public set-up / record functions (the calibration builds its batched graph from them)."""
    pos = np.array([[0.01, 0.01], [0.03, 0.01], [0.01, 0.03], [0.03, 0.03]])
    r = np.full(4, 0.009)
    kw = dict(
        kn=1e6,
        ks=1e6,
        mu=0.5,
        wall_mu=0.0,
        density=2000.0,
        damping=0.7,
        dt=1e-5,
        box=(-0.01, 0.05, -0.01, 0.05),
        servo_vmax=0.5,
    )
    for phase in ("consolidate", "shear"):
        cfg, st, pr = build_phase(pos, r, 0.04, 0.03, phase, **kw)
        rec = observe_walls(st)
        assert [float(rec[k]) for k in ("floor", "top", "left", "right")] == [0.0, 0.03, 0.0, 0.04]
    assert stack_members(st, 3).pos.shape == (3, 4, 2)
    s1, s3, w, h = wall_stresses(
        dict(top=0.03, floor=0.0, right=0.04, left=0.0, f_top=400.0, f_right=300.0, f_left=330.0)
    )
    assert (w, h) == (0.04, 0.03) and s1 == pytest.approx(1e4) and s3 == pytest.approx(1.05e4)
    with pytest.raises(ValueError, match="phase must be 'consolidate' or 'shear'"):
        build_phase(pos, r, 0.04, 0.03, "load", **kw)


def test_cli_json(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "pembjax",
            "biaxial",
            "--size",
            "0.05",
            "--confining",
            "20e3,40e3",
            "--strain",
            "0.01",
            "--records",
            "5",
            "--inertial",
            "1e-3",
            "--json",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    d = json.loads(out.stdout.strip().splitlines()[-1])
    for key in (
        "friction_angle_deg",
        "mohr_coulomb_friction_angle_deg",
        "cohesion_pa",
        "peak_q_pa",
        "porosity",
        "floor_over_top_to_peak",
        "floor_over_top_mean",
    ):
        assert key in d
    assert len(d["floor_over_top_mean"]) == 2 and all(0.3 < x < 1.2 for x in d["floor_over_top_mean"])
    assert len(d["peak_q_pa"]) == 2
    assert (tmp_path / "biaxial_curves.csv").exists() and (tmp_path / "biaxial_mohr.png").exists()
