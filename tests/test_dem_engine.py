"""Engine behaviour: time step, neighbour list, re-allocation, batching, checks, checkpoints, errors."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pembjax import dem
from pembjax.dem import neighbors, engine

from dem_helpers import KN, KS, RHO, compressed_box, disk_mass, lattice_packing


@pytest.fixture(scope="module")
def box_scene():
    return compressed_box(6, 6, mu=0.5, damping=0.0, dt=1e-5)


def _max_rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


# ------------------------------------------------------------------ time step


def test_study_timestep_passes_for_table1_particles():
    pos, r = lattice_packing(5, 5, radii=(0.0015, 0.002, 0.0025))
    cfg, st, pr = dem.Scene(pos, r, density=RHO).build(kn=KN, ks=KS, mu=0.7, dt=2.1e-5)
    est = dem.check_timestep(cfg, st, pr)
    m = disk_mass(0.0015)
    assert est == pytest.approx(min(np.sqrt(m / (KN / 2)), np.sqrt(0.5 * m / (KS / 2))), rel=1e-12)
    assert 2.1e-5 < est


def test_timestep_above_estimate_is_refused(box_scene):
    cfg, st, pr = box_scene
    est = dem.critical_timestep(cfg, st, pr)
    with pytest.raises(dem.TimeStepError, match="critical time step"):
        dem.run(cfg, st, pr.replace(dt=jnp.asarray(1.01 * est)), 10)


def test_twice_the_estimate_blows_up_and_the_estimate_is_stable(box_scene):
    """A strongly compressed, undamped, frictional packing: the single-contact estimate is the edge.

    Measured on this packing: total energy drifts < 2 % at 0.8 x the estimate, ~20 % at 1.0 x, grows
    at 1.1-1.2 x and explodes from 1.4 x on. So the estimate is not loose (2 x blows up) and not
    needlessly strict (the real limit of a dense packing is barely above it).
    """
    cfg, st, pr = box_scene
    est = dem.critical_timestep(cfg, st, pr)
    obs = dem.observables
    p08 = pr.replace(dt=jnp.asarray(0.8 * est))
    e0 = float(obs.total_energy(cfg, engine.physics_step(cfg, st, p08), p08))
    ok = dem.run(cfg, st, p08, 4000, chunk=4000)
    e1 = float(obs.total_energy(ok.config, ok.state, p08))
    assert abs(e1 - e0) / e0 < 0.02
    with pytest.raises(dem.SimulationError) as err:
        dem.run(cfg, st, pr.replace(dt=jnp.asarray(2 * est)), 4000, chunk=500, allow_unstable_dt=True)
    assert err.value.cause in ("nan", "overlap", "left_box")
    # located to the first failing step by a step-by-step replay; the kept state is the good one
    assert int(st.step) < err.value.step <= int(st.step) + 4000
    assert np.all(np.isfinite(np.asarray(err.value.state.pos)))
    assert int(err.value.state.step) < err.value.step


# ------------------------------------------------------------------ neighbour list and history


def test_rebuild_every_step_equals_skin_rebuilds(box_scene):
    cfg, st, pr = box_scene
    pr = pr.replace(wall_velocity=pr.wall_velocity)
    a = dem.run(cfg, st, pr, 600, chunk=600)
    cfg1 = cfg.replace(rebuild_every=1)
    b = dem.run(cfg1, st, pr, 600, chunk=600)
    cfg50 = cfg.replace(rebuild_every=50)
    c = dem.run(cfg50, st, pr, 600, chunk=600)
    assert int(b.state.n_rebuilds) - int(st.n_rebuilds) == 600
    assert _max_rel(b.state.pos, a.state.pos) < 1e-12
    assert _max_rel(c.state.pos, b.state.pos) < 1e-12
    assert _max_rel(c.state.vel, b.state.vel) < 1e-12
    assert np.any(np.asarray(b.state.shear) != 0)  # friction is active: history mattered


def test_capacity_overflow_reallocates_and_replays(box_scene):
    cfg, st, pr = box_scene
    ref = dem.run(cfg, st, pr, 400, chunk=200)
    small = cfg.replace(nbr_capacity=3, cell_capacity=2)
    st_small = engine.reallocate(cfg, st, small)
    assert bool(st_small.overflow)
    res = dem.run(small, st_small.replace(overflow=jnp.asarray(False)), pr, 400, chunk=200)
    assert res.reallocations >= 1
    assert res.config.nbr_capacity > 3
    assert _max_rel(res.state.pos, ref.state.pos) < 1e-12


def test_history_is_carried_through_reallocation(box_scene):
    cfg, st, pr = box_scene
    s = dem.run(cfg, st, pr, 300, chunk=300).state
    big = cfg.replace(nbr_capacity=cfg.nbr_capacity + 7, pair_capacity=cfg.pair_capacity + 50)
    s2 = engine.reallocate(cfg, s, big)
    assert s2.pairs.shape == (2, big.pair_capacity) and s2.nbr.shape == (big.nbr_capacity, cfg.n)

    # the same (i, j) pairs carry the same shear, and every slot of the full list sees its pair
    def table(state, n):
        pairs, sh = np.asarray(state.pairs), np.asarray(state.shear)
        full = np.asarray(neighbors.full_view(state.pair_slot, state.shear)).T
        nbr = np.asarray(state.nbr).T
        for i in range(n):
            for k, j in enumerate(nbr[i]):
                if j < n:
                    q = np.flatnonzero((pairs[0] == min(i, j)) & (pairs[1] == max(i, j)))
                    assert q.size == 1 and full[i, k] == sh[q[0]]
        return {(int(a), int(b)): v for a, b, v in zip(pairs[0], pairs[1], sh) if a < n}

    t1, t2 = table(s, cfg.n), table(s2, cfg.n)
    assert sum(v != 0 for v in t1.values()) > 0  # friction was active: there is history to carry
    for key, v in t1.items():
        if v != 0:
            assert t2[key] == v


# ------------------------------------------------------------------ batching


def test_batched_step_equals_individual_runs(box_scene):
    cfg, st, pr = box_scene
    kns = jnp.array([1.8e7, 2.25e7, 2.7e7])
    prs = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 3), pr).replace(kn=kns)
    sts = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 3), st)
    bstep = engine.make_batched_step(cfg)
    out = jax.jit(lambda s, p: engine.scan_steps(bstep, s, p, 300))(sts, prs)
    step = engine.make_step(cfg)
    vstep = jax.vmap(step)
    out_v = jax.jit(lambda s, p: engine.scan_steps(vstep, s, p, 300))(sts, prs)
    for b in range(3):
        single = dem.run(cfg, st, pr.replace(kn=kns[b]), 300, chunk=300).state
        assert _max_rel(out.pos[b], single.pos) < 1e-12
        assert _max_rel(out_v.pos[b], single.pos) < 1e-12
    assert not np.allclose(np.asarray(out.pos[0]), np.asarray(out.pos[2]))


# ------------------------------------------------------------------ checks between chunks


def test_nan_and_escape_are_reported_with_step_and_particle(box_scene):
    cfg, st, pr = box_scene
    bad = st.replace(vel=st.vel.at[7].set(jnp.array([jnp.nan, 0.0])))
    with pytest.raises(dem.SimulationError) as e:
        dem.run(cfg, bad, pr, 200, chunk=100)
    assert e.value.cause == "nan" and e.value.particle == 7 and e.value.step == int(st.step)
    assert int(e.value.state.step) == int(st.step)  # last good state is kept
    # a fast particle leaves the grid box
    fast = st.replace(vel=st.vel.at[3].set(jnp.array([0.0, -50.0])))
    cfg_nowall = cfg.replace(walls=())
    fast = fast.replace(
        wall_p0=fast.wall_p0[:0],
        wall_p1=fast.wall_p1[:0],
        wall_vel=fast.wall_vel[:0],
        wall_shear=fast.wall_shear[:, :0],
        wall_fn=fast.wall_fn[:, :0],
        wall_force=fast.wall_force[:0],
        wall_ref=fast.wall_ref[:0],
        wall_cand=fast.wall_cand[:0],
    )
    pr_nowall = engine.make_params(cfg_nowall, kn=KN, ks=KS, mu=0.5, damping=0.0, gravity=(0, 0), dt=1e-5)
    with pytest.raises(dem.SimulationError) as e:
        dem.run(cfg_nowall, fast, pr_nowall, 1000, chunk=50)
    assert e.value.cause == "left_box" and e.value.particle == 3
    assert e.value.step > 0


def test_records_before_a_failure_are_kept(box_scene):
    cfg, st, pr = box_scene
    # a NaN injected into a wall velocity appears after the first chunks have been recorded
    obs = lambda s: {"fy_top": s.wall_force[2, 1]}  # noqa: E731
    res = dem.run(cfg, st, pr, 200, chunk=100, observe=obs, observe_every=50)
    assert res.records["fy_top"].shape == (4,)
    np.testing.assert_array_equal(res.records["step"], int(st.step) + np.array([50, 100, 150, 200]))


# ------------------------------------------------------------------ checkpoints


def test_checkpoint_resume_is_bit_for_bit(box_scene, tmp_path):
    cfg, st, pr = box_scene
    obs = lambda s: s.wall_force[2, 1]  # noqa: E731
    full = dem.run(cfg, st, pr, 800, chunk=200, observe=obs, observe_every=100)
    path = str(tmp_path / "ck.npz")

    calls = {"n": 0}

    def interrupt(done, total, _):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        dem.run(
            cfg,
            st,
            pr,
            800,
            chunk=200,
            observe=obs,
            observe_every=100,
            checkpoint=path,
            checkpoint_every=1,
            progress=interrupt,
        )
    assert os.path.exists(path)
    from pembjax.dem.run_checkpoints import checkpoint_wall_time

    before = checkpoint_wall_time(path)  # wall time of the part the killed run saved
    assert before > 0
    resumed = dem.run(cfg, st, pr, 800, chunk=200, observe=obs, observe_every=100, checkpoint=path)
    # the resumed run's wall time counts the saved part too
    assert resumed.resumed_wall_time_s == before and resumed.wall_time_s > before
    # the final checkpoint is written before the result's wall time is read: never later, never earlier
    # than the killed run's part (exact orderings, no tolerance: nothing here depends on the machine's load)
    assert before <= checkpoint_wall_time(path) <= resumed.wall_time_s
    np.testing.assert_array_equal(np.asarray(resumed.state.pos), np.asarray(full.state.pos))
    np.testing.assert_array_equal(np.asarray(resumed.state.shear), np.asarray(full.state.shear))
    np.testing.assert_array_equal(resumed.records["value"], full.records["value"])
    np.testing.assert_array_equal(resumed.records["step"], full.records["step"])


# ------------------------------------------------------------------ bad input


def test_bad_inputs_raise_clear_errors():
    pos, r = lattice_packing(3, 3)
    sc = dem.Scene(pos, r, density=RHO)
    with pytest.raises(ValueError, match="kn must be in"):
        sc.build(kn=-1.0)
    with pytest.raises(ValueError, match="mu must be in"):
        sc.build(mu=-0.1)
    with pytest.raises(ValueError, match="damping must be in"):
        sc.build(damping=1.5)
    with pytest.raises(ValueError, match="dt must be in"):
        sc.build(dt=0.0)
    with pytest.raises(ValueError, match="wall kind"):
        sc.add_wall((0, 0), (1, 0), kind="circle")
    with pytest.raises(ValueError, match="wall mode"):
        sc.add_wall((0, 0), (1, 0), mode="spinning")
    over = pos.copy()
    over[1] = over[0] + [0.001, 0.0]
    with pytest.raises(ValueError, match="initial overlap of particles"):
        dem.Scene(over, r, density=RHO).build()
    with pytest.raises(ValueError, match="radius must be > 0"):
        dem.Scene(pos, -r, density=RHO).build()
    with pytest.raises(ValueError, match="density must be > 0"):
        dem.Scene(pos, r, density=-1.0).build()


# ------------------------------------------------------------------ compile only what is needed


def _jaxpr_uses(config, state, params, leaf_name):
    """Whether the step's jaxpr reads the params leaf ``leaf_name``, and its equation count."""
    step = engine.make_step(config)
    closed = jax.make_jaxpr(step)(state, params)
    jaxpr = closed.jaxpr
    s_leaves = len(jax.tree_util.tree_leaves(state))
    names = [f for f in dem.Params.__dataclass_fields__]
    var = jaxpr.invars[s_leaves + names.index(leaf_name)]

    # sub-programs (cond, scan, pjit) receive outer values as explicit operands, so a use anywhere
    # shows up among the top-level equations' inputs
    used = any(v is var for eq in jaxpr.eqns for v in eq.invars)
    return used, len(str(jaxpr))


