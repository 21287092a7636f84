"""``pembjax calibrate`` as a user runs it, at 200 mm, on in-silico targets with a known truth.

    python benchmarks/calibration_targets.py [--only A,B,...] [--jobs N] [--out results/calibration_targets.json]
    python benchmarks/calibration_targets.py --summary        # the markdown table of benchmarks/calibration.md

Each case writes its in-silico target from packings the model never uses (the production biaxial test
at the truth, :mod:`pembjax.calibrate.insilico`; the mean of its packings, so ``--target-samples`` = their
number, three unless the case says otherwise),
then runs the command with its defaults (three model packings 0-2, six replicate packings 3-8, every
core) in a fresh ``--out``, and records the result beside the truth: each parameter's error, whether
its interval (or range) holds the truth and the interval's half-width, for each estimate the result
holds (``all_packings``, the command's default, and ``model_packings``, the fit of packings 0-2 alone),
and the wall time.

Cases (``--only``): curves targets A (Table 1, seeds 101-103), B (Table 1, 104-106), C ((0.7, 1.3, 0.8) x
Table 1, 107-109), D ((1.3, 0.7, 1.2) x Table 1, 110-112); macro targets E (``--phi 24.4``, the study's
friction angle; no truth: the study's answer is Table 1's mu = 0.7) and F (phi and E50 of seeds 113-115
at (1.3, 0.7, 1.2) x Table 1, ``--macro``); what the laboratory's data buy: G (one specimen per stress,
seed 119, curves to 2 %) and H (three specimens, seeds 120-122, curves to 5 %). Packings are cached in
``benchmarks/results/cache``; the results are appended to the JSON file (command, machine, date, versions
with each entry).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

try:
    from benchmarks import common
except ImportError:  # run as a file: python benchmarks/calibration_targets.py (its folder is on sys.path)
    import common

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"
CACHE = RESULTS / "cache"
WORK = CACHE / "calibration_targets"

CASES = {
    "A": dict(kind="curves", truth=(1.0, 1.0, 1.0), seeds=(101, 102, 103)),
    "B": dict(kind="curves", truth=(1.0, 1.0, 1.0), seeds=(104, 105, 106)),
    "C": dict(kind="curves", truth=(0.7, 1.3, 0.8), seeds=(107, 108, 109)),
    "D": dict(kind="curves", truth=(1.3, 0.7, 1.2), seeds=(110, 111, 112)),
    "E": dict(kind="phi", phi=24.4),
    "F": dict(kind="macro", truth=(1.3, 0.7, 1.2), seeds=(113, 114, 115), quantities=("phi", "e50")),
    # what the laboratory's data buy: one specimen per stress (2 %), curves to 5 % (three specimens)
    "G": dict(kind="curves", truth=(1.0, 1.0, 1.0), seeds=(119,)),
    "H": dict(kind="curves", truth=(1.0, 1.0, 1.0), seeds=(120, 121, 122), strain=0.05),
}


def machine() -> dict:
    v = common.versions()
    return common.machine_info(python=v["python"], jax=v["jax"])


def write_target(name: str, case: dict, log) -> str:
    """The case's in-silico target file (made once; its packings cached)."""
    import numpy as np

    import pembjax

    pembjax.enable_x64()
    from pembjax.calibrate import THETA_REF, insilico
    from pembjax.samples.packings import make_packings

    truth = THETA_REF * np.array(case["truth"])
    path = WORK / f"target_{name}.csv"
    if path.exists():
        return str(path)
    os.makedirs(WORK, exist_ok=True)
    t0 = time.perf_counter()
    what = f"in-silico: production biaxial test at {list(case['truth'])} x Table 1, packings {list(case['seeds'])}"
    if case["kind"] == "curves":
        packs = make_packings(0.2, case["seeds"], cache_dir=str(CACHE / "packings"))
        strain = case.get("strain", 0.02)
        tgt = insilico.curves_target(
            packs,
            0.2,
            0.2,
            (20e3, 30e3, 40e3),
            fit_strain=strain,
            n_points=21,
            axial_strain=1.25 * strain,
            kn=float(truth[0]),
            ks=float(truth[1]),
            mu=float(truth[2]),
        )
    else:
        from pembjax import parallel

        backend = parallel.open_backend()
        try:
            from pembjax.samples.packings import make_packings_on

            packs = make_packings_on(backend, 0.2, list(case["seeds"]), str(CACHE / "packings"), log=log)
            tgt, _ = insilico.macro_target(
                packs, 0.2, (20e3, 30e3, 40e3), case["quantities"], theta=truth, backend=backend, log=log
            )
        finally:
            backend.close()
    tgt.to_csv(str(path) + ".tmp", comment=what)
    os.replace(str(path) + ".tmp", path)
    log(f"{name}: target written in {time.perf_counter() - t0:.0f} s")
    return str(path)


