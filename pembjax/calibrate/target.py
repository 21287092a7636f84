"""Target curves of the calibration: the CSV format.

- :class:`Target` / :func:`load_target_csv` / :meth:`Target.to_csv`: curves q(eps_a) (and optionally
  eps_v(eps_a)) per confining stress, with an optional unload-reload loop, read with one-line errors
  (:class:`TargetError`);
- :func:`truncate`: the target within a strain range, its loop kept (or refused when outside);
- :func:`load_replicates` / :func:`check_replicate`: replicate files of the target's test (other
  packings), read with the target's checks and refused unless at the target's confining stresses.

In-silico targets come from :mod:`pembjax.calibrate.insilico`, macroscopic ones (a friction angle, E50,
...) from :mod:`pembjax.calibrate.macro`.

Units SI (Pa, m); strains compression positive.
"""

from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass, field
from typing import Optional, Sequence, Union

import numpy as np

from pembjax.calibrate.options import NAMES
from pembjax.errors import read_text_file


class TargetError(ValueError):
    """A target CSV that cannot be used (missing columns, bad numbers, too few points)."""


@dataclass
class Target:
    """Target curves per confining stress: ``curves[sigma3] = (eps_a, q, eps_v or None)`` (SI, sorted).

    A target averaged over several samples (:func:`curves_target`) also has ``spread[sigma3] =
    (std of q, std of eps_v)`` at the same strains (sample std over the samples, ddof 1) and
    ``peak_q[sigma3]``: each sample's peak q over its whole run [Pa]. ``unload``: the unload-reload loop's
    values per sigma3 (see the field), which the production calibration fits beside the curves: ks shows
    in nu_ur (benchmarks/calibration.md, "What sees ks").
    """

    curves: dict
    source: str = ""
    label: str = ""
    spread: dict = field(default_factory=dict)
    peak_q: dict = field(default_factory=dict)
    #: an unload-reload loop per sigma3 (optional): ``unload[sigma3] = dict(at=, strain=, poisson=, modulus=)``
    #: -- where the loop starts and how far it unloads (axial strains [-]) and its unloading branch's
    #: Poisson ratio nu_ur [-] and modulus E_ur [Pa] (either may be absent); ``unload_spread`` their std
    unload: dict = field(default_factory=dict)
    unload_spread: dict = field(default_factory=dict)

    @property
    def unload_values(self) -> list:
        """The loop's values (of :data:`UNLOAD_VALUES`) the target has at every stress; [] without a loop."""
        if not self.unload:
            return []
        return [k for k in UNLOAD_VALUES if all(k in self.unload.get(float(s3), {}) for s3 in self.confining)]

    @property
    def sees(self) -> set:
        """The parameters curves fix (all three; ks only with a loop, which the fit's verdict tells)."""
        return set(NAMES)

    @property
    def confining(self) -> np.ndarray:
        """The confining stresses [Pa], ascending."""
        return np.array(sorted(self.curves))

    @property
    def strain_window(self) -> float:
        """The largest axial strain every curve reaches [-] (the last point of the shortest curve)."""
        return float(min(np.max(c[0]) for c in self.curves.values()))

    def to_csv(self, path: str, comment: str = "") -> None:
        """Write the curves in the format :func:`load_target_csv` reads (``comment`` as ``#`` lines; the
        volumetric_strain column only when every curve has eps_v; floats written exactly)."""
        with open(path, "w", newline="") as f:
            if comment:
                for line in comment.splitlines():
                    f.write(f"# {line}\n")
            has_v = all(c[2] is not None for c in self.curves.values())
            values = self.unload_values
            ucols = ["unload_at", "unload_strain"] + [f"unload_{k}" for k in values] if values else []
            w = csv.writer(f)
            w.writerow(["sigma3", "axial_strain", "q"] + (["volumetric_strain"] if has_v else []) + ucols)
            for s3 in self.confining:
                e, q, v = self.curves[s3]
                for k in range(len(e)):
                    w.writerow(
                        [repr(float(s3)), repr(float(e[k])), repr(float(q[k]))]
                        + ([repr(float(v[k]))] if has_v else [])
                        + [repr(float(self.unload[s3][c[len("unload_") :]])) for c in ucols]
                    )


