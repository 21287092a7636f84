"""The stage pipeline of ``pembjax reproduce``: the stages of a configuration and the runner that walks them.

Each :class:`Stage` of :func:`registry` has a name, its configuration (``config["biaxial"]``, one trapdoor
case of ``config["cases"]``, ``config["models"]``, ``config["fit"]``), the stages it depends on (``needs``),
its run function and the fingerprint of its result that enters the key of the stages downstream.
:func:`run` walks the registry in waves: every stage whose upstream stages are done is run at once --
the biaxial test and the trapdoor cases, which need nothing, side by side on the cores through
:mod:`pembjax.parallel` (one pinned worker process per core, costliest first; ``jobs=1``: in this
process, one after the other); the models and the fit, which need them all, after them in this process.
A stage whose stored file (``<out>/stages/<name>.json``, a :mod:`pembjax.store` file keyed by the
stage's configuration plus its upstream fingerprints, with a checksum) is sound and of the same key is
read back instead of run; ``force`` redoes every stage (samples, lifts and checkpoints included). A
stage that ran is saved the moment it finishes; if ``out`` cannot be written, it and everything after
it go to one temporary folder (named on stderr). A trapdoor case killed midway resumes from its own
checkpoint folder. Then the report is written (:mod:`pembjax.scenes.reproduce.report`).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import sys
import time
from typing import Any, Callable, Optional, Sequence

from pembjax import atomic, store
from pembjax.scenes.reproduce import report, stages
from pembjax.scenes.reproduce.config import DEFAULT_OUT, STORE_VERSION, clean, log, make_config


@dataclasses.dataclass(frozen=True)
class Context:
    """What a stage's run function gets besides its configuration."""

    out: str  #: the output folder (figures of the stage; sample caches in out/stages)
    progress: bool  #: progress lines on the ``pembjax.reproduce`` logger
    force: bool  #: remake cached samples too
    results: dict  #: results of the stages that ran before, by name
    name: str = ""  #: the stage's own name
    inner_progress: Optional[bool] = None  #: the DEM runs' own progress (None: as ``progress``)


@dataclasses.dataclass(frozen=True)
class Stage:
    """One stage: ``run(config, context) -> result dict`` (JSON-ready after :func:`clean`); ``run`` is a
    module-level function, so that a worker process can be sent it."""

    name: str
    run: Callable[[dict, Context], dict]
    needs: tuple = ()  #: upstream stages (their fingerprints key it)
    fingerprint: Optional[Callable[[dict], dict]] = None  #: what of the result keys the downstream
    config_of: Optional[Callable[[dict], dict]] = None  #: its part of the configuration (default: [name])
    cost: float = 0.0  #: estimated cost (costliest first)

    def config(self, configs: dict, upstream: dict) -> dict:
        """This stage's configuration plus the fingerprints of the stages it needs."""
        cfg = dict(self.config_of(configs) if self.config_of else configs[self.name])
        if self.needs:
            cfg["upstream"] = {n: upstream[n] for n in self.needs}
        return cfg


def _biaxial_fingerprint(r: dict) -> dict:
    return dict(mc=r["mohr_coulomb_friction_angle_deg"], eq4=r["friction_angle_eq4_mean_deg"])


def _trapdoor_fingerprint(r: dict) -> dict:
    return dict(s=r["s"], b=r["b"], h=r["h"], E=r["efficacy"], sigma_E=r["sigma_E"], gamma=r["unit_weight"])


def run_biaxial(cfg: dict, ctx: Context) -> dict:
    """The biaxial stage (:func:`stages.stage_biaxial`)."""
    return stages.stage_biaxial(cfg, ctx.out, ctx.progress, ctx.force, inner_progress=ctx.inner_progress)


def run_case(cfg: dict, ctx: Context) -> dict:
    """A trapdoor case's stage (:func:`stages.stage_case`)."""
    return stages.stage_case(cfg, ctx.out, ctx.name, ctx.progress, inner_progress=ctx.inner_progress)


def _cases(ctx: Context, cfg: dict) -> list:
    return [ctx.results[n] for n in cfg["upstream"] if n != "biaxial"]


