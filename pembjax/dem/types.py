"""Data types of the DEM engine: static configuration, traced parameters, and the simulation state.

Three kinds of data, kept apart on purpose:

* :class:`Config` -- *static*, hashable: array shapes (particle count, neighbour capacity, grid),
  which physics is compiled in (gravity, walls, servo, dashpots, rotation, local damping), the step's
  named choices (the local-damping law, the servo-stiffness rule) and the precision. One compiled
  program per ``Config``.
* :class:`Params` -- *traced* pytree of physical parameters (kn, ks, mu, damping, gravity, dt,
  wall stiffness and speeds, servo targets). Changing a value never recompiles; ``jax.vmap`` and
  ``jax.grad`` work over any leaf.
* :class:`State` -- *traced* pytree of everything that evolves (positions, velocities, contact
  history, neighbour list, walls) plus per-particle constants (radius, mass, inertia).

Units are SI throughout: m, s, kg, N, N/m, Pa. Disks have unit thickness (1 m) as in PFC2D, so a
disk of radius r and density rho has mass rho*pi*r^2 [kg] and moment of inertia m r^2 / 2 [kg m^2].
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Optional, Tuple

import jax

# Wall kinds (static per wall)
SEGMENT = 0  # finite two-sided segment p0 -> p1 (contacts with its end points act as corners)
PLANE = 1  # infinite one-sided line through p0 along p1 - p0; the inside is on its left

# Wall motion modes (static per wall)
FIXED = 0  # does not move (prescribed velocity is ignored)
VELOCITY = 1  # moves with the prescribed velocity params.wall_velocity[w]
SERVO = 2  # servo-controlled along its servo direction to hold a target normal force


@dataclass(frozen=True)
class WallSpec:
    """Static description of one wall (geometry enters :class:`State`, numbers :class:`Params`).

    kind: ``SEGMENT`` or ``PLANE``; mode: ``FIXED``, ``VELOCITY`` or ``SERVO``.
    servo_length_walls: for a servo wall, the target force is stress x length. ``None`` uses the
    fixed length ``params.servo_length[w]`` [m]; a pair ``(a, b)`` uses the current distance between
    the mid-points of walls a and b measured along wall a's servo direction (e.g. the lateral walls of
    a biaxial test use the gap between the platens).
    """

    kind: int = SEGMENT
    mode: int = FIXED
    servo_length_walls: Optional[Tuple[int, int]] = None
    name: str = ""


@dataclass(frozen=True)
class Config:
    """Static configuration: shapes and compiled-in physics. Hashable; one program per Config.

    Attributes
    ----------
    n: number of particles.
    nbr_capacity: neighbour slots per particle (K); overflow is detected and the runner re-allocates.
    pair_capacity: pairs in the pair list (P, each listed pair once); overflow handled likewise.
    wall_capacity: particles listed per wall as its contact candidates (Cw); overflow handled likewise.
    cell_capacity: particles per grid cell in the neighbour search; overflow detected likewise.
    box: (xlo, xhi, ylo, yhi) [m] of the neighbour grid; particles leaving it are reported.
    cell_size: grid spacing [m] (>= 2 r_max + skin).
    skin: Verlet skin [m]; the list is rebuilt when a particle moved more than skin/2.
    walls: tuple of :class:`WallSpec`.
    gravity, rotation, dashpots, local_damping: which physics to compile in.
    friction: tangential contact forces compiled in (default). ``False`` compiles them out for
        frictionless scenes (mu = 0 for particles and walls, as the sample preparations use): no
        tangential spring, no shear history carried at rebuilds; the forces equal those of mu = 0.
    damping_frame: None (default, PFC's convention) or four wall indices ``(left, right, floor, top)`` of
        plane walls that bound the sample: local damping then acts on each particle's velocity relative
        to the affine field those walls impose (x-velocity interpolated linearly between the left and
        right walls' velocities, y-velocity between the floor's and the top's), not on its absolute
        velocity, so that it damps the non-affine motion only and puts no drag on a deformation the
        walls prescribe (see :func:`pembjax.dem.walls.affine_velocity`). Rotations are damped as before.
    uniform_stiffness: particle kn/ks/mu are scalars (no per-particle gathers in the pair kernel;
        :mod:`pembjax.dem.stiffness` decides).
    rebuild_every: 0 = rebuild by the skin criterion; k > 0 = rebuild unconditionally every k steps.
    dtype: "float64" (default) or "float32".
    contact_dtype: None (default: the contact law in ``dtype``) or ``"float32"`` with ``dtype="float64"``:
        the **mixed-precision mode** -- positions, velocities, the pair geometry (separation, overlap,
        unit normal), the shear springs' accumulation and the integration stay float64; the contact law on
        the pair list (forces, Coulomb cap), its per-pair outputs and the gather of the pair forces onto
        the particles run in float32, and the summed force is cast back to float64. Wall contacts stay in
        ``dtype``. Its error against float64 is measured in benchmarks/mixed_precision.md (as
        accurate as float64 over whole scenes, 1.07-1.09x per step, no faster in the trapdoor scene).

    Named choices of the step (static, like the flags above; the defaults are the engine's PFC cycle,
    bit for bit; see :mod:`pembjax.dem.damping` and :func:`pembjax.dem.walls.servo_stiffness`):

    damping_law: the direction factor of the local damping F_d = -alpha |F| s(v): ``"sign"`` (PFC,
        s = sign(v), default) or ``"tanh"`` (s = tanh(v / damping_v_eps) for forces and
        tanh(omega / damping_w_eps) for torques: continuous, with a viscous linearisation, for
        derivatives). Only with ``local_damping=True``.
    damping_v_eps, damping_w_eps: widths [m/s], [rad/s] of the ``"tanh"`` law (> 0 and finite; 0 with
        ``"sign"``).
    servo_stiffness: the contact stiffness K_c in a servo wall's gain a / (K_c dt): ``"contacts"``
        (default: summed over the wall's current contacts) or ``"fixed"`` (``params.servo_contacts`` x the
        particle-wall contact stiffness: a fixed contact count, so that the gain does not jump when a
        contact opens or closes). ``"fixed"`` needs a servo wall.
    """

    n: int
    nbr_capacity: int
    cell_capacity: int
    box: Tuple[float, float, float, float]
    cell_size: float
    skin: float
    pair_capacity: int = 0
    wall_capacity: int = 0
    walls: Tuple[WallSpec, ...] = ()
    gravity: bool = True
    rotation: bool = True
    friction: bool = True
    dashpots: bool = False
    local_damping: bool = True
    damping_frame: Optional[Tuple[int, int, int, int]] = None
    uniform_stiffness: bool = True
    rebuild_every: int = 0
    dtype: str = "float64"
    damping_law: str = "sign"
    damping_v_eps: float = 0.0
    damping_w_eps: float = 0.0
    servo_stiffness: str = "contacts"
    contact_dtype: Optional[str] = None

    @property
    def n_walls(self) -> int:
        return len(self.walls)

    @property
    def has_servo(self) -> bool:
        return any(w.mode == SERVO for w in self.walls)

    @property
    def grid_shape(self) -> Tuple[int, int]:
        xlo, xhi, ylo, yhi = self.box
        nx = max(1, int(-(-(xhi - xlo) // self.cell_size)))
        ny = max(1, int(-(-(yhi - ylo) // self.cell_size)))
        return nx, ny

    def __post_init__(self):
        if self.damping_frame is not None:
            f = tuple(int(i) for i in self.damping_frame)
            if len(f) != 4 or len(set(f)) != 4 or not all(0 <= i < len(self.walls) for i in f):
                raise ValueError(
                    "damping_frame must be four distinct wall indices (left, right, floor, top) "
                    f"in [0, {len(self.walls) - 1}]; got {self.damping_frame}"
                )
            if any(self.walls[i].kind != PLANE for i in f):
                raise ValueError(f"damping_frame walls must be plane walls; got {self.damping_frame}")
            object.__setattr__(self, "damping_frame", f)
        if self.pair_capacity <= 0:  # default: every slot of a half-full list
            object.__setattr__(self, "pair_capacity", max(1, (self.n * self.nbr_capacity) // 2 + 1))
        if self.wall_capacity <= 0 or self.wall_capacity > self.n:  # default (and most): every particle
            object.__setattr__(self, "wall_capacity", self.n)
        _check_step_options(self)

    def replace(self, **kw) -> "Config":
        return dataclasses.replace(self, **kw)


DAMPING_LAWS = ("sign", "tanh")
SERVO_STIFFNESS_RULES = ("contacts", "fixed")
# the step's named choices at their defaults (checkpoint keys leave these out, so that checkpoints written
# before the choices existed still resume)
STEP_OPTION_DEFAULTS = dict(
    damping_law="sign",
    damping_v_eps=0.0,
    damping_w_eps=0.0,
    servo_stiffness="contacts",
    friction=True,
    contact_dtype=None,
)
CONTACT_DTYPES = (None, "float32")


def _check_step_options(c: "Config") -> None:
    """Refuse unknown named choices, and choices that the rest of the Config compiles out (ValueError
    naming the field)."""
    if c.damping_law not in DAMPING_LAWS:
        raise ValueError(f"damping_law must be one of {DAMPING_LAWS}; got {c.damping_law!r}")
    widths = (("damping_v_eps", c.damping_v_eps, "m/s"), ("damping_w_eps", c.damping_w_eps, "rad/s"))
    if c.damping_law == "tanh":
        if not c.local_damping:
            raise ValueError("damping_law='tanh' needs local_damping=True (the Config compiles no local damping)")
        for name, v, unit in widths:
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0 {unit} and finite with damping_law='tanh'; got {v!r}")
    else:
        for name, v, unit in widths:
            if v != 0:
                raise ValueError(
                    f"{name} is the width of damping_law='tanh'; the Config has damping_law="
                    f"{c.damping_law!r}, so it must be 0 (got {v!r} {unit})"
                )
    if c.servo_stiffness not in SERVO_STIFFNESS_RULES:
        raise ValueError(f"servo_stiffness must be one of {SERVO_STIFFNESS_RULES}; got {c.servo_stiffness!r}")
    if c.servo_stiffness == "fixed" and not c.has_servo:
        raise ValueError("servo_stiffness='fixed' needs a servo wall (the Config has none)")
    if c.contact_dtype not in CONTACT_DTYPES:
        raise ValueError(f"contact_dtype must be None or 'float32'; got {c.contact_dtype!r}")
    if c.contact_dtype == "float32" and c.dtype != "float64":
        raise ValueError(
            f"contact_dtype='float32' is the mixed mode of dtype='float64'; the Config has dtype="
            f"{c.dtype!r} (its contact law is already in that dtype: leave contact_dtype None)"
        )


def _register(cls, data, meta=()):
    return jax.tree_util.register_dataclass(cls, data_fields=list(data), meta_fields=list(meta))


@dataclass
class Params:
    """Traced physical parameters (SI units). Any leaf may be batched with ``vmap`` or differentiated.

    kn, ks: particle normal/shear stiffness [N/m], scalar or (N,); contact stiffness is the series
        combination k_A k_B / (k_A + k_B) (PFC, study eq. 3).
    mu: particle friction coefficient [-], scalar or (N,); contact friction is min(mu_A, mu_B).
    damping: local (Cundall) damping coefficient alpha [-] (0.7 in the study).
    beta_n, beta_s: critical-damping ratios of the optional normal/shear dashpots [-].
    gravity: (2,) body acceleration [m/s^2].
    dt: time step [s].
    wall_kn, wall_ks, wall_mu: (W,) wall stiffness [N/m] (combined in series with the particle's)
        and friction (contact friction is min(mu_particle, mu_wall)).
    wall_velocity: (W, 2) prescribed velocity [m/s] of VELOCITY walls.
    servo_stress: (W,) target normal stress [Pa] of SERVO walls (force = stress x length x 1 m).
    servo_length: (W,) fixed length [m] used when a servo wall has no ``servo_length_walls``.
    servo_gain: (W,) relaxation factor a in G = a / (K_c dt) [-].
    servo_vmax: (W,) speed cap [m/s].
    servo_contacts: (W,) contact count [-] of the ``Config(servo_stiffness="fixed")`` rule (K_c =
        servo_contacts x the particle-wall contact stiffness); unused (1) with the default rule.
    """

    kn: jax.Array
    ks: jax.Array
    mu: jax.Array
    damping: jax.Array
    beta_n: jax.Array
    beta_s: jax.Array
    gravity: jax.Array
    dt: jax.Array
    wall_kn: jax.Array
    wall_ks: jax.Array
    wall_mu: jax.Array
    wall_velocity: jax.Array
    servo_stress: jax.Array
    servo_length: jax.Array
    servo_gain: jax.Array
    servo_vmax: jax.Array
    servo_contacts: jax.Array

    def replace(self, **kw) -> "Params":
        return dataclasses.replace(self, **kw)


_register(Params, [f.name for f in dataclasses.fields(Params)])


@dataclass
class State:
    """Everything that evolves, plus per-particle constants. Velocities are half-step (leapfrog).

    pos (N,2) [m], vel (N,2) [m/s] at t - dt/2, angle (N,) [rad], omega (N,) [rad/s] at t - dt/2,
    force (N,2) [N] and torque (N,) [N m]: resultant contact + wall + body force of the last step
    (without local damping), evaluated at that step's starting positions x_n = pos - vel dt (as are
    fn, shear, wall_fn, wall_force), radius (N,) [m], mass (N,) [kg], inertia (N,) [kg m^2],
    nbr (K,N) int32 partner ids, slot-major (column i lists the partners of particle i, sorted
    ascending, padded with N); pairs (2,P) int32 the listed pairs (i, j), i < j, each once, padded with
    N; pair_slot (K,N) int32 the pair of each slot of ``nbr`` (P for an empty slot); shear (P,)
    tangential spring displacement [m] per pair (along t = (-n_y, n_x), n from i to j; the same for
    both particles); fn (P,) normal contact force magnitude [N] per pair of the last step (for
    outputs; :func:`pembjax.dem.neighbors.full_view` shows both per slot of ``nbr``); pos_ref (N,2) positions
    at the last rebuild; wall_p0, wall_p1 (W,2) [m] current wall
    geometry; wall_ref (W,2) [m] ``wall_p0`` at the last rebuild; wall_cand (W,Cw) int32 the contact
    candidates of each wall (the particles within radius + skin of it at the last rebuild, ascending,
    padded with N); wall_vel (W,2) [m/s] wall velocity of the last step; wall_shear (N,W) [m] particle-wall
    shear history; wall_fn (N,W) [N] particle-wall normal force; wall_force (W,2) [N] force exerted by
    the particles on each wall; step (int), time [s]; overflow (bool, sticky: neighbour or cell
    capacity exceeded at some rebuild since it was cleared); n_rebuilds (int).
    """

    pos: jax.Array
    vel: jax.Array
    angle: jax.Array
    omega: jax.Array
    force: jax.Array
    torque: jax.Array
    radius: jax.Array
    mass: jax.Array
    inertia: jax.Array
    nbr: jax.Array
    pairs: jax.Array
    pair_slot: jax.Array
    shear: jax.Array
    fn: jax.Array
    pos_ref: jax.Array
    wall_p0: jax.Array
    wall_p1: jax.Array
    wall_ref: jax.Array
    wall_cand: jax.Array
    wall_vel: jax.Array
    wall_shear: jax.Array
    wall_fn: jax.Array
    wall_force: jax.Array
    step: jax.Array
    time: jax.Array
    overflow: jax.Array
    n_rebuilds: jax.Array

    def replace(self, **kw) -> "State":
        return dataclasses.replace(self, **kw)


_register(State, [f.name for f in dataclasses.fields(State)])
