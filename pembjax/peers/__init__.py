"""Interfaces to peer codes used for cross-checks and throughput comparisons (numpy only).

- :mod:`pembjax.peers.lammps` -- run the same 2D disk physics in LAMMPS (``lmp``, GRANULAR package).
"""

from pembjax.peers.lammps import LammpsResult, benchmark_lammps, lammps_available, run_lammps

__all__ = ["LammpsResult", "benchmark_lammps", "lammps_available", "run_lammps"]
