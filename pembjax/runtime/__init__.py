"""Process-level runtime: what a pembjax process sets up around JAX, one responsibility per module.

- :mod:`pembjax.runtime.cores` -- the cores a process runs on: pinning (``--cpus``), the per-user registry
  of claimed cores, the thread policy of ``--cpus auto``
- :mod:`pembjax.runtime.memory` -- the memory available now
- :mod:`pembjax.runtime.compile_cache` -- XLA's compiled programs kept between processes
- :mod:`pembjax.runtime.compile_timer` -- the time JAX spends compiling, from its own events
- :mod:`pembjax.runtime.interrupt` -- a Ctrl-C recorded for the rest of the process

Nothing here runs at import; each module imports nothing from pembjax.
"""
