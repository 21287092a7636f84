"""A file where a folder must go, a folder where a file must go, a folder that cannot be written: refused
before the first expensive step, in one line naming the option and the path (issue 35, class 2).

The whole planned output tree of a command is walked first (:func:`pembjax.cli_common.check_output_tree`):
trapdoor-grid's ``<out>/cases/<case>/checkpoint/`` and the files beside ``cases/``, reproduce's
``<out>/stages/`` (``lifts``, the checkpoint folders, the stage files), trapdoor's ``--out`` and
``--checkpoint-dir``, biaxial's, arching-sweep's and calibrate's ``--out``. Each command's expensive
entry point is replaced by one that fails the test if it is reached.
"""

import os

import pytest

from pembjax import cli
from pembjax.cli_common import check_output_tree
from pembjax.errors import UsageError

GRID_CASE = os.path.join("cases", "s320_b100_h400mm")  # the case of trapdoor-grid's defaults


def _main(argv, capsys):
    try:
        rc = cli.main(argv)
    except SystemExit as e:
        rc = e.code
    out = capsys.readouterr()
    return rc, out.out, out.err


def _refused(rc, out, err, command, option, path, what):
    assert rc == 2, (rc, err)
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"pembjax {command}: error: {option}"), err
    assert str(path) in lines[0] and what in lines[0], (path, what, lines[0])
    assert out == ""


def _reached(*a, **k):
    raise AssertionError("the expensive step was reached")


@pytest.fixture
def no_work(monkeypatch):
    import pembjax.calibrate.production as P
    import pembjax.scenes.biaxial as B
    import pembjax.scenes.trapdoor as T
    from pembjax.arching import sweep
    from pembjax.scenes.reproduce import cli as reproduce_cli
    from pembjax.scenes.trapdoor import grid as G

    monkeypatch.setattr(B, "biaxial_sample", _reached)
    monkeypatch.setattr(T, "trapdoor_test", _reached)
    monkeypatch.setattr(G, "run_grid", _reached)
    monkeypatch.setattr(reproduce_cli, "run", _reached)
    monkeypatch.setattr(P, "calibrate_production", _reached)
    monkeypatch.setattr(sweep, "fig13_sweep", _reached)


def _make(root, rel, kind):
    """Put a file ('file') or a folder ('dir') at root/rel."""
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    if kind == "dir":
        p.mkdir()
    else:
        p.write_text("x")
    return p


FILE_NOT_FOLDER, FOLDER_NOT_FILE = "is a file, a folder must go there", "is a folder, a file must go there"


# ------------------------------------------------------------------ the checker itself


def test_check_output_tree_walks_every_planned_path(tmp_path):
    _make(tmp_path, "a/b", "file")
    with pytest.raises(UsageError, match=f"^--x: {tmp_path / 'a' / 'b'} {FILE_NOT_FOLDER}$"):
        check_output_tree("--x", tmp_path, folders=["a/b/c"])
    with pytest.raises(UsageError, match=f"^--x: {tmp_path / 'a' / 'b'} {FILE_NOT_FOLDER}$"):
        check_output_tree("--x", tmp_path, files=["a/b/c.json"])  # a file's folders too
    _make(tmp_path, "d/e.json", "dir")
    with pytest.raises(UsageError, match=f"^--x: {tmp_path / 'd' / 'e.json'} {FOLDER_NOT_FILE}$"):
        check_output_tree("--x", tmp_path, files=["d/e.json"])
    # a sound plan passes and creates nothing below the root
    assert check_output_tree("--x", tmp_path / "new", folders=["f/g"], files=["f/g/h.npz", "i.csv"]) == str(
        tmp_path / "new"
    )
    assert os.listdir(tmp_path / "new") == []


