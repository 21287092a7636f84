"""The result of a biaxial test (:func:`pembjax.scenes.biaxial.biaxial_test`): :class:`BiaxialResult`,
its curves and derived values (SI units, compression positive) with their JSON form, and :func:`monotonic`,
its curves without the unload-reload loop. numpy only.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np


@dataclass
class BiaxialResult:
    """Curves and derived values of a biaxial test (SI units; stresses in Pa, compression positive).

    Arrays with two axes are (confining stress, record).
    """

    confining: np.ndarray
    axial_strain: np.ndarray
    volumetric_strain: np.ndarray
    sigma1: np.ndarray
    sigma3: np.ndarray
    q: np.ndarray
    peak_q: np.ndarray
    peak_friction_angle_deg: np.ndarray
    residual_q: np.ndarray
    initial_modulus: np.ndarray  # E50 = (q_peak / 2) / eps_a at q_peak / 2 [Pa]
    # the study's friction angle: eq. 4 with c = 0, the envelope through the origin over the peak states
    friction_angle_deg: float
    friction_angle_se_deg: float
    # the Mohr-Coulomb fit with a free cohesion over the peak states (not the study's definition)
    mohr_coulomb_friction_angle_deg: float
    mohr_coulomb_friction_angle_se_deg: float
    cohesion_pa: float
    cohesion_se_pa: float
    porosity: float
    platen_speed: float
    inertial_number: np.ndarray
    n_particles: int
    steps: dict = field(default_factory=dict)
    wall_time_s: dict = field(default_factory=dict)
    # eq. 4 at the residual state (mean q and sigma_3 over the last 10 % of the records), per sigma_3
    residual_friction_angle_deg: np.ndarray = None
    # sigma_1 from the floor's force (the top platen's is ``sigma1``); they differ by the net force on the
    # particles (inertia, and PFC's local damping on the absolute velocity: ``damping_frame="absolute"``)
    sigma1_floor: np.ndarray = None
    # mean floor force / mean top-platen force over the loading up to the peak of q, per sigma_3 (1 in
    # a quasi-static test)
    floor_over_top_to_peak: np.ndarray = None
    damping_frame: str = "affine"
    # the unload-reload loop (``unload_reload`` of ``biaxial_test``), else None: dict of per-sigma_3
    # arrays ``modulus`` E_ur [Pa] and ``poisson`` nu_ur [-] of the unloading branch, the loop's ``at``
    # and ``strain`` [-], and the record indices ``start``, ``turn``, ``end`` (unloading from start to turn,
    # reloading from turn to end); :func:`monotonic` gives the curves without the loop
    unload_reload: dict | None = None

    def to_json(self) -> dict:
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, dict):
                v = {k: x.tolist() if isinstance(x, np.ndarray) else x for k, x in v.items()}
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        return out


def monotonic(res: BiaxialResult, name: str = "q") -> np.ndarray:
    """The records of ``name`` (an attribute of shape (S, R + 1): ``q``, ``axial_strain``, ...) without
    the unload-reload loop's records (those after its start up to its end), so that the axial strain
    grows monotonically; the arrays themselves when the test had no loop."""
    a = np.asarray(getattr(res, name))
    if not res.unload_reload:
        return a
    i0, i1 = int(res.unload_reload["start"]), int(res.unload_reload["end"])
    return np.concatenate([a[:, : i0 + 1], a[:, i1 + 1 :]], axis=1)