def run_models(cfg: dict, ctx: Context) -> dict:
    """The models stage (:func:`stages.stage_models`) over every case."""
    return stages.stage_models(cfg, _cases(ctx, cfg), ctx.results["biaxial"])


def run_fit(cfg: dict, ctx: Context) -> dict:
    """The fit stage (:func:`stages.stage_fit`) over every case."""
    return stages.stage_fit(cfg, _cases(ctx, cfg), ctx.results["biaxial"])


def build_registry(*entries: Stage) -> dict:
    """``{name: stage}`` in run order; ValueError on a duplicate name or a stage registered before one it
    needs."""
    reg = {}
    for st in entries:
        if st.name in reg or not all(n in reg for n in st.needs):  # unique names, upstream first
            raise ValueError(f"stage {st.name!r}: a duplicate name or a dependency not registered before it")
        reg[st.name] = st
    return reg


def _case_cost(case: dict) -> float:
    """Estimated seconds of a trapdoor case on one core: 600 s at s = 320, h = 500 mm, as s h^1.3 (the
    grid's wall times in benchmarks/trapdoor.md, 162-1,612 s, within about 30 %)."""
    return 600.0 * (case["s"] / 0.32) * (case["h"] / 0.5) ** 1.3


def _biaxial_cost(cfg: dict) -> float:
    """Estimated seconds of the biaxial stage on one core: about 300 s at 200 mm to 10 % strain
    (``pembjax biaxial``, benchmarks/biaxial.md), as size^3 x strain (disks x steps)."""
    return 300.0 * (cfg["size"] / 0.2) ** 3 * cfg["strain"] / 0.1


def registry(configs: dict) -> dict:
    """The stages of a configuration (:func:`make_config`) in run order: ``biaxial``, one
    ``trapdoor_<case>`` per case, then ``models`` and ``fit`` (which need all of them)."""
    names = tuple(configs["cases"])
    biax = configs["biaxial"]
    entries = [Stage("biaxial", run_biaxial, fingerprint=_biaxial_fingerprint, cost=_biaxial_cost(biax))]
    entries += [
        Stage(
            n,
            run_case,
            fingerprint=_trapdoor_fingerprint,
            config_of=lambda c, n=n: c["cases"][n],
            cost=_case_cost(configs["cases"][n]),
        )
        for n in names
    ]
    entries += [
        Stage("models", run_models, needs=("biaxial",) + names),
        Stage("fit", run_fit, needs=("biaxial",) + names),
    ]
    return build_registry(*entries)


# ------------------------------------------------------------------ stage store


def stage_path(out: str, name: str) -> str:
    """``<out>/stages/<name>.json``."""
    return os.path.join(out, "stages", f"{name}.json")


def stage_key(name: str, config: dict) -> dict:
    """The store key of a stage file: the stage, the format version and its full configuration."""
    return dict(kind=f"pembjax.reproduce.stage.{name}", version=STORE_VERSION, config=clean(config))


def load_stage(out: str, name: str, config: dict) -> dict | None:
    """The stored stage record if it exists, is sound and was made with the same ``config``; else None.

    A stage file is a :mod:`pembjax.store` JSON file (keyed by the stage's settings, with a checksum); a
    changed setting redoes the stage, a damaged file is redone with a StoreWarning.
    """
    return store.load_json(stage_path(out, name), stage_key(name, config), what="stage file", on_mismatch="recompute")


def save_stage(out: str, name: str, config: dict, data: dict) -> None:
    """Write the stage record ``data`` (config, result, timing) keyed by ``config``, atomically."""
    os.makedirs(os.path.join(out, "stages"), exist_ok=True)
    store.save_json(stage_path(out, name), stage_key(name, config), clean(data))


