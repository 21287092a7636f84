"""Damaged and foreign stored results are never reused silently (pembjax.store and all its users).

Every kind of stored file -- the runner's checkpoint, the multilayer compaction's lift checkpoint, the
trapdoor's checkpoint folder (case.json, sample, settling, lowering, hold), the calibration's sample
cache and ``pembjax reproduce``'s stage files and sample caches -- is truncated, bit-flipped, replaced by
random bytes or by a file of another key. Each must be refused with a message or recomputed with a
StoreWarning (and a recomputation gives the uninterrupted result bit-for-bit). Also: the runner refuses
non-integer step counts (it used to spin forever on 10.5), and the DEM refuses NaN/inf parameters.
Tiny scenes (24-72 disks, a few thousand steps).
"""

import json
import os
import shutil
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pembjax import dem, store
from pembjax.dem import engine
from pembjax.dem.initial_state import init_state
from pembjax.dem.run_checkpoints import checkpoint_key

from dem_helpers import RHO, lattice_packing


# ------------------------------------------------------------------ damage


def truncate(path):
    data = open(path, "rb").read()
    open(path, "wb").write(data[: len(data) // 2])


def flip(path):
    """Flip one bit of the payload: in an .npz the first array's data (past its .npy header), in a text
    file a character in the middle."""
    data = bytearray(open(path, "rb").read())
    i = data.find(b"\x93NUMPY")
    if i >= 0:
        header_len = int.from_bytes(data[i + 8 : i + 10], "little")
        at = i + 10 + header_len + 3
    else:
        at = len(data) // 2
    data[at] ^= 0x10
    open(path, "wb").write(bytes(data))


def random_bytes(path):
    open(path, "wb").write(np.random.default_rng(0).bytes(max(64, os.path.getsize(path))))


DAMAGE = {"truncated": truncate, "bit-flipped": flip, "random bytes": random_bytes}


def warned(record, path):
    """The StoreWarnings of ``record`` naming ``path``."""
    return [w for w in record if issubclass(w.category, store.StoreWarning) and str(path) in str(w.message)]


# ------------------------------------------------------------------ the store itself


def test_store_round_trip_and_every_kind_of_damage(tmp_path):
    key = dict(kind="t", version=1, size=0.0296, arr=np.arange(3.0), big=np.arange(1000.0), flag=True)
    arrays = dict(a=np.arange(12.0).reshape(3, 4), b=np.array([1, 2], np.int32))
    p = str(tmp_path / "x.npz")
    store.save(p, key, arrays, meta=dict(n=3, t=1.5, bad=float("nan")))
    got = store.load(p, key)
    assert got.meta == dict(n=3, t=1.5, bad="nan")
    assert set(got.arrays) == {"a", "b"} and all(np.array_equal(got.arrays[k], arrays[k]) for k in arrays)
    # a key differing in a float's last digits (0.0296 vs 0.03: the old cache's "30 mm") is another key
    with pytest.raises(store.StoreMismatch, match=r"size: stored 0.0296, wanted 0.03"):
        store.load(p, dict(key, size=0.03))
    with pytest.raises(store.StoreMismatch, match="big"):
        store.load(p, dict(key, big=np.arange(1000.0) + 1e-12))
    assert store.load(p, dict(key, size=0.03), on_mismatch="recompute") is None
    good = open(p, "rb").read()
    for name, damage in DAMAGE.items():
        open(p, "wb").write(good)
        damage(p)
        found, reason = store.read(p, key)
        assert found is None and reason.startswith("damaged"), (name, reason)
        with pytest.warns(store.StoreWarning, match="recomputing"):
            assert store.load(p, key) is None
    # a zip without the store's header (an older pembjax's file) and a header of another format version
    np.savez(p, a=np.zeros(2))
    assert "no store header" in store.read(p, key)[1]
    store.save(p, key, arrays)
    with np.load(p) as z:
        d = {k: z[k] for k in z.files}
    hdr = json.loads(str(d["__store__"]))
    hdr["format"] = store.FORMAT + 1
    np.savez(p, **{**d, "__store__": np.array(json.dumps(hdr))})
    assert "store format" in store.read(p, key)[1]
    # changing an array without updating the checksum
    hdr["format"] = store.FORMAT
    np.savez(p, **{**d, "a": d["a"] + 1, "__store__": np.array(json.dumps(hdr))})
    assert store.read(p, key)[1] == "damaged: checksum mismatch"


def test_json_store_round_trip_damage_and_valid_json(tmp_path):
    key = dict(kind="t", version=1, x=1.0)
    p = str(tmp_path / "x.json")
    store.save_json(p, key, dict(result=dict(E=0.5, curve=[0.1, 0.2]), config=dict(s=0.16)))
    doc = json.loads(open(p).read())  # a readable JSON document of the data
    assert doc["result"]["E"] == 0.5 and "__store__" in doc
    assert store.load_json(p, key)["result"]["curve"] == [0.1, 0.2]
    assert store.load_json(p, dict(key, x=2.0), on_mismatch="recompute") is None
    with pytest.raises(store.StoreMismatch, match="x: stored 1.0, wanted 2.0"):
        store.load_json(p, dict(key, x=2.0))
    text = open(p).read()
    open(p, "w").write(text.replace("0.5", "0.6"))  # an edited / flipped value: checksum
    with pytest.warns(store.StoreWarning, match="checksum"):
        assert store.load_json(p, key) is None
    for name, damage in DAMAGE.items():
        open(p, "w").write(text)
        damage(p)
        assert store.read_json(p, key)[0] is None, name
    with pytest.raises(ValueError):
        store.save_json(p, key, dict(E=float("nan")))  # never writes invalid JSON
    with pytest.raises(TypeError):
        store.canonical(dict(f=lambda x: x))  # a key never depends on repr()


# ------------------------------------------------------------------ runner checkpoints


@pytest.fixture(scope="module")
def small():
    pos, r = lattice_packing(5, 5)
    sc = dem.Scene(pos, r, density=RHO)
    sc.add_wall((0.0, 0.004), (0.05, 0.004), kind="plane")
    return sc.build(dt=2e-5)


def _run(small, path, n=300, params=None, **kw):
    cfg, st, pr = small
    return dem.run(
        cfg, st, pr if params is None else params, n, chunk=100, checkpoint=path, observe=_obs, observe_every=50, **kw
    )


def _obs(s):
    return s.wall_force[0, 1]


def test_runner_checkpoint_of_another_run_is_refused(small, tmp_path):
    cfg, st, pr = small
    p = str(tmp_path / "ck.npz")
    ref = _run(small, p)
    again = _run(small, p)  # the same call: the finished checkpoint, without stepping
    assert again.resumed and again.resumed_wall_time_s > 0
    assert np.array_equal(again.state.pos, ref.state.pos)
    assert np.array_equal(again.records["value"], ref.records["value"])
    before = open(p, "rb").read()
    # what used to return the stored result silently: more steps, other Params, other schedule/state
    for kw, what in (
        (dict(n=500), "n_steps: stored 300, wanted 500"),
        (dict(params=pr.replace(mu=jnp.zeros_like(pr.mu))), "params.mu: stored 0.7, wanted 0.0"),
        (dict(params=pr.replace(dt=jnp.asarray(1e-5))), "params.dt"),
        (dict(allow_unstable_dt=False, params=pr.replace(gravity=jnp.asarray([0.0, -1.0]))), "params.gravity"),
    ):
        with pytest.raises(ValueError, match=what):
            _run(small, p, **kw)
    with pytest.raises(store.StoreMismatch, match="chunk"):
        dem.run(cfg, st, pr, 300, chunk=50, checkpoint=p, observe=_obs, observe_every=50)
    with pytest.raises(store.StoreMismatch, match="initial_state"):
        dem.run(cfg, st.replace(pos=st.pos + 1e-6), pr, 300, chunk=100, checkpoint=p, observe=_obs, observe_every=50)
    with pytest.raises(store.StoreMismatch, match="observe"):
        dem.run(cfg, st, pr, 300, chunk=100, checkpoint=p, observe=lambda s: s.pos[0, 1], observe_every=50)
    assert open(p, "rb").read() == before  # a refused checkpoint is left as it was


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_damaged_runner_checkpoint_is_recomputed_with_a_warning(small, tmp_path, damage):
    p = str(tmp_path / "ck.npz")
    ref = _run(small, str(tmp_path / "ref.npz"))
    _run(small, p)
    DAMAGE[damage](p)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        got = _run(small, p)
    assert warned(rec, p), [str(w.message) for w in rec]
    assert got.resumed_wall_time_s == 0.0 and not got.resumed  # started over
    assert np.array_equal(got.state.pos, ref.state.pos)  # ... to the same bits
    assert np.array_equal(got.records["value"], ref.records["value"])
    assert (
        store.read(p, checkpoint_key(*small, n_steps=300, chunk=100, observe_every=50, observe=_obs, batched=False))[1]
        == "ok"
    )  # and rewrote it


# ------------------------------------------------------------------ item 1: step counts


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(n_steps=10.5), "n_steps"),
        (dict(n_steps=-1), "n_steps"),
        (dict(n_steps=10.0), "n_steps"),
        (dict(n_steps=True), "n_steps"),
        (dict(n_steps="10"), "n_steps"),
        (dict(chunk=0), "chunk"),
        (dict(chunk=-5), "chunk"),
        (dict(chunk=2.5), "chunk"),
        (dict(chunk=10.0), "chunk"),
        (dict(observe_every=0), "observe_every"),
        (dict(observe_every=5.0), "observe_every"),
        (dict(checkpoint_every=0), "checkpoint_every"),
        (dict(checkpoint_every=1.5), "checkpoint_every"),
        (dict(max_overlap=float("nan")), "max_overlap"),
    ],
)
def test_runner_refuses_non_integer_or_out_of_range_counts(small, kw, name):
    cfg, st, pr = small
    args = dict(n_steps=20, chunk=10)
    args.update(kw)
    n = args.pop("n_steps")
    with pytest.raises(ValueError, match=rf"^{name} must be"):
        dem.run(cfg, st, pr, n, observe=_obs, **args)


