"""pembjax's figures never touch the user's matplotlib backend (they are built without pyplot)."""

import subprocess
import sys

CODE = r"""
import matplotlib
matplotlib.use("{backend}")
before = matplotlib.get_backend()
import numpy as np
import pembjax
pembjax.enable_x64()
import pembjax.plotting, pembjax.scenes.trapdoor, pembjax.scenes.reproduce, pembjax.arching.sweep
from pembjax.plotting import colorbar, figure
from pembjax.scenes.reproduce import plot_stress
fig, ax = figure(figsize=(4, 3))
pm = ax.pcolormesh(np.arange(4), np.arange(3), np.ones((2, 3)))
colorbar(fig, pm, ax, label="x")
fld = dict(x=np.array([0.01, 0.03]), y=np.array([0.01, 0.03]), szz=np.ones((2, 2)) * 1e3, k=np.ones((2, 2)))
fig2 = plot_stress(fld, fld, 0.04, 0.01, r"{out}", title="t")
import matplotlib.pyplot as plt
assert plt.get_fignums() == [], plt.get_fignums()      # nothing registered with pyplot
assert matplotlib.get_backend() == before, (before, matplotlib.get_backend())
print("backend kept:", before)
"""


def _run(backend, tmp_path):
    out = tmp_path / "stress.png"
    r = subprocess.run(
        [sys.executable, "-c", CODE.format(backend=backend, out=out)], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr
    assert out.stat().st_size > 5_000
    return r.stdout


def test_plotting_keeps_a_non_agg_backend(tmp_path):
    # "svg" is a non-interactive backend that needs no display; before, pembjax switched it to Agg
    assert "backend kept: svg" in _run("svg", tmp_path)


def test_colorbar_is_as_tall_as_its_equal_aspect_axes():
    import numpy as np

    from pembjax.plotting import colorbar, figure

    fig, ax = figure(figsize=(6, 6))
    pm = ax.pcolormesh(np.arange(11), np.arange(3), np.ones((2, 10)))
    ax.set_aspect("equal")
    cb = colorbar(fig, pm, ax)
    fig.canvas.draw()
    a, c = ax.get_window_extent(), cb.ax.get_window_extent()
    assert abs(a.height - c.height) < 1.0 and abs(a.y0 - c.y0) < 1.0
