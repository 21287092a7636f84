"""Hypothesis properties: every user file and numeric option is used or refused in one line, never a traceback.

- The loaders of user files (:func:`pembjax.calibrate.target.load_target_csv`,
  :func:`pembjax.calibrate.macro.load_macro_csv`, :func:`pembjax.arching.data.load_efficacy_csv`), fed
  generated contents -- valid files with a few mutations (a cell set to nan / inf / 1e300 / -1 / text /
  empty, a field dropped or added, the file truncated, lines repeated or swapped, random or non-UTF-8
  bytes, a byte-order mark, CR line ends, a huge field) and free-form junk -- either return an object
  whose invariants hold (finite numbers in range, strain strictly increasing per stress, ... and the
  same object again after writing it back with its own writer) or raise the loader's error type
  (TargetError, a ValueError; EfficacyDataError, a UsageError) with one line naming the file.
- The CLI: a bad generated file gives status 2 and one error line before any expensive work (the
  functions that would do it are replaced by ones that fail the test); generated strings for numeric
  options either reach the work with values in range or give status 2 and one error line.

Profiles (tests/conftest.py): "ci" by default (derandomized, a few dozen examples per property);
``PEMBJAX_HYPOTHESIS=deep`` for thousands of random examples.
"""

import math
import os
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from pembjax import cli
from pembjax.arching.data import EfficacyDataError, load_efficacy_csv
from pembjax.calibrate.macro import QUANTITIES, load_macro_csv
from pembjax.calibrate.target import TargetError, load_target_csv

DEEP = os.environ.get("PEMBJAX_HYPOTHESIS", "").lower() == "deep"
CLI_EXAMPLES = 300 if DEEP else 25  # each CLI example builds the whole parser
FIXTURES_OK = settings(
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow], max_examples=CLI_EXAMPLES
)

# tokens a cell may become: non-finite, huge, tiny, negative, zero, not numbers, quoting trouble
SPECIAL = [
    "nan",
    "NaN",
    "inf",
    "-inf",
    "Infinity",
    "1e300",
    "-1e300",
    "1e-300",
    "-1e-300",
    "0",
    "-0",
    "-1",
    "-0.5",
    "1e400",
    "-1e400",
    "abc",
    "",
    "  ",
    "0x10",
    '"1,5"',
    "1_000",
    "\u0661",
    "'",
    '"',
    '"open',
    "\u221e",
    "1e",
    ".",
    "-",
    "+",
    "1.5.2",
    "0.25",
    "0.5",
    "2",
    "20000",
    "1e8",
    "1e12",
    "#",
    "\x00",
]
JUNK_COLUMNS = ["x", "", " ", "Sigma3 ", "E ", "q_", "sigma", "value2", "\ufeffs", "#c"]
BOM = b"\xef\xbb\xbf"


# ------------------------------------------------------------------ generated files


def _num(draw, lo, hi):
    return repr(draw(st.floats(lo, hi, allow_nan=False, allow_infinity=False)))


@st.composite
def target_text(draw):
    """A valid target CSV (curves per sigma3, maybe eps_v, maybe an unload-reload loop)."""
    stresses = draw(
        st.lists(st.sampled_from([20e3, 30e3, 40e3, 1.0, 1e8, 123.456]), min_size=1, max_size=3, unique=True)
    )
    has_v, loop = draw(st.booleans()), draw(st.sampled_from([None, "poisson", "modulus", "both"]))
    cols = ["sigma3", "axial_strain", "q"] + (["volumetric_strain"] if has_v else [])
    if loop:
        cols += ["unload_at", "unload_strain"] + {
            "poisson": ["unload_poisson"],
            "modulus": ["unload_modulus"],
            "both": ["unload_poisson", "unload_modulus"],
        }[loop]
    ucells = ["0.005", "0.001", "0.21", "3e7"]
    rows = []
    for s3 in stresses:
        n = draw(st.integers(2, 5))
        steps = draw(st.lists(st.floats(1e-4, 0.09), min_size=n, max_size=n))
        eps = np.cumsum([0.0] + steps[1:])
        for e in eps:
            row = [repr(s3), repr(float(e)), _num(draw, -1e6, 1e6)] + ([_num(draw, -0.2, 0.2)] if has_v else [])
            if loop:
                row += ucells[:2] + {"poisson": ucells[2:3], "modulus": ucells[3:], "both": ucells[2:]}[loop]
            rows.append(row)
    if draw(st.booleans()):
        rows = draw(st.permutations(rows))  # rows of different sigma3 interleave (order within kept or not)
    return cols, rows


