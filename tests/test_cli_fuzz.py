"""Property-style probes: random malformed data files and option values (fixed seeds) fed to the CLI.

The property: a malformed input never gives a traceback and never exit status 0; it gives status 2 and
one error line that names the file (and line, column) or the option. Nothing is written to ``--out``.
All probes run in-process through :func:`pembjax.cli.main` (no JAX work starts for a refused input).
"""

import os
import random

import pytest

from pembjax import cli

GOOD_ROWS = [("0.45", "0.1", "0.6", "0.55"), ("0.55", "0.1", "0.6", "0.5"), ("0.65", "0.1", "0.8", "0.48")]
# tokens that are bad in every column of an efficacy CSV (s, b, h > 0, E in [0, 1], all finite)
BAD_CELLS = ["nan", "inf", "-inf", "abc", "", "1e400", "-1", "--", "0x10", "1,5", "NaN", " - ", "1e-400x"]
COLUMNS = ["s", "b", "h", "E"]


def _main(argv, capsys):
    try:
        rc = cli.main(argv)
    except SystemExit as e:  # argparse's own refusals (e.g. a non-integer for an int option)
        rc = e.code
    out = capsys.readouterr()
    return rc, out.out, out.err


def _malformed_csv(rng):
    """(file bytes, fragments the error must contain) of a CSV with at least one bad value or row."""
    header = list(COLUMNS)
    rows = [list(r) for r in GOOD_ROWS]
    bad_rows, fragments = [], []  # bad_rows: 0-based data rows whose line the message must name
    kind = rng.choice(["cell", "cell", "cell", "short", "long", "header", "dup", "s_le_b", "empty"])
    if kind == "cell":
        for _ in range(rng.randint(1, 3)):
            i, j = rng.randrange(len(rows)), rng.randrange(4)
            tok = rng.choice(BAD_CELLS)
            rows[i][j] = f'"{tok}"' if "," in tok else tok
            bad_rows.append(i)
    elif kind == "short":
        i = rng.randrange(len(rows))
        rows[i] = rows[i][: rng.randint(1, 3)]  # (an empty line is skipped, as blank lines are)
        bad_rows.append(i)
    elif kind == "long":
        i = rng.randrange(len(rows))
        rows[i] = rows[i] + ["1"] * rng.randint(1, 3)
        bad_rows.append(i)
    elif kind == "header":
        j = rng.randrange(4)
        header[j] = header[j] + rng.choice(["x", "_", " E"])
        fragments.append("missing column")
    elif kind == "dup":
        header.append(rng.choice(COLUMNS))
        rows = [r + [r[0]] for r in rows]
        fragments.append("more than once")
    elif kind == "s_le_b":
        i = rng.randrange(len(rows))
        rows[i][0], rows[i][1] = "0.1", rng.choice(["0.1", "0.2"])
        bad_rows.append(i)
    else:
        rows = []
        fragments.append("no data rows")
    comment = rng.random() < 0.3
    text = (
        ("# in-silico test data\n" if comment else "")
        + ",".join(header)
        + "\n"
        + "".join(",".join(r) + "\n" for r in rows)
    )
    first_data_line = 3 if comment else 2
    fragments += [f"line {first_data_line + i}" for i in sorted(set(bad_rows))]
    data = text.encode()
    if rng.random() < 0.2:
        data = b"\xef\xbb\xbf" + data  # a UTF-8 byte-order mark must not matter
    return data, fragments


def test_arching_fit_never_accepts_a_malformed_csv(tmp_path, capsys):
    rng = random.Random(20261215)
    for k in range(40):
        data, expect = _malformed_csv(rng)
        p = tmp_path / f"case{k}.csv"
        p.write_bytes(data)
        rc, out, err = _main(["arching-fit", str(p), "--json"], capsys)
        assert rc == 2 and out == "" and "Traceback" not in err, (data, rc, out, err)
        assert err.startswith("pembjax arching-fit: error:") and str(p) in err, err
        for e in expect:
            assert e in err, (data, e, err)


def _bad_values(kind, rng):
    return {
        "pos": ["0", "-1", "nan", "inf", "-inf", "abc", "1e400", ""],
        "int1": ["0", "-1", "1.5", "abc", "nan", ""],
        "int0": ["-1", "-7", "2.5", "x", ""],
        "unit": ["-0.1", "1.5", "0", "nan", "1", "x"],
        "list": [",", "1,,2", "abc", "1,-1", "nan", "0", "1,inf"],
    }[kind][rng.randrange({"pos": 8, "int1": 6, "int0": 5, "unit": 6, "list": 7}[kind])]


