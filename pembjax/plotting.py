"""Matplotlib figures (saved to files by the CLI, shown inline in notebooks).

Every figure of pembjax is built with :func:`figure`: a ``matplotlib.figure.Figure`` on its own Agg canvas,
never through ``pyplot``, so importing or using pembjax leaves the user's backend (``plt.show()`` in an
interactive session, the inline backend of a notebook) as it was.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.colorbar import Colorbar
    from matplotlib.figure import Figure

    from pembjax.dem.types import Config, State


def figure(
    nrows: int = 1,
    ncols: int = 1,
    *,
    figsize: tuple[float, float] | None = None,
    layout: str = "constrained",
    **subplot_kw: Any,
) -> tuple[Figure, Any]:
    """A new figure and its axes, independent of pyplot: ``(fig, ax)`` or ``(fig, axes array)``.

    The figure gets its own Agg canvas and is not registered with pyplot, so pembjax never changes
    (or even resolves) the user's matplotlib backend: ``fig.savefig(path)`` writes a file from any
    context, and in Jupyter ``display(fig)`` (or ``fig`` as a cell's last expression) shows it inline.
    ``layout="constrained"`` keeps titles, labels and colour bars inside the figure.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout=layout)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, squeeze=True, **subplot_kw)


def colorbar(fig: Figure, mappable: Any, ax: Axes, label: str | None = None, **kw: Any) -> Colorbar:
    """A colour bar exactly as tall as ``ax`` (also for equal-aspect axes), placed to its right."""
    cax = ax.inset_axes([1.03, 0.0, 0.045, 1.0])
    cb = fig.colorbar(mappable, cax=cax, label=label, **kw)
    return cb


def plot_packing(
    config: Config,
    state: State,
    *,
    ax: Axes | None = None,
    title: str | None = None,
    chains: bool = True,
    cmap: str = "viridis",
) -> tuple[Figure, Axes]:
    """Disks coloured by the sum of their contact normal forces, sum F_n [N], with force chains (line width
    proportional to the contact normal force); walls in red."""
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import Circle

    from pembjax.dem import observables

    pos = np.asarray(state.pos)
    r = np.asarray(state.radius)
    fsum = np.asarray(observables.normal_force_sum(state))
    if ax is None:
        w = pos[:, 0].ptp() if hasattr(pos[:, 0], "ptp") else np.ptp(pos[:, 0])
        h = np.ptp(pos[:, 1])
        fig, ax = figure(figsize=(8, max(3.0, 8 * h / max(w, 1e-9))))
    else:
        fig = ax.figure
    pc = PatchCollection([Circle(p, rr) for p, rr in zip(pos, r)], cmap=cmap, linewidths=0)
    pc.set_array(fsum)
    ax.add_collection(pc)
    if chains:
        c = observables.contacts(config, state)
        if len(c["i"]):
            segs = np.stack([pos[c["i"]], pos[c["j"]]], axis=1)
            lw = 2.5 * c["fn"] / max(c["fn"].max(), 1e-30)
            ax.add_collection(LineCollection(segs, linewidths=lw, colors="k", alpha=0.6))
    for p0, p1 in zip(np.asarray(state.wall_p0), np.asarray(state.wall_p1)):
        ax.plot([p0[0], p1[0]], [p0[1], p1[1]], "r-", lw=1.5)
    ax.set_xlim(pos[:, 0].min() - 2 * r.max(), pos[:, 0].max() + 2 * r.max())
    ax.set_ylim(min(0.0, pos[:, 1].min() - 2 * r.max()), pos[:, 1].max() + 2 * r.max())
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    colorbar(fig, pc, ax, label=r"$\sum F_n$ [N]")
    if title:
        ax.set_title(title)
    return fig, ax