@st.composite
def macro_text(draw):
    stresses = draw(
        st.lists(st.sampled_from([20000.0, 30000.0, 40000.0, 1.0, 1e8]), min_size=1, max_size=3, unique=True)
    )
    rows = [["confining", repr(s), "", ""] for s in stresses] if draw(st.booleans()) else []
    for q in draw(st.lists(st.sampled_from(sorted(QUANTITIES)), min_size=1, max_size=4, unique=True)):
        unit, per, (lo, hi), _ = QUANTITIES[q]
        sd = draw(st.sampled_from(["", "0.01", "1"]))
        for s3 in stresses if per else [None]:
            rows.append(
                [q, "" if s3 is None else repr(s3), _num(draw, lo + (hi - lo) * 1e-3, hi - (hi - lo) * 1e-3), sd]
            )
    if draw(st.booleans()):
        rows += [["unload_at", "", "0.006", ""], ["unload_strain", "", "0.002", ""]]
    return ["quantity", "sigma3", "value", "sd"], rows


@st.composite
def efficacy_text(draw):
    cols = ["s", "b", "h", "E"] + (["sigma_E"] if draw(st.booleans()) else [])
    rows = []
    for _ in range(draw(st.integers(1, 5))):
        b = draw(st.floats(1e-3, 1.0))
        rows.append(
            [repr(b * draw(st.floats(1.01, 10.0))), repr(b), _num(draw, 1e-3, 20.0), _num(draw, 0.0, 1.0)]
            + ([_num(draw, 1e-4, 1.0)] if len(cols) == 5 else [])
        )
    return cols, rows


def _join(cols, rows, draw):
    lines = [",".join(cols)] + [",".join(r) for r in rows]
    if draw(st.booleans()):
        at = draw(st.integers(0, len(lines)))
        lines.insert(at, draw(st.sampled_from(["# a comment", "", "   ", "#", "# sigma3,q"])))
    end = draw(st.sampled_from(["\n", "\n", "\r\n", "\r"]))
    return (end.join(lines) + (end if draw(st.booleans()) else "")).encode()


MUTATIONS = [
    "cell",
    "cell",
    "cell",
    "drop",
    "extra",
    "truncate",
    "repeat",
    "swap",
    "bytes",
    "non-utf8",
    "bom",
    "header",
    "dup-header",
    "huge",
    "blank-all",
]


def _mutate(draw, data: bytes, kinds=MUTATIONS) -> bytes:
    """One generated damage of a file's bytes."""
    lines = data.split(b"\n")
    kind = draw(st.sampled_from(kinds))
    if kind in ("cell", "drop", "extra", "header", "dup-header"):
        i = 0 if kind in ("header", "dup-header") else draw(st.integers(0, max(0, len(lines) - 1)))
        cells = lines[i].split(b",")
        j = draw(st.integers(0, len(cells) - 1))
        if kind == "cell":
            cells[j] = draw(st.sampled_from(SPECIAL)).encode()
        elif kind == "drop":
            del cells[j]
        elif kind == "extra":
            cells.insert(j, draw(st.sampled_from(SPECIAL)).encode())
        elif kind == "header":
            cells[j] = draw(st.sampled_from(JUNK_COLUMNS)).encode()
        else:
            cells.append(cells[j])
        lines[i] = b",".join(cells)
        return b"\n".join(lines)
    if kind == "truncate":
        return data[: draw(st.integers(0, len(data)))]
    if kind == "repeat":
        i = draw(st.integers(0, len(lines)))
        k = draw(st.integers(i, len(lines)))
        return b"\n".join(lines[:k] + lines[i:k] * draw(st.integers(1, 3)) + lines[k:])
    if kind == "swap":
        i, k = draw(st.integers(0, len(lines) - 1)), draw(st.integers(0, len(lines) - 1))
        lines[i], lines[k] = lines[k], lines[i]
        return b"\n".join(lines)
    at = draw(st.integers(0, len(data)))
    if kind == "bytes":
        return data[:at] + draw(st.binary(min_size=1, max_size=8)) + data[at:]
    if kind == "non-utf8":
        return data[:at] + draw(st.sampled_from([b"\xff", b"\xc3", b"\xe9", b"\x80\x80", b"\xed\xa0\x80"])) + data[at:]
    if kind == "bom":
        return BOM + data
    if kind == "huge":
        return data[:at] + b"1" * 140_000 + data[at:]
    return b"\n" * draw(st.integers(0, 3))


