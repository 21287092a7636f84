"""Every command refuses bad input before any work: one line naming the option and its range, exit 2.

Most probes run in-process through the entry point :func:`pembjax.cli.main` (it turns a
:class:`pembjax.errors.UsageError` into ``pembjax <command>: error: ...`` and status 2); a handful run
as real subprocesses (``python -m pembjax``) to check the exit status and stderr a user sees, Ctrl-C
and the float32 policy. "No work started" is checked by what is absent: the ``--out`` folder was not
created and nothing was printed on stdout (no header, no progress line).
"""

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from pembjax import atomic, cli
from pembjax.cli_common import InvalidValue, float_in, float_list, int_in, prepare_out, save_outputs
from pembjax.errors import UsageError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _sys_is_read_only():
    """/sys is mounted read-only on Linux, even for root (for whom a chmod-ed folder stays writable)."""
    if not os.path.isdir("/sys"):
        return False
    try:
        prepare_out("/sys")
    except UsageError:
        return True
    return False


def _main(argv, capsys):
    """(status, stdout, stderr) of pembjax.cli.main(argv); argparse's own errors exit through SystemExit."""
    try:
        rc = cli.main(argv)
    except SystemExit as e:
        rc = e.code
    out = capsys.readouterr()
    return rc, out.out, out.err


def _assert_refused(rc, out, err, command, option, tmp_path):
    assert rc == 2, (rc, err)
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith(f"pembjax {command}: error:")]
    assert len(errors) == 1, err
    assert option in errors[0], (option, errors[0])
    assert out == ""  # no header, no progress: no work started
    assert not os.path.exists(tmp_path / "out")  # nothing created in --out


