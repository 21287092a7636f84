"""A Ctrl-C recorded for the rest of the process, so that a run whose KeyboardInterrupt was swallowed
inside JAX's compilation still stops after its next chunk."""

from __future__ import annotations

#: set by the CLI's SIGINT handler (:func:`note_interrupt`); see :func:`check_interrupt`
_pending = False


def note_interrupt() -> None:
    """Record a Ctrl-C. The ``pembjax`` CLI's SIGINT handler calls it before it raises KeyboardInterrupt."""
    global _pending
    _pending = True


def check_interrupt() -> None:
    """Raise KeyboardInterrupt if a Ctrl-C was recorded and the run still goes on: a KeyboardInterrupt
    raised while JAX compiles can be swallowed inside it (seen on a cold CI clone: the run went on to
    its end). :meth:`pembjax.progress.ChunkProgress.update` checks after every chunk, so a long run stops
    at the next one."""
    if _pending:
        raise KeyboardInterrupt


def interrupt_pending() -> bool:
    """Whether a Ctrl-C was recorded (:func:`note_interrupt`)."""
    return _pending
