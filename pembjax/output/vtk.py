"""VTK XML PolyData (``.vtp``) and ParaView collection (``.pvd``) files, written with the standard library.

The format is VTK's documented XML file format ("VTK File Formats", XML PolyData): a ``<VTKFile
type="PolyData">`` with one ``<Piece>`` holding ``<Points>``, ``<Verts>`` / ``<Lines>`` (connectivity and
offsets) and ``<PointData>`` / ``<CellData>`` / ``<FieldData>`` arrays. Arrays are written either

* ``encoding="binary"`` (default): inline base64 of a UInt64 byte count followed by the raw
  little-endian values (``header_type="UInt64"``, no compression): float64 bit for bit, or
* ``encoding="ascii"``: the values as text, floats with ``repr`` (which reads back to the same double).

Frames of one run go into a ``.pvd`` collection (``<Collection>`` of ``<DataSet timestep=... file=...>``)
that ParaView opens as a time series (the time is the simulation time [s]). Points are 3D with z = 0.
"""

from __future__ import annotations

import base64
import os
import xml.etree.ElementTree as ET
from typing import TYPE_CHECKING, Iterable, Optional

import numpy as np

from pembjax import atomic

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

_TYPES = {("f", 8): "Float64", ("f", 4): "Float32", ("i", 8): "Int64", ("i", 4): "Int32", ("u", 1): "UInt8"}


def _as3(v):
    """(M,2) -> (M,3) with z = 0; (M,3) and (M,) pass."""
    v = np.asarray(v)
    if v.ndim == 2 and v.shape[1] == 2:
        return np.concatenate([v, np.zeros((v.shape[0], 1), v.dtype)], axis=1)
    return v


def data_array(name: Optional[str], values: ArrayLike, encoding: str = "binary") -> ET.Element:
    """One ``<DataArray>``: (M,) -> 1 component, (M,C) -> C components."""
    a = np.asarray(values)
    if a.dtype == np.bool_:
        a = a.astype(np.uint8)
    elif a.dtype.kind in "iu" and (a.dtype.kind, a.dtype.itemsize) not in _TYPES:
        a = a.astype(np.int64)
    elif (a.dtype.kind, a.dtype.itemsize) not in _TYPES:
        a = a.astype(np.float64)
    a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
    attrs = {"type": _TYPES[(a.dtype.kind, a.dtype.itemsize)]}
    if name is not None:
        attrs["Name"] = name
    if a.ndim == 2:
        attrs["NumberOfComponents"] = str(a.shape[1])
    attrs["NumberOfTuples"] = str(a.shape[0])
    attrs["format"] = encoding
    el = ET.Element("DataArray", attrs)
    flat = a.reshape(-1)
    if encoding == "binary":
        raw = flat.tobytes()
        el.text = base64.b64encode(np.uint64(len(raw)).astype("<u8").tobytes() + raw).decode("ascii")
    elif encoding == "ascii":
        if flat.dtype.kind == "f":
            el.text = " ".join(repr(float(x)) for x in flat)
        else:
            el.text = " ".join(str(int(x)) for x in flat)
    else:
        raise ValueError(f"encoding must be 'binary' or 'ascii'; got {encoding!r}")
    return el


def polydata(
    points: ArrayLike,
    *,
    verts: bool = False,
    lines: ArrayLike | None = None,
    point_data: dict | None = None,
    cell_data: dict | None = None,
    field_data: dict | None = None,
    encoding: str = "binary",
) -> ET.ElementTree:
    """A PolyData document: ``points`` (M,2|3) [m]; ``verts``: one vertex cell per point; ``lines``:
    (L,2) point indices, one line cell each; ``point_data`` / ``cell_data`` / ``field_data``: name ->
    array (cell data follow the cells: the vertices first, then the lines)."""
    pts = _as3(np.asarray(points, dtype=np.float64).reshape(-1, np.asarray(points).shape[-1]))
    m = pts.shape[0]
    lines = np.zeros((0, 2), np.int64) if lines is None else np.asarray(lines, np.int64).reshape(-1, 2)
    n_verts = m if verts else 0
    root = ET.Element(
        "VTKFile", {"type": "PolyData", "version": "1.0", "byte_order": "LittleEndian", "header_type": "UInt64"}
    )
    pd = ET.SubElement(root, "PolyData")
    if field_data:
        fd = ET.SubElement(pd, "FieldData")
        for k, v in field_data.items():
            fd.append(data_array(k, np.atleast_1d(v), encoding))
    piece = ET.SubElement(
        pd,
        "Piece",
        {
            "NumberOfPoints": str(m),
            "NumberOfVerts": str(n_verts),
            "NumberOfLines": str(lines.shape[0]),
            "NumberOfStrips": "0",
            "NumberOfPolys": "0",
        },
    )
    ptd = ET.SubElement(piece, "PointData")
    for k, v in (point_data or {}).items():
        ptd.append(data_array(k, _as3(v), encoding))
    cd = ET.SubElement(piece, "CellData")
    for k, v in (cell_data or {}).items():
        cd.append(data_array(k, _as3(v), encoding))
    ET.SubElement(piece, "Points").append(data_array("Points", pts, encoding))
    if n_verts:
        vs = ET.SubElement(piece, "Verts")
        vs.append(data_array("connectivity", np.arange(m, dtype=np.int64), encoding))
        vs.append(data_array("offsets", np.arange(1, m + 1, dtype=np.int64), encoding))
    if lines.shape[0]:
        ls = ET.SubElement(piece, "Lines")
        ls.append(data_array("connectivity", lines.reshape(-1), encoding))
        ls.append(data_array("offsets", 2 * np.arange(1, lines.shape[0] + 1, dtype=np.int64), encoding))
    return ET.ElementTree(root)


