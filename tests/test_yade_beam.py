"""Application 1 cases (i) and (ii) on the shared beam packing against YADE 2023.02a.

The fixtures come from tests/yade/beam_reference.py (rotations blocked). YADE's row n is its state
after step n: positions at t_(n+1) and velocities v^(n+1/2); our records are at t_n (on-step
velocities), so displacements are compared with a one-row shift.
"""
from pathlib import Path

import numpy as np
import pytest

import jaxdem_pod  # noqa: F401
from jaxdem_pod.dem import cpm, dynamics as dy, loads as ld, model as md, specimen as sp

FIXTURES = Path(__file__).parent / "fixtures"


@pytest.fixture(scope="module")
def beam():
    spec = sp.load_packing("beam")
    fixed = sp.spheres_near_plane(spec, "y", -0.2, 7e-3)
    driven = sp.spheres_near_plane(spec, "y", 0.2, 7e-3)
    probe = sp.nearest_sphere(spec, (0.0106, 0.0087, 0.0129))
    loads = ld.LoadBuilder(spec.n_spheres).fix(fixed).sine(driven, (0, 0, 1), 8.0e-5, 2.5e3).build()
    return spec, loads, probe, driven


@pytest.mark.parametrize("case,damping", [("undamped", 0.0), ("damped", 0.3)])
def test_beam_probe_and_kinetic_energy_match_yade(beam, case, damping):
    spec, loads, probe, driven = beam
    ref = np.load(FIXTURES / f"yade_beam_{case}.npz")
    model, contacts = md.build_model(spec, cpm.CpmMaterial(), loads, float(ref["dt"]), damping=damping)
    assert model.bonds.size == int(ref["n_bonds"])
    assert probe == int(ref["probe_index"])
    cmap = dy.full_map(model)
    rec = dy.make_recorder(spec.n_spheres, [probe], [driven], field_stride=1000)
    _, r, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap), 6000, rec, chunk=500,
                          contact_manager=contacts)
    uz = r.probe_displacement[1:, 0, 2]
    uz_yade = ref["probe_displacement"][:-1, 2]
    err_u = np.linalg.norm(uz - uz_yade) / np.linalg.norm(uz_yade)
    ke = r.kinetic_energy
    ke_yade = ref["kinetic_energy"]
    err_ke = np.linalg.norm(ke - ke_yade) / np.linalg.norm(ke_yade)
    assert err_u <= 0.01, f"probe z displacement differs from YADE by {err_u:.3%}"
    assert err_ke <= 0.02, f"kinetic energy differs from YADE by {err_ke:.3%}"
