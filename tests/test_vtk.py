"""VTK series parse back with xml.etree and hold the values written."""
import base64
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from jaxdem_pod.app import vtk

DTYPES = {"Float64": "<f8", "Int64": "<i8", "UInt8": "u1"}


def read_array(node) -> np.ndarray:
    dtype = DTYPES[node.get("type")]
    if node.get("format") == "ascii":
        values = np.array(node.text.split(), dtype=dtype)
    else:
        raw = base64.b64decode(node.text)
        size = int(np.frombuffer(raw[:8], "<u8")[0])
        values = np.frombuffer(raw[8:], dtype)
        assert size == len(raw) - 8
    components = int(node.get("NumberOfComponents"))
    return values.reshape(-1, components) if components > 1 else values


@pytest.mark.parametrize("binary", [True, False])
def test_series_round_trip(tmp_path, binary):
    rng = np.random.default_rng(0)
    n, frames = 5, 3
    x0 = rng.random((n, 3))
    radii = np.full(n, 3.5e-3)
    u = rng.normal(size=(frames, n, 3)) * 1e-5
    damage = rng.random((frames, n))
    force = rng.normal(size=(frames, n, 3))
    times = np.array([0.0, 7.545e-7, 1.509e-6])
    pvd = vtk.write_vtk_series(tmp_path / "vtk", "beam", x0, radii, u, times,
                               {"damage": damage, "force": force}, binary=binary)
    assert pvd == tmp_path / "vtk" / "beam.pvd"

    entries = ET.parse(pvd).getroot().find("Collection").findall("DataSet")
    assert [e.get("file") for e in entries] == ["beam_0000.vtu", "beam_0001.vtu", "beam_0002.vtu"]
    np.testing.assert_array_equal([float(e.get("timestep")) for e in entries], times)

    for f, entry in enumerate(entries):
        root = ET.parse(pvd.parent / entry.get("file")).getroot()
        assert root.get("type") == "UnstructuredGrid"
        piece = root.find("UnstructuredGrid/Piece")
        assert piece.get("NumberOfPoints") == str(n) and piece.get("NumberOfCells") == str(n)
        np.testing.assert_array_equal(read_array(piece.find("Points/DataArray")), x0 + u[f])
        cells = {a.get("Name"): read_array(a) for a in piece.find("Cells")}
        np.testing.assert_array_equal(cells["connectivity"], np.arange(n))
        np.testing.assert_array_equal(cells["offsets"], np.arange(1, n + 1))
        np.testing.assert_array_equal(cells["types"], np.full(n, vtk.VTK_VERTEX))
        point_data = piece.find("PointData")
        assert point_data.get("Scalars") == "radius" and point_data.get("Vectors") == "displacement"
        data = {a.get("Name"): read_array(a) for a in point_data}
        np.testing.assert_array_equal(data["radius"], radii)
        np.testing.assert_array_equal(data["displacement"], u[f])
        np.testing.assert_array_equal(data["damage"], damage[f])
        np.testing.assert_array_equal(data["force"], force[f])


def test_shape_checks(tmp_path):
    x0, radii = np.zeros((2, 3)), np.ones(2)
    with pytest.raises(ValueError):
        vtk.write_vtk_series(tmp_path, "s", x0, radii, np.zeros((1, 3, 3)), [0.0])
    with pytest.raises(ValueError):
        vtk.write_vtk_series(tmp_path, "s", x0, radii, np.zeros((1, 2, 3)), [0.0],
                             {"radius": np.zeros((1, 2))})
