"""Trapdoor test of a pile-supported embankment unit cell (study sections 2.2.7-2.4): scene and analysis.

Geometry (SI units, y up, base at y = 0; wall indices in brackets)::

      x = 0                                                       x = s
        |                        embankment (height h)              |
        |                                                           |
   [5]  |__________ ___________________________________ ____________| [6]  frictionless planes
        [0] cap b/2  |        [2] trapdoor (s - b)     |  [1] cap b/2        (symmetry)
                 [3] |  pile side                      | [4] pile side
                     |  (moves down with velocity v)   |

* Pile caps: fixed rigid segments at y = 0 from x = 0 to b/2 [0] and from s - b/2 to s [1] -- half a cap
  at each side of the cell.
* Trapdoor: a segment from b/2 to s - b/2 [2] in VELOCITY mode; at rest while the embankment settles,
  then lowered at the prescribed speed to ``delta_max``.
* Pile sides: fixed vertical segments [3], [4] along x = b/2 and x = s - b/2 from ``-g`` down to below
  the trapdoor's final position (g = r_min, so that the cap corner and the side are separate contacts
  and no disk fits through), so the disks above the lowered trapdoor cannot slide under the caps. Their
  vertical (friction) force is load transferred to the piles and counted in F_p.
* Side boundaries: frictionless one-sided planes at x = 0 [5] and x = s [6]. Why: a row of piles at
  spacing s is periodic and every cell is symmetric about the pile centre lines x = 0 and x = s (and
  about the trapdoor's centre line). On a mirror line the horizontal displacement and the shear stress
  vanish: a frictionless rigid wall imposes exactly u_x = 0 and tau_xy = 0 there (disks are not
  mirrored individually, the usual DEM approximation of a symmetry plane). Being frictionless, these
  walls carry no vertical load, so F_caps + F_sides + F_trapdoor = W at equilibrium.
* Wall stiffness = particle stiffness (kn_w = kn, ks_w = ks, combined in series as for a partner disk);
  friction of caps, pile sides and trapdoor = the fill's mu (0.7, rough base), planes mu = 0.
  Where the trapdoor meets a cap at y = 0 a disk straddling the joint touches both walls; its load is
  then shared between them (the sum is unaffected).

Procedure (:func:`trapdoor_test`):

1. sample: the study's improved multilayer compaction in lifts of 100 mm
   (:func:`pembjax.samples.multilayer_compaction`, g = 0, mu = 0), or a sample passed in (``sample=``,
   e.g. a radius expansion for fast tests);
2. gravity on (9.81 m/s^2), mu = 0.7, local damping 0.7, Table 1 stiffness, rho = 7600 kg/m^3,
   dt = 2.1e-5 s; cycled until the wall reactions balance the weight, |sum F_y - W| / W < ``eq_tol``,
   and the largest disk speed is below ``v_tol``;
3. unit weight: slope of the vertical stress sigma_zz (eq. 6, :func:`pembjax.dem.observables.region_stress`
   over horizontal bands of the full cell width, compression positive) against depth, fitted by least
   squares; also the mean W / (s h_mean);
4. trapdoor lowered at ``speed`` [m/s] (default from a target inertial number, below) to ``delta_max``;
   every ``observe_every`` steps the vertical forces on the piles (caps + pile sides) and on the trapdoor
   are recorded: E(delta) = F_p / W (eq. 5), pile stress F_p / b and trapdoor (soil) stress
   F_t / (s - b);
5. displacement field since the start of lowering, binned on a grid (:func:`displacement_field`).

Quasi-static checks (both reported):

* the inertial number of the lowering, I = (v / h) d_mean / sqrt(gamma h / rho) (v the trapdoor speed,
  gamma the measured unit weight);
* the free-fall lag L = v^2 / (2 (1 - alpha) g): with local damping alpha a disk released from rest
  accelerates at (1 - alpha) g at most, so it trails a trapdoor that starts at speed v by up to L. I is
  built on the overburden pressure, which vanishes at the trapdoor once it unloads, so L is the stricter
  condition near the door (at h = 0.4 m, I = 1e-3 means v = 0.18 m/s and L = 5.5 mm).

The default speed is the smaller of the speed for I = ``inertial_number_target`` (1e-4) and the speed
for L = ``lag_fraction`` x delta_max (0.01). The study's 1 mm/s gives I ~ 5e-6 at h = 0.4 m but 46,000
steps per mm.

Geostatic state and friction (measured, 80 mm x 60 mm radius-expansion sample, 350 disks): with
gravity and mu = 0.7 switched on together (the default, the issue's procedure) E(0) came out 0.290 for
b/s = 0.25 and 0.531 for b/s = 0.5 (and 0.395 for b/s = 0.3125 on the 320 x 400 mm cell): friction
mobilised while the fill settles under its weight locks in some arching, with base shear (4.5 % of W on
one cap) and lateral stress ratio ~0.75. Settling under gravity with mu = 0 first and then switching
the friction on (``settle_frictionless=True``) gave 0.241 and 0.478 on the same sample (the friction
then changes nothing: 2,000 more steps), at the price of 42,000-77,000 settling steps instead of
3,000-6,000.

Measured runs (2 loaded CPU cores, float64, default friction-on settling; door held to equilibrium
after each stage):

* s = 160, b = 50, h = 200 mm, multilayer sample (2 lifts), 2,362 disks, delta 8.6 mm in 5 stages at
  6.6 mm/s (I = 1.0e-4): unit weight 59.6 kN/m^3 (slope; W / s h: 62.0), E 0.340 -> 0.669 (1.7 mm)
  -> 0.677 (8.6 mm); while moving the walls carried only 0.75-0.83 W; 620 s in all.
* s = 320, b = 100, h = 400 mm (case 1A), radius-expansion sample, 9,483 disks, 17.25 mm in 5 stages at
  31.8 mm/s (I = 1.6e-4): unit weight 60.7 kN/m^3 (slope; W / s h: 61.2; study 64.33), E 0.395 ->
  0.617 (3.4 mm) -> 0.649 (6.9 mm) -> 0.524 (17.25 mm); pile stress 30.8 -> 40.9 kPa, soil 21.5 ->
  16.9 kPa; external surface found, theta 69.7 deg, k = 0.79 along it; 1,504 s in all.

Analysis after lowering:

6. zones and failure surfaces from the settlement normalised by delta, relative to the fill over the pile
   centre line (:func:`failure_surfaces`: stable < 0.1, active >= 0.9, transition between; external
   surface = stable/transition boundary, present when a stable zone spans the cell above the moving
   zone; straight fit O-B and its inclination theta; the boundary's outward reach over the pile cap,
   summary key ``external_outward_reach``);
7. stress fields from measurement circles (eq. 6, :func:`stress_field`, before and after lowering) and
   k = sigma_xx / sigma_zz around the external surface (:func:`k_along`).
These criteria are this module's (the study shows its zones in figures only); the thresholds are
parameters.

Long runs: ``trapdoor_test(..., checkpoint_dir=...)`` saves the sample, the settling and every lowering
stage and hold periodically (notes above :func:`settle`); a run killed at any point and started again
with the same folder continues from the last save and returns bit-for-bit the uninterrupted result
(tests/test_trapdoor_resume.py SIGKILLs a run to check it). ``pembjax trapdoor-grid`` keeps one such
folder per case.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from dataclasses import dataclass, field
from typing import Optional

import jax.numpy as jnp
import numpy as np

from pembjax import checkpoints, dem
from pembjax.dem import observables
from pembjax.study import DAMPING, DELTA_MAX_1A, DENSITY, DT, GRAVITY, KN, KS, MU, PILE_WIDTH

logger = logging.getLogger("pembjax.scenes.trapdoor")

CAP_LEFT, CAP_RIGHT, TRAPDOOR, SIDE_LEFT, SIDE_RIGHT, SYM_LEFT, SYM_RIGHT = range(7)
PILE_WALLS = (CAP_LEFT, CAP_RIGHT, SIDE_LEFT, SIDE_RIGHT)



def validate(s, b, h, delta_max=DELTA_MAX_1A, speed=None):
    """Raise ValueError naming the first bad parameter (SI units)."""
    for name, v in (("s", s), ("b", b), ("h", h), ("delta_max", delta_max)):
        try:
            ok = np.isfinite(float(v)) and float(v) > 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError(f"{name} must be a finite number > 0 m; got {v!r}")
    if not b < s:
        raise ValueError(f"b must be < s (pile cap narrower than the spacing); got b = {b!r}, s = {s!r}")
    if speed is not None and not (np.isfinite(float(speed)) and float(speed) > 0):
        raise ValueError(f"speed must be a finite number > 0 m/s; got {speed!r}")


def trapdoor_sample(s, h, *, method="multilayer", lift=0.1, seed=0, **kw):
    """Embankment sample of width ``s`` and height ``h`` [m]: ``(positions, radii, info)``.

    method: "multilayer" (the study's improved multilayer compaction in lifts of ``lift``, default 0.1 m)
    or "radius_expansion" (one closed box, faster; for tests and quick looks). Both with g = 0, mu = 0.
    """
    from pembjax.samples import multilayer_compaction, radius_expansion
    if method == "multilayer":
        return multilayer_compaction(s, h, lift, seed=seed, **kw)
    if method == "radius_expansion":
        return radius_expansion(s, h, seed=seed, **kw)
    raise ValueError(f"method must be 'multilayer' or 'radius_expansion'; got {method!r}")


def build_trapdoor(pos, radii, s, b, *, delta_max=DELTA_MAX_1A, kn=KN, ks=KS, mu=MU, density=DENSITY,
                   damping=DAMPING, dt=DT, gravity=GRAVITY, dtype="float64"):
    """Build ``(config, state, params)`` of the unit cell (walls as in the module docstring).

    The trapdoor is a VELOCITY wall at rest (``params.wall_velocity`` zero); set its velocity to lower it.
    """
    pos = np.asarray(pos, float)
    radii = np.asarray(radii, float)
    top = float(np.max(pos[:, 1] + radii)) + float(radii.max())
    g = float(radii.min())
    depth = float(delta_max) + 4.0 * float(radii.max())
    sc = dem.Scene(pos, radii, density=density)
    sc.add_wall((0.0, 0.0), (0.5 * b, 0.0), kind="segment", name="cap_left")
    sc.add_wall((s - 0.5 * b, 0.0), (s, 0.0), kind="segment", name="cap_right")
    sc.add_wall((0.5 * b, 0.0), (s - 0.5 * b, 0.0), kind="segment", mode="velocity", name="trapdoor")
    sc.add_wall((0.5 * b, -g), (0.5 * b, -depth), kind="segment", name="pile_side_left")
    sc.add_wall((s - 0.5 * b, -depth), (s - 0.5 * b, -g), kind="segment", name="pile_side_right")
    sc.add_wall((0.0, top), (0.0, 0.0), kind="plane", mu=0.0, name="symmetry_left")
    sc.add_wall((s, 0.0), (s, top), kind="plane", mu=0.0, name="symmetry_right")
    cell = 2 * float(radii.max()) + 0.5 * float(np.mean(radii))
    box = (-cell, s + cell, -depth - cell, top + cell)
    return sc.build(kn=kn, ks=ks, mu=mu, damping=damping, gravity=(0.0, -gravity), dt=dt, box=box,
                    dtype=dtype, max_overlap=0.5)


def _observe(state):
    fy = -state.wall_force[:, 1]                     # upward support from each wall [N/m]
    v2 = jnp.sum(state.vel * state.vel, axis=1)
    return dict(pile=sum(fy[w] for w in PILE_WALLS), trapdoor=fy[TRAPDOOR], total=jnp.sum(fy),
                door_y=state.wall_p0[TRAPDOOR, 1], vmax=jnp.sqrt(jnp.max(v2)))


# ------------------------------------------------------------------ checkpoints
#
# A run with ``checkpoint_dir`` keeps in that folder: ``case.json`` (the parameters that determine the
# trajectory; a folder of another run is refused), ``sample_lifts.npz`` (the multilayer compaction after
# each finished lift, so a kill during compaction loses one lift at most), ``sample.npz`` (positions,
# radii, sample info),
# ``settle.npz`` (and ``settle_frictionless.npz``): the settling loop (state + loop counters, saved every
# ``checkpoint_every`` chunks and when settled), and per lowering stage k ``lower_k.npz`` (the runner's own
# checkpoint of the moving door: state + records, every ``checkpoint_every`` chunks and at the end) and
# ``hold_k.npz`` (the hold's settling loop). Every file is a :mod:`pembjax.store` file: written atomically
# (temporary file + rename), so a run killed at any point finds complete files only, with a checksum and
# the key of what produced it (case.json and sample.npz: the case's parameters; the settling loops and
# the lowering stages: Config, every Params value, the phase's initial state and its loop settings). A
# file of another key is refused (ValueError); a damaged one (truncated, bit-flipped, foreign) is
# recomputed with a StoreWarning -- its phase runs again, to the same bits. A rerun re-executes the pipeline: every phase whose
# file says it finished returns the saved state without stepping, an unfinished one continues from its
# last save with the same chunk schedule, so the trajectory -- and every number derived from it -- is
# bit-for-bit that of an uninterrupted run (tests/test_trapdoor_resume.py kills a run to check it).

CASE_VERSION = 1


def _open_checkpoint_dir(folder, case):
    """Create ``folder`` (or check that it belongs to ``case``, a JSON-ready dict); returns its path
    (:func:`pembjax.checkpoints.open_case_folder`)."""
    return checkpoints.open_case_folder(folder, dict(kind="pembjax.scenes.trapdoor.case", version=CASE_VERSION,
                                                     case=case))


def _sample_key(case):
    return dict(kind="pembjax.scenes.trapdoor.sample", version=CASE_VERSION, case=case)


def weight(state, params):
    """Total weight W [N per m of thickness]."""
    return float(np.sum(np.asarray(state.mass))) * float(-np.asarray(params.gravity)[1])


def settle(config, state, params, *, eq_tol=1e-4, v_tol=1e-4, max_steps=200_000, chunk=1000,
           min_steps=2000, progress=False, checkpoint=None, checkpoint_every=10):
    """Cycle (trapdoor at rest) until |sum F_y - W| / W < eq_tol and max speed < v_tol.

    Returns ``(config, state, info)``; raises RuntimeError if not reached within ``max_steps``.
    Residual velocities are zeroed at the end (a sample at rest).

    checkpoint: path of an ``.npz`` saved every ``checkpoint_every`` chunks and when settled; if it exists
    the loop continues from it (bit-for-bit the uninterrupted loop), or returns its settled state at once.
    ``info["resumed"]`` says whether it did; ``info["wall_time_s"]`` includes the time before the resume,
    ``info["resumed_wall_time_s"]``.
    """
    W = weight(state, params)
    params = params.replace(wall_velocity=jnp.zeros_like(params.wall_velocity))
    done, imb, vmax, spent, resumed = 0, np.inf, np.inf, 0.0, False
    t0 = time.perf_counter()
    key = None
    if checkpoint:
        key = checkpoints.loop_key(config, state, params, kind="pembjax.scenes.trapdoor.settle", eq_tol=eq_tol, v_tol=v_tol, max_steps=max_steps, chunk=chunk,
                        min_steps=min_steps)
        found = checkpoints.load_loop(checkpoint, key)
    if checkpoint and found is not None:
        config, state, loop = found
        done, imb, vmax, spent, resumed = int(loop["done"]), loop["imb"], loop["vmax"], loop["spent"], True
        if loop["finished"]:
            return config, state, dict(steps=done, imbalance=imb, vmax=vmax, wall_time_s=spent,
                                       resumed=True, resumed_wall_time_s=spent)
    prior = spent
    n_chunks = 0
    while done < max_steps:
        res = dem.run(config, state, params, chunk, chunk=chunk, observe=_observe, label="trapdoor:settle")
        config, state = res.config, res.state
        done += chunk
        n_chunks += 1
        imb = abs(float(res.records["total"][-1]) - W) / W
        vmax = float(res.records["vmax"][-1])
        if progress:
            logger.info("[trapdoor] settle step %d: |sum F_y - W| / W = %.3g, v_max = %.3g m/s", done, imb, vmax)
        if done >= min_steps and imb < eq_tol and vmax < v_tol:
            break
        if checkpoint and n_chunks % max(1, int(checkpoint_every)) == 0:
            checkpoints.save_loop(checkpoint, key, config, state, done=done, imb=imb, vmax=vmax,
                       spent=spent + time.perf_counter() - t0, finished=0)
    else:
        raise RuntimeError(f"the embankment did not reach equilibrium in {max_steps} steps "
                           f"(|sum F_y - W| / W = {imb:.3g}, v_max = {vmax:.3g} m/s); raise max_steps")
    state = state.replace(vel=jnp.zeros_like(state.vel), omega=jnp.zeros_like(state.omega))
    spent += time.perf_counter() - t0
    if checkpoint:
        checkpoints.save_loop(checkpoint, key, config, state, done=done, imb=imb, vmax=vmax, spent=spent, finished=1)
    return config, state, dict(steps=done, imbalance=imb, vmax=vmax, wall_time_s=spent, resumed=resumed,
                               resumed_wall_time_s=prior)


def surface_height(pos, radii, s, n_columns=None):
    """Mean height [m] of the free surface: the top of the highest disk in columns of width 2 d_max."""
    pos, radii = np.asarray(pos), np.asarray(radii)
    w = 4.0 * float(radii.max())
    n = n_columns or max(1, int(s // w))
    edges = np.linspace(0.0, s, n + 1)
    tops = [float(np.max((pos[:, 1] + radii)[(pos[:, 0] >= a) & (pos[:, 0] < c)], initial=0.0))
            for a, c in zip(edges[:-1], edges[1:])]
    return float(np.mean(tops))


def stress_depth(config, state, params, s, *, band=None):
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


def unit_weight_from_slope(y, sigma_zz):
    """Unit weight [N/m^3] = -d sigma_zz / d y by least squares (needs >= 2 bands)."""
    if len(y) < 2:
        raise ValueError("need at least two stress bands to fit a unit weight (embankment too thin)")
    slope, _ = np.polyfit(np.asarray(y), np.asarray(sigma_zz), 1)
    return float(-slope)


def inertial_number(speed, h, d_mean, unit_weight, density=DENSITY):
    """I = (v / h) d / sqrt(gamma h / rho) (quasi-static for I << 1e-3)."""
    return float(speed / h * d_mean / np.sqrt(unit_weight * h / density))


def free_fall_lag(speed, damping=DAMPING, gravity=GRAVITY):
    """L = v^2 / (2 (1 - alpha) g) [m]: how far a disk released from rest trails a door moving at v."""
    return float(speed ** 2 / (2.0 * (1.0 - damping) * gravity))


def speed_for_lag(lag, damping=DAMPING, gravity=GRAVITY):
    """Speed [m/s] whose free-fall lag is ``lag`` [m]."""
    return float(np.sqrt(2.0 * (1.0 - damping) * gravity * lag))


def speed_for_inertial_number(I, h, d_mean, unit_weight, density=DENSITY):
    """Trapdoor speed [m/s] that gives the inertial number ``I``."""
    return float(I * h * np.sqrt(unit_weight * h / density) / d_mean)


def lower_trapdoor(config, state, params, delta_max, speed, *, n_records=50, stages=1, hold=True,
                   eq_tol=1e-4, v_tol=1e-4, max_hold_steps=200_000, chunk=None, progress=False,
                   checkpoint_dir=None, checkpoint_every=10):
    """Lower the trapdoor at ``speed`` [m/s] by ``delta_max`` [m] in ``stages`` equal stages.

    Within a stage the forces are recorded ``n_records // stages`` times while the door moves (the step
    count is rounded up to a multiple of that and the speed adjusted down so that the door ends exactly
    on the stage's displacement). With ``hold`` the door then stops and the fill is cycled to equilibrium
    (:func:`settle` criteria) and an *equilibrium* record is taken.

    Why hold: with local damping a moving mass is partly carried by the damping forces (a disk moving
    down is accelerated by (1 - alpha) F and decelerated by (1 + alpha) F, so its contacts carry less
    than its weight on average); the records taken while the door moves show it as a total support
    ``total / W < 1``, which shrinks with the speed (measured on an 80 mm cell, 0.5 mm of travel:
    0.68 at 10 mm/s, 0.89 at 3 mm/s, 0.96 at 1 mm/s). The equilibrium records have total = W.

    Returns ``(config, state, moving, held, info)``: ``moving`` and ``held`` are dicts of arrays
    (delta [m], pile, trapdoor, total [N/m], step); ``moving`` starts with the state before lowering;
    ``held`` is empty without ``hold``.

    checkpoint_dir: folder for ``lower_k.npz`` (the runner's checkpoint of stage k's motion, every
    ``checkpoint_every`` chunks and at its end) and ``hold_k.npz`` (the hold, see :func:`settle`); with
    the files of an interrupted call, the call continues where it stopped and returns bit-for-bit the
    uninterrupted result (``info["resumed_stages"]``: stages found (partly) done).
    """
    if int(stages) < 1:
        raise ValueError(f"stages must be >= 1; got {stages!r}")
    dt = float(params.dt)
    d_stage = delta_max / stages
    n_rec = max(1, int(n_records) // int(stages))
    n = int(np.ceil(d_stage / (speed * dt)))
    every = max(1, -(-n // n_rec))
    n = every * n_rec
    v = d_stage / (n * dt)
    if chunk is None:
        chunk = every * max(1, 2000 // every)
    wv = np.zeros((config.n_walls, 2))
    wv[TRAPDOOR, 1] = -v
    p_move = params.replace(wall_velocity=jnp.asarray(wv, params.dt.dtype))
    step0 = int(state.step)
    rec0 = {k: np.asarray(x)[None] for k, x in _observe(state).items()}
    rec0["step"] = np.array([0])
    y0 = float(rec0["door_y"][0])
    moving, held = [rec0], []
    t0 = time.perf_counter()
    hold_steps = 0
    resumed = []
    credited = 0.0          # wall time of the parts taken from checkpoints [s]
    ck = (lambda name: os.path.join(checkpoint_dir, name)) if checkpoint_dir else (lambda name: None)
    if checkpoint_dir:
        os.makedirs(checkpoint_dir, exist_ok=True)
    for k in range(int(stages)):
        path = ck(f"lower_{k}.npz")
        res = dem.run(config, state, p_move, n, chunk=chunk, observe=_observe, observe_every=every,
                      progress=progress, label=f"trapdoor:lower {k + 1}/{stages}", checkpoint=path,
                      checkpoint_every=checkpoint_every)
        config, state = res.config, res.state
        credited += res.resumed_wall_time_s
        if res.resumed:
            resumed.append(k)
        r = {key: np.asarray(res.records[key]) for key in rec0 if key != "step"}
        r["step"] = np.asarray(res.records["step"]) - step0
        moving.append(r)
        if hold:
            config, state, eq = settle(config, state, params, eq_tol=eq_tol, v_tol=v_tol,
                                       max_steps=max_hold_steps, min_steps=1000, progress=progress,
                                       checkpoint=ck(f"hold_{k}.npz"), checkpoint_every=checkpoint_every)
            hold_steps += eq["steps"]
            credited += eq.get("resumed_wall_time_s", 0.0)
            h = {key: np.asarray(x)[None] for key, x in _observe(state).items()}
            h["step"] = np.array([int(state.step) - step0])
            held.append(h)
    wall = time.perf_counter() - t0 + credited
    cat = lambda recs: ({key: np.concatenate([r[key] for r in recs]) for key in recs[0]} if recs else {})  # noqa: E731
    moving, held = cat(moving), cat(held)
    for rec in (moving, held):
        if rec:
            rec["delta"] = y0 - rec["door_y"]
    state = state.replace(wall_vel=jnp.zeros_like(state.wall_vel))
    return config, state, moving, held, dict(steps=n * stages, hold_steps=hold_steps, speed=v,
                                             observe_every=every, wall_time_s=wall,
                                             resumed_stages=resumed, resumed_wall_time_s=credited)


def displacement_field(pos0, pos1, s, top, cell=0.01):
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
    ok = np.ones(len(pos0), bool)
    u = pos1 - pos0
    cnt = np.zeros((ny, nx))
    sx = np.zeros((ny, nx))
    sy = np.zeros((ny, nx))
    np.add.at(cnt, (iy[ok], ix[ok]), 1.0)
    np.add.at(sx, (iy[ok], ix[ok]), u[ok, 0])
    np.add.at(sy, (iy[ok], ix[ok]), u[ok, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        ux = np.where(cnt > 0, sx / cnt, np.nan)
        uy = np.where(cnt > 0, sy / cnt, np.nan)
    return dict(x=(np.arange(nx) + 0.5) * s / nx, y=(np.arange(ny) + 0.5) * top / ny, ux=ux, uy=uy,
                count=cnt)


def particle_stress_moments(config, state, params):
    """Per-particle stress moment M_p = sum_c (x_c - x_p) (x) F_c [N m] (N, 2, 2), host numpy.

    The same sum as :func:`pembjax.dem.observables.region_stress` (eq. 6, particle-particle contacts
    only, lever arm = radius along the contact normal, compression negative) before it is summed over
    a region: sigma(region) = sum_{p in region} M_p / area. Computed once, it gives any number of
    measurement circles at the cost of a masked sum.
    """
    return np.asarray(observables.stress_moments(config, state, params))


def circle_stresses(moments, pos, radii, centres, radius, walls_clear=None):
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


def stress_field(config, state, params, s, top, *, radius=None, spacing=None):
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
        return dict(x=xs, y=ys, sxx=np.zeros((len(ys), len(xs))), szz=np.zeros((len(ys), len(xs))),
                    k=np.zeros((len(ys), len(xs))), radius=R)
    X, Y = np.meshgrid(xs, ys)
    sig = circle_stresses(m, pos, r, np.c_[X.ravel(), Y.ravel()], R).reshape(len(ys), len(xs), 2, 2)
    sxx, szz = -sig[..., 0, 0], -sig[..., 1, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(szz > 0, sxx / szz, np.nan)
    return dict(x=xs, y=ys, sxx=sxx, szz=szz, k=k, radius=R)


def failure_surfaces(disp, s, b, delta, *, f_external=0.1, f_internal=0.9, reference="pile_column"):
    """Zones and failure surfaces from the binned displacement field (criterion documented here).

    w = -u_y / delta, the settlement normalised by the trapdoor displacement, mirror-averaged about the
    trapdoor's centre line (the cell is symmetric). With ``reference="absolute"`` the zone measure is w
    itself; with ``reference="pile_column"`` (default) it is the settlement relative to the fill over the
    pile centre line at the same height, w_rel = (w - w_0(y)) / (1 - w_0(y)) (w_0: the first column of
    cells, x ~ 0): a block that settles uniformly over the whole cell (above a plane of equal settlement)
    counts as stable. Why: measured on s = 160 mm, b = 50 mm, h = 200 mm after 8.6 mm, the upper
    ~80 mm settle uniformly by 0.42-0.46 delta, over the piles too (the fill over the caps spreads towards
    the door), so absolute thresholds see no stable zone at all. *Active* zone: measure >= ``f_internal``
    (moves with the door); *stable*: measure < ``f_external``; *transition*: in between. In every row of
    cells, scanning the left half from the pile centre line (x = 0) towards the trapdoor centre
    (x = s/2):

    * external surface point = the first x where w >= f_external (boundary stable / transition, the
      study's curve OB), internal surface point = the first x where w >= f_internal (curve OA);
    * the external surface is taken to exist when the moving zone is closed from above inside the
      embankment: a row lies above the lowest moving row in which w < f_external across the whole cell
      (a stable zone spans the cell: the outer surface turns back towards the centre line, as over a
      complete arch); when the settlement reaches the surface (h small against s - b) there is none;
    * its straight fit shares the start point O = (b/2, 0) (pile edge) and the end point B = the point of
      the external boundary farthest over the pile (smallest x; the top-most of equals); the inclination
      theta is the angle of O-B with the horizontal, in degrees (90 = vertical; B outward over the pile
      cap for theta < 90 on the pile side).

    * a second, geometric measure follows the study's own description (the failure surface "no more
      extends vertically along the edge of the trapdoor but extends beyond the trapdoor"): the outward
      reach, b/2 - min x over the external boundary points of all rows [m], how far the stable /
      transition boundary (curve OB) gets over the pile cap beyond the trapdoor edge (<= 0: it stays over
      the door). It is quantised by the cell width and does not decide ``external_exists``.

    Returns dict(zone (ny, nx) ints 0 stable / 1 transition / 2 active on the full grid, w (the zone
    measure, mirror-averaged), external
    (list of (x, y) points, left half), internal (same), external_exists (bool), theta_deg (float or
    None), point_b ((x, y) or None), rows_stable (bool per row), outward_reach (m, or None when no cell
    reaches f_external)).
    """
    x, y = np.asarray(disp["x"]), np.asarray(disp["y"])
    w = -np.asarray(disp["uy"]) / delta
    wm = 0.5 * (w + w[:, ::-1])                       # mirror about x = s/2 (cell centres are symmetric)
    if reference == "pile_column":
        w0 = np.nan_to_num(wm[:, :1], nan=0.0)
        wm = (wm - w0) / np.maximum(1.0 - w0, 1e-12)
    elif reference != "absolute":
        raise ValueError(f"reference must be 'pile_column' or 'absolute'; got {reference!r}")
    zone = np.where(np.isnan(wm), -1, np.where(wm >= f_internal, 2, np.where(wm >= f_external, 1, 0)))
    half = x <= 0.5 * s
    xh = x[half]
    ext, intl = [], []
    moving_rows = np.array([np.nanmax(wm[j, half]) >= f_external if np.any(np.isfinite(wm[j, half]))
                            else False for j in range(len(y))])
    stable_rows = np.array([np.all(np.nan_to_num(wm[j], nan=0.0) < f_external) for j in range(len(y))])
    for j in range(len(y)):
        row = np.nan_to_num(wm[j, half], nan=0.0)
        ie = np.flatnonzero(row >= f_external)
        if ie.size:
            ext.append((float(xh[ie[0]]), float(y[j])))
        ii = np.flatnonzero(row >= f_internal)
        if ii.size:
            intl.append((float(xh[ii[0]]), float(y[j])))
    exists = False
    if moving_rows.any():
        j0 = int(np.flatnonzero(moving_rows)[0])
        exists = bool(np.any(stable_rows[j0 + 1:]))
    theta, pb = None, None
    if exists:
        # the external boundary below the first fully stable row above the moving zone
        j_stop = j0 + 1 + int(np.flatnonzero(stable_rows[j0 + 1:])[0])
        pts = [p for p in ext if p[1] < y[j_stop]]
        if pts:
            xmin = min(p[0] for p in pts)
            pb = max((p for p in pts if p[0] == xmin), key=lambda p: p[1])
            dx = 0.5 * b - pb[0]
            theta = float(np.degrees(np.arctan2(pb[1], dx)))
    return dict(zone=zone, w=wm, external=ext, internal=intl, external_exists=exists, theta_deg=theta,
                point_b=pb, rows_stable=stable_rows, outward_reach=outward_reach(ext, b))


def outward_reach(external, b):
    """b/2 - min x [m] of the external boundary points ((x, y) pairs), or None without points."""
    xs = [float(p[0]) for p in external]
    return float(0.5 * b - min(xs)) if xs else None


def k_along(config, state, params, points, s, top, radius=None):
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


@dataclass
class TrapdoorResult:
    """Outcome of :func:`trapdoor_test` (SI units: m, N per m of thickness, Pa, N/m^3, s)."""
    s: float
    b: float
    h: float
    n_particles: int
    weight: float                      # W [N/m]
    surface: float                     # mean surface height after settling [m]
    porosity: float                    # interior porosity after settling
    unit_weight: float                 # from the sigma_zz - depth slope [N/m^3]
    unit_weight_mean: float            # W / (s * surface) [N/m^3]
    equilibrium_imbalance: float       # |sum F_y - W| / W after settling
    stress_y: np.ndarray               # band centres [m]
    stress_zz: np.ndarray              # sigma_zz per band [Pa]
    stress_xx: np.ndarray              # sigma_xx per band [Pa]
    speed: float                       # trapdoor speed [m/s]
    inertial_number: float
    free_fall_lag: float               # v^2 / (2 (1 - alpha) g) [m]
    # records while the door moves (first entry: before lowering)
    delta: np.ndarray                  # trapdoor displacement per record [m]
    pile_force: np.ndarray             # F_p [N/m]
    trapdoor_force: np.ndarray         # F_t [N/m]
    efficacy: np.ndarray               # E = F_p / W
    pile_stress: np.ndarray            # F_p / b [Pa]
    soil_stress: np.ndarray            # F_t / (s - b) [Pa]
    support: np.ndarray                # (F_p + F_t) / W (< 1 while damping carries moving fill)
    # equilibrium records after each stage (door held; first entry: before lowering)
    held_delta: np.ndarray
    held_efficacy: np.ndarray
    held_pile_stress: np.ndarray
    held_soil_stress: np.ndarray
    held_support: np.ndarray
    positions_start: np.ndarray        # (N, 2) at the start of lowering
    positions_end: np.ndarray          # (N, 2) at delta_max
    radii: np.ndarray
    displacement: dict                 # :func:`displacement_field` at delta_max
    surfaces: dict                     # :func:`failure_surfaces` of the final displacement field
    external_failure_surface: bool
    theta_deg: Optional[float]         # inclination of the straight external surface [deg]
    k_external: Optional[float]        # sigma_xx / sigma_zz around the external surface (final state)
    field_initial: dict                # :func:`stress_field` before lowering
    field_final: dict                  # :func:`stress_field` at delta_max
    steps: dict = field(default_factory=dict)
    wall_time_s: dict = field(default_factory=dict)
    sample_info: dict = field(default_factory=dict)
    config: object = None              # final DEM Config, State and Params (for further analysis)
    state: object = None
    params: object = None
    checkpoint: dict = field(default_factory=dict)  # dir, resumed (phases found saved) when checkpointed

    @property
    def area_ratio(self):
        return self.b / self.s

    @property
    def h_exceeds_clear_span(self):
        """h > s - b: where the study finds external failure surfaces (nominal h; h = s - b within 1e-9
        relative, e.g. 0.04 vs 0.06 - 0.02 in binary floating point, counts as not greater)."""
        return bool(self.h > (self.s - self.b) * (1.0 + 1e-9))

    @property
    def external_matches_study(self):
        """Whether the DEM's external surface yes/no agrees with the study's rule (surface iff h > s - b)."""
        return bool(self.external_failure_surface == self.h_exceeds_clear_span)

    @property
    def final(self):
        """(E, pile stress, soil stress) at delta_max: held equilibrium if there is one, else moving."""
        if len(self.held_delta) > 1:
            return (float(self.held_efficacy[-1]), float(self.held_pile_stress[-1]),
                    float(self.held_soil_stress[-1]))
        return float(self.efficacy[-1]), float(self.pile_stress[-1]), float(self.soil_stress[-1])

    def summary(self):
        """JSON-ready dict of the scalar results and the E(delta) curves (no per-particle arrays).

        ``efficacy`` is E at delta_max at equilibrium (door held) when the run held, else while moving.
        """
        E, pp, ps = self.final
        return dict(
            s=self.s, b=self.b, h=self.h, n_particles=self.n_particles, delta_max=float(self.delta[-1]),
            efficacy=E, efficacy_moving=float(self.efficacy[-1]), efficacy_initial=float(self.efficacy[0]),
            external_failure_surface=self.external_failure_surface, theta_deg=self.theta_deg,
            k_external=self.k_external, h_gt_s_minus_b=self.h_exceeds_clear_span,
            external_matches_study=self.external_matches_study,
            external_outward_reach=self.surfaces.get("outward_reach"),
            k_initial_mean=_nanmean_or_none(self.field_initial["k"]),
            k_final_mean=_nanmean_or_none(self.field_final["k"]),
            support_moving_min=float(np.min(self.support)), support_moving_final=float(self.support[-1]),
            area_ratio=self.area_ratio, unit_weight=self.unit_weight, unit_weight_mean=self.unit_weight_mean,
            weight=self.weight, surface=self.surface, porosity=self.porosity,
            equilibrium_imbalance=self.equilibrium_imbalance, speed=self.speed,
            inertial_number=self.inertial_number, free_fall_lag=self.free_fall_lag,
            pile_stress_initial=float(self.pile_stress[0]), pile_stress_final=pp,
            soil_stress_initial=float(self.soil_stress[0]), soil_stress_final=ps,
            curve=dict(delta=self.delta.tolist(), efficacy=self.efficacy.tolist(),
                       support=self.support.tolist(), pile_force=self.pile_force.tolist(),
                       trapdoor_force=self.trapdoor_force.tolist()),
            held=dict(delta=self.held_delta.tolist(), efficacy=self.held_efficacy.tolist(),
                      support=self.held_support.tolist(), pile_stress=self.held_pile_stress.tolist(),
                      soil_stress=self.held_soil_stress.tolist()),
            steps=self.steps, wall_time_s=self.wall_time_s)


def trapdoor_test(s=0.32, h=0.4, b=PILE_WIDTH, *, delta_max=DELTA_MAX_1A, speed=None, inertial_number_target=1e-4,
                  lag_fraction=0.01, stages=10, hold=True, hold_tol=1e-3, hold_v_tol=1e-3,
                  settle_frictionless=False,
                  sample=None, sample_method="multilayer", seed=0, n_records=50, eq_tol=1e-4, v_tol=1e-4,
                  max_settle_steps=200_000, grid_cell=None, kn=KN, ks=KS, mu=MU, density=DENSITY,
                  damping=DAMPING, dt=DT, f_external=0.1, f_internal=0.9, reference="pile_column",
                  progress=False,
                  sample_kwargs=None, checkpoint_dir=None, checkpoint_every=10) -> TrapdoorResult:
    """Build, settle and run a trapdoor test of the unit cell ``s x h`` with pile caps ``b`` [m].

    sample: optional ``(positions, radii)`` occupying [0, s] x [0, ~h] (e.g. from
    :func:`trapdoor_sample`); else one is made with ``sample_method`` ("multilayer", lifts of 0.1 m,
    or "radius_expansion"). speed [m/s]: trapdoor speed; default: the smaller of the speed giving
    ``inertial_number_target`` (with the measured unit weight) and the speed whose free-fall lag is
    ``lag_fraction`` x delta_max (see the module docstring). stages, hold: the door is lowered in
    ``stages`` equal stages and, with ``hold``, stopped after each and the fill cycled to equilibrium
    (see :func:`lower_trapdoor`; the equilibrium E is the reported one) until
    |sum F_y - W| / W < ``hold_tol`` and the largest speed is below ``hold_v_tol`` [m/s] (the initial
    settling uses the stricter ``eq_tol`` / ``v_tol``). settle_frictionless: settle under gravity with
    mu = 0 (fill and walls) first, then switch the friction on and settle again (see the module
    docstring). f_external, f_internal, reference: zone
    thresholds and reference of :func:`failure_surfaces`. Returns a
    :class:`TrapdoorResult`.

    checkpoint_dir: folder that makes the run resumable (see the checkpoint notes above
    :func:`settle`): the sample, the settling and every lowering stage are saved there (every
    ``checkpoint_every`` runner chunks of 1,000-2,000 steps and at each phase's end); calling again with
    the same folder and parameters after an interruption continues from the last save and returns
    bit-for-bit the result of an uninterrupted run (a finished folder returns it without stepping).
    A folder written with other parameters is refused (ValueError). The analysis thresholds
    (``f_external``, ``f_internal``, ``reference``, ``grid_cell``) are not part of the checkpoint.
    """
    validate(s, b, h, delta_max, speed)
    for name, v in (("inertial_number_target", inertial_number_target), ("lag_fraction", lag_fraction)):
        if not (np.isfinite(float(v)) and float(v) > 0):
            raise ValueError(f"{name} must be > 0; got {v!r}")
    if int(n_records) < 1:
        raise ValueError(f"n_records must be >= 1; got {n_records!r}")
    t0 = time.perf_counter()
    times = {}
    ckinfo = {}
    ck = lambda name: None  # noqa: E731
    if checkpoint_dir:
        case = dict(s=float(s), b=float(b), h=float(h), delta_max=float(delta_max),
                    speed=None if speed is None else float(speed),
                    inertial_number_target=float(inertial_number_target), lag_fraction=float(lag_fraction),
                    stages=int(stages), hold=bool(hold), hold_tol=float(hold_tol), hold_v_tol=float(hold_v_tol),
                    settle_frictionless=bool(settle_frictionless), n_records=int(n_records),
                    eq_tol=float(eq_tol), v_tol=float(v_tol), max_settle_steps=int(max_settle_steps),
                    kn=float(kn), ks=float(ks), mu=float(mu), density=float(density), damping=float(damping),
                    dt=float(dt), x64=bool(jnp.zeros(()).dtype == jnp.float64),
                    sample=(dict(method=sample_method, seed=int(seed), kwargs=sample_kwargs or {})
                            if sample is None else dict(given=checkpoints.fingerprint_arrays(*sample))))
        case = json.loads(json.dumps(case, default=float))
        _open_checkpoint_dir(checkpoint_dir, case)
        ck = lambda name: os.path.join(checkpoint_dir, name)  # noqa: E731
        ckinfo = dict(dir=str(checkpoint_dir), resumed=[])
    credited = 0.0          # wall time [s] of the phases (or parts) taken from the checkpoint folder
    sample_path = ck("sample.npz")
    stored_sample = (checkpoints.load_sample(sample_path, _sample_key(case), what="checkpoint")
                     if sample_path else None)
    sample_time = None
    if stored_sample is not None:
        pos, radii, info = stored_sample[0], stored_sample[1], stored_sample[2]["info"]
        ckinfo["resumed"].append("sample")
        sample_time = float(info["case_wall_time_s"])       # the time it took to make: read back exactly
        credited += sample_time
    elif sample is None:
        kw = dict(sample_kwargs or {})
        if sample_path and sample_method == "multilayer":      # per-lift checkpoint of the compaction
            kw["checkpoint"] = ck("sample_lifts.npz")
        pos, radii, info = trapdoor_sample(s, h, method=sample_method, seed=seed, **kw)
        n_resumed = info.pop("resumed_lifts", 0)
        credited += float(info.pop("resumed_wall_time_s", 0.0))
        if n_resumed:
            ckinfo["resumed"].append(f"sample lifts 1-{n_resumed}")
        info = {k: v for k, v in info.items() if np.isscalar(v)}
    else:
        pos, radii = (np.asarray(a, float) for a in sample)
        info = {"method": "given"}
    times["sample"] = time.perf_counter() - t0 + credited if sample_time is None else sample_time
    if sample_path and stored_sample is None:
        info = json.loads(json.dumps(dict(info, case_wall_time_s=times["sample"]), default=float))  # as read back
        checkpoints.save_sample(sample_path, _sample_key(case), pos, radii, dict(info=info))
    config, state, params = build_trapdoor(pos, radii, s, b, delta_max=delta_max, kn=kn, ks=ks, mu=mu,
                                           density=density, damping=damping, dt=dt)
    settle_steps = 0
    if settle_frictionless:
        p0 = params.replace(mu=jnp.zeros_like(params.mu), wall_mu=jnp.zeros_like(params.wall_mu))
        config, state, eq0 = settle(config, state, p0, eq_tol=eq_tol, v_tol=v_tol,
                                    max_steps=max_settle_steps, progress=progress,
                                    checkpoint=ck("settle_frictionless.npz"), checkpoint_every=checkpoint_every)
        settle_steps += eq0["steps"]
        times["settle_frictionless"] = eq0["wall_time_s"]
        credited += eq0.get("resumed_wall_time_s", 0.0)
        if eq0.get("resumed"):
            ckinfo["resumed"].append("settle_frictionless")
    config, state, eq = settle(config, state, params, eq_tol=eq_tol, v_tol=v_tol,
                               max_steps=max_settle_steps, progress=progress,
                               checkpoint=ck("settle.npz"), checkpoint_every=checkpoint_every)
    if eq.get("resumed"):
        ckinfo["resumed"].append("settle")
    credited += eq.get("resumed_wall_time_s", 0.0)
    eq["steps"] += settle_steps
    times["settle"] = eq["wall_time_s"]
    W = weight(state, params)
    y, szz, sxx, top = stress_depth(config, state, params, s)
    gamma = unit_weight_from_slope(y, szz)
    gamma_mean = W / (s * top)
    r = np.asarray(state.radius)
    p_start = np.asarray(state.pos)
    dmax = 2 * float(r.max())
    por = observables.porosity(p_start, r, (dmax, s - dmax, dmax, top - dmax))
    d_mean = float(np.mean(2 * r))
    field0 = stress_field(config, state, params, s, top)
    if speed is None:
        speed = min(speed_for_inertial_number(inertial_number_target, top, d_mean, gamma, density),
                    speed_for_lag(lag_fraction * delta_max, damping))
    config, state, rec, held, low = lower_trapdoor(
        config, state, params, delta_max, speed, n_records=n_records, stages=stages, hold=hold,
        eq_tol=hold_tol, v_tol=hold_v_tol, max_hold_steps=max_settle_steps, progress=progress,
        checkpoint_dir=checkpoint_dir, checkpoint_every=checkpoint_every)
    if checkpoint_dir:
        ckinfo["resumed"] += [f"lower_{k}" for k in low["resumed_stages"]]
    hd = {k: np.concatenate([rec[k][:1], held[k]]) if held else rec[k][:1]
          for k in ("delta", "pile", "trapdoor", "total")}
    times["lower"] = low["wall_time_s"]
    credited += low["resumed_wall_time_s"]
    p_end = np.asarray(state.pos)
    disp = displacement_field(p_start, p_end, s, top, cell=grid_cell or 2 * dmax)
    surf = failure_surfaces(disp, s, b, delta_max, f_external=f_external, f_internal=f_internal,
                            reference=reference)
    field1 = stress_field(config, state, params, s, top)
    k_ext = None
    if surf["external_exists"]:
        yb = surf["point_b"][1] if surf["point_b"] else top
        k_ext, _ = k_along(config, state, params, [p for p in surf["external"] if p[1] <= yb], s, top)
    times["total"] = time.perf_counter() - t0 + credited    # the case's wall time, over all its processes
    return TrapdoorResult(
        s=float(s), b=float(b), h=float(h), n_particles=int(config.n), weight=W, surface=top, porosity=por,
        unit_weight=gamma, unit_weight_mean=gamma_mean, equilibrium_imbalance=eq["imbalance"],
        stress_y=y, stress_zz=szz, stress_xx=sxx, speed=low["speed"],
        inertial_number=inertial_number(low["speed"], top, d_mean, gamma, density),
        free_fall_lag=free_fall_lag(low["speed"], damping),
        delta=rec["delta"], pile_force=rec["pile"], trapdoor_force=rec["trapdoor"],
        efficacy=rec["pile"] / W, pile_stress=rec["pile"] / b, soil_stress=rec["trapdoor"] / (s - b),
        support=rec["total"] / W, held_delta=hd["delta"], held_efficacy=hd["pile"] / W,
        held_pile_stress=hd["pile"] / b, held_soil_stress=hd["trapdoor"] / (s - b),
        held_support=hd["total"] / W,
        positions_start=p_start, positions_end=p_end, radii=r, displacement=disp, surfaces=surf,
        external_failure_surface=bool(surf["external_exists"]), theta_deg=surf["theta_deg"],
        k_external=k_ext, field_initial=field0, field_final=field1,
        steps=dict(settle=eq["steps"], lower=low["steps"], hold=low["hold_steps"],
                   observe_every=low["observe_every"]),
        wall_time_s=times, sample_info=info, config=config, state=state, params=params,
        checkpoint=ckinfo)


def _nanmean_or_none(a):
    a = np.asarray(a, float)
    return float(np.nanmean(a)) if np.any(np.isfinite(a)) else None


# ------------------------------------------------------------------ plots

def plot_displacement(result: TrapdoorResult, path=None, *, component="magnitude", levels=None):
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


def plot_efficacy(result: TrapdoorResult, path=None):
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


def result_to_npz(result: TrapdoorResult, path):
    """Save the arrays of a result (curves, positions, displacement grid) to an ``.npz``."""
    arrays = {}
    for f in dataclasses.fields(result):
        v = getattr(result, f.name)
        if isinstance(v, np.ndarray):
            arrays[f.name] = v
    for k, v in result.displacement.items():
        arrays[f"displacement_{k}"] = v
    for name, fld in (("field_initial", result.field_initial), ("field_final", result.field_final)):
        for k, v in fld.items():
            arrays[f"{name}_{k}"] = np.asarray(v)
    for k in ("zone", "w", "rows_stable"):
        arrays[f"surfaces_{k}"] = np.asarray(result.surfaces[k])
    for k in ("external", "internal"):
        arrays[f"surfaces_{k}"] = np.asarray(result.surfaces[k], float).reshape(-1, 2)
    np.savez(path, **arrays)
