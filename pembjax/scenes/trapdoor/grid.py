"""The ``trapdoor-grid`` runner: one trapdoor case per (s, h), each in its own checkpoint folder, and
the grid's table, CSV and figure (the command itself: :mod:`pembjax.scenes.trapdoor.cli`).

Layout of a grid folder: ``cases/<case>/`` (:func:`~pembjax.scenes.trapdoor.case.case_name`) with
``checkpoint/`` while the case runs, then ``summary.json`` and ``result.npz``; beside ``cases/``
``trapdoor_grid.csv``, ``trapdoor_grid_table.csv``, ``trapdoor_grid.json`` (rewritten after each
finished case, in grid order) and ``trapdoor_grid_efficacy.png``; ``lifts/`` is the grid's
:class:`pembjax.samples.LiftStore`: the multilayer samples of one s and seed compute their common first
lifts once (the h = 600 mm sample's first five serve h = 200 ... 500 mm), bit for bit what each case
would compute alone. The cases go to the execution layer :mod:`pembjax.parallel` (:func:`run_grid`),
costliest first (:func:`estimated_cost`, counting for a case whose first lifts a taller case computes
only its own last lift).
"""
from __future__ import annotations

import json
import logging
import math
import os
import sys
from collections.abc import Iterable
from typing import TYPE_CHECKING

from pembjax import atomic
from pembjax.errors import UsageError
from pembjax.scenes.trapdoor.case import TrapdoorCase, case_name

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

logger = logging.getLogger("pembjax.trapdoor")

#: the case fields stored with a finished case's summary (``grid_parameters``): the fields the CLI sets;
#: a summary written with other values is refused (the others are fixed by the CLI)
GRID_KEY_FIELDS = ("s", "b", "h", "delta_max", "speed", "inertial_number_target", "sample_method", "seed",
                   "n_records", "stages", "hold", "settle_frictionless", "sample_kwargs")


class GridError(Exception):
    """The grid cannot go on or has nothing to report: one line, and the exit status ``status``."""

    def __init__(self, message, status=2):
        super().__init__(message)
        self.status = status


def grid_key(case: TrapdoorCase) -> dict:
    """``grid_parameters`` of a case: the JSON-ready values of :data:`GRID_KEY_FIELDS`."""
    return json.loads(json.dumps({k: getattr(case, k) for k in GRID_KEY_FIELDS}))


def model_efficacies(s: float, b: float, h: float, phi_deg: float, gamma: float,
                     models: Iterable[str] | None = None) -> dict:
    """E of the analytic models (pembjax.arching) for the same geometry; errors are reported, not raised."""
    out = {}
    try:
        from pembjax.arching import MODELS, evaluate
    except Exception as e:  # pragma: no cover - the arching module is optional here
        return {"error": str(e)}
    for m in (MODELS if models is None else models):
        try:
            out[m] = float(evaluate(m, s, b, h, math.radians(phi_deg), gamma).efficacy)
        except Exception as e:  # noqa: BLE001 - report, do not fail the DEM run
            out[m] = f"error: {e}"
    return out


def read_summary(path: str) -> dict:
    """A finished case's summary.json; UsageError naming the file when it is unreadable or incomplete."""
    try:
        with open(path) as f:
            sm = json.load(f)
        if not isinstance(sm, dict):
            raise ValueError("not a JSON object")
        missing = [k for k in ("grid_parameters", "sigma_E", "s", "b", "h", "efficacy") if k not in sm]
        if missing:
            raise ValueError(f"keys {missing} missing")
    except (OSError, ValueError) as e:
        raise UsageError(f"{path} cannot be used ({e}); delete it (and result.npz beside it) to run the case "
                         "again") from None
    return sm




TABLE_COLUMNS = ("s", "b", "h", "seed", "s_minus_b", "n_particles", "E", "sigma_E", "E_initial",
                 "external_failure_surface", "theta_deg", "k_external", "h_gt_s_minus_b",
                 "agrees_with_study", "unit_weight", "inertial_number", "speed", "steps", "lower_steps", "wall_time_s",
                 "E_inclined", "E_terzaghi")



