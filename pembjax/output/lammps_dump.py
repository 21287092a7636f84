"""LAMMPS text dump frames (``dump custom`` layout) for OVITO and LAMMPS' own tools.

One frame::

    ITEM: TIMESTEP
    <step>
    ITEM: NUMBER OF ATOMS
    <N>
    ITEM: BOX BOUNDS ff ff pp
    <xlo> <xhi>
    <ylo> <yhi>
    <zlo> <zhi>
    ITEM: ATOMS id type x y z radius vx vy vz omegaz fx fy fz dx dy dz fn_sum coordination
    ...one line per particle, sorted by id...

the layout of ``dump custom ... id type x y ...`` with ``dump_modify format float %.17g`` that
:mod:`pembjax.peers.lammps` writes for its own runs and reads back with
:func:`pembjax.peers.lammps.read_dump` (which reads these files too). Ids are 1-based (particle
index + 1), type 1 for every disk; floats are written with 17 significant digits (``%.17g``), so the
file reads back to the same doubles. Standard LAMMPS names are used where LAMMPS has one (x, vx, radius,
omegaz, fx); ``dx dy dz`` (displacement since the reference frame [m]), ``fn_sum`` [N] and
``coordination`` are extra per-atom columns (OVITO shows them as properties of those names; LAMMPS'
``read_dump`` reads the standard ones). The box is the bounding box of the disks and walls; z is the
thin slab [-r_max, r_max] of a 2D run (the walls are not part of the dump: use the VTK output for them).
"""

from __future__ import annotations

import io

import numpy as np

from pembjax import atomic

COLUMNS = (
    "id",
    "type",
    "x",
    "y",
    "z",
    "radius",
    "vx",
    "vy",
    "vz",
    "omegaz",
    "fx",
    "fy",
    "fz",
    "dx",
    "dy",
    "dz",
    "fn_sum",
    "coordination",
)
FLOAT_FORMAT = "%.17g"


def bounding_box(fields: dict, walls: dict | None = None) -> tuple:
    """(xlo, xhi, ylo, yhi, zlo, zhi) [m] around the disks (and wall end points)."""
    pos, r = fields["pos"], fields["radius"]
    lo = (pos - r[:, None]).min(axis=0) if len(r) else np.zeros(2)
    hi = (pos + r[:, None]).max(axis=0) if len(r) else np.ones(2)
    if walls is not None and walls["p0"].shape[0]:
        ends = np.concatenate([walls["p0"], walls["p1"]])
        lo, hi = np.minimum(lo, ends.min(axis=0)), np.maximum(hi, ends.max(axis=0))
    rz = float(r.max()) if len(r) else 0.5
    return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]), -rz, rz)


def frame_text(step: int, fields: dict, box: tuple) -> str:
    """The text of one frame (see the module docstring) from :func:`pembjax.output.frames.particle_fields`."""
    n = fields["pos"].shape[0]
    zero = np.zeros(n)
    cols = [
        fields["id"] + 1,
        np.ones(n, np.int64),
        fields["pos"][:, 0],
        fields["pos"][:, 1],
        zero,
        fields["radius"],
        fields["velocity"][:, 0],
        fields["velocity"][:, 1],
        zero,
        fields["omega"],
        fields["force"][:, 0],
        fields["force"][:, 1],
        zero,
        fields["displacement"][:, 0],
        fields["displacement"][:, 1],
        zero,
        fields["fn_sum"],
        fields["coordination"],
    ]
    ints = {0, 1, len(COLUMNS) - 1}
    buf = io.StringIO()
    buf.write(f"ITEM: TIMESTEP\n{int(step)}\nITEM: NUMBER OF ATOMS\n{n}\nITEM: BOX BOUNDS ff ff pp\n")
    for a, b in zip(box[0::2], box[1::2]):
        buf.write(f"{a:.17g} {b:.17g}\n")
    buf.write("ITEM: ATOMS " + " ".join(COLUMNS) + "\n")
    if n:
        # integer columns are exact in float64 (|value| < 2^53) and printed with %d
        table = np.stack([np.asarray(c, np.float64) for c in cols], axis=1)
        fmt = ["%d" if k in ints else FLOAT_FORMAT for k in range(len(COLUMNS))]
        np.savetxt(buf, table, fmt=fmt, delimiter=" ")
    return buf.getvalue()


def write_frame(path: str, step: int, fields: dict, box: tuple) -> None:
    """Write one frame to ``path`` atomically (one file per frame; OVITO reads ``name_*.lammpstrj`` as a
    sequence, ``cat`` joins them into one multi-frame dump)."""
    atomic.write_text(path, frame_text(step, fields, box))
