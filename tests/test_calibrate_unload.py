"""The unload-reload loop in the calibration: target columns (read, written, refused), the residuals,
and the production calibration fitting a target that has a loop (tiny sizes)."""

import math

import numpy as np
import pytest

import pembjax

pembjax.enable_x64()

from pembjax import calibrate as cal  # noqa: E402
from pembjax.calibrate import production as prod  # noqa: E402
from pembjax.calibrate import residuals  # noqa: E402

SIZE = 0.03


def MODEL(tmp_path):
    return cal.BiaxialModel(size=SIZE, model_seeds=(0,), replicate_seeds=(1, 2), cache_dir=str(tmp_path / "packs"))


HEAD = "sigma3,axial_strain,q,volumetric_strain,unload_at,unload_strain,unload_poisson\n"


def _write(tmp_path, text):
    p = tmp_path / "t.csv"
    p.write_text(text)
    return p


def test_loop_columns_round_trip(tmp_path):
    p = _write(
        tmp_path,
        HEAD + "20000,0.0,0,0,0.005,0.001,0.4\n20000,0.01,9000,0.001,0.005,0.001,0.4\n"
        "40000,0.0,0,0,0.005,0.001,0.35\n40000,0.01,18000,0.002,0.005,0.001,0.35\n",
    )
    t = cal.load_target_csv(p)
    assert t.unload == {
        20000.0: dict(at=0.005, strain=0.001, poisson=0.4),
        40000.0: dict(at=0.005, strain=0.001, poisson=0.35),
    }
    assert t.unload_values == ["poisson"]
    t.to_csv(tmp_path / "out.csv")
    assert cal.load_target_csv(tmp_path / "out.csv").unload == t.unload
    plain = cal.load_target_csv(_write(tmp_path, "sigma3,axial_strain,q\n20000,0,0\n20000,0.01,1\n"))
    assert plain.unload == {} and plain.unload_values == []


@pytest.mark.parametrize(
    "text, match",
    [
        ("sigma3,axial_strain,q,unload_poisson\n20000,0,0,0.3\n20000,0.01,1,0.3\n", "needs the columns unload_at"),
        (
            "sigma3,axial_strain,q,unload_at,unload_strain\n20000,0,0,0.005,0.001\n20000,0.01,1,0.005,0.001\n",
            "unload_poisson and/or unload_modulus",
        ),
        (
            HEAD + "20000,0,0,0,0.005,0.001,0.4\n20000,0.01,1,0,0.005,0.001,0.3\n",
            r":3: column 'unload_poisson' must hold one value",
        ),
        (HEAD + "20000,0,0,0,0.001,0.005,0.4\n20000,0.01,1,0,0.001,0.005,0.4\n", "unload_strain < unload_at"),
        (
            HEAD + "20000,0,0,0,0.005,0.001,0.4\n20000,0.01,1,0,0.005,0.001,0.4\n"
            "40000,0,0,0,0.006,0.001,0.4\n40000,0.01,1,0,0.006,0.001,0.4\n",
            "the same at every sigma3",
        ),
        (HEAD + "20000,0,0,0,0.005,0.001,nan\n20000,0.01,1,0,0.005,0.001,nan\n", "not finite"),
        (  # a loop the model could only run beyond the curves (the shortest stress ends at 0.004)
            HEAD + "20000,0,0,0,0.005,0.001,0.4\n20000,0.01,1,0,0.005,0.001,0.4\n"
            "40000,0,0,0,0.005,0.001,0.4\n40000,0.004,1,0,0.005,0.001,0.4\n",
            r"unload_at 0.005\) must start inside the curves' strain range \(their last axial strain is 0.004",
        ),
    ],
)
def test_bad_loop_columns_are_refused_with_the_line(tmp_path, text, match):
    with pytest.raises(cal.TargetError, match=match):
        cal.load_target_csv(_write(tmp_path, text))


def test_unload_residuals_are_relative_and_weighted():
    t = cal.Target(
        curves={
            2e4: (np.array([0, 0.01]), np.array([0, 1.0]), None),
            4e4: (np.array([0, 0.01]), np.array([0, 2.0]), None),
        },
        unload={
            2e4: dict(at=0.005, strain=1e-3, poisson=0.4, modulus=4e6),
            4e4: dict(at=0.005, strain=1e-3, poisson=0.5, modulus=5e6),
        },
    )
    c = dict(unload_poisson=np.array([0.44, 0.45]), unload_modulus=np.array([4e6, 6e6]))
    r = residuals.unload_residuals(t, [2e4, 4e4], c, t.unload_values, 4.0)
    np.testing.assert_allclose(r, [2 * 0.1, 2 * -0.1, 0.0, 2 * 0.2])
    assert residuals.unload_residuals(t, [2e4, 4e4], c, [], 4.0).size == 0