def test_check_output_tree_without_create_makes_nothing(tmp_path):
    check_output_tree("--x", tmp_path / "n" / "m", folders=["a"], files=["b"], create=False)
    assert not os.path.exists(tmp_path / "n")
    with pytest.raises(UsageError, match="--x: .*is not a folder"):
        check_output_tree("--x", tmp_path / "n", create=False, must_exist=True)
    _make(tmp_path, "f", "file")
    with pytest.raises(UsageError, match="--x must be a folder"):
        check_output_tree("--x", tmp_path / "f", create=False)
    with pytest.raises(UsageError, match="--x: cannot create the folder"):
        check_output_tree("--x", tmp_path / "f" / "sub", create=False)


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes into a read-only folder")
def test_check_output_tree_refuses_a_folder_that_cannot_be_written(tmp_path):
    d = _make(tmp_path, "ro", "dir")
    d.chmod(0o500)
    try:
        with pytest.raises(UsageError, match=f"--x: {d} cannot be written"):
            check_output_tree("--x", tmp_path, folders=["ro/sub"])
    finally:
        d.chmod(0o700)


def test_check_output_tree_refuses_a_read_only_file_system(tmp_path):
    if not os.path.isdir("/sys") or os.access("/sys", os.W_OK) and _writable("/sys"):
        pytest.skip("no read-only /sys here")
    with pytest.raises(UsageError, match="--x: cannot create the folder '/sys/pembjax-out'"):
        check_output_tree("--x", "/sys/pembjax-out", create=False)


def _writable(folder):
    try:
        check_output_tree("--x", folder, create=False)
    except UsageError:
        return False
    return True


# ------------------------------------------------------------------ trapdoor-grid

GRID_PROBES = [
    ("cases", "file", FILE_NOT_FOLDER),
    (GRID_CASE, "file", FILE_NOT_FOLDER),
    (os.path.join(GRID_CASE, "checkpoint"), "file", FILE_NOT_FOLDER),
    (os.path.join(GRID_CASE, "checkpoint", "case.json"), "dir", FOLDER_NOT_FILE),
    (os.path.join(GRID_CASE, "summary.json"), "dir", FOLDER_NOT_FILE),
    (os.path.join(GRID_CASE, "result.npz"), "dir", FOLDER_NOT_FILE),
    ("lifts", "file", FILE_NOT_FOLDER),
    ("trapdoor_grid.csv", "dir", FOLDER_NOT_FILE),
    ("trapdoor_grid_table.csv", "dir", FOLDER_NOT_FILE),
    ("trapdoor_grid.json", "dir", FOLDER_NOT_FILE),
    ("trapdoor_grid_efficacy.png", "dir", FOLDER_NOT_FILE),
]


@pytest.mark.parametrize("rel, kind, what", GRID_PROBES)
def test_grid_tree_is_checked_before_any_case(rel, kind, what, tmp_path, capsys, no_work):
    out = tmp_path / "out"
    bad = _make(out, rel, kind)
    before = sorted(os.walk(out))
    rc, o, err = _main(["trapdoor-grid", "--out", str(out)], capsys)
    _refused(rc, o, err, "trapdoor-grid", "--out", bad, what)
    assert sorted(os.walk(out)) == before  # nothing made in --out


def test_grid_seed_files_are_checked_with_several_seeds(tmp_path, capsys, no_work):
    out = tmp_path / "out"
    bad = _make(out, "trapdoor_grid_seeds.csv", "dir")
    rc, o, err = _main(["trapdoor-grid", "--out", str(out), "--seed", "0,1"], capsys)
    _refused(rc, o, err, "trapdoor-grid", "--out", bad, FOLDER_NOT_FILE)


def test_grid_report_checks_the_files_it_writes(tmp_path, capsys, no_work):
    out = tmp_path / "out"
    bad = _make(out, "trapdoor_grid.json", "dir")
    rc, o, err = _main(["trapdoor-grid", "--report", "--out", str(out)], capsys)
    _refused(rc, o, err, "trapdoor-grid", "--out", bad, FOLDER_NOT_FILE)


# ------------------------------------------------------------------ reproduce


def _reproduce_tree(out):
    from pembjax.scenes.reproduce.pipeline import planned_tree

    return planned_tree(str(out), "tiny")


