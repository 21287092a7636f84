"""Host-side estimate of the memory a DEM scene needs (to refuse sizes that cannot fit, before work).

The estimate counts the arrays of :class:`pembjax.dem.types.State` for ``n`` disks with a neighbour
capacity ``K`` (slot-major ``(K, N)`` arrays: partner ids int32, shear and normal force), ``W`` walls
(``(N, W)`` wall shear and normal force) and the per-disk vectors (position, velocity, angle, spin,
force, torque, radius, mass, inertia, reference position), and multiplies it by the copies a run holds
at once: the chunk's input and output state plus the step's per-slot temporaries (relative positions,
overlaps, forces: about ``PAIR_TEMPORARIES`` more ``(K, N)`` float arrays). It is an estimate of the
order of magnitude and an under-estimate of the peak (JAX's runtime, the compiled programs and host
copies are not counted): a size it refuses cannot run; a size it accepts may still be too large.
"""

from __future__ import annotations

from collections.abc import Sequence

from pembjax.study import DIAMETERS, POROSITY

#: per-disk float vectors of a State: pos 2, vel 2, angle, omega, force 2, torque, radius, mass,
#: inertia, pos_ref 2
PER_DISK_FLOATS = 14
#: extra (K, N) float arrays alive inside one step (pair geometry, forces, history remapping)
PAIR_TEMPORARIES = 12
#: the study's 3/4/5 mm mix has r_max / r_min = 5/3: the engine never allocates fewer slots than
#: ceil(6 r_max / r_min) = 10 (pembjax.dem.scene.measure_capacities); 16 is typical after padding
DEFAULT_CAPACITY = 16


def estimate_bytes(
    n: int, *, nbr_capacity: int = DEFAULT_CAPACITY, n_walls: int = 4, batch: int = 1, float_bytes: int = 8
) -> int:
    """Estimated bytes of device memory for ``batch`` scenes of ``n`` disks each."""
    n, K, W = int(n), int(nbr_capacity), int(n_walls)
    state = n * (PER_DISK_FLOATS * float_bytes + K * (4 + 2 * float_bytes) + 2 * W * float_bytes)
    temporaries = n * K * PAIR_TEMPORARIES * float_bytes
    return int(batch) * (2 * state + temporaries)


def disks_in_area(area: float, porosity: float = POROSITY, diameters: Sequence[float] = DIAMETERS) -> float:
    """Number of disks of the study's mix (equal area fractions) filling ``area`` [m^2] at ``porosity``."""
    import math

    # equal area fractions: number fraction ~ 1/d^2, so the mean disk area by number is the harmonic mean
    mean_area = len(diameters) / sum(1.0 / (math.pi * d * d / 4.0) for d in diameters)
    return (1.0 - porosity) * float(area) / mean_area
