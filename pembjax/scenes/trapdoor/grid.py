"""The ``trapdoor-grid`` runner: one trapdoor case per (s, h), each in its own checkpoint folder, and
the grid's table, CSV and figure (the command itself: :mod:`pembjax.scenes.trapdoor.grid_cli`).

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

from pembjax import atomic
from pembjax.errors import UsageError
from pembjax.scenes.trapdoor.case import TrapdoorCase, case_name
from pembjax.scenes.trapdoor.grid_tables import GRID_FILES, sigma_E, write_grid_outputs

logger = logging.getLogger("pembjax.trapdoor")

#: the case fields stored with a finished case's summary (``grid_parameters``): the fields the CLI sets;
#: a summary written with other values is refused (the others are fixed by the CLI)
GRID_KEY_FIELDS = (
    "s",
    "b",
    "h",
    "delta_max",
    "speed",
    "inertial_number_target",
    "sample_method",
    "seed",
    "n_records",
    "stages",
    "hold",
    "settle_frictionless",
    "sample_kwargs",
)


class GridError(Exception):
    """The grid cannot go on or has nothing to report: one line, and the exit status ``status``."""

    def __init__(self, message, status=2):
        super().__init__(message)
        self.status = status


def grid_key(case: TrapdoorCase) -> dict:
    """``grid_parameters`` of a case: the JSON-ready values of :data:`GRID_KEY_FIELDS`."""
    return json.loads(json.dumps({k: getattr(case, k) for k in GRID_KEY_FIELDS}))


def model_efficacies(
    s: float, b: float, h: float, phi_deg: float, gamma: float, models: Iterable[str] | None = None
) -> dict:
    """E of the analytic models (pembjax.arching) for the same geometry; errors are reported, not raised."""
    out = {}
    try:
        from pembjax.arching import MODELS, evaluate
    except Exception as e:  # pragma: no cover - the arching module is optional here
        return {"error": str(e)}
    for m in MODELS if models is None else models:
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
        raise UsageError(
            f"{path} cannot be used ({e}); delete it (and result.npz beside it) to run the case again"
        ) from None
    return sm


def estimated_cost(case: TrapdoorCase, own_lifts: int | None = None) -> float:
    """Relative cost of one grid case, for ordering the queue (costliest first): disks x steps.

    Disks ~ s h (the same sample density for every case). Steps: ~250,000 of settling and holds, the
    lowering steps delta / (v dt) at the speed the case will use (its ``speed``, or the target inertial
    number with gamma ~ 60 kN/m^3 and d_mean ~ 3.4 mm of the default sample, capped by the free-fall lag,
    as :func:`pembjax.scenes.trapdoor.trapdoor_test` picks it), and ~60,000 step-equivalents per 0.1 m
    lift of the multilayer compaction. On the 18 full-size cases of benchmarks/trapdoor.md this correlates
    with the measured wall times at r = 0.97. ``own_lifts``: the lifts this case computes itself when
    its first lifts come from a taller case of the grid (:func:`shares_lifts`; default all).
    """
    from pembjax.scenes.trapdoor.quasistatic import speed_for_inertial_number, speed_for_lag

    s, h = case.s, case.h
    speed = case.speed
    if speed is None:
        speed = min(
            speed_for_inertial_number(case.inertial_number_target, h, 3.4e-3, 60e3),
            speed_for_lag(case.lag_fraction * case.delta_max),
        )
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
    return json.dumps(
        dict(s=float(case.s), seed=int(case.seed), kwargs=case.sample_kwargs or {}), sort_keys=True, default=float
    )


def shares_lifts(cases: list[TrapdoorCase]) -> list[bool]:
    """For each case: whether a taller case of the list has the same sample chain (:func:`sample_chain`),
    so that its first lifts come from the grid's lift store."""
    tallest: dict = {}
    for c in cases:
        chain = sample_chain(c)
        if chain is not None:
            tallest[chain] = max(tallest.get(chain, 0.0), c.h)
    return [sample_chain(c) is not None and c.h < tallest[sample_chain(c)] for c in cases]


def planned_tree(cases: list[TrapdoorCase], *, report: bool = False, plots: bool = True) -> tuple[list, list]:
    """``(folders, files)`` of a grid folder, relative to it, for the cases of :func:`run_grid` (``report``:
    only the files written beside ``cases/``; ``plots``: the figure too): ``cases/<case>/`` with
    ``checkpoint/`` (and its ``case.json``), ``summary.json`` and ``result.npz``, ``lifts/``, and the grid
    files -- what the command checks before the first case runs (:func:`pembjax.cli_common.check_output_tree`)."""
    folders, files = [], []
    if not report:
        folders.append("lifts")
        for c in cases:
            case = os.path.join("cases", case_name(c.s, c.b, c.h, c.seed))
            folders += [case, os.path.join(case, "checkpoint")]
            files += [
                os.path.join(case, "checkpoint", "case.json"),
                os.path.join(case, "summary.json"),
                os.path.join(case, "result.npz"),
            ]
    files += [GRID_FILES[k] for k in ("csv", "table", "json")]
    if len({(c.s, c.b, c.h, c.seed) for c in cases}) > len({(c.s, c.b, c.h) for c in cases}):
        files += [GRID_FILES["seeds"], GRID_FILES["seed_mean_csv"]]
    if plots:
        files.append(GRID_FILES["figure"])
    return folders, files


