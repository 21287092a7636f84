"""Frame output (pembjax.output): the files read back, with parsers of their own, equal the state exactly."""

import base64
import os
import shutil
import subprocess
import xml.etree.ElementTree as ET

import jax
import numpy as np
import pytest

from pembjax import dem
from pembjax.dem import observables
from pembjax.output import Dumper, cli_options, lammps_dump
from pembjax.peers.lammps import lammps_available, lammps_binary, read_dump


def _scene():
    """30 disks squeezed into a box (floor, right, a moving lid, left): contacts, wall contacts, spin."""
    rng = np.random.default_rng(3)
    nx, ny, d = 6, 5, 0.00399
    r = rng.choice([0.0018, 0.002, 0.0021], size=nx * ny)
    xs, ys = np.meshgrid(np.arange(nx) * d, np.arange(ny) * d)
    pos = np.c_[xs.ravel(), ys.ravel()] + 0.002
    sc = dem.Scene(pos, r, density=7600.0)
    W, H = pos[:, 0].max() + 0.00199, pos[:, 1].max() + 0.00199
    sc.add_wall((0, 1e-5), (W, 1e-5), kind="plane", name="floor")
    sc.add_wall((W, 0), (W, H), kind="plane", name="right")
    sc.add_wall((W, H), (0, H), kind="segment", mode="velocity", velocity=(0, -0.01), name="lid")
    sc.add_wall((0, H), (0, 0), kind="plane", name="left")
    return sc.build(
        kn=2.25e7, ks=1.5e7, mu=0.5, damping=0.7, dt=1e-5, box=(-0.01, W + 0.01, -0.01, H + 0.01), max_overlap=0.2
    )


@pytest.fixture(scope="module")
def scene():
    return _scene()


@pytest.fixture(scope="module")
def run_frames(scene, tmp_path_factory):
    """Frames every 100 steps of a 300-step run in chunks of 100, both formats, binary VTK."""
    cfg, st, pr = scene
    out = tmp_path_factory.mktemp("frames")
    d = Dumper(str(out), 100, ("vtk", "lammps"))
    d.write(st)
    states = {int(st.step): st}
    keep = lambda done, total, s: states.__setitem__(int(s.step), s)  # noqa: E731
    res = dem.run(cfg, st, pr, 300, chunk=100, progress=[d, keep])
    return out, d, states, res


# ------------------------------------------------------------------ independent readers


def _decode(da, header="UInt64"):
    """Values of one VTK XML <DataArray> (ascii, or inline base64 binary with a byte-count header)."""
    dtype = {"Float64": "<f8", "Float32": "<f4", "Int64": "<i8", "Int32": "<i4", "UInt8": "u1"}[da.get("type")]
    text = (da.text or "").strip()
    if da.get("format") == "ascii":
        vals = np.array([float(x) if dtype[1] == "f" else int(x) for x in text.split()], dtype=dtype)
    else:
        assert da.get("format") == "binary"
        raw = base64.b64decode(text)
        hsize = 8 if header == "UInt64" else 4
        nbytes = int(np.frombuffer(raw[:hsize], "<u8" if hsize == 8 else "<u4")[0])
        assert nbytes == len(raw) - hsize
        vals = np.frombuffer(raw[hsize:], dtype=dtype)
    nc = int(da.get("NumberOfComponents", "1"))
    return vals.reshape(-1, nc) if nc > 1 else vals


def _read_vtp(path):
    root = ET.parse(path).getroot()
    assert root.get("type") == "PolyData" and root.get("byte_order") == "LittleEndian"
    header = root.get("header_type", "UInt32")
    pd = root.find("PolyData")
    piece = pd.find("Piece")
    out = {
        "field": {da.get("Name"): _decode(da, header) for da in pd.find("FieldData") or []},
        "point": {da.get("Name"): _decode(da, header) for da in piece.find("PointData")},
        "cell": {da.get("Name"): _decode(da, header) for da in piece.find("CellData")},
        "points": _decode(piece.find("Points").find("DataArray"), header),
        "n_points": int(piece.get("NumberOfPoints")),
        "n_verts": int(piece.get("NumberOfVerts")),
        "n_lines": int(piece.get("NumberOfLines")),
    }
    for kind in ("Verts", "Lines"):
        el = piece.find(kind)
        if el is not None:
            out[kind] = {da.get("Name"): _decode(da, header) for da in el}
    return out


