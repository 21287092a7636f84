"""Streaming frame output: :class:`Dumper` writes frames to disk while ``dem.run`` goes (nothing kept in memory).

::

    from pembjax import dem
    from pembjax.output import Dumper

    dumper = Dumper("frames", every=1000, formats=("vtk", "lammps"))
    dumper.write(state)                                  # the reference frame (step of the state)
    res = dem.run(config, state, params, 20_000, chunk=1000, progress=[True, dumper])

or, for a scene made of many runs, ``with dem.runner.chunk_hook(dumper, labels="trapdoor:"): ...``
(every run with such a label calls the dumper when it starts and after each chunk).

A dumper is a runner hook ``dumper(done, total, state)``: it is called between chunks and writes a
frame when the state's step reached the next multiple of ``every`` (the first call always writes:
it is the reference of ``displacement`` unless ``reference=`` is given). So frames are exactly ``every`` steps
apart when ``every`` is a multiple of the run's chunk length, and otherwise at the first chunk boundary at or after each
multiple of ``every`` (each file records its true step and time). A state already written (same step)
is skipped.

Files in ``directory`` (VTK, for ParaView: open the ``.pvd`` files):

* ``particles.pvd`` + ``particles_<step>.vtp``: disks as points (radius, velocity, omega_z,
  displacement, force, fn_sum, coordination; see :func:`pembjax.output.vtk.write_particles`);
* ``walls.pvd`` + ``walls_<step>.vtp``: walls as line segments (force on the wall, velocity);
* ``contacts.pvd`` + ``contacts_<step>.vtp``: force chains, one line per contact, normal force ``fn``
  as cell data;

(LAMMPS, for OVITO: open ``particles_*.lammpstrj``) ``particles_<step>.lammpstrj``, one dump frame
each (:mod:`pembjax.output.lammps_dump`).

A batched state (leading batch axis, e.g. the biaxial test's confining stresses) is written member by
member into sub-folders named by ``members`` (default ``member_0``, ``member_1``, ...). Files of these
names left in the folders by an earlier dumper are removed when the dumper starts, so a folder holds
one run. Every file is written atomically; each ``.pvd`` is rewritten after each frame, so the index
is usable while the run goes on and after it was killed.
"""

from __future__ import annotations

import os
import re
from typing import TYPE_CHECKING, Optional, Sequence

import numpy as np

from pembjax.output import frames, lammps_dump, vtk

if TYPE_CHECKING:
    from pembjax.dem.types import State

FORMATS = ("vtk", "lammps")
_OWN = re.compile(r"^(particles|walls|contacts)(_\d+\.(vtp|lammpstrj)|\.pvd)$")


class _Stream:
    """The frames of one (unbatched) particle system in one folder."""

    def __init__(self, directory, formats, encoding, walls, contacts):
        self.dir = directory
        self.formats = formats
        self.encoding = encoding
        self.walls = walls
        self.contacts = contacts
        self.reference = None
        self.index = {"particles": [], "walls": [], "contacts": []}
        os.makedirs(directory, exist_ok=True)
        for name in os.listdir(directory):
            if _OWN.match(name):
                os.remove(os.path.join(directory, name))

    def write(self, state, step):
        t = float(np.asarray(state.time))
        if self.reference is None:
            self.reference = np.array(state.pos, dtype=np.float64)
        pf = frames.particle_fields(state, self.reference)
        written = []
        if "vtk" in self.formats:
            groups = [("particles", lambda p: vtk.write_particles(p, pf, time=t, step=step, encoding=self.encoding))]
            if self.walls and np.asarray(state.wall_p0).size:
                wf = frames.wall_fields(state)
                groups.append(("walls", lambda p: vtk.write_walls(p, wf, time=t, step=step, encoding=self.encoding)))
            if self.contacts:
                cf = frames.contact_fields(state)
                groups.append(
                    (
                        "contacts",
                        lambda p: vtk.write_contacts(p, pf["pos"], cf, time=t, step=step, encoding=self.encoding),
                    )
                )
            for name, write in groups:
                fname = f"{name}_{step:010d}.vtp"
                write(os.path.join(self.dir, fname))
                self.index[name].append((t, fname))
                vtk.write_pvd(os.path.join(self.dir, f"{name}.pvd"), self.index[name])
                written.append(fname)
        if "lammps" in self.formats:
            fname = f"particles_{step:010d}.lammpstrj"
            box = lammps_dump.bounding_box(pf, frames.wall_fields(state) if np.asarray(state.wall_p0).size else None)
            lammps_dump.write_frame(os.path.join(self.dir, fname), step, pf, box)
            written.append(fname)
        return written


