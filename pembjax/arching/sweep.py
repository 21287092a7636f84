"""Vectorised parameter sweeps of the arching models, optionally sharded over all visible devices.

:func:`sweep` evaluates any subset of the models of :data:`pembjax.arching.MODELS` on broadcast parameter
arrays in *one* jitted call. With ``shard=True`` (the default when more than one device is visible) the
flattened batch is padded to a multiple of the device count and split over a 1-D
:class:`jax.sharding.Mesh` with :func:`jax.shard_map`; every device solves its own slice (each parameter
set is an independent solve), so the numbers equal the unsharded run.

:func:`fig13_sweep` is the study's Fig. 13 without its experimental points: E(h) for
s - b = 220, 350, 550 mm, b = 100 mm, phi = 24 deg, gamma = 62 kN/m^3, for the inclined model and
Terzaghi's method. SI units throughout (phi in radians in the Python API).
"""

from __future__ import annotations

import csv
import math
import os
import pathlib
from functools import partial
from typing import TYPE_CHECKING, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from pembjax.arching.api import MODELS, evaluate
from pembjax.precision import default_float
from pembjax.study import MACRO_FRICTION_ANGLE_DEG, PILE_WIDTH, TRAPDOOR_S, UNIT_WEIGHT

if TYPE_CHECKING:
    from jax.typing import ArrayLike

FIELDS = ("efficacy", "p_soil", "p_pile", "valid")


def _eval_flat(models, model_kwargs, s, b, h, phi, gamma, q):
    out = {}
    for m in models:
        r = evaluate(m, s, b, h, phi, gamma, q, check=False, n_profile=2, **model_kwargs.get(m, {}))
        out[m] = {f: getattr(r, f) for f in FIELDS}
    return out


@partial(jax.jit, static_argnums=(0, 1, 2))
def _run(models, kw_items, mesh, s, b, h, phi, gamma, q):
    model_kwargs = {m: dict(kw) for m, kw in kw_items}
    fn = partial(_eval_flat, models, model_kwargs)
    if mesh is None:
        return fn(s, b, h, phi, gamma, q)
    spec = P("batch")
    return jax.shard_map(fn, mesh=mesh, in_specs=(spec,) * 6, out_specs=spec, check_vma=False)(s, b, h, phi, gamma, q)


def sweep(
    s: ArrayLike,
    b: ArrayLike,
    h: ArrayLike,
    phi: ArrayLike,
    gamma: ArrayLike,
    q: ArrayLike = 0.0,
    *,
    models: Sequence[str] = ("inclined", "terzaghi"),
    model_kwargs: dict | None = None,
    shard: bool | None = None,
    devices: Sequence | None = None,
    check: bool = True,
) -> dict:
    """Evaluate ``models`` on the broadcast inputs in one jitted, vmapped call.

    Returns ``{model: {"efficacy", "p_soil", "p_pile", "valid"}}`` with arrays of the broadcast shape.
    ``model_kwargs`` maps a model name to extra keyword arguments (hashable values: e.g. ``{"K": 1.0}``
    or ``{"rtol": 1e-10}``). ``shard`` (default: more than one device visible) splits the batch over
    ``devices`` (default ``jax.devices()``). With ``check=True`` invalid concrete inputs raise
    ValueError (like the model functions); otherwise they come back as NaN with ``valid = False``.
    """
    for m in models:
        if m not in MODELS:
            raise ValueError(f"model must be one of {sorted(MODELS)}; got {m!r}")
    model_kwargs = model_kwargs or {}
    dt = default_float()
    arrs = [jnp.asarray(x, dt) for x in (s, b, h, phi, gamma, q)]
    shape = jnp.broadcast_shapes(*(a.shape for a in arrs))
    flat = [jnp.broadcast_to(a, shape).reshape(-1) for a in arrs]
    if check:  # eager validation with the models' own messages (cheap: closed forms)
        for m in models:
            evaluate(
                m,
                *flat,
                closed_form=True,
                n_profile=2,
                check=True,
                **{k: v for k, v in model_kwargs.get(m, {}).items() if k in ("K", "ka_factor")},
            )
    devices = list(jax.devices() if devices is None else devices)
    shard = len(devices) > 1 if shard is None else shard
    n = flat[0].shape[0]
    mesh = None
    if shard:
        nd = len(devices)
        pad = (-n) % nd
        if pad:  # pad with copies of the first set (results sliced away)
            flat = [jnp.concatenate([a, jnp.broadcast_to(a[:1], (pad,))]) for a in flat]
        mesh = Mesh(np.array(devices), ("batch",))
        sh = NamedSharding(mesh, P("batch"))
        flat = [jax.device_put(a, sh) for a in flat]
    kw_items = tuple((m, tuple(sorted(model_kwargs.get(m, {}).items()))) for m in models)
    out = _run(tuple(models), kw_items, mesh, *flat)
    return {m: {f: np.asarray(v)[:n].reshape(shape) for f, v in d.items()} for m, d in out.items()}