def files(valid, names, kinds=MUTATIONS):
    """Bytes of a file: valid, mutated 1-3 times, or free-form junk from the column names and SPECIAL."""

    @st.composite
    def strat(draw):
        mode = draw(st.sampled_from(["valid", "mutated", "mutated", "mutated", "junk", "binary"]))
        if mode == "binary":
            return draw(st.binary(max_size=200))
        if mode == "junk":
            cols = draw(st.lists(st.sampled_from(names + JUNK_COLUMNS), min_size=0, max_size=7))
            rows = draw(st.lists(st.lists(st.sampled_from(SPECIAL + names), max_size=7), max_size=6))
            return _join(cols, rows, draw)
        data = _join(*draw(valid), draw)
        if draw(st.booleans()):
            data = BOM + data
        for _ in range(draw(st.integers(1, 3)) if mode == "mutated" else 0):
            data = _mutate(draw, data, kinds)
        return data

    return strat()


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("properties")


def _load(load, error, path, data):
    """The loader's object, or None after checking its refusal: the loader's error type, one line, the file."""
    with open(path, "wb") as f:
        f.write(data)
    try:
        obj = load(path)
    except error as e:
        event("refused")
        msg = str(e)
        assert len(msg.splitlines()) == 1 and msg.strip(), msg
        assert path in msg, msg
        return None
    event("read")
    return obj


# ------------------------------------------------------------------ the loaders

TARGET_NAMES = [
    "sigma3",
    "axial_strain",
    "q",
    "volumetric_strain",
    "unload_at",
    "unload_strain",
    "unload_poisson",
    "unload_modulus",
]


def _check_target(t):
    assert t.curves
    for s3, (e, q, v) in t.curves.items():
        assert isinstance(s3, float) and 0 < s3 <= 1e8
        assert len(e) >= 2 and len(q) == len(e) and (v is None or len(v) == len(e))
        assert np.all(np.isfinite(e)) and np.all(np.isfinite(q)) and (v is None or np.all(np.isfinite(v)))
        assert np.all(np.diff(e) > 0) and e[0] >= -1e-9 and e[-1] < 0.5
        assert np.all(np.abs(q) <= 1e9) and (v is None or np.all(np.abs(v) <= 1.0))
    assert len({c[2] is None for c in t.curves.values()}) == 1
    for s3, u in t.unload.items():
        assert s3 in t.curves and 0 < u["strain"] < u["at"] < 0.5
        assert -1 <= u.get("poisson", 0.0) <= 1 and 0 < u.get("modulus", 1.0) <= 1e12


@given(data=files(target_text(), TARGET_NAMES))
def test_target_csv_is_read_whole_or_refused_in_one_line(data, scratch):
    path = str(scratch / "target.csv")
    t = _load(load_target_csv, TargetError, path, data)
    if t is None:
        return
    _check_target(t)
    again = str(scratch / "target-again.csv")
    t.to_csv(again)
    u = load_target_csv(again)
    assert sorted(u.curves) == sorted(t.curves) and u.unload == t.unload
    for s3 in t.curves:
        for a, b in zip(t.curves[s3], u.curves[s3]):
            assert (a is None and b is None) or np.array_equal(a, b)


MACRO_NAMES = ["quantity", "sigma3", "value", "sd", "confining", "unload_at", "unload_strain", *QUANTITIES]


def _check_macro(m):
    assert m.values and m.confining == tuple(sorted(set(m.confining)))
    assert all(math.isfinite(c) and 1 <= c <= 1e8 for c in m.confining)
    for v in m.values:
        unit, per, (lo, hi), _ = QUANTITIES[v.quantity]
        assert math.isfinite(v.value) and lo < v.value < hi
        assert v.sd is None or (math.isfinite(v.sd) and v.sd > 0)
        assert (v.sigma3 in m.confining) if per else v.sigma3 is None
    assert not m.loop or 0 < m.loop["strain"] < m.loop["at"] < 0.5


@given(data=files(macro_text(), MACRO_NAMES))
def test_macro_csv_is_read_whole_or_refused_in_one_line(data, scratch):
    path = str(scratch / "macro.csv")
    m = _load(load_macro_csv, TargetError, path, data)
    if m is None:
        return
    _check_macro(m)
    again = str(scratch / "macro-again.csv")
    m.to_csv(again)
    assert load_macro_csv(again).to_json() == m.to_json()