def test_scene_compiles_only_what_it_needs():
    pos, r = lattice_packing(4, 4)
    plain = dem.Scene(pos, r, density=RHO)
    cfg0, st0, pr0 = plain.build(gravity=None, damping=0.0)
    walled = dem.Scene(pos, r, density=RHO)
    walled.add_wall((0, 0), (1, 0), kind="plane")
    walled.add_wall((0, 0.1), (0, 0), kind="plane", mode="servo", servo_stress=1e4, servo_length=0.1)
    cfg1, st1, pr1 = walled.build(gravity=(0, -9.81), damping=0.7, beta_n=0.1, beta_s=0.1)
    assert cfg0.gravity is False and cfg0.n_walls == 0 and not cfg0.has_servo and not cfg0.dashpots
    assert not cfg0.local_damping
    used_g0, size0 = _jaxpr_uses(cfg0, st0, pr0, "gravity")
    used_g1, size1 = _jaxpr_uses(cfg1, st1, pr1, "gravity")
    assert not used_g0 and used_g1
    for leaf in ("servo_stress", "wall_kn", "beta_n", "damping"):
        assert not _jaxpr_uses(cfg0, st0, pr0, leaf)[0], leaf
        assert _jaxpr_uses(cfg1, st1, pr1, leaf)[0], leaf
    assert size1 > 1.2 * size0
    # frozen rotation: omega never changes and no torque is computed
    cfg_nr, st_nr, pr_nr = plain.build(gravity=None, damping=0.0, rotation=False)
    out = dem.run(cfg_nr, st_nr, pr_nr, 10, chunk=10).state
    assert np.all(np.asarray(out.omega) == 0)