#: optional columns of a target CSV: an unload-reload loop per sigma3, the same value on each of its rows
UNLOAD_COLUMNS = ("unload_at", "unload_strain", "unload_poisson", "unload_modulus")
#: the loop's measured values (the columns after where the loop is)
UNLOAD_VALUES = ("poisson", "modulus")
#: the plausible range of each column (the engine's tests run at sigma3 up to 100 MPa; strains are
#: fractions) and its unit; axial_strain and the loop's place have their own checks below
PLAUSIBLE = dict(
    sigma3=(0.0, 1e8),
    q=(-1e9, 1e9),
    volumetric_strain=(-1.0, 1.0),
    unload_at=(0.0, 0.5),
    unload_strain=(0.0, 0.5),
    unload_poisson=(-1.0, 1.0),
    unload_modulus=(0.0, 1e12),
)
UNITS = dict(
    sigma3="Pa",
    axial_strain="-",
    q="Pa",
    volumetric_strain="-",
    unload_at="-",
    unload_strain="-",
    unload_poisson="-",
    unload_modulus="Pa",
)


def csv_fields(path: str, lineno: int, line: str) -> list:
    """The fields of one CSV line; TargetError naming the file and line for one the csv module refuses
    (a field longer than its limit, 131072 characters)."""
    try:
        return next(csv.reader([line]))
    except csv.Error as e:
        raise TargetError(f"{path}:{lineno}: not a CSV line ({e})") from None


def read_csv_table(path: str, expected: str) -> tuple:
    """The data lines ``[(line number, text)]`` of a CSV file without blank and ``#`` lines, and its header
    (lower case, stripped); TargetError for a file that cannot be read, an empty one (``expected``: the
    header it should have) or a header that repeats a column."""
    text = read_text_file(path, TargetError)
    lines = [
        (i + 1, ln)
        for i, ln in enumerate(io.StringIO(text, newline=""))
        if ln.strip() and not ln.lstrip().startswith("#")
    ]
    if not lines:
        raise TargetError(f"{path}: empty (expected a header {expected})")
    header = [h.strip().lower() for h in csv_fields(path, *lines[0])]
    repeated = sorted({h for h in header if header.count(h) > 1})
    if repeated:
        raise TargetError(f"{path}:{lines[0][0]}: the header repeats the column(s) {repeated}")
    return lines, header


