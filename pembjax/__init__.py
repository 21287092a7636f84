"""pembjax: a differentiable JAX simulator for pile-supported embankments (PSEs).

Sub-packages, lowest layer first (each imports only those listed before it and the single modules below;
tests/test_architecture.py checks it):

- ``pembjax.dem``       -- the 2D disk DEM engine (contacts, walls, servo, neighbour lists, runner)
- ``pembjax.peers``     -- interfaces to peer codes used for cross-checks and benchmarks (LAMMPS)
- ``pembjax.arching``   -- analytic arching models (inclined failure surfaces, Terzaghi) and their fits; no DEM
- ``pembjax.output``    -- frames of a run, VTK and LAMMPS dump files
- ``pembjax.samples``   -- sample generation and compaction (radius expansion, the study's multilayer method)
- ``pembjax.scenes``    -- ready-made scenes on the engine: pour, biaxial test, trapdoor / PSE case and grid,
  the study's reproduction (``pembjax reproduce``)
- ``pembjax.calibrate`` -- fitting kn, ks, mu to biaxial curves or macro targets, with intervals

Beside them, single modules every layer uses: ``errors`` (bad input), ``study`` (the study's constants),
``precision``, ``store`` and ``atomic`` (stored results), ``checkpoints``, ``parallel`` (independent cases
on pinned worker processes or Dask), ``progress`` and ``runtime`` (cores, memory, the compile cache); the
command line is ``pembjax.cli``.

Precision is an explicit choice: importing pembjax never changes JAX's global configuration.
Call :func:`pembjax.enable_x64` (or ``jax.config.update("jax_enable_x64", True)``) before building
float64 DEM states; the DEM refuses float64 requests when x64 is off instead of silently degrading.
"""

from importlib.metadata import PackageNotFoundError as _NotInstalled, version as _version

from pembjax.precision import enable_x64, x64_enabled, default_float

try:  # single source: the version in pyproject.toml, read from the installed package's metadata
    __version__ = _version("pembjax")
except _NotInstalled:  # pragma: no cover - a source tree that was never pip-installed
    __version__ = "0+unknown"
__all__ = ["enable_x64", "x64_enabled", "default_float", "__version__"]