class Dumper:
    """Write frames of a run every ``every`` steps (see the module docstring).

    directory: output folder (created). every: steps between frames (positive integer). formats: "vtk",
    "lammps" or both (a string or a sequence). encoding: VTK data arrays "binary" (base64 float64,
    default) or "ascii". walls, contacts: also write the wall and force-chain files (VTK). members:
    names of the sub-folders of a batched state's members. reference: positions [m] ((N,2), or (B,N,2)
    for a batch) or a state that ``displacement`` is measured from; default: the first frame written.

    Attributes: ``frames`` (number written), ``steps`` (their steps), ``files`` (last frame's files).
    """

    def __init__(
        self,
        directory: str,
        every: int,
        formats="vtk",
        *,
        encoding: str = "binary",
        walls: bool = True,
        contacts: bool = True,
        members: Optional[Sequence[str]] = None,
        reference=None,
    ):
        if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
            raise ValueError(f"every must be a positive integer (steps); got {every!r}")
        formats = (formats,) if isinstance(formats, str) else tuple(formats)
        bad = [f for f in formats if f not in FORMATS]
        if bad or not formats:
            raise ValueError(f"formats must be among {FORMATS}; got {formats!r}")
        if encoding not in ("binary", "ascii"):
            raise ValueError(f"encoding must be 'binary' or 'ascii'; got {encoding!r}")
        self.directory = str(directory)
        self.every = int(every)
        self.formats = formats
        self.encoding = encoding
        self.walls = bool(walls)
        self.contacts = bool(contacts)
        self.members = None if members is None else [str(m) for m in members]
        self.reference = None if reference is None else np.array(getattr(reference, "pos", reference), np.float64)
        self._streams = None
        self._next = None
        self.last_step = None
        self.steps = []
        self.files = []
        os.makedirs(self.directory, exist_ok=True)

    @property
    def frames(self) -> int:
        return len(self.steps)

    def _open(self, batch: Optional[int]):
        if batch is None:
            self._streams = [_Stream(self.directory, self.formats, self.encoding, self.walls, self.contacts)]
            return
        names = self.members or [f"member_{b}" for b in range(batch)]
        if len(names) != batch:
            raise ValueError(f"{len(names)} member names for a batch of {batch}")
        self._streams = [
            _Stream(os.path.join(self.directory, nm), self.formats, self.encoding, self.walls, self.contacts)
            for nm in names
        ]

    def write(self, state: State) -> list:
        """Write a frame of ``state`` now (whatever its step); returns the files written."""
        batched = np.asarray(state.pos).ndim == 3
        step = int(np.max(np.asarray(state.step)))
        if self._streams is None:
            self._open(int(np.asarray(state.pos).shape[0]) if batched else None)
            if self.reference is not None:
                refs = self.reference if batched else [self.reference]
                if len(refs) != len(self._streams):
                    raise ValueError(
                        f"reference positions of shape {self.reference.shape} for "
                        f"{len(self._streams)} particle system(s)"
                    )
                for stream, ref in zip(self._streams, refs):
                    stream.reference = np.asarray(ref, np.float64)
        files = []
        if batched:
            for b, stream in enumerate(self._streams):
                member = type(state)(**{k: np.asarray(v)[b] for k, v in vars(state).items()})
                files += [os.path.join(os.path.basename(stream.dir), f) for f in stream.write(member, step)]
        else:
            files = self._streams[0].write(state, step)
        self.last_step = step
        self.steps.append(step)
        self.files = files
        self._next = (step // self.every + 1) * self.every
        return files

    def write_final(self, state: State) -> list:
        """Write ``state`` unless its step is the last one written (the end of a run that is not a
        multiple of ``every``); returns the files written."""
        if int(np.max(np.asarray(state.step))) == self.last_step:
            return []
        return self.write(state)

    def __call__(self, done, total, state):
        step = int(np.max(np.asarray(state.step)))
        if step == self.last_step:
            return
        if self._next is None or step >= self._next:
            self.write(state)
