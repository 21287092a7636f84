"""The outcome of a trapdoor test: :class:`TrapdoorResult` (its JSON summary) and :func:`result_to_npz`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Optional

import numpy as np


@dataclass
class TrapdoorResult:
    """Outcome of :func:`trapdoor_test` (SI units: m, N per m of thickness, Pa, N/m^3, s)."""

    s: float
    b: float
    h: float
    n_particles: int
    weight: float  # W [N/m]
    surface: float  # mean surface height after settling [m]
    porosity: float  # interior porosity after settling
    unit_weight: float  # from the sigma_zz - depth slope [N/m^3]
    unit_weight_mean: float  # W / (s * surface) [N/m^3]
    equilibrium_imbalance: float  # |sum F_y - W| / W after settling
    stress_y: np.ndarray  # band centres [m]
    stress_zz: np.ndarray  # sigma_zz per band [Pa]
    stress_xx: np.ndarray  # sigma_xx per band [Pa]
    speed: float  # trapdoor speed [m/s]
    inertial_number: float
    free_fall_lag: float  # v^2 / (2 (1 - alpha) g) [m]
    # records while the door moves (first entry: before lowering)
    delta: np.ndarray  # trapdoor displacement per record [m]
    pile_force: np.ndarray  # F_p [N/m]
    trapdoor_force: np.ndarray  # F_t [N/m]
    efficacy: np.ndarray  # E = F_p / W
    pile_stress: np.ndarray  # F_p / b [Pa]
    soil_stress: np.ndarray  # F_t / (s - b) [Pa]
    support: np.ndarray  # (F_p + F_t) / W (< 1 while damping carries moving fill)
    # equilibrium records after each stage (door held; first entry: before lowering)
    held_delta: np.ndarray
    held_efficacy: np.ndarray
    held_pile_stress: np.ndarray
    held_soil_stress: np.ndarray
    held_support: np.ndarray
    positions_start: np.ndarray  # (N, 2) at the start of lowering
    positions_end: np.ndarray  # (N, 2) at delta_max
    radii: np.ndarray
    displacement: dict  # :func:`displacement_field` at delta_max
    surfaces: dict  # :func:`failure_surfaces` of the final displacement field
    external_failure_surface: bool
    theta_deg: Optional[float]  # inclination of the straight external surface [deg]
    k_external: Optional[float]  # sigma_xx / sigma_zz around the external surface (final state)
    field_initial: dict  # :func:`stress_field` before lowering
    field_final: dict  # :func:`stress_field` at delta_max
    steps: dict = field(default_factory=dict)
    wall_time_s: dict = field(default_factory=dict)
    sample_info: dict = field(default_factory=dict)
    config: object = None  # final DEM Config, State and Params (for further analysis)
    state: object = None
    params: object = None
    checkpoint: dict = field(default_factory=dict)  # dir, resumed (phases found saved) when checkpointed

    @property
    def area_ratio(self) -> float:
        return self.b / self.s

    @property
    def h_exceeds_clear_span(self) -> bool:
        """h > s - b: where the study finds external failure surfaces (nominal h; h = s - b within 1e-9
        relative, e.g. 0.04 vs 0.06 - 0.02 in binary floating point, counts as not greater)."""
        return bool(self.h > (self.s - self.b) * (1.0 + 1e-9))

    @property
    def external_matches_study(self) -> bool:
        """Whether the DEM's external surface yes/no agrees with the study's rule (surface iff h > s - b)."""
        return bool(self.external_failure_surface == self.h_exceeds_clear_span)

    @property
    def external_criteria(self) -> dict | None:
        """The numbers that decided ``external_failure_surface`` (``external_criteria`` of
        :func:`~pembjax.scenes.trapdoor.analysis.failure_surfaces`; None for surfaces made without it)."""
        c = self.surfaces.get("external_criteria") if self.surfaces else None
        return dict(c) if c is not None else None

    @property
    def final(self) -> tuple[float, float, float]:
        """(E, pile stress, soil stress) at delta_max: held equilibrium if there is one, else moving."""
        if len(self.held_delta) > 1:
            return (float(self.held_efficacy[-1]), float(self.held_pile_stress[-1]), float(self.held_soil_stress[-1]))
        return float(self.efficacy[-1]), float(self.pile_stress[-1]), float(self.soil_stress[-1])

    def summary(self) -> dict:
        """JSON-ready dict of the scalar results and the E(delta) curves (no per-particle arrays).

        ``efficacy`` is E at delta_max at equilibrium (door held) when the run held, else while moving.
        """
        E, pp, ps = self.final
        return dict(
            s=self.s,
            b=self.b,
            h=self.h,
            n_particles=self.n_particles,
            delta_max=float(self.delta[-1]),
            efficacy=E,
            efficacy_moving=float(self.efficacy[-1]),
            efficacy_initial=float(self.efficacy[0]),
            external_failure_surface=self.external_failure_surface,
            theta_deg=self.theta_deg,
            k_external=self.k_external,
            h_gt_s_minus_b=self.h_exceeds_clear_span,
            external_matches_study=self.external_matches_study,
            external_outward_reach=self.surfaces.get("outward_reach"),
            external_criteria=self.external_criteria,
            external_reason=(self.external_criteria or {}).get("reason"),
            k_initial_mean=_nanmean_or_none(self.field_initial["k"]),
            k_final_mean=_nanmean_or_none(self.field_final["k"]),
            support_moving_min=float(np.min(self.support)),
            support_moving_final=float(self.support[-1]),
            area_ratio=self.area_ratio,
            unit_weight=self.unit_weight,
            unit_weight_mean=self.unit_weight_mean,
            weight=self.weight,
            surface=self.surface,
            porosity=self.porosity,
            equilibrium_imbalance=self.equilibrium_imbalance,
            speed=self.speed,
            inertial_number=self.inertial_number,
            free_fall_lag=self.free_fall_lag,
            pile_stress_initial=float(self.pile_stress[0]),
            pile_stress_final=pp,
            soil_stress_initial=float(self.soil_stress[0]),
            soil_stress_final=ps,
            curve=dict(
                delta=self.delta.tolist(),
                efficacy=self.efficacy.tolist(),
                support=self.support.tolist(),
                pile_force=self.pile_force.tolist(),
                trapdoor_force=self.trapdoor_force.tolist(),
            ),
            held=dict(
                delta=self.held_delta.tolist(),
                efficacy=self.held_efficacy.tolist(),
                support=self.held_support.tolist(),
                pile_stress=self.held_pile_stress.tolist(),
                soil_stress=self.held_soil_stress.tolist(),
            ),
            steps=self.steps,
            wall_time_s=self.wall_time_s,
        )


def _nanmean_or_none(a):
    a = np.asarray(a, float)
    return float(np.nanmean(a)) if np.any(np.isfinite(a)) else None


def result_to_npz(result: TrapdoorResult, path: str) -> None:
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
    for k in ("external", "internal", "external_accepted", "external_rejected"):
        if k not in result.surfaces:
            continue
        arrays[f"surfaces_{k}"] = np.asarray(result.surfaces[k], float).reshape(-1, 2)
    np.savez(path, **arrays)