STUDY = dict(
    b=PILE_WIDTH,
    phi_deg=MACRO_FRICTION_ANGLE_DEG,
    gamma=UNIT_WEIGHT,
    clear_spans=tuple(round(s - PILE_WIDTH, 6) for s in TRAPDOOR_S),
)


def fig13_sweep(
    h: ArrayLike | None = None,
    clear_spans: ArrayLike = STUDY["clear_spans"],
    b: ArrayLike = STUDY["b"],
    phi: ArrayLike = math.radians(STUDY["phi_deg"]),
    gamma: ArrayLike = STUDY["gamma"],
    models: Sequence[str] = ("inclined", "inclined-projected", "terzaghi", "terzaghi-classical"),
    shard: bool | None = None,
) -> dict:
    """E(h) for each clear span s - b (one vmapped call for all models). Returns a dict of arrays:
    ``h`` (nh,), ``clear_span`` (nc,), and per model ``E`` of shape (nc, nh)."""
    h = np.linspace(0.05, 1.2, 116) if h is None else np.asarray(h, float)
    cs = np.asarray(clear_spans, float)
    S = (cs + b)[:, None] * np.ones_like(h)[None, :]
    H = np.ones_like(cs)[:, None] * h[None, :]
    res = sweep(S, b, H, phi, gamma, models=models, shard=shard)
    out = {"h": h, "clear_span": cs, "b": b, "phi": phi, "gamma": gamma}
    for m in models:
        out[m] = res[m]["efficacy"]
    return out


def write_sweep_csv(path: str | os.PathLike, data: dict, models: Sequence[str]) -> pathlib.Path:
    """Long-format CSV: model, s_minus_b_m, s_m, b_m, h_m, efficacy."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["model", "s_minus_b_m", "s_m", "b_m", "h_m", "efficacy"])
        for m in models:
            for i, c in enumerate(data["clear_span"]):
                for j, hh in enumerate(data["h"]):
                    w.writerow(
                        [
                            m,
                            f"{c:.6g}",
                            f"{c + data['b']:.6g}",
                            f"{data['b']:.6g}",
                            f"{hh:.6g}",
                            f"{data[m][i, j]:.12g}",
                        ]
                    )
    return path


def plot_sweep(path: str | os.PathLike, data: dict, models: Sequence[str]) -> pathlib.Path:
    """Fig. 13-style plot (model curves only; no experimental points ship with pembjax)."""
    import matplotlib

    from pembjax.plotting import figure

    styles = {"inclined": "-", "inclined-projected": "-.", "terzaghi": "--", "terzaghi-classical": ":"}
    fig, ax = figure(figsize=(7.2, 5.0))
    colors = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, c in enumerate(data["clear_span"]):
        for m in models:
            ax.plot(
                data["h"] * 1e3,
                data[m][i],
                styles.get(m, "-"),
                color=colors[i % len(colors)],
                label=f"{m}, s-b = {c * 1e3:.0f} mm",
            )
    ax.set_xlabel("embankment height h [mm]")
    ax.set_ylabel("efficacy E")
    ax.set_title(
        f"b = {data['b'] * 1e3:.0f} mm, $\\varphi$ = {math.degrees(data['phi']):.1f}$^\\circ$ (model curves only)",
        fontsize=10,
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path