DEMO = [
    (["--n", "0"], "--n"),
    (["--n", "-5"], "--n"),
    (["--time", "nan"], "--time"),
    (["--time", "0"], "--time"),
    (["--time", "inf"], "--time"),
    (["--width", "0"], "--width"),
    (["--width", "0.01"], "--width"),
    (["--chunk", "0"], "--chunk"),
    (["--seed", "-1"], "--seed"),
    (["--n", "abc"], "--n"),
]
BIAXIAL = [
    (["--size", "0"], "--size"),
    (["--size", "nan"], "--size"),
    (["--porosity", "1.5"], "--porosity"),
    (["--porosity", "0"], "--porosity"),
    (["--kn", "nan"], "--kn"),
    (["--kn", "1e12"], "--kn"),
    (["--ks", "-1"], "--ks"),
    (["--mu", "-0.1"], "--mu"),
    (["--wall-mu", "nan"], "--wall-mu"),
    (["--confining=-5"], "--confining"),
    (["--confining", ","], "--confining"),
    (["--confining", "20e3,abc"], "--confining"),
    (["--strain", "0"], "--strain"),
    (["--strain", "0.7"], "--strain"),
    (["--inertial", "0"], "--inertial"),
    (["--records", "0"], "--records"),
    (["--seed", "-1"], "--seed"),
]
CALIBRATE = [
    (["--strain", "-1"], "--strain"),
    (["--size", "-1"], "--size"),
    (["--size", "1e200"], "--size"),
    (["--seeds", "0"], "--seeds"),
    (["--init", "abc"], "--init"),
    (["--init", "1e7,1e7"], "--init"),
    (["--init", "1e7,1e7,-0.5"], "--init"),
    (["--init", "1e14,1e7,0.5"], "--init kn must be in"),
    (["--iters", "0"], "--iters"),
    (["--inertial-number", "0"], "--inertial-number"),
    (["--replicate-packings", "-1"], "--replicate-packings"),
    (["--target-samples", "0"], "--target-samples"),
    (["--target-samples", "nan"], "--target-samples"),
    (["--jobs", "0"], "--jobs"),
    (["--jobs", "9999"], "--jobs"),
    (["--dask-local", "0"], "--dask-local"),
    (["--jobs", "1", "--dask-local", "1"], "exclude each other"),
    (["--scheduler", " "], "--scheduler"),
    (["--restarts", "-1"], "--restarts"),
    (["--seeds", "1", "--replicate-packings", "1"], "--seeds"),
    (["--fix", "kn=abc"], "--fix"),
    (["--fix", "kn=1e7,kn=2e7"], "--fix kn is given twice"),
    (["--fix", "xx=1"], "--fix"),
    (["--fix", "kn=1e7,ks=1e7,mu=0.5"], "--fix every parameter"),
    (["--fix", "kn=1e15"], "--fix kn must be in"),
    (["--fix", "mu=nan"], "--fix"),
    (["--phi", "95"], "--phi"),
    (["--phi", "24"], "give one target"),
    (["--phi-sd", "1"], "--phi-sd needs --phi"),
    (["--truth", "1e7,1e7,0.5"], "--truth needs --write-in-silico"),
    (["--quantities", "phi"], "--quantities needs"),
    (["--unload-reload"], "--unload-reload needs"),
    (["--confining", "20000,abc"], "--confining"),
    (["--confining", "1e300"], "--confining"),
    (["--confining", "20000,20000"], "--confining must not repeat"),
    (["--strain", "0.002"], "--strain 0.002 leaves fewer than 2"),
]
CALIBRATE_GRADIENT = [
    (["--strain", "-1"], "--strain"),
    (["--size", "-1"], "--size"),
    (["--size", "1e200"], "--size"),
    (["--seeds", "0"], "--seeds"),
    (["--init", "abc"], "--init"),
    (["--iters", "0"], "--iters"),
    (["--init", "1e14,1e7,0.5"], "--init kn must be in"),
    (["--init", "2e7,1e7,50"], "--init mu must be in"),
    (["--records", "1"], "--records"),
    (["--inertial-number", "0"], "--inertial-number"),
    (["--phi", "95"], "--phi"),
    (["--consolidation", "-1"], "--consolidation"),
    (["--shrinkage", "1.5"], "--shrinkage"),
    (["--shrinkage", "nan"], "--shrinkage"),
    (["--jacobian", "first", "--method", "adam"], "--jacobian"),
    (["--replicates", "a.csv,b.csv"], "--replicates"),
    (["--replicates", "a.csv,,b.csv"], "--replicates"),
    (["--replicates", "a.csv,b.csv,c.csv"], "--replicates"),
    (["--peak-window", "0.02"], "--peak-window"),
    (["--peak-window", "nan"], "--peak-window"),
    (["--devices", "0"], "--devices"),
    (["--devices", "999"], "--devices"),
]
TRAPDOOR = [
    (["--delta", "10"], "--delta"),
    (["--delta", "nan"], "--delta"),
    (["--records", "0"], "--records"),
    (["--seed", "-1"], "--seed"),
    (["--checkpoint-every", "0"], "--checkpoint-every"),
    (["--stages", "0"], "--stages"),
    (["--inertial-number", "0.5"], "--inertial-number"),
    (["--speed", "0"], "--speed"),
    (["--phi", "95"], "--phi"),
    (["--s", "nan"], "--s"),
    (["--sample-options", '{"foo": 1}'], "--sample-options"),
    (["--sample", "radius_expansion", "--sample-options", '{"stages": "x"}'], "--sample-options"),
    (["--sample-options", "[1]"], "--sample-options"),
    (["--sample-options", "{oops"], "--sample-options"),
    (["--s", "0.1", "--b", "0.2"], "b must be < s"),
    (["--s", "100", "--h", "100"], "GiB"),
]
GRID = [
    (["--s", "0.32,abc"], "--s"),
    (["--h", ","], "--h"),
    (["--h", "0.2,-1"], "--h"),
    (["--s", "0.32,0.32"], "--s"),
    (["--records", "0"], "--records"),
    (["--checkpoint-every", "0"], "--checkpoint-every"),
    (["--delta", "10"], "--delta"),
    (["--phi", "0"], "--phi"),
    (["--sample-options", '{"foo": 1}'], "--sample-options"),
    (["--seed", "0,-1"], "--seed"),
    (["--seed", "1,1"], "--seed"),
    (["--seed", "0,1.5"], "--seed"),
]
ARCHING = [
    (["--h", "1e305"], "--h"),
    (["--s", "nan"], "--s"),
    (["--gamma", "-1"], "--gamma"),
    (["--q", "nan"], "--q"),
    (["--phi", "31"], "phi must be in (0, 30)"),
    (["--phi=5e-324"], "--phi must be a finite number in [1e-06, 90) deg"),  # 0 rad once converted
    (["--k", "0", "--model", "terzaghi"], "--k"),
]
SWEEP = [
    (["--h", "0.05:1.2:0"], "--h"),
    (["--h", "1:2"], "--h"),
    (["--h", "0.1:nan:5"], "--h"),
    (["--h", ","], "--h"),
    (["--clear-spans", ","], "--clear-spans"),
    (["--clear-spans", "0.2,-1"], "--clear-spans"),
    (["--models", "inclined,foo"], "--models"),
    (["--models", ""], "--models"),
    (["--b", "0"], "--b"),
]
FIT_OPTIONS = [
    (["--init", "phi"], "--init"),
    (["--init", "phi=abc"], "--init"),
    (["--init", "foo=3"], "--init"),
    (["--init", "phi=0"], "--init"),
    (["--init", "phi=5e-324"], "--init phi"),
    (["--params", "phi,phi"], "--params"),
    (["--params", "K"], "--params"),
    (["--phi", "nan"], "--phi"),
    (["--gamma", "0"], "--gamma"),
]


