"""Command-line entry point: ``pembjax <command> ...``.

Each command lives beside the code it drives and registers itself through a ``register(subparsers)``
function; this module only collects them. A command's facts live on its own subparser
(``set_defaults``): ``func`` its handler (``cmd_<name>``), ``cpu_policy`` its scene size for ``--cpus auto``,
``float32`` ``True`` when it accepts the global ``--float32`` (every other command refuses it in one
line) and ``resumes`` ``True``, or a callable of the parsed arguments, when a rerun with the same options
resumes from what it stored. The CLI enables float64 explicitly (see
:mod:`pembjax.precision`) unless ``--float32`` is given; ``--cpus N`` pins the process to N cores
before JAX starts (:mod:`pembjax.runtime`). ``-q`` / ``-v`` set the level of the ``pembjax`` logger
(WARNING / DEBUG; default INFO): progress bars and progress lines go to stderr, and ``-q`` silences
them (:func:`configure_logging`; library modules only log, they never configure logging).

Errors, told apart by their exit status:

* a :class:`pembjax.errors.UsageError` (bad option or input file, raised before any work) is the user's:
  one line ``pembjax <command>: error: <message>`` on stderr, no traceback, status 2 (argparse's own
  refusals also give status 2);
* Ctrl-C (SIGINT): one line ``pembjax <command>: interrupted; ...``, status 130;
* any other exception is a bug in pembjax: its traceback, then one line ``pembjax <command>: internal
  error (a bug in pembjax, not in your input): <type>: <message>; please report it ...``, status 1
  (also when :func:`main` is called from Python code with ``argv``: it returns 1, it does not raise).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import re
import sys

from pembjax.errors import UsageError

# modules that provide ``register(subparsers)``; each adds one or more sub-commands
COMMAND_MODULES = [
    "pembjax.scenes.demo",
    "pembjax.arching.cli",
    "pembjax.scenes.biaxial_cli",
    "pembjax.calibrate.cli",
    "pembjax.calibrate.gradient_cli",
    "pembjax.scenes.trapdoor.cli",
    "pembjax.scenes.trapdoor.grid_cli",
    "pembjax.scenes.reproduce.cli",
]


class _StderrHandler(logging.Handler):
    """Writes to the *current* ``sys.stderr`` (the one of the moment a record is emitted)."""

    def emit(self, record):
        try:
            sys.stderr.write(self.format(record) + "\n")
            sys.stderr.flush()
        except Exception:  # noqa: BLE001 - logging must never break the run
            self.handleError(record)


def configure_logging(verbosity: int = 0) -> logging.Logger:
    """Send the ``pembjax`` logger to stderr: -1 = WARNING (``-q``, no progress bars), 0 = INFO,
    1 = DEBUG (``-v``, with the logger names). Called by :func:`main` only; calling it again replaces
    the handler it added before."""
    lg = logging.getLogger("pembjax")
    for h in list(lg.handlers):
        if isinstance(h, _StderrHandler):
            lg.removeHandler(h)
    h = _StderrHandler()
    h.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s" if verbosity > 0 else "%(message)s"))
    lg.addHandler(h)
    lg.setLevel(logging.WARNING if verbosity < 0 else logging.DEBUG if verbosity > 0 else logging.INFO)
    return lg


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every option that takes a value shows its default as ``(default: X)``, once.

    A help text that already names its default (``(default 0.32)``, ``(default: from --speed)``) keeps
    its own wording, written ``(default: ...)``; flags (store_true) and required options show none.
    """

    def _get_help_string(self, action):
        h = re.sub(r"\(default (?!:)", "(default: ", action.help or "")
        if "(default:" in h or "%(default)" in h:
            return h
        if action.required or action.nargs == 0 or action.default in (None, argparse.SUPPRESS):
            return h
        if not action.option_strings:
            return h
        return (h + " " if h else "") + "(default: %(default)s)"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pembjax", description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    verb = p.add_mutually_exclusive_group()
    verb.add_argument(
        "-q",
        "--quiet",
        action="store_const",
        const=-1,
        dest="verbosity",
        default=0,
        help="only warnings and errors on stderr: no progress bars or progress lines",
    )
    verb.add_argument(
        "-v",
        "--verbose",
        action="store_const",
        const=1,
        dest="verbosity",
        help="debug messages too (e.g. neighbour-list re-allocations), with the logger names",
    )
    p.add_argument(
        "--float32",
        action="store_true",
        dest="use_float32",
        help="run in float32 (default: float64). Only 'arching --closed-form' supports it (E "
        "within ~1e-6 relative of float64); every other command refuses it: DEM positions "
        "need float64 and the arching ODE solve does not converge in float32",
    )
    from pembjax.runtime.cores import ALL_CORES_FROM_DISKS

    p.add_argument(
        "--cpus",
        default="auto",
        metavar="N|auto|all",
        help="cores for the DEM: 'auto' runs a command that advances one scene at a time "
        f"on one core when the scene has fewer than {ALL_CORES_FROM_DISKS:,} disks (XLA's split of "
        "its small kernels over all cores is slower; a core no other pembjax run holds, else the least "
        "claimed) and on every core above (faster), and leaves "
        "accelerators and multi-process commands alone (environment variable PEMBJAX_CPUS "
        "overrides it); N pins the process to N cores; 'all' leaves the affinity as it is",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    for sp in sub.choices.values():
        sp.formatter_class = HelpFormatter
    return p


def _install_sigint_handler() -> None:
    """Ctrl-C raises KeyboardInterrupt as usual and is also recorded (:func:`pembjax.runtime.interrupt.note_interrupt`),
    so that a run whose KeyboardInterrupt was swallowed inside JAX's compilation stops after its next chunk."""
    import signal

    from pembjax.runtime.interrupt import note_interrupt

    def on_sigint(signum, frame):
        note_interrupt()
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, on_sigint)


