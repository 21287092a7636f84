"""Analysis of biaxial test records (numpy only): the study's friction-angle envelopes over peak states
and the elastic moduli of an unload-reload loop's unloading branch. Used by
:mod:`pembjax.scenes.biaxial` (which re-exports them) and usable on any records, e.g. a laboratory's.
Stresses in Pa, compression positive.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def mohr_coulomb_fit(sigma1: ArrayLike, sigma3: ArrayLike) -> tuple[float, float, float, float]:
    """Least-squares Mohr-Coulomb envelope through peak states: t = c cos(phi) + s sin(phi).

    t = (s1 - s3) / 2, s = (s1 + s3) / 2. Returns (phi_deg, phi_se_deg, c, c_se); standard errors from
    the ordinary least-squares covariance (nan with fewer than 3 points).
    """
    s1 = np.asarray(sigma1, float)
    s3 = np.asarray(sigma3, float)
    t = 0.5 * (s1 - s3)
    s = 0.5 * (s1 + s3)
    A = np.c_[np.ones_like(s), s]
    coef, *_ = np.linalg.lstsq(A, t, rcond=None)
    a, b = coef
    phi = np.arcsin(np.clip(b, -1, 1))
    c = a / np.cos(phi)
    if len(s) > 2:
        res = t - A @ coef
        var = res @ res / (len(s) - 2)
        cov = var * np.linalg.inv(A.T @ A)
        se_b = np.sqrt(cov[1, 1])
        se_phi = se_b / np.sqrt(max(1 - b * b, 1e-30))
        # c = a / cos(phi(b)): first-order propagation
        dc_da = 1 / np.cos(phi)
        dc_db = a * np.sin(phi) / np.cos(phi) ** 2 / np.sqrt(max(1 - b * b, 1e-30))
        se_c = np.sqrt(dc_da**2 * cov[0, 0] + dc_db**2 * cov[1, 1] + 2 * dc_da * dc_db * cov[0, 1])
    else:
        se_phi = se_c = float("nan")
    return float(np.degrees(phi)), float(np.degrees(se_phi)), float(c), float(se_c)


def friction_angle_through_origin(sigma1: ArrayLike, sigma3: ArrayLike) -> tuple[float, float]:
    """Least-squares envelope through the origin (c = 0): t = s sin(phi), t = (s1 - s3)/2, s = (s1 + s3)/2.

    sin(phi) = sum(t s) / sum(s^2). Returns (phi_deg, phi_se_deg); the standard error from the residuals
    (n - 1 degrees of freedom; nan with a single point). With one point this is eq. 4 itself.
    """
    s1 = np.asarray(sigma1, float)
    s3 = np.asarray(sigma3, float)
    t = 0.5 * (s1 - s3)
    s = 0.5 * (s1 + s3)
    ss = float(s @ s)
    b = float(t @ s) / ss
    phi = np.arcsin(np.clip(b, -1, 1))
    if len(s) > 1:
        res = t - b * s
        se_b = np.sqrt(float(res @ res) / (len(s) - 1) / ss)
        se_phi = se_b / np.sqrt(max(1 - b * b, 1e-30))
    else:
        se_phi = float("nan")
    return float(np.degrees(phi)), float(np.degrees(se_phi))


def unload_branch_moduli(eps_a: np.ndarray, q: np.ndarray, eps_lat: np.ndarray) -> tuple[float, float]:
    """(E_ur [Pa], nu_ur [-]) of one unloading branch (records from the turn of loading on): the
    least-squares slopes dq / d eps_a and -d eps_lat / d eps_a (eps_lat = 1 - w / w_0, compression
    positive). At constant sigma_3 and before any contact slides again these are the sample's elastic
    (plane) Young's modulus and Poisson's ratio."""
    e = np.asarray(eps_a, float) - float(eps_a[0])
    A = np.c_[e, np.ones_like(e)]
    kq = np.linalg.lstsq(A, np.asarray(q, float), rcond=None)[0][0]
    kl = np.linalg.lstsq(A, np.asarray(eps_lat, float), rcond=None)[0][0]
    return float(kq), float(-kl)