@pytest.mark.parametrize(
    "command, argv, option",
    [("demo", a, o) for a, o in DEMO]
    + [("biaxial", a, o) for a, o in BIAXIAL]
    + [("trapdoor", a, o) for a, o in TRAPDOOR]
    + [("trapdoor-grid", a, o) for a, o in GRID],
)
def test_scene_options_are_refused_before_any_work(command, argv, option, tmp_path, capsys):
    rc, out, err = _main([command, "--out", str(tmp_path / "out")] + argv, capsys)
    _assert_refused(rc, out, err, command, option, tmp_path)


def _target(tmp_path):
    p = tmp_path / "target.csv"
    p.write_text("sigma3,axial_strain,q\n20000,0,0\n20000,0.01,15000\n40000,0,0\n40000,0.01,30000\n")
    return str(p)


@pytest.mark.parametrize("argv, option", CALIBRATE)
def test_calibrate_options_are_refused_before_any_work(argv, option, tmp_path, capsys):
    rc, out, err = _main(
        ["calibrate", _target(tmp_path), "--out", str(tmp_path / "out"), "--cache", str(tmp_path / "out" / "cache")]
        + argv,
        capsys,
    )
    _assert_refused(rc, out, err, "calibrate", option, tmp_path)


@pytest.mark.parametrize("argv, option", CALIBRATE_GRADIENT)
def test_calibrate_gradient_options_are_refused_before_any_work(argv, option, tmp_path, capsys):
    rc, out, err = _main(
        [
            "calibrate-gradient",
            _target(tmp_path),
            "--out",
            str(tmp_path / "out"),
            "--cache",
            str(tmp_path / "out" / "cache"),
        ]
        + argv,
        capsys,
    )
    _assert_refused(rc, out, err, "calibrate-gradient", option, tmp_path)


@pytest.mark.parametrize(
    "name, content, expect",
    [
        (None, None, "is a folder"),
        ("bin.csv", b"\x00\xff\xfe\x80", "not a text"),
        ("missing.csv", None, "no such file"),
        ("neg.csv", b"sigma3,axial_strain,q\n20000,-1,0\n20000,0.01,1\n", "neg.csv:2: column 'axial_strain'"),
        (  # a loop beyond the curves: refused before --out is made (it was found only after)
            "late.csv",
            b"sigma3,axial_strain,q,unload_at,unload_strain,unload_poisson\n"
            b"20000,0,0,0.05,0.001,0.4\n20000,0.01,9000,0.05,0.001,0.4\n",
            "must start inside the curves' strain range",
        ),
    ],
)
def test_calibrate_unusable_targets_are_named(name, content, expect, tmp_path, capsys):
    d = tmp_path / "t"
    d.mkdir()
    path = str(d if name is None else d / name)
    if content is not None:
        (d / name).write_bytes(content)
    rc, out, err = _main(["calibrate", path, "--out", str(tmp_path / "out")], capsys)
    _assert_refused(rc, out, err, "calibrate", expect, tmp_path)
    assert path in err
    # --write-in-silico into a folder is refused too
    rc, out, err = _main(["calibrate", str(d), "--write-in-silico", "--out", str(tmp_path / "out")], capsys)
    _assert_refused(rc, out, err, "calibrate", "is a folder", tmp_path)


