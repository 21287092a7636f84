"""Calibration of the contact parameters (kn, ks, mu) from biaxial curves, by gradients.

Forward model (:class:`BiaxialProblem`, :func:`make_forward`): one jitted graph per problem that, for a
batch of packings x confining stresses (one leading batch axis, :func:`pembjax.dem.make_batched_step`),

1. re-consolidates the sample *inside the graph* for a fixed number of steps with the three servo walls
   holding sigma_3 (kn changes the consolidated overlaps, so a host-side consolidation at other values of
   kn would hand the shear phase a sample of the wrong density and stress; doing it in the graph makes
   d(curve)/d(kn) include that effect, and the fixed length keeps the graph static);
2. shears it at constant platen speed for a fixed number of steps, recording sigma_1, sigma_3 and the
   geometry with :func:`pembjax.dem.engine.scan_observe` (``checkpoint=True`` bounds reverse-mode memory);
3. returns eps_a, q = sigma_1 - sigma_3 and eps_v at the record points, per member and averaged over the
   packing ensemble.

kn, ks, mu are traced (the walls follow the particle stiffness, as in :mod:`pembjax.scenes.biaxial`;
walls are frictionless). Everything is differentiable in forward and reverse mode.

Loss (:func:`make_residuals`): residuals (q_sim - q_target(eps_sim)) / q_scale at every record point
within the target's strain range (and the same for eps_v when the target has it), the target linearly
interpolated (and extrapolated near the ends) at the *simulated* strains, differentiable in eps_sim;
loss = mean of squares.

Derivatives: the engine's cycle is used with two changes that make the model piecewise smooth
(:func:`smooth_physics_step`: tanh instead of sign(v) in the local damping, a fixed contact count in the
servo gain), and by default the state's derivative is truncated at every record block
(``tangent_decay=0``): the exact derivative of a quasi-static run grows exponentially with the horizon
(measured in benchmarks/calibration.md).

Optimisers (:func:`calibrate`): parameters are z = log(theta / theta_ref) (positivity); ``"lm"``
(Levenberg-Marquardt on the forward-mode Jacobian of the residuals, 3 tangents), ``"adam"`` and
``"lbfgs"`` (optax, gradient clipping by global norm, L-BFGS with a host-side Armijo backtracking).
After the fit the Gauss-Newton covariance s^2 (J^T J)^-1 gives standard errors in log space.

Units SI (Pa, N/m); float64 required.
"""
from __future__ import annotations

import csv
import functools
import io
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pembjax.dem import engine
from pembjax.errors import read_text_file
from pembjax.scenes import biaxial as bx
from pembjax.study import DAMPING, DENSITY, DT, KN, KS, MU, POROSITY

NAMES = ("kn", "ks", "mu")
TABLE1 = {"kn": KN, "ks": KS, "mu": MU}     # study Table 1 [N/m, N/m, -]
THETA_REF = np.array([TABLE1["kn"], TABLE1["ks"], TABLE1["mu"]])


class TargetError(ValueError):
    """A target CSV that cannot be used (missing columns, bad numbers, too few points)."""


# ----------------------------------------------------------------------------------------------- target

@dataclass
class Target:
    """Target curves per confining stress: ``curves[sigma3] = (eps_a, q, eps_v or None)`` (SI, sorted)."""
    curves: dict
    source: str = ""
    label: str = ""

    @property
    def confining(self):
        return np.array(sorted(self.curves))

    def to_csv(self, path, comment: str = ""):
        with open(path, "w", newline="") as f:
            if comment:
                for line in comment.splitlines():
                    f.write(f"# {line}\n")
            has_v = all(c[2] is not None for c in self.curves.values())
            w = csv.writer(f)
            w.writerow(["sigma3", "axial_strain", "q"] + (["volumetric_strain"] if has_v else []))
            for s3 in self.confining:
                e, q, v = self.curves[s3]
                for k in range(len(e)):
                    w.writerow([repr(float(s3)), repr(float(e[k])), repr(float(q[k]))]
                               + ([repr(float(v[k]))] if has_v else []))


