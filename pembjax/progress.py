"""Progress of long runs: a bar (``tqdm``, optional) or log lines, with the compile time kept apart.

:class:`ChunkProgress` is what ``dem.run(..., progress=True)`` uses: after each chunk it shows the
steps done, the rate (steps/s and particle-steps/s) and the ETA; at the end it logs one INFO line
with the totals. The first chunk of a run includes JAX's tracing and compilation;
:class:`~pembjax.runtime.compile_timer.CompileTimer`
measures that time from JAX's own compile events (``jax.monitoring`` time spans, overlapping spans
counted once) so that the rate and the ETA are computed from the time spent *stepping*, and the
compile time is reported on its own ("compiled in X s").

Where the output goes:

* with ``tqdm`` installed (``pip install "pembjax[progress]"``) a bar on stderr;
* without it, one INFO line per chunk on the logger ``pembjax.progress`` (shown when the application
  configured logging at INFO, as the ``pembjax`` CLI does);
* nothing when the ``pembjax`` logger is configured above INFO (``pembjax -q``). A library that never
  configured logging gets the bar (the logger then only decides for the log lines).

This module configures no logging handler; only the CLI does (:func:`pembjax.cli.configure_logging`).
"""

from __future__ import annotations

import logging
import sys
import time
from typing import Optional

from pembjax.runtime.compile_timer import CompileTimer
from pembjax.runtime.interrupt import check_interrupt

logger = logging.getLogger("pembjax.progress")

_BARS = [True]


def use_bars(flag: bool) -> None:
    """Bars (``tqdm``) when installed (True, the default) or log lines only (False: e.g. in a worker
    process whose stderr other workers share)."""
    _BARS[0] = bool(flag)


def _tqdm():
    if not _BARS[0]:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm


def _logging_configured() -> bool:
    """Whether anyone attached a handler on the way from ``pembjax.progress`` to the root logger."""
    lg = logger
    while lg is not None:
        if lg.handlers:
            return True
        if not lg.propagate:
            break
        lg = lg.parent
    return False


def bar_enabled() -> bool:
    """A bar is shown unless logging was configured above INFO for ``pembjax`` (e.g. ``pembjax -q``)."""
    return logger.isEnabledFor(logging.INFO) or not _logging_configured()


def format_duration(seconds: Optional[float]) -> str:
    if seconds is None or seconds != seconds or seconds == float("inf"):
        return "?"
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h:d}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class ChunkProgress:
    """Progress of one run of ``total`` steps on ``n_particles`` particles (a batch counts all members).

    ``update(done)`` after each chunk (``done``: steps done so far in this run), ``close()`` at the end.
    ``compile_timer``: a :class:`CompileTimer` made when the run started (default: one made here; the
    rate excludes its seconds). ``file``: where
    the bar goes (default: ``sys.stderr`` at creation). ``use_tqdm``: None = when installed.
    """

    def __init__(
        self,
        label: str,
        total: int,
        n_particles: int,
        *,
        compile_timer: Optional[CompileTimer] = None,
        file=None,
        use_tqdm: Optional[bool] = None,
        start_step: int = 0,
    ):
        self.label = label
        self.total = int(total)
        self.n_particles = int(n_particles)
        self.start_step = int(start_step)
        self.timer = CompileTimer() if compile_timer is None else compile_timer
        self.t0 = time.perf_counter()
        self.done = 0
        self.enabled = bar_enabled()
        tq = _tqdm() if (use_tqdm is None or use_tqdm) else None
        self._bar = None
        if self.enabled and tq is not None:
            self._bar = tq(
                total=self.total,
                desc=f"[{label}]",
                unit="step",
                file=file or sys.stderr,
                leave=True,
                dynamic_ncols=True,
                mininterval=0.0,
                bar_format="{desc} {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]",
            )

    # ---------------------------------------------------------------- numbers

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    @property
    def compile_s(self) -> Optional[float]:
        return None if self.timer is None else self.timer.seconds

    def rates(self) -> tuple[float, float, float]:
        """(steps/s, particle-steps/s, eta [s]) from the time spent stepping (compile time excluded)."""
        stepping = self.elapsed - (self.compile_s or 0.0)
        rate = self.done / stepping if stepping > 0 and self.done > 0 else float("nan")
        eta = (self.total - self.done) / rate if rate == rate and rate > 0 else float("nan")
        return rate, rate * self.n_particles, eta

    def describe(self) -> str:
        rate, prate, eta = self.rates()
        c = self.compile_s
        text = f"{rate:.3g} steps/s, {prate:.3g} particle-steps/s, eta {format_duration(eta)}"
        if c is not None:
            text += f", compiled in {c:.1f} s"
        return text

    # ---------------------------------------------------------------- events

    def update(self, done: int) -> None:
        check_interrupt()
        done = int(done)
        step = done - self.done
        self.done = done
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.set_postfix_str(self.describe(), refresh=False)
            self._bar.update(step)
        else:
            logger.info(
                "[%s] step %d/%d (%.0f%%)  %s",
                self.label,
                self.start_step + done,
                self.start_step + self.total,
                100.0 * done / max(self.total, 1),
                self.describe(),
            )

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if self.enabled and self.total:
            rate, prate, _ = self.rates()
            c = self.compile_s
            comp = f" (compiled in {c:.1f} s)" if c is not None else ""
            logger.info(
                "[%s] %d steps in %.1f s%s: %.3g steps/s, %.3g particle-steps/s",
                self.label,
                self.done,
                self.elapsed,
                comp,
                rate,
                prate,
            )


