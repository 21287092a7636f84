"""Dense samples: radius expansion, single-platen compaction and the study's improved multilayer compaction.

All three run the DEM (:func:`pembjax.dem.run`, chunked) as the study did: no gravity (g = 0), no
friction (mu = 0, so rotation is not compiled), plane side walls and floor, linear contacts with the
study's kn = 2.25e7 N/m and wall stiffness = particle stiffness.

Improved multilayer compaction (paper section 2.2.6, Fig. 4), lift by lift:

1. generation: the lift's disks (their count fixes the lift's solid area at the *target* porosity n_r
   over the design thickness ``lift``, less a small wall correction, see ``wall_void``) are placed
   without overlap (RSA, :func:`random_packing`) at the initial porosity n_i in a region of height
   lift (1 - n_r) / (1 - n_i) directly above the previous lifts;
2. over-compaction: a top platen (a VELOCITY plane wall) moves down until the bulk porosity under it
   is the transitional n_g < n_r (the solid area of all lifts over the area between floor and platen;
   with ``separators="keep"`` the lift's own solid area between its separator and the platen);
3. release: the platen moves back up to the design height of the lift; the compressed disks "bounce
   off" (the study's words): during the release and ``mix_steps`` cycles after it the local damping is
   ``release_damping`` (default 0, so the stored elastic energy spreads the disks over the column;
   default mix_steps: 2 s per metre of column height, at least 0.1 s), then the sample is cycled to
   equilibrium with the compaction damping;
4. the platen is removed and the next lift is generated on top (``separators="remove"``, default), or
   the platen stays as a fixed two-sided separator under the next lift until the end
   (``separators="keep"``, the literal reading of "the platen between the layers is removed" as the
   last step); after the last lift all platens are removed and the sample is cycled to equilibrium.

Why these defaults (measured, 80 mm x 80 mm, two 40 mm lifts, see ``tests/test_samples.py``): with
mu = 0 and g = 0 the design porosity 0.18 lies *below* the frictionless jamming density of this mix (a
released lift carries no stress; interior porosity at unjamming ~0.165), so the ~0.015 of spare void
stays wherever the release leaves it. A slow, damped release (0.05 m/s, alpha = 0.7) leaves it as a
loose layer under the platen (20 mm band at 0.197); kept separators leave a wall-type loose layer at
every interface (band at 0.194-0.198). Remove + bounce gives bands within 0.01 of 0.18 when the
bounce lasts long enough: on a 100 mm x 200 mm column (two 100 mm lifts) 0.1 s of undamped bounce
left a gradient (20 mm bands 0.205 at the floor to 0.165 at the top), 0.42 s removed it (bands within
0.01 of the mean); hence the default mixing time of 2 s per metre of column.

:func:`single_platen_compaction` compacts the whole height at once straight to n_r with one platen
(the comparison the study makes: a dense layer forms near the moving platen).

Porosity in ``info`` is measured with :func:`pembjax.dem.observables.porosity` (rasterised union of
the disks, so overlaps count once) over windows that keep ``wall_margin`` away from every wall.
"""
from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

import jax.numpy as jnp
import numpy as np

from pembjax import checkpoints, dem
from pembjax.dem import observables
from pembjax.samples.generate import check_porosity, check_region, count_for_porosity, random_packing
from pembjax.study import DAMPING, DENSITY, DT, INITIAL_POROSITY, KN, POROSITY, STUDY_DIAMETERS, polydisperse_radii

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

logger = logging.getLogger("pembjax.samples.compaction")



def _eq_observe(state):
    v2 = jnp.sum(state.vel * state.vel, axis=1)
    return {"ke": 0.5 * jnp.sum(state.mass * v2), "vmax": jnp.sqrt(jnp.max(v2)),
            "vrms": jnp.sqrt(jnp.mean(v2)), "wall_force": state.wall_force}