def test_calibrate_target_tolerates_round_off_of_a_zero_strain(tmp_path):
    # in-silico targets record eps_a = -9e-17 at the start: that is zero, not a negative strain
    from pembjax.calibrate.target import load_target_csv

    p = tmp_path / "t.csv"
    p.write_text("sigma3,axial_strain,q\n20000,-9.1e-17,0\n20000,0.01,15000\n")
    assert load_target_csv(str(p)).confining.tolist() == [20000.0]


@pytest.mark.parametrize(
    "command, argv, option",
    [("arching", ["--s", "0.45", "--b", "0.1", "--h", "0.6"] + a, o) for a, o in ARCHING]
    + [("arching-sweep", ["--out", "OUT"] + a, o) for a, o in SWEEP],
)
def test_arching_options_are_refused(command, argv, option, tmp_path, capsys):
    argv = [str(tmp_path / "out") if a == "OUT" else a for a in argv]
    # later options win in argparse: put the probe last (it overrides --s/--b/--h given first)
    rc, out, err = _main([command] + argv, capsys)
    _assert_refused(rc, out, err, command, option, tmp_path)


def _good_efficacy_csv(path, bom=False):
    text = "s,b,h,E\n0.45,0.1,0.6,0.55\n0.55,0.1,0.6,0.5\n0.65,0.1,0.8,0.48\n"
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode())
    return str(path)


@pytest.mark.parametrize("argv, option", FIT_OPTIONS)
def test_arching_fit_options_are_refused(argv, option, tmp_path, capsys):
    rc, out, err = _main(["arching-fit", _good_efficacy_csv(tmp_path / "e.csv")] + argv, capsys)
    _assert_refused(rc, out, err, "arching-fit", option, tmp_path)


@pytest.mark.parametrize(
    "text, expect",
    [
        ("s,b,h,E\n0.45,0.1,0.6,5\n0.55,0.1,0.6,-3\n", ["line 2, column 'E'", "line 3, column 'E'", "[0, 1]"]),
        ("s,b,h,E\n0.45,0.1,0.6,nan\n0.55,0.1,,0.5\n", ["line 2, column 'E'", "finite", "line 3, column 'h'"]),
        ("s,b,h,E\n0.45,0.1,0.6\n0.55,0.1,0.6,0.5,7\n", ["line 2: 3 field(s)", "line 3: 5 field(s)"]),
        ("# comment\n\ns,b,h,E\n0.1,0.2,0.6,0.5\n", ["line 4, column 's'", "> b"]),
        ("s,b,h,E,E\n0.45,0.1,0.6,0.5,0.5\n", ["line 1: column(s) ['E']", "more than once"]),
        ("s,b,h\n0.45,0.1,0.6\n", ["missing column(s) ['E']"]),
        ("s,b,h,E\n", ["no data rows"]),
        ("s,b,h,E,sigma_E\n0.45,0.1,0.6,0.5,0\n", ["line 2, column 'sigma_E'", "> 0"]),
        ("s,b,h,E\n0.45,0.1,1e400,0.5\n", ["line 2, column 'h'"]),
    ],
)
def test_arching_fit_names_file_line_and_column_of_bad_values(text, expect, tmp_path, capsys):
    p = tmp_path / "data.csv"
    p.write_text(text)
    rc, out, err = _main(["arching-fit", str(p), "--json"], capsys)
    _assert_refused(rc, out, err, "arching-fit", str(p), tmp_path)
    for e in expect:
        assert e in err, (e, err)


