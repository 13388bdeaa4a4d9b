"""YADE's uniax.py specimen (927 spheres), rotations blocked, in tension and in compression, against
YADE 2023.02a (cpm-law.md sections 9.3, 10, 11.14-11.15; fixtures in tests/fixtures/uniax927).

Set-up as YADE's UniaxialStrainer does it: only the axial DOF of the negIds / posIds spheres is
prescribed, each end moving at -/+ strainRate L0_s / 2 with L0_s = z(posIds[0]) - z(negIds[0]);
the other spheres start with the linear axial velocity field of setSpeeds. YADE's step 0 does
nothing (velocities are set at its end), so our step m is YADE's step m + 1: YADE's stress row n
(forces of its step n) is our step n - 1, and its strain row n is our displacement at step n.
Tension runs at +0.05 1/s, compression at -0.5 1/s (both read off the fixture's strains), damping
0.4, dt 0.8 of the P-wave step.

The tolerances are just above what was measured here: YADE vs us, and the worst of seven other
runs of ours that differ from it by rounding only (initial velocities perturbed by 1e-15 relative,
four runs; the normal strain as (d - L0) / L0, with YADE's cancellation; the end speed as a
backward difference, equal to the forward one up to rounding for a constant speed; the damping
factor rearranged). Once damage spreads the curves are chaotic at the 1e-4 level, so a rounding
change must not fail the test; a parameter change of 1e-4 does (below). Numbers in the
comments: measured vs YADE / worst of the rounding variants.
"""
import json
from pathlib import Path

import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.app import metrics
from jaxdem_pod.dem import cpm, dynamics as dy, loads as ld, model as md, specimen as sp
from jaxdem_pod.dem import slots as sl

FIX = Path(__file__).parent / "fixtures" / "uniax927"
# Our runs go past YADE's last rows (5520 and 7990) to whole chunks of CHUNK steps, so that tension
# and compression share one compiled chunk (same model shapes, same recorder).
RUN_STEPS = {"tension": 6000, "compression": 8000}
CHUNK = 1000

# (last YADE step of the window, largest relative stress error per 10-step sample in it).
TENSION_WINDOWS = [
    (100, 3e-9),     # 2.1e-9 / 2.1e-9: the same arithmetic up to YADE's rounding of its positions
    (400, 6e-5),     # 4.3e-5 / 4.7e-5
    (2000, 1e-4),    # 7.1e-5 / 7.1e-5 (damage starts)
    (2970, 3e-4),    # 1.1e-4 / 2.3e-4 (to the peak at step 2970)
    (3600, 1.1e-3),  # 1.4e-4 / 8.3e-4 (just after the peak)
    (4000, 1.7e-3),  # 8.1e-4 / 1.3e-3 (softening to 82 % of the peak)
    (5520, 8e-3),    # 2.8e-3 / 6.3e-3 (to YADE's stop, the first sample below half the peak)
]
COMPRESSION_WINDOWS = [
    (100, 1e-10),    # 4.4e-11 / 4.7e-11
    (400, 3e-6),     # 1.5e-6 / 1.5e-6
    (1000, 2.5e-4),  # 1.5e-4 / 1.5e-4
    (5000, 8e-4),    # 4.9e-4 / 6.5e-4
    (7990, 1.5e-3),  # 9.1e-4 / 1.1e-3 (to YADE's stop at strain -5e-3)
]


@pytest.fixture(scope="module")
def yade():
    packing = json.loads((FIX / "uniax_packing.json").read_text())
    curves = json.loads((FIX / "uniax_norot.json").read_text())
    return packing, curves


def rows_of(curves, mode):
    """YADE's rows (step, strain, stress Pa) of one curve, [k, 3]."""
    return np.array(curves[mode]["data"])


def strain_rate_from(curves, mode) -> float:
    """The strain rate YADE ran with: strain at the end of step n is n rate dt (cpm-law 9.3).

    The fixture's strains carry YADE's rounding of accumulated positions (~1e-9 relative), so the
    least-squares rate is rounded to 6 significant digits (uniax.py sets round numbers)."""
    data = rows_of(curves, mode)
    t = data[:, 0] * curves["dt"]
    rate = float(t @ data[:, 1] / (t @ t))
    assert np.abs(data[:, 1] - rate * t).max() <= 1e-6 * np.abs(data[:, 1]).max()  # strain is linear in step
    return float(f"{rate:.6g}")