def test_runner_accepts_numpy_integers(small):
    cfg, st, pr = small
    res = dem.run(cfg, st, pr, np.int64(20), chunk=np.int32(10), observe=_obs, observe_every=np.int16(5))
    assert res.steps == 20 and res.records["value"].shape == (4,)


# ------------------------------------------------------------------ item 4: NaN / inf parameters

NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize(
    "name, value",
    [
        ("kn", NAN),
        ("kn", INF),
        ("ks", NAN),
        ("mu", NAN),
        ("damping", NAN),
        ("dt", NAN),
        ("dt", INF),
        ("beta_n", NAN),
        ("gravity", (0.0, NAN)),
        ("wall_kn", NAN),
        ("wall_mu", INF),
        ("servo_gain", NAN),
        ("servo_vmax", NAN),
        ("servo_stress", NAN),
        ("servo_length", NAN),
        ("wall_velocity", [[NAN, 0.0]]),
    ],
)
def test_make_params_refuses_nan_and_inf(small, name, value):
    cfg = small[0]
    with pytest.raises(ValueError, match=rf"^{name} must be in .* and finite; got"):
        engine.make_params(cfg, **{name: value})


def test_traced_parameters_are_not_checked(small):
    cfg = small[0]
    kn = jax.jit(lambda k: engine.make_params(cfg, kn=k).kn)(1e7)
    assert float(kn) == 1e7
    g = jax.grad(lambda k: engine.make_params(cfg, kn=k).kn * 2.0)(1e7)
    assert float(g) == 2.0


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(density=NAN), "density must be > 0 kg/m"),
        (dict(density=INF), "density must be > 0 kg/m"),
        (dict(density=None, mass=NAN), "mass must be > 0 kg and finite"),
        (dict(vel="nan"), "vel must be finite"),
        (dict(omega="nan"), "omega must be finite"),
        (dict(radius=NAN), "radius must be > 0 m and finite"),
        (dict(pos=NAN), "pos must be finite"),
        (dict(max_overlap=NAN), "max_overlap must be"),
    ],
)
def test_init_state_refuses_nan(small, kw, match):
    cfg = small[0]
    pos, r = lattice_packing(5, 5)
    args = dict(density=RHO, wall_p0=[[0.0, 0.004]], wall_p1=[[0.05, 0.004]])
    if "radius" in kw:
        r = r.copy()
        r[3] = kw.pop("radius")
    if "pos" in kw:
        pos = pos.copy()
        pos[4, 1] = kw.pop("pos")
    for k in ("vel", "omega"):
        if kw.get(k) == "nan":
            a = np.zeros((25, 2) if k == "vel" else 25)
            a[2] = NAN
            kw[k] = a
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        init_state(cfg, pos, r, **args)