def test_arching_fit_reads_a_utf8_bom_and_rejects_binary_and_folders(tmp_path, capsys):
    rc, out, err = _main(["arching-fit", _good_efficacy_csv(tmp_path / "bom.csv", bom=True), "--json"], capsys)
    d = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert rc == 0 and d["success"] and 0 < d["values"]["phi"] < 30 and math.isfinite(d["stderr"]["phi"])
    (tmp_path / "bin.csv").write_bytes(b"\x00\xff\x80s,b,h,E")
    for path, expect in ((tmp_path / "bin.csv", "not a text"), (tmp_path, "is a folder")):
        rc, out, err = _main(["arching-fit", str(path)], capsys)
        assert rc == 2 and expect in err and str(path) in err and "Traceback" not in err


def test_fit_refuses_repeated_parameters_and_stray_start_values():
    from pembjax.arching.fit import fit

    data = dict(s=np.array([0.45]), b=np.array([0.1]), h=np.array([0.6]), E=np.array([0.5]), sigma_E=None)
    with pytest.raises(ValueError, match="once"):
        fit(data, "inclined", ("phi", "phi"))
    with pytest.raises(ValueError, match="not fitted"):
        fit(data, "inclined", ("phi",), init={"phi": 0.4, "foo": 3.0})


# ------------------------------------------------------------------ output folders


