"""The differentiable forward model of the calibration: batched biaxial scenes -> q(eps_a), eps_v(eps_a).

:func:`make_problem` builds a :class:`BiaxialProblem` for a batch of packings x confining stresses (one
leading batch axis, packing-major); :func:`make_forward` returns ``forward(theta)``, one graph that

1. re-consolidates the sample *inside the graph* for a fixed number of steps with the three servo walls
   holding sigma_3 (kn changes the consolidated overlaps, so a host-side consolidation at other values of
   kn would hand the shear phase a sample of the wrong density and stress; doing it in the graph makes
   d(curve)/d(kn) include that effect, and the fixed length keeps the graph static);
2. shears it at constant platen speed for a fixed number of steps, recording sigma_1, sigma_3 and the
   geometry with :func:`pembjax.dem.engine.scan_observe` (``checkpoint=True`` bounds reverse-mode memory);
3. returns eps_a, q = sigma_1 - sigma_3 and eps_v at the record points, per member and averaged over the
   packing ensemble.

kn, ks, mu are traced (the walls follow the particle stiffness, as in :mod:`pembjax.scenes.biaxial`,
whose :func:`~pembjax.scenes.biaxial_walls.build_phase`, :func:`~pembjax.scenes.biaxial_walls.observe_walls`
and :func:`~pembjax.scenes.biaxial_walls.wall_stresses` set up and read the scenes; walls are frictionless).
Everything is differentiable in forward and reverse mode.

Derivatives: the engine's cycle is used with two changes that make the model piecewise smooth
(:func:`smooth_options`: tanh instead of sign(v) in the local damping, a fixed contact count in the
servo gain), and by default the state's derivative is truncated at every record block
(``tangent_decay=0``): the exact derivative of a quasi-static run grows exponentially with the horizon
(measured in benchmarks/calibration.md).

Units SI (Pa, N/m); float64 required.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pembjax.calibrate.options import THETA_REF, biaxial_default
from pembjax.dem import engine
from pembjax.scenes import biaxial_walls as bw
from pembjax.study import CONFINING_PA, DAMPING, DENSITY, DT


@dataclass
class BiaxialProblem:
    """Static description of the forward model (batch = packings x confining stresses, packing-major)."""

    cfg_c: object
    cfg_s: object
    state0: object  # batched State (B = P * S)
    params_c: object  # batched Params, consolidation phase
    params_s: object  # batched Params, shear phase
    confining: np.ndarray  # (S,) [Pa]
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
    v_eps: float = 0.0  # local-damping smoothing speed [m/s] (0 = the engine's exact sign(v))
    tangent_decay: float = 1.0  # derivative kept across each block boundary (1 = exact)
    info: dict = field(default_factory=dict)

    @property
    def shear_steps(self) -> int:
        return self.n_records * self.every

    @property
    def batch(self) -> int:
        return self.n_packings * len(self.confining)


def make_problem(
    packings: Sequence,
    width: float,
    height: float,
    confining: Sequence[float] = CONFINING_PA[::2],
    *,
    axial_strain: float = 0.02,
    n_records: int = 20,
    consolidation_steps: int = 3000,
    inertial_number: float = 2e-3,
    dt: float = DT,
    damping: float = DAMPING,
    density: float = DENSITY,
    wall_mu: float = 0.0,
    servo_vmax: float = 0.5,
    theta_build: Optional[Sequence[float]] = None,
    v_eps: float = 1e-3,
    tangent_decay: float = 0.0,
    preconsolidation_steps: int = 0,
    damping_frame: str = "absolute",
    record_steps: Optional[int] = None,
) -> BiaxialProblem:
    """Build the problem for ``packings``: a list of (pos (N,2), radii (N,)) of the same N, each filling
    the box 0 <= x <= width, 0 <= y <= height [m] (e.g. :func:`pembjax.scenes.biaxial.biaxial_sample`
    with several seeds; :func:`pembjax.calibrate.target.make_packings` caches them).

    The platen speed follows from ``inertial_number`` at the smallest sigma_3 (as in
    :func:`pembjax.scenes.biaxial.biaxial_test`); the shear phase has ``n_records`` records spread over
    ``axial_strain`` (nominal, of the unconsolidated height); ``record_steps`` instead sets the number of
    records so that a record block has at most that many steps (the truncated derivative restarts at
    every block, so the block length, not the record count, bounds its growth: benchmarks/calibration.md).

    ``preconsolidation_steps`` > 0 first consolidates the batch on the host (one jitted scan, at
    ``theta_build``, default Table 1) and starts the graph from there: the in-graph
    ``consolidation_steps`` then only re-adjust the sample to the traced (kn, ks, mu) instead of
    compacting it from the radius-expansion state (shorter graph, no violent start-up transient).

    ``damping_frame``: the local damping's frame, as in :func:`pembjax.scenes.biaxial_walls.build_phase`
    (``"absolute"``, PFC's, or ``"affine"``, the production biaxial test's default, which puts no drag
    on the imposed deformation).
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
    kw = dict(
        kn=float(th[0]),
        ks=float(th[1]),
        mu=float(th[2]),
        wall_mu=wall_mu,
        density=density,
        damping=damping,
        dt=dt,
        box=box,
        servo_vmax=servo_vmax,
        damping_frame=damping_frame,
    )
    # capacities large enough for every packing (checked after every forward run via overflow)
    caps = []
    for pos, r in packings:
        c, _, _ = bw.build_phase(pos, r, width, height, "consolidate", **kw)
        caps.append((c.nbr_capacity, c.cell_capacity, c.pair_capacity, c.wall_capacity))
    K = max(c[0] for c in caps) + 2
    C = max(c[1] for c in caps) + 1
    Pc = max(c[2] for c in caps) + 16
    Wc = max(c[3] for c in caps) + 16
    states = []
    for pos, r in packings:
        cfg_c, st, pr_c = bw.build_phase(
            pos,
            r,
            width,
            height,
            "consolidate",
            nbr_capacity=K,
            cell_capacity=C,
            pair_capacity=Pc,
            wall_capacity=Wc,
            **kw,
        )
        states.append(st)
    cfg_s, _, pr_s = bw.build_phase(
        packings[0][0],
        packings[0][1],
        width,
        height,
        "shear",
        nbr_capacity=K,
        cell_capacity=C,
        pair_capacity=Pc,
        wall_capacity=Wc,
        **kw,
    )
    S, P = len(confining), len(packings)
    B = S * P
    stack = lambda trees: jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)  # noqa: E731
    state0 = stack([st for st in states for _ in range(S)])
    sig = np.tile(confining, P)
    prc = bw.stack_members(pr_c.replace(wall_mu=jnp.full_like(pr_c.wall_mu, wall_mu)), B)
    prc = prc.replace(servo_stress=jnp.asarray(np.outer(sig, [0.0, 1.0, 1.0, 1.0])))
    r_all = np.asarray(packings[0][1])
    d_mean = float(np.mean(2 * r_all))
    v = inertial_number * height * np.sqrt(confining.min() / density) / d_mean
    n_steps = int(np.ceil(axial_strain * height / (v * dt)))
    if record_steps is not None:
        if int(record_steps) < 1:
            raise ValueError(f"record_steps must be >= 1; got {record_steps}")
        n_records = max(1, -(-n_steps // int(record_steps)))
    every = max(1, -(-n_steps // n_records))
    prs = bw.stack_members(pr_s.replace(wall_mu=jnp.full_like(pr_s.wall_mu, wall_mu)), B)
    prs = prs.replace(
        servo_stress=jnp.asarray(np.outer(sig, [0.0, 1.0, 0.0, 1.0])),
        wall_velocity=jnp.asarray(np.tile(np.array([[0, 0], [0, 0], [0, -v], [0, 0]], float), (B, 1, 1))),
    )
    pb = BiaxialProblem(
        cfg_c=cfg_c,
        cfg_s=cfg_s,
        state0=state0,
        params_c=prc,
        params_s=prs,
        confining=confining,
        n_packings=P,
        n_particles=int(len(r_all)),
        width=width,
        height=height,
        consolidation_steps=int(consolidation_steps),
        n_records=int(n_records),
        every=int(every),
        platen_speed=float(v),
        dt=float(dt),
        axial_strain=float(axial_strain),
        v_eps=float(v_eps),
        tangent_decay=float(tangent_decay),
        info=dict(
            inertial_number=inertial_number,
            d_mean=d_mean,
            box=box,
            n_ref=_wall_counts(state0),
            damping_frame=damping_frame,
        ),
    )
    if preconsolidation_steps > 0:
        step = _steps(pb)[0]
        pr = _servo_counts(pb, _with_theta(prc, jnp.asarray(th)))
        st = jax.jit(lambda s: engine.scan_steps(step, s, pr, int(preconsolidation_steps)))(state0)
        if bool(np.any(np.asarray(st.overflow))):
            raise RuntimeError("neighbour/cell capacity overflow during the pre-consolidation")
        pb.state0 = st.replace(wall_vel=jnp.zeros_like(st.wall_vel))
        pb.info.update(preconsolidation_steps=int(preconsolidation_steps), n_ref=_wall_counts(pb.state0))
    return pb


def matched_problem(
    packings: Sequence,
    width: float,
    height: float,
    confining: Sequence[float] = CONFINING_PA,
    *,
    axial_strain: float = 0.015,
    record_steps: int = 108,
    consolidation_steps: int = 500,
    preconsolidation_steps: int = 3000,
    **kw,
) -> BiaxialProblem:
    """The forward model matched to the production biaxial test (:func:`pembjax.scenes.biaxial.biaxial_test`),
    for calibrating against curves that test (or a laboratory's quasi-static test) produced: its default
    inertial number and damping frame, and record blocks of at most ``record_steps`` steps.

    Measured at 200 mm (benchmarks/calibration.md, "Against the production test"): the model's own error
    against the production test on the same packings is dominated by the rate -- at twice the production
    inertial number the eps_v misfit at 20 kPa is 12 % of its range, at the production rate 2.5 % -- and
    blocks of ~108 steps keep the truncated derivative usable (431-step blocks gave gradient norms of
    ~1e3). Other keywords go to :func:`make_problem`.
    """
    kw.setdefault("inertial_number", biaxial_default("inertial_number"))
    kw.setdefault("damping_frame", biaxial_default("damping_frame"))
    return make_problem(
        packings,
        width,
        height,
        confining,
        axial_strain=axial_strain,
        record_steps=record_steps,
        consolidation_steps=consolidation_steps,
        preconsolidation_steps=preconsolidation_steps,
        **kw,
    )


def smooth_options(pb: "BiaxialProblem") -> dict:
    """The smooth model's choices of the engine's step (:mod:`pembjax.dem.damping`, Config fields):
    tanh(v / v_eps) damping of forces (tanh(omega / w_eps), w_eps = v_eps / mean radius, of torques) and a
    fixed servo contact count (``Params.servo_contacts``, ``pb.info["n_ref"]``). Empty when ``v_eps`` = 0
    (the production cycle, sign(v))."""
    if not pb.v_eps:
        return {}
    return dict(
        damping_law="tanh",
        damping_v_eps=pb.v_eps,
        damping_w_eps=pb.v_eps / float(pb.info["d_mean"] / 2),
        servo_stiffness="fixed",
    )


def _steps(pb):
    """The engine's batched steps of the consolidation and shear phases, with :func:`smooth_options`."""
    opts = smooth_options(pb)
    return engine.make_batched_step(pb.cfg_c.replace(**opts)), engine.make_batched_step(pb.cfg_s.replace(**opts))


def _servo_counts(pb, params):
    """``params`` with the fixed servo contact counts of the smooth model (unchanged without it)."""
    if not pb.v_eps:
        return params
    return params.replace(servo_contacts=jnp.asarray(pb.info["n_ref"]))


def _wall_counts(states, gap=0.1):
    """(B, W) number of disks within (1 + gap) r of each wall (at least 1): the servo's contact count."""
    pos = np.asarray(states.pos)
    r = np.asarray(states.radius)
    p0 = np.asarray(states.wall_p0)
    p1 = np.asarray(states.wall_p1)
    t = p1 - p0
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    nrm = np.stack([-t[..., 1], t[..., 0]], axis=-1)  # left normal = inside
    d = np.einsum("bnk,bwk->bnw", pos, nrm) - np.einsum("bwk,bwk->bw", p0, nrm)[:, None, :]
    return np.maximum(np.sum(d < (1 + gap) * r[..., None], axis=1), 1).astype(float)


# ------------------------------------------------------------------------------------------------------
# ------------------------------------------------------------------------------------------------------


def _with_theta(p, theta):
    B, W = p.wall_kn.shape
    kn, ks, mu = theta[0], theta[1], theta[2]
    one = jnp.ones((B,), p.kn.dtype)
    return p.replace(
        kn=kn * one, ks=ks * one, mu=mu * one, wall_kn=kn * jnp.ones((B, W)), wall_ks=ks * jnp.ones((B, W))
    )


def make_forward(
    problem: BiaxialProblem,
    *,
    checkpoint: bool = True,
    consolidation_block: int = 500,
    tangent_decay: Optional[float] = None,
    devices: Optional[Sequence] = None,
) -> Callable:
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
    ``devices`` (default: one): with several, the batch's members are split over them with
    :func:`jax.shard_map` (padded to a multiple of their number with copies of the last member, which are
    dropped); each member is an independent simulation, so the numbers equal the unsplit run's to roundoff
    (other compiled shapes, not bit for bit; chaos grows that over a long run). On a CPU,
    ``jax.config.update("jax_num_cpu_devices", N)`` before JAX's first operation (or ``XLA_FLAGS=
    --xla_force_host_platform_device_count=N``) gives N devices, one per core (benchmarks/calibration.md,
    "Third pass": 1.48x on two cores).
    """
    if tangent_decay is None:
        tangent_decay = problem.tangent_decay
    tangent_decay = float(tangent_decay)
    pb = problem
    step_c, step_s = _steps(pb)
    obs = jax.vmap(bw.observe_walls)
    nblk, rem = divmod(pb.consolidation_steps, consolidation_block)
    S, P, R = len(pb.confining), pb.n_packings, pb.n_records

    def decay(st):
        if tangent_decay >= 1.0:
            return st
        sg = jax.lax.stop_gradient(st)
        return jax.tree_util.tree_map(
            lambda a, b: b + tangent_decay * (a - b) if jnp.issubdtype(a.dtype, jnp.floating) else a, st, sg
        )

    def blocks(step, st, pr, n_blocks, length, observe):
        return engine.scan_observe(step, st, pr, n_blocks, length, observe, checkpoint=checkpoint, between=decay)

    def members(theta, state0, params_c, params_s):
        """The records (B_local, R + 1) and overflow flags (B_local,) of a slice of the batch."""
        prc, prs = _with_theta(params_c, theta), _with_theta(params_s, theta)  # servo counts set in args0
        st = state0
        if rem:
            st = engine.scan_steps(step_c, st, prc, rem)
        if nblk:
            st, _ = blocks(step_c, st, prc, nblk, consolidation_block, lambda s: None)
        st = st.replace(wall_vel=jnp.zeros_like(st.wall_vel))
        rec0 = obs(st)
        st_f, recs = blocks(step_s, st, prs, R, pb.every, obs)
        rec = {k: jnp.concatenate([rec0[k][:, None], recs[k].T], axis=1) for k in rec0}  # (B, R+1)
        return rec, st_f.overflow | st.overflow

    B = pb.batch
    args0 = (pb.state0, _servo_counts(pb, pb.params_c), _servo_counts(pb, pb.params_s))
    n_dev = 1 if devices is None else len(devices)
    if n_dev > 1:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        Bp = -(-B // n_dev) * n_dev
        pad = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], Bp - B, axis=0)]) if Bp > B else x  # noqa: E731
        mesh = Mesh(np.array(devices), ("batch",))
        sh = NamedSharding(mesh, PartitionSpec("batch"))
        args0 = jax.device_put(jax.tree_util.tree_map(pad, args0), sh)
        spec = PartitionSpec("batch")
        run = jax.shard_map(
            members, mesh=mesh, in_specs=(PartitionSpec(), spec, spec, spec), out_specs=(spec, spec), check_vma=False
        )
    else:
        run = members

    def forward(theta):
        theta = jnp.asarray(theta)
        rec, overflow = run(theta, *args0)
        rec = {k: v[:B] for k, v in rec.items()}
        s1, s3, w, h = bw.wall_stresses(rec)
        eps_a = 1 - h / h[:, :1]
        eps_v = 1 - (w * h) / (w[:, :1] * h[:, :1])
        q = s1 - s3
        m = lambda x: x.reshape(P, S, R + 1)  # noqa: E731
        curves = dict(
            eps_a=m(eps_a).mean(0),
            q=m(q).mean(0),
            eps_v=m(eps_v).mean(0),
            eps_a_members=m(eps_a),
            q_members=m(q),
            eps_v_members=m(eps_v),
        )
        aux = dict(overflow=overflow.any(), sigma3_c=s3[:, 0], sigma1_c=s1[:, 0])
        return curves, aux

    return forward
