"""Analysis of a trapdoor state (host numpy on positions, radii and contact forces; no stepping).

* unit weight: stresses in horizontal bands (:func:`stress_depth`, eq. 6) and the sigma_zz-depth slope
  (:func:`unit_weight_from_slope`); the free surface (:func:`surface_height`);
* displacement since the start of lowering binned on a grid (:func:`displacement_field`);
* zones and failure surfaces from the settlement normalised by delta (:func:`failure_surfaces`,
  :func:`outward_reach`; the criterion is documented there);
* stress fields from measurement circles (:func:`particle_stress_moments`, :func:`circle_stresses`,
  :func:`stress_field`) and k = sigma_xx / sigma_zz along the external surface (:func:`k_along`).

Functions of positions and displacement fields only (:func:`surface_height`, :func:`displacement_field`,
:func:`failure_surfaces`, :func:`outward_reach`, :func:`circle_stresses` with given moments) need no DEM
objects; the others read ``(config, state, params)`` of :mod:`pembjax.dem`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp
import numpy as np

from pembjax.dem import observables

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from pembjax.dem.types import Config, Params, State


def surface_height(pos: ArrayLike, radii: ArrayLike, s: float, n_columns: int | None = None) -> float:
    """Mean height [m] of the free surface: the top of the highest disk in columns of width 2 d_max."""
    pos, radii = np.asarray(pos), np.asarray(radii)
    w = 4.0 * float(radii.max())
    n = n_columns or max(1, int(s // w))
    edges = np.linspace(0.0, s, n + 1)
    tops = [
        float(np.max((pos[:, 1] + radii)[(pos[:, 0] >= a) & (pos[:, 0] < c)], initial=0.0))
        for a, c in zip(edges[:-1], edges[1:])
    ]
    return float(np.mean(tops))


def stress_depth(
    config: Config, state: State, params: Params, s: float, *, band: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Vertical and horizontal stress [Pa] (eq. 6, compression positive) in horizontal bands.

    Bands of height ``band`` (default 2 d_max) span the full cell width, from d_max above the base
    (no wall contacts) to 2 d_max below the mean surface. Returns ``(y_centres, sigma_zz, sigma_xx,
    surface)``. The frictionless side walls push horizontally only, so leaving their contacts out of eq. 6
    does not change sigma_zz (it lowers sigma_xx in the two edge columns).
    """
    pos, r = np.asarray(state.pos), np.asarray(state.radius)
    d = 2.0 * float(r.max())
    band = 2.0 * d if band is None else float(band)
    top = surface_height(pos, r, s)
    edges = np.arange(0.5 * d, top - d - band + 1e-12, band)
    ys, szz, sxx = [], [], []
    for a in edges:
        mask = jnp.asarray((pos[:, 1] >= a) & (pos[:, 1] < a + band))
        sig = np.asarray(observables.region_stress(config, state, params, mask, s * band))
        ys.append(a + 0.5 * band)
        szz.append(-sig[1, 1])
        sxx.append(-sig[0, 0])
    return np.asarray(ys), np.asarray(szz), np.asarray(sxx), top


def unit_weight_from_slope(y: ArrayLike, sigma_zz: ArrayLike) -> float:
    """Unit weight [N/m^3] = -d sigma_zz / d y by least squares (needs >= 2 bands)."""
    if len(y) < 2:
        raise ValueError("need at least two stress bands to fit a unit weight (embankment too thin)")
    slope, _ = np.polyfit(np.asarray(y), np.asarray(sigma_zz), 1)
    return float(-slope)