def _out_cases(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    cases = [(str(f), "is a file"), (str(f / "sub"), "cannot create")]
    if _sys_is_read_only():
        cases.append(("/sys", "not writable"))
    return cases


@pytest.mark.parametrize(
    "command, extra",
    [
        ("demo", []),
        ("biaxial", []),
        ("trapdoor", []),
        ("trapdoor-grid", []),
        ("arching-sweep", []),
        ("reproduce", ["--scale", "tiny"]),
        ("calibrate", ["TARGET"]),
        ("calibrate", ["--phi", "24"]),
        ("calibrate-gradient", ["TARGET"]),
    ],
)
def test_unusable_out_folders_are_refused_before_any_work(command, extra, tmp_path, capsys):
    extra = [_target(tmp_path) if a == "TARGET" else a for a in extra]
    for out_path, expect in _out_cases(tmp_path):
        rc, out, err = _main([command] + extra + ["--out", out_path], capsys)
        assert rc == 2 and "Traceback" not in err and "--out" in err and expect in err, err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and out == "", (out, err)


def test_validators_messages():
    with pytest.raises(InvalidValue, match=r"\(0, 0.1\] m; got 'nan'"):
        float_in(0, 0.1, hi_open=False, unit="m")("nan")
    assert int_in(1)("3") == 3 and int_in(0)(2.0) == 2
    for bad in ("1.5", "x", True, 0):
        with pytest.raises(InvalidValue):
            int_in(1)(bad)
    assert float_list(float_in(0))("1, 2") == [1.0, 2.0]
    for bad in ("", ",", "1,,2", "1,inf"):
        with pytest.raises(InvalidValue):
            float_list(float_in(0))(bad)


def test_a_failed_final_write_goes_to_a_temp_folder(tmp_path, monkeypatch, capsys):
    # unit level: the writer fails in --out, succeeds in the temporary folder, and the message says where
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    calls = []

    def write(folder):
        calls.append(folder)
        if len(calls) == 1:
            raise PermissionError(13, "Permission denied")
        with open(os.path.join(folder, "r.json"), "w") as f:
            f.write("{}")
        return "ok"

    folder, value, written = save_outputs(str(tmp_path / "gone"), write, "demo")
    assert not written and value == "ok" and os.path.exists(os.path.join(folder, "r.json"))
    assert folder.startswith(str(tmp_path)) and folder in capsys.readouterr().err


def test_demo_keeps_its_result_when_out_vanishes_during_the_run(tmp_path, monkeypatch, capsys):
    # end to end: --out passes the probe, then becomes a file while the scene runs; the summary and
    # figure land in a temporary folder named on stderr, the status is 1, stdout is strict JSON
    import shutil

    from pembjax import dem

    out = tmp_path / "out"
    real_run = dem.run

    def run_then_break_out(*a, **k):
        res = real_run(*a, **k)
        shutil.rmtree(out)
        out.write_text("not a folder any more")
        return res

    monkeypatch.setattr(dem, "run", run_then_break_out)
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    rc, stdout, err = _main(
        ["demo", "--n", "12", "--time", "0.002", "--chunk", "50", "--json", "--out", str(out)], capsys
    )
    assert rc == 1 and "Traceback" not in err and "saved in" in err
    summary = json.loads(stdout, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    saved = os.path.dirname(summary["png"])
    assert saved in err and saved.startswith(str(tmp_path / "pembjax-demo-"))
    assert os.path.getsize(summary["png"]) > 1000
    with open(os.path.join(saved, "demo_summary.json")) as f:
        assert json.load(f)["n_particles"] == 12


# ------------------------------------------------------------------ JSON, interrupts, stored files


def test_json_writer_is_strict_and_atomic(tmp_path):
    obj = {"a": float("nan"), "b": [np.float64("inf"), np.float32(1.5)], "c": np.arange(2), "d": np.bool_(True)}
    text = atomic.dumps_json(obj)
    assert json.loads(text, parse_constant=lambda c: pytest.fail(c)) == {
        "a": None,
        "b": [None, 1.5],
        "c": [0, 1],
        "d": True,
    }
    atomic.write_json(str(tmp_path / "x.json"), obj)
    assert json.loads((tmp_path / "x.json").read_text()) == json.loads(text)
    assert os.listdir(tmp_path) == ["x.json"]


def test_cli_modules_write_json_only_through_the_strict_writer():
    # json.dump(s) writes NaN/Infinity (invalid JSON); every CLI module goes through pembjax.atomic instead
    for mod in (
        "scenes/demo.py",
        "scenes/biaxial_cli.py",
        "calibrate/cli.py",
        "calibrate/gradient_cli.py",
        "scenes/trapdoor/cli.py",
        "scenes/trapdoor/grid.py",
        "scenes/trapdoor/grid_tables.py",
        "scenes/reproduce/cli.py",
        "scenes/reproduce/report.py",
        "arching/cli.py",
    ):
        with open(os.path.join(ROOT, "pembjax", mod)) as f:
            src = f.read()
        assert "json.dump(" not in src and "print(json.dumps" not in src, mod


def test_ctrl_c_is_one_line_and_status_130(tmp_path, monkeypatch, capsys):
    from pembjax.arching import api
    from pembjax.scenes import trapdoor as T

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(api, "evaluate", interrupt)
    rc, out, err = _main(["arching", "--s", "0.45", "--b", "0.1", "--h", "0.6"], capsys)
    assert rc == 130 and "Traceback" not in err
    assert [ln for ln in err.splitlines() if ln.strip()] == [
        "pembjax arching: interrupted; nothing of this run was kept; run the command again to start over"
    ]
    monkeypatch.setattr(T, "trapdoor_test", interrupt)
    rc, out, err = _main(
        ["trapdoor-grid", "--s", "0.08", "--h", "0.06", "--b", "0.02", "--out", str(tmp_path / "g")], capsys
    )
    assert rc == 130 and err.strip().endswith("pembjax trapdoor-grid: interrupted; resume with the same command")
    # a single case resumes only from its --checkpoint-dir (the fact sits on the trapdoor subparser)
    for extra, how in (
        ([], "nothing of this run was kept"),
        (["--checkpoint-dir", str(tmp_path / "ck")], "resume with the same command"),
    ):
        rc, out, err = _main(
            ["trapdoor", "--s", "0.08", "--h", "0.06", "--b", "0.02", "--out", str(tmp_path / "t")] + extra, capsys
        )
        assert rc == 130 and err.strip().splitlines()[-1].startswith("pembjax trapdoor: interrupted; " + how), err


def test_corrupt_stored_files_are_named_not_tracebacks(tmp_path, capsys):
    from pembjax.scenes import trapdoor as T

    out = tmp_path / "grid"
    case = out / "cases" / T.case_name(0.08, 0.02, 0.06)
    case.mkdir(parents=True)
    for text in ("{", "[1, 2]", '{"s": 0.08}'):
        (case / "summary.json").write_text(text)
        rc, stdout, err = _main(
            ["trapdoor-grid", "--s", "0.08", "--h", "0.06", "--b", "0.02", "--report", "--out", str(out)], capsys
        )
        assert rc == 2 and "Traceback" not in err and str(case / "summary.json") in err
    # a damaged case.json of a checkpoint folder is named in a warning and written anew (pembjax.store)
    from pembjax.store import StoreWarning

    ck = tmp_path / "ck"
    ck.mkdir()
    (ck / "case.json").write_text("{not json")
    with pytest.warns(StoreWarning, match="case.json"):
        T.open_checkpoint_dir(str(ck), dict(s=0.1))
    assert json.loads((ck / "case.json").read_text())["case"] == {"s": 0.1}


def test_reproduce_stage_without_result_is_recomputed_and_report_keeps_full_argv(tmp_path, monkeypatch, capsys):
    from pembjax.scenes import reproduce as R

    (tmp_path / "stages").mkdir()
    cfg = {"x": 1}
    from pembjax.store import StoreWarning

    (tmp_path / "stages" / "fit.json").write_text(json.dumps({"config": cfg, "timing": {"wall_s": 1}}))
    with pytest.warns(StoreWarning, match="fit.json"):  # not a stage file of pembjax.store: redone
        assert R.load_stage(str(tmp_path), "fit", cfg) is None
    (tmp_path / "stages" / "fit.json").write_text("{broken")
    with pytest.warns(StoreWarning, match="fit.json"):
        assert R.load_stage(str(tmp_path), "fit", cfg) is None
    # the report's command is the whole command line, global options before the subcommand included
    seen = {}
    from pembjax.scenes.reproduce import cli as reproduce_cli

    monkeypatch.setattr(reproduce_cli, "run", lambda out, scale, **k: seen.update(k) or {})
    monkeypatch.setattr(reproduce_cli, "print_summary", lambda rep, out: None)
    monkeypatch.setattr("pembjax.runtime.cores.limit_cpus", lambda n: [0])
    assert cli.main(["--cpus", "1", "reproduce", "--scale", "tiny", "--out", str(tmp_path / "r")]) == 0
    assert R.command_line(seen["argv"]) == f"pembjax --cpus 1 reproduce --scale tiny --out {tmp_path / 'r'}"


def test_stage_fit_stores_only_expected_fit_failures(monkeypatch):
    from pembjax.scenes import reproduce as R

    trap = dict(s=0.16, b=0.05, h=0.2, efficacy=0.6, sigma_E=0.01, unit_weight=6.2e4)
    biax = dict(friction_angle_deg=22.0)
    cfg = dict(model_phi="origin", closed_form=True)

    def fail(exc):
        def f(*a, **k):
            raise exc

        return f

    monkeypatch.setattr(R.stages, "one_fit", fail(ValueError("phi out of range")))
    assert R.stage_fit(cfg, [trap], biax)["fits"]["phi"] == {"error": "phi out of range"}
    for exc in (MemoryError(), TypeError("bug"), KeyError("bug")):
        monkeypatch.setattr(R.stages, "one_fit", fail(exc))
        with pytest.raises(type(exc)):
            R.stage_fit(cfg, [trap], biax)


# ------------------------------------------------------------------ as a user runs it (subprocesses)


def _env():
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""), PYTHONUNBUFFERED="1")
    env.pop("PYTEST_XDIST_WORKER", None)
    return env


