"""The multilayer compaction: wall time and porosity profile of one sample, for a set of options.

    python benchmarks/compaction.py --width 0.65 --height 0.6                  # the grid's tallest sample
    python benchmarks/compaction.py --width 0.1 --height 0.6 --options '{"mix_lifts": "every", "mix_time": 2.0}'

Prints (and with ``--json FILE`` writes) one JSON object: the options, the wall time [s] (XLA's
compilations included, as a user sees it), steps, disks, overall porosity of the interior window, the
20 mm band porosities and how many bands lie more than ``--band-tol`` (default 0.012) from the target
0.18. Run it pinned to one core (``taskset -c 0``) to compare with the grid's per-case times, which
ran one case per core.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

try:
    from benchmarks import common
except ImportError:  # run as a file: python benchmarks/compaction.py (its folder is on sys.path)
    import common

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=float, default=0.65, help="sample width [m] (default: 0.65, s of the grid)")
    ap.add_argument("--height", type=float, default=0.6, help="sample height [m] (default: 0.6)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--options", default="{}", help="JSON keywords of multilayer_compaction")
    ap.add_argument("--band-tol", type=float, default=0.012, help="tolerance of a 20 mm band around 0.18 [-]")
    ap.add_argument("--json", default=None, help="also write the result to this file")
    ap.add_argument("--quick", action="store_true", help="a 100 x 100 mm sample (a smoke run of a minute or two)")
    args = ap.parse_args(argv)
    if args.quick:
        args.width, args.height = 0.1, 0.1
    import pembjax

    pembjax.enable_x64()
    from pembjax.samples import multilayer_compaction
    from pembjax.study import POROSITY

    options = json.loads(args.options)
    t0 = time.perf_counter()
    pos, rad, info = multilayer_compaction(args.width, args.height, 0.1, seed=args.seed, **options)
    wall = time.perf_counter() - t0
    bands = np.asarray(info["band_porosity"])
    out = dict(
        width_m=args.width,
        height_m=args.height,
        seed=args.seed,
        options=options,
        wall_time_s=round(wall, 1),
        steps=int(info["steps"]),
        disks=len(rad),
        porosity=round(float(info["porosity"]), 4),
        band_min=round(float(bands.min()), 4),
        band_max=round(float(bands.max()), 4),
        band_tol=args.band_tol,
        bands_outside=int(np.sum(np.abs(bands - POROSITY) > args.band_tol)),
        n_bands=len(bands),
        bands=[round(float(b), 4) for b in bands],
        lift_steps=[int(rec["equilibrium_steps"]) for rec in info["lifts"]],
        cores=common.cores(),
        machine=common.machine_info(),
        date=common.today(),
    )
    text = json.dumps(out)
    print(text)
    if args.json:
        with open(args.json, "w") as fh:
            fh.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
