"""TrapdoorCase: one frozen dataclass as the library's options, the CLI's arguments and the checkpoint key
(no DEM run)."""

import argparse
import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from pembjax.errors import UsageError
from pembjax.scenes import trapdoor as T
from pembjax.scenes.trapdoor import case_cli, grid, grid_cli
from pembjax.scenes.trapdoor import cli as trapdoor_cli


def _changed(f, v):
    """Another valid value of field ``f`` (current value ``v``)."""
    if f.name == "sample_method":
        return "radius_expansion"
    if f.name == "reference":
        return "absolute"
    if f.name == "sample_kwargs":
        return {"stages": 3}
    if f.name == "contact_dtype":
        return "float32"
    if v is None:  # speed, grid_cell
        return 0.01
    if isinstance(v, bool):
        return not v
    if isinstance(v, int):
        return v + 1
    return v * 1.5


def test_every_field_but_the_analysis_ones_changes_the_key():
    base = T.TrapdoorCase()
    analysis = []
    for f in dataclasses.fields(T.TrapdoorCase):
        other = dataclasses.replace(base, **{f.name: _changed(f, getattr(base, f.name))})
        assert getattr(other, f.name) != getattr(base, f.name), f.name
        if other.key() == base.key():
            analysis.append(f.name)
    # the thresholds of the failure-surface analysis only: a finished checkpoint can be analysed again
    assert analysis == ["grid_cell", "f_external", "f_internal", "reference"] == list(T.case.analysis_options())


def test_key_content_is_that_of_case_version_1():
    """The key trapdoor_test wrote by hand before the case existed (so old checkpoint folders resume)."""
    x64 = bool(jnp.zeros(()).dtype == jnp.float64)
    assert T.CASE_VERSION == 2
    assert T.TrapdoorCase(s=0.16, b=0.05, h=0.2, stages=5, seed=3).key() == dict(
        s=0.16,
        b=0.05,
        h=0.2,
        delta_max=0.01725,
        speed=None,
        inertial_number_target=1e-4,
        lag_fraction=0.01,
        stages=5,
        hold=True,
        hold_tol=1e-3,
        hold_v_tol=1e-3,
        settle_frictionless=False,
        n_records=50,
        eq_tol=1e-4,
        v_tol=1e-4,
        max_settle_steps=200_000,
        kn=2.25e7,
        ks=1.5e7,
        mu=0.7,
        density=7600.0,
        damping=0.7,
        dt=2.1e-5,
        x64=x64,
        sample=dict(method="multilayer", seed=3, kwargs={}),
    )
    keys = list(T.TrapdoorCase().key())
    assert keys[-2:] == ["x64", "sample"] and keys[:3] == ["s", "b", "h"]
    # the mixed-precision mode enters the key only when set, so float64 keys stay those of version 1
    assert T.TrapdoorCase(contact_dtype="float32").key() == dict(T.TrapdoorCase().key(), contact_dtype="float32")


def test_a_given_sample_enters_the_key_by_its_checksum():
    pos, radii = np.array([[0.01, 0.01], [0.02, 0.01]]), np.array([0.004, 0.005])
    c = T.TrapdoorCase()
    k = c.key((pos, radii))
    assert set(k["sample"]) == {"given"}
    assert dataclasses.replace(c, seed=9).key((pos, radii)) == k  # method/seed unused then
    assert c.key((pos, radii * 1.01)) != k


def test_trapdoor_test_call_forms_build_the_same_case():
    a = T.make_case(0.1, 0.2, 0.03, stages=3)
    assert a == T.make_case(s=0.1, h=0.2, b=0.03, stages=3) == T.TrapdoorCase(s=0.1, h=0.2, b=0.03, stages=3)
    assert T.make_case(T.TrapdoorCase(s=0.1, h=0.2, b=0.03), stages=3) == a  # keywords override a case
    with pytest.raises(TypeError, match=r"unknown trapdoor option\(s\) \['stage'\]"):
        T.trapdoor_test(0.1, 0.2, 0.03, stage=3)
    with pytest.raises(TypeError, match=r"unknown trapdoor option\(s\) \['speeed'\]"):
        T.trapdoor_test(a, speeed=1.0)
    with pytest.raises(TypeError, match="both by position and by keyword"):
        T.make_case(0.1, s=0.2)
    with pytest.raises(TypeError, match="at most 3 positional"):
        T.make_case(0.1, 0.2, 0.03, 0.01)


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(stages=0), "stages"),
        (dict(n_records=0), "n_records"),
        (dict(reference="x"), "reference"),
        (dict(inertial_number_target=float("nan")), "inertial_number_target"),
        (dict(b=0.5), "b"),
        (dict(speed=float("inf")), "speed"),
    ],
)
def test_the_case_validates_itself(kw, name):
    with pytest.raises(ValueError, match=rf"^{name} must"):
        T.TrapdoorCase(**kw)


def test_the_case_keeps_its_own_copy_of_the_sample_keywords():
    kw = {"stages": 3}
    c = T.TrapdoorCase(sample_kwargs=kw)
    kw["stages"] = 4
    assert c.sample_kwargs == {"stages": 3}
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.stages = 2


def _args(*argv, command="trapdoor"):
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command")
    trapdoor_cli.register(sub)
    grid_cli.register(sub)
    return p.parse_args([command, *argv])