def test_scene_and_timestep_refuse_nan(small):
    pos, r = lattice_packing(5, 5)
    bad = pos.copy()
    bad[6, 0] = NAN
    with pytest.raises(ValueError, match=r"^positions must be finite \[m\]; particle 6"):
        dem.Scene(bad, r, density=RHO).build()  # was: "cannot convert float NaN to integer"
    for kw in (
        dict(kn=NAN),
        dict(mu=NAN),
        dict(dt=NAN),
        dict(gravity=(0.0, INF)),
        dict(skin=NAN),
        dict(box=(0.0, NAN, 0.0, 1.0)),
    ):
        with pytest.raises(ValueError, match=f"^{next(iter(kw))} must be"):
            dem.Scene(pos, r, density=RHO).build(**kw)
    with pytest.raises(ValueError, match="density must be"):
        dem.Scene(pos, r, density=NAN).build()
    with pytest.raises(ValueError, match="vel must be finite"):
        dem.Scene(pos, r, density=RHO, velocities=np.full((25, 2), NAN)).build()
    cfg, st, pr = small
    # parameters set after make_params (a replace) are caught by the runner's time-step check
    for p, name in ((pr.replace(dt=jnp.asarray(NAN)), "dt"), (pr.replace(kn=jnp.asarray(NAN)), "kn")):
        with pytest.raises(ValueError, match=f"^{name} must be in"):
            dem.check_timestep(cfg, st, p)
        with pytest.raises(ValueError, match=f"^{name} must be in"):
            dem.run(cfg, st, p, 10, chunk=10, allow_unstable_dt=True)


