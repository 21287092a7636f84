"""Input checks and output-folder handling shared by every command-line module.

Validators (:func:`float_in`, :func:`positive_float`, :func:`int_in`, :func:`float_list`, ...) are
callables ``value -> converted value`` that raise :class:`InvalidValue` (a :class:`UsageError` and an
``argparse.ArgumentTypeError``) with a message giving the allowed range, its units and the value given.
They work as argparse ``type=`` callables and through :func:`check_args`, which applies a table
``{dest: validator}`` to parsed arguments before any work and names the option in the error.
:func:`length` bounds every length option (:data:`pembjax.errors.LENGTH_MAX`) before anything is
computed from it. :func:`prepare_out` creates ``--out`` and proves it writable before the run;
:func:`check_output_tree` walks the whole tree a command plans under it (a file where a folder must go,
a folder where a file must go, a folder that cannot be written) before the first expensive step; :func:`save_outputs`
(:func:`pembjax.atomic.save_outputs`, re-exported here) writes the results at the end and, when that
fails anyway, writes them to a fresh temporary folder and says where, so a finished computation is
never lost.

Every :class:`UsageError` reaching :func:`pembjax.cli.main` becomes ``pembjax <command>: error:
<message>`` on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from collections.abc import Callable, Iterable
from typing import Any

from pembjax.atomic import save_outputs  # noqa: F401 - re-exported for the CLI modules
from pembjax.errors import LENGTH_MAX, UsageError


class InvalidValue(UsageError, argparse.ArgumentTypeError):
    """A value outside its range (message without the option's name; argparse or check_args adds it)."""


def _fmt(x) -> str:
    return "inf" if x == math.inf else "-inf" if x == -math.inf else f"{x:g}"


def _as_float(value) -> float:
    if isinstance(value, bool):
        raise InvalidValue(f"must be a number; got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InvalidValue(f"must be a number; got {value!r}") from None


def float_in(
    lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = True, hi_open: bool = True, unit: str = ""
) -> Callable[[Any], Any]:
    """Validator: a finite float in the interval (lo, hi) / [lo, hi] (``lo_open``, ``hi_open``)."""
    unit = f" {unit}" if unit else ""
    lo_open = lo_open or lo == -math.inf
    hi_open = hi_open or hi == math.inf
    rng = f"{'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}{')' if hi_open else ']'}"

    def check(value):
        x = _as_float(value)
        ok = math.isfinite(x) and (x > lo if lo_open else x >= lo) and (x < hi if hi_open else x <= hi)
        if not ok:
            raise InvalidValue(f"must be a finite number in {rng}{unit}; got {value!r}")
        return x

    check.range = "a finite number in " + rng + unit
    return check


def positive_float(unit: str = "", hi: float = math.inf, hi_open: bool = True) -> Callable[[Any], Any]:
    """Validator: a finite float > 0 (and below ``hi``)."""
    return float_in(0.0, hi, lo_open=True, hi_open=hi_open, unit=unit)


def nonnegative_float(unit: str = "", hi: float = math.inf, hi_open: bool = True) -> Callable[[Any], Any]:
    """Validator: a finite float >= 0 (and below ``hi``)."""
    return float_in(0.0, hi, lo_open=False, hi_open=hi_open, unit=unit)


def length(hi: float = LENGTH_MAX, lo: float = 0.0, *, lo_open: bool = True) -> Callable[[Any], Any]:
    """Validator: a length [m] in (lo, hi] (default (0, :data:`pembjax.errors.LENGTH_MAX`]): every length
    option has a finite upper bound, checked before anything is computed from it."""
    return float_in(lo, hi, lo_open=lo_open, hi_open=False, unit="m")


def probability() -> Callable[[Any], Any]:
    """Validator: a float in [0, 1]."""
    return float_in(0.0, 1.0, lo_open=False, hi_open=False)


def int_in(lo: int | None = None, hi: int | None = None) -> Callable[[Any], Any]:
    """Validator: an integer in [lo, hi] (either bound may be None)."""
    if lo is not None and hi is not None:
        rng = f"an integer in [{lo}, {hi}]"
    elif lo is not None:
        rng = f"an integer >= {lo}"
    elif hi is not None:
        rng = f"an integer <= {hi}"
    else:
        rng = "an integer"

    def check(value):
        x = None
        if isinstance(value, int) and not isinstance(value, bool):
            x = value
        elif isinstance(value, str):
            try:
                x = int(value.strip())
            except ValueError:
                x = None
        elif isinstance(value, float) and value.is_integer():
            x = int(value)
        if x is None or (lo is not None and x < lo) or (hi is not None and x > hi):
            raise InvalidValue(f"must be {rng}; got {value!r}")
        return x

    check.range = rng
    return check


def float_list(
    item: Callable[[Any], Any] | None = None,
    *,
    min_len: int = 1,
    max_len: int | None = None,
    unit: str = "",
    distinct: bool = False,
) -> Callable[[Any], Any]:
    """Validator: a comma-separated list of numbers (text or a sequence), each checked by ``item``.

    Empty entries (``"1,,2"``) and an empty list are refused; returns a list of floats.
    """
    item = item or float_in(unit=unit)

    def check(value):
        if isinstance(value, str):
            parts = [p.strip() for p in value.split(",")]
            if any(p == "" for p in parts) and value.strip():
                raise InvalidValue(
                    f"must be a comma-separated list of numbers, each {getattr(item, 'range', '')}, "
                    f"without empty entries; got {value!r}"
                )
            parts = [p for p in parts if p]
        else:
            parts = list(value)
        if len(parts) < min_len or (max_len is not None and len(parts) > max_len):
            n = (
                f"{min_len}"
                if max_len == min_len
                else f"at least {min_len}"
                if max_len is None
                else f"{min_len} to {max_len}"
            )
            raise InvalidValue(f"must be a comma-separated list of {n} number(s); got {value!r}")
        out = []
        for k, p in enumerate(parts):
            try:
                out.append(item(p))
            except InvalidValue:
                raise InvalidValue(
                    f"must be a comma-separated list of numbers, each {getattr(item, 'range', '')}; "
                    f"entry {k + 1} is {p!r}"
                ) from None
        if distinct and len(set(out)) != len(out):
            raise InvalidValue(f"must not repeat a value; got {value!r}")
        return out

    check.range = f"comma-separated list, each {getattr(item, 'range', 'a number')}"
    return check


def choice_list(choices: Iterable[str], *, min_len: int = 1, distinct: bool = True) -> Callable[[Any], Any]:
    """Validator: a comma-separated list of names from ``choices``, each at most once."""
    choices = tuple(choices)

    def check(value):
        names = [p.strip() for p in str(value).split(",")]
        if not value or any(not n for n in names):
            raise InvalidValue(
                f"must be a comma-separated list from {list(choices)} without empty entries; got {value!r}"
            )
        bad = [n for n in names if n not in choices]
        if bad:
            raise InvalidValue(f"unknown name(s) {bad}; choose from {list(choices)}")
        if distinct and len(set(names)) != len(names):
            raise InvalidValue(f"names each at most once; got {value!r}")
        if len(names) < min_len:
            raise InvalidValue(f"needs at least {min_len} name(s); got {value!r}")
        return names

    return check


def option_name(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def check_args(args: argparse.Namespace, table: dict) -> None:
    """Apply ``{dest: validator}`` to ``args`` (skipping options left at None); store the converted
    values back. Raises :class:`UsageError` naming the option for the first bad one."""
    for dest, check in table.items():
        value = getattr(args, dest, None)
        if value is None:
            continue
        try:
            setattr(args, dest, check(value))
        except InvalidValue as e:
            raise UsageError(f"{option_name(dest)} {e}") from None


def check_value(name: str, value: Any, check: Callable[[Any], Any]) -> Any:
    """Run one validator on ``value``; :class:`UsageError` names ``name`` (an option or a parameter)."""
    try:
        return check(value)
    except InvalidValue as e:
        raise UsageError(f"{name} {e}") from None


# ------------------------------------------------------------------ shared options


def add_out_option(p: argparse.ArgumentParser, default: str, help: str | None = None) -> None:
    """``--out DIR``: the command's output folder (checked by :func:`prepare_out` before any work)."""
    p.add_argument("--out", default=default, help=help or f"output folder (default {default})")


def add_json_option(p: argparse.ArgumentParser, help: str = "print only the JSON object") -> None:
    """``--json``: print one JSON object (valid JSON, NaN as null) instead of progress lines."""
    p.add_argument("--json", action="store_true", help=help)


def add_plots_option(p: argparse.ArgumentParser, help: str = "skip the PNG figures") -> None:
    """``--no-plots`` (``args.no_plots``): write no figures."""
    p.add_argument("--no-plots", action="store_true", dest="no_plots", help=help)


def add_output_options(
    p: argparse.ArgumentParser,
    default_out: str,
    *,
    out_help: str | None = None,
    json_help: str = "print only the JSON object",
    plots_help: str | None = None,
) -> None:
    """The options every result-writing command shares: ``--out``, ``--json`` and, when ``plots_help`` is
    given, ``--no-plots``."""
    add_out_option(p, default_out, out_help)
    if plots_help is not None:
        add_plots_option(p, plots_help)
    add_json_option(p, json_help)


def add_cluster_options(g: Any, what: str, jobs_help: str) -> None:
    """``--jobs N`` / ``--scheduler ADDRESS`` / ``--dask-local N``: where the independent runs of a
    command go (:func:`pembjax.parallel.open_backend`); ``what`` names one task (e.g. "case")."""
    g.add_argument("--jobs", type=int, default=None, help=jobs_help)
    g.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help=f"run each {what} as a task on a running dask.distributed scheduler at ADDRESS "
        "[tcp://host:port], e.g. tcp://host:8786 (--out must be a folder the workers share; "
        "needs pembjax[cluster]) (default: none, the tasks run on this machine)",
    )
    g.add_argument(
        "--dask-local",
        type=int,
        default=None,
        dest="dask_local",
        metavar="N",
        help="start a dask LocalCluster of N single-thread worker processes [processes] here, each "
        f"pinned to (usable cores) // N cores, and run each {what} as a task on it (needs "
        "pembjax[cluster]) (default: none)",
    )


def check_cluster_options(args: argparse.Namespace, needs_dask: bool = True) -> None:
    """Check --jobs / --scheduler / --dask-local (UsageError naming the option), before any work;
    ``needs_dask``: refuse the dask options when dask.distributed is not installed."""
    from pembjax import parallel

    given = [
        o
        for o, v in (("--jobs", args.jobs), ("--scheduler", args.scheduler), ("--dask-local", args.dask_local))
        if v is not None
    ]
    if len(given) > 1:
        raise UsageError(f"{' and '.join(given)} exclude each other: give one")
    n = len(parallel.usable_cores())
    for opt, v in (("--jobs", args.jobs), ("--dask-local", args.dask_local)):
        if v is not None and not 1 <= v <= n:
            raise UsageError(f"{opt} must be in [1, {n}] (the cores this process may use); got {v}")
    if args.scheduler is not None and not args.scheduler.strip():
        raise UsageError("--scheduler must be a dask scheduler address, e.g. tcp://host:8786")
    if (args.scheduler is not None or args.dask_local is not None) and needs_dask and not parallel.dask_available():
        raise UsageError(f'{given[0]} needs dask.distributed: pip install "pembjax[cluster]"')


def cluster_option(args: argparse.Namespace) -> str:
    """The option that chose the backend (for messages)."""
    return "--scheduler" if args.scheduler is not None else "--dask-local" if args.dask_local is not None else "--jobs"


# ------------------------------------------------------------------ output folders


def _write_error(folder: str) -> str | None:
    """Why no file can be created in the existing folder ``folder`` (probed with one), None when it can."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".pembjax-write-probe-", dir=folder)
        os.close(fd)
        os.remove(probe)
    except OSError as e:
        return str(e.strerror or e)
    return None


def check_folder(path: str | os.PathLike, option: str = "--out") -> str:
    """Check, without creating anything, that the folder ``path`` exists and is writable or can be made:
    :class:`UsageError` naming ``option`` when it is a file, when the nearest existing folder above it is
    a file or cannot be written, or when it is not writable (probed with a file)."""
    path = os.fspath(path)
    if os.path.exists(path) and not os.path.isdir(path):
        raise UsageError(f"{option} must be a folder; {path!r} is a file")
    if os.path.isdir(path):
        why = _write_error(path)
        if why:
            raise UsageError(f"{option}: the folder {path!r} is not writable ({why})")
        return path
    above = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(above):
        above = os.path.dirname(above)
    if not os.path.isdir(above):
        raise UsageError(f"{option}: cannot create the folder {path!r} ({above} is a file)")
    why = _write_error(above)
    if why:
        raise UsageError(f"{option}: cannot create the folder {path!r} ({above}: {why})")
    return path


def prepare_out(path: str | os.PathLike, option: str = "--out") -> str:
    """Create the output folder ``path`` and prove it writable with a probe file, before any work.

    Raises :class:`UsageError` when ``path`` is a file, cannot be created or is not writable.
    """
    path = os.fspath(path)
    if os.path.exists(path) and not os.path.isdir(path):
        raise UsageError(f"{option} must be a folder; {path!r} is a file")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        raise UsageError(f"{option}: cannot create the folder {path!r} ({e.strerror or e})") from None
    why = _write_error(path)
    if why:
        raise UsageError(f"{option}: the folder {path!r} is not writable ({why})")
    return path


def check_output_tree(
    option: str,
    root: str | os.PathLike,
    folders: Iterable[str] = (),
    files: Iterable[str] = (),
    *,
    create: bool = True,
    must_exist: bool = False,
) -> str:
    """Walk the whole output tree a command plans under ``root`` before its first expensive step.

    ``folders`` / ``files``: paths relative to ``root`` of the folders the command will create (or use)
    and of the files it will write. Each planned path is walked component by component: an existing file
    where a folder must go, an existing folder where a file must go, or a folder that cannot be written
    (the deepest existing folder on the way, probed once with a file) is refused with one
    :class:`UsageError` naming ``option`` and the path ("is a file, a folder must go there", "is a
    folder, a file must go there", "cannot be written"). ``create``: make ``root`` first
    (:func:`prepare_out`); otherwise ``root`` is checked (:func:`check_folder`) and nothing is created
    (``must_exist``: it must be an existing folder, e.g. a folder to report on). Nothing below ``root``
    is created. Returns ``root``.
    """
    root = os.fspath(root)
    if must_exist and not os.path.isdir(root):
        raise UsageError(f"{option}: {root} is not a folder")
    if create:
        prepare_out(root, option)
    probed = {root} if create else set()

    def writable(folder):
        if folder not in probed:
            why = _write_error(folder)
            if why:
                raise UsageError(f"{option}: {folder} cannot be written ({why})")
            probed.add(folder)

    def walk(start, rel, is_file):
        parts = [p for p in os.path.normpath(rel).split(os.sep) if p not in ("", ".")]
        here = start
        for k, part in enumerate(parts):
            parent, here = here, os.path.join(here, part)
            want_file = is_file and k == len(parts) - 1
            if not os.path.exists(here):
                if os.path.lexists(here):
                    raise UsageError(
                        f"{option}: {here} is a broken link, a {'file' if want_file else 'folder'} must go there"
                    )
                writable(parent or os.curdir)  # everything from here down is created in parent
                return
            if want_file:
                if os.path.isdir(here):
                    raise UsageError(f"{option}: {here} is a folder, a file must go there")
                writable(parent or os.curdir)
            elif not os.path.isdir(here):
                raise UsageError(f"{option}: {here} is a file, a folder must go there")
        if not is_file:
            writable(here or os.curdir)

    if not create:
        check_folder(root, option)
        probed.add(root)
        if not os.path.isdir(root):
            return root  # it will be made: nothing below it exists yet
    for rel, is_file in [(os.fspath(f), False) for f in folders] + [(os.fspath(f), True) for f in files]:
        walk(root, rel, is_file)
    return root


# ------------------------------------------------------------------ memory


def check_memory(n_disks: int, what: str, option: str = "", *, n_walls: int = 4, batch: int = 1) -> None:
    """Refuse a scene whose DEM arrays cannot fit in the memory available now (one line with both).

    what: the option(s) and value(s) that set the size, e.g. ``"--n 1000000000"``."""
    from pembjax.dem.memory import estimate_bytes
    from pembjax.runtime.memory import available_memory

    need = estimate_bytes(n_disks, n_walls=n_walls, batch=batch)
    have = available_memory()
    if have is not None and need > have:
        raise UsageError(
            f"{what} means about {n_disks:.3g} disks, an estimated "
            f"{need / 2**30:.3g} GiB of DEM arrays, more than the {have / 2**30:.3g} GiB of memory "
            "available; choose a smaller value"
        )
