"""The parameters a calibration fits and the options of the production calibration, each default once.

- :data:`NAMES`, :data:`TABLE1`, :data:`THETA_REF`: the contact parameters theta = (kn [N/m], ks [N/m],
  mu [-]) and the study's Table 1 values, the reference of the fits' log scale z = log(theta / THETA_REF);
- :class:`BiaxialModel`: the model of the production calibration -- the production biaxial test
  (:func:`pembjax.scenes.biaxial.biaxial_test`) on packings pembjax makes;
- :class:`FitOptions`: the secant Levenberg-Marquardt fit;
- :class:`IntervalOptions`: the 95 % intervals and the ``identified`` verdicts;
- :func:`biaxial_default`: a default of the biaxial test itself, read from its signature;
- :func:`parse_fix`: ``kn=2.25e7,ks=1.5e7`` -> {name: value}.

``pembjax calibrate`` takes its option defaults from these classes; a library caller passes them to
:func:`pembjax.calibrate.production.calibrate_production`.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from pembjax.study import KN, KS, MU

NAMES = ("kn", "ks", "mu")
TABLE1 = {"kn": KN, "ks": KS, "mu": MU}  # study Table 1 [N/m, N/m, -]
THETA_REF = np.array([TABLE1["kn"], TABLE1["ks"], TABLE1["mu"]])
UNITS = {"kn": "N/m", "ks": "N/m", "mu": "-"}
#: the estimates of a production calibration (how each is made: pembjax.calibrate.production_result.ESTIMATE_METHODS)
ESTIMATES = ("all_packings", "model_packings")


def biaxial_default(name: str):
    """The production biaxial test's default value of its keyword ``name``
    (:func:`pembjax.scenes.biaxial.biaxial_test`), read from its signature so that it is stated once."""
    from pembjax.scenes import biaxial as bx

    return inspect.signature(bx.biaxial_test).parameters[name].default


@dataclass(frozen=True)
class BiaxialModel:
    """The production calibration's model: the production biaxial test on square packings by radius
    expansion (:func:`pembjax.samples.packings.make_packings`).

    size [m]: the samples' side; model_seeds: the packings whose mean curve the fit follows;
    replicate_seeds: packings run only at the fit, for the intervals and the check on fresh packings
    (with the model's, at least 3 in all); inertial_number [-]: the platen speed at the smallest
    sigma_3 (None: the test's default); cache_dir: where the packings are cached (None: not cached).
    """

    size: float = 0.2
    model_seeds: tuple = (0, 1, 2)
    replicate_seeds: tuple = (3, 4, 5, 6, 7, 8)
    inertial_number: Optional[float] = None
    cache_dir: Optional[str] = None

    def __post_init__(self):
        object.__setattr__(self, "model_seeds", tuple(int(s) for s in self.model_seeds))
        object.__setattr__(self, "replicate_seeds", tuple(int(s) for s in self.replicate_seeds))
        if not self.model_seeds or set(self.model_seeds) & set(self.replicate_seeds):
            raise ValueError("model_seeds must be non-empty and disjoint from replicate_seeds")
        if len(set(self.model_seeds)) < len(self.model_seeds) or len(set(self.replicate_seeds)) < len(
            self.replicate_seeds
        ):
            raise ValueError("model_seeds and replicate_seeds must not repeat a seed")
        if len(self.model_seeds) + len(self.replicate_seeds) < 3:
            raise ValueError("the interval needs at least 3 packings (model_seeds + replicate_seeds)")
        if not (math.isfinite(self.size) and self.size > 0):
            raise ValueError(f"size must be a finite length > 0 m; got {self.size!r}")

    @classmethod
    def from_counts(cls, seeds: int = 3, replicate_packings: int = 6, **kw) -> "BiaxialModel":
        """Model seeds 0 .. seeds-1, replicate seeds after them (the CLI's --seeds / --replicate-packings)."""
        return cls(
            model_seeds=tuple(range(seeds)), replicate_seeds=tuple(range(seeds, seeds + replicate_packings)), **kw
        )

    @property
    def seeds(self) -> tuple:
        return self.model_seeds + self.replicate_seeds

    def test_options(self) -> dict:
        """Keywords of :func:`pembjax.scenes.biaxial.biaxial_test` this model sets."""
        return {} if self.inertial_number is None else dict(inertial_number=float(self.inertial_number))


@dataclass(frozen=True)
class FitOptions:
    """The secant Levenberg-Marquardt fit in z = log(theta / THETA_REF).

    iters: LM iterations; restarts: fresh difference Jacobians when a step finds no lower loss; fd_step:
    the forward-difference step in z; max_step: the largest LM step in z; rtol, noise_stop: an accepted
    step lowering the loss by less than ``rtol`` x the loss or ``noise_stop`` x the loss the packings'
    scatter alone leaves ends the fit (and so does a stall once the loss is below that scatter's); w_v:
    the weight of eps_v in a curves target (None: 1 when the target has it, else 0); w_unload: the weight
    of each unload-reload residual (None: the number of target points per stress).
    """

    iters: int = 15
    restarts: int = 2
    fd_step: float = 0.1
    max_step: float = 0.3
    rtol: float = 1e-3
    noise_stop: float = 0.1
    w_v: Optional[float] = None
    w_unload: Optional[float] = None


@dataclass(frozen=True)
class IntervalOptions:
    """The 95 % intervals (:mod:`pembjax.calibrate.intervals`) and the ``identified`` verdicts.

    target_samples: how many samples the target averages (a laboratory's specimens per stress; ``inf``
    for a noise-free target); fd_final: the central-difference step in z at the fit; min_snr: a Jacobian
    column within this many times its own noise is not identified; identified_within: nor is a parameter
    whose interval is wider than a factor ``1 + identified_within`` either way. estimate: what the result
    reports as its values (:data:`ESTIMATES`): ``"all_packings"`` (default), one Gauss-Newton step from the
    fit on the mean of every packing run at the fit, model and replicates (nine by default), or
    ``"model_packings"``, the fit of the model packings' mean itself; the model packings are one draw
    whose deviation every calibration would share, and the nine packings' mean cuts that common bias
    (benchmarks/calibration.md, "Macro targets and the common bias").
    """

    target_samples: float = 1.0
    fd_final: float = 0.3
    min_snr: float = 3.0
    identified_within: float = 0.5
    estimate: str = "all_packings"

    def __post_init__(self):
        if not self.target_samples > 0:
            raise ValueError(f"target_samples must be > 0; got {self.target_samples!r}")
        if self.estimate not in ESTIMATES:
            raise ValueError(f"estimate must be one of {', '.join(ESTIMATES)}; got {self.estimate!r}")


def free_mask(sees, fix) -> np.ndarray:
    """(3,) bool: the parameters a fit moves -- those the target ``sees`` and ``fix`` does not hold;
    ValueError when none is left."""
    free = np.array([n in sees and n not in fix for n in NAMES])
    if not free.any():
        raise ValueError(
            f"no parameter is free: the target's values see only {', '.join(sorted(sees))}, and "
            f"--fix holds {', '.join(sorted(fix))}"
        )
    return free


def defaults(cls) -> dict:
    """{field: default} of one of the options classes (for the CLI's help and defaults)."""
    return {f.name: f.default for f in dataclasses.fields(cls)}


def parse_fix(text: str) -> dict:
    """``"kn=2.25e7,ks=1.5e7"`` -> {"kn": 2.25e7, "ks": 1.5e7}; ValueError naming the bad entry (an
    unknown or repeated name, a value that is not a finite number > 0)."""
    out: dict = {}
    for item in (t.strip() for t in str(text).split(",")):
        if not item:
            raise ValueError(f"an empty entry in {text!r} (expected NAME=VALUE,... with NAME in {', '.join(NAMES)})")
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in NAMES:
            raise ValueError(f"{item!r} is not NAME=VALUE with NAME in {', '.join(NAMES)}")
        if name in out:
            raise ValueError(f"{name} is given twice")
        try:
            x = float(value)
        except ValueError:
            raise ValueError(f"{name}={value.strip()!r} is not a number") from None
        if not (math.isfinite(x) and x > 0):
            raise ValueError(f"{name} must be a finite number > 0 [{UNITS[name]}]; got {value.strip()!r}")
        out[name] = x
    if len(out) == len(NAMES):
        raise ValueError("every parameter is held: leave at least one of kn, ks, mu free")
    return out