def planned_tree(out: str, scale: str = "default", **overrides: Any) -> tuple[list, list]:
    """``(folders, files)`` relative to ``out`` that :func:`run` makes and writes for this configuration
    (``overrides``: :func:`make_config`'s): ``stages/`` with the stage files, the biaxial sample cache,
    ``lifts/`` and each case's checkpoint folder (and its ``case.json``); a folder per trapdoor case with
    its files; the biaxial files, ``arching_vs_dem.png`` and the report -- what ``pembjax reproduce``
    checks before the first stage runs (:func:`pembjax.cli_common.check_output_tree`)."""
    from pembjax.scenes.biaxial_output import OUTPUT_FILES
    from pembjax.scenes.trapdoor.case import TrapdoorCase

    cfgs = make_config(scale, **overrides)
    reg = registry(cfgs)
    folders = ["stages", os.path.join("stages", "lifts")]
    files = [os.path.relpath(stage_path(out, name), out) for name in reg]
    files += [os.path.join("stages", stages.BIAXIAL_SAMPLE), *OUTPUT_FILES.values()]
    for name, cfg in cfgs["cases"].items():
        ck = os.path.relpath(stages.checkpoint_folder(out, name, TrapdoorCase.from_options(**cfg)), out)
        folders += [name, ck]
        files += [os.path.join(ck, "case.json")] + [os.path.join(name, f) for f in stages.CASE_FILES.values()]
    files += ["arching_vs_dem.png", "report.json", "report.md"]
    return folders, files


class Timer:
    """Wall and CPU seconds of a ``with`` block (``.wall``, ``.cpu``)."""

    def __enter__(self):
        self.w0, self.c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.w0, time.process_time() - self.c0


# ------------------------------------------------------------------ runner


class _Throttle(logging.Filter):
    """Lets through every line of ``pembjax.reproduce`` and warnings, and of the other (DEM progress)
    lines one per ``every`` seconds."""

    def __init__(self, every: float):
        super().__init__()
        self.every, self.last = every, -float("inf")

    def filter(self, record: logging.LogRecord) -> bool:
        if record.name.startswith("pembjax.reproduce") or record.levelno >= logging.WARNING:
            return True
        now = time.monotonic()
        if now - self.last < self.every:
            return False
        self.last = now
        return True


def run_in_worker(stage_run: Callable, cfg: dict, ctx: Context, level: int) -> tuple[dict, float, float]:
    """Run one stage in a worker process: its log lines on stderr prefixed with the stage's name (the DEM
    runs' progress as one line every 30 s, no bars: several workers share the terminal), at the parent's
    logging ``level``; returns ``(result, wall [s], CPU [s])``."""
    from pembjax import progress as P

    lg = logging.getLogger("pembjax")
    if ctx.progress:
        mine = [h for h in lg.handlers if getattr(h, "_pembjax_worker", False)]
        h = mine[0] if mine else logging.StreamHandler(sys.stderr)
        if not mine:  # one handler per worker process, renamed for each stage it runs
            h._pembjax_worker = True
            h.addFilter(_Throttle(30.0))
            lg.addHandler(h)
        h.setFormatter(logging.Formatter(f"[{ctx.name}] %(message)s"))
        lg.setLevel(level)
        lg.propagate = False
    P.use_bars(False)
    with Timer() as tm:
        r = stage_run(cfg, ctx)
    return r, tm.wall, tm.cpu