def load_target_csv(path) -> Target:
    """Read target curves: columns ``sigma3`` [Pa], ``axial_strain`` [-], ``q`` [Pa] and optionally
    ``volumetric_strain`` [-] (compression positive); ``#`` lines are comments. Raises
    :class:`TargetError` naming the file, line and column for anything unusable."""
    path = str(path)
    text = read_text_file(path, TargetError)
    lines = [(i + 1, ln) for i, ln in enumerate(io.StringIO(text, newline=""))
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise TargetError(f"{path}: empty (expected a header sigma3,axial_strain,q[,volumetric_strain])")
    header = [h.strip().lower() for h in next(csv.reader([lines[0][1]]))]
    need = ["sigma3", "axial_strain", "q"]
    missing = [c for c in need if c not in header]
    if missing:
        raise TargetError(f"{path}: missing column(s) {missing}; header is {header} "
                          f"(expected sigma3,axial_strain,q[,volumetric_strain], SI units)")
    cols = need + (["volumetric_strain"] if "volumetric_strain" in header else [])
    idx = [header.index(c) for c in cols]
    rows = []
    for lineno, ln in lines[1:]:
        vals = next(csv.reader([ln]))
        if len(vals) < len(header):
            raise TargetError(f"{path}:{lineno}: {len(vals)} fields, the header has {len(header)}")
        row = []
        for c, j in zip(cols, idx):
            try:
                x = float(vals[j])
            except ValueError:
                raise TargetError(f"{path}:{lineno}: column {c!r} is not a number: {vals[j]!r}") from None
            if not math.isfinite(x):
                raise TargetError(f"{path}:{lineno}: column {c!r} is not finite: {vals[j]!r}")
            row.append(x)
        rows.append(row)
    if not rows:
        raise TargetError(f"{path}: header only, no data rows")
    a = np.array(rows)
    if np.any(a[:, 0] <= 0):
        k = int(np.argmax(a[:, 0] <= 0))
        raise TargetError(f"{path}: sigma3 must be > 0 Pa (compression positive); data row {k + 1} has {a[k, 0]}")
    bad = (a[:, 1] < -1e-9) | (a[:, 1] >= 0.5)  # (-1e-9 tolerates the round-off of a recorded zero)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise TargetError(f"{path}:{lines[k + 1][0]}: column 'axial_strain' must be in [0, 0.5); "
                          f"got {float(a[k, 1])!r}")
    curves = {}
    for s3 in np.unique(a[:, 0]):
        sub = a[a[:, 0] == s3]
        sub = sub[np.argsort(sub[:, 1], kind="stable")]
        if len(sub) < 2:
            raise TargetError(f"{path}: sigma3={s3:g} Pa has {len(sub)} point(s); need at least 2")
        if np.any(np.diff(sub[:, 1]) <= 0):
            raise TargetError(f"{path}: sigma3={s3:g} Pa has repeated axial_strain values")
        curves[float(s3)] = (sub[:, 1], sub[:, 2], sub[:, 3] if a.shape[1] > 3 else None)
    return Target(curves=curves, source=path)


# ---------------------------------------------------------------------------------------------- problem

@dataclass
class BiaxialProblem:
    """Static description of the forward model (batch = packings x confining stresses, packing-major)."""
    cfg_c: object
    cfg_s: object
    state0: object            # batched State (B = P * S)
    params_c: object          # batched Params, consolidation phase
    params_s: object          # batched Params, shear phase
    confining: np.ndarray     # (S,) [Pa]
    n_packings: int
    n_particles: int
    width: float
    height: float
    consolidation_steps: int
    n_records: int
    every: int
    platen_speed: float
    dt: float
    axial_strain: float
    v_eps: float = 0.0        # local-damping smoothing speed [m/s] (0 = the engine's exact sign(v))
    tangent_decay: float = 1.0  # derivative kept across each block boundary (1 = exact)
    info: dict = field(default_factory=dict)

    @property
    def shear_steps(self):
        return self.n_records * self.every

    @property
    def batch(self):
        return self.n_packings * len(self.confining)