def _check_efficacy(d):
    n = len(d["s"])
    assert n >= 1 and all(len(d[c]) == n for c in ("b", "h", "E"))
    for c in ("s", "b", "h", "E"):
        assert np.all(np.isfinite(d[c])), c
    assert np.all(d["b"] > 0) and np.all(d["s"] > d["b"]) and np.all(d["h"] > 0)
    assert np.all((d["E"] >= 0) & (d["E"] <= 1))
    assert d["sigma_E"] is None or (
        len(d["sigma_E"]) == n and np.all(np.isfinite(d["sigma_E"])) and np.all(d["sigma_E"] > 0)
    )
    assert all(isinstance(c, str) for c in d["comments"])


def _huge_field_bug() -> bool:
    """Whether load_efficacy_csv still lets csv.Error out for a field over the csv module's limit (131072
    characters): a known bug of pembjax/arching/data.py (its csv.reader call is not guarded), reported in
    issue 35; until it is fixed the property below leaves that damage out and the xfail test shows it."""
    import csv
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "huge.csv")
        with open(p, "w") as f:
            f.write("s,b,h,E\n" + "1" * 140_000 + ",0.1,0.6,0.5\n")
        try:
            load_efficacy_csv(p)
        except csv.Error:
            return True
        except EfficacyDataError:
            return False
    return False


HUGE_FIELD_BUG = _huge_field_bug()


@pytest.mark.xfail(
    HUGE_FIELD_BUG,
    reason="pembjax/arching/data.py: csv.Error (field larger than field limit) "
    "escapes load_efficacy_csv instead of EfficacyDataError",
    strict=True,
)
def test_efficacy_csv_with_a_huge_field_is_refused_in_one_line(tmp_path):
    p = tmp_path / "huge.csv"
    p.write_text("s,b,h,E\n0.45,0.1,0.6," + "1" * 140_000 + "\n")
    with pytest.raises(EfficacyDataError, match="huge.csv"):
        load_efficacy_csv(str(p))


@given(
    data=files(
        efficacy_text(), ["s", "b", "h", "E", "sigma_E"], [k for k in MUTATIONS if not (HUGE_FIELD_BUG and k == "huge")]
    )
)
def test_efficacy_csv_is_read_whole_or_refused_in_one_line(data, scratch):
    d = _load(load_efficacy_csv, EfficacyDataError, str(scratch / "efficacy.csv"), data)
    if d is not None:
        _check_efficacy(d)


# ------------------------------------------------------------------ through the CLI


class Reached(BaseException):
    """Raised where the expensive work would start (a BaseException: pembjax.cli.main lets it through)."""

    def __init__(self, args=None):
        super().__init__("reached the work")
        self.args_seen = args


def _stop(*a, **k):
    raise Reached(a[0] if a else None)


def _stop_evaluate(model, s, b, h, phi, gamma, *a, **k):
    import argparse

    raise Reached(argparse.Namespace(s=s, b=b, h=h, phi=math.degrees(phi), gamma=gamma))


def _run(argv, capsys):
    try:
        rc = cli.main(argv)
    except SystemExit as e:
        rc = e.code
    out = capsys.readouterr()
    return rc, out.out, out.err


def _one_error_line(command, err):
    assert "Traceback" not in err and "internal error" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith(f"pembjax {command}: error:")]
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture
def no_work(monkeypatch):
    """Every entry into expensive work fails the test (packings, the calibration, its backend, fits)."""
    monkeypatch.setattr("pembjax.calibrate.production.calibrate_production", _stop)
    monkeypatch.setattr("pembjax.calibrate.cli._backend", _stop)
    monkeypatch.setattr("pembjax.samples.packings.make_packings", _stop)
    monkeypatch.setattr("pembjax.arching.api.evaluate", _stop_evaluate)
    monkeypatch.setattr("pembjax.arching.fit.fit", _stop)


BAD = {
    "calibrate": (target_text(), TARGET_NAMES, load_target_csv, TargetError, []),
    "calibrate --macro": (macro_text(), MACRO_NAMES, load_macro_csv, TargetError, ["--macro"]),
    "arching-fit": (efficacy_text(), ["s", "b", "h", "E"], load_efficacy_csv, EfficacyDataError, []),
}
KINDS = {"arching-fit": [k for k in MUTATIONS if not (HUGE_FIELD_BUG and k == "huge")]}


