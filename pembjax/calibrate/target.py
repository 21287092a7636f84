"""Target curves of the calibration: the CSV format, in-silico targets and the cached sample packings.

- :class:`Target` / :func:`load_target_csv` / :meth:`Target.to_csv`: curves q(eps_a) (and optionally
  eps_v(eps_a)) per confining stress, read with one-line errors (:class:`TargetError`);
- :func:`target_from_simulation`: the forward model's curves at given parameters as a target;
- :func:`make_packings`: square samples by radius expansion, cached in :mod:`pembjax.store` files keyed
  by every generation option.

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

from pembjax.calibrate.forward import BiaxialProblem, production_default, simulate
from pembjax.errors import read_text_file
from pembjax.scenes import biaxial as bx
from pembjax.study import POROSITY

class TargetError(ValueError):
    """A target CSV that cannot be used (missing columns, bad numbers, too few points)."""


@dataclass
class Target:
    """Target curves per confining stress: ``curves[sigma3] = (eps_a, q, eps_v or None)`` (SI, sorted).

    A target averaged over several samples (:func:`production_target`) also has ``spread[sigma3] =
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
    def confining(self) -> np.ndarray:
        """The confining stresses [Pa], ascending."""
        return np.array(sorted(self.curves))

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
                    w.writerow([repr(float(s3)), repr(float(e[k])), repr(float(q[k]))]
                               + ([repr(float(v[k]))] if has_v else [])
                               + [repr(float(self.unload[s3][c[len("unload_"):]])) for c in ucols])


#: optional columns of a target CSV: an unload-reload loop per sigma3, the same value on each of its rows
UNLOAD_COLUMNS = ("unload_at", "unload_strain", "unload_poisson", "unload_modulus")
#: the loop's measured values (the columns after where the loop is)
UNLOAD_VALUES = ("poisson", "modulus")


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
    text = read_text_file(path, TargetError)
    lines = [(i + 1, ln) for i, ln in enumerate(io.StringIO(text, newline=""))
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise TargetError(f"{path}: empty (expected a header sigma3,axial_strain,q[,volumetric_strain])")
    header = [h.strip().lower() for h in next(csv.reader([lines[0][1]]))]
    need = ["sigma3", "axial_strain", "q"]
    missing = [c for c in need if c not in header]
    if missing:
        raise TargetError(f"{path}: missing column(s) {missing}; header is {header} "
                          f"(expected sigma3,axial_strain,q[,volumetric_strain], SI units)")
    cols = need + (["volumetric_strain"] if "volumetric_strain" in header else [])
    ucols = [c for c in UNLOAD_COLUMNS if c in header]
    if ucols and not ({"unload_at", "unload_strain"} <= set(ucols) and set(ucols) & {"unload_poisson", "unload_modulus"}):
        raise TargetError(f"{path}: an unload-reload loop needs the columns unload_at, unload_strain and "
                          f"unload_poisson and/or unload_modulus; got {ucols}")
    cols = cols + ucols
    idx = [header.index(c) for c in cols]
    rows = []
    for lineno, ln in lines[1:]:
        vals = next(csv.reader([ln]))
        if len(vals) < len(header):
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
    bad = (a[:, 1] < -1e-9) | (a[:, 1] >= 0.5)  # (-1e-9 tolerates the round-off of a recorded zero)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise TargetError(f"{path}:{lines[k + 1][0]}: column 'axial_strain' must be in [0, 0.5); "
                          f"got {float(a[k, 1])!r}")
    curves, unload = {}, {}
    for s3 in np.unique(a[:, 0]):
        rows_s3 = np.flatnonzero(a[:, 0] == s3)
        sub = a[rows_s3]
        if len(sub) < 2:
            raise TargetError(f"{path}: sigma3={s3:g} Pa has {len(sub)} point(s); need at least 2")
        d = np.diff(sub[:, 1])
        if np.any(d == 0):
            raise TargetError(f"{path}: sigma3={s3:g} Pa has repeated axial_strain values")
        if np.any(d < 0):       # an unloading branch or rows out of order: the loading curve is not defined
            k = rows_s3[int(np.argmax(d < 0)) + 1]
            raise TargetError(f"{path}:{lines[k + 1][0]}: column 'axial_strain' must increase within "
                              f"sigma3={s3:g} Pa (one loading curve, rows in order); got {float(a[k, 1])!r} "
                              f"after {float(a[rows_s3[int(np.argmax(d < 0))], 1])!r}")
        nv = 4 if "volumetric_strain" in cols else 3
        curves[float(s3)] = (sub[:, 1], sub[:, 2], sub[:, 3] if nv > 3 else None)
        if ucols:
            loop = {}
            for j, c in enumerate(ucols):
                col = sub[:, nv + j]
                if np.any(col != col[0]):
                    k = rows_s3[int(np.argmax(col != col[0]))]
                    raise TargetError(f"{path}:{lines[k + 1][0]}: column {c!r} must hold one value per sigma3 "
                                      f"(sigma3={s3:g} Pa has {col[0]!r} and {float(a[k, nv + j])!r})")
                loop[c[len("unload_"):]] = float(col[0])
            if not 0 < loop["strain"] < loop["at"] < 0.5:
                raise TargetError(f"{path}: sigma3={s3:g} Pa: need 0 < unload_strain < unload_at < 0.5; got "
                                  f"unload_at {loop['at']!r}, unload_strain {loop['strain']!r}")
            if loop.get("modulus", 1.0) <= 0:
                raise TargetError(f"{path}: sigma3={s3:g} Pa: unload_modulus must be > 0 Pa; got {loop['modulus']!r}")
            unload[float(s3)] = loop
    if unload and len({(u["at"], u["strain"]) for u in unload.values()}) > 1:
        raise TargetError(f"{path}: unload_at and unload_strain must be the same at every sigma3 (one loop "
                          f"of the test); got {sorted({(u['at'], u['strain']) for u in unload.values()})}")
    return Target(curves=curves, source=path, unload=unload)


