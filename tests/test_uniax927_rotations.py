"""YADE's uniax.py specimen (927 spheres) with rotations free, YADE's default, in tension and in
compression, against YADE 2023.02a (tests/fixtures/uniax927/uniax_free.json; docs/rotations.md
section 8, cpm-law.md section 10).

The set-up is test_uniax927.py's with `rotations=True`: UniaxialStrainer blocks only the axial DOF
of its end spheres, so every sphere rotates (`loads.with_rotations` holds only fully prescribed
spheres). With rotations the specimen fails in compression: peak -25.97 MPa at -1.36e-3, where the
rotation-blocked run still rises at -73.6 MPa.

Measured here (ours vs YADE): tension peak 3.12808 vs 3.12864 MPa (-1.8e-4) at the same sample,
step 2660, strain there equal to 1.3e-9; whole curve L2 5.5e-4. Compression peak -25.9805 vs
-25.9739 MPa (+2.5e-4) at the same sample, step 2180, strain equal to 2e-11; whole curve L2 1.3e-2
(the softening branch is chaotic: single samples differ by up to 8 % there). The first 100 steps
agree to 2.3e-9 (tension) and 3.6e-11 (compression): the same arithmetic up to YADE's rounding.
"""
import json

import numpy as np
import pytest

from jaxdem_pod.app import metrics

from test_uniax927 import FIX, _at_rows, _simulate, rows_of

# Whole chunks past YADE's last rows (6400 and 2750), one compiled chunk for both modes.
RUN_STEPS = {"tension": 7000, "compression": 3000}
SIGN = {"tension": 1.0, "compression": -1.0}

pytestmark = pytest.mark.slow  # ~30 s


@pytest.fixture(scope="module")
def free():
    packing = json.loads((FIX / "uniax_packing.json").read_text())
    curves = json.loads((FIX / "uniax_free.json").read_text())
    runs = {mode: _simulate(packing, curves, mode, rotations=True, steps=steps) for mode, steps in RUN_STEPS.items()}
    return curves, runs


@pytest.mark.parametrize("mode", ["tension", "compression"])
def test_free_rotation_peak_and_curve(free, mode):
    curves, runs = free
    rows = rows_of(curves, mode)
    stress, strain = _at_rows(runs[mode], rows)
    i_yade, i_ours = int(np.argmax(SIGN[mode] * rows[:, 2])), int(np.argmax(SIGN[mode] * stress))
    assert abs(stress[i_ours] / rows[i_yade, 2] - 1) <= 1e-2      # measured 1.8e-4 / 2.5e-4
    assert abs(strain[i_ours] / rows[i_yade, 1] - 1) <= 1e-2      # the same sample in both
    assert metrics.relative_l2(stress, rows[:, 2]) <= 5e-2        # 5.5e-4 / 1.3e-2
    early = rows[:, 0] <= 100                                     # 2.3e-9 / 3.6e-11
    np.testing.assert_allclose(stress[early], rows[early, 2], rtol=1e-8)
    assert runs[mode]["r"].damage[:, 2].max() == 0 and runs[mode]["rebuilds"] == 0


def test_free_rotation_fails_in_compression(free):
    """With rotations the compressive peak is ~8 times the tensile one (YADE: 25.97 / 3.13 MPa) and
    the run softens past it (YADE stops at half the peak), unlike the rotation-blocked specimen."""
    curves, runs = free
    c, t = runs["compression"]["stress"], runs["tension"]["stress"]
    assert 7.5 < -c.min() / t.max() < 9.0
    assert c[2749] > 0.6 * c.min()