def make_problem(packings: Sequence, width: float, height: float, confining=(20e3, 40e3), *,
                 axial_strain=0.02, n_records=20, consolidation_steps=3000, inertial_number=2e-3,
                 dt=DT, damping=DAMPING, density=DENSITY, wall_mu=0.0, servo_vmax=0.5,
                 theta_build=None, v_eps=1e-3, tangent_decay=0.0,
                 preconsolidation_steps=0) -> BiaxialProblem:
    """Build the problem for ``packings``: a list of (pos (N,2), radii (N,)) of the same N, each filling
    the box 0 <= x <= width, 0 <= y <= height [m] (e.g. :func:`pembjax.scenes.biaxial.biaxial_sample` with several seeds).

    The platen speed follows from ``inertial_number`` at the smallest sigma_3 (as in
    :func:`pembjax.scenes.biaxial.biaxial_test`); the shear phase has ``n_records`` records spread over
    ``axial_strain`` (nominal, of the unconsolidated height).

    ``preconsolidation_steps`` > 0 first consolidates the batch on the host (one jitted scan, at
    ``theta_build``, default Table 1) and starts the graph from there: the in-graph
    ``consolidation_steps`` then only re-adjust the sample to the traced (kn, ks, mu) instead of
    compacting it from the radius-expansion state (shorter graph, no violent start-up transient).
    """
    confining = np.atleast_1d(np.asarray(confining, float))
    if np.any(confining <= 0):
        raise ValueError(f"confining stresses must be > 0 Pa; got {confining.tolist()}")
    if not packings:
        raise ValueError("give at least one packing")
    ns = {len(p[1]) for p in packings}
    if len(ns) != 1:
        raise ValueError(f"all packings need the same number of disks for one batch; got {sorted(ns)}")
    th = THETA_REF if theta_build is None else np.asarray(theta_build, float)
    margin = 0.25 * max(width, height)
    box = (-margin, width + margin, -margin, height + margin)
    kw = dict(kn=float(th[0]), ks=float(th[1]), mu=float(th[2]), wall_mu=wall_mu, density=density,
              damping=damping, dt=dt, box=box, servo_vmax=servo_vmax)
    # capacities large enough for every packing (checked after every forward run via overflow)
    caps = []
    for pos, r in packings:
        c, _, _ = bx.build_phase(pos, r, width, height, "consolidate", **kw)
        caps.append((c.nbr_capacity, c.cell_capacity, c.pair_capacity, c.wall_capacity))
    K = max(c[0] for c in caps) + 2
    C = max(c[1] for c in caps) + 1
    Pc = max(c[2] for c in caps) + 16
    Wc = max(c[3] for c in caps) + 16
    states = []
    for pos, r in packings:
        cfg_c, st, pr_c = bx.build_phase(pos, r, width, height, "consolidate", nbr_capacity=K, cell_capacity=C,
                                  pair_capacity=Pc, wall_capacity=Wc, **kw)
        states.append(st)
    cfg_s, _, pr_s = bx.build_phase(packings[0][0], packings[0][1], width, height, "shear", nbr_capacity=K,
                               cell_capacity=C, pair_capacity=Pc, wall_capacity=Wc, **kw)
    S, P = len(confining), len(packings)
    B = S * P
    stack = lambda trees: jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)  # noqa: E731
    state0 = stack([st for st in states for _ in range(S)])
    sig = np.tile(confining, P)
    prc = bx.stack_members(pr_c.replace(wall_mu=jnp.full_like(pr_c.wall_mu, wall_mu)), B)
    prc = prc.replace(servo_stress=jnp.asarray(np.outer(sig, [0.0, 1.0, 1.0, 1.0])))
    r_all = np.asarray(packings[0][1])
    d_mean = float(np.mean(2 * r_all))
    v = inertial_number * height * np.sqrt(confining.min() / density) / d_mean
    n_steps = int(np.ceil(axial_strain * height / (v * dt)))
    every = max(1, -(-n_steps // n_records))
    prs = bx.stack_members(pr_s.replace(wall_mu=jnp.full_like(pr_s.wall_mu, wall_mu)), B)
    prs = prs.replace(servo_stress=jnp.asarray(np.outer(sig, [0.0, 1.0, 0.0, 1.0])),
                      wall_velocity=jnp.asarray(np.tile(np.array([[0, 0], [0, 0], [0, -v], [0, 0]], float),
                                                        (B, 1, 1))))
    pb = BiaxialProblem(cfg_c=cfg_c, cfg_s=cfg_s, state0=state0, params_c=prc, params_s=prs,
                          confining=confining, n_packings=P, n_particles=int(len(r_all)), width=width,
                          height=height, consolidation_steps=int(consolidation_steps), n_records=int(n_records),
                          every=int(every), platen_speed=float(v), dt=float(dt), axial_strain=float(axial_strain), v_eps=float(v_eps),
                          tangent_decay=float(tangent_decay),
                          info=dict(inertial_number=inertial_number, d_mean=d_mean, box=box,
                                    n_ref=_wall_counts(state0)))
    if preconsolidation_steps > 0:
        step = _steps(pb)[0]
        pr = _with_theta(prc, jnp.asarray(th))
        st = jax.jit(lambda s: engine.scan_steps(step, s, pr, int(preconsolidation_steps)))(state0)
        if bool(np.any(np.asarray(st.overflow))):
            raise RuntimeError("neighbour/cell capacity overflow during the pre-consolidation")
        pb.state0 = st.replace(wall_vel=jnp.zeros_like(st.wall_vel))
        pb.info.update(preconsolidation_steps=int(preconsolidation_steps), n_ref=_wall_counts(pb.state0))
    return pb


def _steps(pb):
    if pb.v_eps:
        w_eps = pb.v_eps / float(pb.info["d_mean"] / 2)
        n_ref = jnp.asarray(pb.info["n_ref"])
        return (make_batched_smooth_step(pb.cfg_c, n_ref, pb.v_eps, w_eps),
                make_batched_smooth_step(pb.cfg_s, n_ref, pb.v_eps, w_eps))
    return engine.make_batched_step(pb.cfg_c), engine.make_batched_step(pb.cfg_s)


def _wall_counts(states, gap=0.1):
    """(B, W) number of disks within (1 + gap) r of each wall (at least 1): the servo's contact count."""
    pos = np.asarray(states.pos)
    r = np.asarray(states.radius)
    p0 = np.asarray(states.wall_p0)
    p1 = np.asarray(states.wall_p1)
    t = p1 - p0
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    nrm = np.stack([-t[..., 1], t[..., 0]], axis=-1)                      # left normal = inside
    d = np.einsum("bnk,bwk->bnw", pos, nrm) - np.einsum("bwk,bwk->bw", p0, nrm)[:, None, :]
    return np.maximum(np.sum(d < (1 + gap) * r[..., None], axis=1), 1).astype(float)


def smooth_physics_step(config, state, params, n_ref, v_eps: float, w_eps: float):
    """:func:`pembjax.dem.engine.physics_step` with the local-damping sign(v) replaced by tanh(v / v_eps)
    (and sign(omega) by tanh(omega / w_eps)); everything else is the engine's cycle.

    Why: the linearisation of F_d = -alpha |F| sign(v) has no dissipation (sign has zero derivative; the
    factor 1 -/+ alpha switches with every velocity reversal), so forward/reverse tangents grow
    exponentially within a few hundred quasi-static steps (measured in benchmarks/calibration.md) and
    ignore the force jumps at the reversals. With tanh the primal is continuous and its linearisation
    holds a viscous term alpha |F| / v_eps near v = 0.

    The servo gain a / (K_c dt) uses K_c = n_ref x the particle-wall contact stiffness with a fixed
    contact count ``n_ref`` (W,) per wall instead of the engine's current count: the count jumps when a
    contact opens or closes, which makes the wall velocity (hence q) a discontinuous function of
    (kn, ks, mu) in discrete time.
    """
    from pembjax.dem.contact import pair_forces
    from pembjax.dem.walls import wall_forces, wall_velocities
    force, torque, shear, fn = pair_forces(config, params, state)
    upd = dict(shear=shear, fn=fn)
    fw, tw, wshear, wfn, wall_force, kc = wall_forces(config, params, state)
    force = force + fw
    torque = torque + tw
    upd.update(wall_shear=wshear, wall_fn=wfn, wall_force=wall_force)
    dt = params.dt
    f_tot = force - params.damping * jnp.abs(force) * jnp.tanh(state.vel / v_eps)
    vel = state.vel + f_tot * (dt / state.mass)[:, None]
    pos = state.pos + vel * dt
    upd.update(vel=vel, pos=pos, force=force, torque=torque)
    if config.rotation:
        t_tot = torque - params.damping * jnp.abs(torque) * jnp.tanh(state.omega / w_eps)
        omega = state.omega + t_tot * dt / state.inertia
        upd.update(omega=omega, angle=state.angle + omega * dt)
    kn_p = jnp.mean(jnp.broadcast_to(params.kn, (config.n,)))
    kc_ref = n_ref * kn_p * params.wall_kn / (kn_p + params.wall_kn)
    del kc
    wvel = wall_velocities(config, params, state, upd["wall_force"], kc_ref)
    upd.update(wall_vel=wvel, wall_p0=state.wall_p0 + wvel * dt, wall_p1=state.wall_p1 + wvel * dt)
    upd.update(step=state.step + 1, time=state.time + dt)
    return state.replace(**upd)


def make_batched_smooth_step(config, n_ref, v_eps: float, w_eps: float):
    """:func:`pembjax.dem.engine.make_batched_step` with :func:`smooth_physics_step`."""
    if config.gravity or config.dashpots or not config.local_damping or not config.n_walls:
        raise ValueError("the smoothed step is written for the biaxial scene (walls, local damping, "
                         "no gravity, no dashpots)")

    def bstep(states, params):
        need = jnp.any(jax.vmap(functools.partial(engine.needs_rebuild, config))(states))
        states = jax.lax.cond(need, jax.vmap(functools.partial(engine.rebuild, config)), lambda s: s, states)
        return jax.vmap(functools.partial(smooth_physics_step, config, v_eps=v_eps, w_eps=w_eps))(
            states, params, n_ref)
    return bstep


def _with_theta(p, theta):
    B, W = p.wall_kn.shape
    kn, ks, mu = theta[0], theta[1], theta[2]
    one = jnp.ones((B,), p.kn.dtype)
    return p.replace(kn=kn * one, ks=ks * one, mu=mu * one, wall_kn=kn * jnp.ones((B, W)),
                     wall_ks=ks * jnp.ones((B, W)))


def make_forward(problem: BiaxialProblem, *, checkpoint: bool = True, consolidation_block: int = 500,
                 tangent_decay: Optional[float] = None):
    """``forward(theta) -> (curves, aux)`` for theta = (kn [N/m], ks [N/m], mu [-]) (not jitted).

    curves: ``eps_a``, ``q`` [Pa], ``eps_v`` of shape (S, R + 1) (ensemble means over the packings; record 0
    is the consolidated state) and ``*_members`` of shape (P, S, R + 1). aux: ``overflow`` (bool: a
    neighbour or cell capacity was exceeded somewhere; the result is then invalid), ``sigma3_c``
    (B,) sigma_3 reached by the consolidation [Pa], ``sigma1_c`` (B,).
    ``checkpoint``: rematerialise each record block (and consolidation block) in reverse mode.
    ``tangent_decay`` (gamma, default ``problem.tangent_decay``): at every block boundary the state's
    derivative is multiplied by gamma (``s = sg(s) + gamma (s - sg(s))``; the primal is unchanged):
    1 = the exact derivative, 0 = truncated to one block. Chaos makes the exact derivative of a long
    quasi-static run grow exponentially (see benchmarks/calibration.md); gamma < 1 keeps the
    short-horizon part, which carries the stiffness/friction signal.
    """
    if tangent_decay is None:
        tangent_decay = problem.tangent_decay
    tangent_decay = float(tangent_decay)
    pb = problem
    step_c, step_s = _steps(pb)
    obs = jax.vmap(bx.observe_walls)
    nblk, rem = divmod(pb.consolidation_steps, consolidation_block)
    S, P, R = len(pb.confining), pb.n_packings, pb.n_records

    def decay(st):
        if tangent_decay >= 1.0:
            return st
        sg = jax.lax.stop_gradient(st)
        return jax.tree_util.tree_map(
            lambda a, b: b + tangent_decay * (a - b) if jnp.issubdtype(a.dtype, jnp.floating) else a, st, sg)

    def blocks(step, st, pr, n_blocks, length, observe):
        return engine.scan_observe(step, st, pr, n_blocks, length, observe, checkpoint=checkpoint,
                                   between=decay)

    def forward(theta):
        theta = jnp.asarray(theta)
        prc = _with_theta(pb.params_c, theta)
        prs = _with_theta(pb.params_s, theta)
        st = pb.state0
        if rem:
            st = engine.scan_steps(step_c, st, prc, rem)
        if nblk:
            st, _ = blocks(step_c, st, prc, nblk, consolidation_block, lambda s: None)
        st = st.replace(wall_vel=jnp.zeros_like(st.wall_vel))
        rec0 = obs(st)
        st_f, recs = blocks(step_s, st, prs, R, pb.every, obs)
        rec = {k: jnp.concatenate([rec0[k][:, None], recs[k].T], axis=1) for k in rec0}  # (B, R+1)
        s1, s3, w, h = bx.wall_stresses(rec)
        eps_a = 1 - h / h[:, :1]
        eps_v = 1 - (w * h) / (w[:, :1] * h[:, :1])
        q = s1 - s3
        m = lambda x: x.reshape(P, S, R + 1)  # noqa: E731
        curves = dict(eps_a=m(eps_a).mean(0), q=m(q).mean(0), eps_v=m(eps_v).mean(0),
                      eps_a_members=m(eps_a), q_members=m(q), eps_v_members=m(eps_v))
        aux = dict(overflow=st_f.overflow.any() | st.overflow.any(), sigma3_c=s3[:, 0], sigma1_c=s1[:, 0])
        return curves, aux
    return forward


def simulate(problem: BiaxialProblem, theta=None) -> dict:
    """Run the forward model once (jitted) and return host arrays; raises if a capacity overflowed."""
    th = THETA_REF if theta is None else np.asarray(theta, float)
    curves, aux = jax.jit(make_forward(problem, checkpoint=False))(jnp.asarray(th))
    _check_aux(aux)
    out = {k: np.asarray(v) for k, v in curves.items()}
    out.update(sigma3_c=np.asarray(aux["sigma3_c"]), sigma1_c=np.asarray(aux["sigma1_c"]))
    return out


def _check_aux(aux):
    if bool(aux["overflow"]):
        raise RuntimeError("a neighbour/cell capacity overflowed inside the calibration graph; "
                           "the curves are invalid (rebuild the problem with larger capacities)")


def target_from_simulation(problem: BiaxialProblem, theta=None, label="in-silico") -> Target:
    """Curves of the forward model at ``theta`` (default Table 1) as a :class:`Target` (ensemble means)."""
    out = simulate(problem, theta)
    curves = {float(s3): (out["eps_a"][k], out["q"][k], out["eps_v"][k])
              for k, s3 in enumerate(problem.confining)}
    return Target(curves=curves, label=label)


# ------------------------------------------------------------------------------------------------- loss

def make_residuals(problem: BiaxialProblem, target: Target, *, w_q=1.0, w_v=None, checkpoint=True,
                   theta_ref=THETA_REF, tangent_decay=None):
    """``residuals(z) -> (r, aux)`` with theta = theta_ref exp(z); r the weighted, scaled misfits.

    q residuals are scaled by the target's max |q| per confining stress, eps_v residuals by the target's
    max |eps_v| (w_v > 0 needs eps_v in the target; default w_v = 1 if the target has eps_v, else 0:
    eps_v carries the ks/kn ratio that q alone barely separates from kn); record points more than half a
    record spacing outside the target's strain range get weight 0.
    """
    tc = target.curves
    keys = list(tc)
    rows = []
    for s3 in problem.confining:
        match = [k for k in keys if abs(k - s3) <= 1e-6 * s3]
        if not match:
            raise TargetError(f"the target has no curve at sigma3 = {s3:g} Pa (it has {sorted(keys)})")
        rows.append(tc[match[0]])
    if w_v is None:
        w_v = 1.0 if all(r[2] is not None for r in rows) else 0.0
    if w_v > 0 and any(r[2] is None for r in rows):
        raise TargetError("w_v > 0 needs a volumetric_strain column in the target")
    te = [jnp.asarray(r[0]) for r in rows]
    tq = [jnp.asarray(r[1]) for r in rows]
    tv = [jnp.asarray(r[2]) if r[2] is not None else None for r in rows]
    q_scale = [float(np.max(np.abs(r[1]))) or 1.0 for r in rows]
    v_scale = [float(np.max(np.abs(r[2]))) or 1e-3 if r[2] is not None else 1.0 for r in rows]
    forward = make_forward(problem, checkpoint=checkpoint, tangent_decay=tangent_decay)
    ref = jnp.asarray(theta_ref)

    def residuals(z):
        theta = ref * jnp.exp(z)
        curves, aux = forward(theta)
        res = []
        for k in range(len(problem.confining)):
            e = curves["eps_a"][k]
            es = jax.lax.stop_gradient(e)
            # record points more than half a record spacing outside the target's range get weight 0; the
            # points near the ends (whose strain moves a little with kn via the consolidated height) are
            # kept and the target is extrapolated linearly there, so the loss stays continuous
            half = 0.5 * (es[-1] - es[0]) / max(len(es) - 1, 1)
            mask = ((es >= te[k][0] - half) & (es <= te[k][-1] + half)).astype(e.dtype)
            wq = math.sqrt(w_q) * mask
            res.append(wq * (curves["q"][k] - _interp_lin(e, te[k], tq[k])) / q_scale[k])
            if w_v > 0:
                res.append(math.sqrt(w_v) * mask * (curves["eps_v"][k] - _interp_lin(e, te[k], tv[k])) / v_scale[k])
        r = jnp.concatenate(res)
        aux = dict(aux, curves=curves)
        return r, aux
    return residuals


def _interp_lin(x, xp, fp):
    """jnp.interp with linear (not constant) extrapolation beyond both ends."""
    y = jnp.interp(x, xp, fp)
    lo = fp[0] + (x - xp[0]) * (fp[1] - fp[0]) / (xp[1] - xp[0])
    hi = fp[-1] + (x - xp[-1]) * (fp[-1] - fp[-2]) / (xp[-1] - xp[-2])
    return jnp.where(x < xp[0], lo, jnp.where(x > xp[-1], hi, y))


def loss_from_residuals(r):
    return jnp.mean(r ** 2)


def make_value_and_grad(residuals, mode="fwd"):
    """jitted ``z -> (loss, grad, r, J or None, aux)``: mode "fwd" (jacfwd, 3 tangents, also gives J) or
    "rev" (reverse mode through the checkpointed scans)."""
    if mode == "fwd":
        def f(z):
            J, (r, aux) = jax.jacfwd(lambda z_: (lambda r_, a_: (r_, (r_, a_)))(*residuals(z_)), has_aux=True)(z)
            m = r.shape[0]
            return jnp.mean(r ** 2), 2.0 * J.T @ r / m, r, J, aux
    elif mode == "rev":
        def f(z):
            def lf(z_):
                r_, a_ = residuals(z_)
                return jnp.mean(r_ ** 2), (r_, a_)
            (L, (r, aux)), g = jax.value_and_grad(lf, has_aux=True)(z)
            return L, g, r, None, aux
    else:
        raise ValueError(f"mode must be 'fwd' or 'rev'; got {mode!r}")
    return jax.jit(f)


def make_value(residuals):
    return jax.jit(lambda z: (lambda r, a: (jnp.mean(r ** 2), r, a))(*residuals(z)))


# -------------------------------------------------------------------------------------------- calibrate

@dataclass
class CalibrationResult:
    theta: np.ndarray               # fitted (kn, ks, mu)
    theta0: np.ndarray
    loss: float
    loss0: float
    history: list                   # dicts: iter, evals, loss, kn, ks, mu, grad_norm, wall_s
    se_rel: np.ndarray              # Gauss-Newton standard error of log theta (= relative error)
    method: str
    mode: str
    n_evals: int
    wall_time_s: float
    converged: bool
    curves: dict = field(default_factory=dict)

    def to_json(self):
        return dict(theta=dict(zip(NAMES, self.theta.tolist())), theta0=dict(zip(NAMES, self.theta0.tolist())),
                    loss=self.loss, loss0=self.loss0, se_rel=dict(zip(NAMES, self.se_rel.tolist())),
                    method=self.method, mode=self.mode, n_evals=self.n_evals, wall_time_s=self.wall_time_s,
                    converged=self.converged, history=self.history)


def gauss_newton_se(r, J, free=None):
    """Standard errors of z from the Gauss-Newton covariance s^2 (J^T J)^-1, s^2 = RSS / (m - p).

    Returns (se (p,), s2, JtJ). A direction the curves do not see gives a huge se (flat loss)."""
    r = np.asarray(r)
    J = np.asarray(J)
    p = J.shape[1]
    m = int(np.sum(np.any(J != 0, axis=1) | (r != 0)))
    s2 = float(r @ r) / max(m - p, 1)
    JtJ = J.T @ J
    cov = s2 * np.linalg.pinv(JtJ)
    return np.sqrt(np.maximum(np.diag(cov), 0.0)), s2, JtJ


def calibrate(problem: BiaxialProblem, target: Target, theta0, *, method="lm", mode="fwd", iters=20,
              lr=0.05, clip=1.0, max_step=0.3, free=(True, True, True), tol=1e-10, w_q=1.0, w_v=None,
              broyden=True, rtol=1e-3,
              callback: Optional[Callable] = None, residuals=None, value_and_grad=None) -> CalibrationResult:
    """Fit (kn, ks, mu) from ``theta0`` to ``target``.

    method: "lm" (Levenberg-Marquardt on the forward-mode Jacobian; needs mode "fwd"; with ``broyden``
    the AD Jacobian of each point gets a rank-one secant correction C accumulated from the residual
    changes of all trial steps, J = J_AD + C, which repairs the bias of the truncated derivative), "adam" or
    "lbfgs" (optax; clipping by global norm ``clip`` in log space, Adam step ``lr``). ``max_step`` caps
    each LM/L-BFGS step in log space (0.3 = 35 %). LM stops when an accepted step lowers the loss by
    less than ``rtol`` (relative) or no step of 6 trials lowers it (the loss is rough at that scale).
    ``free`` masks parameters held fixed. Stops after
    ``iters`` iterations or when the loss drops below ``tol``. ``callback(entry)`` gets each history
    entry (for progress). ``residuals`` / ``value_and_grad`` reuse prebuilt (compiled) functions from
    :func:`make_residuals` / :func:`make_value_and_grad` (same mode). The final Gauss-Newton standard errors need one extra forward-mode evaluation
    when mode is "rev".
    """
    import optax
    t_start = time.perf_counter()
    if residuals is None:
        residuals = make_residuals(problem, target, w_q=w_q, w_v=w_v, checkpoint=(mode == "rev"))
    if method == "lm" and mode != "fwd":
        raise ValueError("method 'lm' needs the Jacobian: use mode='fwd'")
    vg = make_value_and_grad(residuals, mode) if value_and_grad is None else value_and_grad
    mask = jnp.asarray(np.asarray(free, float))
    theta0 = np.asarray(theta0, float)
    z = jnp.log(jnp.asarray(theta0) / jnp.asarray(THETA_REF))
    hist = []
    n_evals = 0

    def evaluate(z_):
        nonlocal n_evals
        L, g, r, J, aux = vg(z_)
        _check_aux(aux)
        n_evals += 1
        return float(L), g * mask, r, (None if J is None else J * mask), aux

    def record(it, L, g, z_):
        th = np.asarray(THETA_REF * np.exp(np.asarray(z_)))
        e = dict(iter=it, evals=n_evals, loss=L, kn=float(th[0]), ks=float(th[1]), mu=float(th[2]),
                 grad_norm=float(jnp.linalg.norm(g)), wall_s=time.perf_counter() - t_start)
        hist.append(e)
        if callback:
            callback(e)

    L, g, r, J, aux = evaluate(z)
    loss0 = L
    record(0, L, g, z)
    converged = False
    if method == "lm":
        lam = 1e-3
        C = np.zeros((int(r.shape[0]), 3))      # Broyden secant correction of the AD Jacobian
        for it in range(1, iters + 1):
            if L < tol:
                converged = True
                break
            Jc = np.asarray(J) + C
            JtJ = Jc.T @ Jc
            Jtr = Jc.T @ np.asarray(r)
            accepted = small = False
            for _ in range(6):
                A = JtJ + lam * np.diag(np.maximum(np.diag(JtJ), 1e-12 * max(np.trace(JtJ), 1e-300)))
                free_idx = np.flatnonzero(np.asarray(free))
                dz = np.zeros(3)
                dz[free_idx] = np.linalg.solve(A[np.ix_(free_idx, free_idx)], -Jtr[free_idx])
                n = np.max(np.abs(dz))
                if n > max_step:
                    dz *= max_step / n
                zt = z + jnp.asarray(dz)
                Lt, gt, rt, Jt, auxt = evaluate(zt)
                if broyden:   # secant information of the true (chaotic) model on the scale of the step
                    dr = np.asarray(rt) - np.asarray(r)
                    C = C + np.outer(dr - (np.asarray(J) + C) @ dz, dz) / float(dz @ dz)
                if Lt < L:
                    small = (L - Lt) < rtol * L
                    z, L, g, r, J, aux = zt, Lt, gt, rt, Jt, auxt
                    lam = max(lam / 3, 1e-7)
                    accepted = True
                    break
                lam *= 4
            record(it, L, g, z)
            if not accepted or small:
                converged = True   # no (significant) decrease possible at this noise level
                break
    elif method in ("adam", "lbfgs"):
        if method == "adam":
            opt = optax.chain(optax.clip_by_global_norm(clip), optax.adam(lr))
        else:
            opt = optax.chain(optax.clip_by_global_norm(clip), optax.scale_by_lbfgs(), optax.scale(-1.0))
        ost = opt.init(z)
        for it in range(1, iters + 1):
            if L < tol:
                converged = True
                break
            upd, ost = opt.update(g, ost, z)
            if method == "adam":
                z = z + upd
                L, g, r, J, aux = evaluate(z)
            else:
                d = np.array(upd)
                n = np.max(np.abs(d))
                if n > max_step:
                    d *= max_step / n
                t, ok = 1.0, False
                gd = float(np.dot(np.asarray(g), d))
                for _ in range(6):   # Armijo backtracking
                    zt = z + t * jnp.asarray(d)
                    Lt, gt, rt, Jt, auxt = evaluate(zt)
                    if Lt <= L + 1e-4 * t * gd:
                        ok = True
                        break
                    t *= 0.5
                if not ok:
                    record(it, L, g, z)
                    converged = True
                    break
                z, L, g, r, J, aux = zt, Lt, gt, rt, Jt, auxt
            record(it, L, g, z)
    else:
        raise ValueError(f"method must be 'lm', 'adam' or 'lbfgs'; got {method!r}")
    if J is None:
        _, _, r, J, aux = make_value_and_grad(residuals, "fwd")(z)
    se, _, _ = gauss_newton_se(r, np.asarray(J) * np.asarray(mask))
    th = np.asarray(THETA_REF * np.exp(np.asarray(z)))
    curves = {k: np.asarray(v) for k, v in aux["curves"].items()}
    return CalibrationResult(theta=th, theta0=theta0, loss=L, loss0=loss0, history=hist, se_rel=se,
                             method=method, mode=mode, n_evals=n_evals, wall_time_s=time.perf_counter() - t_start,
                             converged=converged, curves=curves)


# --------------------------------------------------------------------------------------- macro mode

def peak_friction_angle(curves, confining, temperature=0.02):
    """Smooth peak friction angle [deg] per confining stress, eq. 4 at the peak of q:
    sin(phi) = q_pk / (q_pk + 2 sigma_3), q_pk a soft maximum (log-sum-exp, ``temperature`` x max q)."""
    q = curves["q"]
    s3 = jnp.asarray(confining)[:, None]
    scale = temperature * jax.lax.stop_gradient(jnp.max(q, axis=1, keepdims=True))
    qpk = scale[:, 0] * jax.scipy.special.logsumexp(q / scale, axis=1) - scale[:, 0] * jnp.log(q.shape[1])
    return jnp.degrees(jnp.arcsin(qpk / (qpk + 2 * s3[:, 0])))


def fit_friction_angle(problem: BiaxialProblem, phi_target_deg=24.0, *, theta=None, mu0=None, iters=8,
                       tol_deg=0.05, callback=None) -> dict:
    """Macro mode: Newton iterations on mu (forward-mode derivative) so that the mean smooth peak
    friction angle of the sample (eq. 4) equals ``phi_target_deg``; kn, ks held at ``theta``."""
    th = np.array(THETA_REF if theta is None else theta, float)
    mu = float(th[2] if mu0 is None else mu0)
    forward = make_forward(problem, checkpoint=False)

    def phi_of(logmu):
        t = jnp.asarray(th).at[2].set(jnp.exp(logmu))
        curves, aux = forward(t)
        return jnp.mean(peak_friction_angle(curves, problem.confining)), aux

    f = jax.jit(lambda lm: jax.jvp(lambda x: phi_of(x), (lm,), (jnp.ones_like(lm),), has_aux=True))
    # safeguarded Newton iteration on log mu (below)
    hist = []
    t0 = time.perf_counter()
    lm = float(np.log(mu))
    lo = hi = None          # bracket in log mu: (x, err) with err < 0 and err > 0
    for it in range(iters + 1):
        phi, dphi, aux = f(jnp.asarray(lm))
        _check_aux(aux)
        e = dict(iter=it, mu=float(np.exp(lm)), phi_deg=float(phi), dphi_dlogmu=float(dphi),
                 wall_s=time.perf_counter() - t0)
        hist.append(e)
        if callback:
            callback(e)
        err = float(phi) - phi_target_deg
        if abs(err) < tol_deg or it == iters:
            break
        if err < 0:
            lo = (lm, err)
        else:
            hi = (lm, err)
        # Newton with the forward-mode derivative, safeguarded: inside the bracket once there is one
        # (regula falsi between its ends when Newton leaves it), steps capped at 0.5 in log mu
        step = -err / float(dphi) if float(dphi) > 1e-6 else 0.3 * np.sign(-err)
        x = lm + float(np.clip(step, -0.5, 0.5))
        if lo is not None and hi is not None:
            a, b = sorted((lo[0], hi[0]))
            if not (a < x < b):
                x = lo[0] - lo[1] * (hi[0] - lo[0]) / (hi[1] - lo[1])
        lm = x
    return dict(mu=hist[-1]["mu"], phi_deg=hist[-1]["phi_deg"], history=hist,
                wall_time_s=time.perf_counter() - t0, converged=abs(hist[-1]["phi_deg"] - phi_target_deg) < tol_deg)


# ---------------------------------------------------------------------------------------- samples

SAMPLE_CACHE_VERSION = 1


def sample_cache_key(size: float, seed: int, porosity: float, kw: dict) -> dict:
    """Key of a cached calibration sample: every argument of the sample's generation, exactly."""
    import jax.numpy as jnp
    return dict(kind="pembjax.calibrate.sample", version=SAMPLE_CACHE_VERSION, size=float(size),
                seed=int(seed), porosity=float(porosity), options=kw,
                x64=bool(jnp.zeros(()).dtype == jnp.float64))


def make_packings(size: float, seeds=(0,), porosity=POROSITY, cache_dir=None, force=False, **kw):
    """Square samples [m] by radius expansion for each seed (cached in ``cache_dir`` if given).

    A cached sample is a :mod:`pembjax.store` file named by its size and the sha256 of its full key
    (size and porosity as exact floats, seed, the generation options ``kw``, the precision): it is reused
    only for exactly these settings; a damaged file is regenerated with a StoreWarning and rewritten
    atomically; ``force=True`` regenerates without reading.
    """
    import hashlib
    import json
    import os

    from pembjax import store
    out = []
    for s in seeds:
        path = key = None
        if cache_dir:
            os.makedirs(cache_dir, exist_ok=True)
            key = sample_cache_key(size, s, porosity, kw)
            digest = hashlib.sha256(json.dumps(store.canonical(key), sort_keys=True).encode()).hexdigest()
            path = os.path.join(cache_dir, f"biaxial_{size * 1000:.4g}mm_seed{s}_{digest[:16]}.npz")
            found = None if force else store.load(path, key, what="calibration sample cache",
                                                  on_mismatch="recompute")
            if found is not None:
                out.append((found.arrays["pos"], found.arrays["radii"]))
                continue
        pos, r, _ = bx.biaxial_sample(size, porosity, seed=s, **kw)
        if path:
            store.save(path, key, dict(pos=np.asarray(pos), radii=np.asarray(r)))
        out.append((pos, r))
    return out