def write_tree(path: str, tree: ET.ElementTree) -> None:
    """Atomic write of an XML document (UTF-8, with the XML declaration)."""
    ET.indent(tree, space=" ")
    with atomic.atomic_path(path) as tmp:
        tree.write(tmp, encoding="utf-8", xml_declaration=True)


def _field_data(time, step):
    fd = {}
    if time is not None:
        fd["TimeValue"] = np.array([float(time)])
    if step is not None:
        fd["step"] = np.array([int(step)], np.int64)
    return fd


def write_particles(
    path: str, fields: dict, *, time: float | None = None, step: int | None = None, encoding: str = "binary"
) -> None:
    """Particles of :func:`pembjax.output.frames.particle_fields` as points with one vertex each.

    Point data: ``id``, ``radius`` [m], ``velocity`` [m/s], ``omega_z`` [rad/s], ``displacement`` [m],
    ``force`` [N], ``fn_sum`` [N], ``coordination``; field data ``TimeValue`` [s] and ``step``.
    In ParaView: Glyph (sphere, scale by ``radius``, scale factor 2) or Point Gaussian (radius array).
    """
    pd = {
        "id": fields["id"],
        "radius": fields["radius"],
        "velocity": fields["velocity"],
        "omega_z": fields["omega"],
        "displacement": fields["displacement"],
        "force": fields["force"],
        "fn_sum": fields["fn_sum"],
        "coordination": fields["coordination"],
    }
    write_tree(
        path, polydata(fields["pos"], verts=True, point_data=pd, field_data=_field_data(time, step), encoding=encoding)
    )


def write_walls(
    path: str, walls: dict, *, time: float | None = None, step: int | None = None, encoding: str = "binary"
) -> None:
    """Walls of :func:`pembjax.output.frames.wall_fields` as line cells p0 -> p1 (points 2w, 2w + 1).

    Cell data: ``id``, ``force`` [N] (by the particles on the wall), ``velocity`` [m/s]."""
    w = walls["p0"].shape[0]
    pts = np.stack([walls["p0"], walls["p1"]], axis=1).reshape(2 * w, 2)
    lines = np.arange(2 * w, dtype=np.int64).reshape(w, 2)
    write_tree(
        path,
        polydata(
            pts,
            lines=lines,
            cell_data={"id": walls["id"], "force": walls["force"], "velocity": walls["velocity"]},
            field_data=_field_data(time, step),
            encoding=encoding,
        ),
    )


def write_contacts(
    path: str,
    pos: ArrayLike,
    contacts: dict,
    *,
    time: float | None = None,
    step: int | None = None,
    encoding: str = "binary",
) -> None:
    """Force chains: the particle centres ``pos`` (N,2) as points, one line cell per contact
    (:func:`pembjax.output.frames.contact_fields`) with cell data ``fn`` [N] (normal force), ``shear`` [m],
    ``i``, ``j``. In ParaView: Tube filter, radius by ``fn`` (cell data to point data first)."""
    lines = np.stack([contacts["i"], contacts["j"]], axis=1)
    write_tree(
        path,
        polydata(
            pos,
            lines=lines,
            cell_data={"fn": contacts["fn"], "shear": contacts["shear"], "i": contacts["i"], "j": contacts["j"]},
            field_data=_field_data(time, step),
            encoding=encoding,
        ),
    )


def write_pvd(path: str, entries: Iterable) -> None:
    """A ParaView collection: ``entries`` of (time [s], file path relative to the .pvd's folder)."""
    root = ET.Element("VTKFile", {"type": "Collection", "version": "1.0", "byte_order": "LittleEndian"})
    col = ET.SubElement(root, "Collection")
    for t, f in entries:
        ET.SubElement(
            col, "DataSet", {"timestep": repr(float(t)), "group": "", "part": "0", "file": str(f).replace(os.sep, "/")}
        )
    write_tree(path, ET.ElementTree(root))