def main(argv: list[str] | None = None) -> int:
    as_program = argv is None  # the console script / python -m pembjax (not a call from Python code)
    argv = sys.argv[1:] if argv is None else list(argv)
    # precision must be chosen before any array exists
    from pembjax.precision import enable_x64, x64_enabled

    x64_before = x64_enabled()
    enable_x64("--float32" not in argv)
    state = {}
    if as_program:
        _install_sigint_handler()
        # a rerun or a resume skips the compilation of the programs it compiled before (PEMBJAX_COMPILE_CACHE)
        from pembjax.runtime.compile_cache import enable_compile_cache

        enable_compile_cache()
    try:
        return _main(argv, state)
    except KeyboardInterrupt:
        args = state.get("args")
        command = _command(state)
        resumes = getattr(args, "resumes", False)
        resumable = bool(resumes(args) if callable(resumes) else resumes)
        how = (
            "resume with the same command"
            if resumable
            else "nothing of this run was kept; run the command again to start over"
        )
        print(f"\npembjax {command}: interrupted; {how}", file=sys.stderr, flush=True)
        if as_program:
            # leave at once: an interpreter shutdown while XLA's threads are still inside the interrupted
            # computation can crash (SIGSEGV seen after Ctrl-C in a DEM run), turning status 130 into -11
            sys.stdout.flush()
            os._exit(130)
        return 130
    except UsageError as e:  # raised outside the command's handler (the handler's own are caught in _main)
        print(f"pembjax {_command(state)}: error: {_one_line(e)}", file=sys.stderr, flush=True)
        return 2
    except Exception as e:  # noqa: BLE001 - an internal error: a bug, told apart from the user's errors
        _report_bug(_command(state), e)
        return 1
    finally:
        if x64_before != x64_enabled():  # called in-process (tests, notebooks): leave JAX as it was
            enable_x64(x64_before)


def _command(state) -> str:
    return getattr(state.get("args"), "command", None) or "(starting)"


def _one_line(e: BaseException) -> str:
    """An exception's message on one line (a path or a value with a line break in it stays one line)."""
    return " ".join(str(e).splitlines()).strip()


def _report_bug(command: str, e: BaseException) -> None:
    """The traceback of an exception no command expected, then one line saying it is pembjax's bug."""
    import traceback

    sys.stdout.flush()
    traceback.print_exception(type(e), e, e.__traceback__, file=sys.stderr)
    msg = _one_line(e)
    print(
        f"pembjax {command}: internal error (a bug in pembjax, not in your input): {type(e).__name__}"
        f"{': ' + msg if msg else ''}; please report it with the traceback above",
        file=sys.stderr,
        flush=True,
    )


def _main(argv, state) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    state["args"] = args
    args.argv = list(argv)  # the full command line (global options included), e.g. for reports
    configure_logging(args.verbosity)
    from pembjax.runtime.cores import scene_cpus

    cpus = args.cpus
    # cpu_policy: None for commands without a DEM scene in this process (arching models, the grid's parent
    # when workers run the cases), else a callable giving the scene's estimated disk count (or None)
    policy = getattr(args, "cpu_policy", None)
    n_est = None
    if policy is not None:
        try:
            n_est = policy(args)
        except Exception:  # noqa: BLE001 - a bad option is reported by the command's own checks
            n_est = None
    if cpus == "auto" and (policy is None or n_est == "none"):
        cpus = "all"
    try:
        scene_cpus(cpus, n_particles=n_est if isinstance(n_est, (int, float)) else None)
    except (ValueError, RuntimeError) as e:
        parser.error(f"--cpus: {e}")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    command = args.command
    try:
        if args.use_float32 and not getattr(args, "float32", False):
            raise UsageError(
                f"--float32 is not supported by '{command}' (DEM positions and the arching ODE "
                "solve need float64; see pembjax --help); run it without --float32"
            )
        return int(args.func(args) or 0)
    except UsageError as e:
        print(f"pembjax {command}: error: {_one_line(e)}", file=sys.stderr, flush=True)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