class TaskProgress:
    """Progress over ``total`` independent tasks (runs) that ``workers`` workers finish one by one.

    The counterpart of :class:`ChunkProgress` for work spread over processes (the production
    calibration's runs, a grid's cases): ``update(...)`` when a task finishes, ``close()`` at the end.
    It shows tasks done, the elapsed time, the ETA (from the throughput so far: elapsed / done x left)
    and, when the tasks report them, their particle-steps/s per worker from their own stepping time
    (their compile time excluded, as everywhere in pembjax). With ``tqdm`` installed a bar on stderr;
    otherwise one line per finished task through ``log`` (a function of one string; default: INFO on
    ``pembjax.progress``). Nothing is shown when :func:`bar_enabled` is False (``pembjax -q``) or
    ``enabled=False``.
    """

    def __init__(
        self,
        label: str,
        total: int,
        *,
        workers: int = 1,
        unit: str = "run",
        file=None,
        use_tqdm: Optional[bool] = None,
        log=None,
        enabled: bool = True,
    ):
        self.label = label
        self.total = int(total)
        self.workers = max(int(workers), 1)
        self.unit = unit
        self.t0 = time.perf_counter()
        self.done = 0
        self.particle_steps = 0
        self.stepping_s = 0.0
        self.compile_s = 0.0
        self.enabled = bool(enabled) and bar_enabled()
        self._log = log if log is not None else (lambda s: logger.info("%s", s))
        tq = _tqdm() if (use_tqdm is None or use_tqdm) else None
        self._bar = None
        if self.enabled and tq is not None and self.total > 0:
            self._bar = tq(
                total=self.total,
                desc=f"[{label}]",
                unit=unit,
                file=file or sys.stderr,
                leave=True,
                dynamic_ncols=True,
                mininterval=0.0,
                bar_format="{desc} {n_fmt}/{total_fmt} " + unit + "s |{bar}| [{elapsed}{postfix}]",
            )

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    @property
    def bar(self) -> bool:
        """Whether a tqdm bar is shown (else log lines)."""
        return self._bar is not None

    def eta(self) -> float:
        if self.done <= 0:
            return float("nan")
        return self.elapsed / self.done * (self.total - self.done)

    def rate(self) -> float:
        """Particle-steps/s of one worker while stepping (NaN before a task reported its steps)."""
        return self.particle_steps / self.stepping_s if self.stepping_s > 0 and self.particle_steps else float("nan")

    def describe(self) -> str:
        text = f"eta {format_duration(self.eta())}"
        r = self.rate()
        if r == r:
            text += f", {r:.3g} particle-steps/s per worker (compile excluded)"
        return text

    def update(self, note: str = "", *, particle_steps: int = 0, wall_s: float = 0.0, compile_s: float = 0.0) -> None:
        """One task finished: ``note`` says which; ``particle_steps``, ``wall_s`` [s] and ``compile_s``
        [s], its own numbers where it reports them."""
        check_interrupt()
        self.done += 1
        self.particle_steps += int(particle_steps)
        self.compile_s += float(compile_s)
        self.stepping_s += max(float(wall_s) - float(compile_s), 0.0)
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.set_postfix_str(self.describe(), refresh=False)
            self._bar.update(1)
        else:
            self._log(
                f"[{self.label}] {self.unit} {self.done}/{self.total} done"
                + (f" ({note})" if note else "")
                + f"; {self.elapsed:.0f} s so far, {self.describe()}"
            )

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if self.enabled and self.done:
            self._log(
                f"[{self.label}] {self.done} {self.unit}(s) in {self.elapsed:.0f} s on {self.workers} "
                f"worker(s)"
                + (
                    f", {self.rate():.3g} particle-steps/s per worker (compile excluded)"
                    if self.rate() == self.rate()
                    else ""
                )
            )
