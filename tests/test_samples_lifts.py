"""Lifts shared between samples of one width and seed (pembjax.samples.lifts)."""

import threading
import time
import warnings

import numpy as np
import pytest

from pembjax import store
from pembjax.samples import LiftStore, multilayer_compaction

W, LIFT = 0.03, 0.01
ML = dict(max_equilibrium_steps=2000, mix_steps=500, chunk=500, seed=0)


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    """Three lifts with a store (saves the first two), then two lifts from the store, and two without."""
    folder = str(tmp_path_factory.mktemp("lifts"))
    tall = multilayer_compaction(W, 0.03, LIFT, lift_store=folder, **ML)
    short = multilayer_compaction(W, 0.02, LIFT, lift_store=folder, **ML)
    alone = multilayer_compaction(W, 0.02, LIFT, **ML)
    return folder, tall, short, alone


def test_a_shorter_sample_takes_its_first_lifts_from_the_store_bit_for_bit(shared):
    folder, tall, short, alone = shared
    assert tall[2]["shared_lifts"] == 0 and alone[2]["shared_lifts"] == 0
    assert short[2]["shared_lifts"] == 1
    assert short[2]["shared_wall_time_s"] == pytest.approx(tall[2]["lifts"][0]["wall_time_s"])
    np.testing.assert_array_equal(short[1], alone[1])
    np.testing.assert_array_equal(short[0], alone[0])
    assert short[2]["steps"] == alone[2]["steps"]
    assert [r["n_particles"] for r in short[2]["lifts"]] == [r["n_particles"] for r in alone[2]["lifts"]]
    # the tall sample's first lift is the short one's: same disks, the same count
    assert tall[2]["lifts"][0]["n_particles"] == short[2]["lifts"][0]["n_particles"]
    # only full lifts that are not the last are stored: 1 and 2 lifts of the tall sample
    files = sorted(p.name for p in __import__("pathlib").Path(folder).glob("lifts_*.npz"))
    assert [f.rsplit("_", 1)[1] for f in files] == ["1.npz", "2.npz"]


def test_the_same_height_again_takes_every_stored_lift_and_ends_where_it_ended(shared):
    folder, tall, _, _ = shared
    again = multilayer_compaction(W, 0.03, LIFT, lift_store=folder, **ML)
    assert again[2]["shared_lifts"] == 2
    np.testing.assert_array_equal(again[0], tall[0])
    assert again[2]["steps"] == tall[2]["steps"]


def test_other_options_do_not_meet_the_stored_lifts(shared):
    folder = shared[0]
    other = multilayer_compaction(W, 0.02, LIFT, lift_store=folder, **{**ML, "seed": 1})
    assert other[2]["shared_lifts"] == 0


def test_a_damaged_lift_file_is_recomputed_with_a_warning(shared, tmp_path):
    import shutil

    folder = str(tmp_path / "copy")
    shutil.copytree(shared[0], folder)
    for p in __import__("pathlib").Path(folder).glob("lifts_*_1.npz"):
        data = bytearray(p.read_bytes())
        data[len(data) // 2] ^= 0xFF
        p.write_bytes(bytes(data))
    with pytest.warns(store.StoreWarning, match="shared lift file"):
        res = multilayer_compaction(W, 0.02, LIFT, lift_store=folder, **ML)
    assert res[2]["shared_lifts"] == 0
    np.testing.assert_array_equal(res[0], shared[3][0])


def test_a_claimed_prefix_is_computed_once(tmp_path):
    """While one holder computes a prefix, a second claimant waits and then reads it."""
    ls = LiftStore(str(tmp_path))
    key = dict(kind="t", width=0.1)
    pos, rad = np.arange(6.0).reshape(3, 2), np.full(3, 1e-3)
    seen, order = [], []

    def second():
        with ls.claim(key, 1) as found:
            order.append("second in")
            seen.append(found)

    with ls.claim(key, 1) as found:
        assert found is None
        t = threading.Thread(target=second)
        t.start()
        time.sleep(0.3)
        assert order == []  # the second claimant is waiting for the lock
        ls.save(key, 1, pos, rad, dict(lifts=[]))
        order.append("saved")
    t.join(timeout=30)
    assert order == ["saved", "second in"]
    np.testing.assert_array_equal(seen[0][0], pos)
    assert ls.longest(key, 3)[0] == 1 and ls.longest(key, 3, j_min=2) == (0, None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert ls.load(dict(key, width=0.2), 1) is None  # another key: another file, nothing stored
