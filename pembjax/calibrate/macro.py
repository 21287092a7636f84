"""Macroscopic targets of the production calibration: what most laboratories measure, not curves.

A :class:`MacroTarget` holds any subset of

- ``phi`` -- the friction angle [deg] by the study's eq. 4 with c = 0: the least-squares envelope through
  the origin of the peak circles at the target's confining stresses
  (:func:`pembjax.scenes.biaxial_analysis.friction_angle_through_origin`);
- ``e50`` -- the secant modulus E50 = (q_peak / 2) / eps_a at q_peak / 2 [Pa], per sigma_3;
- ``psi`` -- the dilatancy angle at the peak [deg], per sigma_3: sin psi = -d / (2 - d), d = d eps_v /
  d eps_a the least-squares slope of the volumetric strain (compression positive) over the records
  from 0.75 to 1.25 x the axial strain at the peak of q (plane strain, 2D);
- ``nu_ur``, ``e_ur`` -- the Poisson ratio [-] and modulus [Pa] of an unload-reload loop's unloading
  branch, per sigma_3 (the loop at ``unload_at``, ``unload_strain``; the biaxial test's default loop
  unless the target says otherwise),

each with its standard uncertainty ``sd`` when the laboratory has one (the uncertainty of its value, e.g.
the standard error of a mean over specimens). :func:`load_macro_csv` reads them from a small CSV;
:func:`macro_values` computes the same quantities from the production test's curves, so that the model
and an in-silico target are measured alike.

Which parameter each quantity fixes (:data:`SEES`): phi and psi follow mu, E50 and E_ur follow kn, nu_ur
follows ks (benchmarks/calibration.md, "What sees ks"). A fit frees the parameters its quantities see
and holds the others (at ``--fix`` values, else at the start).
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field
from typing import Optional, Sequence, Union

import numpy as np

from pembjax.calibrate.target import TargetError, csv_fields, read_csv_table

#: quantity -> (unit, per sigma_3, plausible range (lo, hi), residual scale floor)
QUANTITIES = {
    "phi": ("deg", False, (0.0, 89.0), 1.0),
    "psi": ("deg", True, (-89.0, 89.0), 1.0),
    "e50": ("Pa", True, (1.0, 1e12), 1e3),
    "e_ur": ("Pa", True, (1.0, 1e12), 1e3),
    "nu_ur": ("-", True, (-1.0, 1.0), 0.01),
}
#: the parameter each quantity fixes
SEES = {"phi": "mu", "psi": "mu", "e50": "kn", "e_ur": "kn", "nu_ur": "ks"}
#: settings rows a macro file may carry (one value each): the loop's place, as axial strains [-]
SETTINGS = ("unload_at", "unload_strain")
LOOP_QUANTITIES = ("nu_ur", "e_ur")


@dataclass(frozen=True)
class MacroValue:
    """One measured value: ``quantity`` (a key of :data:`QUANTITIES`), ``sigma3`` [Pa] (None for phi),
    ``value`` in the quantity's unit, ``sd`` its standard uncertainty (None: not given)."""

    quantity: str
    sigma3: Optional[float]
    value: float
    sd: Optional[float] = None

    @property
    def label(self) -> str:
        return self.quantity if self.sigma3 is None else f"{self.quantity} at {self.sigma3 / 1e3:g} kPa"

    @property
    def scale(self) -> float:
        """The residual's scale: the value's magnitude, at least the quantity's floor."""
        return max(abs(self.value), QUANTITIES[self.quantity][3])