def run_grid_case(spec: dict) -> tuple[dict, float]:
    """Run (or resume from its checkpoint) one grid case in its folder; returns ``(summary, wall time [s])``.

    ``spec``: case (a :class:`TrapdoorCase`), key (the options stored with the summary), phi [deg],
    folder, checkpoint_every, label, log, progress. Writes ``result.npz`` and then ``summary.json``
    (atomically) in the folder. Runs wherever the execution layer puts it (:mod:`pembjax.parallel`):
    this process, a pool worker or a dask worker.
    """
    import time
    from pembjax.scenes import trapdoor as T  # looked up at call time (tests put a stand-in there)

    case, folder = spec["case"], spec["folder"]
    s, b, h = case.s, case.b, case.h
    name = os.path.basename(folder)
    ck = os.path.join(folder, "checkpoint")
    how = "resuming from its checkpoint" if os.path.isdir(ck) and os.listdir(ck) else "starting"
    if spec.get("log"):
        cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else "all"
        print(
            f"[trapdoor-grid] {spec['label']} {name} (s = {s} m, h = {h} m): {how} [pid {os.getpid()}, cores {cores}]",
            file=sys.stderr,
            flush=True,
        )
    t0 = time.perf_counter()
    res = T.trapdoor_test(
        case,
        progress=spec.get("progress", False),
        checkpoint_dir=ck,
        checkpoint_every=spec["checkpoint_every"],
        lift_store=spec.get("lift_store"),
    )
    sm = res.summary()
    sm["sigma_E"] = sigma_E(res.held_efficacy)
    sm["models"] = model_efficacies(s, b, h, spec["phi"], res.unit_weight, models=("inclined", "terzaghi"))
    sm["phi_deg_models"] = spec["phi"]
    sm["grid_parameters"] = spec["key"]
    sm["resumed"] = list(res.checkpoint.get("resumed", []))
    T.result_to_npz(res, os.path.join(folder, "result.npz"))
    atomic.write_json(os.path.join(folder, "summary.json"), sm)
    return sm, time.perf_counter() - t0


def run_grid(
    out: str,
    cases: list[TrapdoorCase],
    *,
    phi: float,
    checkpoint_every: int,
    report: bool = False,
    quiet: bool = False,
    jobs: int | None = None,
    scheduler: str | None = None,
    dask_local: int | None = None,
    backend_option: str = "--jobs",
) -> dict:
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
                raise GridError(
                    f"{summary_path} was written with other options ({sm.get('grid_parameters')}); use another --out"
                )
            sm["sigma_E"] = float(sm["sigma_E"]) if sm["sigma_E"] is not None else float("nan")
            done[i] = sm
            log(f"case {i + 1}/{len(cases)} {what}: finished before, skipped")
            continue
        if report:
            missing.append(dict(s=s, h=h, seed=case.seed))
            log(f"case {i + 1}/{len(cases)} {what}: not finished, left out (--report)")
            continue
        spec = dict(
            case=case,
            key=key,
            phi=phi,
            folder=folder,
            checkpoint_every=checkpoint_every,
            label=f"case {i + 1}/{len(cases)}",
            log=not quiet,
            lift_store=os.path.join(out, "lifts"),
        )
        tasks.append(
            parallel.Task(
                name,
                run_grid_case,
                (spec,),
                cost=estimated_cost(case, own_lifts=2 if sharing[i] else None),
                data=dict(index=i, s=s, h=h, seed=case.seed),
            )
        )
    failed, errors, walls = [], [], []
    if tasks:
        if jobs is None and scheduler is None and dask_local is None:  # one per core, <= cases
            jobs = min(len(parallel.usable_cores()), len(tasks))
        try:
            backend = parallel.open_backend(jobs=jobs, scheduler=scheduler, dask_local=dask_local)
        except (ValueError, OSError) as e:
            raise GridError(f"{backend_option}: {e}") from None
        with backend:
            info = backend.describe()
            log(f"{len(tasks)} case(s) to run on {info}" + ("; costliest first" if backend.workers > 1 else ""))
            for task in tasks:
                task.args[0]["progress"] = not quiet and backend.workers == 1
            for n_done, (task, value, err) in enumerate(parallel.run(backend, tasks), 1):
                left = len(tasks) - n_done
                d = task.data
                if err is not None:
                    failed.append(
                        dict(s=d["s"], h=d["h"], seed=d["seed"], case=task.name, error=f"{type(err).__name__}: {err}")
                    )
                    errors.append(err)
                    print(
                        f"pembjax trapdoor-grid: error: case {task.name} (s = {d['s']}, h = {d['h']}) failed: "
                        f"{type(err).__name__}: {err}; {left} left",
                        file=sys.stderr,
                        flush=True,
                    )
                    continue
                sm, wall = value
                walls.append(wall)
                done[d["index"]] = sm
                write_grid_outputs(out, [done[j] for j in sorted(done)])
                eta = left * sum(walls) / len(walls) / backend.workers
                log(
                    f"case {task.name} done in {wall:.0f} s: E = {sm['efficacy']:.4f}, external surface "
                    f"{sm['external_failure_surface']} (h > s - b: {sm['h_gt_s_minus_b']}), {sm['n_particles']} "
                    f"disks; {left} left, eta ~{eta:.0f} s"
                )
    # exit status with failed cases: 2 when each failure was a ValueError (bad options for that case), else 1
    status = (2 if all(isinstance(e, ValueError) for e in errors) else 1) if errors else 0
    return dict(cases=[done[j] for j in sorted(done)], failed=failed, missing=missing, status=status)
