"""Shared helpers of the benchmarks: the machine they ran on and the one schema of a result file.

A result file ``benchmarks/results/<name>.json`` is one JSON object with these keys (the results page of
the documentation, docs/results.md, is generated from them by docs/hooks/results.py):

``benchmark``  the benchmark's name (``python -m benchmarks NAME``)
``command``    the command that reruns it
``machine``    ``{cpu, cores}`` (CPU model, usable cores) and optionally more (``device``, ``affinity``...)
``date``       ISO date of the run (``YYYY-MM-DD``)
``versions``   ``{python, jax, jaxlib, pembjax}`` where known
``headline``   a list of ``{quantity, value, unit, peer, peer_value, ratio}``: the figures a page quotes
               (``peer``, ``peer_value`` and ``ratio`` are None where there is no peer)
``raw``        the benchmark's own data (any shape), or its data as further top-level keys

A file without ``benchmark`` and ``headline`` is a raw file: the results page lists it without a row.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
SCHEMA_KEYS = ("benchmark", "command", "machine", "date", "versions", "headline")
HEADLINE_KEYS = ("quantity", "value", "unit", "peer", "peer_value", "ratio")


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo on Linux, else what platform knows)."""
    try:
        with open("/proc/cpuinfo") as f:
            for ln in f:
                if ln.startswith("model name"):
                    return ln.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cores() -> int:
    """The cores this process may use (its affinity where the OS has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def machine_info(**extra) -> dict:
    """``{cpu, cores}`` of this machine, plus ``extra``."""
    return dict(cpu=cpu_model(), cores=cores(), **extra)


def versions() -> dict:
    """``{python, jax, jaxlib, pembjax}``: the versions installed (None for a package that is not)."""
    from importlib import metadata

    out = dict(python=platform.python_version())
    for name in ("jax", "jaxlib", "pembjax"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def today() -> str:
    return datetime.date.today().isoformat()


def headline(quantity, value, unit, peer=None, peer_value=None, ratio=None) -> dict:
    """One headline figure; ``ratio`` defaults to value / peer_value where there is a peer."""
    if ratio is None and peer_value:
        ratio = value / peer_value
    return dict(quantity=quantity, value=value, unit=unit, peer=peer, peer_value=peer_value, ratio=ratio)


def result(name, command, headline=(), raw=None, machine=None, date=None, versions_=None) -> dict:
    """A result object of the schema above (the machine, date and versions of now by default)."""
    return dict(
        benchmark=name,
        command=command,
        machine=machine or machine_info(),
        date=date or today(),
        versions=versions_ or versions(),
        headline=list(headline),
        raw=raw,
    )


def write_result(name, command, headline=(), raw=None, path=None, **kw) -> Path:
    """Write ``result(...)`` to ``path`` (default ``benchmarks/results/<name>.json``); returns the path."""
    path = Path(path) if path else RESULTS / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result(name, command, headline, raw, **kw), indent=1) + "\n")
    return path


def is_result(obj) -> bool:
    """Whether a loaded JSON value follows the schema (a dict with every key of SCHEMA_KEYS)."""
    return isinstance(obj, dict) and all(k in obj for k in SCHEMA_KEYS) and isinstance(obj["headline"], list)


def sibling(name: str):
    """The module ``benchmarks/<name>.py`` beside this one: ``benchmarks.NAME`` when the suite runs as a package
    (``python -m benchmarks ...``), else ``NAME`` (a script run as a file has its folder on sys.path)."""
    import importlib

    try:
        return importlib.import_module(f"benchmarks.{name}")
    except ModuleNotFoundError:
        return importlib.import_module(name)
