"""Vmapped / sharded sweeps and the Fig. 13-style study."""

import json
import math
import os
import pathlib
import subprocess
import sys

import numpy as np

from pembjax.arching import evaluate
from pembjax.arching.sweep import fig13_sweep, plot_sweep, sweep, write_sweep_csv

ROOT = pathlib.Path(__file__).resolve().parents[1]
H = np.linspace(0.1, 0.6, 6)
MODELS = ("inclined", "inclined-projected", "terzaghi", "terzaghi-classical")


def test_fig13_sweep_matches_pointwise_models_and_trends(tmp_path):
    d = fig13_sweep(h=H, shard=False, models=MODELS)
    assert d["inclined"].shape == (3, 6)
    for m in MODELS:
        for i, c in enumerate(d["clear_span"]):
            ref = evaluate(m, c + 0.1, 0.1, H, math.radians(24.0), 62e3, closed_form=True, n_profile=2)
            np.testing.assert_allclose(d[m][i], np.asarray(ref.efficacy), rtol=1e-10)
    # E grows with h and falls with s - b (the study's observations) for the inclined model
    E = d["inclined"]
    assert np.all(np.diff(E, axis=1) > 0) and np.all(np.diff(E, axis=0) < 0)
    csv_path = write_sweep_csv(tmp_path / "s.csv", d, MODELS)
    assert len(csv_path.read_text().splitlines()) == 1 + 4 * 3 * 6
    assert plot_sweep(tmp_path / "s.png", d, MODELS).stat().st_size > 10_000


def test_sweep_validity_mask_and_errors():
    out = sweep(np.array([0.45, 0.45]), 0.1, 0.6, np.array([0.4, 0.6]), 62e3, check=False, shard=False)
    assert out["inclined"]["valid"].tolist() == [True, False]
    assert np.isnan(out["inclined"]["efficacy"][1]) and out["terzaghi"]["valid"].tolist() == [True, True]
    try:
        sweep(0.45, 0.1, 0.6, 0.6, 62e3, shard=False)
    except ValueError as e:
        assert str(e).startswith("phi must be in (0, 30) degrees")
    else:  # pragma: no cover
        raise AssertionError("expected ValueError")


SHARD_SCRIPT = r"""
import json, math, sys
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
from pembjax.arching.sweep import sweep
assert len(jax.devices()) == 4, jax.devices()
rng = np.random.default_rng(5)
n = 1003  # not a multiple of 4: exercises the padding
s = rng.uniform(0.3, 2.0, n); b = s * rng.uniform(0.1, 0.5, n); h = rng.uniform(0.05, 5.0, n)
phi = np.radians(rng.uniform(10, 29, n))
a = sweep(s, b, h, phi, 62e3, shard=True)
u = sweep(s, b, h, phi, 62e3, shard=False)
print(json.dumps({m: {"max_abs_diff": float(np.max(np.abs(a[m]["efficacy"] - u[m]["efficacy"]))),
                      "E_sum": float(np.sum(u[m]["efficacy"])), "n_valid": int(a[m]["valid"].sum())}
                  for m in a}))
"""


def test_sharded_sweep_equals_unsharded_on_4_host_devices():
    env = dict(
        os.environ,
        XLA_FLAGS="--xla_force_host_platform_device_count=4",
        JAX_PLATFORMS="cpu",
        PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
    )
    p = subprocess.run(
        [sys.executable, "-c", SHARD_SCRIPT], env=env, capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    for m, v in res.items():
        assert v["max_abs_diff"] == 0.0, (m, v)
        assert v["n_valid"] == 1003
    # and the same numbers as this (single-device) process
    rng = np.random.default_rng(5)
    n = 1003
    s = rng.uniform(0.3, 2.0, n)
    b = s * rng.uniform(0.1, 0.5, n)
    h = rng.uniform(0.05, 5.0, n)
    phi = np.radians(rng.uniform(10, 29, n))
    u = sweep(s, b, h, phi, 62e3, shard=False)
    for m in res:
        assert abs(float(np.sum(u[m]["efficacy"])) - res[m]["E_sum"]) < 1e-9