@dataclass
class MacroTarget:
    """Macroscopic values of biaxial tests at ``confining`` [Pa] (see the module)."""

    confining: tuple
    values: tuple
    source: str = ""
    label: str = ""
    loop: dict = field(default_factory=dict)  # at, strain (axial strains) when a loop quantity is given

    def __post_init__(self):
        self.confining = tuple(sorted(float(c) for c in self.confining))
        self.values = tuple(self.values)
        check_macro(self)

    @property
    def quantities(self) -> list:
        return sorted({v.quantity for v in self.values})

    @property
    def sees(self) -> set:
        """The parameters the given quantities fix."""
        return {SEES[q] for q in self.quantities}

    @property
    def has_sd(self) -> np.ndarray:
        return np.array([v.sd is not None for v in self.values])

    def to_json(self) -> dict:
        return dict(
            confining_pa=list(self.confining),
            loop=dict(self.loop),
            values=[dict(quantity=v.quantity, sigma3=v.sigma3, value=v.value, sd=v.sd) for v in self.values],
        )

    def to_csv(self, path: str, comment: str = "") -> None:
        """Write the target in the format :func:`load_macro_csv` reads (floats exactly)."""
        with open(path, "w", newline="") as f:
            for line in comment.splitlines():
                f.write(f"# {line}\n")
            w = csv.writer(f)
            w.writerow(["quantity", "sigma3", "value", "sd"])
            for s3 in self.confining:
                w.writerow(["confining", repr(s3), "", ""])
            for k, x in self.loop.items():
                w.writerow([f"unload_{k}", "", repr(float(x)), ""])
            for v in self.values:
                w.writerow(
                    [
                        v.quantity,
                        "" if v.sigma3 is None else repr(v.sigma3),
                        repr(v.value),
                        "" if v.sd is None else repr(v.sd),
                    ]
                )


def check_macro(t: MacroTarget) -> None:
    """TargetError (naming the quantity and its range) for a target no test could run with."""
    if not t.values:
        raise TargetError(f"{t.source or 'macro target'}: no values (give phi, e50, psi, nu_ur and/or e_ur)")
    if not t.confining:
        raise TargetError(f"{t.source or 'macro target'}: no confining stress")
    if len(set(t.confining)) < len(t.confining):
        raise TargetError(f"{t.source or 'macro target'}: a confining stress is given twice")
    for s3 in t.confining:
        if not (math.isfinite(s3) and 1.0 <= s3 <= 1e8):
            raise TargetError(f"{t.source or 'macro target'}: sigma3 must be in [1, 1e8] Pa; got {s3!r}")
    seen = set()
    for v in t.values:
        if v.quantity not in QUANTITIES:
            raise TargetError(
                f"{t.source or 'macro target'}: unknown quantity {v.quantity!r} (one of {', '.join(QUANTITIES)})"
            )
        unit, per_s3, (lo, hi), _ = QUANTITIES[v.quantity]
        if per_s3 and v.sigma3 is None:
            raise TargetError(f"{t.source or 'macro target'}: {v.quantity} needs its sigma3 [Pa]")
        if not per_s3 and v.sigma3 is not None:
            raise TargetError(
                f"{t.source or 'macro target'}: {v.quantity} is one value over all stresses "
                f"(eq. 4, c = 0): leave its sigma3 empty"
            )
        if per_s3 and v.sigma3 not in t.confining:
            raise TargetError(
                f"{t.source or 'macro target'}: {v.label}: sigma3 {v.sigma3!r} is not one of "
                f"the target's stresses {list(t.confining)}"
            )
        if not (math.isfinite(v.value) and lo < v.value < hi):
            raise TargetError(
                f"{t.source or 'macro target'}: {v.label} must be in ({lo:g}, {hi:g}) {unit}; got {v.value!r}"
            )
        if v.sd is not None and not (math.isfinite(v.sd) and 0 < v.sd < (hi - lo)):
            raise TargetError(
                f"{t.source or 'macro target'}: the sd of {v.label} must be in (0, {hi - lo:g}) {unit}; got {v.sd!r}"
            )
        if (v.quantity, v.sigma3) in seen:
            raise TargetError(f"{t.source or 'macro target'}: {v.label} is given twice")
        seen.add((v.quantity, v.sigma3))
    loop_q = [v for v in t.values if v.quantity in LOOP_QUANTITIES]
    if t.loop and not loop_q:
        raise TargetError(f"{t.source or 'macro target'}: unload_at / unload_strain without nu_ur or e_ur")
    if loop_q:
        from pembjax.scenes.biaxial import UNLOAD_RELOAD

        t.loop = {k: float(t.loop.get(k, UNLOAD_RELOAD[k])) for k in ("at", "strain")}
        if not 0 < t.loop["strain"] < t.loop["at"] < 0.5:
            raise TargetError(
                f"{t.source or 'macro target'}: need 0 < unload_strain < unload_at < 0.5; got "
                f"unload_at {t.loop['at']!r}, unload_strain {t.loop['strain']!r}"
            )


