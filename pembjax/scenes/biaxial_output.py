"""Files of a biaxial test's result (:class:`pembjax.scenes.biaxial_result.BiaxialResult`): the curves as CSV
(:func:`write_outputs`) and two figures, q / eps_v against eps_a (:func:`plot_curves`) and the peak
Mohr circles with the fitted envelopes (:func:`plot_mohr`). Used by ``pembjax biaxial`` and
``pembjax reproduce``. Stresses in Pa in the CSV, kPa on the figures; the user's matplotlib backend is
left alone (:mod:`pembjax.plotting`).
"""

from __future__ import annotations

import csv
import os
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from pembjax.scenes.biaxial_result import BiaxialResult


#: the files :func:`write_outputs` writes, by role (the commands check these paths before they run)
OUTPUT_FILES = dict(curves_png="biaxial_curves.png", mohr_png="biaxial_mohr.png", curves_csv="biaxial_curves.csv")


def write_outputs(res: BiaxialResult, out: str) -> None:
    """CSV of the curves and two PNG figures (curves; Mohr circles with the fitted envelope)."""
    with open(os.path.join(out, OUTPUT_FILES["curves_csv"]), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "sigma3_pa",
                "axial_strain",
                "q_pa",
                "volumetric_strain",
                "sigma1_pa",
                "sigma3_measured_pa",
                "sigma1_floor_pa",
            ]
        )
        for k, s3 in enumerate(res.confining):
            for j in range(res.q.shape[1]):
                w.writerow(
                    [
                        s3,
                        res.axial_strain[k, j],
                        res.q[k, j],
                        res.volumetric_strain[k, j],
                        res.sigma1[k, j],
                        res.sigma3[k, j],
                        res.sigma1_floor[k, j],
                    ]
                )
    plot_curves(res).savefig(os.path.join(out, OUTPUT_FILES["curves_png"]), dpi=130, bbox_inches="tight")
    plot_mohr(res).savefig(os.path.join(out, OUTPUT_FILES["mohr_png"]), dpi=130, bbox_inches="tight")


def plot_curves(res: BiaxialResult) -> Figure:
    """q [kPa] and volumetric strain [%] against axial strain [%], one line per sigma_3."""
    from pembjax.plotting import figure

    fig, (a1, a2) = figure(1, 2, figsize=(11, 4.2))
    for k, s3 in enumerate(res.confining):
        a1.plot(100 * res.axial_strain[k], res.q[k] / 1e3, label=f"$\\sigma_3$ = {s3 / 1e3:g} kPa")
        a2.plot(100 * res.axial_strain[k], 100 * res.volumetric_strain[k])
    a1.set_xlabel("axial strain $\\varepsilon_a$ [%]")
    a1.set_ylabel("q = $\\sigma_1 - \\sigma_3$ [kPa]")
    a1.legend()
    a2.set_xlabel("axial strain $\\varepsilon_a$ [%]")
    a2.set_ylabel("volumetric strain $\\varepsilon_v$ [%] (compression +)")
    fig.suptitle(f"pembjax biaxial test, {res.n_particles} disks, porosity {res.porosity:.3f}")
    return fig


def plot_mohr(res: BiaxialResult) -> Figure:
    """Peak Mohr circles (one per sigma_3) with the Mohr-Coulomb and c = 0 envelopes [kPa]."""
    from pembjax.plotting import figure

    fig, ax = figure(figsize=(7, 4.2))
    rows = np.arange(len(res.confining))
    ip = np.argmax(res.q, axis=1)
    s1, s3 = res.sigma1[rows, ip] / 1e3, res.sigma3[rows, ip] / 1e3
    th = np.linspace(0, np.pi, 200)
    for a, b, s3c in zip(s1, s3, res.confining):
        c, r = 0.5 * (a + b), 0.5 * (a - b)
        ax.plot(c + r * np.cos(th), r * np.sin(th), label=f"peak, $\\sigma_3$ = {s3c / 1e3:g} kPa")
    sig = np.linspace(0, s1.max() * 1.05, 50)
    ax.plot(
        sig,
        sig * np.tan(np.radians(res.friction_angle_deg)),
        "k-",
        label=f"c = 0 (eq. 4, the study's): $\\varphi$ = {res.friction_angle_deg:.1f} $\\pm$ "
        f"{res.friction_angle_se_deg:.1f}$^\\circ$",
    )
    phi = np.radians(res.mohr_coulomb_friction_angle_deg)
    ax.plot(
        sig,
        res.cohesion_pa / 1e3 + sig * np.tan(phi),
        "k--",
        label=f"Mohr-Coulomb fit: $\\varphi$ = {res.mohr_coulomb_friction_angle_deg:.1f} $\\pm$ "
        f"{res.mohr_coulomb_friction_angle_se_deg:.1f}$^\\circ$ (std. error), "
        f"c = {res.cohesion_pa / 1e3:.1f} kPa",
    )
    ax.set_xlabel("normal stress $\\sigma$ [kPa]")
    ax.set_ylabel("shear stress $\\tau$ [kPa]")
    ax.set_title("peak Mohr circles (one per $\\sigma_3$) and envelopes", fontsize=10)
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize=8)
    return fig
