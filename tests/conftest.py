"""Test-suite configuration.

The suite runs in float64: it enables x64 explicitly here (pembjax itself never does so at import;
``tests/test_precision.py`` checks that in a fresh interpreter).
"""
import os

import jax

jax.config.update("jax_enable_x64", True)
os.environ.setdefault("PEMBJAX_CI_SMALL", "1")