def sigma_E(held_efficacy: ArrayLike) -> float:
    """Standard deviation of the held E over the second half of the stages (nan with fewer than 2)."""
    import numpy as np
    held = np.asarray(held_efficacy[1:], float)
    tail = held[len(held) // 2:]
    return float(np.std(tail, ddof=1)) if tail.size > 1 else float("nan")


def case_seed(c: dict) -> int:
    """The sample seed of a finished case's summary (its ``grid_parameters``)."""
    return int((c.get("grid_parameters") or {}).get("seed", 0))


def table_row(c: dict) -> dict:
    """One row of the grid table (a dict keyed by TABLE_COLUMNS) from a case summary."""
    models = c.get("models") or {}
    m = lambda k: models.get(k) if isinstance(models.get(k), float) else None  # noqa: E731
    steps = c.get("steps") or {}
    return dict(s=c["s"], b=c["b"], h=c["h"], seed=case_seed(c), s_minus_b=c["s"] - c["b"],
                n_particles=c["n_particles"],
                E=c["efficacy"], sigma_E=c["sigma_E"], E_initial=c["efficacy_initial"],
                external_failure_surface=c["external_failure_surface"], theta_deg=c["theta_deg"],
                k_external=c["k_external"], h_gt_s_minus_b=c["h_gt_s_minus_b"],
                agrees_with_study=c["external_matches_study"], unit_weight=c["unit_weight"],
                inertial_number=c["inertial_number"], speed=c["speed"],
                steps=int(steps.get("settle", 0) + steps.get("lower", 0) + steps.get("hold", 0)),
                lower_steps=int(steps.get("lower", 0)),
                wall_time_s=(c.get("wall_time_s") or {}).get("total"),
                E_inclined=m("inclined"), E_terzaghi=m("terzaghi"))


SEED_COLUMNS = ("s", "b", "h", "s_minus_b", "h_gt_s_minus_b", "seeds", "n_seeds", "n_external",
                "agrees_with_study", "E_mean", "E_std", "E_min", "E_max", "sigma_E_plateau_mean",
                "theta_deg_mean", "theta_deg_std", "k_external_mean", "k_external_std", "E_inclined",
                "E_terzaghi")


def _mean_std(values):
    """(mean, sample std with ddof = 1) of the finite values; None where there are too few."""
    import numpy as np
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    return (float(v.mean()) if v.size else None), (float(v.std(ddof=1)) if v.size > 1 else None)


def seed_scatter(cases: list[dict]) -> list[dict]:
    """The scatter of each case (s, b, h) over its sample seeds: one dict keyed by :data:`SEED_COLUMNS`
    per (s, b, h), in order of first appearance.

    ``n_external``: seeds whose run found an external failure surface; ``agrees_with_study``: seeds
    whose verdict is the study's (external surface exactly when h > s - b); E mean, sample std (ddof 1,
    None with one seed), min and max over the seeds; ``sigma_E_plateau_mean``: the mean of the seeds'
    plateau scatter (:func:`sigma_E`), for comparison; theta and k along the surface: mean and std over
    the seeds that found one (None when none or, for the std, one did); the models' E (the same for
    every seed up to the unit weight): their mean.
    """
    groups: dict = {}
    for c in cases:
        groups.setdefault((c["s"], c["b"], c["h"]), []).append(c)
    rows = []
    for (s, b, h), cs in groups.items():
        rs = [table_row(c) for c in cs]
        ext = [r for r in rs if r["external_failure_surface"]]
        E_mean, E_std = _mean_std([r["E"] for r in rs])
        th_mean, th_std = _mean_std([r["theta_deg"] for r in ext])
        k_mean, k_std = _mean_std([r["k_external"] for r in ext])
        rows.append(dict(s=s, b=b, h=h, s_minus_b=s - b, h_gt_s_minus_b=rs[0]["h_gt_s_minus_b"],
                         seeds=" ".join(str(r["seed"]) for r in rs), n_seeds=len(rs), n_external=len(ext),
                         agrees_with_study=sum(bool(r["agrees_with_study"]) for r in rs),
                         E_mean=E_mean, E_std=E_std, E_min=min(r["E"] for r in rs), E_max=max(r["E"] for r in rs),
                         sigma_E_plateau_mean=_mean_std([r["sigma_E"] for r in rs])[0],
                         theta_deg_mean=th_mean, theta_deg_std=th_std, k_external_mean=k_mean, k_external_std=k_std,
                         E_inclined=_mean_std([r["E_inclined"] for r in rs])[0],
                         E_terzaghi=_mean_std([r["E_terzaghi"] for r in rs])[0]))
    return rows


def several_seeds(rows: list[dict]) -> bool:
    """Whether some case of :func:`seed_scatter`'s rows ran with more than one seed."""
    return any(r["n_seeds"] > 1 for r in rows)


def pooled_seed_std(rows: list[dict]) -> float | None:
    """The root-mean-square of the seed std of the cases with at least two seeds (None without any)."""
    import numpy as np
    v = [r["E_std"] for r in rows if r["E_std"] is not None and r["n_seeds"] > 1]
    return float(np.sqrt(np.mean(np.square(v)))) if v else None


def _csv_text(columns, rows):
    import csv
    import io
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(columns)
    for r in rows:
        w.writerow(["" if r[k] is None else (f"{r[k]:.10g}" if isinstance(r[k], float) else r[k]) for k in columns])
    return buf.getvalue()


def write_grid_outputs(out: str, cases: list[dict]) -> dict:
    """(Re)write the grid files from the finished case summaries; returns their paths.

    With several seeds of one case (s, b, h) also ``trapdoor_grid_seeds.csv`` (:func:`seed_scatter`)
    and ``trapdoor_grid_seed_mean.csv``: an efficacy CSV (:mod:`pembjax.arching.data`) of the seed
    mean of E per case with sigma_E the seeds' std -- for a case with one seed, the pooled std of the
    others (:func:`pooled_seed_std`; the CSV's comment says so) -- for ``arching-fit`` with the seed
    scatter as the error.
    """
    from pembjax.arching.data import write_efficacy_csv
    files = {}
    files["csv"] = os.path.join(out, "trapdoor_grid.csv")
    with atomic.atomic_path(files["csv"]) as tmp:
        write_efficacy_csv(tmp, [c["s"] for c in cases], [c["b"] for c in cases],
                           [c["h"] for c in cases], [c["efficacy"] for c in cases],
                           sigma_E=[c["sigma_E"] for c in cases],
                           comment="pembjax trapdoor-grid: in-silico DEM efficacy E = F_p / W at delta_max "
                                   "(door held)")
    files["table"] = os.path.join(out, "trapdoor_grid_table.csv")
    atomic.write_text(files["table"], _csv_text(TABLE_COLUMNS, [table_row(c) for c in cases]))
    files["json"] = os.path.join(out, "trapdoor_grid.json")
    atomic.write_json(files["json"], cases)
    rows = seed_scatter(cases)
    if several_seeds(rows):
        files["seeds"] = os.path.join(out, "trapdoor_grid_seeds.csv")
        atomic.write_text(files["seeds"], _csv_text(SEED_COLUMNS, rows))
        pooled = pooled_seed_std(rows)
        one = [r for r in rows if r["n_seeds"] == 1]
        # a zero spread (identical seeds) cannot be the error of a chi2: no seed-mean CSV then
        if pooled is not None and pooled > 0 and all(r["E_std"] is None or r["E_std"] > 0 for r in rows):
            files["seed_mean_csv"] = os.path.join(out, "trapdoor_grid_seed_mean.csv")
            with atomic.atomic_path(files["seed_mean_csv"]) as tmp:
                write_efficacy_csv(tmp, [r["s"] for r in rows], [r["b"] for r in rows], [r["h"] for r in rows],
                                   [r["E_mean"] for r in rows],
                                   sigma_E=[pooled if r["n_seeds"] == 1 else r["E_std"] for r in rows],
                                   comment="pembjax trapdoor-grid: in-silico DEM efficacy, the mean over each case's "
                                           "sample seeds; sigma_E = the seeds' sample std"
                                           + (f" ({len(one)} case(s) with one seed take the pooled std "
                                              f"{pooled:.4g} of the others)" if one else ""))
    return files


def plot_grid(cases: list[dict], path: str, *, phi_deg: float = 24.0, gamma: float | None = None,
              models: Iterable[str] = ("inclined", "terzaghi")) -> str:
    """E(h) per spacing: DEM (filled marker = external surface found) beside the analytic models.

    With several seeds of a case the marker is their mean E and its bar their std (:func:`seed_scatter`),
    filled when most seeds found an external surface; otherwise one marker per case, bar the plateau std.

    The models are evaluated with ``phi_deg`` and ``gamma`` (default: the median DEM unit weight of the
    cases; E of these models does not depend on it without surcharge) on a fine h grid per spacing.
    """
    import numpy as np
    from pembjax.arching import evaluate
    import matplotlib
    from pembjax.plotting import figure
    gamma = float(np.median([c["unit_weight"] for c in cases])) if gamma is None else float(gamma)
    fig, ax = figure(figsize=(10, 4.8))
    spacings = sorted({(c["s"], c["b"]) for c in cases})
    scatter = seed_scatter(cases)
    seeds = several_seeds(scatter)
    h_all = np.array([c["h"] for c in cases])
    colors = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = {"inclined": "-", "terzaghi": "--", "inclined-projected": "-.", "terzaghi-classical": ":"}
    for i, (s, b) in enumerate(spacings):
        col = colors[i % len(colors)]
        if seeds:   # one marker per case: the seed mean, bars the seeds' std, filled when most seeds found one
            rs = sorted((r for r in scatter if (r["s"], r["b"]) == (s, b)), key=lambda r: r["h"])
            h = np.array([r["h"] for r in rs])
            E = np.array([r["E_mean"] for r in rs])
            ext = np.array([2 * r["n_external"] > r["n_seeds"] for r in rs])
            sig = np.array([r["E_std"] or 0.0 for r in rs])
            note = "\n(filled: external surface\nin most seeds; bars: seed std)"
        else:
            cs = sorted((c for c in cases if (c["s"], c["b"]) == (s, b)), key=lambda c: c["h"])
            h = np.array([c["h"] for c in cs])
            E = np.array([c["efficacy"] for c in cs])
            ext = np.array([bool(c["external_failure_surface"]) for c in cs])
            sig = np.array([c["sigma_E"] if np.isfinite(c["sigma_E"]) else 0.0 for c in cs])
            note = "\n(filled: external surface;\nbars: plateau std)"
        ax.errorbar(h[ext] * 1e3, E[ext], yerr=sig[ext], fmt="o", color=col, ms=6, capsize=2,
                    label=f"DEM s = {s * 1e3:.0f} mm" + (note if i == 0 else ""))
        ax.errorbar(h[~ext] * 1e3, E[~ext], yerr=sig[~ext], fmt="o", mfc="none", color=col, ms=6, capsize=2)
        hh = np.linspace(0.5 * h_all.min(), 1.25 * h_all.max(), 60)
        for m in models:
            try:
                Em = np.asarray(evaluate(m, np.full_like(hh, s), np.full_like(hh, b), hh, np.radians(phi_deg),
                                         gamma, closed_form=m.startswith("inclined")).efficacy, float)
            except Exception as e:  # noqa: BLE001 - a model outside its validity: say so, plot the rest
                print(f"[trapdoor-grid] model {m} not plotted for s = {s}: {e}", file=sys.stderr)
                continue
            ax.plot(hh * 1e3, Em, styles.get(m, "-"), color=col, lw=1,
                    label=f"{m}, s = {s * 1e3:.0f} mm")
        ax.axvline((s - b) * 1e3, color=col, lw=0.5, ls=":")
    ax.set_xlabel("embankment height h [mm] (dotted: h = s - b)")
    ax.set_ylabel("efficacy E at $\\delta_{max}$")
    ax.set_ylim(0, 1)
    ax.set_title(f"trapdoor grid: DEM vs arching models ($\\varphi$ = {phi_deg:g}$^\\circ$, "
                 f"$\\gamma$ = {gamma / 1e3:.1f} kN/m$^3$)", fontsize=10)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))  # beside the axes, off the data
    fig.savefig(path, dpi=130, bbox_inches="tight")
    return path


