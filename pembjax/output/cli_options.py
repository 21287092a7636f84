"""The frame-output options shared by the ``demo``, ``biaxial`` and ``trapdoor`` commands (CLI helper).

``--dump-every N`` (steps, positive integer) turns frame output on; ``--dump-format`` is ``vtk``
(ParaView: ``.vtp`` + ``.pvd``), ``lammps`` (OVITO: LAMMPS text dump frames) or ``vtk,lammps``;
``--dump-dir`` is the folder (default: ``<--out>/frames``). Only the CLI modules import this module.
"""

from __future__ import annotations

import argparse
import math
import os
from typing import Optional, Sequence

from pembjax.output.dump import FORMATS, Dumper

DEFAULT_SUBDIR = "frames"


def add_dump_options(p: argparse.ArgumentParser) -> None:
    """Add ``--dump-every``, ``--dump-format`` and ``--dump-dir`` to the sub-command parser ``p``."""
    g = p.add_argument_group("frame output for ParaView / OVITO")
    g.add_argument(
        "--dump-every",
        default=None,
        metavar="N",
        dest="dump_every",
        help="write a frame every N [steps] (positive integer; frames are written between the "
        "run's chunks: at the first chunk end at or after each multiple of N) (default: none, no "
        "frames)",
    )
    g.add_argument(
        "--dump-format",
        default=None,
        metavar="FMT",
        dest="dump_format",
        help="file format of the frames: vtk (ParaView: particles/walls/contacts .vtp with .pvd time "
        "indexes), lammps (OVITO / LAMMPS: text dump frames particles_<step>.lammpstrj) or vtk,lammps "
        "(default: vtk)",
    )
    g.add_argument(
        "--dump-dir",
        default=None,
        metavar="DIR",
        dest="dump_dir",
        help=f"folder of the frames (default: <--out>/{DEFAULT_SUBDIR}; files of an earlier dump there are replaced)",
    )


def dump_options_error(args: argparse.Namespace) -> Optional[str]:
    """One-line message for bad frame options (None when fine); normalises ``args.dump_every`` to an
    int and ``args.dump_format`` to a tuple of formats."""
    every = getattr(args, "dump_every", None)
    if every is None:
        for opt, v in (("--dump-format", args.dump_format), ("--dump-dir", args.dump_dir)):
            if v is not None:
                return f"{opt} needs --dump-every N (steps between frames)"
        return None
    text = str(every).strip()
    try:
        n = int(text)
    except ValueError:
        n = None
        try:
            f = float(text)
            if math.isfinite(f) and f == int(f):
                n = int(f)
        except ValueError:
            pass
    if n is None or n < 1:
        return f"--dump-every must be a positive integer number of steps; got {every!r}"
    fmt = "vtk" if args.dump_format is None else args.dump_format
    formats = tuple(x.strip() for x in str(fmt).split(",") if x.strip())
    bad = [x for x in formats if x not in FORMATS]
    if bad or not formats or len(set(formats)) != len(formats):
        return f"--dump-format must be vtk, lammps or vtk,lammps; got {fmt!r}"
    if args.dump_dir is not None and not str(args.dump_dir).strip():
        return "--dump-dir must be a folder name; got ''"
    args.dump_every = n
    args.dump_format = formats
    return None


def check_dump_options(args: argparse.Namespace, command: str = "") -> None:
    """Raise :class:`pembjax.errors.UsageError` (one line, exit status 2 from the CLI) for bad options."""
    from pembjax.errors import UsageError

    msg = dump_options_error(args)
    if msg is not None:
        raise UsageError(msg)


def make_dumper(args: argparse.Namespace, members: Optional[Sequence[str]] = None) -> Optional[Dumper]:
    """The :class:`Dumper` the (checked) options ask for, or None without ``--dump-every``."""
    if args.dump_every is None:
        return None
    directory = args.dump_dir if args.dump_dir is not None else os.path.join(args.out, DEFAULT_SUBDIR)
    return Dumper(directory, args.dump_every, args.dump_format, members=members)