def run_case(name: str, case: dict, jobs, log) -> dict:
    import numpy as np

    out = WORK / f"out_{name}"
    argv = ["pembjax", "-q", "calibrate"]
    if case["kind"] == "phi":
        argv += ["--phi", str(case["phi"])]
    else:
        tgt = write_target(name, case, log)
        argv += ([tgt] if case["kind"] == "curves" else ["--macro", tgt]) + [
            "--target-samples",
            str(len(case["seeds"])),
        ]
    argv += ["--cache", str(CACHE / "packings"), "--out", str(out), "--json"]
    if jobs:
        argv += ["--jobs", str(jobs)]
    first = None  # a finished earlier run of this case (the rerun reads its store)
    if (out / "result.json").exists():
        first = json.loads((out / "result.json").read_text())
        first = first.get("first_run", first)
    t0 = time.perf_counter()
    argv = [os.path.relpath(a, ROOT) if a.startswith(str(ROOT)) else a for a in argv]  # the command as run
    # the cache is gitignored: the record names it $CACHE (benchmarks/results/cache) so that no document
    # cites a file the repository does not hold
    shown = [a.replace(os.path.relpath(CACHE, ROOT), "$CACHE", 1) for a in argv]
    log(f"{name}: {' '.join(shown)}")
    p = subprocess.run([sys.executable, "-m", "pembjax", *argv[1:]], capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{name} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    res = json.loads(p.stdout)
    if first is None:
        first = dict(wall_time_s=res["wall_time_s"], member_runs=res["member_runs"], evaluations=res["evaluations"])
    else:
        first = {k: first[k] for k in ("wall_time_s", "member_runs", "evaluations")}
    res_file = json.loads((out / "result.json").read_text())  # remember the first run beside its result
    res_file["first_run"] = first
    (out / "result.json").write_text(json.dumps(res_file, indent=1) + "\n")
    from pembjax.calibrate import NAMES, THETA_REF

    truth = THETA_REF * np.array(case.get("truth", (1.0, 1.0, 1.0)))
    rows = {}
    for est, params in ((k, v["parameters"]) for k, v in res["estimates"].items()):
        rows[est] = {}
        for i, n in enumerate(NAMES):
            p_ = params[n]
            lo, hi = p_["ci95"]
            rows[est][n] = dict(
                value=p_["value"],
                log_error=math.log(p_["value"] / truth[i]),
                holds=bool((lo is None or lo <= truth[i]) and (hi is None or truth[i] <= hi)),
                half_width_log=None if lo is None or hi is None else 0.5 * math.log(hi / lo),
                held=res["parameters"][n].get("held", False),
                identified=res["parameters"][n]["identified"],
            )
    return dict(
        case=name,
        **{k: list(v) if isinstance(v, tuple) else v for k, v in case.items()},
        command=" ".join(shown),
        wall_s=first["wall_time_s"],
        evaluations=first["evaluations"],
        member_runs=first["member_runs"],
        this_run_wall_s=wall,
        loss=res["loss"],
        noise_loss=res["noise_loss"],
        estimates=rows,
        estimate=res["estimate"]["name"],
        macro=res.get("macro"),
        date=time.strftime("%Y-%m-%d %H:%M"),
        machine=machine(),
    )


def summary(entries: list) -> str:
    """Markdown: one row per case (its last entry) with each estimate's errors, whether its interval holds
    the truth and its half-width; then the mean log error of mu and kn over the cases with a truth."""
    last = {}
    for e in entries:
        last[e["case"]] = e
    lines = [
        "| case | target | truth (x Table 1) | estimate | kn | ks | mu | wall [s] | runs |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def cell(v):
        if v["held"]:
            return f"{100 * (math.exp(v['log_error']) - 1):+.1f} % (held)"
        hw = "open" if v["half_width_log"] is None else f"+-{100 * (math.exp(v['half_width_log']) - 1):.0f} %"
        flag = "" if v["identified"] else ", *not identified*"
        return f"{100 * (math.exp(v['log_error']) - 1):+.1f} % ({hw}{flag}){'' if v['holds'] else ' **misses**'}"

    sums: dict = {}
    for name, e in sorted(last.items()):
        what = {
            "curves": f"curves 0-{100 * e.get('strain', 0.02):g} %, {len(e.get('seeds', ()))} specimen(s)",
            "phi": f"--phi {e.get('phi')}",
            "macro": "--macro " + ",".join(e.get("quantities", [])),
        }[e["kind"]]
        truth = ", ".join(f"{t:g}" for t in e.get("truth", (1, 1, 1))) if e["kind"] != "phi" else "(the study: Table 1)"
        for est, rows in e["estimates"].items():
            lines.append(
                f"| {name} | {what} | {truth} | {est} | {cell(rows['kn'])} | {cell(rows['ks'])} | "
                f"{cell(rows['mu'])} | {e['wall_s']:.0f} | {e['member_runs']} |"
            )
            if e["kind"] == "curves":
                for n in ("kn", "mu"):
                    sums.setdefault((est, n), []).append(rows[n]["log_error"])
    lines.append("")
    for (est, n), v in sorted(sums.items()):
        lines.append(
            f"- {est}, {n}: mean log error {sum(v) / len(v):+.3f}, mean |log error| "
            f"{sum(abs(x) for x in v) / len(v):.3f} over {len(v)} curves targets"
        )
    return "\n".join(lines)


def read_entries(path) -> list:
    """The cases stored in ``path``: the ``raw`` list of a result file (benchmarks/common.py), or a bare list."""
    if not Path(path).exists():
        return []
    d = json.loads(Path(path).read_text())
    return d["raw"] if isinstance(d, dict) else d


def headline_figures(entries) -> list:
    """The results page's figures: the largest kn and mu errors over the curves targets A-D, how many 95 %
    intervals (or ranges) of the fitted parameters hold the truth, the longest curves fit."""
    curves = [e for e in entries if e["kind"] == "curves" and e["case"] in "ABCD"]
    fitted = [v for e in entries for v in e["estimates"][e["estimate"]].values() if not v["held"]]
    out = []
    if curves:

        def err(e, p):
            return 100 * abs(math.exp(e["estimates"][e["estimate"]][p]["log_error"]) - 1)

        for p in ("kn", "mu"):
            out.append(
                common.headline(
                    f"largest {p} error over {len(curves)} in-silico curves targets",
                    round(max(err(e, p) for e in curves), 1),
                    "%",
                )
            )
    if fitted:
        out.append(
            common.headline(
                f"95 % intervals or ranges holding the truth ({len(entries)} targets)",
                sum(v["holds"] for v in fitted),
                f"of {len(fitted)}",
            )
        )
    if curves:
        out.append(
            common.headline(
                f"wall time of one curves fit, two cores (longest of {len(curves)})",
                round(max(e["wall_s"] for e in curves) / 60, 1),
                "min",
            )
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(CASES), help="comma list of cases (default: all)")
    ap.add_argument("--jobs", type=int, default=None, help="--jobs of the command (default: every core)")
    ap.add_argument("--out", default=str(RESULTS / "calibration_targets.json"), help="JSON file to append to")
    ap.add_argument("--quick", action="store_true", help="only say what would run")
    ap.add_argument("--summary", action="store_true", help="print the markdown table of --out and exit")
    a = ap.parse_args(argv)
    if a.summary:
        print(summary(read_entries(a.out)))
        return 0
    names = [n.strip() for n in a.only.split(",") if n.strip()]
    bad = [n for n in names if n not in CASES]
    if bad:
        ap.error(f"--only: unknown case(s) {bad}; the cases are {', '.join(CASES)}")
    if a.quick:
        for n in names:
            print(n, CASES[n])
        return 0
    log = lambda s: print(f"[calibration_targets] {s}", file=sys.stderr, flush=True)  # noqa: E731
    entries = read_entries(a.out)
    for n in names:
        e = run_case(n, CASES[n], a.jobs, log)
        entries.append(e)
        common.write_result(
            "calibration_targets",
            "python -m benchmarks calibration_targets",
            headline_figures(entries),
            raw=entries,
            path=a.out,
        )
        log(
            f"{n}: {e['wall_s']:.0f} s; "
            + "; ".join(
                f"{est}: "
                + ", ".join(
                    f"{k} {100 * (math.exp(v['log_error']) - 1):+.1f} %{'' if v['holds'] else ' MISS'}"
                    for k, v in rows.items()
                    if not v["held"]
                )
                for est, rows in e["estimates"].items()
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