def _simulate(packing, curves, mode, *, rotations=False, steps=None):
    s = np.array(packing["spheres"])
    spec = sp.Specimen(positions=s[:, :3], radii=s[:, 3])
    neg, pos = np.array(packing["negIds"]), np.array(packing["posIds"])
    axis, area, dt = packing["axis"], packing["area"], curves["dt"]
    assert axis == 2 and area == curves["area"]
    rate = strain_rate_from(curves, mode)
    material = cpm.CpmMaterial(young=24e9, poisson=0.2, sigma_t=3.5e6, friction_angle=float(np.arctan(0.8)),
                               eps_crack_onset=1e-4, rel_ductility=30.0, density=4800.0)
    z = spec.positions[:, axis]
    l0_s = z[pos[0]] - z[neg[0]]
    speed = 0.5 * rate * l0_s
    loads = (ld.LoadBuilder(spec.n_spheres).constant_velocity(neg, (0.0, 0.0, -speed), axes=(axis,))
             .constant_velocity(pos, (0.0, 0.0, speed), axes=(axis,)).build())
    model, cm = md.build_model(spec, material, loads, dt, damping=0.4, int_radius=1.5, rotations=rotations)
    cmap = dy.full_map(model)
    qdot0 = np.zeros(((2 if rotations else 1) * spec.n_spheres, 3))
    qdot0[:spec.n_spheres, axis] = -speed + (z - z[neg[0]]) / l0_s * 2 * speed  # setSpeeds (boundary entries unused)
    rec = dy.make_recorder(spec.n_spheres, [neg[0], pos[0]], [neg, pos], field_stride=100, energy=False)
    _, r, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap, qdot0=qdot0.ravel()),
                          steps or RUN_STEPS[mode], rec, chunk=CHUNK, contact_manager=cm)
    stress = (r.group_force[:, 0, axis] - r.group_force[:, 1, axis]) / (2 * area)  # tension positive
    # Strain after our step m (reference particles' centres), i.e. YADE's strain row m + 1.
    u_end = r.probe_displacement[:, :, axis]
    strain = (u_end[:, 1] - u_end[:, 0]) / l0_s + rate * dt  # displacement at step m + 1
    return dict(model=model, r=r, stress=stress, strain=strain, rate=rate, rebuilds=cm.rebuilds)


@pytest.fixture(scope="module")
def runs(yade):
    packing, curves = yade
    return {mode: _simulate(packing, curves, mode) for mode in ("tension", "compression")}


def _at_rows(run, rows):
    """Our (stress, strain) at YADE's sample rows (YADE step n is our step n - 1)."""
    idx = rows[:, 0].astype(int) - 1
    return run["stress"][idx], run["strain"][idx]


def _check_windows(rows, ours, windows, what):
    steps = rows[:, 0]
    err = np.abs(ours / rows[:, 2] - 1)
    lo = 0
    for hi, tol in windows:
        inside = (steps > lo) & (steps <= hi)
        assert inside.any()
        worst = int(np.argmax(np.where(inside, err, -1.0)))
        assert err[worst] <= tol, (f"{what}: stress differs from YADE by {err[worst]:.3e} at YADE step "
                                   f"{steps[worst]:.0f} (window ({lo}, {hi}], tolerance {tol:.1e})")
        lo = hi
    assert lo == steps[-1], "the windows cover every row of the fixture"


def test_setup_matches_yade(yade, runs):
    packing, curves = yade
    assert runs["tension"]["rate"] == 0.05 and runs["compression"]["rate"] == -0.5
    for mode in runs:  # our runs cover every row of YADE's (its last: 5520 and 7990)
        assert rows_of(curves, mode)[-1, 0] <= RUN_STEPS[mode]
    bonds = runs["tension"]["model"].bonds
    assert bonds.size == curves["nBonds"]
    l0 = np.linalg.norm(np.asarray(sl.stack3(bonds.sep0)), axis=1)
    assert np.mean(l0 / np.asarray(bonds.r_sum)) == pytest.approx(curves["meanRefLenOverSumR"], rel=1e-12)
    # At the end YADE has as many real interactions as bonds, all cohesive; ours: the bonds (which
    # cannot break with damLaw 1) and no late contact in either run.
    for mode, run in runs.items():
        assert run["r"].damage[:, 2].max() == 0 and run["rebuilds"] == 0, mode
        assert curves[mode]["nReal"] == curves[mode]["nCoh"] == run["model"].bonds.size


