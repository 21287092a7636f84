"""Small scenes shared by the DEM tests (float64; tests/conftest.py enables x64)."""
import numpy as np

from pembjax import dem

RHO = 7600.0
KN = 2.25e7
KS = 1.5e7


def disk_mass(r, rho=RHO):
    return rho * np.pi * r * r


def lattice_packing(nx, ny, *, seed=0, spacing=0.0052, jitter=0.0, radii=(0.0015, 0.002, 0.0025)):
    """A hexagonal lattice of polydisperse disks (no overlaps), lower-left corner near the origin."""
    rng = np.random.default_rng(seed)
    r = rng.choice(np.asarray(radii), size=nx * ny)
    xs, ys = np.meshgrid(np.arange(nx) * spacing, np.arange(ny) * spacing * np.sqrt(3) / 2)
    xs = xs + (np.arange(ny)[:, None] % 2) * spacing / 2
    pos = np.c_[xs.ravel(), ys.ravel()] + spacing
    pos += jitter * rng.uniform(-1, 1, pos.shape)
    return pos, r


def compressed_box(nx=6, ny=6, *, seed=1, squeeze=0.004, dt=1e-5, mu=0.5, damping=0.0, gravity=None,
                   **build_kw):
    """Disks in a box whose top wall has been pushed down so that the packing is compressed.

    Returns (config, state, params) after a short static compression (top wall placed ``squeeze`` m
    into the packing, particles relaxed with local damping). Walls: floor, right, top, left (planes).
    """
    pos, r = lattice_packing(nx, ny, seed=seed)
    W = pos[:, 0].max() + 0.0035
    H = pos[:, 1].max() + 0.0035
    sc = dem.Scene(pos, r, density=RHO)
    sc.add_wall((0, 0), (W, 0), kind="plane", name="floor")
    sc.add_wall((W, 0), (W, H), kind="plane", name="right")
    sc.add_wall((W, H - squeeze), (0, H - squeeze), kind="plane", name="top")
    sc.add_wall((0, H), (0, 0), kind="plane", name="left")
    cfg, st, pr = sc.build(kn=KN, ks=KS, mu=0.0, damping=0.7, gravity=None, dt=dt, max_overlap=10.0,
                           box=(-0.01, W + 0.01, -0.01, H + 0.01), **build_kw)
    # relax the squeezed packing frictionless with strong damping
    res = dem.run(cfg, st, pr, 3000, chunk=3000, max_overlap=10.0)
    cfg2, _, pr2 = sc.build(kn=KN, ks=KS, mu=mu, damping=damping, gravity=gravity, dt=dt,
                            max_overlap=10.0, box=cfg.box, nbr_capacity=res.config.nbr_capacity,
                            cell_capacity=res.config.cell_capacity, **build_kw)
    st = res.state.replace(vel=res.state.vel * 0.0, omega=res.state.omega * 0.0)
    return cfg2, st, pr2
