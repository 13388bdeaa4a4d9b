"""Shared small fixtures for the engine tests.

`block` is a sub-block of the packaged beam (spheres with centre y in [-0.05, 0.05] m, 489 spheres),
small enough that thousands of steps run in seconds on two CPU cores.
"""
import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import cpm, loads as ld, model as md
from jaxdem_pod.dem import specimen as sp

BEAM_DT = 7.545e-7  # s, experiments.md (0.482 of the P-wave step)
BLOCK_HALF_LENGTH = 0.05  # m


def sub_block(specimen: sp.Specimen, half_length: float, axis: int = 1) -> sp.Specimen:
    """Spheres of `specimen` whose centre lies within half_length (m) of 0 along `axis`."""
    c = specimen.positions[:, axis]
    keep = np.abs(c) <= half_length
    return sp.Specimen(positions=specimen.positions[keep], radii=specimen.radii[keep])


@pytest.fixture(scope="session")
def beam() -> sp.Specimen:
    return sp.load_packing("beam")


@pytest.fixture(scope="session")
def block(beam) -> sp.Specimen:
    return sub_block(beam, BLOCK_HALF_LENGTH)


@pytest.fixture(scope="session")
def material() -> cpm.CpmMaterial:
    """Table 1 of experiments.md (the CpmMaterial defaults, spelled out so a changed default shows)."""
    return cpm.CpmMaterial(density=4800.0, young=24e9, poisson=0.2, sigma_t=3.5e6,
                           friction_angle=float(np.arctan(0.8)), eps_crack_onset=1e-4, rel_ductility=30.0)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def block_faces(block: sp.Specimen):
    """(fixed face y = -0.05 m, driven face y = +0.05 m, probe at the centre) of the block."""
    return (sp.spheres_near_plane(block, "y", -0.05, 7e-3), sp.spheres_near_plane(block, "y", 0.05, 7e-3),
            sp.nearest_sphere(block, (0.0, 0.0, 0.0)))


def block_vibration(block: sp.Specimen, material: cpm.CpmMaterial, amplitude: float = 2e-5, frequency: float = 2.5e3):
    """Application 1 in small: the driven face follows amplitude sin(2 pi frequency t) along z (m, Hz).
    Returns the undamped and the damped (0.3, the snapshot runs') models, the driven face and the probe."""
    _, driven, probe = faces = block_faces(block)
    loads = ld.LoadBuilder(block.n_spheres).fix(faces[0]).sine(driven, (0, 0, 1), amplitude, frequency).build()
    undamped, _ = md.build_model(block, material, loads, BEAM_DT, damping=0.0)
    damped, _ = md.build_model(block, material, loads, BEAM_DT, damping=0.3)
    return undamped, damped, driven, probe