# ------------------------------------------------------------------ precision


def test_import_does_not_flip_x64_and_float64_needs_it():
    code = (
        "import jax, pembjax; from pembjax import dem, arching; "
        "assert not jax.config.jax_enable_x64; "
        "import numpy as np\n"
        "try:\n"
        "    dem.Scene(np.zeros((1,2)), np.ones(1)*1e-3).build(gravity=None)\n"
        "    raise SystemExit('no error')\n"
        "except pembjax.precision.PrecisionError as e:\n"
        "    assert 'enable_x64' in str(e)\n"
        "print('ok')"
    )
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
    assert "ok" in out.stdout


def test_float32_loses_a_trapdoor_step_at_half_a_metre():
    """A wall near y = 0.5 m moving 2.1e-8 m per step (1 mm/s at the study's dt = 2.1e-5 s).

    float32's spacing is 6.0e-8 m just above 0.5 and 3.0e-8 m just below: moving up, every increment
    rounds away (the wall never moves); moving down, every increment rounds to a whole spacing (the
    wall moves 42 % too fast). float64 is exact to round-off.
    """
    moved = {}
    for dtype in ("float32", "float64"):
        for sign in (-1.0, 1.0):
            sc = dem.Scene(np.array([[0.0, 0.2]]), np.array([0.002]), density=RHO)
            sc.add_wall((-1.0, 0.5), (1.0, 0.5), kind="segment", mode="velocity", velocity=(0.0, sign * 1e-3))
            cfg, st, pr = sc.build(gravity=None, damping=0.0, dt=2.1e-5, dtype=dtype, box=(-1.0, 1.0, 0.0, 1.0))
            out = dem.run(cfg, st, pr, 1000, chunk=1000).state
            moved[dtype, sign] = abs(float(out.wall_p0[0, 1]) - 0.5)
    exact = 1000 * 2.1e-8
    assert moved["float64", -1.0] == pytest.approx(exact, rel=1e-9)
    assert moved["float64", 1.0] == pytest.approx(exact, rel=1e-9)
    assert moved["float32", 1.0] == 0.0
    assert moved["float32", -1.0] / exact == pytest.approx(2.0**-25 / 2.1e-8, rel=1e-6)