def _pvd(path):
    root = ET.parse(path).getroot()
    assert root.get("type") == "Collection"
    return [(float(ds.get("timestep")), ds.get("file")) for ds in root.find("Collection")]


def _xyz(a2):
    return np.c_[np.asarray(a2, np.float64), np.zeros(len(a2))]


def _expected_fn_sum(cfg, s):
    """Sum of contact normal forces per particle from observables.contacts (each pair once) + walls."""
    c = observables.contacts(cfg, s)
    f = np.zeros(cfg.n)
    np.add.at(f, c["i"], c["fn"])
    np.add.at(f, c["j"], c["fn"])
    return f + np.asarray(s.wall_fn).sum(axis=1)


def _check_vtk_frame(folder, step, s, ref_pos, cfg):
    p = _read_vtp(os.path.join(folder, f"particles_{step:010d}.vtp"))
    n = cfg.n
    assert p["n_points"] == n and p["n_verts"] == n
    np.testing.assert_array_equal(p["points"], _xyz(s.pos))
    np.testing.assert_array_equal(p["Verts"]["connectivity"], np.arange(n))
    np.testing.assert_array_equal(p["Verts"]["offsets"], np.arange(1, n + 1))
    pt = p["point"]
    np.testing.assert_array_equal(pt["id"], np.arange(n))
    np.testing.assert_array_equal(pt["radius"], np.asarray(s.radius))
    np.testing.assert_array_equal(pt["velocity"], _xyz(s.vel))
    np.testing.assert_array_equal(pt["omega_z"], np.asarray(s.omega))
    np.testing.assert_array_equal(pt["force"], _xyz(s.force))
    np.testing.assert_array_equal(pt["displacement"], _xyz(np.asarray(s.pos) - ref_pos))
    np.testing.assert_allclose(pt["fn_sum"], _expected_fn_sum(cfg, s), rtol=1e-13, atol=0)
    np.testing.assert_array_equal(pt["coordination"], np.asarray(observables.coordination(cfg, s, True)))
    assert p["field"]["TimeValue"][0] == float(s.time) and p["field"]["step"][0] == step

    w = _read_vtp(os.path.join(folder, f"walls_{step:010d}.vtp"))
    nw = cfg.n_walls
    assert w["n_lines"] == nw and w["n_points"] == 2 * nw
    ends = np.stack([np.asarray(s.wall_p0), np.asarray(s.wall_p1)], axis=1).reshape(-1, 2)
    np.testing.assert_array_equal(w["points"], _xyz(ends))
    np.testing.assert_array_equal(w["Lines"]["connectivity"], np.arange(2 * nw))
    np.testing.assert_array_equal(w["Lines"]["offsets"], 2 * np.arange(1, nw + 1))
    np.testing.assert_array_equal(w["cell"]["force"], _xyz(s.wall_force))
    np.testing.assert_array_equal(w["cell"]["velocity"], _xyz(s.wall_vel))

    c = _read_vtp(os.path.join(folder, f"contacts_{step:010d}.vtp"))
    exp = observables.contacts(cfg, s)
    np.testing.assert_array_equal(c["points"], _xyz(s.pos))
    pairs = c["Lines"]["connectivity"].reshape(-1, 2) if c["n_lines"] else np.zeros((0, 2), int)
    got = sorted(zip(pairs[:, 0].tolist(), pairs[:, 1].tolist(), c["cell"]["fn"].tolist()))
    want = sorted(zip(exp["i"].tolist(), exp["j"].tolist(), exp["fn"].tolist()))
    assert got == want
    return len(want)


# ------------------------------------------------------------------ VTK


