"""Every length option has a finite upper bound, checked before any arithmetic (issue 35, class 1).

An area, disk count or step count computed from an unchecked option overflows (``--size 1e200``:
``1e200 ** 2``; ``--speed 1e-300``: ``delta / (speed dt)`` steps) and ended in an OverflowError
traceback. Each probe here runs in-process through :func:`pembjax.cli.main` with the command's
expensive entry point replaced by one that fails the test if reached: the refusal must be one line
naming the option (status 2), nothing on stdout, no ``--out`` created.
"""

import json
import os

import pytest

from pembjax import cli
from pembjax.cli_common import InvalidValue, length
from pembjax.errors import LENGTH_MAX


def _main(argv, capsys):
    try:
        rc = cli.main(argv)
    except SystemExit as e:
        rc = e.code
    out = capsys.readouterr()
    return rc, out.out, out.err


def _refused(rc, out, err, command, option, out_dir):
    assert rc == 2, (rc, err)
    assert "Traceback" not in err and "Overflow" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"pembjax {command}: error:"), err
    assert option in lines[0], (option, lines[0])
    assert out == ""
    assert not os.path.exists(out_dir)


@pytest.fixture
def no_work(monkeypatch):
    """The expensive first step of every command here fails the test if it is reached."""

    def reached(*a, **k):
        raise AssertionError("the expensive step was reached")

    import pembjax.scenes.biaxial as B
    import pembjax.scenes.trapdoor as T
    from pembjax.scenes.reproduce import cli as reproduce_cli
    from pembjax.scenes.trapdoor import grid as G

    monkeypatch.setattr(B, "biaxial_sample", reached)
    monkeypatch.setattr(T, "trapdoor_test", reached)
    monkeypatch.setattr(G, "run_grid", reached)
    monkeypatch.setattr(reproduce_cli, "run", reached)


MANY_H = ",".join(f"{0.2 + 0.001 * k:.3f}" for k in range(101))
MANY_S = ",".join(f"{0.3 + 0.001 * k:.3f}" for k in range(100))

PROBES = [
    # biaxial: the sample side (calibrate's 2 m bound), and what the platen speed and step count come from
    ("biaxial", ["--size", "1e200"], "--size"),
    ("biaxial", ["--size", "2.5"], "--size"),
    ("biaxial", ["--confining", "20e3,1e300"], "--confining"),
    ("biaxial", ["--confining", "1e-300"], "--confining"),
    ("biaxial", ["--inertial", "1e-300"], "--inertial"),
    ("biaxial", ["--mu", "1e300"], "--mu"),
    ("biaxial", ["--wall-mu", "1e300"], "--wall-mu"),
    ("biaxial", ["--records", "1000000000"], "--records"),
    # trapdoor: every length, the speed / inertial number the lowering steps come from, the counts
    ("trapdoor", ["--s", "1e200", "--h", "1e200"], "--s"),
    ("trapdoor", ["--h", "1e200"], "--h"),
    ("trapdoor", ["--b", "1e200"], "--b"),
    ("trapdoor", ["--s", "2000"], "--s"),
    ("trapdoor", ["--speed", "1e-300"], "--speed"),
    ("trapdoor", ["--speed", "1e200"], "--speed"),
    ("trapdoor", ["--inertial-number", "1e-300"], "--inertial-number"),
    ("trapdoor", ["--records", "1000000000000"], "--records"),
    ("trapdoor", ["--checkpoint-every", "1000000000000"], "--checkpoint-every"),
    ("trapdoor", ["--sample-options", '{"lift": 1e300}'], "--sample-options"),
    ("trapdoor", ["--sample-options", '{"max_equilibrium_steps": 1000000000000000000000}'], "--sample-options"),
    ("trapdoor", ["--sample-options", '{"diameters": [0.003, 1e200]}'], "--sample-options"),
    # trapdoor-grid: the lists, and the number of cases they make
    ("trapdoor-grid", ["--s", "0.32,1e200"], "--s"),
    ("trapdoor-grid", ["--h", "0.2,1e200"], "--h"),
    ("trapdoor-grid", ["--b", "1e200"], "--b"),
    ("trapdoor-grid", ["--speed", "1e-300"], "--speed"),
    ("trapdoor-grid", ["--inertial-number", "1e-300"], "--inertial-number"),
    ("trapdoor-grid", ["--s", MANY_S, "--h", MANY_H], "--s/--h/--seed"),
    # reproduce: the lowering's inertial number and the seed
    ("reproduce", ["--inertial-number", "1e-300"], "--inertial-number"),
    ("reproduce", ["--seed", str(2**40)], "--seed"),
]


