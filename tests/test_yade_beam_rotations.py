"""Application 3 with rotations (experiments/uniaxial_{compression,tension}_rotations.toml, case
`full`) against YADE 2023.02a's runs of the same set-up (tests/fixtures/yade_beam_*_rot.npz,
docs/rotations.md section 6: tests/yade/beam_reference.py compression_rot / tension_rot).

The fixtures' `stress` has the raw sign F_y / (pi R^2) of the force the driven spheres receive in
step n, from positions x^n: positive in compression. Measured here:
- compression: peak 26.48272 vs 26.48274 MPa (-7.4e-7) at the same step 3479, strain there
  identical; stress within 3.5e-9 of the peak up to step 3000 and 1.0e-6 up to the peak; 9.0 vs
  8.8 MPa at step 3999 (drop from the peak 66.0 % in YADE, 66.9 % here); whole run L2 1.8e-3;
  kinetic energy (translational + rotational) at step 3830 1.006 J in YADE, 0.996 J here.
- tension: peak 3.5216135 MPa in both (4e-12) at step 1541; whole run L2 3.5e-9; 90.6 % drop.
"""
from pathlib import Path

import numpy as np
import pytest

from jaxdem_pod.app import config as C
from jaxdem_pod.app.build import build_setup
from jaxdem_pod.dem import dynamics as dy

ROOT = Path(__file__).resolve().parents[1]
SIGN = {"compression": 1.0, "tension": -1.0}  # of the fixtures' raw stress in the loading direction

pytestmark = pytest.mark.slow  # ~1 min


@pytest.fixture(scope="module", params=["compression", "tension"])
def run(request):
    mode = request.param
    cfg = C.load_config(ROOT / "experiments" / f"uniaxial_{mode}_rotations.toml")
    setup = build_setup(cfg)
    assert setup.model.rotations and cfg.damping.run == 0.0
    model = setup.model
    cmap = dy.full_map(model)
    _, rec, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap), cfg.time.steps, setup.recorder(),
                            contact_manager=setup.contacts)
    yade = np.load(ROOT / "tests" / "fixtures" / f"yade_beam_{mode}_rot.npz")
    assert int(yade["probe_index"]) == setup.probe and len(yade["stress"]) == cfg.time.steps
    assert int(yade["n_bonds"]) == model.bonds.size
    return mode, rec, yade, setup


def test_beam_with_rotations_peak_and_softening(run):
    mode, rec, yade, _ = run
    sign = SIGN[mode]
    ours = rec.group_force[:, 0, 1] / (np.pi * 0.02241 ** 2)
    ref = yade["stress"]
    i_y, i_o = int(np.argmax(sign * ref)), int(np.argmax(sign * ours))
    assert abs(ours[i_o] / ref[i_y] - 1) <= 3e-2                          # 7.4e-7 / 4e-12
    assert abs(yade["strain"][i_o] / yade["strain"][i_y] - 1) <= 3e-2     # the same step
    assert abs(i_o - i_y) <= 5
    # Post-peak drop of at least 30 % of the peak within the run (66.9 % / 90.6 %; YADE 66.0 / 90.6 %).
    assert (sign * ours[i_o:]).min() <= 0.7 * sign * ours[i_o]
    assert np.abs(ours[:3000] - ref[:3000]).max() <= 1e-8 * abs(ref[i_y])  # 3.5e-9 / 3.0e-9
    assert np.linalg.norm(ours - ref) / np.linalg.norm(ref) <= 5e-3       # 1.8e-3 / 3.5e-9


def test_beam_with_rotations_spins_like_yade(run):
    """Probe angular velocity (ours on-step, YADE's w^{n+1/2}) and the rotational share of the
    kinetic energy before the peak."""
    mode, rec, yade, _ = run
    w_ref = yade["probe_angular_velocity"][:1500]
    w = rec.probe_angular_velocity[:1500, 0]
    # Ours is on-step, (w^{n-1/2} + w^{n+1/2}) / 2: 3.9e-9 / 8.5e-9 of the peak.
    assert np.abs(w[1:] - 0.5 * (w_ref[1:] + w_ref[:-1])).max() <= 2e-8 * np.abs(w_ref).max()
    ke_ref = yade["kinetic_energy"] + yade["rotational_kinetic_energy"]
    for step in (1000, 1500):
        share = rec.rotational_kinetic_energy[step] / rec.kinetic_energy[step]
        # on-step vs half-step energies: 2.3 % / 3.8 % (compression) apart
        assert share == pytest.approx(yade["rotational_kinetic_energy"][step] / ke_ref[step], rel=5e-2)
