"""Explicit precision control.

DEM positions need float64: a trapdoor step moves ~2e-8 m at ~0.5 m from the origin, below float32's
resolution there (spacing 6e-8 m at 0.5 m). pembjax therefore defaults to float64 for DEM states, but it
never flips ``jax_enable_x64`` behind the user's back: importing pembjax leaves JAX's configuration as it
was. Entry points that need float64 (the CLI, the benchmarks, the test-suite) call :func:`enable_x64`
explicitly, and library functions asked for float64 while x64 is off raise :class:`PrecisionError`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from typing import Any

import numpy as np


class PrecisionError(RuntimeError):
    """float64 was requested while JAX runs with ``jax_enable_x64 = False``."""


def enable_x64(enabled: bool = True) -> None:
    """Switch JAX's 64-bit mode on (or off). Call before creating arrays."""
    jax.config.update("jax_enable_x64", bool(enabled))


def x64_enabled() -> bool:
    """Whether JAX currently creates float64 arrays."""
    return bool(jax.config.jax_enable_x64)


def default_float() -> Any:
    """float64 when x64 is enabled, else float32."""
    return jnp.float64 if x64_enabled() else jnp.float32


def resolve_dtype(dtype: Any) -> np.dtype:
    """Validate a requested floating dtype (``"float64"``, ``"float32"`` or a numpy dtype).

    Raises :class:`PrecisionError` when float64 is requested but x64 is disabled, and ``ValueError``
    for non-floating dtypes.
    """
    dt = np.dtype(dtype)
    if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f"dtype must be float32 or float64, got {dt}")
    if dt == np.float64 and not x64_enabled():
        raise PrecisionError(
            "float64 was requested but jax_enable_x64 is off; call pembjax.enable_x64() at the start "
            "of your program (before creating arrays), or pass dtype='float32' explicitly"
        )
    return dt
