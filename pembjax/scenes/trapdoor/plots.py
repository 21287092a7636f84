"""Figures of a trapdoor result: displacement contours with the failure surfaces, and E(delta).

The figures come from :mod:`pembjax.plotting` (which never changes the user's matplotlib backend);
pass ``path`` to save a PNG.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from pembjax.scenes.trapdoor.result import TrapdoorResult

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from numpy.typing import ArrayLike


def plot_displacement(result: TrapdoorResult, path: str | None = None, *, component: str = "magnitude",
                      levels: ArrayLike | None = None) -> tuple[Figure, Axes]:
    """Contours of the binned displacement since the start of lowering, normalised by delta_max.

    component: "magnitude", "vertical" (-u_y) or "horizontal" (u_x). Saves a PNG when ``path`` is given.
    Returns ``(fig, ax)``.
    """
    from pembjax.plotting import colorbar, figure
    d = result.displacement
    dm = float(result.delta[-1])
    f = {"magnitude": np.hypot(d["ux"], d["uy"]), "vertical": -d["uy"], "horizontal": d["ux"]}[component]
    f = f / dm
    fig, ax = figure(figsize=(5.6, 5 * result.surface / result.s + 1.0))
    X, Y = np.meshgrid(d["x"] * 1e3, d["y"] * 1e3)
    xe = np.linspace(0.0, result.s, len(d["x"]) + 1) * 1e3
    ye = np.linspace(0.0, 2 * d["y"][-1] - d["y"][-2] if len(d["y"]) > 1 else 2 * d["y"][0],
                     len(d["y"]) + 1) * 1e3
    if levels is None:
        levels = np.linspace(0, 1, 11) if component != "horizontal" else np.linspace(-0.5, 0.5, 11)
    fm = np.ma.masked_invalid(f)
    pm = ax.pcolormesh(xe, ye, fm, cmap="viridis", vmin=levels[0], vmax=levels[-1], shading="flat")
    cs = ax.contour(X, Y, fm, levels=levels, colors="k", linewidths=0.5)
    ax.clabel(cs, fmt="%.1f", fontsize=7)
    sym = {"magnitude": "|u|", "vertical": "$-u_y$", "horizontal": "$u_x$"}[component]
    colorbar(fig, pm, ax, label=f"{component} displacement {sym} / $\\delta_{{max}}$")
    b2 = 0.5 * result.b * 1e3
    s = result.s * 1e3
    ax.plot([0, b2], [0, 0], "k-", lw=4)
    ax.plot([s - b2, s], [0, 0], "k-", lw=4)
    ax.plot([b2, s - b2], [-dm * 1e3] * 2, "r-", lw=2)
    sf = getattr(result, "surfaces", None)
    if sf:
        for key, style in (("external", "w^"), ("internal", "wv")):
            pts = np.asarray(sf[key], float).reshape(-1, 2) * 1e3
            if len(pts):
                ax.plot(pts[:, 0], pts[:, 1], style, ms=3, mec="k", mew=0.4, label=f"{key} failure surface")
                ax.plot(s - pts[:, 0], pts[:, 1], style, ms=3, mec="k", mew=0.4)
        if sf["point_b"] is not None:
            xb, yb = (1e3 * v for v in sf["point_b"])
            ax.plot([b2, xb], [0, yb], "r--", lw=1.2,
                    label=f"straight fit, $\\theta$ = {sf['theta_deg']:.1f}$^\\circ$")
            ax.plot([s - b2, s - xb], [0, yb], "r--", lw=1.2)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="upper right", framealpha=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (across the unit cell) [mm]")
    ax.set_ylabel("y (above the pile tops) [mm]")
    ax.set_title(f"s = {s:.0f} mm, h = {result.h * 1e3:.0f} mm, $\\delta_{{max}}$ = {dm * 1e3:.2f} mm", fontsize=10)
    if path:
        fig.savefig(path, dpi=130, bbox_inches="tight")
    return fig, ax


def plot_efficacy(result: TrapdoorResult, path: str | None = None) -> tuple[Figure, Axes]:
    """E(delta) with the area ratio b / s (the geostatic value) for reference."""
    from pembjax.plotting import figure
    fig, ax = figure(figsize=(5.5, 3.8))
    ax.plot(result.delta * 1e3, result.efficacy, "-", lw=0.8, label="DEM, door moving")
    if len(result.held_delta) > 1:
        ax.plot(result.held_delta * 1e3, result.held_efficacy, "o-", label="DEM, door held (equilibrium)")
    ax.axhline(result.area_ratio, color="grey", ls="--", label="b / s")
    ax.set_xlabel("trapdoor displacement $\\delta$ [mm]")
    ax.set_ylabel("efficacy E = $F_p$ / W")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    ax.set_title(f"s = {result.s * 1e3:.0f} mm, b = {result.b * 1e3:.0f} mm, h = {result.h * 1e3:.0f} mm",
                 fontsize=10)
    if path:
        fig.savefig(path, dpi=130, bbox_inches="tight")
    return fig, ax