def _reproduce_probes():
    folders, files = _reproduce_tree("OUT")
    case = next(f for f in folders if f.startswith("trapdoor_"))
    checkpoint = next(f for f in folders if f.endswith(".checkpoint"))
    return [
        ("stages", "file", FILE_NOT_FOLDER),
        (os.path.join("stages", "lifts"), "file", FILE_NOT_FOLDER),
        (checkpoint, "file", FILE_NOT_FOLDER),
        (case, "file", FILE_NOT_FOLDER),
        (os.path.join("stages", "fit.json"), "dir", FOLDER_NOT_FILE),
        (os.path.join("stages", "biaxial_sample.npz"), "dir", FOLDER_NOT_FILE),
        (os.path.join(case, "trapdoor_result.npz"), "dir", FOLDER_NOT_FILE),
        ("report.md", "dir", FOLDER_NOT_FILE),
        ("biaxial_curves.csv", "dir", FOLDER_NOT_FILE),
    ]


@pytest.mark.parametrize("rel, kind, what", _reproduce_probes())
def test_reproduce_tree_is_checked_before_any_stage(rel, kind, what, tmp_path, capsys, no_work):
    out = tmp_path / "out"
    bad = _make(out, rel, kind)
    rc, o, err = _main(["reproduce", "--scale", "tiny", "--out", str(out)], capsys)
    _refused(rc, o, err, "reproduce", "--out", bad, what)


def test_reproduce_plan_covers_every_stage_file(tmp_path):
    from pembjax.scenes.reproduce.config import make_config
    from pembjax.scenes.reproduce.pipeline import registry, stage_path

    folders, files = _reproduce_tree(tmp_path)
    for name in registry(make_config("tiny")):
        assert os.path.relpath(stage_path(str(tmp_path), name), tmp_path) in files
    assert "stages" in folders and os.path.join("stages", "lifts") in folders


# ------------------------------------------------------------------ trapdoor, biaxial, arching-sweep, calibrate


def test_trapdoor_out_and_checkpoint_dir_are_checked_before_either_is_made(tmp_path, capsys, no_work):
    out = tmp_path / "out"
    bad = _make(tmp_path, "ck", "file")
    rc, o, err = _main(["trapdoor", "--out", str(out), "--checkpoint-dir", str(bad)], capsys)
    _refused(rc, o, err, "trapdoor", "--checkpoint-dir", bad, "must be a folder")
    assert not out.exists()  # --out was not made either
    bad = _make(tmp_path, os.path.join("ck2", "case.json"), "dir")
    rc, o, err = _main(["trapdoor", "--out", str(out), "--checkpoint-dir", str(tmp_path / "ck2")], capsys)
    _refused(rc, o, err, "trapdoor", "--checkpoint-dir", bad, FOLDER_NOT_FILE)
    assert not out.exists()
    bad = _make(out, "trapdoor_summary.json", "dir")
    rc, o, err = _main(["trapdoor", "--out", str(out)], capsys)
    _refused(rc, o, err, "trapdoor", "--out", bad, FOLDER_NOT_FILE)


@pytest.mark.parametrize(
    "command, extra, rel, kind",
    [
        ("biaxial", [], "biaxial_summary.json", "dir"),
        ("biaxial", [], "biaxial_mohr.png", "dir"),
        ("arching-sweep", [], "arching_sweep.csv", "dir"),
        ("calibrate", ["TARGET"], "runs", "file"),
        ("calibrate", ["TARGET"], "result.json", "dir"),
    ],
)
def test_other_commands_check_their_out_tree(command, extra, rel, kind, tmp_path, capsys, no_work):
    target = tmp_path / "target.csv"
    target.write_text("sigma3,axial_strain,q\n20000,0,0\n20000,0.01,15000\n40000,0,0\n40000,0.01,30000\n")
    out = tmp_path / "out"
    bad = _make(out, rel, kind)
    argv = [str(target) if a == "TARGET" else a for a in extra]
    rc, o, err = _main(
        [command] + argv + ["--out", str(out), "--cache", str(tmp_path / "cache")]
        if command == "calibrate"
        else [command, "--out", str(out)],
        capsys,
    )
    _refused(rc, o, err, command, "--out", bad, FILE_NOT_FOLDER if kind == "file" else FOLDER_NOT_FILE)
