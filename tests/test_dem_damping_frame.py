"""Local damping relative to the walls' affine field (Config.damping_frame) against closed forms."""

import jax.numpy as jnp
import numpy as np
import pytest

from pembjax import dem
from pembjax.dem import engine
from pembjax.dem.walls import affine_velocity

from dem_helpers import RHO, lattice_packing

G = 9.81
ALPHA = 0.7
DT = 1e-5


def _box(frame, *, v_top=-0.3, v_right=0.2):
    """Non-touching disks in a box (floor 0, right 1, top 2, left 3), gravity on; the top and right walls
    move with prescribed velocities. Returns (config, state, params, width, height)."""
    pos, r = lattice_packing(4, 3, spacing=0.008)
    W, H = pos[:, 0].max() + 0.01, pos[:, 1].max() + 0.01
    sc = dem.Scene(pos, r, density=RHO)
    sc.add_wall((0.0, 0.0), (W, 0.0), kind="plane", name="floor")
    sc.add_wall((W, 0.0), (W, H), kind="plane", mode="velocity", velocity=(v_right, 0.0), name="right")
    sc.add_wall((W, H), (0.0, H), kind="plane", mode="velocity", velocity=(0.0, v_top), name="top")
    sc.add_wall((0.0, H), (0.0, 0.0), kind="plane", name="left")
    cfg, st, pr = sc.build(damping=ALPHA, gravity=(0.0, -G), dt=DT, rotation=False, damping_frame=frame)
    return cfg, st, pr, W, H


def test_affine_velocity_is_linear_between_the_walls():
    p0 = jnp.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])  # floor, right, top, left
    wv = jnp.array([[0.0, 0.1], [0.4, 0.0], [0.0, -0.5], [-0.2, 0.0]])
    pos = jnp.array([[0.0, 0.0], [2.0, 1.0], [1.0, 0.5], [0.5, 0.25]])
    v = np.asarray(affine_velocity((3, 1, 0, 2), pos, p0, wv))
    np.testing.assert_allclose(v[0], [-0.2, 0.1])  # on the left wall and the floor
    np.testing.assert_allclose(v[1], [0.4, -0.5])  # on the right wall and the top
    np.testing.assert_allclose(v[2], [0.1, -0.2])  # midway
    np.testing.assert_allclose(v[3], [-0.2 + 0.25 * 0.6, 0.1 - 0.25 * 0.6])


@pytest.mark.parametrize("frame", [None, (3, 1, 0, 2)])
def test_one_step_of_free_disks_moving_with_the_affine_field(frame):
    """Disks without contacts whose velocities are exactly the walls' affine field: gravity is the only
    force. PFC's local damping (frame None) opposes the absolute velocity, F_d = -alpha |F| sign(v): the
    acceleration is g (1 - alpha) for disks moving down, g (1 + alpha) for disks moving up. Relative to the
    affine field the velocity is 0 and sign(0) = 0: the acceleration is exactly g."""
    cfg, st, pr, W, H = _box(frame)
    wv = jnp.array([[0.0, 0.0], [0.2, 0.0], [0.0, -0.3], [0.0, 0.0]])
    st = st.replace(wall_vel=wv)
    v_aff = affine_velocity((3, 1, 0, 2), st.pos, st.wall_p0, wv)
    st = st.replace(vel=v_aff)
    new = engine.make_step(cfg)(st, pr)
    acc = np.asarray((new.vel - st.vel) / DT)
    vy = np.asarray(v_aff[:, 1])
    assert np.all(vy < 0)  # every disk moves down with the platen's field
    if frame is None:
        np.testing.assert_allclose(acc[:, 1], -G * (1 - ALPHA), rtol=1e-12)
    else:
        np.testing.assert_allclose(acc[:, 1], -G, rtol=1e-12)
    np.testing.assert_allclose(acc[:, 0], 0.0, atol=1e-12)


def test_damping_frame_is_checked():
    with pytest.raises(ValueError, match="damping_frame"):
        _box((0, 1, 2))
    with pytest.raises(ValueError, match="damping_frame"):
        _box((0, 0, 1, 2))
    with pytest.raises(ValueError, match="damping_frame"):
        _box((3, 1, 0, 9))
