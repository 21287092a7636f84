"""pembjax's benchmarks as a suite: ``python -m benchmarks`` lists them, ``python -m benchmarks NAME [args]``
runs one (from the repository root). Shared helpers: :mod:`benchmarks.common`."""
