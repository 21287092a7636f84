"""The study's improved multilayer compaction (paper section 2.2.6, Fig. 4), lift by lift.

As in :mod:`pembjax.samples.compaction`: the DEM with g = 0, mu = 0 (rotation not compiled), plane side
walls and floor, linear contacts with the study's kn and wall stiffness = particle stiffness.

1. generation: the lift's disks (their count fixes the lift's solid area at the *target* porosity n_r
   over the design thickness ``lift``, less a small wall correction, see ``wall_void``) are placed
   without overlap (RSA, :func:`random_packing`) at the initial porosity n_i in a region of height
   lift (1 - n_r) / (1 - n_i) directly above the previous lifts;
2. over-compaction: a top platen (a VELOCITY plane wall) moves down until the bulk porosity under it
   is the transitional n_g < n_r (the solid area of all lifts over the area between floor and platen;
   with ``separators="keep"`` the lift's own solid area between its separator and the platen);
3. release: the over-compacted column is cycled to equilibrium under the platen (``hold_over``), then
   the platen moves back up to the design height of the lift; the compressed disks "bounce off" (the
   study's words): during the release and ``mix_steps`` cycles after it the local damping is
   ``release_damping`` (default 0, so the stored elastic energy spreads the disks over the column), then
   the sample is cycled to equilibrium with the compaction damping. Default mixing: 0.1 s after every
   lift, and ``mix_time`` = 4 s per metre of column height after the last one (``mix_lifts="last"``;
   ``"every"`` mixes ``mix_time`` x column height after every lift);
4. the platen is removed and the next lift is generated on top (``separators="remove"``, default), or
   the platen stays as a fixed two-sided separator under the next lift until the end
   (``separators="keep"``, the literal reading of "the platen between the layers is removed" as the
   last step); after the last lift all platens are removed and the sample is cycled to equilibrium.

Each lift is a scene of its own (the disks below at rest, the new disks, the walls), with a neighbour
box reaching just above that lift's generation region: lift k does not depend on the final height
unless it is the last lift, which is what lets samples of one width and seed share their first lifts
(:mod:`pembjax.samples.lifts`).

Why these defaults (measured, 80 mm x 80 mm, two 40 mm lifts, see ``tests/test_samples.py``): with
mu = 0 and g = 0 the design porosity 0.18 lies *below* the frictionless jamming density of this mix (a
released lift carries no stress; interior porosity at unjamming ~0.165), so the ~0.015 of spare void
stays wherever the release leaves it. A slow, damped release (0.05 m/s, alpha = 0.7) leaves it as a
loose layer under the platen (20 mm band at 0.197); kept separators leave a wall-type loose layer at
every interface (band at 0.194-0.198). Remove + bounce gives bands within 0.01 of 0.18 when the
bounce lasts long enough: on a 100 mm x 200 mm column (two 100 mm lifts) 0.1 s of undamped bounce
left a gradient (20 mm bands 0.205 at the floor to 0.165 at the top), 0.42 s removed it (bands within
0.01 of the mean).

The mixing schedule (measured on a 100 mm x 600 mm column, six lifts, 29 bands of 20 mm;
benchmarks/compaction.md): 2 s per metre after every lift (the former default) left a gradient over
the tall column -- loose at the floor (0.196), dense above mid-height (0.162) -- with 7 bands more than
0.012 from 0.18; 4 or 6 s per metre after every lift, or 4 or 6 s per metre after the last lift only,
left none (bands 0.168-0.189). Mixing after the last lift only is the cheapest of these (the column is
mixed once, at its full height), and the platen's approach at 1 m/s (was 0.5) changed nothing
measurable (bands 0.171-0.187). Skipping the hold at the over-compacted state left 5 bands outside
0.012, so the hold stays.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import jax.numpy as jnp
import numpy as np

from pembjax import checkpoints
from pembjax.samples.compaction import box_walls, finish, lift_count, validate_options
from pembjax.samples.driver import CompactionScene
from pembjax.samples.generate import random_packing
from pembjax.samples.lifts import LiftStore
from pembjax.study import DAMPING, DENSITY, DT, INITIAL_POROSITY, KN, POROSITY, STUDY_DIAMETERS

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

logger = logging.getLogger("pembjax.samples.multilayer")

#: format version of the compaction's checkpoint and lift files. 2: one neighbour box per lift (was: the
#: final sample's box for every lift), so that the first lifts do not depend on the final height; the
#: mixing schedule of step 3 and the platen speed 1 m/s.
MULTILAYER_VERSION = 2


@dataclass
class _Column:
    """The sample between lifts: disks at rest, the lifts' records and the counters."""

    pos: np.ndarray
    rad: np.ndarray
    lifts: list
    steps: int = 0
    done: int = 0