@pytest.mark.parametrize("mode,tol", [("tension", 2e-9), ("compression", 5e-11)])
def test_strain_follows_yade_at_every_sample(yade, runs, mode, tol):
    """The reference particles' strain: measured 1.3e-9 (tension; YADE's strains sit 1.3e-9 above
    n rate dt, its rounding of accumulated positions) and 2.4e-11 (compression)."""
    rows = rows_of(yade[1], mode)
    _, strain = _at_rows(runs[mode], rows)
    np.testing.assert_allclose(strain, rows[:, 1], rtol=tol, atol=0)


def test_tension_curve_sample_by_sample(yade, runs):
    """Every 10-step sample from the elastic branch through the peak to YADE's stop at half the peak."""
    rows = rows_of(yade[1], "tension")
    stress, _ = _at_rows(runs["tension"], rows)
    _check_windows(rows, stress, TENSION_WINDOWS, "tension")
    # Whole curve: 4.5e-4 / 8.3e-4.
    assert metrics.relative_l2(stress, rows[:, 2]) <= 1.1e-3


def test_tension_peak(yade, runs):
    """Peak 3.44125 MPa vs YADE's 3.44112 MPa: 3.6e-5 (rounding variants: within 6.7e-5) at the same
    sample, step 2970 (in every variant); strain there equal up to YADE's rounding (1.3e-9)."""
    rows = rows_of(yade[1], "tension")
    stress, strain = _at_rows(runs["tension"], rows)
    i_yade, i_ours = int(np.argmax(rows[:, 2])), int(np.argmax(stress))
    assert rows[i_ours, 0] == rows[i_yade, 0]
    assert abs(stress[i_ours] / rows[i_yade, 2] - 1) <= 1e-4
    assert abs(strain[i_ours] / rows[i_yade, 1] - 1) <= 2e-9
    # At full resolution our peak lies within one sample interval of it and the curve softens after.
    full = runs["tension"]["stress"]
    m = int(np.argmax(full))
    assert abs((m + 1) - 2970) < 10 and full[m] <= stress[i_ours] * (1 + 1e-5)
    assert stress[-1] < 0.5 * stress[i_ours]


def test_compression_curve_sample_by_sample(yade, runs):
    """Every 10-step sample of the rotation-blocked compression run to strain -5e-3 (-73.6 MPa)."""
    rows = rows_of(yade[1], "compression")
    stress, _ = _at_rows(runs["compression"], rows)
    _check_windows(rows, stress, COMPRESSION_WINDOWS, "compression")
    # Whole curve: 2.4e-4 / 3.0e-4.
    assert metrics.relative_l2(stress, rows[:, 2]) <= 4e-4


def test_compression_has_no_peak_before_yade_stops(yade, runs):
    """With rotations blocked the compressive stress still rises at -5e-3 (cpm-law 10: no peak, fc/ft
    > 21): in both codes the extreme is the last sample, step 7990, -73.6128 vs -73.5918 MPa, 2.9e-4
    (rounding variants: within 3.7e-4); strain there 2.4e-11 apart."""
    rows = rows_of(yade[1], "compression")
    stress, strain = _at_rows(runs["compression"], rows)
    i_yade, i_ours = int(np.argmin(rows[:, 2])), int(np.argmin(stress))
    assert i_ours == i_yade and i_ours == len(rows) - 1
    assert abs(stress[i_ours] / rows[i_yade, 2] - 1) <= 5e-4
    assert abs(strain[i_ours] / rows[i_yade, 1] - 1) <= 5e-11
    # Sampled every 100 steps the magnitude rises all the way (at 10 steps it wobbles by ~1 kPa).
    assert np.all(np.diff(stress[9::10]) < 0)