# ------------------------------------------------------------------ the trapdoor's checkpoint folder

TRAP = dict(
    delta_max=2e-4, speed=0.01, stages=1, hold=True, hold_tol=0.5, hold_v_tol=1.0, eq_tol=0.5, v_tol=1.0, n_records=4
)


@pytest.fixture(scope="module")
def trap_sample():
    return lattice_packing(6, 12)  # 72 disks in a 40 mm wide cell


def _trap(sample, folder, **kw):
    from pembjax.scenes import trapdoor as T

    return T.trapdoor_test(0.04, 0.05, 0.01, **{**TRAP, **kw}, sample=sample, checkpoint_dir=str(folder))


@pytest.fixture(scope="module")
def trap_ref(trap_sample, tmp_path_factory):
    folder = tmp_path_factory.mktemp("trap_ref")
    res = _trap(trap_sample, folder)
    assert sorted(os.listdir(folder)) == ["case.json", "hold_0.npz", "lower_0.npz", "sample.npz", "settle.npz"]
    return res, folder


@pytest.mark.parametrize(
    "name, damage",
    [
        ("case.json", "truncated"),
        ("sample.npz", "bit-flipped"),
        ("settle.npz", "truncated"),
        ("lower_0.npz", "random bytes"),
        ("hold_0.npz", "bit-flipped"),
    ],
)
def test_damaged_trapdoor_checkpoint_file_is_recomputed_with_a_warning(trap_sample, trap_ref, tmp_path, name, damage):
    ref, ref_folder = trap_ref
    folder = tmp_path / "ck"
    shutil.copytree(ref_folder, folder)
    DAMAGE[damage](str(folder / name))
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        got = _trap(trap_sample, folder)
    assert warned(rec, folder / name), [str(w.message) for w in rec]
    phase = {"sample.npz": "sample", "settle.npz": "settle", "lower_0.npz": "lower_0"}.get(name)
    if phase:  # that phase was run again, the others read back
        assert phase not in got.checkpoint["resumed"]
    assert len(got.checkpoint["resumed"]) >= 2
    for k in ("positions_end", "efficacy", "held_efficacy", "delta"):
        assert np.array_equal(getattr(got, k), getattr(ref, k)), k
    # and the file is sound again: a further rerun reads every phase back
    again = _trap(trap_sample, folder)
    assert set(again.checkpoint["resumed"]) == {"sample", "settle", "lower_0"}


