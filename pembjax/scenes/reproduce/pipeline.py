"""The stage pipeline of ``pembjax reproduce``: a registry of stages and the runner that walks it.

Each :class:`Stage` of :data:`REGISTRY` has a name, the part of :func:`make_config`'s configuration it
reads (``config[name]``), the stages it depends on (``needs``), its run function and the fingerprint of
its result that enters the key of the stages downstream. :func:`run` walks the registry in order: a
stage whose stored file (``<out>/stages/<name>.json``, a :mod:`pembjax.store` file keyed by the
stage's configuration plus its upstream fingerprints, with a checksum) is sound and of the same key is
read back instead of run; ``force`` redoes every stage (samples included). A stage that ran is saved
the moment it finishes; if ``out`` cannot be written, it and everything after it go to one temporary
folder (named on stderr). Then the report is written (:mod:`pembjax.scenes.reproduce.report`).
"""
from __future__ import annotations

import dataclasses
import os
import time
from typing import Any, Callable, Optional, Sequence

from pembjax import atomic, store
from pembjax.scenes.reproduce import report, stages
from pembjax.scenes.reproduce.config import DEFAULT_OUT, STORE_VERSION, clean, log, make_config


@dataclasses.dataclass(frozen=True)
class Context:
    """What a stage's run function gets besides its configuration."""
    out: str                  #: the output folder (figures of the stage; sample caches in out/stages)
    progress: bool            #: progress lines on the ``pembjax.reproduce`` logger
    force: bool               #: remake cached samples too
    results: dict             #: results of the stages that ran before, by name


@dataclasses.dataclass(frozen=True)
class Stage:
    """One stage: ``run(config, context) -> result dict`` (JSON-ready after :func:`clean`)."""
    name: str
    run: Callable[[dict, Context], dict]
    needs: tuple = ()                                           #: upstream stages (their fingerprints key it)
    fingerprint: Optional[Callable[[dict], dict]] = None        #: what of the result keys the downstream

    def config(self, configs: dict, upstream: dict) -> dict:
        """This stage's configuration: ``configs[name]`` plus the fingerprints of the stages it needs."""
        cfg = dict(configs[self.name])
        if self.needs:
            cfg["upstream"] = {n: upstream[n] for n in self.needs}
        return cfg


def _biaxial_fingerprint(r: dict) -> dict:
    return dict(mc=r["mohr_coulomb_friction_angle_deg"], eq4=r["friction_angle_eq4_mean_deg"])


def _trapdoor_fingerprint(r: dict) -> dict:
    return dict(s=r["s"], b=r["b"], h=r["h"], E=r["efficacy"], sigma_E=r["sigma_E"], gamma=r["unit_weight"])


def build_registry(*entries: Stage) -> dict:
    """``{name: stage}`` in run order; ValueError on a duplicate name or a stage registered before one it
    needs."""
    reg = {}
    for st in entries:
        if st.name in reg or not all(n in reg for n in st.needs):   # unique names, upstream first
            raise ValueError(f"stage {st.name!r}: a duplicate name or a dependency not registered before it")
        reg[st.name] = st
    return reg


#: the stages in the order they run (a stage's ``needs`` come before it)
REGISTRY = build_registry(
    Stage("biaxial", lambda cfg, ctx: stages.stage_biaxial(cfg, ctx.out, ctx.progress, ctx.force),
          fingerprint=_biaxial_fingerprint),
    Stage("trapdoor", lambda cfg, ctx: stages.stage_trapdoor(cfg, ctx.out, ctx.progress, ctx.force),
          fingerprint=_trapdoor_fingerprint),
    Stage("models", lambda cfg, ctx: stages.stage_models(cfg, ctx.results["trapdoor"], ctx.results["biaxial"]),
          needs=("biaxial", "trapdoor")),
    Stage("fit", lambda cfg, ctx: stages.stage_fit(cfg, ctx.results["trapdoor"], ctx.results["biaxial"]),
          needs=("biaxial", "trapdoor")),
)
STAGES = tuple(REGISTRY)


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
    return store.load_json(stage_path(out, name), stage_key(name, config), what="stage file",
                           on_mismatch="recompute")


def save_stage(out: str, name: str, config: dict, data: dict) -> None:
    """Write the stage record ``data`` (config, result, timing) keyed by ``config``, atomically."""
    os.makedirs(os.path.join(out, "stages"), exist_ok=True)
    store.save_json(stage_path(out, name), stage_key(name, config), clean(data))


class Timer:
    """Wall and CPU seconds of a ``with`` block (``.wall``, ``.cpu``)."""

    def __enter__(self):
        self.w0, self.c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.w0, time.process_time() - self.c0


# ------------------------------------------------------------------ runner

def run(out: str = DEFAULT_OUT, scale: str = "default", *, force: bool = False, progress: bool = True,
        argv: Sequence[str] = (), **overrides: Any) -> dict:
    """Run (or resume) the pipeline; returns the report dict (also written to ``out``).

    overrides: :func:`make_config`'s keyword options (seed, delta, stages, inertial_number, model_phi).
    """
    t_run = time.perf_counter()
    cfgs = make_config(scale, **overrides)
    os.makedirs(os.path.join(out, "stages"), exist_ok=True)
    results, timing = {}, {"stages": {}}
    where = out  # where the stage files and the report are written (a temporary folder if out fails)
    up = {}
    for i, (name, stage) in enumerate(REGISTRY.items()):
        cfg = stage.config(cfgs, up)
        stored = None if force else load_stage(out, name, cfg)
        if stored is not None:
            if progress:
                log(f"stage {i + 1}/{len(REGISTRY)} {name}: done before, read {stage_path(out, name)} "
                    f"(--force to redo)")
            results[name] = stored["result"]
            timing["stages"][name] = dict(stored["timing"], skipped=True)
        else:
            if progress:
                log(f"stage {i + 1}/{len(REGISTRY)} {name}: running")
            with Timer() as tm:
                r = stage.run(cfg, Context(out=out, progress=progress, force=force, results=results))
            r = clean(r)
            tmd = dict(wall_s=tm.wall, cpu_s=tm.cpu)
            # a stage that ran is never lost: if its file cannot be written in out, it goes to a temporary folder
            # (once moved, the later stages and the report follow into the same temporary folder)
            record = dict(config=cfg, result=r, timing=tmd)
            where, _, _ = atomic.save_outputs(where, lambda folder: save_stage(folder, name, cfg, record),
                                              "reproduce")
            results[name] = r
            timing["stages"][name] = dict(tmd, skipped=False)
            if progress:
                log(f"stage {name}: done in {tm.wall:.1f} s wall, {tm.cpu:.1f} s CPU; saved "
                    f"{stage_path(out, name)}")
        up[name] = stage.fingerprint(results[name]) if stage.fingerprint else None
    timing["stages_wall_s"] = sum(v["wall_s"] for v in timing["stages"].values())
    timing["stages_cpu_s"] = sum(v["cpu_s"] for v in timing["stages"].values())
    timing["this_run_wall_s"] = time.perf_counter() - t_run
    _, rep, _ = atomic.save_outputs(
        where, lambda folder: report.build_report(folder, scale, results, timing, list(argv)), "reproduce")
    if progress:
        log(f"report written: {os.path.join(out, 'report.md')}, {os.path.join(out, 'report.json')}")
    return rep
