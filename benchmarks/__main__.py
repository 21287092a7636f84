"""``python -m benchmarks`` lists the benchmarks; ``python -m benchmarks NAME [args]`` runs one.

A benchmark is a script ``benchmarks/<name>.py`` with a ``__main__`` block (helper modules --
``common.py`` and ``*_lib.py`` -- are not benchmarks); its one-line description is the first line of its
docstring. Each accepts ``--help``. Run from the repository root (the folder that holds ``benchmarks/``).
"""

from __future__ import annotations

import ast
import runpy
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
HELPERS = {"__init__", "__main__", "common"}


def benchmarks() -> dict[str, str]:
    """{name: one-line description} of every benchmark script, read without importing it."""
    out = {}
    for path in sorted(HERE.glob("*.py")):
        if path.stem in HELPERS or path.stem.endswith("_lib"):
            continue
        text = path.read_text()
        if "__main__" not in text:
            continue
        doc = ast.get_docstring(ast.parse(text)) or ""
        first = doc.strip().split("\n\n")[0]
        out[path.stem] = " ".join(first.split())
    return out


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    found = benchmarks()
    if not argv or argv[0] in ("--list", "-l", "--help", "-h"):
        print("usage: python -m benchmarks NAME [args]   (python -m benchmarks NAME --help for its options)\n")
        width = max(map(len, found))
        for name, doc in found.items():
            print(f"  {name:<{width}}  {doc}")
        return 0
    name, args = argv[0], argv[1:]
    if name not in found:
        print(f"python -m benchmarks: no benchmark {name!r}; the benchmarks: {', '.join(found)}", file=sys.stderr)
        return 2
    sys.argv = [str(HERE / f"{name}.py"), *args]
    try:
        runpy.run_module(f"benchmarks.{name}", run_name="__main__", alter_sys=True)
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
