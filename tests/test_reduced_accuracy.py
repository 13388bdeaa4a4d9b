"""Accuracy of the reduced runs, pinned on small versions of the applications (regression tests).

Both use the conftest block (489 spheres, |y| <= 0.05 m, a quarter of the beam), face y = -0.05
fixed and face y = +0.05 driven, and the beam's material and dt:

- beam-like vibration (Application 1 in small): the driven face follows 2e-5 sin(2 pi 2500 t)
  along z (the beam's frequency, a quarter of its amplitude); POD basis from the first 1000 steps
  of the damped (0.3) run, every step; undamped reduced and full runs of 2000 steps, Eq. 24 RMSE
  on every 10th step;
- adaptive uniaxial stretch (Application 3 in small): the driven face pulled at 0.015 m/s (strain
  rate 0.15 1/s, as experiments/uniaxial_tension.toml) for 2700 steps, through the full run's peak
  (step 2602) into its first drop; cyclic updates (reduced.adaptive.run_cyclic: 9 cycles of 300
  steps, 100 of them full order) with the static lifting of the end motion. The runs stop there
  because the full run fractures from step ~2800 and the reduced one does not (it stays on a
  plateau whose 1 % wiggles decide where its maximum falls: through step 3000 a 1e-4 change of the
  Young modulus moves the peak error from 1.1 % to 1.9 %); up to step 2700 such parameter changes
  move every pinned number by at most 1.2 %.

The pinned values were measured here; the same runs with the load perturbed by 1e-15 relative
reproduce them to six digits, so the 3 % bands are for deliberate changes (a different basis, a
different reduced model), not rounding. A change that moves a pinned value on purpose must update it.
"""
import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.app import metrics
from jaxdem_pod.dem import dynamics as dy, loads as ld, model as md
from jaxdem_pod.reduced import adaptive as ad, pod, rom

from conftest import BEAM_DT, block_faces, block_vibration

BAND = 0.03  # relative band around a pinned value


def _pinned(value, measured, what):
    assert abs(value / measured - 1) <= BAND, f"{what}: {value:.6g}, pinned at {measured:.6g} (+-{BAND:.0%})"


# --- beam-like vibration, fixed basis ---------------------------------------------------------

VIB_MODES = 10
VIB_RMSE = 8.58556      # %, Eq. 24 of the 10-mode reduced run (9 modes: 9.759 %, 11 modes: 9.257 %)
VIB_PROJECTION = 4.7126  # %, the full run projected onto the same basis frame by frame
VIB_BOUND = 2.43469     # %, rmse_lower_bound_percent of the full run for 10 modes


@pytest.fixture(scope="module")
def vibration(block, material):
    undamped, damped, driven, probe = block_vibration(block, material)
    cmap = dy.full_map(undamped)
    every_step = dy.make_recorder(block.n_spheres, [probe], [driven], field_stride=1, energy=False)
    # Same compiled chunk for both full-order runs (damping is a value, not a shape).
    _, snaps, _ = dy.simulate(damped, cmap, dy.initial_state(damped, cmap), 1000, every_step, chunk=500)
    _, full, _ = dy.simulate(undamped, cmap, dy.initial_state(undamped, cmap), 2000, every_step, chunk=500)
    free = np.asarray(undamped.free)
    basis = pod.pod_basis(snaps.fields, free, n_modes=VIB_MODES)
    rmap = rom.reduced_map(undamped, basis)
    rec = dy.make_recorder(block.n_spheres, [probe], [driven], field_stride=10, energy=False)
    _, red, _ = dy.simulate(undamped, rmap, dy.initial_state(undamped, rmap), 2000, rec, chunk=500)
    return undamped, basis, full.fields[::10], red