def load_macro_csv(path: Union[str, os.PathLike], confining: Optional[Sequence[float]] = None) -> MacroTarget:
    """Read a macro target: a CSV with the header ``quantity,sigma3,value[,sd]`` and one row per value
    (``#`` lines are comments), e.g.::

        quantity,sigma3,value,sd
        phi,,24.4,0.5
        e50,20000,5.1e6,
        nu_ur,20000,0.21,0.02

    Units: phi and psi [deg], e50 and e_ur [Pa], nu_ur [-], sigma3 [Pa]. Rows ``confining,SIGMA3,,`` name
    the stresses the tests ran at (default: the stresses of the per-stress values, else ``confining``,
    else the study's 20/30/40 kPa; a per-stress value must be at one of them); rows ``unload_at,,X`` and
    ``unload_strain,,X`` place the loop of nu_ur / e_ur
    (axial strains; default the biaxial test's loop). TargetError naming the file and line otherwise."""
    path = str(path)
    lines, header = read_csv_table(path, "quantity,sigma3,value[,sd]")
    if header not in (["quantity", "sigma3", "value"], ["quantity", "sigma3", "value", "sd"]):
        raise TargetError(f"{path}: the header must be quantity,sigma3,value[,sd]; got {header!r}")
    values, stresses, loop = [], [], {}

    def num(s, lineno, col, required=True):
        s = s.strip()
        if not s:
            if required:
                raise TargetError(f"{path}:{lineno}: column {col!r} is empty")
            return None
        try:
            x = float(s)
        except ValueError:
            raise TargetError(f"{path}:{lineno}: column {col!r} is not a number: {s!r}") from None
        if not math.isfinite(x):
            raise TargetError(f"{path}:{lineno}: column {col!r} is not finite: {s!r}")
        return x

    for lineno, ln in lines[1:]:
        row = csv_fields(path, lineno, ln)
        if len(row) != len(header):
            raise TargetError(f"{path}:{lineno}: {len(row)} fields, the header has {len(header)}")
        row += [""] * (4 - len(row))
        q = row[0].strip().lower()
        if q == "confining":
            stresses.append(num(row[1], lineno, "sigma3"))
            continue
        if q in SETTINGS:
            if q[len("unload_") :] in loop:
                raise TargetError(f"{path}:{lineno}: {q} is given twice")
            x = num(row[2], lineno, "value")
            if not 0 < x < 0.5:
                raise TargetError(f"{path}:{lineno}: {q} must be an axial strain in (0, 0.5); got {x!r}")
            loop[q[len("unload_") :]] = x
            continue
        if q not in QUANTITIES:
            raise TargetError(
                f"{path}:{lineno}: unknown quantity {row[0].strip()!r} (one of "
                f"{', '.join(QUANTITIES)}, or confining, unload_at, unload_strain)"
            )
        s3 = num(row[1], lineno, "sigma3", required=QUANTITIES[q][1])
        if s3 is not None and not QUANTITIES[q][1]:
            raise TargetError(f"{path}:{lineno}: {q} is one value over all stresses: leave its sigma3 empty")
        values.append(MacroValue(q, s3, num(row[2], lineno, "value"), num(row[3], lineno, "sd", required=False)))
    if not values:
        raise TargetError(f"{path}: no values (give phi, e50, psi, nu_ur and/or e_ur)")
    per = sorted({v.sigma3 for v in values if v.sigma3 is not None})
    conf = stresses or per or list(confining if confining is not None else _study_confining())
    return MacroTarget(confining=tuple(conf), values=tuple(values), source=path, loop=loop)


def _study_confining():
    from pembjax.study import CONFINING_PA

    return [float(c) for c in CONFINING_PA]