#: for each case field the CLI reaches: options that set it to a non-default value
CLI_CHANGES = dict(
    s=["--s", "0.3"],
    b=["--b", "0.05"],
    h=["--h", "0.3"],
    delta_max=["--delta", "0.01"],
    speed=["--speed", "0.02"],
    inertial_number_target=["--inertial-number", "1e-3"],
    sample_method=["--sample", "radius_expansion"],
    seed=["--seed", "4"],
    n_records=["--records", "20"],
    stages=["--stages", "4"],
    hold=["--no-hold"],
    settle_frictionless=["--settle-frictionless"],
    sample_kwargs=["--sample-options", '{"lift": 0.05}'],
)


def test_every_case_field_is_reachable_from_the_cli_or_deliberately_fixed():
    names = set(T.case.option_names())
    reach, fixed = set(case_cli.CASE_FROM_ARGS), set(case_cli.FIXED_BY_CLI)
    assert reach | fixed == names and not reach & fixed
    assert set(CLI_CHANGES) == reach
    base = case_cli.case_from_args(_args())
    assert base == T.TrapdoorCase(s=0.32, b=0.1, h=0.4, delta_max=0.01725)  # the CLI's defaults
    for name, argv in CLI_CHANGES.items():
        case = case_cli.case_from_args(_args(*argv))
        changed = [f.name for f in dataclasses.fields(case) if getattr(case, f.name) != getattr(base, f.name)]
        assert changed == [name], (argv, changed)
    # the grid's stored options (grid_parameters) are exactly the fields the CLI sets
    assert tuple(case_cli.CASE_FROM_ARGS) == grid.GRID_KEY_FIELDS
    g = _args("--s", "0.1,0.2", "--h", "0.05", "--stages", "3", command="trapdoor-grid")
    g.s, g.h, g.seed = [0.1, 0.2], [0.05], 0  # one grid case's values (cmd_trapdoor_grid sets the seed per case)
    case = case_cli.case_from_args(g, 0.2, 0.05)
    assert (case.s, case.h, case.stages) == (0.2, 0.05, 3)
    assert grid.grid_key(case) == dict(
        s=0.2,
        b=0.1,
        h=0.05,
        delta_max=0.01725,
        speed=None,
        inertial_number_target=1e-4,
        sample_method="multilayer",
        seed=0,
        n_records=50,
        stages=3,
        hold=True,
        settle_frictionless=False,
        sample_kwargs=None,
    )


def test_checkpoint_folder_is_keyed_by_the_case(tmp_path):
    c = T.TrapdoorCase(s=0.1, b=0.03, h=0.1)
    T.open_checkpoint_dir(str(tmp_path), c.key())
    T.open_checkpoint_dir(str(tmp_path), dataclasses.replace(c, f_external=0.2).key())  # analysis only
    with pytest.raises(UsageError, match="other parameters"):
        T.open_checkpoint_dir(str(tmp_path), dataclasses.replace(c, mu=0.5).key())


def test_a_grid_shares_lifts_between_the_heights_of_one_spacing_and_seed():
    cases = [T.TrapdoorCase(s=s, h=h, seed=seed) for s in (0.32, 0.45) for h in (0.1, 0.3, 0.6) for seed in (0, 1)]
    cases.append(T.TrapdoorCase(s=0.32, h=0.2, sample_method="radius_expansion"))
    flags = grid.shares_lifts(cases)
    assert flags == [c.h < 0.6 and c.sample_method == "multilayer" for c in cases]
    assert grid.shares_lifts(
        [T.TrapdoorCase(s=0.32, h=0.3, sample_kwargs=dict(v_tol=2e-3)), T.TrapdoorCase(s=0.32, h=0.2)]
    ) == [False, False]  # other compaction
    tall = T.TrapdoorCase(s=0.32, h=0.6)
    assert grid.estimated_cost(tall, own_lifts=2) < grid.estimated_cost(tall)


def test_estimated_cost_follows_the_case():
    c = T.TrapdoorCase(s=0.32, b=0.1, h=0.4)
    assert grid.estimated_cost(dataclasses.replace(c, h=0.6)) > grid.estimated_cost(c)
    assert grid.estimated_cost(dataclasses.replace(c, speed=1e-3)) > grid.estimated_cost(c)
    v = min(T.speed_for_inertial_number(1e-4, 0.4, 3.4e-3, 60e3), T.speed_for_lag(0.01 * 0.01725))
    assert grid.estimated_cost(c) == pytest.approx(0.32 * 0.4 * (250e3 + 0.01725 / (v * T.DT) + 60e3 * 4))


def test_no_library_module_of_the_trapdoor_imports_the_cli():
    import ast
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[1]
    files = sorted((root / "pembjax" / "scenes" / "trapdoor").glob("*.py")) + [root / "benchmarks" / "trapdoor.py"]
    assert len(files) == 14  # the modules of pembjax/scenes/trapdoor and the benchmark
    for path in files:
        if "cli" in path.stem:  # the CLI modules: cli, grid_cli, case_cli
            continue
        names = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                names |= {node.module or ""} | {f"{node.module}.{a.name}" for a in node.names}
            elif isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
        assert not {n for n in names if n.endswith((".cli", "_cli", "cli_common"))}, (path.name, names)