def test_trapdoor_checkpoint_files_of_another_run_are_refused(trap_sample, trap_ref, tmp_path):
    _, ref_folder = trap_ref
    with pytest.raises(ValueError, match=r"other parameters \(case.mu: stored 0.7, wanted 0.3\)"):
        _trap(trap_sample, ref_folder, mu=0.3)
    other = _trap(trap_sample, tmp_path / "fast", speed=0.02)
    folder = tmp_path / "mixed"
    shutil.copytree(ref_folder, folder)
    shutil.copy(tmp_path / "fast" / "lower_0.npz", folder / "lower_0.npz")  # a file of another run
    with pytest.raises(store.StoreMismatch, match=r"lower_0.npz was written with other settings \("):
        _trap(trap_sample, folder)
    assert other.speed != trap_ref[0].speed


# ------------------------------------------------------------------ the multilayer compaction's lifts

ML = dict(max_equilibrium_steps=2000, mix_steps=500, chunk=500)


class _Stop(Exception):
    pass


def test_multilayer_lift_checkpoint_faults(tmp_path, monkeypatch):
    from pembjax.samples import multilayer as compaction

    ck = str(tmp_path / "lifts.npz")
    real = compaction.random_packing
    origins = []

    def spy(*a, origin=(0.0, 0.0), **kw):
        origins.append(origin[1])
        if origin[1] > 0:
            raise _Stop
        return real(*a, origin=origin, **kw)

    monkeypatch.setattr(compaction, "random_packing", spy)
    with pytest.raises(_Stop):  # killed while generating lift 2: lift 1 is saved
        compaction.multilayer_compaction(0.03, 0.02, 0.01, seed=0, checkpoint=ck, **ML)
    assert store.peek_meta(ck)["lifts_done"] == 1
    good = open(ck, "rb").read()

    def stop_at_first_lift(*a, origin=(0.0, 0.0), **kw):  # from now on: note where it starts, stop
        origins.append(origin[1])
        raise _Stop

    monkeypatch.setattr(compaction, "random_packing", stop_at_first_lift)

    def first_origin(**kw):
        origins.clear()
        with pytest.raises(_Stop):
            compaction.multilayer_compaction(0.03, 0.02, 0.01, seed=0, checkpoint=ck, **{**ML, **kw})
        return origins[0]

    assert first_origin() > 0  # a sound checkpoint: resumes at lift 2
    for name, damage in DAMAGE.items():
        open(ck, "wb").write(good)
        damage(ck)
        with pytest.warns(store.StoreWarning, match="lifts.npz"):
            assert first_origin() == 0.0, name  # damaged: starts over at lift 1, with a warning
    open(ck, "wb").write(good)
    for kw in (dict(seed=1), dict(dt=2e-5), dict(chunk=250)):
        with pytest.raises(store.StoreMismatch, match="lifts.npz was written with other settings"):
            compaction.multilayer_compaction(0.03, 0.02, 0.01, checkpoint=ck, **{**ML, "seed": 0, **kw})


# ------------------------------------------------------------------ the calibration's sample cache


def test_calibration_sample_cache_is_keyed_exactly_and_recovers(tmp_path, monkeypatch):
    from pembjax.samples import compaction
    from pembjax.samples import packings as T

    calls = []

    def fake_sample(width, height, n_target=0.18, seed=0, **kw):
        calls.append((width, seed, kw))
        rng = np.random.default_rng(seed)
        return rng.random((5, 2)) * width, np.full(5, width / 20), {}

    monkeypatch.setattr(compaction, "radius_expansion", fake_sample)
    cache = str(tmp_path / "cache")
    (a,) = T.make_packings(0.03, (0,), cache_dir=cache)
    (b,) = T.make_packings(0.03, (0,), cache_dir=cache)
    assert len(calls) == 1 and np.array_equal(a[0], b[0])  # reused for the same settings
    (c,) = T.make_packings(0.0296, (0,), cache_dir=cache)  # used to reuse the 30 mm sample
    assert len(calls) == 2 and c[1][0] == 0.0296 / 20
    T.make_packings(0.03, (0,), cache_dir=cache, porosity=0.2)
    T.make_packings(0.03, (0,), cache_dir=cache, stages=3)  # options are part of the key too
    assert len(calls) == 4 and len(os.listdir(cache)) == 4
    (path,) = [
        os.path.join(cache, f)
        for f in os.listdir(cache)
        if f.startswith("biaxial_30mm")
        and store.read(os.path.join(cache, f), T.sample_cache_key(0.03, 0, 0.18, {}))[1] == "ok"
    ]
    for name, damage in DAMAGE.items():
        damage(path)
        with pytest.warns(store.StoreWarning, match="calibration sample cache"):
            (d,) = T.make_packings(0.03, (0,), cache_dir=cache)  # was: BadZipFile on every run
        assert np.array_equal(d[0], a[0]), name
        assert store.read(path, T.sample_cache_key(0.03, 0, 0.18, {}))[1] == "ok"  # rewritten
    n = len(calls)
    T.make_packings(0.03, (0,), cache_dir=cache, force=True)
    assert len(calls) == n + 1
    assert not [f for f in os.listdir(cache) if ".tmp" in f]  # atomic writes leave no temporaries