def displacement_field(pos0: ArrayLike, pos1: ArrayLike, s: float, top: float, cell: float = 0.01) -> dict:
    """Mean particle displacement per grid cell (host numpy).

    pos0, pos1: (N, 2) positions [m] at the start of lowering and now; the grid tiles [0, s] x [0, top]
    with square-ish cells of about ``cell`` [m] and disks are binned by their position at the start of
    lowering (the reference configuration, so every disk is counted, also those that followed the door
    below y = 0; disks above ``top`` go to the top row). Returns dict(x (nx,), y (ny,) cell centres,
    ux, uy (ny, nx) [m] mean displacement of the disks of the cell, count (ny, nx)); empty cells are
    NaN.
    """
    pos0, pos1 = np.asarray(pos0, float), np.asarray(pos1, float)
    nx = max(1, int(round(s / cell)))
    ny = max(1, int(round(top / cell)))
    ix = np.clip(np.floor(pos0[:, 0] / s * nx).astype(int), 0, nx - 1)
    iy = np.clip(np.floor(pos0[:, 1] / top * ny).astype(int), 0, ny - 1)
    u = pos1 - pos0
    cnt = np.zeros((ny, nx))
    sx = np.zeros((ny, nx))
    sy = np.zeros((ny, nx))
    np.add.at(cnt, (iy, ix), 1.0)
    np.add.at(sx, (iy, ix), u[:, 0])
    np.add.at(sy, (iy, ix), u[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        ux = np.where(cnt > 0, sx / cnt, np.nan)
        uy = np.where(cnt > 0, sy / cnt, np.nan)
    return dict(x=(np.arange(nx) + 0.5) * s / nx, y=(np.arange(ny) + 0.5) * top / ny, ux=ux, uy=uy, count=cnt)


def particle_stress_moments(config: Config, state: State, params: Params) -> np.ndarray:
    """Per-particle stress moment M_p = sum_c (x_c - x_p) (x) F_c [N m] (N, 2, 2), host numpy.

    The same sum as :func:`pembjax.dem.observables.region_stress` (eq. 6, particle-particle contacts
    only, lever arm = radius along the contact normal, compression negative) before it is summed over
    a region: sigma(region) = sum_{p in region} M_p / area. Computed once, it gives any number of
    measurement circles at the cost of a masked sum.
    """
    return np.asarray(observables.stress_moments(config, state, params))


def circle_stresses(
    moments: np.ndarray,
    pos: ArrayLike,
    radii: ArrayLike,
    centres: ArrayLike,
    radius: float,
    walls_clear: object | None = None,
) -> np.ndarray:
    """Measurement circles (eq. 6): stress [Pa] (M, 2, 2) of circles of ``radius`` [m] at ``centres``.

    sigma_ij = (1 - n) / sum S_p sum_{p in circle} M_p,ij, with n the porosity in the circle; with the
    disks whose centres lie in the circle this is sum M_p / (pi R^2) x (1 - n) pi R^2 / sum S_p, and
    (1 - n) is taken as the area fraction of those disks (their area over the circle's), so
    sigma = sum M_p / (pi R^2) exactly as :func:`pembjax.dem.observables.region_stress` for area pi R^2.
    Compression negative. Circles must keep clear of the walls (contacts with walls are not in M_p).
    """
    pos = np.asarray(pos)
    c = np.atleast_2d(np.asarray(centres, float))
    out = np.zeros((len(c), 2, 2))
    for k, ck in enumerate(c):
        inside = np.sum((pos - ck) ** 2, axis=1) < radius * radius
        out[k] = moments[inside].sum(axis=0) / (np.pi * radius * radius)
    return out


def stress_field(
    config: Config,
    state: State,
    params: Params,
    s: float,
    top: float,
    *,
    radius: float | None = None,
    spacing: float | None = None,
) -> dict:
    """sigma_xx, sigma_zz [Pa] (compression positive) and k = sigma_xx / sigma_zz on a grid of circles.

    Circles of ``radius`` (default 2.5 d_max) on a grid of ``spacing`` (default one radius... 2 R) that
    keeps one circle radius plus d_max from the side walls and the base and 2 d_max from the surface.
    Returns dict(x (nx,), y (ny,), sxx, szz, k (ny, nx)).
    """
    r = np.asarray(state.radius)
    d = 2 * float(r.max())
    R = 2.5 * d if radius is None else float(radius)
    sp = 2 * R if spacing is None else float(spacing)
    m = particle_stress_moments(config, state, params)
    pos = np.asarray(state.pos)
    lo = R + 0.5 * d
    xs = np.arange(lo, s - lo + 1e-12, sp)
    ys = np.arange(lo, top - R - d + 1e-12, sp)
    if len(xs) == 0 or len(ys) == 0:
        return dict(
            x=xs,
            y=ys,
            sxx=np.zeros((len(ys), len(xs))),
            szz=np.zeros((len(ys), len(xs))),
            k=np.zeros((len(ys), len(xs))),
            radius=R,
        )
    X, Y = np.meshgrid(xs, ys)
    sig = circle_stresses(m, pos, r, np.c_[X.ravel(), Y.ravel()], R).reshape(len(ys), len(xs), 2, 2)
    sxx, szz = -sig[..., 0, 0], -sig[..., 1, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(szz > 0, sxx / szz, np.nan)
    return dict(x=xs, y=ys, sxx=sxx, szz=szz, k=k, radius=R)


def failure_surfaces(
    disp: dict,
    s: float,
    b: float,
    delta: float,
    *,
    f_external: float = 0.1,
    f_internal: float = 0.9,
    reference: str = "pile_column",
) -> dict:
    """Zones and failure surfaces from the binned displacement field; decides ``external_exists``.

    This docstring is the one statement of the criteria; ``external_criteria`` of the returned dict
    carries the numbers that decided them (and goes into the result JSON and the reproduce report).

    w = -u_y / delta, the settlement normalised by the trapdoor displacement, mirror-averaged about the
    trapdoor's centre line (the cell is symmetric). With ``reference="absolute"`` the zone measure is w
    itself; with ``reference="pile_column"`` (default) it is the settlement relative to the fill over the
    pile centre line at the same height, w_rel = (w - w_0(y)) / (1 - w_0(y)) (w_0: the first column of
    cells, x ~ 0): a block that settles uniformly over the whole cell (above a plane of equal settlement)
    counts as stable. Why: measured on s = 160 mm, b = 50 mm, h = 200 mm after 8.6 mm, the upper
    ~80 mm settle uniformly by 0.42-0.46 delta, over the piles too (the fill over the caps spreads towards
    the door), so absolute thresholds see no stable zone at all. Below, "w" is that zone measure; empty
    cells count as w = 0. *Active* zone: w >= ``f_internal`` (moves with the door); *stable*:
    w < ``f_external``; *transition*: in between. In every row of cells, scanning the left half from the
    pile centre line (x = 0) towards the trapdoor centre (x = s/2):

    * candidate external surface point = the first x where w >= f_external (boundary stable /
      transition, the study's curve OB); internal surface point = the first x where w >= f_internal
      (curve OA; no acceptance test, it is drawn as found).

    Criteria of the external surface (``external_exists`` true only when both hold):

    1. a moving zone: some row has a cell of its left half with w >= f_external; the lowest such row is
       the *moving row* (``moving_row_y``, its largest w ``moving_row_w_max`` >= ``f_external``);
    2. the moving zone is closed from above inside the embankment: some row above the moving row is
       stable across the whole cell, w < f_external in every cell (a stable zone spans the cell: the
       outer surface turns back towards the centre line, as over a complete arch). The decisive number
       is ``rows_above_w_max_min``, the smallest over the rows above the moving row of the row's largest
       w: criterion 2 holds iff it is < ``f_external``. When the settlement reaches the surface (h small
       against s - b) every row above has a moving cell and there is no external surface.

    The accepted surface (``external_accepted``) is the candidate points below the first stable row
    above the moving row (``stable_row_y``); the other candidates (``external_rejected``: all of them
    when the criteria fail, those at and above that row otherwise) are not part of a surface. Its
    straight fit shares the start point O = (b/2, 0) (pile edge) and the end point B = the accepted
    point farthest over the pile (smallest x; the top-most of equals); the inclination theta is the
    angle of O-B with the horizontal, in degrees (90 = vertical; B outward over the pile cap for
    theta < 90 on the pile side). theta decides nothing (two points, no fit quality to judge).

    * a second, geometric measure follows the study's own description (the failure surface "no more
      extends vertically along the edge of the trapdoor but extends beyond the trapdoor"): the outward
      reach, b/2 - min x over the candidate points of all rows [m], how far the stable / transition
      boundary (curve OB) gets over the pile cap beyond the trapdoor edge (<= 0: it stays over the
      door). It is quantised by the cell width and does not decide ``external_exists``.

    Returns dict(zone (ny, nx) ints 0 stable / 1 transition / 2 active on the full grid, w (the zone
    measure, mirror-averaged), external (candidate points (x, y), left half, one per moving row),
    external_accepted, external_rejected (the split above), internal (same), external_exists (bool),
    theta_deg (float or None), point_b ((x, y) or None), rows_stable (bool per row), outward_reach (m,
    or None when no cell reaches f_external), external_criteria (JSON-ready dict, None where a number
    does not apply: ``accepted`` (= external_exists), ``reason`` (text), the thresholds ``f_external``,
    ``f_internal``, ``reference`` and ``measure``; criterion 1: ``moving_row_y`` [m],
    ``moving_row_w_max``; criterion 2: ``rows_above_moving`` (count), ``rows_above_w_max_min`` and its
    row ``rows_above_w_max_min_y`` [m], ``stable_row_y`` [m] and its ``stable_row_w_max``; for the
    record: ``n_rows``, ``top_row_w_max``, ``n_candidate_points``, ``n_accepted_points``, ``theta_deg``,
    ``point_b``, ``outward_reach``)).
    """
    x, y = np.asarray(disp["x"]), np.asarray(disp["y"])
    w = -np.asarray(disp["uy"]) / delta
    wm = 0.5 * (w + w[:, ::-1])  # mirror about x = s/2 (cell centres are symmetric)
    if reference == "pile_column":
        w0 = np.nan_to_num(wm[:, :1], nan=0.0)
        wm = (wm - w0) / np.maximum(1.0 - w0, 1e-12)
    elif reference != "absolute":
        raise ValueError(f"reference must be 'pile_column' or 'absolute'; got {reference!r}")
    zone = np.where(np.isnan(wm), -1, np.where(wm >= f_internal, 2, np.where(wm >= f_external, 1, 0)))
    half = x <= 0.5 * s
    xh = x[half]
    ext, intl = [], []
    moving_rows = np.array(
        [np.nanmax(wm[j, half]) >= f_external if np.any(np.isfinite(wm[j, half])) else False for j in range(len(y))]
    )
    row_max = np.array([float(np.max(np.nan_to_num(wm[j], nan=0.0))) for j in range(len(y))])
    stable_rows = row_max < f_external  # w < f_external in every cell of the row
    for j in range(len(y)):
        row = np.nan_to_num(wm[j, half], nan=0.0)
        ie = np.flatnonzero(row >= f_external)
        if ie.size:
            ext.append((float(xh[ie[0]]), float(y[j])))
        ii = np.flatnonzero(row >= f_internal)
        if ii.size:
            intl.append((float(xh[ii[0]]), float(y[j])))
    exists, j0, j_stop = False, None, None
    if moving_rows.any():
        j0 = int(np.flatnonzero(moving_rows)[0])
        exists = bool(np.any(stable_rows[j0 + 1 :]))
    theta, pb = None, None
    accepted, rejected = [], list(ext)
    if exists:
        # the external boundary below the first fully stable row above the moving zone
        j_stop = j0 + 1 + int(np.flatnonzero(stable_rows[j0 + 1 :])[0])
        accepted = [p for p in ext if p[1] < y[j_stop]]
        rejected = [p for p in ext if p[1] >= y[j_stop]]
        if accepted:
            xmin = min(p[0] for p in accepted)
            pb = max((p for p in accepted if p[0] == xmin), key=lambda p: p[1])
            dx = 0.5 * b - pb[0]
            theta = float(np.degrees(np.arctan2(pb[1], dx)))
    reach = outward_reach(ext, b)
    crit = _external_criteria(y, wm, half, row_max, j0, j_stop, exists, f_external, f_internal, reference)
    crit.update(
        n_candidate_points=len(ext),
        n_accepted_points=len(accepted),
        theta_deg=theta,
        point_b=None if pb is None else [float(pb[0]), float(pb[1])],
        outward_reach=reach,
    )
    return dict(
        zone=zone,
        w=wm,
        external=ext,
        external_accepted=accepted,
        external_rejected=rejected,
        internal=intl,
        external_exists=exists,
        theta_deg=theta,
        point_b=pb,
        rows_stable=stable_rows,
        outward_reach=reach,
        external_criteria=crit,
    )


def _finite(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def _external_criteria(y, wm, half, row_max, j0, j_stop, exists, f_external, f_internal, reference) -> dict:
    """The numbers of :func:`failure_surfaces`' criteria 1 and 2 and the reason of its verdict (text)."""
    c = dict(
        accepted=bool(exists),
        reason="",
        reference=reference,
        measure=(
            "w_rel = (w - w_0) / (1 - w_0): settlement / delta relative to the pile column"
            if reference == "pile_column"
            else "w = settlement / delta"
        ),
        f_external=float(f_external),
        f_internal=float(f_internal),
        n_rows=int(len(y)),
        moving_row_y=None,
        moving_row_w_max=None,
        rows_above_moving=0,
        rows_above_w_max_min=None,
        rows_above_w_max_min_y=None,
        stable_row_y=None,
        stable_row_w_max=None,
        top_row_w_max=_finite(row_max[-1]) if len(y) else None,
    )
    fe = f"{f_external:g}"
    if j0 is None:
        c["reason"] = f"no moving zone: no cell reaches w >= f_external = {fe}"
        return c
    above = row_max[j0 + 1 :]
    c.update(
        moving_row_y=float(y[j0]), moving_row_w_max=_finite(np.nanmax(wm[j0, half])), rows_above_moving=int(len(above))
    )
    if len(above):
        k = int(np.argmin(above))
        c.update(rows_above_w_max_min=_finite(above[k]), rows_above_w_max_min_y=float(y[j0 + 1 + k]))
    if exists:
        c.update(stable_row_y=float(y[j_stop]), stable_row_w_max=_finite(row_max[j_stop]))
        c["reason"] = (
            f"the row at y = {1e3 * y[j_stop]:.0f} mm above the moving zone (from y = "
            f"{1e3 * y[j0]:.0f} mm) is stable across the cell: max w = {row_max[j_stop]:.2f} < {fe}"
        )
    elif not len(above):
        c["reason"] = f"the moving zone reaches the top row (y = {1e3 * y[j0]:.0f} mm): no row above it"
    else:
        c["reason"] = (
            f"the moving zone reaches the surface: every row above y = {1e3 * y[j0]:.0f} mm has a "
            f"cell with w >= {fe} (smallest row max {c['rows_above_w_max_min']:.2f} at y = "
            f"{1e3 * c['rows_above_w_max_min_y']:.0f} mm)"
        )
    return c


def outward_reach(external: list, b: float) -> float | None:
    """b/2 - min x [m] of the external boundary points ((x, y) pairs), or None without points."""
    xs = [float(p[0]) for p in external]
    return float(0.5 * b - min(xs)) if xs else None


def k_along(
    config: Config, state: State, params: Params, points: ArrayLike, s: float, top: float, radius: float | None = None
) -> tuple[float | None, np.ndarray]:
    """k = sum sigma_xx / sum sigma_zz over measurement circles at ``points`` and their mirror images.

    Circles (default radius 2.5 d_max) closer than R + d_max/2 to a side wall or the base, or than
    R + d_max to the surface, are dropped; returns (k or None when no circle is left, centres used).
    """
    r = np.asarray(state.radius)
    d = 2 * float(r.max())
    R = 2.5 * d if radius is None else float(radius)
    pts = [(x, y) for (x, y) in points] + [(s - x, y) for (x, y) in points]
    lo = R + 0.5 * d
    pts = [p for p in pts if lo <= p[0] <= s - lo and lo <= p[1] <= top - R - d]
    if not pts:
        return None, np.zeros((0, 2))
    m = particle_stress_moments(config, state, params)
    sig = circle_stresses(m, np.asarray(state.pos), r, np.asarray(pts), R)
    szz = -sig[:, 1, 1].sum()
    return (float(-sig[:, 0, 0].sum() / szz) if szz > 0 else None), np.asarray(pts)