def test_vtk_frames_hold_the_state_exactly(scene, run_frames):
    cfg, st, _ = scene
    out, d, states, res = run_frames
    assert d.steps == [0, 100, 200, 300]
    ref = np.asarray(st.pos)
    n_contacts = [_check_vtk_frame(str(out), k, states[k], ref, res.config) for k in d.steps]
    assert max(n_contacts) > 0  # the scene has force chains
    assert np.any(np.asarray(states[300].wall_fn) > 0)  # ... and wall contacts
    for name in ("particles", "walls", "contacts"):
        idx = _pvd(os.path.join(out, f"{name}.pvd"))
        assert [f for _, f in idx] == [f"{name}_{k:010d}.vtp" for k in d.steps]
        assert [t for t, _ in idx] == [float(states[k].time) for k in d.steps]


def test_vtk_ascii_encoding_is_exact_too(scene, tmp_path):
    cfg, st, pr = scene
    s = dem.run(cfg, st, pr, 100, chunk=100).state
    d = Dumper(str(tmp_path), 1, "vtk", encoding="ascii")
    d.write(st)
    d.write(s)
    text = (tmp_path / "particles_0000000100.vtp").read_text()
    assert 'format="ascii"' in text and 'format="binary"' not in text
    _check_vtk_frame(str(tmp_path), 100, s, np.asarray(st.pos), cfg)


# ------------------------------------------------------------------ LAMMPS dump


def test_lammps_frames_read_back_exactly(scene, run_frames):
    cfg, st, _ = scene
    out, d, states, res = run_frames
    for k in d.steps:
        s = states[k]
        ((step, cols),) = read_dump(os.path.join(out, f"particles_{k:010d}.lammpstrj"))
        assert step == k
        assert list(cols) == list(lammps_dump.COLUMNS)
        np.testing.assert_array_equal(cols["id"], np.arange(1, cfg.n + 1))
        np.testing.assert_array_equal(cols["type"], np.ones(cfg.n))
        pos, vel, f = np.asarray(s.pos), np.asarray(s.vel), np.asarray(s.force)
        for name, want in (
            ("x", pos[:, 0]),
            ("y", pos[:, 1]),
            ("radius", np.asarray(s.radius)),
            ("vx", vel[:, 0]),
            ("vy", vel[:, 1]),
            ("omegaz", np.asarray(s.omega)),
            ("fx", f[:, 0]),
            ("fy", f[:, 1]),
            ("dx", pos[:, 0] - np.asarray(st.pos)[:, 0]),
            ("dy", pos[:, 1] - np.asarray(st.pos)[:, 1]),
            ("coordination", np.asarray(observables.coordination(res.config, s, True))),
        ):
            np.testing.assert_array_equal(cols[name], want, err_msg=name)
        for name in ("z", "vz", "fz", "dz"):
            assert not np.any(cols[name])
        np.testing.assert_allclose(cols["fn_sum"], _expected_fn_sum(res.config, s), rtol=1e-13, atol=0)
    # the box holds every disk
    text = (out / "particles_0000000300.lammpstrj").read_text().splitlines()
    assert text[4] == "ITEM: BOX BOUNDS ff ff pp"
    (xlo, xhi), (ylo, yhi) = (map(float, text[5].split())), (map(float, text[6].split()))
    p, r = np.asarray(states[300].pos), np.asarray(states[300].radius)
    assert xlo <= (p[:, 0] - r).min() and xhi >= (p[:, 0] + r).max()
    assert ylo <= (p[:, 1] - r).min() and yhi >= (p[:, 1] + r).max()


