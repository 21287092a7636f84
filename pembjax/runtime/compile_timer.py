"""The seconds JAX spends tracing, lowering and compiling, from its own ``jax.monitoring`` events, so that
progress rates and ETAs count the time spent stepping only."""

from __future__ import annotations

import time
from typing import Optional

_COMPILE_PREFIX = "/jax/core/compile/"

_SPANS: list = []  # (start, end) [s, time.time()] of JAX compile events since the first timer
_LISTENING = False


def _listen() -> bool:
    """Register one process-wide ``jax.monitoring`` listener (once; never at import)."""
    global _LISTENING
    if _LISTENING:
        return True
    try:
        from jax import monitoring

        register = monitoring.register_event_time_span_listener
    except (ImportError, AttributeError):
        return False

    def listener(event, start, end, **kwargs):
        if event.startswith(_COMPILE_PREFIX):
            _SPANS.append((float(start), float(end)))

    register(listener)
    _LISTENING = True
    return True


class CompileTimer:
    """Seconds JAX spent tracing, lowering and compiling since the timer was made.

    Reads ``jax.monitoring`` time spans whose event names start with ``/jax/core/compile/`` (jaxpr
    tracing, MLIR lowering, backend compile); nested or overlapping spans are merged, so a second
    counts once. ``available`` is False on a JAX without these hooks (then ``seconds`` is None).
    One listener serves the whole process; it is registered by the first timer, not at import.
    """

    def __init__(self):
        self.available = _listen()
        self.t_open = time.time()
        self._first = len(_SPANS)

    @property
    def seconds(self) -> Optional[float]:
        if not self.available:
            return None
        total, cur_s, cur_e = 0.0, None, None
        for s, e in sorted(_SPANS[self._first :]):
            s = max(s, self.t_open)
            if e <= s:
                continue
            if cur_e is None or s > cur_e:
                if cur_e is not None:
                    total += cur_e - cur_s
                cur_s, cur_e = s, e
            else:
                cur_e = max(cur_e, e)
        if cur_e is not None:
            total += cur_e - cur_s
        return total