@pytest.mark.parametrize("command, argv, option", PROBES)
def test_lengths_and_counts_are_bounded_before_any_arithmetic(command, argv, option, tmp_path, capsys, no_work):
    out_dir = tmp_path / "out"
    rc, out, err = _main([command, "--out", str(out_dir)] + argv, capsys)
    _refused(rc, out, err, command, option, out_dir)


def test_the_refusal_gives_the_range_and_its_unit(tmp_path, capsys, no_work):
    rc, out, err = _main(["trapdoor", "--out", str(tmp_path / "out"), "--s", "1e200", "--h", "1e200"], capsys)
    assert (
        rc == 2
        and err.strip() == f"pembjax trapdoor: error: --s must be a finite number in (0, {LENGTH_MAX:g}] m; got 1e+200"
    ), err
    rc, out, err = _main(["biaxial", "--out", str(tmp_path / "out"), "--size", "1e200"], capsys)
    assert (
        rc == 2 and err.strip() == "pembjax biaxial: error: --size must be a finite number in [0.02, 2] m; got 1e+200"
    ), err


def test_a_large_cell_within_the_bound_still_gets_the_memory_refusal(tmp_path, capsys, no_work):
    # 100 m x 100 m is a plausible typo but no overflow: the memory check names it (its own line)
    rc, out, err = _main(["trapdoor", "--out", str(tmp_path / "out"), "--s", "100", "--h", "100"], capsys)
    _refused(rc, out, err, "trapdoor", "GiB", tmp_path / "out")


@pytest.mark.parametrize("command", ["arching", "arching-sweep"])
def test_arching_lengths_share_the_bound(command, tmp_path, capsys):
    argv = (
        [command, "--s", "0.45", "--b", "0.1", "--h", "0.6"]
        if command == "arching"
        else [command, "--out", str(tmp_path / "out")]
    )
    rc, out, err = _main(argv + ["--b", str(2 * LENGTH_MAX)], capsys)
    _refused(rc, out, err, command, "--b", tmp_path / "out")
    assert f"{LENGTH_MAX:g}] m" in err


def test_length_validator():
    check = length()
    assert check("0.5") == 0.5 and check(LENGTH_MAX) == LENGTH_MAX
    for bad in ("0", "-1", "nan", "inf", "1e200", str(LENGTH_MAX * 1.0001)):
        with pytest.raises(InvalidValue, match=r"\(0, 1000\] m"):
            check(bad)
    with pytest.raises(InvalidValue, match=r"\[0.02, 2\] m"):
        length(2.0, 0.02, lo_open=False)("0.01")


def test_in_range_values_are_accepted(tmp_path, capsys, monkeypatch):
    """The bounds refuse typos, not the study's values: the checks pass and the run starts (stand-in)."""
    import pembjax.scenes.trapdoor as T

    seen = []

    def stop(case, **k):
        seen.append(case)
        raise KeyboardInterrupt  # the run was reached: stop there (status 130)

    monkeypatch.setattr(T, "trapdoor_test", stop)
    rc, out, err = _main(
        [
            "trapdoor",
            "--out",
            str(tmp_path / "out"),
            "--s",
            "0.55",
            "--h",
            "1.2",
            "--speed",
            "0.05",
            "--sample-options",
            json.dumps({"lift": 0.1}),
        ],
        capsys,
    )
    assert rc == 130 and len(seen) == 1 and seen[0].s == 0.55 and seen[0].speed == 0.05, err
