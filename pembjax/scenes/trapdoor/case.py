"""The options of one trapdoor run: :class:`TrapdoorCase`, its validation and its checkpoint key.

One frozen dataclass holds every option of :func:`pembjax.scenes.trapdoor.trapdoor_test` that changes
the numbers (SI units: m, m/s, N/m, kg/m^3, s). It is at once

* the options of the library function (``trapdoor_test(case)``, or the keyword form
  ``trapdoor_test(s, h, b, delta_max=...)``, which builds the case through :meth:`TrapdoorCase.from_options`);
* what the CLI builds from its arguments (:func:`pembjax.scenes.trapdoor.case_cli.case_from_args`; the
  fields the CLI leaves at their defaults are listed there, ``FIXED_BY_CLI``);
* the checkpoint key (:meth:`TrapdoorCase.key`): the JSON-ready dict of the checkpoint folder's
  ``case.json`` and of its ``sample.npz``.

The fields marked ``analysis`` (``grid_cell``, ``f_external``, ``f_internal``, ``reference``) change
the failure-surface analysis only, after the trajectory: they are not in the key, so a finished
checkpoint folder can be analysed again with other thresholds without stepping.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from pembjax import checkpoints
from pembjax.dem.types import CONTACT_DTYPES
from pembjax.study import DAMPING, DELTA_MAX_1A, DENSITY, DT, KN, KS, MU, PILE_WIDTH

#: format version of the key (case.json and sample.npz of a checkpoint folder); bump when its content changes
#: or when the numbers it stands for change (2: the multilayer compaction's per-lift neighbour box)
CASE_VERSION = 2

REFERENCES = ("pile_column", "absolute")


def _opt(default, kind, *, factory=None):
    """A field with its key conversion: float, int, bool, optional_float, sample (inside the key's
    ``sample`` entry) or analysis (not in the key)."""
    if factory is not None:
        return field(default_factory=factory, metadata=dict(kind=kind))
    return field(default=default, metadata=dict(kind=kind))


@dataclass(frozen=True)
class TrapdoorCase:
    """Every option of a trapdoor run that changes the numbers (see :func:`trapdoor_test` for each).

    Geometry s, b, h and delta_max [m]; speed [m/s] (None: from ``inertial_number_target`` and
    ``lag_fraction``); ``stages`` lowering stages, held to equilibrium (``hold``) until
    |sum F_y - W| / W < ``hold_tol`` and max speed < ``hold_v_tol`` [m/s]; ``settle_frictionless``;
    ``n_records`` E(delta) records; initial settling to ``eq_tol`` / ``v_tol`` within
    ``max_settle_steps``; Table 1 material ``kn``, ``ks`` [N/m], ``mu``, ``density`` [kg/m^3],
    ``damping``, ``dt`` [s]; the sample (``sample_method``, ``seed``, ``sample_kwargs``: keywords of the
    generator); the analysis (``grid_cell`` [m], ``f_external``, ``f_internal``, ``reference``);
    ``contact_dtype`` None (float64) or ``"float32"``: the mixed-precision mode of the trapdoor phases
    (:class:`pembjax.dem.types.Config`; the sample is made in float64 either way).
    Invalid values raise ValueError naming the parameter (:meth:`validate`, on construction).
    """

    s: float = _opt(0.32, "float")
    b: float = _opt(PILE_WIDTH, "float")
    h: float = _opt(0.4, "float")
    delta_max: float = _opt(DELTA_MAX_1A, "float")
    speed: Optional[float] = _opt(None, "optional_float")
    inertial_number_target: float = _opt(1e-4, "float")
    lag_fraction: float = _opt(0.01, "float")
    stages: int = _opt(10, "int")
    hold: bool = _opt(True, "bool")
    hold_tol: float = _opt(1e-3, "float")
    hold_v_tol: float = _opt(1e-3, "float")
    settle_frictionless: bool = _opt(False, "bool")
    n_records: int = _opt(50, "int")
    eq_tol: float = _opt(1e-4, "float")
    v_tol: float = _opt(1e-4, "float")
    max_settle_steps: int = _opt(200_000, "int")
    kn: float = _opt(KN, "float")
    ks: float = _opt(KS, "float")
    mu: float = _opt(MU, "float")
    density: float = _opt(DENSITY, "float")
    damping: float = _opt(DAMPING, "float")
    dt: float = _opt(DT, "float")
    sample_method: str = _opt("multilayer", "sample")
    seed: int = _opt(0, "sample")
    sample_kwargs: Optional[dict] = _opt(None, "sample")
    grid_cell: Optional[float] = _opt(None, "analysis")
    f_external: float = _opt(0.1, "analysis")
    f_internal: float = _opt(0.9, "analysis")
    reference: str = _opt("pile_column", "analysis")
    contact_dtype: Optional[str] = _opt(None, "precision")

    def __post_init__(self):
        if self.sample_kwargs is not None:  # a private copy: the caller's dict may change later
            object.__setattr__(self, "sample_kwargs", dict(self.sample_kwargs))
        self.validate()

    @classmethod
    def from_options(cls, **options) -> "TrapdoorCase":
        """The case of these keyword options (the others at their defaults); an unknown name is a
        TypeError naming it and listing the options."""
        unknown = sorted(set(options) - set(option_names()))
        if unknown:
            raise TypeError(
                f"unknown trapdoor option(s) {unknown}; the options of a trapdoor case are {list(option_names())}"
            )
        return cls(**options)

    def validate(self) -> None:
        """Raise ValueError naming the first bad parameter and its allowed range (SI units)."""
        validate(self.s, self.b, self.h, self.delta_max, self.speed)
        for name in ("inertial_number_target", "lag_fraction"):
            v = getattr(self, name)
            if not (np.isfinite(float(v)) and float(v) > 0):
                raise ValueError(f"{name} must be > 0; got {v!r}")
        if int(self.n_records) < 1:
            raise ValueError(f"n_records must be >= 1; got {self.n_records!r}")
        if int(self.stages) < 1:
            raise ValueError(f"stages must be >= 1; got {self.stages!r}")
        if self.reference not in REFERENCES:
            raise ValueError(f"reference must be 'pile_column' or 'absolute'; got {self.reference!r}")
        if self.contact_dtype not in CONTACT_DTYPES:
            raise ValueError(
                f"contact_dtype must be None (float64) or 'float32' (mixed precision); got {self.contact_dtype!r}"
            )

    def key(self, sample: tuple | None = None) -> dict:
        """JSON-ready key of the trajectory: every field but the analysis ones, float64 on/off (``x64``)
        and the sample -- its method, seed and keywords, or, for ``sample=(positions, radii)`` given by
        the caller, the checksum of those arrays. The content of ``case.json`` and of the sample file
        of a checkpoint folder (with :data:`CASE_VERSION`)."""
        import jax.numpy as jnp

        conv = dict(float=float, int=int, bool=bool, optional_float=lambda v: None if v is None else float(v))
        case = {
            f.name: conv[f.metadata["kind"]](getattr(self, f.name))
            for f in dataclasses.fields(self)
            if f.metadata["kind"] in conv
        }
        case["x64"] = bool(jnp.zeros(()).dtype == jnp.float64)
        if self.contact_dtype is not None:  # only when set: keys of float64 runs stay as they were
            case["contact_dtype"] = self.contact_dtype
        case["sample"] = (
            dict(method=self.sample_method, seed=int(self.seed), kwargs=self.sample_kwargs or {})
            if sample is None
            else dict(given=checkpoints.fingerprint_arrays(*sample))
        )
        return json.loads(json.dumps(case, default=float))


def option_names() -> tuple[str, ...]:
    """The field names of :class:`TrapdoorCase`, in order."""
    return tuple(f.name for f in dataclasses.fields(TrapdoorCase))


def analysis_options() -> tuple[str, ...]:
    """The fields that change the analysis only (not in :meth:`TrapdoorCase.key`)."""
    return tuple(f.name for f in dataclasses.fields(TrapdoorCase) if f.metadata["kind"] == "analysis")


def validate(s: float, b: float, h: float, delta_max: float = DELTA_MAX_1A, speed: float | None = None) -> None:
    """Raise ValueError naming the first bad geometry parameter (SI units)."""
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


def case_name(s: float, b: float, h: float, seed: int = 0) -> str:
    """Folder name of one grid case (lengths in mm; ``_seed<n>`` appended for a sample seed other than 0,
    so that a grid of one seed keeps the names it had before seeds could be listed)."""
    return f"s{s * 1e3:g}_b{b * 1e3:g}_h{h * 1e3:g}mm" + (f"_seed{int(seed)}" if seed else "")


def open_checkpoint_dir(folder: str, key: dict) -> str:
    """Create ``folder`` (or check that it belongs to ``key``, a JSON-ready dict such as
    :meth:`TrapdoorCase.key`); returns its path (:func:`pembjax.checkpoints.open_case_folder`)."""
    return checkpoints.open_case_folder(
        folder, dict(kind="pembjax.scenes.trapdoor.case", version=CASE_VERSION, case=key)
    )


def sample_file_key(key: dict) -> dict:
    """Key of the checkpoint folder's ``sample.npz`` for the case key ``key``."""
    return dict(kind="pembjax.scenes.trapdoor.sample", version=CASE_VERSION, case=key)
