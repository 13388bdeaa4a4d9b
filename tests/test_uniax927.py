"""YADE's uniax.py specimen (927 spheres), rotation-blocked tension, against YADE 2023.02a
(cpm-law.md sections 9.3, 10, 11.14-11.15; fixtures in tests/fixtures/uniax927).

Set-up as YADE's UniaxialStrainer does it: only the axial DOF of the negIds / posIds spheres is
prescribed, each end moving at -/+ strainRate L0_s / 2 with L0_s = z(posIds[0]) - z(negIds[0]);
the other spheres start with the linear axial velocity field of setSpeeds. YADE's step 0 does
nothing (velocities are set at its end), so our step m is YADE's step m + 1: YADE's stress row n
(forces of its step n) is our step n - 1, and its strain row n is our displacement at step n.
"""
import json
from pathlib import Path

import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import cpm, dynamics as dy, loads as ld, model as md, specimen as sp
from jaxdem_pod.dem import slots as sl

FIX = Path(__file__).parent / "fixtures" / "uniax927"
N_STEPS = 3200  # YADE's peak is at step 2970


@pytest.fixture(scope="module")
def yade():
    packing = json.loads((FIX / "uniax_packing.json").read_text())
    curves = json.loads((FIX / "uniax_norot.json").read_text())
    return packing, curves


def strain_rate_from(curves) -> float:
    """The strain rate YADE ran with: strain at the end of step n is n rate dt (cpm-law 9.3).

    The fixture's strains carry YADE's rounding of accumulated positions (~1e-9 relative), so the
    least-squares rate is rounded to 6 significant digits (uniax.py sets a round number)."""
    data = np.array(curves["tension"]["data"])
    t = data[:, 0] * curves["dt"]
    rate = float(t @ data[:, 1] / (t @ t))
    assert np.abs(data[:, 1] - rate * t).max() <= 1e-6 * np.abs(data[:, 1]).max()  # strain is linear in step
    return float(f"{rate:.6g}")


@pytest.fixture(scope="module")
def run(yade):
    packing, curves = yade
    s = np.array(packing["spheres"])
    spec = sp.Specimen(positions=s[:, :3], radii=s[:, 3])
    neg, pos = np.array(packing["negIds"]), np.array(packing["posIds"])
    axis, area, dt = packing["axis"], packing["area"], curves["dt"]
    assert axis == 2 and area == curves["area"]
    rate = strain_rate_from(curves)
    material = cpm.CpmMaterial(young=24e9, poisson=0.2, sigma_t=3.5e6, friction_angle=float(np.arctan(0.8)),
                               eps_crack_onset=1e-4, rel_ductility=30.0, density=4800.0)
    z = spec.positions[:, axis]
    l0_s = z[pos[0]] - z[neg[0]]
    speed = 0.5 * rate * l0_s
    loads = (ld.LoadBuilder(spec.n_spheres).constant_velocity(neg, (0.0, 0.0, -speed), axes=(axis,))
             .constant_velocity(pos, (0.0, 0.0, speed), axes=(axis,)).build())
    model, cm = md.build_model(spec, material, loads, dt, damping=0.4, int_radius=1.5)
    cmap = dy.full_map(model)
    qdot0 = np.zeros((spec.n_spheres, 3))
    qdot0[:, axis] = -speed + (z - z[neg[0]]) / l0_s * 2 * speed  # setSpeeds (boundary entries unused)
    rec = dy.make_recorder(spec.n_spheres, [neg[0], pos[0]], [neg, pos], field_stride=100, energy=False)
    _, r, timing = dy.simulate(model, cmap, dy.initial_state(model, cmap, qdot0=qdot0.ravel()), N_STEPS, rec,
                               chunk=800, contact_manager=cm)
    stress = (r.group_force[:, 0, axis] - r.group_force[:, 1, axis]) / (2 * area)  # tension positive
    # Strain after our step m (reference particles' centres), i.e. YADE's strain row m + 1.
    u_end = r.probe_displacement[:, :, axis]
    strain = (u_end[:, 1] - u_end[:, 0]) / l0_s + rate * dt  # displacement at step m + 1
    return dict(model=model, r=r, stress=stress, strain=strain, rate=rate, l0_s=l0_s, dt=dt, timing=timing)


def _rows(curves, upto):
    data = np.array(curves["tension"]["data"])
    return data[data[:, 0] <= upto]


def test_setup_matches_yade(yade, run):
    packing, curves = yade
    assert run["rate"] == 0.05
    bonds = run["model"].bonds
    assert bonds.size == curves["nBonds"] == 5042
    l0 = np.linalg.norm(np.asarray(sl.stack3(bonds.sep0)), axis=1)
    assert np.mean(l0 / np.asarray(bonds.r_sum)) == pytest.approx(curves["meanRefLenOverSumR"], rel=1e-12)
    # No late contacts form in tension (YADE: 5042 real interactions, all cohesive, at the end).
    assert run["r"].damage[:, 2].max() == 0


def test_elastic_branch_tight(yade, run):
    """First 100 steps: the same computation up to YADE's rounding of accumulated positions."""
    rows = _rows(yade[1], 100)
    ours = run["stress"][rows[:, 0].astype(int) - 1]
    np.testing.assert_allclose(ours, rows[:, 2], rtol=1e-7)
    np.testing.assert_allclose(run["strain"][rows[:, 0].astype(int) - 1], rows[:, 1], rtol=1e-8)  # YADE strains: +1.3e-9 systematic


def test_pre_peak_curve(yade, run):
    rows = _rows(yade[1], 1000)
    ours = run["stress"][rows[:, 0].astype(int) - 1]
    err = np.abs(ours / rows[:, 2] - 1)
    assert err.max() <= 1e-3, f"max relative stress error {err.max():.2e} at YADE step {rows[err.argmax(), 0]:.0f}"


def test_tension_peak(yade, run):
    curves = yade[1]
    rows = _rows(curves, N_STEPS)
    y_peak = rows[:, 2].max()
    assert y_peak == pytest.approx(curves["tension"]["peak"])
    assert y_peak == pytest.approx(3.44e6, rel=1e-3)
    y_peak_strain = rows[rows[:, 2].argmax(), 1]
    stress, strain = run["stress"], run["strain"]
    m = int(np.argmax(stress))
    assert m < N_STEPS - 100, "our peak must lie inside the run, with softening after it"
    assert stress[m] == pytest.approx(y_peak, rel=0.01)
    assert strain[m] == pytest.approx(y_peak_strain, rel=0.05)
    # Sampled like YADE (every 10 steps), the peak is the same row.
    sampled = stress[rows[:, 0].astype(int) - 1]
    assert rows[np.argmax(sampled), 0] == rows[np.argmax(rows[:, 2]), 0]
    # Softening after the peak follows YADE (cpm-law 10: post-peak within 0.4% for the oracle).
    post = rows[rows[:, 0] > rows[np.argmax(rows[:, 2]), 0]]
    np.testing.assert_allclose(stress[post[:, 0].astype(int) - 1], post[:, 2], rtol=0.01)
    assert stress[-1] < stress[m]
