"""The biaxial test's unload-reload loop (``unload_reload``): the elastic moduli of its unloading branch
against the closed form of a triangular lattice, the records with and without the loop, bad input."""

import numpy as np
import pytest

import pembjax

pembjax.enable_x64()

from pembjax.scenes import biaxial as bx  # noqa: E402
from pembjax.scenes.biaxial_result import monotonic  # noqa: E402

R = 2e-3
KN = 2.25e7


def hex_lattice(nx, ny, r=R):
    """A triangular lattice of equal disks touching each other and the four walls' lines (rows
    horizontal; odd rows shifted by r, one disk fewer): (pos, radii, width, height) [m]."""
    pos = []
    for j in range(ny):
        xs = r + 2 * r * np.arange(nx) if j % 2 == 0 else 2 * r + 2 * r * np.arange(nx - 1)
        pos += [(x, r + j * np.sqrt(3) * r) for x in xs]
    return np.array(pos), np.full(len(pos), r), 2 * r * nx, 2 * r + (ny - 1) * np.sqrt(3) * r


def lattice_moduli(kn_c, ks_c):
    """Plane Young's modulus [Pa] and Poisson's ratio of a triangular lattice with contact stiffnesses
    kn_c, ks_c [N/m] (unit thickness), from the affine deformation, which is exact for this lattice (every
    disk a centre of symmetry; the tangential forces' torques cancel): lambda = sqrt(3)/4 (kn - ks),
    mu = sqrt(3)/4 (kn + ks), so E = 2 sqrt(3) kn (kn + ks) / (3 kn + ks) and nu = (kn - ks) / (3 kn + ks)."""
    return 2 * np.sqrt(3) * kn_c * (kn_c + ks_c) / (3 * kn_c + ks_c), (kn_c - ks_c) / (3 * kn_c + ks_c)


@pytest.mark.parametrize("ks_over_kn", [0.25, 1.0])
def test_unloading_branch_gives_the_lattice_moduli(ks_over_kn):
    """A 449-disk triangular lattice, friction 10 (no contact slides), loaded slowly to 2e-4 and
    unloaded by 5e-5: nu_ur within 0.03 of (kn - ks) / (3 kn + ks) (ks shows: 0.23 at ks = kn / 4, 0 at
    ks = kn) and E_ur within 20 % of the closed form (contact stiffness kn / 2, the series rule of study
    eq. 3). Both come out below the bulk lattice's, by the sample's boundary (the walls' contacts add
    compliance at its ends, the shifted rows do not touch the side walls): measured on these 23 rows at
    ks = kn / 2, E_ur 0.87 of the closed form and nu_ur 0.129 against 0.143; at ks = kn / 4, nu_ur 0.209
    against 0.231."""
    pos, r, w, h = hex_lattice(20, 23)
    ks = ks_over_kn * KN
    res = bx.biaxial_test(
        pos,
        r,
        w,
        h,
        [20e3],
        kn=KN,
        ks=ks,
        mu=10.0,
        axial_strain=4e-4,
        inertial_number=1e-5,
        n_records=20,
        unload_reload=dict(at=2e-4, strain=5e-5),
        consolidation_steps=40000,
    )
    u = res.unload_reload
    E, nu = lattice_moduli(KN / 2, ks / 2)
    assert u["poisson"][0] == pytest.approx(nu, abs=0.03)
    assert u["modulus"][0] == pytest.approx(E, rel=0.2)
    # the loop's records: down by the loop's strain, back up; monotonic() takes them out
    i0, it, i1 = u["start"], u["turn"], u["end"]
    ea = res.axial_strain[0]
    assert ea[i0] - ea[it] == pytest.approx(5e-5, rel=0.1) and ea[i1] == pytest.approx(ea[i0], abs=2e-6)
    assert np.all(np.diff(ea[i0 : it + 1]) < 0) and np.all(np.diff(ea[it : i1 + 1]) > 0)
    mono = monotonic(res, "axial_strain")[0]
    assert len(mono) == len(ea) - (i1 - i0) and np.all(np.diff(mono) >= 0)
    assert res.to_json()["unload_reload"]["poisson"] == [float(u["poisson"][0])]


def test_unload_branch_moduli_are_the_slopes():
    e = np.linspace(0.01, 0.0099, 11)
    q = 3e4 + 2e7 * (e - 0.01)
    lat = -0.25 * (e - 0.01) + 1e-3
    E, nu = bx.unload_branch_moduli(e, q, lat)
    assert E == pytest.approx(2e7) and nu == pytest.approx(0.25)


@pytest.mark.parametrize(
    "loop",
    [
        dict(at=0.05),
        dict(at=0.01, strain=0.02),
        dict(at=0.01, speed=0.0),
        dict(at=float("nan")),
        dict(at=0.01, records=1),
        dict(depth=1),
    ],
)
def test_bad_loops_are_refused_before_any_work(loop):
    pos, r, w, h = hex_lattice(4, 4)
    with pytest.raises(ValueError, match="unload_reload"):
        bx.biaxial_test(pos, r, w, h, [20e3], axial_strain=0.02, unload_reload=loop)