SCENE_OPTIONS = {
    "demo": [("--n", "int1"), ("--time", "pos"), ("--width", "pos"), ("--chunk", "int1"), ("--seed", "int0")],
    "biaxial": [
        ("--size", "pos"),
        ("--kn", "pos"),
        ("--ks", "pos"),
        ("--porosity", "unit"),
        ("--strain", "unit"),
        ("--inertial", "pos"),
        ("--records", "int1"),
        ("--seed", "int0"),
        ("--confining", "list"),
    ],
    "trapdoor": [
        ("--s", "pos"),
        ("--h", "pos"),
        ("--b", "pos"),
        ("--delta", "pos"),
        ("--speed", "pos"),
        ("--inertial-number", "pos"),
        ("--records", "int1"),
        ("--stages", "int1"),
        ("--seed", "int0"),
        ("--checkpoint-every", "int1"),
        ("--phi", "pos"),
    ],
    "trapdoor-grid": [
        ("--s", "list"),
        ("--h", "list"),
        ("--delta", "pos"),
        ("--records", "int1"),
        ("--stages", "int1"),
        ("--checkpoint-every", "int1"),
    ],
    "calibrate": [
        ("--size", "pos"),
        ("--seeds", "int1"),
        ("--iters", "int1"),
        ("--strain", "unit"),
        ("--inertial-number", "pos"),
        ("--init", "list"),
        ("--confining", "list"),
    ],
    "calibrate-gradient": [
        ("--size", "pos"),
        ("--seeds", "int1"),
        ("--iters", "int1"),
        ("--strain", "unit"),
        ("--records", "int1"),
        ("--inertial-number", "pos"),
        ("--init", "list"),
    ],
    "arching": [("--s", "pos"), ("--b", "pos"), ("--h", "pos"), ("--gamma", "pos"), ("--phi", "pos")],
    "arching-sweep": [("--b", "pos"), ("--clear-spans", "list"), ("--h", "list"), ("--gamma", "pos")],
}
# every value of a kind is outside the range of every option listed with that kind


def test_scene_and_calibrate_options_never_run_with_a_bad_value(tmp_path, capsys):
    rng = random.Random(1215)
    target = tmp_path / "target.csv"
    target.write_text("sigma3,axial_strain,q\n20000,0,0\n20000,0.01,15000\n")
    out = tmp_path / "out"
    for k in range(60):
        command = rng.choice(sorted(SCENE_OPTIONS))
        n_bad = rng.randint(1, 2)
        picks = rng.sample(SCENE_OPTIONS[command], n_bad)
        argv = [command]
        if command in ("calibrate", "calibrate-gradient"):
            argv += [str(target), "--cache", str(out / "cache")]
        if command == "arching":
            argv += ["--s", "0.45", "--b", "0.1", "--h", "0.6"]
        for opt, kind in picks:
            argv += [f"{opt}={_bad_values(kind, rng)}"]
        if command != "arching":
            argv += ["--out", str(out)]
        rc, stdout, err = _main(argv, capsys)
        assert rc == 2 and "Traceback" not in err, (argv, rc, err)
        assert stdout == "" and not os.path.exists(out), argv
        line = [ln for ln in err.splitlines() if ln.startswith(f"pembjax {command}: error:")]
        assert len(line) == 1, (argv, err)
        assert any(opt in line[0] for opt, _ in picks), (argv, line[0])


@pytest.mark.parametrize("seed", [1, 2])
def test_calibrate_never_accepts_a_malformed_target(seed, tmp_path, capsys):
    rng = random.Random(seed)
    good = [["20000", "0", "0"], ["20000", "0.01", "15000"], ["40000", "0", "0"], ["40000", "0.01", "30000"]]
    for k in range(10):
        rows = [list(r) for r in good]
        i, j = rng.randrange(len(rows)), rng.randrange(3)
        # bad in any column: not a number, not finite, or out of range (sigma3 > 0, 0 <= axial_strain < 0.5)
        rows[i][j] = rng.choice(["nan", "inf", "abc", "", "-5" if j != 2 else "nan", "0.7" if j == 1 else "x"])
        p = tmp_path / f"t{k}.csv"
        p.write_text("sigma3,axial_strain,q\n" + "".join(",".join(r) + "\n" for r in rows))
        rc, out, err = _main(["calibrate", str(p), "--out", str(tmp_path / "out")], capsys)
        assert rc == 2 and "Traceback" not in err and out == "", (rows, err)
        assert str(p) in err and not os.path.exists(tmp_path / "out")
