"""Particle output for the viewers people use: ParaView (VTK XML ``.vtp`` + ``.pvd``) and OVITO / LAMMPS
(text dump frames).

- :mod:`~pembjax.output.frames`       the arrays of a frame (particles, walls, contacts) from a state
- :mod:`~pembjax.output.vtk`          VTK XML PolyData and ``.pvd`` collections (standard library only)
- :mod:`~pembjax.output.lammps_dump`  LAMMPS ``dump custom`` text frames
- :mod:`~pembjax.output.dump`         :class:`Dumper`, the streaming writer that plugs into ``dem.run``

This package sits just above :mod:`pembjax.dem` (it reads its ``State``) and below the scenes and the CLI.
"""

from pembjax.output.dump import FORMATS, Dumper
from pembjax.output.frames import contact_fields, particle_fields, wall_fields

__all__ = ["Dumper", "FORMATS", "contact_fields", "particle_fields", "wall_fields"]