@pytest.mark.lammps
@pytest.mark.skipif(not lammps_available(), reason="needs the lmp binary (Debian package lammps)")
def test_lammps_itself_reads_the_dump(scene, run_frames, tmp_path):
    """LAMMPS' read_dump takes our frame: the atoms it writes back are ours, to the last bit."""
    out, d, states, res = run_frames
    s = states[200]
    shutil.copy(out / "particles_0000000200.lammpstrj", tmp_path / "frame.lammpstrj")
    box = (tmp_path / "frame.lammpstrj").read_text().splitlines()[5:8]
    b = " ".join(box)
    (tmp_path / "in.read").write_text(
        "\n".join(
            [
                "units si",
                "dimension 2",
                "atom_style sphere",
                "boundary f f p",
                f"region box block {b}",
                "create_box 1 box",
                "read_dump frame.lammpstrj 200 x y vx vy box yes add yes",
                "write_dump all custom back.dump id x y vx vy modify format float %.17g sort id",
                "",
            ]
        )
    )
    r = subprocess.run(
        [lammps_binary(), "-in", "in.read", "-log", "none", "-echo", "none"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    ((step, cols),) = read_dump(str(tmp_path / "back.dump"))
    assert step == 200
    np.testing.assert_array_equal(cols["id"], np.arange(1, len(s.radius) + 1))
    np.testing.assert_array_equal(cols["x"], np.asarray(s.pos)[:, 0])
    np.testing.assert_array_equal(cols["y"], np.asarray(s.pos)[:, 1])
    np.testing.assert_array_equal(cols["vx"], np.asarray(s.vel)[:, 0])
    np.testing.assert_array_equal(cols["vy"], np.asarray(s.vel)[:, 1])


# ------------------------------------------------------------------ the Dumper and the runner's hooks


def test_frames_off_the_chunk_grid_come_at_the_next_chunk_end(scene, tmp_path):
    """every = 150, chunk = 100: frames at the first chunk end at or after each multiple of 150."""
    cfg, st, pr = scene
    d = Dumper(str(tmp_path), 150, "lammps")
    d.write(st)
    dem.run(cfg, st, pr, 600, chunk=100, progress=d)
    assert d.steps == [0, 200, 300, 500, 600]
    assert sorted(os.listdir(tmp_path)) == [f"particles_{k:010d}.lammpstrj" for k in d.steps]


def test_chunk_hook_streams_only_the_runs_it_names(scene, tmp_path):
    cfg, st, pr = scene
    d = Dumper(str(tmp_path / "f"), 100, "vtk", contacts=False)
    with dem.runner.chunk_hook(d, labels="scene:"):
        res = dem.run(cfg, st, pr, 200, chunk=100, label="scene:a")  # start + 2 chunks
        dem.run(res.config, res.state, pr, 200, chunk=100, label="other")  # not named: no frames
        dem.run(res.config, res.state, pr, 100, chunk=100, label="scene:b")  # start: step 200 again, skipped
    dem.run(cfg, st, pr, 100, chunk=100, label="scene:c")  # outside the block
    assert d.steps == [0, 100, 200, 300]
    assert [f for _, f in _pvd(tmp_path / "f" / "particles.pvd")] == [f"particles_{k:010d}.vtp" for k in d.steps]
    assert not any(n.startswith("contacts") for n in os.listdir(tmp_path / "f"))


def test_a_new_dumper_replaces_old_frames_and_keeps_other_files(scene, tmp_path):
    cfg, st, pr = scene
    (tmp_path / "notes.txt").write_text("mine")
    d = Dumper(str(tmp_path), 100, "vtk")
    d.write(st.replace(step=st.step + 700))
    Dumper(str(tmp_path), 100, "vtk").write(st)
    names = sorted(os.listdir(tmp_path))
    assert "notes.txt" in names and not any("0000000700" in n for n in names)
    assert [f for _, f in _pvd(tmp_path / "particles.pvd")] == ["particles_0000000000.vtp"]


def test_batched_state_is_written_member_by_member(scene, tmp_path):
    cfg, st, pr = scene
    s1 = dem.run(cfg, st, pr, 100, chunk=100).state.replace(step=st.step)
    both = jax.tree_util.tree_map(lambda a, b: np.stack([np.asarray(a), np.asarray(b)]), st, s1)
    d = Dumper(str(tmp_path), 10, "vtk", members=["a", "b"])
    d.write(both)
    ref = [np.asarray(st.pos), np.asarray(s1.pos)]
    for name, s, r in (("a", st, ref[0]), ("b", s1, ref[1])):
        _check_vtk_frame(str(tmp_path / name), 0, s, r, cfg)


@pytest.mark.parametrize("every", [0, -3, 2.5, "10", True, None])
def test_dumper_refuses_a_bad_interval(tmp_path, every):
    with pytest.raises(ValueError, match="every must be a positive integer"):
        Dumper(str(tmp_path), every)


@pytest.mark.parametrize(
    "kw, msg",
    [
        (dict(dump_every="0"), "--dump-every must be a positive integer"),
        (dict(dump_every="-5"), "--dump-every must be a positive integer"),
        (dict(dump_every="2.5"), "--dump-every must be a positive integer"),
        (dict(dump_every="nan"), "--dump-every must be a positive integer"),
        (dict(dump_every="inf"), "--dump-every must be a positive integer"),
        (dict(dump_every="ten"), "--dump-every must be a positive integer"),
        (dict(dump_every="10", dump_format="vtu"), "--dump-format must be vtk, lammps or vtk,lammps"),
        (dict(dump_every="10", dump_format="vtk,vtk"), "--dump-format must be"),
        (dict(dump_format="lammps"), "--dump-format needs --dump-every"),
        (dict(dump_dir="x"), "--dump-dir needs --dump-every"),
    ],
)
def test_dump_options_errors_name_the_option(kw, msg):
    import argparse

    args = argparse.Namespace(**{"dump_every": None, "dump_format": None, "dump_dir": None, "out": "o", **kw})
    err = cli_options.dump_options_error(args)
    assert err is not None and err.startswith(msg) and "\n" not in err


def test_dump_options_accept_good_values(tmp_path):
    import argparse

    args = argparse.Namespace(dump_every="1e3", dump_format="lammps,vtk", dump_dir=None, out=str(tmp_path))
    assert cli_options.dump_options_error(args) is None
    assert args.dump_every == 1000 and args.dump_format == ("lammps", "vtk")
    d = cli_options.make_dumper(args)
    assert d.directory == os.path.join(str(tmp_path), "frames") and d.every == 1000
    assert d.formats == ("lammps", "vtk")


def test_vtk_library_reads_the_frames(scene, run_frames):
    """VTK's own XML reader (ParaView's) takes the frames and gets the same doubles (runs where the
    optional ``vtk`` package is installed)."""
    vtkio = pytest.importorskip("vtkmodules.vtkIOXML")
    from vtkmodules.util.numpy_support import vtk_to_numpy

    out, d, states, res = run_frames
    s = states[300]

    def read(name):
        r = vtkio.vtkXMLPolyDataReader()
        r.SetFileName(str(out / name))
        r.Update()
        assert r.GetErrorCode() == 0
        return r.GetOutput()

    p = read("particles_0000000300.vtp")
    np.testing.assert_array_equal(vtk_to_numpy(p.GetPoints().GetData()), _xyz(s.pos))
    np.testing.assert_array_equal(vtk_to_numpy(p.GetPointData().GetArray("velocity")), _xyz(s.vel))
    np.testing.assert_array_equal(vtk_to_numpy(p.GetPointData().GetArray("radius")), np.asarray(s.radius))
    assert p.GetNumberOfVerts() == len(s.radius)
    c = read("contacts_0000000300.vtp")
    assert c.GetNumberOfLines() == len(observables.contacts(res.config, s)["i"])
    w = read("walls_0000000300.vtp")
    np.testing.assert_array_equal(vtk_to_numpy(w.GetCellData().GetArray("force")), _xyz(s.wall_force))


def test_displacement_from_a_given_reference(scene, tmp_path):
    cfg, st, pr = scene
    s = dem.run(cfg, st, pr, 100, chunk=100).state
    ref = np.asarray(st.pos) + 1e-4
    d = Dumper(str(tmp_path), 100, "vtk", reference=ref, walls=False, contacts=False)
    d.write(s)
    p = _read_vtp(str(tmp_path / "particles_0000000100.vtp"))
    np.testing.assert_array_equal(p["point"]["displacement"], _xyz(np.asarray(s.pos) - ref))
    assert sorted(os.listdir(tmp_path)) == ["particles.pvd", "particles_0000000100.vtp"]
