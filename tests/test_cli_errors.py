"""The user's errors and pembjax's bugs are told apart by the entry point (pembjax.cli.main).

- a UsageError (bad input): exactly one line ``pembjax <command>: error: ...`` on stderr, status 2, no
  traceback;
- any other exception escaping a command (a bug): its traceback on stderr, then one line saying it is
  a bug in pembjax and naming the exception, status 1; ``main([...])`` called from Python returns 1,
  it does not raise;
- argparse's refusals stay status 2, Ctrl-C stays status 130.

The command handlers are replaced by stubs (monkeypatch), so nothing here runs a model.
"""

import subprocess
import sys

import pytest

from pembjax import cli
from pembjax.arching import cli as arching_cli
from pembjax.errors import UsageError

ARGV = ["arching", "--s", "0.45", "--b", "0.1", "--h", "0.6"]
BUG_LINE = "pembjax arching: internal error (a bug in pembjax, not in your input): "


def _run(argv, capsys):
    try:
        rc = cli.main(argv)
    except SystemExit as e:
        rc = e.code
    out = capsys.readouterr()
    return rc, out.out, out.err


def _raising(exc):
    def handler(args):
        raise exc

    return handler


@pytest.mark.parametrize(
    "exc",
    [
        RuntimeError("solver state went bad"),
        KeyError("phi"),
        TypeError("bug"),
        ZeroDivisionError("division by zero"),
        AssertionError(),
    ],
)
def test_an_internal_error_is_a_traceback_a_bug_line_and_status_1(exc, monkeypatch, capsys):
    monkeypatch.setattr(arching_cli, "cmd_arching", _raising(exc))
    rc, out, err = _run(ARGV, capsys)
    assert rc == 1, err
    assert "Traceback (most recent call last)" in err and f"{type(exc).__name__}" in err
    last = err.rstrip("\n").splitlines()[-1]
    assert last.startswith(BUG_LINE + type(exc).__name__), last
    assert last.endswith("please report it with the traceback above"), last
    if str(exc):
        assert str(exc) in last
    assert ": error:" not in err  # not dressed up as the user's error


def test_a_multiline_internal_message_still_ends_in_one_bug_line(monkeypatch, capsys):
    monkeypatch.setattr(arching_cli, "cmd_arching", _raising(ValueError("first\nsecond")))
    rc, out, err = _run(ARGV, capsys)
    assert rc == 1
    assert (
        err.rstrip("\n").splitlines()[-1] == BUG_LINE + "ValueError: first second; please report it with "
        "the traceback above"
    )


def test_a_usage_error_is_exactly_one_line_and_status_2(monkeypatch, capsys):
    monkeypatch.setattr(arching_cli, "cmd_arching", _raising(UsageError("--phi must be in (0, 90) deg; got 95")))
    rc, out, err = _run(ARGV, capsys)
    assert (rc, out) == (2, "")
    assert err.splitlines() == ["pembjax arching: error: --phi must be in (0, 90) deg; got 95"], err
    assert "Traceback" not in err and "internal error" not in err
    # a line break inside the message (e.g. from a file name) does not make it two lines
    monkeypatch.setattr(arching_cli, "cmd_arching", _raising(UsageError("a\nb.csv: no such file")))
    rc, out, err = _run(ARGV, capsys)
    assert rc == 2 and err.splitlines() == ["pembjax arching: error: a b.csv: no such file"], err


def test_a_subclass_of_usage_error_is_still_the_users(monkeypatch, capsys):
    from pembjax.arching.data import EfficacyDataError

    monkeypatch.setattr(arching_cli, "cmd_arching", _raising(EfficacyDataError("x.csv: no data rows")))
    rc, out, err = _run(ARGV, capsys)
    assert rc == 2 and err.splitlines() == ["pembjax arching: error: x.csv: no data rows"]


def test_a_file_of_another_run_is_the_users_error(monkeypatch, capsys, tmp_path):
    """store.StoreMismatch (a checkpoint or cache of other settings, or a folder in its place) is a UsageError."""
    from pembjax import store

    p = str(tmp_path / "ck.npz")
    store.save(p, dict(kind="t", version=1, n=1), dict(a=[1.0]))

    def handler(args):
        store.load(p, dict(kind="t", version=1, n=2), what="checkpoint")

    monkeypatch.setattr(arching_cli, "cmd_arching", handler)
    rc, out, err = _run(ARGV, capsys)
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert err.startswith(f"pembjax arching: error: checkpoint {p} was written with other settings (n: stored 1")


def test_a_real_bad_value_stays_one_line_status_2(capsys):
    rc, out, err = _run(ARGV + ["--phi", "nan"], capsys)
    assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("pembjax arching: error: --phi")


def test_argparse_refusals_and_ctrl_c_keep_their_status(monkeypatch, capsys):
    rc, out, err = _run(ARGV + ["--phi", "abc"], capsys)  # argparse: usage + one error line
    assert rc == 2 and "Traceback" not in err and "internal error" not in err
    assert [ln for ln in err.splitlines() if ln.startswith("pembjax arching: error:")]
    monkeypatch.setattr(arching_cli, "cmd_arching", _raising(KeyboardInterrupt()))
    rc, out, err = _run(ARGV, capsys)
    assert rc == 130 and "interrupted" in err and "internal error" not in err and "Traceback" not in err


def test_an_error_before_the_command_is_known_is_a_bug_too(monkeypatch, capsys):
    def broken_parser():
        raise RuntimeError("a command module failed to register")

    monkeypatch.setattr(cli, "build_parser", broken_parser)
    rc, out, err = _run(ARGV, capsys)
    assert rc == 1 and "Traceback" in err
    assert err.rstrip().splitlines()[-1].startswith("pembjax (starting): internal error (a bug in pembjax")


def test_the_program_exits_1_on_a_bug(tmp_path):
    """As the console script runs it (argv from sys.argv): exit status 1 and the bug line."""
    code = (
        "import sys\nfrom pembjax import cli\nfrom pembjax.arching import cli as a\n"
        "def boom(args):\n    raise RuntimeError('boom')\n"
        "a.cmd_arching = boom\nsys.argv = ['pembjax'] + sys.argv[1:]\nsys.exit(cli.main())\n"
    )
    script = tmp_path / "run.py"
    script.write_text(code)
    r = subprocess.run([sys.executable, str(script), *ARGV], capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stderr
    assert "Traceback" in r.stderr and r.stderr.rstrip().splitlines()[-1].startswith(BUG_LINE + "RuntimeError: boom")