@pytest.mark.parametrize(
    "argv, option",
    [
        (["demo", "--n", "0"], "--n"),
        (["--float32", "biaxial"], "--float32"),
        (["arching-sweep", "--h", "0.05:1.2:0"], "--h"),
    ],
)
def test_subprocess_refusals(argv, option, tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "pembjax"] + argv + ["--out", str(tmp_path / "out")],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 2 and p.stdout == "" and "Traceback" not in p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("pembjax")]
    assert (
        len(lines) == 1
        and lines[0].startswith(f"pembjax {argv[0] if argv[0] != '--float32' else argv[1]}: error:")
        and option in lines[0]
    ), p.stderr
    assert not os.path.exists(tmp_path / "out")


def test_float32_policy(tmp_path):
    # the one command that runs in float32: arching --closed-form, E within 1e-6 of float64
    base = [sys.executable, "-m", "pembjax"]
    geo = ["arching", "--s", "0.45", "--b", "0.1", "--h", "0.6", "--closed-form", "--json"]
    p32 = subprocess.run(base + ["--float32"] + geo, env=_env(), capture_output=True, text=True, timeout=300)
    p64 = subprocess.run(base + geo, env=_env(), capture_output=True, text=True, timeout=300)
    assert p32.returncode == 0 and p64.returncode == 0, p32.stderr + p64.stderr
    e32, e64 = json.loads(p32.stdout)["efficacy"], json.loads(p64.stdout)["efficacy"]
    assert e32 != e64 and abs(e32 - e64) <= 1e-6 * abs(e64)
    # without --closed-form (the diffrax solve) it is refused in one line
    p = subprocess.run(base + ["--float32"] + geo[:-2], env=_env(), capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and "--float32 needs --closed-form" in p.stderr and "Traceback" not in p.stderr


def test_sigint_is_one_line_and_status_130(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pembjax", "demo", "--n", "30", "--time", "10000", "--chunk", "200", "--out", str(out)],
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    import threading

    seen = []
    stepping = threading.Event()

    def read_stderr():  # the progress bar says "compiled in" once the first chunk has run
        for ch in iter(lambda: proc.stderr.read(1), ""):
            seen.append(ch)
            if not stepping.is_set() and ch == "]" and "compiled in" in "".join(seen[-200:]):
                stepping.set()

    reader = threading.Thread(target=read_stderr, daemon=True)
    try:
        header = proc.stdout.readline()  # printed once the scene is built, before the run
        assert header.startswith("pembjax demo:"), header
        reader.start()
        # interrupt the run while it steps (a Ctrl-C during XLA's compilation can be lost inside JAX)
        assert stepping.wait(240), "".join(seen)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=300)
        reader.join(30)
        err = "".join(seen)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == (
        "pembjax demo: interrupted; nothing of this run was kept; run the command again to start over"
    )


def test_reproduce_keeps_a_finished_stage_when_its_file_cannot_be_written(tmp_path, monkeypatch, capsys):
    from pembjax.scenes import reproduce as R

    out = str(tmp_path / "r")
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    import dataclasses
    from pembjax import store

    case = R.case_stage_name(R.make_config("tiny")["cases"][next(iter(R.make_config("tiny")["cases"]))])
    fake = {
        "biaxial": dict(mohr_coulomb_friction_angle_deg=22.0, friction_angle_eq4_mean_deg=23.0),
        case: dict(s=0.06, b=0.03, h=0.045, efficacy=0.7, sigma_E=0.01, unit_weight=6e4),
        "models": dict(m=1.0),
        "fit": dict(f=2.0),
    }
    real_registry = R.pipeline.registry

    def registry(cfgs):  # the runner walks the registry: replace each stage's run function
        return {
            name: dataclasses.replace(st, run=lambda cfg, ctx, r=fake[name]: dict(r))
            for name, st in real_registry(cfgs).items()
        }

    monkeypatch.setattr(R.pipeline, "registry", registry)
    monkeypatch.setattr(R.report, "build_report", lambda folder, *a: dict(folder=folder))
    real = store.save_json

    def unwritable_out(path, key, obj):
        if path.startswith(out):
            raise OSError(28, "No space left on device")
        real(path, key, obj)

    monkeypatch.setattr(store, "save_json", unwritable_out)
    rep = R.run(out, "tiny", progress=False, jobs=1)
    err = capsys.readouterr().err
    saved = sorted(tmp_path.glob("pembjax-reproduce-*/stages/*.json"))
    # all four in the one temporary folder named on stderr, the report too
    assert sorted(p.stem for p in saved) == sorted(fake) and "No space left" in err
    assert len({p.parent for p in saved}) == 1 and str(saved[0].parent.parent) in err
    assert json.loads((saved[0].parent / "fit.json").read_text())["result"] == {"f": 2.0}
    assert rep == dict(folder=str(saved[0].parent.parent))