class _Sim:
    """A scene of the compaction (particles + walls) and its evolving state, rebuilt when walls change."""

    def __init__(self, pos, rad, walls, *, box, kn, dt, damping, density, chunk, skin=None):
        self.rad = np.asarray(rad, float)
        self.box = box
        self.kw = dict(kn=kn, ks=kn / 1.5, mu=0.0, damping=damping, gravity=None, dt=dt, rotation=False,
                       box=box, skin=skin)
        self.density = density
        self.chunk = int(chunk)
        self.steps = 0
        self._build(np.asarray(pos, float), walls)

    def _build(self, pos, walls):
        sc = dem.Scene(pos, self.rad, density=self.density)
        for w in walls:
            sc.add_wall(w["p0"], w["p1"], kind=w.get("kind", "plane"), mode=w.get("mode", "fixed"),
                        name=w.get("name", ""))
        self.walls = walls
        self.config, self.state, self.params = sc.build(**self.kw, max_overlap=0.5)

    def rebuild(self, walls):
        """Same particles at rest, another wall set (walls removed, added or frozen)."""
        pos = np.asarray(self.state.pos)
        self.rad = np.asarray(self.state.radius)
        self._build(pos, walls)

    def set_radii(self, radii):
        """New radii (masses follow, unit-thickness disks) and a fresh neighbour list."""
        r = jnp.asarray(radii, self.state.radius.dtype)
        m = self.density * jnp.pi * r * r
        st = self.state.replace(radius=r, mass=m, inertia=0.5 * m * r * r)
        self.state = dem.rebuild(self.config, st)
        self.rad = np.asarray(radii, float)

    def wall_index(self, name):
        return [w.get("name") for w in self.walls].index(name)

    def advance(self, n_steps, velocity=None):
        """Run ``n_steps`` with the given (W, 2) wall velocities (zeros if None)."""
        W = self.config.n_walls
        v = np.zeros((W, 2)) if velocity is None else np.asarray(velocity, float)
        self.params = self.params.replace(wall_velocity=jnp.asarray(v, self.params.dt.dtype))
        if n_steps <= 0:
            return None
        res = dem.run(self.config, self.state, self.params, int(n_steps), chunk=self.chunk,
                      observe=_eq_observe, max_overlap=0.5)
        self.config, self.state = res.config, res.state
        self.steps += res.steps
        return res

    def platen_to(self, name, y_target, speed):
        """Move the VELOCITY plane ``name`` vertically to ``y_target`` [m] at ``speed`` [m/s]."""
        w = self.wall_index(name)
        y_now = float(self.state.wall_p0[w, 1])
        dist = y_target - y_now
        dt = float(self.params.dt)
        n = int(np.ceil(abs(dist) / (speed * dt)))
        n = -(-n // self.chunk) * self.chunk      # whole chunks: one compiled program per scene
        if n == 0:
            return
        v = np.zeros((self.config.n_walls, 2))
        v[w, 1] = dist / (n * dt)
        self.advance(n, v)
        # remove the round-off of n steps of v dt: snap the platen to its target
        p0 = np.asarray(self.state.wall_p0).copy()
        p1 = np.asarray(self.state.wall_p1).copy()
        p0[w, 1] = p1[w, 1] = y_target
        self.state = self.state.replace(wall_p0=jnp.asarray(p0), wall_p1=jnp.asarray(p1),
                                        wall_vel=jnp.zeros_like(self.state.wall_vel))
        self.advance(0)

    def equilibrate(self, max_steps, v_tol, min_steps=0):
        """Cycle with fixed walls until the rms disk speed is below ``v_tol`` [m/s] (whole chunks)."""
        done = 0
        vrms = np.inf
        while done < max_steps:
            res = self.advance(self.chunk)
            done += self.chunk
            vrms = float(res.records["vrms"][-1])
            if done >= min_steps and vrms < v_tol:
                break
        # settle: zero the residual velocities (a static sample at rest)
        self.state = self.state.replace(vel=jnp.zeros_like(self.state.vel))
        return done, vrms


def porosity_profile(pos: ArrayLike, radii: ArrayLike, x0: float, x1: float, y0: float, y1: float, band: float = 0.02,
                     wall_margin: float | None = None) -> tuple[float, np.ndarray, np.ndarray]:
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


# ------------------------------------------------------------------ public API

def _validate(width, height, n_initial, n_target, n_transitional=None, lift=None):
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


def _lift_count(width, thickness, n_target, wall_void, seed, diameters, area_fractions, n_walls_len):
    """Disks of one lift: solid area (1 - n_r) W t less the excess void of the walls bounding it."""
    solid = (1.0 - n_target) * width * thickness - wall_void * n_walls_len
    return count_for_porosity(width * thickness, 1.0 - solid / (width * thickness), diameters,
                              area_fractions, seed=seed)


def _box_walls(width, top):
    return [dict(p0=(0.0, 0.0), p1=(width, 0.0), name="floor"),
            dict(p0=(width, 0.0), p1=(width, top), name="right"),
            dict(p0=(0.0, top), p1=(0.0, 0.0), name="left")]


def _finish(sim, pos_all, rad, width, height, band, wall_margin, t0, info):
    pos = np.asarray(sim.state.pos)
    overall, centres, values = porosity_profile(pos, rad, 0.0, width, 0.0, height, band=band,
                                                wall_margin=wall_margin)
    info.update(porosity=overall, band_centres=centres, band_porosity=values,
                bulk_porosity=1.0 - float(np.sum(np.pi * rad ** 2)) / (width * height),
                n_particles=len(rad), steps=sim.steps, wall_time_s=time.perf_counter() - t0,
                top=float((pos[:, 1] + rad).max()))
    return pos, rad, info


def multilayer_compaction(width: float, height: float, lift: float = 0.1, n_initial: float = INITIAL_POROSITY,
                          n_target: float = POROSITY, n_transitional: float | None = None, *, seed: int = 0,
                          platen_speed: float = 0.5, release_speed: float = 2.0, damping: float = DAMPING,
                          dt: float = DT, kn: float = KN, density: float = DENSITY, v_tol: float = 1e-3,
                          max_equilibrium_steps: int = 40_000, chunk: int = 1000, wall_void: float = 0.25e-3,
                          band: float = 0.02, wall_margin: float | None = None, separators: str = "remove",
                          release_damping: float = 0.0, mix_steps: int | None = None,
                          diameters: ArrayLike = STUDY_DIAMETERS, area_fractions: ArrayLike | None = None,
                          progress: bool = False, checkpoint: str | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """The study's improved multilayer compaction (g = 0, mu = 0) of a ``width x height`` [m] sample.

    lift: design thickness of a lift [m] (the last lift takes the remainder of ``height``);
    n_initial: porosity at generation; n_target: design porosity n_r; n_transitional: n_g < n_r of the
    over-compaction (default n_r - 0.03); platen_speed / release_speed [m/s]: platen speed down / up
    (upper bounds: every move lasts a whole number of ``chunk`` cycles, so short moves are slower);
    damping: local damping alpha during compaction (the study's 0.7); release_damping, mix_steps: see
    step 3 above; separators: "remove" or "keep" (step 4); v_tol [m/s]: rms speed that counts as
    equilibrium (capped at max_equilibrium_steps per stage; residual velocities are zeroed at the end of
    each equilibrium stage); wall_void [m]: excess void per metre of the final sample's walls used to
    size the lifts (a plane wall leaves a looser layer; 0.25 mm measured on these samples; without it
    the interior ends denser than n_r); band [m]: height of the bands of the porosity profile;
    wall_margin [m]: distance of the porosity window from the walls and the top (default d_max).

    Returns ``(positions (N, 2), radii (N,), info)``: positions at rest, floor at y = 0, side walls at
    x = 0 and x = width. ``info`` holds porosity (interior window), band_centres / band_porosity,
    bulk_porosity, the platen stress history of each lift, step counts and the wall time.

    checkpoint: path of an ``.npz`` written (atomically) after every finished lift. If it exists, the
    lifts it records are not run again: a run killed during lift k + 1 restarts at lift k + 1, and its
    result is bit-for-bit that of an uninterrupted run (a lift starts from the positions of the disks
    below it only: velocities are zero after each equilibrium and the contact history is rebuilt with
    the new scene). The file (a :mod:`pembjax.store` file) carries the parameters it was made with and a
    checksum: another set is refused (ValueError), a damaged file is ignored with a StoreWarning and the
    compaction starts from lift 1.
    ``info["resumed_lifts"]`` counts the lifts taken from it and ``info["resumed_wall_time_s"]`` the
    wall time [s] those lifts took (``info["wall_time_s"]`` includes it).
    """
    if n_transitional is None:
        n_transitional = n_target - 0.03
    if separators not in ("keep", "remove"):
        raise ValueError(f"separators must be 'keep' or 'remove'; got {separators!r}")
    _validate(width, height, n_initial, n_target, n_transitional, lift)
    t0 = time.perf_counter()
    n_lifts = max(1, int(np.ceil(height / lift - 1e-9)))
    thick = [lift] * (n_lifts - 1) + [height - lift * (n_lifts - 1)]
    ratio = (1.0 - n_target) / (1.0 - n_initial)
    top_box = height - thick[-1] + thick[-1] * ratio * 1.05 + 0.01
    box = (-0.01, width + 0.01, -0.01, top_box)
    pos_all = np.zeros((0, 2))
    rad = np.zeros(0)
    lifts = []
    sim = None
    base = 0.0
    done_lifts, steps_done, spent = 0, 0, 0.0
    if checkpoint is not None:
        key = dict(kind="pembjax.samples.multilayer_compaction", version=1,
                   x64=bool(jnp.zeros(()).dtype == jnp.float64),
                   width=width, height=height, lift=lift, n_initial=n_initial, n_target=n_target,
                   n_transitional=n_transitional, seed=seed, platen_speed=platen_speed,
                   release_speed=release_speed, damping=damping, dt=dt, kn=kn, density=density,
                   v_tol=v_tol, max_equilibrium_steps=max_equilibrium_steps, chunk=chunk,
                   wall_void=wall_void, separators=separators, release_damping=release_damping,
                   mix_steps=mix_steps, diameters=np.asarray(diameters, float),
                   area_fractions=None if area_fractions is None else np.asarray(area_fractions, float))
        found = _load_lifts(checkpoint, key)
        if found is not None:
            pos_all, rad, done_lifts, steps_done, spent, lifts = found
            base = float(sum(thick[:done_lifts]))
    for k, t in enumerate(thick):
        if k < done_lifts:
            continue
        # wall length of the final sample bounding this lift: two sides, the floor under the first
        # lift, the (free) top of the last
        wl = 2 * t + width * ((k == 0) + (k == n_lifts - 1))
        n_k = _lift_count(width, t, n_target, wall_void, seed + 7919 * k, diameters, area_fractions, wl)
        h_gen = t * ratio
        # generation region: [base, base + h_gen] (bulk porosity ~ n_initial), a little head room
        p_k, r_k = random_packing(width, h_gen, n_initial, seed=seed + 7919 * k, origin=(0.0, base),
                                  n=n_k, diameters=diameters, area_fractions=area_fractions)
        if sim is not None:
            pos_all = np.asarray(sim.state.pos)
        pos_all = np.concatenate([pos_all, p_k])
        rad = np.concatenate([rad, r_k])
        walls = _box_walls(width, top_box)
        for j in range(k if separators == "keep" else 0):
            y = sum(thick[:j + 1])
            walls.append(dict(p0=(-0.01, y), p1=(width + 0.01, y), kind="segment", name=f"sep{j}"))
        walls.append(dict(p0=(width, base + h_gen), p1=(0.0, base + h_gen), mode="velocity", name="platen"))
        steps_before = steps_done if sim is None else sim.steps
        sim = _Sim(pos_all, rad, walls, box=box, kn=kn, dt=dt, damping=damping, density=density,
                   chunk=chunk)
        sim.steps = steps_before
        if separators == "keep":      # the lift alone between its separator and the platen
            y_g = base + float(np.sum(np.pi * r_k ** 2)) / ((1.0 - n_transitional) * width)
        else:                         # the platen compresses every lift below it (mu = 0, g = 0)
            y_g = float(np.sum(np.pi * rad ** 2)) / ((1.0 - n_transitional) * width)
        w = sim.wall_index("platen")
        sim.platen_to("platen", y_g, platen_speed)
        f_over = float(sim.state.wall_force[w, 1])
        sim.equilibrate(max_equilibrium_steps, v_tol)
        if release_damping is not None:
            sim.params = sim.params.replace(damping=jnp.asarray(release_damping, sim.params.dt.dtype))
        sim.platen_to("platen", base + t, release_speed)
        n_mix = int(np.ceil(max(0.1, 2.0 * (base + t)) / dt)) if mix_steps is None else int(mix_steps)
        if n_mix:
            sim.advance(-(-n_mix // chunk) * chunk)
        sim.params = sim.params.replace(damping=jnp.asarray(damping, sim.params.dt.dtype))
        n_eq, vrms = sim.equilibrate(max_equilibrium_steps, v_tol)
        lifts.append(dict(thickness=t, n_particles=n_k, y_transitional=y_g,
                          platen_stress_over=f_over / width,
                          platen_stress_released=float(sim.state.wall_force[w, 1]) / width,
                          equilibrium_steps=n_eq, vrms=vrms))
        if progress:
            logger.info("[multilayer] lift %d/%d: %d disks, platen stress %.3g Pa over-compacted, %.3g Pa "
                        "released; %d steps, %.1f s", k + 1, n_lifts, n_k, f_over / width,
                        lifts[-1]["platen_stress_released"], sim.steps, time.perf_counter() - t0)
        base += t
        if checkpoint is not None:
            checkpoints.save_sample(checkpoint, key, np.asarray(sim.state.pos), rad,
                                    dict(lifts_done=k + 1, steps=int(sim.steps),
                                         spent=spent + time.perf_counter() - t0, lifts=lifts))
    if sim is None:       # every lift came from the checkpoint: the same scene rebuild() would make
        sim = _Sim(pos_all, rad, _box_walls(width, top_box), box=box, kn=kn, dt=dt, damping=damping,
                   density=density, chunk=chunk)
        sim.steps = steps_done
    else:
        sim.rebuild(_box_walls(width, top_box))
    n_eq, vrms = sim.equilibrate(max_equilibrium_steps, v_tol)
    info = dict(method="multilayer", separators=separators, lifts=lifts, n_lifts=n_lifts, final_equilibrium_steps=n_eq,
                final_vrms=vrms, n_initial=n_initial, n_target=n_target, n_transitional=n_transitional,
                damping=damping, dt=dt, resumed_lifts=done_lifts, resumed_wall_time_s=spent)
    return _finish(sim, pos_all, rad, width, height, band, wall_margin, t0 - spent, info)


def _load_lifts(path, key):
    """The checkpoint's (pos, radii, lifts done, steps, wall time, lift infos), or None when there is none
    or it is damaged (StoreWarning: the compaction starts over); another key is refused (ValueError)."""
    found = checkpoints.load_sample(path, key, what="multilayer compaction checkpoint")
    if found is None:
        return None
    pos, radii, m = found
    return pos, radii, int(m["lifts_done"]), int(m["steps"]), float(m["spent"]), list(m["lifts"])


def single_platen_compaction(width: float, height: float, n_initial: float = INITIAL_POROSITY,
                             n_target: float = POROSITY, *, seed: int = 0, platen_speed: float = 0.5,
                             damping: float = DAMPING, dt: float = DT, kn: float = KN, density: float = DENSITY,
                             v_tol: float = 1e-3, max_equilibrium_steps: int = 40_000, chunk: int = 1000,
                             wall_void: float = 0.25e-3, band: float = 0.02, wall_margin: float | None = None,
                             remove_platen: bool = True, diameters: ArrayLike = STUDY_DIAMETERS,
                             area_fractions: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Compaction of the whole sample straight to ``n_target`` with one top platen (for comparison).

    All disks are generated at ``n_initial`` in ``width x height (1 - n_r) / (1 - n_i)``, the platen
    moves down to ``height`` at ``platen_speed``, the sample is cycled to equilibrium, the platen is
    removed (``remove_platen``) and the sample is cycled again. Returns ``(positions, radii, info)``
    like :func:`multilayer_compaction`.
    """
    _validate(width, height, n_initial, n_target)
    t0 = time.perf_counter()
    ratio = (1.0 - n_target) / (1.0 - n_initial)
    h_gen = height * ratio
    top_box = h_gen * 1.05 + 0.01
    box = (-0.01, width + 0.01, -0.01, top_box)
    n = _lift_count(width, height, n_target, wall_void, seed, diameters, area_fractions,
                    2 * (width + height))
    pos, rad = random_packing(width, h_gen, n_initial, seed=seed, n=n, diameters=diameters,
                              area_fractions=area_fractions)
    walls = _box_walls(width, top_box) + [dict(p0=(width, h_gen), p1=(0.0, h_gen), mode="velocity",
                                              name="platen")]
    sim = _Sim(pos, rad, walls, box=box, kn=kn, dt=dt, damping=damping, density=density, chunk=chunk)
    w = sim.wall_index("platen")
    sim.platen_to("platen", height, platen_speed)
    f_end = float(sim.state.wall_force[w, 1])
    n_eq1, _ = sim.equilibrate(max_equilibrium_steps, v_tol)
    f_eq = float(sim.state.wall_force[w, 1])
    if remove_platen:
        sim.rebuild(_box_walls(width, top_box))
        n_eq, vrms = sim.equilibrate(max_equilibrium_steps, v_tol)
    else:
        n_eq, vrms = 0, float("nan")
    info = dict(method="single_platen", platen_stress_end=f_end / width, platen_stress_equilibrium=f_eq / width,
                equilibrium_steps=n_eq1, final_equilibrium_steps=n_eq, final_vrms=vrms, n_initial=n_initial,
                n_target=n_target, damping=damping, dt=dt)
    return _finish(sim, pos, rad, width, height, band, wall_margin, t0, info)


def radius_expansion(width: float, height: float, n_initial: float = INITIAL_POROSITY, n_target: float = POROSITY, *,
                     seed: int = 0, stages: int = 20, steps_per_stage: int = 1000, damping: float = DAMPING,
                     dt: float = DT, kn: float = KN, density: float = DENSITY, v_tol: float = 1e-3,
                     max_equilibrium_steps: int = 40_000, chunk: int = 1000, wall_void: float = 0.25e-3,
                     band: float = 0.02, wall_margin: float | None = None, diameters: ArrayLike = STUDY_DIAMETERS,
                     area_fractions: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Radius expansion in a closed ``width x height`` box of plane walls (g = 0, mu = 0).

    The final disks are the mix (3/4/5 mm by default) sized for ``n_target`` (with the ``wall_void``
    correction of :func:`multilayer_compaction`); they are placed by RSA shrunk by a common factor so that
    the bulk porosity is ``n_initial``, then grown back in ``stages`` equal steps of the radius factor
    (``steps_per_stage`` cycles each, neighbour list rebuilt at every stage) and cycled to equilibrium.
    Returns ``(positions, radii, info)`` like :func:`multilayer_compaction`.
    """
    _validate(width, height, n_initial, n_target)
    if stages < 1:
        raise ValueError(f"stages must be >= 1; got {stages!r}")
    t0 = time.perf_counter()
    n = _lift_count(width, height, n_target, wall_void, seed, diameters, area_fractions,
                    2 * (width + height))
    r_final = polydisperse_radii(n, diameters, area_fractions, seed=seed)
    s = np.sqrt(np.sum(np.pi * r_final ** 2) / ((1.0 - n_initial) * width * height))
    pos, r0 = random_packing(width, height, n_initial, seed=seed, n=n,
                             diameters=tuple(np.asarray(diameters) / s), area_fractions=area_fractions)
    if not np.allclose(r0 * s, r_final, rtol=1e-12, atol=0):
        raise AssertionError("scaled RSA radii do not match the mix")  # same counts, same shuffle
    box = (-0.01, width + 0.01, -0.01, height + 0.01)
    walls = _box_walls(width, height) + [dict(p0=(width, height), p1=(0.0, height), name="top")]
    skin = 0.5 * float(np.mean(r_final)) + 2.0 * float(r_final.max() - r0.max())
    sim = _Sim(pos, r0, walls, box=box, kn=kn, dt=dt, damping=damping, density=density, chunk=chunk,
               skin=skin)
    for k in range(1, stages + 1):
        sim.set_radii(r_final if k == stages else r0 * s ** (k / stages))
        sim.advance(-(-int(steps_per_stage) // chunk) * chunk)
    n_eq, vrms = sim.equilibrate(max_equilibrium_steps, v_tol)
    info = dict(method="radius_expansion", growth_factor=float(s), stages=stages, equilibrium_steps=n_eq,
                final_vrms=vrms, n_initial=n_initial, n_target=n_target, damping=damping, dt=dt,
                wall_stress=np.asarray(sim.state.wall_force).tolist())
    return _finish(sim, pos, np.asarray(sim.state.radius), width, height, band, wall_margin, t0, info)