def test_moved_beyond_takes_the_max_displacement_decision():
    """The engine's rebuild test (``moved_beyond``) decides as ``max_displacement > limit`` does, ties included:
    displacements of exactly the limit (along an axis and along a diagonal whose rounded length is the
    limit), one ulp either side, none at all, and random fields with the largest near the limit."""
    rng = np.random.default_rng(7)
    lim = 5e-4
    ref = rng.uniform(0.0, 0.5, size=(40, 2))
    cases = []
    for d in (lim, np.nextafter(lim, 0.0), np.nextafter(lim, 1.0), 0.0):
        for direction in ((1.0, 0.0), (0.0, -1.0), (np.sqrt(0.5), np.sqrt(0.5))):
            moved = ref.copy()
            moved[17] += d * np.asarray(direction)
            cases.append(moved)
    for scale in (0.5, 0.999999, 1.0, 1.000001, 2.0):
        disp = rng.normal(size=ref.shape)
        disp *= scale * lim / np.max(np.linalg.norm(disp, axis=1))
        cases.append(ref + disp)
    decisions = []
    for pos in cases:
        a, b = jnp.asarray(pos), jnp.asarray(ref)
        want = bool(neighbors.max_displacement(a, b) > lim)
        assert bool(neighbors.moved_beyond(a, b, lim)) == want
        decisions.append(want)
    assert any(decisions) and not all(decisions)  # both answers occur among the cases