def load_target_csv(path: Union[str, os.PathLike]) -> Target:
    """Read target curves: columns ``sigma3`` [Pa], ``axial_strain`` [-] (strictly increasing within each
    sigma3, in the file's order: one loading curve), ``q`` [Pa] and optionally ``volumetric_strain`` [-]
    (compression positive); ``#`` lines are comments; rows of different sigma3 may interleave.

    Optional, an unload-reload loop per sigma3 (:data:`UNLOAD_COLUMNS`, the same value on every row of a
    sigma3): ``unload_at`` (the axial strain where the platen reversed), ``unload_strain`` (how far it
    unloaded), and ``unload_poisson`` (nu_ur = -d eps_lat / d eps_a on the unloading branch) and/or
    ``unload_modulus`` (E_ur = dq / d eps_a there [Pa]); the loading curve's rows leave the loop out.
    Raises :class:`TargetError` naming the file, line and column for anything unusable."""
    path = str(path)
    lines, header = read_csv_table(path, "sigma3,axial_strain,q[,volumetric_strain]")
    need = ["sigma3", "axial_strain", "q"]
    missing = [c for c in need if c not in header]
    if missing:
        raise TargetError(
            f"{path}: missing column(s) {missing}; header is {header} "
            f"(expected sigma3,axial_strain,q[,volumetric_strain], SI units)"
        )
    cols = need + (["volumetric_strain"] if "volumetric_strain" in header else [])
    ucols = [c for c in UNLOAD_COLUMNS if c in header]
    if ucols and not (
        {"unload_at", "unload_strain"} <= set(ucols) and set(ucols) & {"unload_poisson", "unload_modulus"}
    ):
        raise TargetError(
            f"{path}: an unload-reload loop needs the columns unload_at, unload_strain and "
            f"unload_poisson and/or unload_modulus; got {ucols}"
        )
    cols = cols + ucols
    idx = [header.index(c) for c in cols]
    rows = []
    for lineno, ln in lines[1:]:
        vals = csv_fields(path, lineno, ln)
        if len(vals) != len(header):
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
    for j, c in enumerate(cols):  # values no biaxial test could run with or produce
        if c not in PLAUSIBLE:
            continue
        lo, hi = PLAUSIBLE[c]
        bad = (a[:, j] < lo) | (a[:, j] > hi)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise TargetError(
                f"{path}:{lines[k + 1][0]}: column {c!r} must be in [{lo:g}, {hi:g}] {UNITS[c]}; got {float(a[k, j])!r}"
            )
    bad = (a[:, 1] < -1e-9) | (a[:, 1] >= 0.5)  # (-1e-9 tolerates the round-off of a recorded zero)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise TargetError(
            f"{path}:{lines[k + 1][0]}: column 'axial_strain' must be in [0, 0.5); got {float(a[k, 1])!r}"
        )
    curves, unload = {}, {}
    for s3 in np.unique(a[:, 0]):
        rows_s3 = np.flatnonzero(a[:, 0] == s3)
        sub = a[rows_s3]
        if len(sub) < 2:
            raise TargetError(f"{path}: sigma3={s3:g} Pa has {len(sub)} point(s); need at least 2")
        d = np.diff(sub[:, 1])
        if np.any(d == 0):
            raise TargetError(f"{path}: sigma3={s3:g} Pa has repeated axial_strain values")
        if np.any(d < 0):  # an unloading branch or rows out of order: the loading curve is not defined
            k = rows_s3[int(np.argmax(d < 0)) + 1]
            raise TargetError(
                f"{path}:{lines[k + 1][0]}: column 'axial_strain' must increase within "
                f"sigma3={s3:g} Pa (one loading curve, rows in order); got {float(a[k, 1])!r} "
                f"after {float(a[rows_s3[int(np.argmax(d < 0))], 1])!r}"
            )
        nv = 4 if "volumetric_strain" in cols else 3
        curves[float(s3)] = (sub[:, 1], sub[:, 2], sub[:, 3] if nv > 3 else None)
        if ucols:
            loop = {}
            for j, c in enumerate(ucols):
                col = sub[:, nv + j]
                if np.any(col != col[0]):
                    k = rows_s3[int(np.argmax(col != col[0]))]
                    raise TargetError(
                        f"{path}:{lines[k + 1][0]}: column {c!r} must hold one value per sigma3 "
                        f"(sigma3={s3:g} Pa has {col[0]!r} and {float(a[k, nv + j])!r})"
                    )
                loop[c[len("unload_") :]] = float(col[0])
            if not 0 < loop["strain"] < loop["at"] < 0.5:
                raise TargetError(
                    f"{path}: sigma3={s3:g} Pa: need 0 < unload_strain < unload_at < 0.5; got "
                    f"unload_at {loop['at']!r}, unload_strain {loop['strain']!r}"
                )
            if loop.get("modulus", 1.0) <= 0:
                raise TargetError(f"{path}: sigma3={s3:g} Pa: unload_modulus must be > 0 Pa; got {loop['modulus']!r}")
            unload[float(s3)] = loop
    if unload and len({(u["at"], u["strain"]) for u in unload.values()}) > 1:
        raise TargetError(
            f"{path}: unload_at and unload_strain must be the same at every sigma3 (one loop "
            f"of the test); got {sorted({(u['at'], u['strain']) for u in unload.values()})}"
        )
    target = Target(curves=curves, source=path, unload=unload)
    check_loop_inside(target)
    return target


def check_loop_inside(target: Target) -> None:
    """TargetError when the target's unload-reload loop starts at or past :attr:`Target.strain_window`
    (the model runs the loop where the target's curves are); nothing without a loop."""
    if not target.unload:
        return
    at, window = next(iter(target.unload.values()))["at"], target.strain_window
    if not at < window:
        raise TargetError(
            f"{target.source or 'target'}: the unload-reload loop (unload_at {at:g}) must start inside the curves' "
            f"strain range (their last axial strain is {window:g} at the shortest stress)"
        )