def phi_target(phi_deg: float, sd: Optional[float] = None, confining: Optional[Sequence[float]] = None) -> MacroTarget:
    """The macro target of ``--phi``: the friction angle [deg] by eq. 4 (c = 0) at ``confining`` [Pa]
    (default the study's 20/30/40 kPa)."""
    conf = tuple(confining) if confining is not None else tuple(_study_confining())
    return MacroTarget(
        confining=conf,
        values=(MacroValue("phi", None, float(phi_deg), sd),),
        source="--phi",
        label=f"phi = {phi_deg:g} deg (eq. 4, c = 0)",
    )


# --------------------------------------------------------------------------- the quantities of a run


def e50_of_curve(eps_a: np.ndarray, q: np.ndarray) -> float:
    """E50 = (q_peak / 2) / eps_a at q_peak / 2 [Pa] of one loading curve (as the biaxial test's own)."""
    eps_a, q = np.asarray(eps_a, float), np.asarray(q, float)
    half = 0.5 * float(np.max(q))
    j = int(np.argmax(q >= half))
    e = np.interp(half, q[: j + 1], eps_a[: j + 1]) if j > 0 else eps_a[min(1, len(eps_a) - 1)]
    return half / max(float(e), 1e-12)


def dilatancy_of_curve(eps_a: np.ndarray, q: np.ndarray, eps_v: np.ndarray) -> float:
    """The dilatancy angle at the peak [deg] (see the module): records from 0.75 to 1.25 x the peak's
    axial strain (at least the peak's two neighbours)."""
    eps_a, q, eps_v = (np.asarray(x, float) for x in (eps_a, q, eps_v))
    ip = int(np.argmax(q))
    ep = eps_a[ip]
    sel = np.flatnonzero((eps_a >= 0.75 * ep) & (eps_a <= 1.25 * ep))
    if len(sel) < 3:
        sel = np.arange(max(0, ip - 1), min(len(eps_a), ip + 2))
    x, y = eps_a[sel], eps_v[sel]
    d = float(np.polyfit(x, y, 1)[0]) if len(sel) >= 2 and np.ptp(x) > 0 else 0.0
    return float(np.degrees(np.arcsin(np.clip(-d / (2.0 - d), -1.0, 1.0))))


def macro_values(target: MacroTarget, curves: dict) -> np.ndarray:
    """The target's quantities (in its order) of one packing's runs ``curves`` (the evaluator's dict:
    ``eps_a``, ``q``, ``eps_v`` (S, R + 1) at ``target.confining``, and ``unload_poisson`` /
    ``unload_modulus`` (S,) with a loop)."""
    from pembjax.scenes.biaxial_analysis import friction_angle_through_origin

    conf = list(target.confining)
    out = []
    for v in target.values:
        if v.quantity == "phi":
            s3 = np.array(conf)
            qp = np.array([float(np.max(curves["q"][k])) for k in range(len(conf))])
            out.append(friction_angle_through_origin(s3 + qp, s3)[0])
            continue
        k = conf.index(v.sigma3)
        if v.quantity == "e50":
            out.append(e50_of_curve(curves["eps_a"][k], curves["q"][k]))
        elif v.quantity == "psi":
            out.append(dilatancy_of_curve(curves["eps_a"][k], curves["q"][k], curves["eps_v"][k]))
        elif v.quantity == "nu_ur":
            out.append(float(curves["unload_poisson"][k]))
        else:
            out.append(float(curves["unload_modulus"][k]))
    return np.array(out, float)


def peak_at_end(curves: dict) -> bool:
    """Whether a run's q is still rising at its last record (its peak lies beyond the run's strain)."""
    return any(int(np.argmax(q)) >= len(q) - 1 for q in np.asarray(curves["q"]))


def macro_residuals(target: MacroTarget, curves: dict) -> np.ndarray:
    """(model - target) / scale per value of one packing's runs (relative, with a floor per quantity)."""
    m = macro_values(target, curves)
    return np.array([(m[i] - v.value) / v.scale for i, v in enumerate(target.values)])


def target_covariance(target: MacroTarget) -> np.ndarray:
    """The laboratory's own uncertainty in residual units: diag((sd / scale)^2), 0 where no sd is given."""
    return np.diag([0.0 if v.sd is None else (v.sd / v.scale) ** 2 for v in target.values])
