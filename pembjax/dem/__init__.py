"""2D disk DEM engine (PFC2D conventions), jit-compiled, vmap-able and differentiable.

Layers:

- :mod:`~pembjax.dem.types`      static :class:`Config`, traced :class:`Params`, evolving :class:`State`
- :mod:`~pembjax.dem.contact`    linear contact law with Coulomb friction and shear history
- :mod:`~pembjax.dem.walls`      segment/plane walls, prescribed and servo motion
- :mod:`~pembjax.dem.neighbors`  cell list -> id-sorted Verlet neighbour list, history remapping
- :mod:`~pembjax.dem.stiffness`  uniform or per-particle kn/ks/mu (the one place that decides)
- :mod:`~pembjax.dem.damping`    local-damping laws (``Config.damping_law``: PFC sign, smooth tanh)
- :mod:`~pembjax.dem.engine`     the cycle: ``make_step`` / scans / ``reallocate``
- :mod:`~pembjax.dem.initial_state` ``init_state`` (validation, then the first neighbour list)
- :mod:`~pembjax.dem.parameters` ``make_params`` and ``check_params`` (parameters a Config compiles out)
- :mod:`~pembjax.dem.timestep`   critical time-step estimate and check
- :mod:`~pembjax.dem.runner`     host chunk runner: checks, re-allocation, progress, checkpoints
- :mod:`~pembjax.dem.run_checkpoints` the runner's checkpoint files: key, save, load
- :mod:`~pembjax.dem.scene`      numpy-facing builder for scripting
- :mod:`~pembjax.dem.observables` energies, contact lists, stresses
"""

from pembjax.dem.types import FIXED, PLANE, SEGMENT, SERVO, VELOCITY, Config, Params, State, WallSpec
from pembjax.dem.engine import (
    check_params,
    make_batched_step,
    make_params,
    make_step,
    physics_step,
    rebuild,
    reallocate,
    scan_observe,
    scan_steps,
    start_from_synchronous,
)
from pembjax.dem.initial_state import init_state
from pembjax.dem.timestep import TimeStepError, check_timestep, critical_timestep
from pembjax.dem.runner import RunResult, SimulationError, run
from pembjax.dem.scene import Scene
from pembjax.dem import observables

__all__ = [
    "Config",
    "Params",
    "State",
    "WallSpec",
    "FIXED",
    "VELOCITY",
    "SERVO",
    "SEGMENT",
    "PLANE",
    "init_state",
    "make_params",
    "check_params",
    "make_step",
    "make_batched_step",
    "physics_step",
    "rebuild",
    "reallocate",
    "start_from_synchronous",
    "scan_steps",
    "scan_observe",
    "TimeStepError",
    "check_timestep",
    "critical_timestep",
    "RunResult",
    "SimulationError",
    "run",
    "Scene",
    "observables",
]