def test_vibration_reduced_rmse_is_pinned(vibration):
    model, basis, truth, red = vibration
    free = np.asarray(model.free)
    assert red.fields.shape == truth.shape
    rmse = metrics.rmse_percent(truth, red.fields)
    bound = metrics.rmse_lower_bound_percent(truth, free, [VIB_MODES])[VIB_MODES]
    phi = basis.modes
    projection = metrics.rmse_percent(truth, np.where(free, (phi @ (phi.T @ truth.T)).T, truth))
    # No run in this basis beats the truth's own projection onto it, and no 10-mode basis beats the bound.
    assert bound <= projection <= rmse
    _pinned(bound, VIB_BOUND, "lower bound %")
    _pinned(projection, VIB_PROJECTION, "projection RMSE %")
    _pinned(rmse, VIB_RMSE, "reduced-run RMSE %")
    # Prescribed DOFs follow the load exactly in the reduced run.
    np.testing.assert_allclose(red.fields[:, ~free], truth[:, ~free], rtol=0, atol=1e-18)


# --- adaptive uniaxial stretch ----------------------------------------------------------------

STRETCH_SPEED = 0.015  # m/s
STRETCH_LENGTH, STRETCH_RADIUS = 0.1, 0.02241  # m: strain = end displacement / length, stress = F / (pi R^2)
STRETCH_STEPS = 2700
# run_cyclic(cycle 300, 100 snapshots, 20 modes, lifting): peak stress error, strain-at-peak error,
# curve L2 error, curve L2 error up to the full run's peak (all relative to the full run). Without
# the lifting (the paper's bases): +0.01463, -0.03574, 0.01053, 0.008988; one mode less: +0.01270,
# +0.03382, 0.01022, 0.008571; without the switch velocity in the basis: +0.01194, +0.03728,
# 0.00986, 0.008137.
ADAPTIVE = dict(peak=0.011406, strain_at_peak=0.032283, l2=0.0096893, l2_pre_peak=0.0080236)


def _stress_strain(rec):
    return (-rec.group_force[:, 0, 1] / (np.pi * STRETCH_RADIUS ** 2),
            STRETCH_SPEED * rec.time / STRETCH_LENGTH)


@pytest.fixture(scope="module")
def stretch(block, material):
    fixed, driven, probe = block_faces(block)
    loads = ld.LoadBuilder(block.n_spheres).fix(fixed).constant_velocity(driven, (0.0, STRETCH_SPEED, 0.0)).build()
    model, _ = md.build_model(block, material, loads, BEAM_DT)
    cmap = dy.full_map(model)
    rec = dy.make_recorder(block.n_spheres, [probe], [driven], field_stride=10, energy=False)
    # The full run in the chunk shape of run_cyclic's snapshot stretches (100 steps, fields every step):
    # one compiled program for both.
    _, full, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap), STRETCH_STEPS,
                             dy.make_recorder(block.n_spheres, [probe], [driven], field_stride=1, energy=False),
                             chunk=100)
    d = np.asarray(model.loads.displacement(model.dt) - model.loads.displacement(0.0))
    psi = rom.static_lifting(model, dy.initial_state(model, cmap), d / np.abs(d).max())
    out = ad.run_cyclic(model, dy.initial_state(model, cmap), STRETCH_STEPS, rec, cycle_steps=300, n_snapshots=100,
                        n_modes=20, lifting=psi[:, None])
    return full, out


def test_adaptive_stretch_accuracy_is_pinned(stretch):
    full, out = stretch
    assert out.full_order_steps == 900 and len(out.bases) == 9
    sf, ef = _stress_strain(full)
    s, e = _stress_strain(out.recording)
    i, j = int(np.argmax(sf)), int(np.argmax(s))
    # The full run peaks inside the run (4.1266 MPa at step 2602) and falls after it (2.6 % by the end).
    assert i < STRETCH_STEPS - 50 and sf[-1] < 0.99 * sf[i]
    errors = dict(peak=(s[j] - sf[i]) / sf[i], strain_at_peak=(e[j] - ef[i]) / ef[i],
                  l2=metrics.curve_l2_error(e, s, ef, sf),
                  l2_pre_peak=metrics.curve_l2_error(e[e <= ef[i]], s[e <= ef[i]], ef[: i + 1], sf[: i + 1]))
    for key, measured in ADAPTIVE.items():
        _pinned(errors[key], measured, key)