def run(
    out: str = DEFAULT_OUT,
    scale: str = "default",
    *,
    force: bool = False,
    progress: bool = True,
    argv: Sequence[str] = (),
    jobs: int | None = None,
    **overrides: Any,
) -> dict:
    """Run (or resume) the pipeline; returns the report dict (also written to ``out``).

    jobs: worker processes for the stages that can run side by side (default: one per usable core, at most
    one per such stage; 1: every stage in this process). overrides: :func:`make_config`'s keyword options
    (seed, delta, stages, inertial_number, model_phi).
    """
    from pembjax import parallel

    t_run = time.perf_counter()
    cfgs = make_config(scale, **overrides)
    reg = registry(cfgs)
    n = len(reg)
    order = {name: i for i, name in enumerate(reg)}
    os.makedirs(os.path.join(out, "stages"), exist_ok=True)
    if force:  # every sample, lift and checkpoint is made again
        for entry in os.listdir(os.path.join(out, "stages")):
            if entry.endswith(".checkpoint") or entry == "lifts":
                shutil.rmtree(os.path.join(out, "stages", entry), ignore_errors=True)
    results, timing = {}, {"stages": {}}
    state = dict(where=out)  # where the stage files and the report are written (a temporary folder if out fails)
    up = {}

    def finish(name, cfg, r, wall, cpu):
        r = clean(r)
        tmd = dict(wall_s=wall, cpu_s=cpu)
        # a stage that ran is never lost: if its file cannot be written in out, it goes to a temporary folder
        # (once moved, the later stages and the report follow into the same temporary folder)
        record = dict(config=cfg, result=r, timing=tmd)
        state["where"], _, _ = atomic.save_outputs(
            state["where"], lambda folder: save_stage(folder, name, cfg, record), "reproduce"
        )
        results[name] = r
        timing["stages"][name] = dict(tmd, skipped=False)
        for entry in os.listdir(os.path.join(out, "stages")):  # its checkpoint served its purpose
            if entry.startswith(name + ".") and entry.endswith(".checkpoint"):
                shutil.rmtree(os.path.join(out, "stages", entry), ignore_errors=True)
        if progress:
            log(f"stage {name}: done in {wall:.1f} s wall, {cpu:.1f} s CPU; saved {stage_path(out, name)}")

    pending = list(reg)
    level = logging.getLogger("pembjax").getEffectiveLevel()
    while pending:
        wave = [nm for nm in pending if all(d in results for d in reg[nm].needs)]
        pending = [nm for nm in pending if nm not in wave]
        todo = []
        for name in wave:
            stage = reg[name]
            cfg = stage.config(cfgs, up)
            stored = None if force else load_stage(out, name, cfg)
            if stored is not None:
                if progress:
                    log(
                        f"stage {order[name] + 1}/{n} {name}: done before, read {stage_path(out, name)} "
                        f"(--force to redo)"
                    )
                results[name] = stored["result"]
                timing["stages"][name] = dict(stored["timing"], skipped=True)
            else:
                todo.append((name, cfg))
        workers = min(len(parallel.usable_cores()), len(todo)) if jobs is None else min(int(jobs), len(todo))
        if workers > 1 and not any(reg[nm].needs for nm, _ in todo):  # side by side, one worker per core
            tasks = [
                parallel.Task(
                    nm,
                    run_in_worker,
                    (
                        reg[nm].run,
                        cfg,
                        Context(out=out, progress=progress, force=force, results={}, name=nm, inner_progress=progress),
                        level,
                    ),
                    cost=reg[nm].cost,
                    data=dict(cfg=cfg),
                )
                for nm, cfg in todo
            ]
            with parallel.open_backend(jobs=workers) as backend:
                timing["side_by_side"] = dict(stages=[nm for nm, _ in todo], **backend.describe())
                if progress:
                    log(f"stages {', '.join(nm for nm, _ in todo)}: running side by side on {backend.describe()}")
                failed = []
                for task, value, err in parallel.run(backend, tasks):
                    if err is not None:  # the others finish and are saved; then it is raised
                        failed.append(err)
                        if progress:
                            log(f"stage {task.name}: failed ({type(err).__name__}: {err})")
                        continue
                    r, wall, cpu = value
                    finish(task.name, task.data["cfg"], r, wall, cpu)
            if failed:
                raise failed[0]
        else:
            for name, cfg in todo:
                if progress:
                    log(f"stage {order[name] + 1}/{n} {name}: running")
                with Timer() as tm:
                    r = reg[name].run(cfg, Context(out=out, progress=progress, force=force, results=results, name=name))
                finish(name, cfg, r, tm.wall, tm.cpu)
        for name in wave:
            up[name] = reg[name].fingerprint(results[name]) if reg[name].fingerprint else None
    timing["stages"] = {k: timing["stages"][k] for k in reg}  # in the pipeline's order
    timing["stages_wall_s"] = sum(v["wall_s"] for v in timing["stages"].values())
    timing["stages_cpu_s"] = sum(v["cpu_s"] for v in timing["stages"].values())
    timing["this_run_wall_s"] = time.perf_counter() - t_run
    ordered = {k: results[k] for k in reg}
    _, rep, _ = atomic.save_outputs(
        state["where"], lambda folder: report.build_report(folder, scale, ordered, timing, list(argv)), "reproduce"
    )
    if progress:
        log(f"report written: {os.path.join(out, 'report.md')}, {os.path.join(out, 'report.json')}")
    return rep
