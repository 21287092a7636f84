"""Sample generation for the DEM scenes (reused by the trapdoor scenes).

- :mod:`~pembjax.samples.generate`    non-overlapping placement at a porosity: RSA with a cell hash
  (numpy, :func:`random_packing`) and a jittered lattice in JAX (:func:`lattice_packing`, vmap over keys)
- :mod:`~pembjax.samples.driver`      the compaction scene: disks, plane walls and platens on the DEM
- :mod:`~pembjax.samples.compaction`  radius expansion, single-platen compaction, porosity profiles
- :mod:`~pembjax.samples.multilayer`  the study's improved multilayer compaction (over-compaction and
  release, g = 0, mu = 0), lift by lift
- :mod:`~pembjax.samples.lifts`       lifts shared between samples of one width and seed (a grid's heights)
- :mod:`~pembjax.samples.packings`    square samples by radius expansion, cached (the biaxial tests' packings)

Only the placement is vmap-able (:func:`lattice_packing`, fixed shapes per geometry). The compactions
are host loops over :func:`pembjax.dem.run` (the scene is rebuilt when lifts are added or platens
removed, and equilibrium stops are data dependent), so ensembles of compacted samples are built one
seed at a time.
"""

from pembjax.samples.generate import count_for_porosity, lattice_packing, lattice_shape, min_gap, random_packing
from pembjax.samples.compaction import porosity_profile, radius_expansion, single_platen_compaction
from pembjax.samples.lifts import LiftStore
from pembjax.samples.multilayer import multilayer_compaction
from pembjax.samples.packings import cached_packing, make_packings, make_packings_on

__all__ = [
    "cached_packing",
    "make_packings",
    "make_packings_on",
    "count_for_porosity",
    "lattice_packing",
    "lattice_shape",
    "min_gap",
    "random_packing",
    "multilayer_compaction",
    "LiftStore",
    "porosity_profile",
    "radius_expansion",
    "single_platen_compaction",
]