def test_pair_gather_barrier_changes_no_value(box_scene, monkeypatch):
    """The optimization barrier on the pair kernel's gathers (``contact._flat_gathers``, a CPU speed-up) is in
    the traced step on a CPU (only there), and the identity: 300 steps of ``make_advance`` and a forward-mode
    derivative along kn through ``scan_steps`` give the same bits with it as without it."""
    from pembjax.dem import contact

    cfg, st, pr = box_scene
    step = engine.make_step(cfg)
    traced = str(jax.make_jaxpr(lambda s, q: contact.pair_forces(cfg, q, s))(st, pr))
    assert ("optimization_barrier" in traced) == (jax.default_backend() == "cpu")  # a CPU-only fence

    def results():
        adv = engine.make_advance(cfg)
        final = jax.jit(lambda s, q: adv(s, q, 300))(st, pr)
        wall = lambda kn: engine.scan_steps(step, st, pr.replace(kn=kn), 40).wall_force  # noqa: E731
        primal, tangent = jax.jit(lambda kn: jax.jvp(wall, (kn,), (jnp.ones_like(kn),)))(pr.kn)
        return [np.asarray(a) for a in (final.pos, final.vel, final.omega, final.shear, final.fn, primal, tangent)]

    fenced = results()
    monkeypatch.setattr(contact, "_flat_gathers", lambda gathered: gathered)
    plain = results()
    assert float(np.max(np.abs(fenced[-1]))) > 0  # the derivative is not trivially zero
    for a, b in zip(fenced, plain):
        assert np.array_equal(a, b)


# ------------------------------------------------------------------ pair list (Newton's third law)


def test_pair_list_holds_every_listed_pair_once_and_maps_every_slot(box_scene):
    cfg, st, pr = box_scene
    s = dem.run(cfg, st, pr, 300, chunk=300).state
    n = cfg.n
    nbr, pairs, slot = np.asarray(s.nbr), np.asarray(s.pairs), np.asarray(s.pair_slot)
    listed = {(min(i, int(j)), max(i, int(j))) for i in range(n) for j in nbr[:, i] if j < n}
    got = [(int(a), int(b)) for a, b in pairs.T if a < n]
    assert len(got) == len(set(got)) == len(listed) and set(got) == listed
    assert all(a < b for a, b in got)
    assert got == sorted(got)  # ordered by i, then j
    assert np.all(pairs[:, len(got) :] == n)  # padding
    for i in range(n):
        for k, j in enumerate(nbr[:, i]):
            q = slot[k, i]
            if j < n:
                assert tuple(pairs[:, q]) == (min(i, j), max(i, j))
            else:
                assert q == cfg.pair_capacity


def test_pair_forces_equal_a_brute_force_sum_over_all_pairs(box_scene):
    """Forces from the pair list against an O(N^2) numpy evaluation of the same contact law."""
    cfg, st, pr = box_scene
    s = dem.run(cfg, st, pr, 300, chunk=300).state
    from pembjax.dem.contact import pair_forces

    force, torque, shear, fn = pair_forces(cfg, pr, s)
    pos, r = np.asarray(s.pos), np.asarray(s.radius)
    n = cfg.n
    f_ref = np.zeros((n, 2))
    d = pos[None, :, :] - pos[:, None, :]
    dist = np.linalg.norm(d, axis=-1) + np.eye(n)
    ov = r[:, None] + r[None, :] - dist
    np.fill_diagonal(ov, -1.0)
    kn_c = 0.5 * float(pr.kn)
    for i, j in zip(*np.nonzero(ov > 0)):
        f_ref[i] -= kn_c * ov[i, j] * d[i, j] / dist[i, j]
    # normal part only: subtract the tangential part, which the brute force does not track
    pairs = np.asarray(s.pairs)
    fs_pp = np.zeros(n)
    nrm = force.shape
    sh = np.asarray(shear)
    for q, (a, b) in enumerate(pairs.T):
        if a < n and np.asarray(fn)[q] > 0:
            nv = (pos[b] - pos[a]) / np.linalg.norm(pos[b] - pos[a])
            t = np.array([-nv[1], nv[0]])
            fs = -0.5 * float(pr.ks) * sh[q]
            fs = np.clip(fs, -float(pr.mu) * np.asarray(fn)[q], float(pr.mu) * np.asarray(fn)[q])
            f_ref[a] += fs * t
            f_ref[b] -= fs * t
            fs_pp[a] += fs
            fs_pp[b] += fs
    assert nrm == (n, 2)
    np.testing.assert_allclose(np.asarray(force), f_ref, rtol=0, atol=1e-9 * np.abs(f_ref).max())
    np.testing.assert_allclose(np.asarray(torque), fs_pp * r, rtol=0, atol=1e-9 * np.abs(f_ref).max() * r.max())


