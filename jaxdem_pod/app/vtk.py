"""ParaView output: a time series of VTK XML UnstructuredGrid files plus a .pvd index.

Each sphere is one point (the deformed centre x0 + u) with one VTK_VERTEX cell, carrying the
point data ``radius`` (m), ``displacement`` (m) and any extra per-sphere fields (a results case's:
``damage``, and ``rotation`` (rad) with rotations, `case_point_data`). In ParaView,
open the .pvd and use the Point Gaussian representation with ``radius`` as the scale array
to see spheres.
"""
from __future__ import annotations

import base64
from pathlib import Path
from typing import Mapping
from xml.sax.saxutils import quoteattr

import numpy as np

from .io import atomic_write_text

VTK_VERTEX = 1


def _vtk_type(dtype: np.dtype) -> tuple[str, str]:
    """(VTK type name, little-endian numpy dtype) an array is written as."""
    if dtype == np.uint8:
        return "UInt8", "u1"
    if dtype.kind in "iu":
        return "Int64", "<i8"
    return "Float64", "<f8"


def write_vtk_series(directory, stem: str, positions0, radii, frames, times,
                     point_data: Mapping[str, object] | None = None,
                     binary: bool = True) -> Path:
    """Write ``<stem>_0000.vtu`` ... and ``<stem>.pvd`` into ``directory``; returns the .pvd.

    Args:
        positions0: reference sphere centres, m, [N, 3].
        radii: sphere radii, m, [N].
        frames: displacement of every sphere per frame, m, [F, N, 3].
        times: time of each frame, s, [F] (the .pvd ``timestep`` attributes).
        point_data: extra per-sphere fields per frame, ``{name: [F, N] or [F, N, 3]}``
            (e.g. damage).
        binary: base64 inline binary (compact) instead of ASCII.
    """
    directory = Path(directory)
    x0 = np.asarray(positions0, dtype=float)
    radii = np.asarray(radii, dtype=float)
    frames = np.asarray(frames, dtype=float)
    times = np.asarray(times, dtype=float)
    extras = {name: np.asarray(values) for name, values in (point_data or {}).items()}
    _check(x0, radii, frames, times, extras)
    width = max(4, len(str(frames.shape[0] - 1)))
    names = []
    for f in range(frames.shape[0]):
        name = f"{stem}_{f:0{width}d}.vtu"
        data = {"radius": radii, "displacement": frames[f]}
        data.update({key: values[f] for key, values in extras.items()})
        atomic_write_text(directory / name, vtu_text(x0 + frames[f], data, binary))
        names.append(name)
    pvd = directory / f"{stem}.pvd"
    atomic_write_text(pvd, pvd_text(names, times))
    return pvd


def case_point_data(extra: Mapping[str, np.ndarray], radii) -> dict[str, np.ndarray]:
    """The per-sphere point data of a results case's ``extra`` arrays: ``damage`` (1, mean bond
    damage, from ``damage_fields``) and, with rotations, ``rotation`` (rad, [F, N, 3]: the
    rotation vector theta, the sum of omega dt, from ``rotation_fields`` = r theta over the radii
    [N], m). theta is a rotation only while the rotations stay small or about one axis; the
    engine never needs an orientation (docs/rotations.md 3.2)."""
    data = {}
    if extra.get("damage_fields") is not None:
        data["damage"] = np.asarray(extra["damage_fields"])
    if extra.get("rotation_fields") is not None:
        data["rotation"] = np.asarray(extra["rotation_fields"]) / np.asarray(radii, float)[None, :, None]
    return data


def _check(x0, radii, frames, times, extras) -> None:
    n = x0.shape[0]
    if x0.shape != (n, 3) or radii.shape != (n,):
        raise ValueError(f"positions0 must be [N, 3] and radii [N], got {x0.shape}, {radii.shape}")
    if frames.ndim != 3 or frames.shape[1:] != (n, 3):
        raise ValueError(f"frames must be [F, {n}, 3], got {frames.shape}")
    if times.shape != (frames.shape[0],):
        raise ValueError(f"times must be [{frames.shape[0]}], got {times.shape}")
    for name, values in extras.items():
        if name in ("radius", "displacement"):
            raise ValueError(f"point data name {name!r} is reserved")
        if values.shape[:2] != (frames.shape[0], n) or values.ndim not in (2, 3):
            raise ValueError(f"point data {name!r} must be [F, N] or [F, N, k], got {values.shape}")


def vtu_text(points, point_data: Mapping[str, np.ndarray], binary: bool = True) -> str:
    """One VTK XML UnstructuredGrid with a VTK_VERTEX cell per point.

    Args:
        points: [N, 3], m.
        point_data: ``{name: [N] or [N, k]}``.
    """
    points = np.asarray(points, dtype=float)
    n = points.shape[0]
    ids = np.arange(n, dtype=np.int64)
    vectors = [name for name, v in point_data.items() if np.ndim(v) == 2]
    scalars = [name for name, v in point_data.items() if np.ndim(v) == 1]
    active = "".join(f" {kind}={quoteattr(names[0])}"
                     for kind, names in (("Scalars", scalars), ("Vectors", vectors)) if names)
    lines = [
        '<?xml version="1.0"?>',
        '<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" '
        'header_type="UInt64">',
        "<UnstructuredGrid>",
        f'<Piece NumberOfPoints="{n}" NumberOfCells="{n}">',
        "<Points>", _data_array(None, points, binary), "</Points>",
        "<Cells>",
        _data_array("connectivity", ids, binary),
        _data_array("offsets", ids + 1, binary),
        _data_array("types", np.full(n, VTK_VERTEX, dtype=np.uint8), binary),
        "</Cells>",
        f"<PointData{active}>",
        *(_data_array(name, values, binary) for name, values in point_data.items()),
        "</PointData>",
        "</Piece>",
        "</UnstructuredGrid>",
        "</VTKFile>",
    ]
    return "\n".join(lines) + "\n"


def _data_array(name: str | None, values, binary: bool) -> str:
    values = np.asarray(values)
    vtk_type, dtype = _vtk_type(values.dtype)
    values = values.astype(dtype)
    components = 1 if values.ndim == 1 else values.shape[1]
    name_attr = "" if name is None else f" Name={quoteattr(name)}"
    if binary:
        raw = values.tobytes()
        # Uncompressed inline binary: UInt64 byte count and data, base64-encoded together.
        body = base64.b64encode(np.uint64(len(raw)).astype("<u8").tobytes() + raw).decode()
        fmt = "binary"
    else:
        spec = ".17g" if vtk_type == "Float64" else "d"
        body = " ".join(format(v, spec) for v in values.ravel().tolist())
        fmt = "ascii"
    return (f'<DataArray type="{vtk_type}"{name_attr} NumberOfComponents="{components}" '
            f'format="{fmt}">{body}</DataArray>')


def pvd_text(files, times) -> str:
    """A ParaView collection (.pvd) listing ``files`` at ``times`` (s)."""
    entries = "\n".join(
        f'<DataSet timestep="{t:.17g}" group="" part="0" file={quoteattr(name)}/>'
        for name, t in zip(files, np.asarray(times, dtype=float).tolist())
    )
    return ('<?xml version="1.0"?>\n'
            '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
            f"<Collection>\n{entries}\n</Collection>\n</VTKFile>\n")
