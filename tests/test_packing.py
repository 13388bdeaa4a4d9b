"""Random dense packings: density, containment, overlaps, determinism, input checks."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from jaxdem_pod.dem.packing import random_dense_packing
from jaxdem_pod.dem.regions import Box, Cylinder, depth, packing_fraction, write_packing_csv

R = 3.5e-3
BEAM = Cylinder(axis="y", center=(0.0, 0.0, 0.0), radius=0.02241, length=0.4)
SMALL_BOX = Box(lo=(0.0, -0.01, 0.02), hi=(0.07, 0.06, 0.09))
TINY_BOX = Box(lo=(0.0, 0.0, 0.0), hi=(0.04, 0.03, 0.035))


@pytest.fixture(scope="module")
def packings():
    return {"box": (SMALL_BOX, random_dense_packing(SMALL_BOX, R, seed=0)),
            "beam": (BEAM, random_dense_packing(BEAM, R, seed=0))}


def tiny(seed):
    return random_dense_packing(TINY_BOX, R, seed=seed, cell_spheres=200)


@pytest.mark.parametrize("name", ["box", "beam"])
def test_dense(packings, name):
    region, spheres = packings[name]
    assert packing_fraction(spheres, region) >= 0.55


@pytest.mark.parametrize("name", ["box", "beam"])
def test_whole_spheres_inside_without_overlap(packings, name):
    region, spheres = packings[name]
    assert spheres.shape[1] == 4 and spheres.dtype == np.float64
    np.testing.assert_array_equal(spheres[:, 3], R)
    assert depth(spheres[:, :3], region).min() >= R
    nearest, _ = cKDTree(spheres[:, :3]).query(spheres[:, :3], k=2)
    assert nearest[:, 1].min() >= 2 * R * (1 - 1e-3)


def test_beam_size_matches_packaged_beam(packings):
    # jaxdem_pod/data/beam.csv, the YADE packing of this cylinder, has 1987 spheres.
    assert 1900 <= len(packings["beam"][1]) <= 2150


def test_seeded():
    a, b, c = tiny(3), tiny(3), tiny(4)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_packing_fraction():
    one = np.array([[0.5, 0.5, 0.5, 0.5]])
    assert packing_fraction(one, Box(lo=(0, 0, 0), hi=(1, 1, 1))) == pytest.approx(np.pi / 6)
    assert packing_fraction(one, Cylinder(axis="z", center=(0, 0, 0), radius=1, length=1)) == pytest.approx(1 / 6)


def test_depth_of_cylinder():
    cyl = Cylinder(axis="x", center=(1.0, 2.0, 3.0), radius=0.5, length=4.0)
    x = np.array([[1.0, 2.0, 3.0], [2.9, 2.0, 3.0], [1.0, 2.3, 3.4], [1.0, 3.0, 3.0]])
    np.testing.assert_allclose(depth(x, cyl), [0.5, 0.1, 0.0, -0.5], atol=1e-12)


def test_csv_round_trip(packings, tmp_path):
    spheres = packings["box"][1]
    path = tmp_path / "p.csv"
    write_packing_csv(path, spheres)
    assert path.read_text().splitlines()[0] == "x,y,z,r"
    np.testing.assert_array_equal(np.loadtxt(path, delimiter=",", skiprows=1), spheres)


@pytest.mark.parametrize("make, match", [
    (lambda: random_dense_packing(TINY_BOX, 0.0), "radius"),
    (lambda: random_dense_packing(TINY_BOX, -1e-3), "radius"),
    (lambda: random_dense_packing(TINY_BOX, float("nan")), "radius"),
    (lambda: random_dense_packing(TINY_BOX, 0.016), "region"),
    (lambda: random_dense_packing(BEAM, 0.023), "region"),
    (lambda: random_dense_packing("box", R), "region"),
    (lambda: random_dense_packing(TINY_BOX, R, target_fraction=0.7), "target_fraction"),
    (lambda: random_dense_packing(TINY_BOX, R, cell_spheres=1), "cell_spheres"),
    (lambda: random_dense_packing(TINY_BOX, R, wall_gap=1.5), "wall_gap"),
    (lambda: Box(lo=(0, 0, 0), hi=(1, 0, 1)), "hi"),
    (lambda: Box(lo=(0, 0), hi=(1, 1)), "lo"),
    (lambda: Cylinder(axis="x", center=(0, float("nan"), 0), radius=1, length=1), "center"),
    (lambda: Cylinder(axis="w", center=(0, 0, 0), radius=1, length=1), "axis"),
    (lambda: Cylinder(axis="x", center=(0, 0, 0), radius=0, length=1), "radius"),
    (lambda: Cylinder(axis="x", center=(0, 0, 0), radius=1, length=float("inf")), "length"),
    (lambda: write_packing_csv("unused.csv", np.zeros((3, 3))), "spheres"),
])
def test_bad_input(make, match):
    with pytest.raises(ValueError, match=match):
        make()