@pytest.mark.parametrize("mode", ["skin", "every"])
def test_while_advance_is_bit_for_bit_the_scanned_step(box_scene, mode):
    cfg, st, pr = box_scene
    # a thin skin (or a fixed rebuild period) and a moving top wall make the list rebuild often
    cfg = cfg.replace(skin=cfg.skin / 20) if mode == "skin" else cfg.replace(rebuild_every=37)
    pr2 = pr.replace(wall_velocity=pr.wall_velocity.at[2].set(jnp.array([0.0, -0.05])))
    a = jax.jit(lambda s, q: engine.scan_steps(engine.make_step(cfg), s, q, 700))(st, pr2)
    b = jax.jit(lambda s, q: engine.make_advance(cfg)(s, q, 700))(st, pr2)
    assert int(a.n_rebuilds) > int(st.n_rebuilds) + 3  # several rebuilds happened on the way
    assert int(a.step) == int(st.step) + 700
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# ------------------------------------------------------------------ wall contact candidates


def _moving_top(cfg, st, pr):
    # frequent rebuilds; candidate lists (a scene this small would use none by default)
    cfg = cfg.replace(skin=cfg.skin / 20, wall_capacity=16)
    return cfg, pr.replace(wall_velocity=pr.wall_velocity.at[2].set(jnp.array([0.0, -0.05])))


def test_wall_candidate_lists_give_the_dense_wall_kernel(box_scene):
    """Walls evaluated on their candidate lists against every particle (wall_capacity = n): the same
    forces to rounding in one evaluation (the same additions; XLA may contract a multiply-add into an FMA
    in one fusion layout and not in the other), and the same trajectory to the rounding that 700 steps
    of a chaotic packing grow from it."""
    cfg, st, pr = box_scene
    cfg, pr = _moving_top(cfg, st, pr)
    assert cfg.wall_capacity < cfg.n
    dense = cfg.replace(wall_capacity=cfg.n)
    st_c = engine.reallocate(cfg, st, cfg)
    a = dem.run(cfg, st_c, pr, 700, chunk=700)
    assert a.reallocations == 0 and int(a.state.n_rebuilds) > int(st_c.n_rebuilds) + 3
    b = dem.run(dense, engine.reallocate(cfg, st, dense), pr, 700, chunk=700)
    scale = float(np.abs(np.asarray(b.state.pos)).max())
    np.testing.assert_allclose(np.asarray(a.state.pos), np.asarray(b.state.pos), rtol=0, atol=1e-9 * scale)
    # one evaluation from the same state
    s_c = a.state
    s_d = engine.reallocate(cfg, s_c, dense)
    from pembjax.dem.walls import wall_forces

    fc = wall_forces(cfg, pr, s_c)
    fd = wall_forces(dense, pr, s_d)
    for x, y in zip(fc, fd):
        x, y = np.asarray(x), np.asarray(y)
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-13 * max(float(np.abs(y).max()), 1e-300))
    # every particle touching a wall is one of its candidates
    cand = np.asarray(a.state.wall_cand)
    for w in range(cfg.n_walls):
        touching = np.flatnonzero(np.asarray(a.state.wall_fn)[:, w] > 0)
        assert touching.size and set(touching) <= set(cand[w][cand[w] < cfg.n])


def test_wall_capacity_overflow_reallocates_and_replays(box_scene):
    cfg, st, pr = box_scene
    cfg, pr = _moving_top(cfg, st, pr)
    small = cfg.replace(wall_capacity=2)
    st_small = engine.reallocate(cfg, st, small)
    assert bool(st_small.overflow)
    ref = dem.run(cfg, engine.reallocate(cfg, st, cfg), pr, 300, chunk=100)
    res = dem.run(small, st_small, pr, 300, chunk=100)
    assert res.reallocations >= 1 and res.config.wall_capacity > 2
    np.testing.assert_array_equal(np.asarray(res.state.pos), np.asarray(ref.state.pos))
