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


def plot_displacement(
    result: TrapdoorResult, path: str | None = None, *, component: str = "magnitude", levels: ArrayLike | None = None
) -> tuple[Figure, Axes]:
    """Contours of the binned displacement since the start of lowering, normalised by delta_max.

    component: "magnitude", "vertical" (-u_y) or "horizontal" (u_x). Saves a PNG when ``path`` is given.
    Returns ``(fig, ax)``; :func:`legend_labels` gives the legend's entries.

    The failure surfaces follow the verdict of the result (``external_failure_surface``, decided by
    :func:`~pembjax.scenes.trapdoor.analysis.failure_surfaces`, whose docstring states the criteria):
    only the accepted points (``surfaces["external_accepted"]``) are drawn and labelled "external failure
    surface", with the straight fit O-B; candidate points the criteria reject are grey hollow triangles
    labelled "candidate points ..., rejected", and without an accepted surface the legend and the title
    say "no external failure surface (reason)". The legend is the figure's, below the axes.
    """
    from pembjax.plotting import colorbar, figure

    d = result.displacement
    dm = float(result.delta[-1])
    f = {"magnitude": np.hypot(d["ux"], d["uy"]), "vertical": -d["uy"], "horizontal": d["ux"]}[component]
    f = f / dm
    fig, ax = figure(figsize=(5.6, 5 * result.surface / result.s + 1.0))
    X, Y = np.meshgrid(d["x"] * 1e3, d["y"] * 1e3)
    xe = np.linspace(0.0, result.s, len(d["x"]) + 1) * 1e3
    ye = np.linspace(0.0, 2 * d["y"][-1] - d["y"][-2] if len(d["y"]) > 1 else 2 * d["y"][0], len(d["y"]) + 1) * 1e3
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
    verdict = ""
    if sf:
        verdict = _draw_surfaces(ax, result, sf, b2, s)
    ax.set_aspect("equal")
    ax.set_xlabel("x (across the unit cell) [mm]")
    ax.set_ylabel("y (above the pile tops) [mm]")
    ax.set_title(
        f"s = {s:.0f} mm, h = {result.h * 1e3:.0f} mm, $\\delta_{{max}}$ = {dm * 1e3:.2f} mm"
        + (f"\nverdict: {verdict}" if verdict else ""),
        fontsize=10,
    )
    if path:
        fig.savefig(path, dpi=130, bbox_inches="tight")
    return fig, ax


def legend_labels(ax: Axes | Figure) -> list[str]:
    """The texts of the legends of ``ax`` and of its figure (or of a figure and its axes), in order."""
    fig = ax if hasattr(ax, "legends") and not hasattr(ax, "get_legend") else ax.figure
    axes = fig.axes if fig is ax else [ax]
    legends = [a.get_legend() for a in axes if a.get_legend() is not None] + list(fig.legends)
    return [t.get_text() for leg in legends for t in leg.get_texts()]


def _wrap(text: str, width: int = 70) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(text, width)) or text


def _draw_surfaces(ax: Axes, result: TrapdoorResult, sf: dict, b2: float, s: float) -> str:
    """Internal, accepted external and rejected candidate points, the O-B fit and the legend; returns
    the verdict line for the title."""
    crit = sf.get("external_criteria") or {}
    accepted = bool(result.external_failure_surface)
    ext = sf.get("external", [])
    reason = crit.get("reason") or ("" if accepted else "criteria of failure_surfaces not met")
    fe, fi = crit.get("f_external"), crit.get("f_internal")
    if accepted:
        acc = sf.get("external_accepted", ext)
        rej = sf.get("external_rejected", []) if "external_accepted" in sf else []
    else:
        acc, rej = [], ext

    def pts(key_or_list):
        return np.asarray(key_or_list, float).reshape(-1, 2) * 1e3

    def both(p, style, label, **kw):
        ax.plot(p[:, 0], p[:, 1], style, label=label, **kw)
        ax.plot(s - p[:, 0], p[:, 1], style, **kw)

    p = pts(sf.get("internal", []))
    if len(p):
        rule = f" (first w $\\geq$ {fi:g} of each row)" if fi is not None else ""
        both(p, "wv", "internal failure surface" + rule, ms=3, mec="k", mew=0.4)
    p = pts(acc)
    if len(p):
        both(p, "w^", _wrap(f"external failure surface (accepted: {reason})"), ms=3, mec="k", mew=0.4)
    p = pts(rej)
    if len(p):
        if accepted:
            ys = crit.get("stable_row_y")
            why = f" (y = {ys * 1e3:.0f} mm)" if ys is not None else ""
            label = f"candidate points, rejected: at or above the stable row{why}"
        else:
            rule = f" (first w $\\geq$ {fe:g} of each row)" if fe is not None else ""
            label = f"candidate points{rule}, rejected"
        both(p, "^", label, ms=5, mfc="none", mec="0.85", mew=1.0, ls="none")
    if accepted and sf.get("point_b") is not None:
        xb, yb = (1e3 * v for v in sf["point_b"])
        ax.plot([b2, xb], [0, yb], "r--", lw=1.2, label=f"straight fit O-B, $\\theta$ = {sf['theta_deg']:.1f}$^\\circ$")
        ax.plot([s - b2, s - xb], [0, yb], "r--", lw=1.2)
    if not accepted:
        ax.plot([], [], " ", label=_wrap(f"no external failure surface ({reason})"))
    ax.figure.legend(
        *ax.get_legend_handles_labels(), loc="outside lower center", fontsize=7, facecolor="0.6", framealpha=0.9
    )
    if accepted:
        return "external failure surface" + (
            f", $\\theta$ = {result.theta_deg:.1f}$^\\circ$" if result.theta_deg is not None else ""
        )
    return "no external failure surface"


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
    ax.set_title(f"s = {result.s * 1e3:.0f} mm, b = {result.b * 1e3:.0f} mm, h = {result.h * 1e3:.0f} mm", fontsize=10)
    if path:
        fig.savefig(path, dpi=130, bbox_inches="tight")
    return fig, ax