def multilayer_compaction(
    width: float,
    height: float,
    lift: float = 0.1,
    n_initial: float = INITIAL_POROSITY,
    n_target: float = POROSITY,
    n_transitional: float | None = None,
    *,
    seed: int = 0,
    platen_speed: float = 1.0,
    release_speed: float = 2.0,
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
    separators: str = "remove",
    release_damping: float = 0.0,
    mix_steps: int | None = None,
    mix_time: float = 4.0,
    mix_lifts: str = "last",
    hold_over: bool = True,
    skin: float | None = None,
    diameters: ArrayLike = STUDY_DIAMETERS,
    area_fractions: ArrayLike | None = None,
    progress: bool = False,
    checkpoint: str | None = None,
    lift_store: str | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """The study's improved multilayer compaction (g = 0, mu = 0) of a ``width x height`` [m] sample.

    lift: design thickness of a lift [m] (the last lift takes the remainder of ``height``);
    n_initial: porosity at generation; n_target: design porosity n_r; n_transitional: n_g < n_r of the
    over-compaction (default n_r - 0.03); platen_speed / release_speed [m/s]: platen speed down / up
    (upper bounds: every move lasts a whole number of ``chunk`` cycles, so short moves are slower);
    damping: local damping alpha during compaction (the study's 0.7); release_damping, mix_steps (a
    fixed number of mixing cycles after every lift, instead of the schedule), mix_time [s per m of
    column], mix_lifts ("last" or "every"), hold_over: see step 3 of the module docstring; skin [m]:
    Verlet skin of the neighbour list (default half the mean radius; it changes no number, only the
    speed); separators: "remove" or "keep" (step 4); v_tol [m/s]: rms speed that
    counts as equilibrium (capped at max_equilibrium_steps per stage; residual velocities are zeroed at
    the end of each equilibrium stage); wall_void [m]: excess void per metre of the final sample's walls
    used to size the lifts (a plane wall leaves a looser layer; 0.25 mm measured on these samples;
    without it the interior ends denser than n_r); band [m]: height of the bands of the porosity
    profile; wall_margin [m]: distance of the porosity window from the walls and the top (default d_max).

    Returns ``(positions (N, 2), radii (N,), info)``: positions at rest, floor at y = 0, side walls at
    x = 0 and x = width. ``info`` holds porosity (interior window), band_centres / band_porosity,
    bulk_porosity, the platen stress history of each lift, step counts (every lift's, shared or not) and
    the wall time of this call's own work.

    checkpoint: path of an ``.npz`` written (atomically) after every finished lift. If it exists, the
    lifts it records are not run again: a run killed during lift k + 1 restarts at lift k + 1, and its
    result is bit-for-bit that of an uninterrupted run (a lift starts from the positions of the disks
    below it only: velocities are zero after each equilibrium and the contact history is rebuilt with
    the new scene). The file (a :mod:`pembjax.store` file) carries the parameters it was made with and a
    checksum: another set is refused (ValueError), a damaged file is ignored with a StoreWarning and the
    compaction starts from lift 1. ``info["resumed_lifts"]`` counts the lifts taken from it and
    ``info["resumed_wall_time_s"]`` the wall time [s] those lifts took (``info["wall_time_s"]``
    includes it).

    lift_store: folder of lifts shared with other heights (:class:`pembjax.samples.lifts.LiftStore`):
    every full lift but the last is saved there, and the longest stored prefix of this sample's lifts
    is used instead of computing it; the result is bit-for-bit that of a run without the store.
    ``info["shared_lifts"]`` counts the lifts taken from it and ``info["shared_wall_time_s"]`` the wall
    time they took whoever computed them (not in ``info["wall_time_s"]``).
    """
    if n_transitional is None:
        n_transitional = n_target - 0.03
    if separators not in ("keep", "remove"):
        raise ValueError(f"separators must be 'keep' or 'remove'; got {separators!r}")
    if mix_lifts not in ("last", "every"):
        raise ValueError(f"mix_lifts must be 'last' or 'every'; got {mix_lifts!r}")
    if not (np.isfinite(float(mix_time)) and float(mix_time) >= 0):
        raise ValueError(f"mix_time must be a finite number >= 0 s/m; got {mix_time!r}")
    if skin is not None and not (np.isfinite(float(skin)) and float(skin) > 0):
        raise ValueError(f"skin must be a finite number > 0 m; got {skin!r}")
    for name, v in (("platen_speed", platen_speed), ("release_speed", release_speed)):
        if not (np.isfinite(float(v)) and float(v) > 0):
            raise ValueError(f"{name} must be a finite number > 0 m/s; got {v!r}")
    validate_options(width, height, n_initial, n_target, n_transitional, lift)
    t0 = time.perf_counter()
    n_lifts = max(1, int(np.ceil(height / lift - 1e-9)))
    thick = [lift] * (n_lifts - 1) + [height - lift * (n_lifts - 1)]
    options = dict(
        width=width,
        lift=lift,
        n_initial=n_initial,
        n_target=n_target,
        n_transitional=n_transitional,
        seed=seed,
        platen_speed=platen_speed,
        release_speed=release_speed,
        damping=damping,
        dt=dt,
        kn=kn,
        density=density,
        v_tol=v_tol,
        max_equilibrium_steps=max_equilibrium_steps,
        chunk=chunk,
        wall_void=wall_void,
        separators=separators,
        release_damping=release_damping,
        mix_steps=mix_steps,
        mix_time=mix_time,
        mix_lifts=mix_lifts,
        hold_over=hold_over,
        skin=skin,
        diameters=np.asarray(diameters, float),
        area_fractions=None if area_fractions is None else np.asarray(area_fractions, float),
        x64=bool(jnp.zeros(()).dtype == jnp.float64),
    )
    prefix = dict(kind="pembjax.samples.multilayer_compaction", version=MULTILAYER_VERSION, **options)
    key = dict(prefix, height=height)
    col = _Column(np.zeros((0, 2)), np.zeros(0), [])
    spent = shared_time = 0.0  # wall time [s] of this sample's earlier processes / of shared lifts
    shared = 0
    if checkpoint is not None:
        found = checkpoints.load_sample(checkpoint, key, what="multilayer compaction checkpoint")
        if found is not None:
            m = found[2]
            col = _Column(found[0], found[1], list(m["lifts"]), int(m["steps"]), int(m["lifts_done"]))
            spent, shared, shared_time = float(m["spent"]), int(m.get("shared", 0)), float(m.get("shared_time", 0))
    resumed = col.done
    lstore = LiftStore(lift_store) if lift_store is not None else None

    def adopt(j, found):  # the stored prefix of j lifts replaces the first col.done ones
        nonlocal col, shared, shared_time
        m = found[2]
        shared += j - col.done
        shared_time += sum(float(rec["wall_time_s"]) for rec in m["lifts"][col.done : j])
        col = _Column(found[0], found[1], list(m["lifts"]), int(m["steps"]), j)

    def elapsed():
        return spent + time.perf_counter() - t0

    def save():
        if checkpoint is not None:
            checkpoints.save_sample(
                checkpoint,
                key,
                col.pos,
                col.rad,
                dict(
                    lifts_done=col.done,
                    steps=col.steps,
                    spent=elapsed(),
                    lifts=col.lifts,
                    shared=shared,
                    shared_time=shared_time,
                ),
            )

    if lstore is not None and col.done < n_lifts - 1:
        j, found = lstore.longest(prefix, n_lifts - 1, col.done + 1)
        if found is not None:
            adopt(j, found)
            save()
    sim = None
    for k in range(col.done, n_lifts):
        if lstore is not None and k < n_lifts - 1:  # a full lift that other heights share
            with lstore.claim(prefix, k + 1) as found:
                if found is not None:  # made by another process while this one waited
                    adopt(k + 1, found)
                    sim = None
                else:
                    sim = _lift(k, col, thick, options)
                    lstore.save(
                        prefix, k + 1, col.pos, col.rad, dict(lifts_done=col.done, steps=col.steps, lifts=col.lifts)
                    )
        else:
            sim = _lift(k, col, thick, options)
        save()
        if progress:
            rec = col.lifts[-1]
            logger.info(
                "[multilayer] lift %d/%d: %d disks, platen stress %.3g Pa over-compacted, %.3g Pa "
                "released; %d steps, %.1f s",
                k + 1,
                n_lifts,
                rec["n_particles"],
                rec["platen_stress_over"],
                rec["platen_stress_released"],
                col.steps,
                time.perf_counter() - t0,
            )
    box = _lift_box(n_lifts - 1, thick, options)  # the last lift's: the final sample's
    if sim is None:  # every lift came from the checkpoint: the scene rebuild() would make
        sim = CompactionScene(
            col.pos,
            col.rad,
            box_walls(width, box[3]),
            box=box,
            kn=kn,
            dt=dt,
            damping=damping,
            density=density,
            chunk=chunk,
            skin=skin,
        )
    else:
        sim.rebuild(box_walls(width, box[3]))
    sim.steps = col.steps
    n_eq, vrms = sim.equilibrate(max_equilibrium_steps, v_tol)
    info = dict(
        method="multilayer",
        separators=separators,
        lifts=col.lifts,
        n_lifts=n_lifts,
        final_equilibrium_steps=n_eq,
        final_vrms=vrms,
        n_initial=n_initial,
        n_target=n_target,
        n_transitional=n_transitional,
        damping=damping,
        dt=dt,
        resumed_lifts=resumed,
        resumed_wall_time_s=spent,
        shared_lifts=shared,
        shared_wall_time_s=shared_time,
    )
    return finish(sim, col.rad, width, height, band, wall_margin, t0 - spent, info)


def _lift_box(k: int, thick: list, o: dict) -> tuple:
    """Neighbour box of lift k's scene: the walls' extent and a head room over its generation region."""
    ratio = (1.0 - o["n_target"]) / (1.0 - o["n_initial"])
    top = float(sum(thick[:k])) + thick[k] * ratio * 1.05 + 0.01
    return (-0.01, o["width"] + 0.01, -0.01, top)


def _lift(k: int, col: _Column, thick: list, o: dict) -> CompactionScene:
    """Run lift k (steps 1-4 of the module docstring) on top of ``col``, which it updates in place;
    returns the lift's scene at rest."""
    t0 = time.perf_counter()
    width, n_lifts = o["width"], len(thick)
    t, base = thick[k], float(sum(thick[:k]))
    ratio = (1.0 - o["n_target"]) / (1.0 - o["n_initial"])
    box = _lift_box(k, thick, o)
    # wall length of the final sample bounding this lift: two sides, the floor under the first
    # lift, the (free) top of the last
    wl = 2 * t + width * ((k == 0) + (k == n_lifts - 1))
    area_fractions = o["area_fractions"]
    n_k = lift_count(width, t, o["n_target"], o["wall_void"], o["seed"] + 7919 * k, o["diameters"], area_fractions, wl)
    h_gen = t * ratio
    # generation region: [base, base + h_gen] (bulk porosity ~ n_initial), a little head room
    p_k, r_k = random_packing(
        width,
        h_gen,
        o["n_initial"],
        seed=o["seed"] + 7919 * k,
        origin=(0.0, base),
        n=n_k,
        diameters=o["diameters"],
        area_fractions=area_fractions,
    )
    pos_all = np.concatenate([col.pos, p_k])
    rad = np.concatenate([col.rad, r_k])
    walls = box_walls(width, box[3])
    for j in range(k if o["separators"] == "keep" else 0):
        y = sum(thick[: j + 1])
        walls.append(dict(p0=(-0.01, y), p1=(width + 0.01, y), kind="segment", name=f"sep{j}"))
    walls.append(dict(p0=(width, base + h_gen), p1=(0.0, base + h_gen), mode="velocity", name="platen"))
    damping, chunk, dt = o["damping"], o["chunk"], o["dt"]
    sim = CompactionScene(
        pos_all,
        rad,
        walls,
        box=box,
        kn=o["kn"],
        dt=dt,
        damping=damping,
        density=o["density"],
        chunk=chunk,
        skin=o["skin"],
    )
    sim.steps = col.steps
    if o["separators"] == "keep":  # the lift alone between its separator and the platen
        y_g = base + float(np.sum(np.pi * r_k**2)) / ((1.0 - o["n_transitional"]) * width)
    else:  # the platen compresses every lift below it (mu = 0, g = 0)
        y_g = float(np.sum(np.pi * rad**2)) / ((1.0 - o["n_transitional"]) * width)
    w = sim.wall_index("platen")
    sim.platen_to("platen", y_g, o["platen_speed"])
    f_over = float(sim.state.wall_force[w, 1])
    if o["hold_over"]:
        sim.equilibrate(o["max_equilibrium_steps"], o["v_tol"])
    if o["release_damping"] is not None:
        sim.params = sim.params.replace(damping=jnp.asarray(o["release_damping"], sim.params.dt.dtype))
    sim.platen_to("platen", base + t, o["release_speed"])
    mix = o["mix_steps"]
    mix_time = o["mix_time"] if (o["mix_lifts"] == "every" or k == n_lifts - 1) else 0.0
    n_mix = int(np.ceil(max(0.1, mix_time * (base + t)) / dt)) if mix is None else int(mix)
    if n_mix:
        sim.advance(-(-n_mix // chunk) * chunk)
    sim.params = sim.params.replace(damping=jnp.asarray(damping, sim.params.dt.dtype))
    n_eq, vrms = sim.equilibrate(o["max_equilibrium_steps"], o["v_tol"])
    col.lifts.append(
        dict(
            thickness=t,
            n_particles=n_k,
            y_transitional=y_g,
            platen_stress_over=f_over / width,
            platen_stress_released=float(sim.state.wall_force[w, 1]) / width,
            equilibrium_steps=n_eq,
            vrms=vrms,
            wall_time_s=time.perf_counter() - t0,
        )
    )
    col.pos, col.rad, col.steps, col.done = np.asarray(sim.state.pos), rad, sim.steps, k + 1
    return sim
