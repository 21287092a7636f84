"""Every shell command of README.md and of the documentation pages (docs/**/*.md) runs or is checked here.

The convention: the line just above each ```bash fence is one marker comment (invisible on GitHub and on
the site) that says how the block's commands are checked; a bash block without one fails the test.

``<!-- ci: run -->``
    every command of the block runs as written.
``<!-- ci: run OPTIONS -->``
    every command runs with OPTIONS appended to each ``pembjax`` command: small settings. argparse keeps
    an option's last value, so OPTIONS override the documented values; the documented command is also
    parsed as written, so its options must exist.
``<!-- ci: help -->``
    genuinely long (the main job, the test suite, a cluster, a full grid): not run. A ``pembjax``
    command is parsed by pembjax's own parser (the command and every option must exist, every value
    must parse); another program must accept ``--help`` and list each of the command's options in it
    (``taskset -c ...`` and ``nice -n ...`` prefixes are dropped, ``. FILE`` is a shell builtin); the
    extras of ``pip install -e ".[a,b]"`` must exist in pyproject.toml.
``<!-- ci: see PAGE -->``
    each command is, verbatim, a command of a bash block of PAGE (a repository path), which checks it
    its own way: the README's task sections and their guides.

One command per line (a trailing ``# comment`` is not part of it); ``&&`` chains are split. The commands
of a page run in the page's order in one temporary folder, in which ``benchmarks`` links to the
repository's (the documented inputs under ``benchmarks/results/`` resolve); all pages share one JAX
compilation cache, so a program compiled by one command is reused by the next. ``python`` is this
interpreter and ``pembjax`` the console script beside it.
"""

import os
import pathlib
import re
import shlex
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md"] + sorted((ROOT / "docs").rglob("*.md"))
FENCE = re.compile(r"^```(\S*)\s*$")
MARKER = re.compile(r"^<!-- ci: (run|help|see)(?: (.*?))? -->$")


def rel(path):
    return path.relative_to(ROOT).as_posix()


def blocks(path):
    """The bash blocks of a page: [(first line number, marker (kind, argument) or None, [command lines])]."""
    lines = path.read_text().splitlines()
    out, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m or not m.group(1):
            i += 1
            continue
        j = next(k for k in range(i + 1, len(lines)) if lines[k].startswith("```"))
        if m.group(1) == "bash":
            mk = MARKER.match(lines[i - 1]) if i else None
            out.append(
                (
                    i + 1,
                    (mk.group(1), mk.group(2) or "") if mk else None,
                    [ln for ln in lines[i + 1 : j] if ln.strip() and not ln.lstrip().startswith("#")],
                )
            )
        i = j + 1
    return out


def commands(line):
    """The commands of one line: shell words without the comment, split at ``&&``."""
    words = shlex.split(line, comments=True)
    cmds, cur = [], []
    for w in words:
        if w == "&&":
            cmds.append(cur)
            cur = []
        else:
            cur.append(w)
    return [c for c in cmds + [cur] if c]


def page_commands(path, kinds=("run", "help")):
    return {shlex.join(c) for _, mk, body in blocks(path) if mk and mk[0] in kinds for ln in body for c in commands(ln)}


PAGES_WITH_COMMANDS = [p for p in PAGES if blocks(p)]


def test_every_bash_block_has_a_marker_and_the_guides_are_covered():
    missing = [f"{rel(p)}:{n}" for p in PAGES for n, mk, _ in blocks(p) if mk is None]
    assert not missing, f"bash blocks without a '<!-- ci: ... -->' marker on the line above: {missing}"
    assert {
        "README.md",
        "docs/guides/calibrate.md",
        "docs/guides/pse-case.md",
        "docs/guides/arching-fit.md",
        "docs/guides/sweeps.md",
        "docs/guides/cluster.md",
    } <= {rel(p) for p in PAGES_WITH_COMMANDS}
    ran = [c for p in PAGES for c in page_commands(p, ("run",))]
    assert len(ran) >= 6
    assert {"calibrate", "trapdoor", "arching-fit", "arching-sweep", "demo"} <= {shlex.split(c)[1] for c in ran}
    # the README's install and test commands are its first block, checked here (the main job is run
    # by the tests of tests/test_reproduce.py, the test suite by CI itself)
    first = blocks(ROOT / "README.md")[0]
    assert first[1] == ("help", "") and first[0] <= 3


