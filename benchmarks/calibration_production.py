"""The production calibration (``pembjax calibrate``'s default) at 200 mm against in-silico targets.

    python benchmarks/calibration_production.py target  [--target-seeds 101,102,103] [--truth 1,1,1]
    python benchmarks/calibration_production.py fit     [--start 1.4,0.6,1.4] [--target-seeds ...] [--truth ...]
    python benchmarks/calibration_production.py summary [--out table.md]

``target``: the production biaxial test (``pembjax.scenes.biaxial.biaxial_test``, its defaults) at
20/30/40 kPa on the target's packings (seeds the model never uses) to 2.5 % strain, the mean of q and
eps_v at 21 strains in [0, 2 %] with the packings' std, stored under its key (benchmarks/results/cache).
``fit``: :func:`pembjax.calibrate.production.calibrate_production` with its defaults (model packings
0-2, replicate packings 3-8, target_samples = the target's packing count) from ``--start`` (x the truth),
members over every core (a local pool, one worker per core); the result with the truth, whether each
95 % interval holds it, and the wall time, appended to ``benchmarks/results/calibration_production.json``.
The truth is ``--truth`` x Table 1. ``--unload-reload``: the target's tests also run the unload-reload
loop and the fit fits its E_ur and nu_ur beside the curves (benchmarks/calibration.md, "What sees ks").
``summary``: the tables of benchmarks/calibration.md from that file (markdown on stdout or ``--out``): every
fit (superseded first-version entries, those without ``jacobian_snr``, left out), the coverage count per
parameter over the distinct targets (each target's first fit) and over all fits, the intervals' median
half-widths and standard errors beside what the fits measure (the mean and std of log(value / truth) over
the distinct targets of Table 1), and the starts on one target against each other's intervals.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
CACHE = RESULTS / "cache"
OUT = RESULTS / "calibration_production.json"


def _floats(s, n=3):
    v = [float(x) for x in s.split(",")]
    if len(v) != n:
        raise SystemExit(f"expected {n} comma-separated numbers; got {s!r}")
    return np.array(v)


def make_target(seeds, truth, log, unload_reload=False):
    import pembjax

    pembjax.enable_x64()
    from pembjax import calibrate as cal
    from pembjax import store

    theta = cal.THETA_REF * truth
    key = dict(
        kind="benchmarks.calibration_production.target",
        version=1,
        seeds=list(seeds),
        theta=theta.tolist(),
        size=0.2,
        confining=[20e3, 30e3, 40e3],
        fit_strain=0.02,
        n_points=21,
        axial_strain=0.025,
    )
    name = "target_" + "_".join(map(str, seeds)) + "_" + "_".join(f"{t:g}" for t in truth) + ".npz"
    loop = {}
    if unload_reload:
        from pembjax.scenes.biaxial import UNLOAD_RELOAD

        loop = dict(UNLOAD_RELOAD)
        key["unload_reload"] = loop
        name = name.replace(".npz", "_unload.npz")
    path = CACHE / name
    found = store.load(str(path), key, what="in-silico target", on_mismatch="recompute") if path.exists() else None
    if found is not None:
        a = found.arrays
        curves = {float(s3): (a["eps"], a[f"q{k}"], a[f"v{k}"]) for k, s3 in enumerate(key["confining"])}
        spread = {float(s3): (a[f"qs{k}"], a[f"vs{k}"]) for k, s3 in enumerate(key["confining"])}
        unload = (
            {
                float(s3): dict(
                    at=loop["at"], strain=loop["strain"], poisson=float(a["nu"][k]), modulus=float(a["E"][k])
                )
                for k, s3 in enumerate(key["confining"])
            }
            if loop
            else {}
        )
        unload_spread = (
            {
                float(s3): dict(poisson=float(a["nus"][k]), modulus=float(a["Es"][k]))
                for k, s3 in enumerate(key["confining"])
            }
            if loop
            else {}
        )
        return cal.Target(
            curves=curves, spread=spread, label=found.meta["label"], unload=unload, unload_spread=unload_spread
        ), key
    t0 = time.perf_counter()
    packs = cal.make_packings(0.2, seeds, cache_dir=str(CACHE / "packings"))
    tgt = cal.curves_target(
        packs,
        0.2,
        0.2,
        key["confining"],
        fit_strain=0.02,
        n_points=21,
        axial_strain=0.025,
        kn=theta[0],
        ks=theta[1],
        mu=theta[2],
        **(dict(unload_reload=loop) if loop else {}),
        label=f"in-silico: production test, seeds {list(seeds)}, theta = {truth.tolist()} x Table 1",
    )
    arrays = dict(eps=tgt.curves[20e3][0])
    for k, s3 in enumerate(key["confining"]):
        arrays[f"q{k}"], arrays[f"v{k}"] = tgt.curves[s3][1], tgt.curves[s3][2]
        arrays[f"qs{k}"], arrays[f"vs{k}"] = tgt.spread[s3]
    if loop:
        c = [float(s3) for s3 in key["confining"]]
        arrays.update(
            nu=np.array([tgt.unload[s]["poisson"] for s in c]),
            E=np.array([tgt.unload[s]["modulus"] for s in c]),
            nus=np.array([tgt.unload_spread[s]["poisson"] for s in c]),
            Es=np.array([tgt.unload_spread[s]["modulus"] for s in c]),
        )
    os.makedirs(CACHE, exist_ok=True)
    store.save(str(path), key, arrays, meta=dict(label=tgt.label, wall_s=time.perf_counter() - t0))
    log(f"target made in {time.perf_counter() - t0:.0f} s")
    return tgt, key


NAMES = ("kn", "ks", "mu")


def _current(entries):
    """The fits made with the current interval (first-version entries have no jacobian_snr)."""
    return [e for e in entries if e["result"]["parameters"]["kn"].get("jacobian_snr") is not None]


def _pct(x):
    return "open" if x is None else f"{100 * x:+.1f} %"


def _holds(ci, v):
    """Whether [lo, hi] holds v (an open end, None, holds everything on its side)."""
    return (ci[0] is None or ci[0] <= v) and (ci[1] is None or v <= ci[1])


def summary(entries) -> str:
    """The markdown tables described in the module docstring."""
    fits = _current(entries)
    # a fit evaluated again from its store (same target and start) replaces the earlier entry
    # (its wall time and runs stay the first entry's: the evaluation again made no run)
    last: dict = {}
    for e in fits:
        k = (json.dumps(e["target"]["key"], sort_keys=True), e["start"])
        if k in last:
            first = last[k]
            e = dict(
                e,
                wall_s=first["wall_s"],
                again=True,
                result=dict(
                    e["result"],
                    member_runs=first["result"]["member_runs"],
                    member_reused=first["result"]["member_reused"],
                ),
            )
        last[k] = e
    fits = list(last.values())
    out = [
        "| target seeds | truth (x Table 1) | start (x truth) | kn | ks | mu | holds truth (kn/ks/mu) | "
        "evaluations | runs made / reused | wall [s] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in fits:
        t, r = e["target"], e["result"]
        cells = []
        for i, n in enumerate(NAMES):
            p, tv = r["parameters"][n], e["target"]["key"]["theta"][i]
            lo, hi = (None if x is None else x / tv - 1 for x in p["ci95"])
            flag = "" if p["identified"] else " *not identified*"
            cells.append(f"{_pct(p['value'] / tv - 1)} ({_pct(lo)}, {_pct(hi)}){flag}")
        holds = "/".join("yes" if e["ci95_holds_truth"][n] else "**no**" for n in NAMES)
        loop = " + loop" if "unload_reload" in t["key"] else ""
        out.append(
            f"| {'-'.join(map(str, t['seeds'][:: len(t['seeds']) - 1]))}{loop} | "
            f"{', '.join(f'{x:g}' for x in t['truth'])} | "
            f"{e['start']}{' (a)' if e.get('again') else ''} | "
            + " | ".join(cells)
            + f" | {holds} | {r['evaluations']} | "
            f"{r['member_runs']} / {r['member_reused']} | {e['wall_s']:.0f} |"
        )

    def tkey(e):
        return tuple(e["target"]["seeds"]), tuple(e["target"]["truth"]), "unload_reload" in e["target"]["key"]

    first = {}  # distinct targets by their packings and truth (a loop adds no new packings)
    for e in fits:
        first.setdefault(tkey(e)[:2], e)
    if any(e.get("again") for e in fits):
        out += [
            "",
            "(a) ranges evaluated again from the fit's stored runs with the current rule for a parameter "
            "not identified (the same path, no new run); wall time and runs of the fit itself.",
        ]
    out += [
        "",
        f"Coverage: {len(first)} distinct targets (each target's first fit), {len(fits)} fits in all.",
        "",
        "| parameter | intervals holding the truth, distinct targets | all fits | identified (distinct targets) | "
        "median half-width, log (identified) | median se_log (identified) | measured: mean and std of "
        "log(value / truth) over the Table 1 targets |",
        "|---|---|---|---|---|---|---|",
    ]
    t1 = [
        e
        for e in first.values()
        if tuple(e["target"]["truth"]) == (1.0, 1.0, 1.0) and "unload_reload" not in e["target"]["key"]
    ]
    for i, n in enumerate(NAMES):
        hd = sum(e["ci95_holds_truth"][n] for e in first.values())
        ha = sum(e["ci95_holds_truth"][n] for e in fits)
        idf = [e for e in first.values() if e["result"]["parameters"][n]["identified"]]
        hw = [
            0.5 * np.log(e["result"]["parameters"][n]["ci95"][1] / e["result"]["parameters"][n]["ci95"][0]) for e in idf
        ]
        se = [e["result"]["parameters"][n]["se_log"] for e in idf]
        errs = np.log([e["result"]["parameters"][n]["value"] / e["target"]["key"]["theta"][i] for e in t1])
        floor = f"{np.mean(errs):+.3f}, {np.std(errs, ddof=1):.3f} ({len(errs)} targets)" if len(errs) > 1 else "n/a"
        out.append(
            f"| {n} | {hd} of {len(first)} | {ha} of {len(fits)} | {len(idf)} of {len(first)} | "
            + (f"{np.median(hw):.3f} | {np.median(se):.3f} |" if hw else "- | - |")
            + f" {floor} |"
        )
    groups: dict = {}
    for e in fits:
        groups.setdefault(tkey(e), []).append(e)
    for key, es in groups.items():
        if len(es) < 2:
            continue
        out += [
            "",
            f"Starts on the target of seeds {list(key[0])} (truth {list(key[1])} x Table 1): "
            f"each end point inside the other starts' intervals?",
            "",
            "| start | kn | ks | mu | inside all other intervals (kn/ks/mu) |",
            "|---|---|---|---|---|",
        ]
        for e in es:
            ins = []
            for n in NAMES:
                v = e["result"]["parameters"][n]["value"]
                ins.append(
                    "yes"
                    if all(_holds(o["result"]["parameters"][n]["ci95"], v) for o in es if o is not e)
                    else "**no**"
                )
            out.append(
                f"| {e['start']} | " + " | ".join(_pct(e["relative_error"][n]) for n in NAMES) + f" | {'/'.join(ins)} |"
            )
    return "\n".join(out) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=["target", "fit", "summary"])
    ap.add_argument("--target-seeds", default="101,102,103")
    ap.add_argument("--truth", default="1,1,1", help="the target's (kn, ks, mu) x Table 1")
    ap.add_argument("--start", default="1.4,0.6,1.4", help="the fit's start x the truth")
    ap.add_argument("--jobs", type=int, default=None, help="workers (default: every core)")
    ap.add_argument("--tag", default="", help="a label for the result entry")
    ap.add_argument("--out", default=None, help="summary: write the tables here (default: stdout)")
    ap.add_argument(
        "--unload-reload",
        action="store_true",
        help="the target's tests run the unload-reload loop (pembjax.scenes.biaxial.UNLOAD_RELOAD); "
        "the fit then fits its nu_ur and E_ur too",
    )
    a = ap.parse_args(argv)
    if a.what == "summary":
        text = summary(json.loads(OUT.read_text()))
        if a.out:
            Path(a.out).write_text(text)
        else:
            print(text, end="")
        return 0
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", stream=sys.stderr)

    def log(s):
        print(time.strftime("%H:%M:%S"), s, file=sys.stderr, flush=True)

    seeds = [int(s) for s in a.target_seeds.split(",")]
    truth = _floats(a.truth)
    tgt, tkey = make_target(seeds, truth, log, unload_reload=a.unload_reload)
    if a.what == "target":
        return 0
    from pembjax import calibrate as cal
    from pembjax import parallel
    from pembjax.calibrate.production import calibrate_production

    theta_true = cal.THETA_REF * truth
    start = _floats(a.start) * theta_true
    backend = parallel.open_backend(a.jobs)
    t0 = time.perf_counter()
    try:
        res = calibrate_production(
            tgt,
            theta0=start,
            model=cal.BiaxialModel(cache_dir=str(CACHE / "packings")),
            intervals=cal.IntervalOptions(target_samples=len(seeds)),
            backend=backend,
            store_dir=str(CACHE / "members"),
            log=log,
        )
    finally:
        backend.close()
    wall = time.perf_counter() - t0
    out = res.to_json()
    holds = {n: bool(_holds(out["parameters"][n]["ci95"], theta_true[i])) for i, n in enumerate(cal.NAMES)}
    err = {n: float(res.theta[i] / theta_true[i] - 1) for i, n in enumerate(cal.NAMES)}
    entry = dict(
        tag=a.tag,
        date=time.strftime("%Y-%m-%d %H:%M"),
        machine=f"{os.cpu_count()} cores",
        target=dict(seeds=seeds, truth=truth.tolist(), key=tkey),
        start=a.start,
        wall_s=wall,
        workers=backend.workers,
        relative_error=err,
        ci95_holds_truth=holds,
        result=out,
    )
    prev = json.loads(OUT.read_text()) if OUT.exists() else []
    prev.append(entry)
    from pembjax import atomic

    atomic.write_json(str(OUT), prev, indent=1)
    log(f"errors {err}; interval holds truth {holds}; wall {wall:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