# ------------------------------------------------------------------ reproduce's sample caches and stages


def test_reproduce_sample_caches_refuse_damage_and_force_remakes(tmp_path, monkeypatch):
    from pembjax.scenes import biaxial as B
    from pembjax.scenes import reproduce as R
    from pembjax.scenes import trapdoor as T

    made, used = [], []

    def fake_sample(s, h, **kw):
        made.append((s, h, kw.get("seed")))
        return np.full((4, 2), s), np.full(4, h / 10), {}

    def stop(*a, **kw):
        used.append(kw.get("sample", a[:2]))
        raise _Stop

    monkeypatch.setattr(T, "trapdoor_sample", fake_sample)
    monkeypatch.setattr(T, "trapdoor_test", stop)
    monkeypatch.setattr(
        B,
        "biaxial_sample",
        lambda size, por, seed=0, **kw: fake_sample(size, size, seed=seed)[:2] + ({"porosity": por},),
    )
    monkeypatch.setattr(B, "biaxial_test", stop)
    out = str(tmp_path)
    os.makedirs(os.path.join(out, "stages"))
    cfgs = R.make_config("tiny")
    # (the trapdoor cases' samples are the trapdoor's own checkpoints: tests/test_trapdoor_resume.py)
    stages = (("biaxial", R.stage_biaxial, "biaxial_sample.npz"),)

    def call(name, fn, cfg=None, force=False):
        with pytest.raises(_Stop):
            fn(cfg or cfgs[name], out, progress=False, force=force)

    for name, fn, file in stages:
        path = os.path.join(out, "stages", file)
        made.clear()
        call(name, fn)
        call(name, fn)
        assert len(made) == 1  # made once, read back once
        call(name, fn, force=True)
        assert len(made) == 2  # --force: made again without reading
        call(name, fn, cfg=dict(cfgs[name], seed=3))
        assert len(made) == 3 and made[-1][2] == 3  # another key: made again (the documented behaviour)
        call(name, fn)
        assert len(made) == 4
        for dname, damage in DAMAGE.items():
            damage(path)
            with pytest.warns(store.StoreWarning, match=file):
                call(name, fn)  # was: BadZipFile on every rerun, --force included
            call(name, fn)  # rewritten: read back
        assert len(made) == 4 + len(DAMAGE)
        damage(path)
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            call(name, fn, force=True)  # --force never even reads the damaged file
        assert not warned(rec, path) and len(made) == 5 + len(DAMAGE)


def test_reproduce_stage_files_are_keyed_and_checked(tmp_path):
    from pembjax.scenes import reproduce as R

    out = str(tmp_path)
    os.makedirs(os.path.join(out, "stages"))
    cfg = R.make_config("tiny")["models"]
    R.save_stage(out, "models", cfg, dict(config=cfg, result=dict(E=0.5, theta=None), timing=dict(wall_s=1.0)))
    assert R.load_stage(out, "models", cfg)["result"] == dict(E=0.5, theta=None)
    assert R.load_stage(out, "models", dict(cfg, extra=1)) is None  # another setting: redone
    p = R.stage_path(out, "models")
    good = open(p, "rb").read()
    for name, damage in DAMAGE.items():
        open(p, "wb").write(good)
        damage(p)
        with pytest.warns(store.StoreWarning, match="models.json"):
            assert R.load_stage(out, "models", cfg) is None, name
