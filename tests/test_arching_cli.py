"""CLI sub-commands arching, arching-sweep, arching-fit (through pembjax.arching.cli.register)."""

import json

import numpy as np

from pembjax.arching.data import synthetic_efficacy, write_efficacy_csv


def run(argv, capsys):
    # through the entry point: bad input raises pembjax.errors.UsageError, which pembjax.cli.main turns
    # into one line on stderr and exit status 2
    from pembjax.cli import main

    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


BASE = ["--s", "0.45", "--b", "0.1", "--h", "0.6", "--phi", "24", "--gamma", "62000"]


def test_arching_json_all_models(capsys):
    seen = {}
    for model in ("inclined", "inclined-projected", "terzaghi", "terzaghi-classical"):
        rc, out, _ = run(["arching", *BASE, "--model", model, "--json"], capsys)
        d = json.loads(out)
        assert rc == 0 and {"efficacy", "p_soil", "p_pile", "model"} <= set(d) and d["model"] == model
        m = 0.1 / 0.45
        assert abs(d["p_soil"] * (1 - m) + d["p_pile"] * m - 62000 * 0.6) < 1e-6
        seen[model] = d["efficacy"]
    assert abs(seen["inclined"] - 0.5420358596) < 1e-9
    rc, out, _ = run(["arching", *BASE, "--model", "terzaghi", "--k", "0.5", "--json"], capsys)
    assert json.loads(out)["efficacy"] != seen["terzaghi"]
    rc, out, _ = run(["arching", *BASE], capsys)
    assert rc == 0 and "p_pile" in out and "Pa" in out


def test_arching_invalid_phi_is_a_clear_error(capsys):
    rc, out, err = run(["arching", "--s", "0.45", "--b", "0.1", "--h", "0.6", "--phi", "31"], capsys)
    assert rc == 2 and "phi must be in (0, 30) degrees" in err and "got 31 degrees" in err


def test_sweep_and_fit_commands(tmp_path, capsys):
    rc, out, _ = run(["arching-sweep", "--out", str(tmp_path), "--h", "0.1:0.6:6", "--json"], capsys)
    d = json.loads(out)
    assert rc == 0 and (tmp_path / "arching_sweep.csv").exists() and (tmp_path / "arching_sweep.png").exists()
    assert np.array(d["efficacy"]["inclined"]).shape == (3, 6)
    cs = np.array([0.22, 0.35, 0.55])
    h = np.linspace(0.1, 0.6, 6)
    S = (cs[:, None] + 0.1) * np.ones_like(h)
    H = np.ones_like(cs)[:, None] * h
    syn = synthetic_efficacy("inclined", s=S, b=0.1, h=H, phi=np.radians(22.0))
    path = write_efficacy_csv(tmp_path / "syn.csv", syn["s"], syn["b"], syn["h"], syn["E"], comment=syn["comments"][0])
    rc, out, _ = run(["arching-fit", str(path), "--params", "phi", "--init", "phi=28", "--json"], capsys)
    d = json.loads(out)
    assert rc == 0 and d["success"] and abs(d["values"]["phi"] - 22.0) < 1e-6 and d["units"]["phi"] == "deg"
    rc, out, err = run(["arching-fit", str(tmp_path / "missing.csv")], capsys)
    assert rc == 2 and "error" in err


def test_fit_at_a_bound_exits_3_with_a_warning(capsys):
    import pathlib

    csv = pathlib.Path(__file__).resolve().parents[1] / "benchmarks/results/trapdoor_grid_study.csv"
    rc, out, err = run(["arching-fit", str(csv), "--params", "phi,ka_factor", "--json"], capsys)
    d = json.loads(out)
    assert rc == 3 and d["at_bound"] == ["phi"] and len(d["warnings"]) == 1
    assert err.count("warning: phi = ") == 1 and "lower bound" in err
