"""Figures of ``pembjax reproduce``: the trapdoor's sigma_zz / k contours (:func:`plot_stress`) and the
arching models' E(h) beside the DEM point (:func:`plot_arching`). Each returns the figure and saves it
when given a path; the user's matplotlib backend is left alone (:mod:`pembjax.plotting`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from pembjax.scenes.reproduce.config import STUDY_PHI_DEG

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def plot_stress(field0: dict, field1: dict, s: float, b: float, path: str | None = None, title: str = "") -> Figure:
    """sigma_zz contours [kPa] before and after lowering and k = sigma_xx / sigma_zz after."""
    from pembjax.plotting import figure

    # height from the cell's aspect (equal-aspect axes): no empty band between the title and the axes
    ytop = max(float(np.max(field0["y"])) if np.size(field0["y"]) else 0.0, 1e-3) * 1e3 * 1.15 + 5
    fig, axs = figure(1, 3, figsize=(14, 1.6 + 3.7 * ytop / (s * 1e3)))
    vmax = max(float(np.nanmax(field0["szz"])), float(np.nanmax(field1["szz"]))) / 1e3 if np.size(field0["szz"]) else 1
    for ax, fld, name in (
        (axs[0], field0, "$\\sigma_{zz}$ before lowering"),
        (axs[1], field1, "$\\sigma_{zz}$ after lowering"),
    ):
        _field(fig, ax, fld, np.asarray(fld["szz"]) / 1e3, (0.0, vmax), "viridis", "$\\sigma_{zz}$ [kPa]")
        ax.set_title(name, fontsize=10)
    _field(fig, axs[2], field1, np.asarray(field1["k"]), (0.0, 2.0), "magma", "k = $\\sigma_{xx}$ / $\\sigma_{zz}$")
    axs[2].set_title("k after lowering", fontsize=10)
    for ax in axs:
        ax.plot([0, 0.5 * b * 1e3], [0, 0], "k-", lw=4)
        ax.plot([(s - 0.5 * b) * 1e3, s * 1e3], [0, 0], "k-", lw=4)
        ax.set_xlim(0, s * 1e3)
        ax.set_ylim(bottom=-5)
        ax.set_aspect("equal")
        ax.set_xlabel("x (across the unit cell) [mm]")
    axs[0].set_ylabel("y (above the pile tops) [mm]")
    # equal-aspect axes are shorter than their layout cell: put the title just above the drawn axes
    fig.canvas.draw()
    top = max(ax.get_position().y1 for ax in axs)
    fig.suptitle(
        title + " (measurement circles, eq. 6; compression positive)",
        fontsize=11,
        y=min(top + 0.5 / fig.get_figheight(), 0.99),
        va="bottom",
    )
    if path:
        fig.savefig(path, dpi=130, bbox_inches="tight")
    return fig


def _field(fig, ax, fld, z, lim, cmap, label):
    """Circle values as cells around the circle centres, with contour lines where the grid allows."""
    if not np.size(z):
        return
    x, y = np.asarray(fld["x"]) * 1e3, np.asarray(fld["y"]) * 1e3
    zm = np.ma.masked_invalid(z)
    from pembjax.plotting import colorbar

    pm = ax.pcolormesh(x, y, zm, shading="nearest", cmap=cmap, vmin=lim[0], vmax=lim[1])
    colorbar(fig, pm, ax, label=label)
    if zm.shape[0] > 1 and zm.shape[1] > 1:
        cs = ax.contour(x, y, zm, levels=np.linspace(lim[0], lim[1], 9), colors="k", linewidths=0.5)
        ax.clabel(cs, fmt="%.2g", fontsize=7)


def plot_arching(models: dict, fit: dict | None, path: str | None = None) -> Figure:
    """E(h) of the arching models at the DEM phi and gamma (and the fitted phi) beside the DEM points: one
    panel per pile geometry (s, b) of the models stage's ``cases``."""
    from pembjax.arching import evaluate
    from pembjax.plotting import figure

    groups: dict = {}
    for c in models["cases"]:
        groups.setdefault((round(c["s"], 9), round(c["b"], 9)), []).append(c)
    fig, axs = figure(1, len(groups), figsize=(6.8 * len(groups), 4.6))
    axs = np.atleast_1d(axs)
    fp = (fit or {}).get("fits", {}).get("phi", {})
    phi = models["phi_deg"]
    for ax, ((s, b), cases) in zip(axs, groups.items()):
        gamma = float(np.mean([c["unit_weight"] for c in cases]))
        hmax = max(c["h"] for c in cases)
        hs = np.linspace(0.02, max(1.5 * hmax, 2.5 * (s - b)), 60)
        curves = [
            ("inclined", phi, "-", f"inclined, DEM $\\varphi$ = {phi:.1f}$^\\circ$"),
            ("terzaghi", phi, "--", f"Terzaghi (printed), DEM $\\varphi$ = {phi:.1f}$^\\circ$"),
            ("terzaghi-classical", phi, ":", "Terzaghi (classical), DEM $\\varphi$"),
            ("inclined", STUDY_PHI_DEG, "-", f"inclined, study $\\varphi$ = {STUDY_PHI_DEG:g}$^\\circ$"),
        ]
        if "value" in fp:
            curves.append(("inclined", fp["value"], "-.", f"inclined, fitted $\\varphi$ = {fp['value']:.2f}$^\\circ$"))
        for i, (m, ph, ls, lab) in enumerate(curves):
            try:
                E = np.asarray(
                    evaluate(
                        m, s, b, hs, math.radians(ph), gamma, n_profile=2, closed_form=bool(models.get("closed_form"))
                    ).efficacy
                )
            except (ValueError, RuntimeError):
                continue
            ax.plot(hs * 1e3, E, ls, color=f"C{i}", label=lab)
        sig = [c.get("dem_sigma_E") or 0.0 for c in cases]
        ax.errorbar(
            [c["h"] * 1e3 for c in cases],
            [c["dem_efficacy"] for c in cases],
            yerr=sig,
            fmt="ko",
            capsize=3,
            label="pembjax DEM (in-silico), door held" + (" $\\pm$ plateau std" if any(sig) else ""),
        )
        ax.axhline(b / s, color="grey", lw=0.8, ls="--", label="b / s")
        ax.axvline((s - b) * 1e3, color="grey", lw=0.6, ls=":")
        ax.set_xlabel("embankment height h [mm] (dotted: h = s - b)")
        ax.set_ylabel("efficacy E")
        ax.set_ylim(0, 1.02)
        ax.set_title(f"s = {s * 1e3:.0f} mm, b = {b * 1e3:.0f} mm, $\\gamma$ = {gamma / 1e3:.1f} kN/m$^3$", fontsize=10)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    if path:
        fig.savefig(path, dpi=130, bbox_inches="tight")
    return fig