def same_stress(a: float, b: float) -> bool:
    """Whether two confining stresses [Pa] are the same test's (equal to 1e-6 relative: CSV round-off)."""
    return abs(a - b) <= 1e-6 * max(abs(a), abs(b))


def check_replicate(rep: Target, target: Target, strain: Optional[float] = None) -> None:
    """A replicate of ``target`` (the same test on another packing, for the packings' scatter) must be at
    the target's confining stresses -- each of them, and no other -- with the target's columns
    (volumetric_strain when the target has it) and reach the target's largest axial strain at each stress,
    or ``strain`` (the fitted range) when that is smaller
    (its residuals are taken at the target's points). TargetError naming ``rep``'s file otherwise."""
    tc, rc = [float(x) for x in target.confining], [float(x) for x in rep.confining]
    where = f"at the target's confining stresses {[f'{x:g}' for x in tc]} Pa"
    for s3 in tc:
        if not any(same_stress(s3, r) for r in rc):
            raise TargetError(
                f"{rep.source}: no curve at sigma3 = {s3:g} Pa (a replicate is the target's test, {where})"
            )
    for r in rc:
        if not any(same_stress(r, s3) for s3 in tc):
            raise TargetError(
                f"{rep.source}: a curve at sigma3 = {r:g} Pa, which the target has not (a replicate "
                f"is the target's test, {where})"
            )
    for s3 in tc:
        te, _, tv = target.curves[s3]
        re_, _, rv = rep.curves[next(r for r in rc if same_stress(s3, r))]
        if tv is not None and rv is None:
            raise TargetError(f"{rep.source}: no volumetric_strain column (the target has one)")
        need = float(np.max(te)) if strain is None else min(float(strain), float(np.max(te)))
        if float(np.max(re_)) < need * (1 - 1e-9):
            raise TargetError(
                f"{rep.source}: sigma3 = {s3:g} Pa ends at axial strain {float(np.max(re_)):g}, before "
                f"the fitted range's {need:g} (a replicate must cover the target's points)"
            )


def load_replicates(paths: Sequence[str], target: Target, strain: Optional[float] = None) -> list:
    """Read replicate target files (the same checks as a target, :func:`load_target_csv`) and check each
    against ``target`` (:func:`check_replicate`); TargetError naming the file for the first bad one."""
    out = []
    for path in paths:
        rep = load_target_csv(path)
        check_replicate(rep, target, strain)
        out.append(rep)
    return out


def truncate(target: Target, strain: Optional[float]) -> Target:
    """The target's points at axial strains <= ``strain`` (None: the target as it is), with everything
    else it carries: its spread and peaks, and its unload-reload loop, which must lie inside the kept
    range (a loop at or beyond ``strain`` is refused: it is what fixes ks, and dropping it would change
    what the fit can identify). TargetError naming the stress or the loop otherwise."""
    if strain is None:
        return target
    strain = float(strain)
    if target.unload:
        at = min(u["at"] for u in target.unload.values())
        if not at < strain:
            raise TargetError(
                f"--strain {strain:g} ends before the target's unload-reload loop (at axial strain "
                f"{at:g}); give --strain above {at:g} to keep the loop (it is what fixes ks)"
            )
    curves, spread = {}, {}
    for s3, (e, q, v) in target.curves.items():
        keep = np.asarray(e) <= strain * (1 + 1e-12)
        if keep.sum() < 2:
            raise TargetError(f"--strain {strain:g} leaves fewer than 2 target points at sigma3 = {s3:g} Pa")
        curves[s3] = (e[keep], q[keep], None if v is None else v[keep])
        if s3 in target.spread:
            sq, sv = target.spread[s3]
            spread[s3] = (np.asarray(sq)[keep], None if sv is None else np.asarray(sv)[keep])
    return Target(
        curves=curves,
        source=target.source,
        label=target.label,
        spread=spread,
        peak_q=dict(target.peak_q),
        unload=dict(target.unload),
        unload_spread=dict(target.unload_spread),
    )