@pytest.mark.parametrize("how", sorted(BAD))
@FIXTURES_OK
@given(data=st.data())
def test_a_bad_file_is_one_line_status_2_before_any_work(how, data, tmp_path, capsys, no_work):
    valid, names, load, error, flag = BAD[how]
    raw = data.draw(files(valid, names, KINDS.get(how, MUTATIONS)))
    path = str(tmp_path / "in.csv")
    with open(path, "wb") as f:
        f.write(raw)
    try:
        load(path)
        assume(False)  # a file the loader takes is not a bad file
    except error:
        pass
    out = str(tmp_path / "out")
    command = how.split()[0]
    argv = [command, *flag, path] + (
        ["--json"] if command == "arching-fit" else ["--out", out, "--cache", str(tmp_path / "cache"), "--jobs", "1"]
    )
    rc, stdout, err = _run(argv, capsys)
    assert rc == 2 and stdout == "", (raw, rc, err)
    assert path in _one_error_line(command, err)
    assert not os.path.exists(out)


@pytest.mark.parametrize("how", sorted(BAD))
def test_a_good_file_reaches_the_work_the_bad_ones_never_reach(how, tmp_path, capsys, no_work):
    """The fixture's stand-ins sit where the work starts: a sound file gets there."""
    text = {
        "calibrate": "sigma3,axial_strain,q\n20000,0,0\n20000,0.01,15000\n",
        "calibrate --macro": "quantity,sigma3,value\nphi,,25\n",
        "arching-fit": "s,b,h,E\n0.45,0.1,0.6,0.5\n0.55,0.1,0.6,0.45\n",
    }[how]
    path = tmp_path / "in.csv"
    path.write_text(text)
    command = how.split()[0]
    argv = [command, *BAD[how][4], str(path)] + (
        ["--json"]
        if command == "arching-fit"
        else ["--out", str(tmp_path / "out"), "--cache", str(tmp_path / "c"), "--jobs", "1"]
    )
    with pytest.raises(Reached):
        cli.main(argv)


def _numbers():
    """Strings a user might type for a number (or a comma list of them)."""
    one = st.one_of(
        st.sampled_from(SPECIAL),
        st.floats().map(repr),
        st.integers(-(10**6), 10**6).map(str),
        st.floats(0.0, 100.0).map(lambda x: f"{x:.3g}"),
        st.text("0123456789.,-+eEinfa ", max_size=10),
    )
    return st.one_of(one, st.lists(one, min_size=1, max_size=4).map(",".join))


OPTIONS = {
    "arching": {
        "--phi": (0.0, 90.0),
        "--s": (0.0, math.inf),
        "--b": (0.0, math.inf),
        "--h": (0.0, math.inf),
        "--gamma": (0.0, 1e6),
    },
    "calibrate": {"--phi": (0.0, 89.0), "--size": (0.02, 2.0), "--strain": (0.0, 0.5), "--confining": (1.0, 1e8)},
}
# a refusal's line names the option, or (known, reported in issue 35) the check behind it: --confining
# below 1 Pa passes the option's own check (> 0 Pa) and is refused by the --phi target's [1, 1e8] Pa check
ALSO_NAMED = {"--confining": "sigma3 must be in [1, 1e8] Pa"}


@pytest.mark.parametrize("command", sorted(OPTIONS))
@FIXTURES_OK
@given(data=st.data())
def test_numeric_options_are_in_range_or_one_line_status_2(command, data, tmp_path, capsys, no_work):
    opts = OPTIONS[command]
    picks = data.draw(st.lists(st.sampled_from(sorted(opts)), min_size=1, max_size=2, unique=True))
    values = {o: data.draw(_numbers()) for o in picks}
    argv = [command] + (
        ["--s", "0.45", "--b", "0.1", "--h", "0.6"]
        if command == "arching"
        else ["--out", str(tmp_path / "out"), "--cache", str(tmp_path / "cache"), "--jobs", "1"]
    )
    if command == "calibrate" and "--phi" not in values:
        argv += ["--phi", "25"]
    argv += [f"{o}={v}" for o, v in values.items()]
    try:
        rc, stdout, err = _run(argv, capsys)
    except Reached as r:  # accepted: every value reached the work finite and in range
        capsys.readouterr()
        event("accepted")
        args = r.args_seen
        for o in picks:
            lo, hi = opts[o]
            for x in np.atleast_1d(np.asarray(getattr(args, o[2:]), float)):
                assert math.isfinite(x) and lo < x <= hi * (1 + 1e-12), (argv, o, x)
        shutil.rmtree(tmp_path / "out", ignore_errors=True)
        return
    event("refused")
    assert rc == 2 and stdout == "", (argv, rc, err)
    line = _one_error_line(command, err)
    assert any(o in line or ALSO_NAMED.get(o, o) in line for o in picks), (argv, line)
