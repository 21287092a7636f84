"""The import graph of pembjax, read from the sources with ``ast`` (nothing is imported).

Layers, lowest first (a module may import its own layer and the layers below it, never above):

0. ``base``        -- errors, study, precision, runtime, atomic, store, progress, parallel (the execution
                      layer of independent cases: pinned worker processes or dask) and
                      ``pembjax/__init__``: no DEM, no models; what every other layer uses.
1. ``engines``     -- dem (the DEM engine and runner), peers (LAMMPS, numpy only).
2. ``plotting``    -- figure helpers; :func:`pembjax.plotting.plot_packing` draws a DEM state, so it sits
                      above dem (read from the code: plotting imports ``pembjax.dem.observables``).
3. ``models``      -- arching (the arching models; arching.sweep plots through plotting), output (frames,
                      VTK / LAMMPS dumps).
4. ``checkpoints`` -- the checkpoint files of the long runs (on top of dem.runner and store).
5. ``samples``     -- sample generation and compaction.
6. ``scenes``      -- pour, biaxial, trapdoor, reproduce (which runs the arching models and fits too).
7. ``calibrate``   -- fitting DEM parameters to a biaxial target (runs the biaxial scene).
8. ``cli``         -- CLI modules: ``pembjax/cli.py``, ``__main__``, every module whose name contains
                      ``cli`` (cli_common, output/cli_options, scenes/biaxial_cli, scenes/trapdoor/cli,
                      arching/cli, calibrate/cli, scenes/reproduce/cli) and every module listed in
                      ``pembjax/cli.py``'s COMMAND_MODULES (scenes/demo).

Checked: (a) imports only go to the same or a lower layer; (b) no library module imports a CLI module;
(c) no module uses another module's private names (``from x import _y``, or ``x._y`` on an imported
pembjax module) -- no exception, not even within a package; (d) every module is under 450 lines;
(e) no import cycle between the modules of one package (``a -> b -> a``, directly or through a longer
loop; edges into or out of the package's own ``__init__``, which re-exports its submodules, do not count).
Lazy imports inside functions (and ``TYPE_CHECKING`` imports) count like the ones at the top.

``python -m pytest tests/test_architecture.py -q -s`` (or ``python tests/test_architecture.py``)
prints the import graph between packages.
"""

from __future__ import annotations

import ast
import collections
import pathlib


ROOT = pathlib.Path(__file__).resolve().parents[1]
MAX_LINES = 450

#: layer of each module, by the longest matching prefix of its dotted name (CLI modules are found by name)
LAYERS = {
    "pembjax": 0,
    "pembjax.errors": 0,
    "pembjax.study": 0,
    "pembjax.precision": 0,
    "pembjax.runtime": 0,
    "pembjax.atomic": 0,
    "pembjax.store": 0,
    "pembjax.progress": 0,
    "pembjax.parallel": 0,
    "pembjax.dem": 1,
    "pembjax.peers": 1,
    "pembjax.plotting": 2,
    "pembjax.arching": 3,
    "pembjax.output": 3,
    "pembjax.checkpoints": 4,
    "pembjax.samples": 5,
    "pembjax.scenes": 6,
    "pembjax.calibrate": 7,
}
CLI_LAYER = 8
LAYER_NAMES = ["base", "engines", "plotting", "models", "checkpoints", "samples", "scenes", "calibrate", "cli"]


def _modules() -> dict:
    """dotted name -> (path, is a package's __init__)."""
    mods = {}
    for p in sorted((ROOT / "pembjax").rglob("*.py")):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        mods[".".join(parts[:-1] if is_pkg else parts)] = (p, is_pkg)
    return mods


MODULES = _modules()
TREES = {m: ast.parse(p.read_text(), filename=str(p)) for m, (p, _) in MODULES.items()}


def _command_modules() -> set:
    for node in ast.walk(TREES["pembjax.cli"]):
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "COMMAND_MODULES" for t in node.targets):
            return set(ast.literal_eval(node.value))
    raise AssertionError("pembjax/cli.py has no COMMAND_MODULES list")


COMMANDS = _command_modules()


def is_cli(mod: str) -> bool:
    last = mod.rpartition(".")[2]
    return "cli" in last or last == "__main__" or mod in COMMANDS


def layer(mod: str) -> int:
    if is_cli(mod):
        return CLI_LAYER
    name = mod
    while name not in LAYERS:
        if "." not in name:
            raise AssertionError(f"{mod}: no layer; add it to LAYERS in tests/test_architecture.py")
        name = name.rpartition(".")[0]
    return LAYERS[name]


