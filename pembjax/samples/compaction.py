"""Dense samples: radius expansion, single-platen compaction, and the pieces of every compaction.

All compactions run the DEM (:func:`pembjax.dem.run`, chunked, through
:class:`pembjax.samples.driver.CompactionScene`) as the study did: no gravity (g = 0), no friction
(mu = 0, so rotation is not compiled), plane side walls and floor, linear contacts with the study's
kn = 2.25e7 N/m and wall stiffness = particle stiffness. The study's improved multilayer compaction is
:mod:`pembjax.samples.multilayer`.

:func:`single_platen_compaction` compacts the whole height at once straight to n_r with one platen
(the comparison the study makes: a dense layer forms near the moving platen); :func:`radius_expansion`
grows the disks in a closed box.

Porosity in ``info`` is measured with :func:`pembjax.dem.observables.porosity` (rasterised union of
the disks, so overlaps count once) over windows that keep ``wall_margin`` away from every wall.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from pembjax.dem import observables
from pembjax.samples.driver import CompactionScene
from pembjax.samples.generate import check_porosity, check_region, count_for_porosity, random_packing
from pembjax.study import DAMPING, DENSITY, DT, INITIAL_POROSITY, KN, POROSITY, STUDY_DIAMETERS, polydisperse_radii

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


def porosity_profile(
    pos: ArrayLike,
    radii: ArrayLike,
    x0: float,
    x1: float,
    y0: float,
    y1: float,
    band: float = 0.02,
    wall_margin: float | None = None,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Porosity of the whole window and of horizontal bands of height ``band`` [m].

    The window is ``[x0 + m, x1 - m] x [y0 + m, y1 - m]`` with m = ``wall_margin`` (default: the largest
    diameter); bands of height ``band`` tile it from the bottom; a remainder of at most band / 2 at the
    top is merged into the last band (which is then up to 1.5 band high).
    Returns ``(overall, centres (B,), porosities (B,))``.
    """
    r = np.asarray(radii, float)
    m = 2.0 * float(r.max()) if wall_margin is None else float(wall_margin)
    X0, X1, Y0, Y1 = x0 + m, x1 - m, y0 + m, y1 - m
    if not (X1 > X0 and Y1 > Y0):
        raise ValueError("the sample is too small for the porosity window (wall_margin too large)")
    overall = observables.porosity(pos, r, (X0, X1, Y0, Y1))
    edges = list(np.arange(Y0, Y1 - 0.5 * band + 1e-12, band)) + [Y1]
    if len(edges) > 2 and edges[-1] - edges[-2] <= 0.5 * band + 1e-12:
        edges.pop(-2)
    centres, values = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        centres.append(0.5 * (a + b))
        values.append(observables.porosity(pos, r, (X0, X1, a, b)))
    return overall, np.asarray(centres), np.asarray(values)


# ------------------------------------------------------------------ pieces shared by the compactions


def validate_options(
    width: float,
    height: float,
    n_initial: float,
    n_target: float,
    n_transitional: float | None = None,
    lift: float | None = None,
) -> None:
    """ValueError naming the first bad option of a compaction (region [m], porosities, lift [m])."""
    check_region(width, height)
    check_porosity("n_initial", n_initial)
    check_porosity("n_target", n_target)
    if n_transitional is not None:
        check_porosity("n_transitional", n_transitional)
        if not n_transitional < n_target:
            raise ValueError(f"n_transitional must be < n_target = {n_target}; got {n_transitional!r}")
    if lift is not None and not float(lift) > 0:
        raise ValueError(f"lift must be > 0 m; got {lift!r}")
    if not n_target < n_initial:
        raise ValueError(f"n_target must be < n_initial = {n_initial}; got {n_target!r}")