def _pembjax_parse(argv):
    """Parse a pembjax command line with pembjax's own parser; an error message or None."""
    import contextlib
    import io

    from pembjax.cli import build_parser

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            args = build_parser().parse_args(argv)
    except SystemExit as e:
        return f"exit {e.code}: {err.getvalue().strip()[-600:]}"
    return None if getattr(args, "func", None) else "no command"


def _program(word):
    """How to start a documented program: this interpreter for python, pip as its module, a console
    script of this environment (pembjax, dask, mkdocs) from beside it, anything else from PATH."""
    if word in ("python", "python3"):
        return [sys.executable]
    if word == "pip":
        return [sys.executable, "-m", "pip"]
    beside = pathlib.Path(sys.executable).with_name(word)
    if beside.exists():
        return [str(beside)]
    if word == "pembjax":
        return [sys.executable, "-m", "pembjax"]
    found = shutil.which(word)
    return [found] if found else None


def _check_help(cmd, cwd, env):
    """A command that is not run: the problem with it, or None."""
    if cmd[0] == "pembjax":
        return _pembjax_parse(cmd[1:])
    while cmd and cmd[0] in ("taskset", "nice") and len(cmd) > 2:  # taskset -c CORES ..., nice -n N ...
        cmd = cmd[3:]
    if cmd[0] in (".", "source"):
        return None
    prog = _program(cmd[0])
    if prog is None:
        return f"{cmd[0]}: no such program"
    words = cmd[1:]
    lead = []
    if cmd[0].startswith("python") and words[:1] == ["-m"]:
        lead, words = words[:2], words[2:]
    k = next((i for i, w in enumerate(words) if w.startswith("-")), len(words))
    r = subprocess.run(
        prog + lead + words[:k] + ["--help"], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )
    if r.returncode != 0:
        return f"--help exited with {r.returncode}: {r.stderr[-600:]}"
    text = r.stdout + r.stderr
    for w in words[k:]:
        if w.startswith("-") and not re.fullmatch(r"-[\d.e+-]+", w):
            opt = w.split("=")[0]
            if not re.search(r"(?<![\w-])" + re.escape(opt) + r"(?![\w-])", text):
                return f"option {opt} is not in the --help of {' '.join(cmd[: k + 1])}"
    extras = re.findall(r"\.\[([\w,-]+)\]", " ".join(cmd))
    if extras:
        declared = set(
            re.findall(
                r"^(\S+) = \[",
                (ROOT / "pyproject.toml").read_text().split("[project.optional-dependencies]")[1].split("\n[")[0],
                re.M,
            )
        )
        bad = {e for group in extras for e in group.split(",")} - declared
        if bad:
            return f"extras {sorted(bad)} are not declared in pyproject.toml"
    return None


@pytest.fixture(scope="module")
def jax_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("jax-cache")


@pytest.mark.parametrize("page", PAGES_WITH_COMMANDS, ids=rel)
def test_documented_commands(page, tmp_path, jax_cache):
    (tmp_path / "benchmarks").symlink_to(ROOT / "benchmarks")
    env = dict(
        os.environ,
        MPLBACKEND="Agg",
        JAX_COMPILATION_CACHE_DIR=str(jax_cache),
        JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
    )
    env.pop("PEMBJAX_CI_SMALL", None)
    problems = []
    for n, mk, body in blocks(page):
        kind, arg = mk
        where = f"{rel(page)}:{n}"
        if kind == "see":
            target = ROOT / arg
            assert target.exists(), f"{where}: ci: see {arg}: no such page"
            theirs = page_commands(target)
            problems += [
                f"{where}: {shlex.join(c)!r} is not a command of {arg}"
                for ln in body
                for c in commands(ln)
                if shlex.join(c) not in theirs
            ]
            continue
        for ln in body:
            for cmd in commands(ln):
                if kind == "help":
                    p = _check_help(cmd, tmp_path, env)
                    if p:
                        problems.append(f"{where}: {shlex.join(cmd)}: {p}")
                    continue
                if cmd[0] == "pembjax":
                    p = _pembjax_parse(cmd[1:])
                    if p:
                        problems.append(f"{where}: {shlex.join(cmd)} as documented: {p}")
                        continue
                    cmd = cmd + shlex.split(arg)
                prog = _program(cmd[0])
                assert prog, f"{where}: {cmd[0]}: no such program"
                r = subprocess.run(prog + cmd[1:], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
                if r.returncode != 0:
                    problems.append(f"{where}: {shlex.join(cmd)} exited with {r.returncode}:\n{r.stderr[-2000:]}")
    assert not problems, "\n".join(problems)