def estimated_cost(case: TrapdoorCase, own_lifts: int | None = None) -> float:
    """Relative cost of one grid case, for ordering the queue (costliest first): disks x steps.

    Disks ~ s h (the same sample density for every case). Steps: ~250,000 of settling and holds, the
    lowering steps delta / (v dt) at the speed the case will use (its ``speed``, or the target inertial
    number with gamma ~ 60 kN/m^3 and d_mean ~ 3.4 mm of the default sample, capped by the free-fall lag,
    as :func:`pembjax.scenes.trapdoor.trapdoor_test` picks it), and ~60,000 step-equivalents per 0.1 m
    lift of the multilayer compaction. On the 18 full-size cases of benchmarks/README.md this correlates
    with the measured wall times at r = 0.97. ``own_lifts``: the lifts this case computes itself when
    its first lifts come from a taller case of the grid (:func:`shares_lifts`; default all).
    """
    from pembjax.scenes.trapdoor.quasistatic import speed_for_inertial_number, speed_for_lag
    s, h = case.s, case.h
    speed = case.speed
    if speed is None:
        speed = min(speed_for_inertial_number(case.inertial_number_target, h, 3.4e-3, 60e3),
                    speed_for_lag(case.lag_fraction * case.delta_max))
    lifts = math.ceil(h / 0.1 - 1e-9) if case.sample_method == "multilayer" else 1
    if own_lifts is not None:
        lifts = min(lifts, own_lifts)
    return s * h * (250e3 + case.delta_max / (speed * case.dt) + 60e3 * lifts)


