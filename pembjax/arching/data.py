"""Efficacy data sets: CSV with columns ``s, b, h, E`` (m, m, m, -) and optionally ``sigma_E``.

Lines starting with ``#`` are comments (used to label in-silico data). No experimental data set ships
with pembjax (the study's comparison data, Jenck et al. 2007, are published in figures only, and numbers
read off figures are not data); :func:`synthetic_efficacy` makes data *computed by the model itself*,
labelled as such, for tests and demos.
"""

from __future__ import annotations

import csv
import os
import pathlib
from typing import TYPE_CHECKING

import numpy as np

from pembjax.errors import LENGTH_MAX, UsageError, read_text_file
from pembjax.study import UNIT_WEIGHT

if TYPE_CHECKING:
    from jax.typing import ArrayLike

REQUIRED = ("s", "b", "h", "E")
OPTIONAL = ("sigma_E",)
MAX_REPORTED = 10  # bad values listed in one error message (the count of the others follows)


class EfficacyDataError(UsageError):
    """An efficacy CSV that cannot be used; the message names the file, line and column of each bad value."""


def _read_text(path) -> str:
    return read_text_file(path, EfficacyDataError)


#: the smallest sigma_E [-]: the residuals are divided by it (and squared), so a smaller one overflows the fit
SIGMA_E_MIN = 1e-9


def _value_error(c, x):
    """Why value ``x`` of column ``c`` is unusable (None when it is fine). Lengths have the bounds of the
    command line's (:data:`pembjax.errors.LENGTH_MAX`)."""
    if not np.isfinite(x):
        return "must be a finite number"
    if c in ("s", "b", "h") and not 0 < x <= LENGTH_MAX:
        return f"must be a length > 0 m and at most {LENGTH_MAX:g} m"
    if c == "E" and not 0.0 <= x <= 1.0:
        return "must be an efficacy in [0, 1]"
    if c == "sigma_E" and not SIGMA_E_MIN <= x <= 1.0:
        return f"must be > 0: a standard deviation of E in [{SIGMA_E_MIN:g}, 1]"
    return None


def load_efficacy_csv(path: str | os.PathLike) -> dict:
    """Read an efficacy CSV. Returns ``{"s", "b", "h", "E", "sigma_E" (or None), "comments"}``.

    Columns ``s, b, h`` [m] (in (0, :data:`pembjax.errors.LENGTH_MAX`], s > b), ``E`` [-] in [0, 1],
    optional ``sigma_E`` in [:data:`SIGMA_E_MIN`, 1]; every value finite; each column once in the header,
    each row with the header's number of fields. Raises :class:`EfficacyDataError` (a ValueError) naming the file,
    line and column of every bad value (up to :data:`MAX_REPORTED` of them, then their count).
    """
    text = _read_text(path)
    comments, header, rows = [], None, []
    for lineno, ln in enumerate(text.splitlines(), 1):
        if not ln.strip():
            continue
        if ln.lstrip().startswith("#"):
            comments.append(ln.lstrip()[1:].strip())
            continue
        try:
            fields = next(csv.reader([ln]))
        except csv.Error as e:  # e.g. a field beyond the csv module's limit (131,072 characters)
            raise EfficacyDataError(f"{path}: line {lineno}: not a CSV line ({e})") from None
        if header is None:
            header, header_line = [f.strip() for f in fields], lineno
        else:
            rows.append((lineno, fields))
    if header is None:
        raise EfficacyDataError(f"{path}: no header line; need columns {list(REQUIRED)} (+ optional sigma_E)")
    dup = sorted({c for c in header if header.count(c) > 1})
    if dup:
        raise EfficacyDataError(f"{path}: line {header_line}: column(s) {dup} appear more than once in the header")
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise EfficacyDataError(
            f"{path}: line {header_line}: missing column(s) {missing}; need {list(REQUIRED)} "
            f"(+ optional sigma_E); the header is {header}"
        )
    if not rows:
        raise EfficacyDataError(f"{path}: no data rows")
    cols = [c for c in REQUIRED + OPTIONAL if c in header]
    idx = {c: header.index(c) for c in cols}
    errors, values = [], {c: [] for c in cols}
    for lineno, fields in rows:
        if len(fields) != len(header):
            errors.append(f"line {lineno}: {len(fields)} field(s), the header (line {header_line}) has {len(header)}")
            continue
        row = {}
        for c in cols:
            raw = fields[idx[c]].strip()
            try:
                x = float(raw)
            except ValueError:
                errors.append(f"line {lineno}, column {c!r}: {raw!r} is not a number")
                continue
            why = _value_error(c, x)
            if why:
                errors.append(f"line {lineno}, column {c!r}: {raw!r} {why}")
                continue
            row[c] = x
        if "s" in row and "b" in row and not row["s"] > row["b"]:
            errors.append(f"line {lineno}, column 's': s = {row['s']:g} m must be > b = {row['b']:g} m")
        for c in cols:
            values[c].append(row.get(c, np.nan))
    if errors:
        more = f"; and {len(errors) - MAX_REPORTED} more" if len(errors) > MAX_REPORTED else ""
        raise EfficacyDataError(f"{path}: " + "; ".join(errors[:MAX_REPORTED]) + more)
    out = {c: np.array(values[c], float) for c in cols}
    out.setdefault("sigma_E", None)
    out["comments"] = comments
    return out