def test_production_calibration_runs_the_targets_loop_and_reports_it(tmp_path):
    """A tiny target with a loop (30 mm, one stress): the model's runs repeat the target's loop (its
    values in the result beside the target's), the residuals carry one loop row per value and stress."""
    loop = dict(at=0.001, strain=2e-4)
    packs = cal.make_packings(SIZE, (0, 1, 2, 101), cache_dir=str(tmp_path / "packs"))
    tgt = cal.curves_target(
        packs[3:], SIZE, SIZE, [20e3], fit_strain=0.002, n_points=5, axial_strain=0.0025, unload_reload=loop
    )
    assert set(tgt.unload[20e3]) == {"at", "strain", "poisson", "modulus"} and math.isfinite(
        tgt.unload[20e3]["poisson"]
    )
    tgt.to_csv(tmp_path / "t.csv")
    lab = cal.load_target_csv(tmp_path / "t.csv")
    res = prod.calibrate_production(lab, model=MODEL(tmp_path), fit=cal.FitOptions(iters=1, restarts=0))
    u = res.to_json()["unload"]
    assert u["columns"] == ["poisson", "modulus"] and u["at"] == 0.001 and u["strain"] == 2e-4
    assert u["target"]["poisson"] == [lab.unload[20e3]["poisson"]] and len(u["model"]["poisson"]) == 1
    assert len(u["check_mean"]["modulus"]) == 1 and u["check_std"]["modulus"][0] >= 0
    with pytest.raises(ValueError, match="must start inside"):
        short = cal.Target(
            curves={20e3: (np.array([0, 0.0005]), np.array([0, 1e3]), None)},
            unload={20e3: dict(at=0.001, strain=2e-4, poisson=0.3)},
        )
        prod.calibrate_production(short, model=MODEL(tmp_path), fit=cal.FitOptions(iters=1))


@pytest.mark.parametrize(
    "argv, match",
    [
        (["t.csv", "--unload-reload"], "--unload-reload needs --write-in-silico"),
        (["--write-in-silico", "--macro", "m.csv", "--unload-reload"], "--unload-reload needs"),
        (["t.csv", "--write-in-silico", "--unload-reload", "--strain", "0.004"], "--strain must be larger"),
    ],
)
def test_cli_unload_reload_refusals_one_line_exit_2(argv, match, tmp_path, capsys, monkeypatch):
    from pembjax import cli

    monkeypatch.chdir(tmp_path)
    assert cli.main(["calibrate", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0]


def test_cli_refuses_a_loop_target_with_the_differentiable_model(tmp_path, capsys, monkeypatch):
    from pembjax import cli

    monkeypatch.chdir(tmp_path)
    (tmp_path / "t.csv").write_text(HEAD + "20000,0.0,0,0,0.005,0.001,0.4\n20000,0.01,9000,0.001,0.005,0.001,0.4\n")
    assert cli.main(["calibrate-gradient", "t.csv"]) == 2
    assert "fitted by 'pembjax calibrate'" in capsys.readouterr().err


@pytest.mark.parametrize("strain, keeps", [(0.008, True), (0.005, False), (0.003, False)])
def test_strain_keeps_a_loop_inside_its_range_and_refuses_one_outside(strain, keeps, tmp_path):
    """--strain (target.truncate) never drops the loop: kept when it starts inside the kept range,
    refused in one line (naming --strain and the loop) when it does not."""
    rows = "".join(f"20000,{e!r},{9e5 * e!r},0,0.005,0.001,0.4\n" for e in (0.0, 0.002, 0.004, 0.006, 0.008, 0.01))
    t = cal.load_target_csv(_write(tmp_path, HEAD + rows))
    if keeps:
        k = cal.truncate(t, strain)
        assert k.unload == t.unload and k.unload_values == ["poisson"]
        assert np.max(k.curves[20e3][0]) <= strain
    else:
        with pytest.raises(cal.TargetError, match=r"--strain .* ends before the target's unload-reload loop"):
            cal.truncate(t, strain)