def lift_count(
    width: float,
    thickness: float,
    n_target: float,
    wall_void: float,
    seed: int,
    diameters: ArrayLike,
    area_fractions: ArrayLike | None,
    n_walls_len: float,
) -> int:
    """Disks of one lift: solid area (1 - n_r) W t less the excess void of the walls bounding it."""
    solid = (1.0 - n_target) * width * thickness - wall_void * n_walls_len
    return count_for_porosity(
        width * thickness, 1.0 - solid / (width * thickness), diameters, area_fractions, seed=seed
    )


def box_walls(width: float, top: float) -> list[dict]:
    """Floor and side walls [m] of a compaction box reaching up to ``top``."""
    return [
        dict(p0=(0.0, 0.0), p1=(width, 0.0), name="floor"),
        dict(p0=(width, 0.0), p1=(width, top), name="right"),
        dict(p0=(0.0, top), p1=(0.0, 0.0), name="left"),
    ]


def finish(
    sim: CompactionScene,
    rad: np.ndarray,
    width: float,
    height: float,
    band: float,
    wall_margin: float | None,
    t0: float,
    info: dict,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """``(positions, radii, info)`` of a finished compaction, with its porosity profile and wall time
    (since ``t0``, a ``time.perf_counter()`` value) added to ``info``."""
    pos = np.asarray(sim.state.pos)
    overall, centres, values = porosity_profile(pos, rad, 0.0, width, 0.0, height, band=band, wall_margin=wall_margin)
    info.update(
        porosity=overall,
        band_centres=centres,
        band_porosity=values,
        bulk_porosity=1.0 - float(np.sum(np.pi * rad**2)) / (width * height),
        n_particles=len(rad),
        steps=sim.steps,
        wall_time_s=time.perf_counter() - t0,
        top=float((pos[:, 1] + rad).max()),
    )
    return pos, rad, info


def single_platen_compaction(
    width: float,
    height: float,
    n_initial: float = INITIAL_POROSITY,
    n_target: float = POROSITY,
    *,
    seed: int = 0,
    platen_speed: float = 0.5,
    damping: float = DAMPING,
    dt: float = DT,
    kn: float = KN,
    density: float = DENSITY,
    v_tol: float = 1e-3,
    max_equilibrium_steps: int = 40_000,
    chunk: int = 1000,
    wall_void: float = 0.25e-3,
    band: float = 0.02,
    wall_margin: float | None = None,
    remove_platen: bool = True,
    diameters: ArrayLike = STUDY_DIAMETERS,
    area_fractions: ArrayLike | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Compaction of the whole sample straight to ``n_target`` with one top platen (for comparison).

    All disks are generated at ``n_initial`` in ``width x height (1 - n_r) / (1 - n_i)``, the platen
    moves down to ``height`` at ``platen_speed``, the sample is cycled to equilibrium, the platen is
    removed (``remove_platen``) and the sample is cycled again. Returns ``(positions, radii, info)``
    like :func:`pembjax.samples.multilayer_compaction`.
    """
    validate_options(width, height, n_initial, n_target)
    t0 = time.perf_counter()
    ratio = (1.0 - n_target) / (1.0 - n_initial)
    h_gen = height * ratio
    top_box = h_gen * 1.05 + 0.01
    box = (-0.01, width + 0.01, -0.01, top_box)
    n = lift_count(width, height, n_target, wall_void, seed, diameters, area_fractions, 2 * (width + height))
    pos, rad = random_packing(
        width, h_gen, n_initial, seed=seed, n=n, diameters=diameters, area_fractions=area_fractions
    )
    walls = box_walls(width, top_box) + [dict(p0=(width, h_gen), p1=(0.0, h_gen), mode="velocity", name="platen")]
    sim = CompactionScene(pos, rad, walls, box=box, kn=kn, dt=dt, damping=damping, density=density, chunk=chunk)
    w = sim.wall_index("platen")
    sim.platen_to("platen", height, platen_speed)
    f_end = float(sim.state.wall_force[w, 1])
    n_eq1, _ = sim.equilibrate(max_equilibrium_steps, v_tol)
    f_eq = float(sim.state.wall_force[w, 1])
    if remove_platen:
        sim.rebuild(box_walls(width, top_box))
        n_eq, vrms = sim.equilibrate(max_equilibrium_steps, v_tol)
    else:
        n_eq, vrms = 0, float("nan")
    info = dict(
        method="single_platen",
        platen_stress_end=f_end / width,
        platen_stress_equilibrium=f_eq / width,
        equilibrium_steps=n_eq1,
        final_equilibrium_steps=n_eq,
        final_vrms=vrms,
        n_initial=n_initial,
        n_target=n_target,
        damping=damping,
        dt=dt,
    )
    return finish(sim, rad, width, height, band, wall_margin, t0, info)


def radius_expansion(
    width: float,
    height: float,
    n_initial: float = INITIAL_POROSITY,
    n_target: float = POROSITY,
    *,
    seed: int = 0,
    stages: int = 20,
    steps_per_stage: int = 1000,
    damping: float = DAMPING,
    dt: float = DT,
    kn: float = KN,
    density: float = DENSITY,
    v_tol: float = 1e-3,
    max_equilibrium_steps: int = 40_000,
    chunk: int = 1000,
    wall_void: float = 0.25e-3,
    band: float = 0.02,
    wall_margin: float | None = None,
    diameters: ArrayLike = STUDY_DIAMETERS,
    area_fractions: ArrayLike | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Radius expansion in a closed ``width x height`` box of plane walls (g = 0, mu = 0).

    The final disks are the mix (3/4/5 mm by default) sized for ``n_target`` (with the ``wall_void``
    correction of :func:`multilayer_compaction`); they are placed by RSA shrunk by a common factor so that
    the bulk porosity is ``n_initial``, then grown back in ``stages`` equal steps of the radius factor
    (``steps_per_stage`` cycles each, neighbour list rebuilt at every stage) and cycled to equilibrium.
    Returns ``(positions, radii, info)`` like :func:`pembjax.samples.multilayer_compaction`.
    """
    validate_options(width, height, n_initial, n_target)
    if stages < 1:
        raise ValueError(f"stages must be >= 1; got {stages!r}")
    t0 = time.perf_counter()
    n = lift_count(width, height, n_target, wall_void, seed, diameters, area_fractions, 2 * (width + height))
    r_final = polydisperse_radii(n, diameters, area_fractions, seed=seed)
    s = np.sqrt(np.sum(np.pi * r_final**2) / ((1.0 - n_initial) * width * height))
    pos, r0 = random_packing(
        width,
        height,
        n_initial,
        seed=seed,
        n=n,
        diameters=tuple(np.asarray(diameters) / s),
        area_fractions=area_fractions,
    )
    if not np.allclose(r0 * s, r_final, rtol=1e-12, atol=0):
        raise AssertionError("scaled RSA radii do not match the mix")  # same counts, same shuffle
    box = (-0.01, width + 0.01, -0.01, height + 0.01)
    walls = box_walls(width, height) + [dict(p0=(width, height), p1=(0.0, height), name="top")]
    skin = 0.5 * float(np.mean(r_final)) + 2.0 * float(r_final.max() - r0.max())
    sim = CompactionScene(
        pos, r0, walls, box=box, kn=kn, dt=dt, damping=damping, density=density, chunk=chunk, skin=skin
    )
    for k in range(1, stages + 1):
        sim.set_radii(r_final if k == stages else r0 * s ** (k / stages))
        sim.advance(-(-int(steps_per_stage) // chunk) * chunk)
    n_eq, vrms = sim.equilibrate(max_equilibrium_steps, v_tol)
    info = dict(
        method="radius_expansion",
        growth_factor=float(s),
        stages=stages,
        equilibrium_steps=n_eq,
        final_vrms=vrms,
        n_initial=n_initial,
        n_target=n_target,
        damping=damping,
        dt=dt,
        wall_stress=np.asarray(sim.state.wall_force).tolist(),
    )
    return finish(sim, np.asarray(sim.state.radius), width, height, band, wall_margin, t0, info)
