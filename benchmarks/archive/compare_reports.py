"""Compare two ``pembjax reproduce`` report.json files: every value must be identical except the
measured times and the command line (which names the output folder).

    python benchmarks/archive/compare_reports.py OLD/report.json NEW/report.json

Ignored: the ``timing`` section, every key ending in ``wall_s`` / ``cpu_s`` / ``compile_s``, the
``wall_time_s`` dicts, and ``command``. Everything else (numbers bit for bit, strings, key sets, key
order, list lengths) is compared; prints each difference and exits 1 if there is any.
"""
from __future__ import annotations

import json
import sys

IGNORED_KEYS = {"timing", "wall_time_s", "command"}
IGNORED_SUFFIXES = ("wall_s", "cpu_s", "compile_s")


def ignored(key: str) -> bool:
    return key in IGNORED_KEYS or key.endswith(IGNORED_SUFFIXES)


def differences(a, b, path: str = "") -> list:
    """Every difference between ``a`` and ``b`` outside the ignored keys, as lines."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        ka, kb = [k for k in a if not ignored(k)], [k for k in b if not ignored(k)]
        if ka != kb:
            out.append(f"{path or '/'}: keys differ: only old {sorted(set(ka) - set(kb))}, only new "
                       f"{sorted(set(kb) - set(ka))}" + ("" if set(ka) != set(kb) else " (order differs)"))
        for k in ka:
            if k in b:
                out += differences(a[k], b[k], f"{path}/{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: length {len(a)} vs {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{path}[{i}]")]
    if type(a) is not type(b) or a != b:
        return [f"{path}: {a!r} vs {b!r}"]
    return []


def count_values(x) -> int:
    if isinstance(x, dict):
        return sum(count_values(v) for k, v in x.items() if not ignored(k))
    if isinstance(x, list):
        return sum(count_values(v) for v in x)
    return 1


def main(argv=None) -> int:
    old_path, new_path = (argv or sys.argv[1:])[:2]
    with open(old_path) as f:
        old = json.load(f)
    with open(new_path) as f:
        new = json.load(f)
    diff = differences(old, new)
    print(f"{count_values(old)} values compared (times and the command line ignored); {len(diff)} differ")
    for line in diff:
        print("  " + line)
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