def target_from_simulation(problem: BiaxialProblem, theta: Optional[Sequence[float]] = None,
                           label: str = "in-silico") -> Target:
    """Curves of the forward model at ``theta`` (default Table 1) as a :class:`Target` (ensemble means)."""
    out = simulate(problem, theta)
    curves = {float(s3): (out["eps_a"][k], out["q"][k], out["eps_v"][k])
              for k, s3 in enumerate(problem.confining)}
    return Target(curves=curves, label=label)


def production_target(packings: Sequence, width: float, height: float, confining: Sequence[float], *,
                      fit_strain: float = 0.01, n_points: int = 21, label: str = "", **biaxial_kw) -> Target:
    """In-silico target curves from the production biaxial test (:func:`pembjax.scenes.biaxial.biaxial_test`,
    its defaults unless ``biaxial_kw`` says otherwise, e.g. ``axial_strain``) run on each of ``packings``
    (a list of (pos, radii) [m] filling width x height): the mean over the packings of q and eps_v at
    ``n_points`` axial strains from 0 to ``fit_strain`` (each run interpolated there), with their sample
    std (``spread``) and every packing's peak q over its whole run (``peak_q``). The packings should be
    ones the calibrated model never uses (other seeds), as a laboratory's samples are. With an
    ``unload_reload`` loop in ``biaxial_kw`` the curves leave the loop out and ``unload`` holds the mean of
    its nu_ur and E_ur over the packings (``unload_spread`` their std).
    """
    confining = np.asarray(sorted(float(s) for s in confining))
    if not packings:
        raise ValueError("give at least one packing")
    final = biaxial_kw.get("axial_strain", production_default("axial_strain"))
    if not 0 < fit_strain < float(final):
        raise ValueError(f"fit_strain must be in (0, axial_strain); got {fit_strain}")
    grid = np.linspace(0.0, fit_strain, int(n_points))
    q_all, v_all, pk, ur = [], [], [], []
    for pos, r in packings:
        res = bx.biaxial_test(pos, r, width, height, confining, **biaxial_kw)
        ea, q, ev = (bx.monotonic(res, n) for n in ("axial_strain", "q", "volumetric_strain"))
        q_all.append([np.interp(grid, ea[k], q[k]) for k in range(len(confining))])
        v_all.append([np.interp(grid, ea[k], ev[k]) for k in range(len(confining))])
        pk.append(res.peak_q)
        if res.unload_reload:
            ur.append((res.unload_reload["poisson"], res.unload_reload["modulus"]))
    q_all, v_all, pk = np.asarray(q_all), np.asarray(v_all), np.asarray(pk)      # (P, S, n), (P, S)
    ddof = 1 if len(packings) > 1 else 0
    curves = {float(s3): (grid.copy(), q_all[:, k].mean(0), v_all[:, k].mean(0)) for k, s3 in enumerate(confining)}
    spread = {float(s3): (q_all[:, k].std(0, ddof=ddof), v_all[:, k].std(0, ddof=ddof))
              for k, s3 in enumerate(confining)}
    peak_q = {float(s3): pk[:, k].copy() for k, s3 in enumerate(confining)}
    unload, unload_spread = {}, {}
    if ur:
        loop = biaxial_kw["unload_reload"]
        nu, em = np.array([u[0] for u in ur]), np.array([u[1] for u in ur])      # (P, S)
        for k, s3 in enumerate(confining):
            unload[float(s3)] = dict(at=float(loop.get("at", bx.UNLOAD_RELOAD["at"])),
                                     strain=float(loop.get("strain", bx.UNLOAD_RELOAD["strain"])),
                                     poisson=float(nu[:, k].mean()), modulus=float(em[:, k].mean()))
            unload_spread[float(s3)] = dict(poisson=float(nu[:, k].std(ddof=ddof)), modulus=float(em[:, k].std(ddof=ddof)))
    return Target(curves=curves, label=label or f"in-silico: production biaxial test on {len(packings)} packing(s)",
                  spread=spread, peak_q=peak_q, unload=unload, unload_spread=unload_spread)