def write_efficacy_csv(
    path: str | os.PathLike,
    s: ArrayLike,
    b: ArrayLike,
    h: ArrayLike,
    E: ArrayLike,
    sigma_E: ArrayLike | None = None,
    comment: str | None = None,
) -> pathlib.Path:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = [np.asarray(x, float) for x in (s, b, h, E)]
    n = cols[0].size
    cols = [np.broadcast_to(c, (n,)) for c in cols]
    with open(path, "w", newline="") as fh:
        for line in (comment or "").splitlines():
            fh.write(f"# {line}\n")
        w = csv.writer(fh)
        w.writerow(list(REQUIRED) + (["sigma_E"] if sigma_E is not None else []))
        sig = None if sigma_E is None else np.broadcast_to(np.asarray(sigma_E, float), (n,))
        for i in range(n):
            row = [f"{c[i]:.17g}" for c in cols]
            if sig is not None:
                row.append(f"{sig[i]:.17g}")
            w.writerow(row)
    return path


def synthetic_efficacy(
    model: str = "inclined",
    *,
    s: ArrayLike,
    b: ArrayLike,
    h: ArrayLike,
    phi: ArrayLike,
    gamma: ArrayLike = UNIT_WEIGHT,
    q: ArrayLike = 0.0,
    noise: float = 0.0,
    seed: int = 0,
    **params,
) -> dict:
    """In-silico efficacy data computed by ``model`` (plus optional Gaussian noise of std ``noise``).

    Returns a dict like :func:`load_efficacy_csv` with a ``comments`` entry stating its origin.
    """
    from pembjax.arching.api import evaluate

    s, b, h = np.broadcast_arrays(*(np.asarray(x, float) for x in (s, b, h)))
    E = np.asarray(
        evaluate(
            model, s, b, h, phi, gamma, q, closed_form=model.startswith("inclined"), n_profile=2, **params
        ).efficacy
    )
    rng = np.random.default_rng(seed)
    if noise:
        E = E + noise * rng.standard_normal(E.shape)
    desc = (
        f"SYNTHETIC (in-silico) data computed by pembjax.arching model {model!r} with phi = {phi!r} rad, "
        f"gamma = {gamma!r}, q = {q!r}, {params!r}, Gaussian noise std {noise!r} (seed {seed}); "
        "not experimental data"
    )
    return {
        "s": s.ravel(),
        "b": b.ravel(),
        "h": h.ravel(),
        "E": E.ravel(),
        "sigma_E": None if not noise else np.full(E.size, float(noise)),
        "comments": [desc],
    }