def _resolve(name: str):
    """The module of ``name`` (a module, or an attribute of one), or None outside pembjax."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _base(mod: str, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    pkg = mod if MODULES[mod][1] else mod.rpartition(".")[0]
    parts = pkg.split(".")[: len(pkg.split(".")) - (node.level - 1)]
    return ".".join(parts + ([node.module] if node.module else []))


def imports(mod: str):
    """``(imported module, line, names imported from it or None, alias bindings)`` of ``mod``."""
    for node in ast.walk(TREES[mod]):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "pembjax":
                    yield (
                        _resolve(a.name),
                        node.lineno,
                        None,
                        {(a.asname or a.name.split(".")[0]): (a.name if a.asname else "pembjax")},
                    )
        elif isinstance(node, ast.ImportFrom):
            base = _base(mod, node)
            if base.split(".")[0] != "pembjax":
                continue
            for a in node.names:
                full = f"{base}.{a.name}"
                if full in MODULES:  # a module (from pembjax.scenes import trapdoor as T)
                    yield full, node.lineno, None, {a.asname or a.name: full}
                else:  # a name defined in the module base
                    yield _resolve(base), node.lineno, a.name, {}


def edges() -> dict:
    out = {}
    for m in MODULES:
        out[m] = sorted({t for t, *_ in imports(m) if t and t != m})
    return out


def parent(mod: str) -> str:
    """The package that holds ``mod``: ``pembjax.arching`` for ``pembjax.arching.grid``; for a package's
    ``__init__`` (dotted name = the package) the package above it (``pembjax`` for ``pembjax.arching``)."""
    return mod.rpartition(".")[0]


def package_edges() -> dict:
    """``edges()`` restricted to imports between two modules of the same package, neither of them the
    package's own ``__init__`` (which :func:`parent` puts in the package above). What an import reaches,
    as :func:`imports` resolves it:
    ``from pembjax.arching import model`` (a submodule) is the edge to ``pembjax.arching.model``;
    ``from pembjax.arching import evaluate`` (a name) is the edge to the ``__init__`` ``pembjax.arching``,
    whose parent is ``pembjax``, so it is not an edge inside ``pembjax.arching`` (the ``__init__``'s
    re-exports are no cycle). A subpackage's ``__init__`` is a module of the package above it, like a
    sibling module (``pembjax.scenes.trapdoor`` in ``pembjax.scenes``)."""
    return {m: [t for t in ts if parent(t) == parent(m)] for m, ts in edges().items()}


def import_cycles() -> list:
    """Every elementary cycle of :func:`package_edges`, each as ``[a, b, ..., a]`` starting at its smallest
    module (so each cycle is listed once), sorted."""
    graph = package_edges()
    found = []
    for start in sorted(graph):
        # cycles through ``start`` whose other modules all sort after it: each cycle once
        stack = [(start, [start])]
        while stack:
            node, path = stack.pop()
            for t in graph.get(node, ()):
                if t == start:
                    found.append(path + [start])
                elif t > start and t not in path:
                    stack.append((t, path + [t]))
    return sorted(found)


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _attr_chain(node):
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        return [node.id] + parts[::-1]
    return None


def private_uses(mod: str) -> list:
    found, aliases = [], {}
    for target, line, name, binding in imports(mod):
        aliases.update(binding)
        if name is not None and _private(name) and target != mod:
            found.append(f"{mod}:{line}: from {target} import {name}")
    for node in ast.walk(TREES[mod]):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            chain = _attr_chain(node)
            if not chain or chain[0] not in aliases:
                continue
            owner = ".".join([aliases[chain[0]]] + chain[1:-1])
            # the longest module prefix of the chain: x._y with x a pembjax module
            if owner in MODULES and owner != mod:
                found.append(f"{mod}:{node.lineno}: {'.'.join(chain)} ({owner}.{node.attr})")
    return sorted(set(found))


# ------------------------------------------------------------------ the assertions


def test_every_module_has_a_layer():
    assert [m for m in MODULES if not is_cli(m) and layer(m) is None] == []


def test_layers_only_import_downwards():
    bad = [
        f"{m} ({LAYER_NAMES[layer(m)]}) imports {t} ({LAYER_NAMES[layer(t)]})"
        for m, ts in edges().items()
        for t in ts
        if layer(t) > layer(m)
    ]
    assert bad == [], "\n".join(bad)


def test_library_code_imports_no_cli_module():
    bad = [f"{m} imports the CLI module {t}" for m, ts in edges().items() if not is_cli(m) for t in ts if is_cli(t)]
    assert bad == [], "\n".join(bad)


def test_no_module_uses_another_modules_private_names():
    bad = [u for m in MODULES for u in private_uses(m)]
    assert bad == [], "\n".join(bad)


def test_every_module_is_under_450_lines():
    long = {m: n for m, (p, _) in MODULES.items() if (n := len(p.read_text().splitlines())) >= MAX_LINES}
    assert long == {}, long


def test_no_import_cycle_inside_a_package():
    cycles = [" -> ".join(c) for c in import_cycles()]
    assert cycles == [], "import cycles inside a package:\n" + "\n".join(cycles)


# ------------------------------------------------------------------ the checker itself


def test_the_checker_sees_what_it_must(tmp_path, monkeypatch):
    # a fake module tree: an upward import, a CLI import, a private name both ways; each must be reported
    src = {
        "pembjax.dem.bad": (
            "from pembjax.scenes import trapdoor as T\nfrom pembjax.cli_common import x\n"
            "from pembjax.store import _hidden\nT._build()\n"
        )
    }
    for m, text in src.items():
        monkeypatch.setitem(MODULES, m, (tmp_path / "bad.py", False))
        monkeypatch.setitem(TREES, m, ast.parse(text))
    e = edges()["pembjax.dem.bad"]
    assert "pembjax.scenes.trapdoor" in e and "pembjax.cli_common" in e and is_cli("pembjax.cli_common")
    assert layer("pembjax.scenes.trapdoor") > layer("pembjax.dem.bad")
    uses = private_uses("pembjax.dem.bad")
    assert any("from pembjax.store import _hidden" in u for u in uses)
    assert any("T._build" in u and "pembjax.scenes.trapdoor._build" in u for u in uses)
    assert is_cli("pembjax.scenes.demo") and is_cli("pembjax.__main__") and not is_cli("pembjax.scenes.biaxial")


def test_the_cycle_check_sees_what_it_must(tmp_path, monkeypatch):
    # a fake package: a -> b -> c -> a through a submodule import, a relative one, a name import and a lazy
    # one (a cycle), d <-> e (a cycle), and the __init__ re-exporting a and d that a and d import names from
    # (no cycle); pembjax.arching.model is in another package (no edge)
    src = {
        "pembjax.fake": ("from pembjax.fake.a import f\nfrom pembjax.fake import d\n", True),
        "pembjax.fake.a": ("from pembjax.fake import b, g\nfrom pembjax.arching import model\n", False),
        "pembjax.fake.b": ("from .c import h\n", False),
        "pembjax.fake.c": ("def h():\n    import pembjax.fake.a\n", False),
        "pembjax.fake.d": ("from pembjax.fake import f\nfrom pembjax.fake.e import x\n", False),
        "pembjax.fake.e": ("from pembjax.fake import d as D\n", False),
    }
    for m, (text, is_pkg) in src.items():
        monkeypatch.setitem(MODULES, m, (tmp_path / f"{m}.py", is_pkg))
        monkeypatch.setitem(TREES, m, ast.parse(text))
    e = edges()
    assert "pembjax.fake" in e["pembjax.fake.a"] and "pembjax.fake.b" in e["pembjax.fake.a"]
    assert "pembjax.fake.a" in e["pembjax.fake"] and "pembjax.fake" in e["pembjax.fake.d"]
    fake = [c for c in import_cycles() if c[0].startswith("pembjax.fake")]
    assert fake == [
        ["pembjax.fake.a", "pembjax.fake.b", "pembjax.fake.c", "pembjax.fake.a"],
        ["pembjax.fake.d", "pembjax.fake.e", "pembjax.fake.d"],
    ], fake


# ------------------------------------------------------------------ the graph between packages


def package(mod: str) -> str:
    """``pembjax.<first part>`` (CLI modules collapsed into ``cli``)."""
    if is_cli(mod):
        return "cli"
    parts = mod.split(".")
    return ".".join(parts[:2])


def package_graph() -> str:
    counts = collections.Counter()
    for m, ts in edges().items():
        for t in ts:
            if package(m) != package(t):
                counts[package(m), package(t)] += 1
    pkgs = sorted({package(m) for m in MODULES}, key=lambda p: (CLI_LAYER if p == "cli" else layer(p), p))
    lines = [
        "import graph between packages ([layer] package -> imported packages (number of module-to-module "
        "imports); CLI modules collapsed into 'cli'):"
    ]
    for p in pkgs:
        lay = CLI_LAYER if p == "cli" else layer(p)
        deps = sorted((t for s, t in counts if s == p), key=lambda t: (CLI_LAYER if t == "cli" else layer(t), t))
        lines.append(
            f"  [{lay} {LAYER_NAMES[lay]:<11}] {p:<20} -> "
            + (", ".join(f"{t.removeprefix('pembjax.')} ({counts[p, t]})" for t in deps) or "-")
        )
    return "\n".join(lines)


def test_print_the_package_graph(capsys):
    text = package_graph()
    with capsys.disabled():
        print("\n" + text)
    assert "pembjax.dem" in text and "cli" in text


if __name__ == "__main__":
    print(package_graph())
    for name, fn in (
        ("layers", test_layers_only_import_downwards),
        ("cli", test_library_code_imports_no_cli_module),
        ("private", test_no_module_uses_another_modules_private_names),
        ("lines", test_every_module_is_under_450_lines),
        ("cycles", test_no_import_cycle_inside_a_package),
    ):
        try:
            fn()
            print(f"{name}: ok")
        except AssertionError as e:
            print(f"{name}: FAILS\n{e}")