# ---------------------------------------------------------------------------------------- samples

SAMPLE_CACHE_VERSION = 1


def sample_cache_key(size: float, seed: int, porosity: float, kw: dict) -> dict:
    """Key of a cached calibration sample: every argument of the sample's generation, exactly."""
    import jax.numpy as jnp
    return dict(kind="pembjax.calibrate.sample", version=SAMPLE_CACHE_VERSION, size=float(size),
                seed=int(seed), porosity=float(porosity), options=kw,
                x64=bool(jnp.zeros(()).dtype == jnp.float64))


def make_packings(size: float, seeds: Sequence[int] = (0,), porosity: float = POROSITY,
                  cache_dir: Optional[str] = None, force: bool = False, **kw) -> list:
    """Square samples [m] by radius expansion for each seed (cached in ``cache_dir`` if given): a list
    of (pos (N, 2), radii (N,)) [m], the ``packings`` of :func:`pembjax.calibrate.forward.make_problem`.

    A cached sample is a :mod:`pembjax.store` file named by its size and the sha256 of its full key
    (size and porosity as exact floats, seed, the generation options ``kw``, the precision): it is reused
    only for exactly these settings; a damaged file is regenerated with a StoreWarning and rewritten
    atomically; ``force=True`` regenerates without reading.
    """
    from pembjax import store
    out = []
    for s in seeds:
        path = key = None
        if cache_dir:
            os.makedirs(cache_dir, exist_ok=True)
            path, key = _sample_path(size, s, porosity, kw, cache_dir)
            found = None if force else store.load(path, key, what="calibration sample cache",
                                                  on_mismatch="recompute")
            if found is not None:
                out.append((found.arrays["pos"], found.arrays["radii"]))
                continue
        pos, r, _ = bx.biaxial_sample(size, porosity, seed=s, **kw)
        if path:
            store.save(path, key, dict(pos=np.asarray(pos), radii=np.asarray(r)))
        out.append((pos, r))
    return out


def _sample_path(size, seed, porosity, kw, cache_dir):
    from pembjax import store
    key = sample_cache_key(size, seed, porosity, kw)
    return os.path.join(cache_dir, f"biaxial_{size * 1000:.4g}mm_seed{seed}_{store.key_digest(key)[:16]}.npz"), key


def cached_packing(size: float, seed: int, cache_dir: str, porosity: float = POROSITY, **kw) -> Optional[tuple]:
    """The packing :func:`make_packings` would take from ``cache_dir`` (pos, radii), or None when it is not
    there (or damaged, or of other settings); makes nothing."""
    from pembjax import store
    path, key = _sample_path(size, seed, porosity, kw, cache_dir)
    if not os.path.exists(path):
        return None
    found, _ = store.read(path, key)
    return None if found is None else (found.arrays["pos"], found.arrays["radii"])