def sample_chain(case: TrapdoorCase) -> str | None:
    """What a case's multilayer sample shares with the grid's other heights -- its width s, seed and
    compaction keywords -- as a string; None for another sample method. (Only for ordering the queue:
    the lift store's own keys decide what is shared.)"""
    if case.sample_method != "multilayer":
        return None
    return json.dumps(dict(s=float(case.s), seed=int(case.seed), kwargs=case.sample_kwargs or {}),
                      sort_keys=True, default=float)


def shares_lifts(cases: list[TrapdoorCase]) -> list[bool]:
    """For each case: whether a taller case of the list has the same sample chain (:func:`sample_chain`),
    so that its first lifts come from the grid's lift store."""
    tallest: dict = {}
    for c in cases:
        chain = sample_chain(c)
        if chain is not None:
            tallest[chain] = max(tallest.get(chain, 0.0), c.h)
    return [sample_chain(c) is not None and c.h < tallest[sample_chain(c)] for c in cases]


def run_grid_case(spec: dict) -> tuple[dict, float]:
    """Run (or resume from its checkpoint) one grid case in its folder; returns ``(summary, wall time [s])``.

    ``spec``: case (a :class:`TrapdoorCase`), key (the options stored with the summary), phi [deg],
    folder, checkpoint_every, label, log, progress. Writes ``result.npz`` and then ``summary.json``
    (atomically) in the folder. Runs wherever the execution layer puts it (:mod:`pembjax.parallel`):
    this process, a pool worker or a dask worker.
    """
    import time
    from pembjax.scenes import trapdoor as T       # looked up at call time (tests put a stand-in there)
    case, folder = spec["case"], spec["folder"]
    s, b, h = case.s, case.b, case.h
    name = os.path.basename(folder)
    ck = os.path.join(folder, "checkpoint")
    how = "resuming from its checkpoint" if os.path.isdir(ck) and os.listdir(ck) else "starting"
    if spec.get("log"):
        cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else "all"
        print(f"[trapdoor-grid] {spec['label']} {name} (s = {s} m, h = {h} m): {how} "
              f"[pid {os.getpid()}, cores {cores}]", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    res = T.trapdoor_test(case, progress=spec.get("progress", False), checkpoint_dir=ck,
                          checkpoint_every=spec["checkpoint_every"], lift_store=spec.get("lift_store"))
    sm = res.summary()
    sm["sigma_E"] = sigma_E(res.held_efficacy)
    sm["models"] = model_efficacies(s, b, h, spec["phi"], res.unit_weight, models=("inclined", "terzaghi"))
    sm["phi_deg_models"] = spec["phi"]
    sm["grid_parameters"] = spec["key"]
    sm["resumed"] = list(res.checkpoint.get("resumed", []))
    T.result_to_npz(res, os.path.join(folder, "result.npz"))
    atomic.write_json(os.path.join(folder, "summary.json"), sm)
    return sm, time.perf_counter() - t0


def run_grid(out: str, cases: list[TrapdoorCase], *, phi: float, checkpoint_every: int, report: bool = False,
             quiet: bool = False, jobs: int | None = None, scheduler: str | None = None,
             dask_local: int | None = None, backend_option: str = "--jobs") -> dict:
    """Run the cases of a grid (a list of :class:`TrapdoorCase` in grid order) in ``out``/cases/.

    A case whose ``summary.json`` exists is skipped (refused, :class:`GridError`, when it was written
    with other options); with ``report`` nothing runs and the unfinished cases are listed as missing.
    The others go to :func:`pembjax.parallel.open_backend` (``jobs`` / ``scheduler`` / ``dask_local``;
    default one worker per usable core, at most one per case), costliest first; the grid files are
    rewritten after each finished case. A failing case is reported on stderr and the others go on.
    ``quiet``: no progress lines. Returns dict(cases (the finished summaries, grid order), failed,
    missing, status: 0, or 2 when each failure was a ValueError, else 1).
    """
    from pembjax import parallel
    log = (lambda *a: None) if quiet else (lambda msg: logger.info("[trapdoor-grid] %s", msg))
    done, tasks, missing = {}, [], []
    sharing = shares_lifts(cases)
    for i, case in enumerate(cases):
        s, h = case.s, case.h
        name = case_name(s, case.b, h, case.seed)
        folder = os.path.join(out, "cases", name)
        what = f"s = {s} m, h = {h} m" + (f", seed {case.seed}" if case.seed else "")
        if not report:
            os.makedirs(folder, exist_ok=True)
        summary_path = os.path.join(folder, "summary.json")
        key = grid_key(case)
        if os.path.exists(summary_path):
            sm = read_summary(summary_path)
            if sm.get("grid_parameters") != key:
                raise GridError(f"{summary_path} was written with other options ({sm.get('grid_parameters')}); "
                                "use another --out")
            sm["sigma_E"] = float(sm["sigma_E"]) if sm["sigma_E"] is not None else float("nan")
            done[i] = sm
            log(f"case {i + 1}/{len(cases)} {what}: finished before, skipped")
            continue
        if report:
            missing.append(dict(s=s, h=h, seed=case.seed))
            log(f"case {i + 1}/{len(cases)} {what}: not finished, left out (--report)")
            continue
        spec = dict(case=case, key=key, phi=phi, folder=folder, checkpoint_every=checkpoint_every,
                    label=f"case {i + 1}/{len(cases)}", log=not quiet, lift_store=os.path.join(out, "lifts"))
        tasks.append(parallel.Task(name, run_grid_case, (spec,),
                                   cost=estimated_cost(case, own_lifts=2 if sharing[i] else None),
                                   data=dict(index=i, s=s, h=h, seed=case.seed)))
    failed, errors, walls = [], [], []
    if tasks:
        if jobs is None and scheduler is None and dask_local is None:    # one per core, <= cases
            jobs = min(len(parallel.usable_cores()), len(tasks))
        try:
            backend = parallel.open_backend(jobs=jobs, scheduler=scheduler, dask_local=dask_local)
        except (ValueError, OSError) as e:
            raise GridError(f"{backend_option}: {e}") from None
        with backend:
            info = backend.describe()
            log(f"{len(tasks)} case(s) to run on {info}"
                + ("; costliest first" if backend.workers > 1 else ""))
            for task in tasks:
                task.args[0]["progress"] = not quiet and backend.workers == 1
            for n_done, (task, value, err) in enumerate(parallel.run(backend, tasks), 1):
                left = len(tasks) - n_done
                d = task.data
                if err is not None:
                    failed.append(dict(s=d["s"], h=d["h"], seed=d["seed"], case=task.name,
                                       error=f"{type(err).__name__}: {err}"))
                    errors.append(err)
                    print(f"pembjax trapdoor-grid: error: case {task.name} (s = {d['s']}, h = {d['h']}) failed: "
                          f"{type(err).__name__}: {err}; {left} left", file=sys.stderr, flush=True)
                    continue
                sm, wall = value
                walls.append(wall)
                done[d["index"]] = sm
                write_grid_outputs(out, [done[j] for j in sorted(done)])
                eta = left * sum(walls) / len(walls) / backend.workers
                log(f"case {task.name} done in {wall:.0f} s: E = {sm['efficacy']:.4f}, external surface "
                    f"{sm['external_failure_surface']} (h > s - b: {sm['h_gt_s_minus_b']}), {sm['n_particles']} "
                    f"disks; {left} left, eta ~{eta:.0f} s")
    # exit status with failed cases: 2 when each failure was a ValueError (bad options for that case), else 1
    status = (2 if all(isinstance(e, ValueError) for e in errors) else 1) if errors else 0
    return dict(cases=[done[j] for j in sorted(done)], failed=failed, missing=missing, status=status)
