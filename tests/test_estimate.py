"""The a-posteriori error estimate of reduced runs (reduced/estimate.py): the exact modal
response it integrates, and the estimate on the conftest block.

Beam-like vibration in small (as tests/test_reduced_accuracy.py): face y = -0.05 fixed, face
y = +0.05 driven along z with 2e-5 sin(2 pi 2500 t); POD basis from the first 1000 steps of the
damped (0.3) run; undamped reduced runs of 2000 steps, fields every 10 steps, recorded with the
full-order force at the field frames (the estimate's residual).
"""
import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem_pod.app import metrics
from jaxdem_pod.dem import dynamics as dy
from jaxdem_pod.reduced import estimate as est, pod, rom

from conftest import block_vibration

STEPS = 2000
STRIDE = 10


@pytest.fixture(scope="module")
def case(block, material):
    undamped, damped, driven, probe = block_vibration(block, material)
    cmap = dy.full_map(undamped)
    every = dy.make_recorder(block.n_spheres, [probe], [driven], field_stride=1, energy=False)
    _, snaps, _ = dy.simulate(damped, cmap, dy.initial_state(damped, cmap), 1000, every, chunk=500)
    basis = pod.pod_basis(snaps.fields, np.asarray(undamped.free), n_modes=10)

    def reduced(phi, k, n_steps=STEPS):
        """(map, recording, the final (bond, contact) histories) of an undamped reduced run in phi."""
        rmap = rom.reduced_map(undamped, phi)
        rec = dy.make_recorder(block.n_spheres, [probe], [driven], field_stride=STRIDE // k, energy=False,
                               frame_forces=True)
        final, red, _ = dy.simulate(undamped, rmap, dy.initial_state(undamped, rmap), n_steps // k, rec, k=k,
                                    chunk=500)
        return rmap, red, (final.bonds, final.contacts)

    return dict(model=undamped, cmap=cmap, probe=probe, driven=driven, basis=basis, reduced=reduced,
                jacobi=est.block_jacobi(undamped))


def _reference_columns(model, histories, columns):
    """K c by Jacobian-vector products of the whole force (`rom.stiffness_operator`), per column."""
    cmap = dy.full_map(model)
    state = dataclasses.replace(dy.initial_state(model, cmap), bonds=histories[0], contacts=histories[1])
    u, v, _ = dy.force_inputs(model, cmap, state)
    op = rom.stiffness_operator(model, state, u, v, model.dt)
    return np.stack([np.asarray(op(jnp.asarray(c))) for c in columns])


def test_slot_tangents_give_the_stiffness_of_the_whole_force(case, rng):
    """W^T K W from the slots' own Jacobians (3 products) equals W^T K W by products of the whole
    force, at rest and with a run's shear histories and damage (kappa raised to 3 eps0 on every
    third bond); rows of W on prescribed DOFs do not count."""
    model = case["model"]
    cmap = dy.full_map(model)
    final, _, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap), 300,
                              dy.make_recorder(model.n_spheres, energy=False), chunk=300)
    eps0 = float(np.asarray(dy.contact_constants(model).eps0))
    kappa = np.asarray(final.bonds.kappa).copy()
    kappa[::3] = 3 * eps0
    damaged = (dataclasses.replace(final.bonds, kappa=jnp.asarray(kappa)), final.contacts)
    w = rng.normal(size=(3 * model.n_spheres, 6))
    free = np.asarray(model.free)
    forms = {}
    for name, histories in (("rest", est.rest_histories(model)), ("damaged", damaged)):
        ref = np.where(free[:, None], w, 0.0).T @ _reference_columns(model, histories, w.T).T
        forms[name] = est.stiffness_form(model, w, histories)
        np.testing.assert_allclose(forms[name], ref, rtol=0, atol=1e-12 * np.abs(ref).max())
        np.testing.assert_array_equal(est.stiffness_form(model, np.where(free[:, None], w, 5.0), histories),
                                      forms[name])
    # The histories enter (at zero normal strain the law is on its undamaged compressive branch, so
    # the difference is the shear's: 7e-4 of the largest entry), and the two paths agree on both.
    assert np.abs(forms["damaged"] - forms["rest"]).max() > 1e-4 * np.abs(forms["rest"]).max()


def test_modal_response_is_exact_for_piecewise_linear_forcing():
    """y'' + w^2 y = h(t) from rest: for a step to h0 at t = 0+ ... here a ramp h = b t (b = h1 / t1)
    then constant h1, the closed forms y = b (t - sin(w t) / w) / w^2 on the ramp, and after it the
    free oscillation about h1 / w^2 that continues the ramp's end state."""
    w, t1, h1 = np.array([3.0e4, 7.0e3]), 2e-4, np.array([5.0, -2.0])
    b = h1 / t1
    times = np.linspace(t1 / 50, 3 * t1, 150)
    forcing = np.where(times[:, None] <= t1, b * times[:, None], h1)
    y = est.modal_response(w, forcing, times)
    ramp = b * (t1 - np.sin(w * t1) / w) / w ** 2
    ramp_v = b * (1 - np.cos(w * t1)) / w ** 2
    s = np.clip(times[:, None] - t1, 0.0, None)
    after = h1 / w ** 2 + (ramp - h1 / w ** 2) * np.cos(w * s) + ramp_v / w * np.sin(w * s)
    exact = np.where(times[:, None] <= t1, b * (times[:, None] - np.sin(w * times[:, None]) / w) / w ** 2, after)
    np.testing.assert_allclose(y, exact, rtol=1e-9, atol=1e-12 * np.abs(exact).max())


def test_modal_response_same_on_even_and_uneven_frames():
    """The even frames' two-step recurrence and the interval-by-interval update give the same exact
    ramp response y = b (t - sin(w t) / w) / w^2, with frames at t = 0 (at rest) in front."""
    w, b = np.array([2.0e4, 3.1e5, 50.0]), np.array([1e6, -3e5, 2e4])
    even = np.concatenate([[0.0, 0.0], np.arange(1, 701) * 6.5e-6])
    uneven = np.sort(np.concatenate([even, [1.3e-5 + 2e-7, 2.6e-3 - 1e-7]]))
    for times in (even, uneven):
        y = est.modal_response(w, b * times[:, None], times)
        exact = b * (times[:, None] - np.sin(w * times[:, None]) / w) / w ** 2
        np.testing.assert_allclose(y, exact, rtol=1e-9, atol=1e-12 * np.abs(exact).max())


def test_transport_of_a_resonant_residual_grows_linearly():
    """One mode forced at its own frequency grows as t / (2 w) (the resonant amplification a static
    compliance misses): h = sin(w t) gives y = (sin(w t) - w t cos(w t)) / (2 w^2)."""
    w = np.array([2 * np.pi * 2.5e3])
    times = np.arange(1, 4001) * 2e-6
    y = est.modal_response(w, np.sin(w * times)[:, None], times)[:, 0]
    exact = (np.sin(w * times) - w * times * np.cos(w * times)) / (2 * w ** 2)
    assert np.abs(y - exact).max() < 2e-3 * np.abs(exact).max()


def test_full_rank_basis_has_no_error(case):
    """A basis spanning every free DOF makes the reduced run the full run: the estimate vanishes."""
    model = case["model"]
    free = np.asarray(model.free)
    phi = np.eye(free.size)[:, free]
    rmap, red, histories = case["reduced"](phi, 1, n_steps=300)
    per_frame, percent = est.error_estimate(model, rmap, red, histories, jacobi_inv=case["jacobi"])
    assert per_frame.shape == (red.fields.shape[0],)
    assert percent < 1e-6 and np.all(per_frame < 1e-6)


def test_frame_forces_are_the_force_the_step_integrates(case):
    """The recorded frame force f_j is the force the step from frame j integrated: undamped, the
    probe's recorded acceleration at that step is f_j / m (full order) and Phi M_q^-1 Phi^T f_j
    (reduced, 5 modes at k = 2); prescribed DOFs carry none. The residual r_j = (I - P) f_j has
    no part the basis carries: Phi^T r_j = 0."""
    model, probe = case["model"], case["probe"]
    dofs = 3 * probe + np.arange(3)
    free, mass = np.asarray(model.free), np.asarray(model.dof_masses())
    rec = dy.make_recorder(model.n_spheres, [probe], [case["driven"]], field_stride=STRIDE, energy=False,
                           frame_forces=True)
    _, full, _ = dy.simulate(model, case["cmap"], dy.initial_state(model, case["cmap"]), 100, rec, chunk=50)
    at_frames = np.searchsorted(full.steps, full.field_steps)
    scale = np.abs(full.probe_acceleration).max()
    np.testing.assert_allclose(full.frame_forces[:, dofs] / mass[dofs], full.probe_acceleration[at_frames, 0],
                               rtol=0, atol=1e-12 * scale)
    assert np.all(full.frame_forces[:, ~free] == 0) and np.abs(full.frame_forces).max() > 0
    rmap, red, _ = case["reduced"](case["basis"].truncate(5).modes, 2, n_steps=100)
    phi = np.asarray(rmap.basis)
    accel = red.frame_forces @ phi @ np.asarray(rmap.mass_inv).T @ phi[dofs].T
    at_frames = np.searchsorted(red.steps, red.field_steps)
    np.testing.assert_allclose(accel, red.probe_acceleration[at_frames, 0], rtol=0,
                               atol=1e-10 * np.abs(red.probe_acceleration).max())
    r = est.frame_residuals(model, rmap, red.frame_forces)
    assert np.abs(r @ phi).max() < 1e-10 * np.abs(red.frame_forces @ phi).max()
    # The factors the estimate works with (R is never formed there) give R's products.
    factors, rng = est.residual_factors(model, rmap, red.frame_forces), np.random.default_rng(0)
    w, y = rng.standard_normal((r.shape[1], 4)), rng.standard_normal((r.shape[0], 4))
    np.testing.assert_allclose(factors @ w, r @ w, rtol=0, atol=1e-12 * np.abs(r @ w).max())
    np.testing.assert_allclose(factors.rmatmul(y), r.T @ y, rtol=0, atol=1e-12 * np.abs(r.T @ y).max())


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="the error-transport estimate misses the truncation's growth on this damaging "
                   "block: 3 modes read 5.2 % against a true 14.2 %, 10 modes 7.4 % against 8.6 % (k = 1, "
                   "before the calibration factor 2, which leaves the ratio; n_enrich 10-80 changes it little), "
                   "docs/rom-accuracy.md")
def test_estimate_grows_when_modes_are_removed(case):
    model, basis = case["model"], case["basis"]
    values = {}
    for m in (3, 10):
        rmap, red, histories = case["reduced"](basis.truncate(m).modes, 1)
        values[m] = est.error_estimate(model, rmap, red, histories, jacobi_inv=case["jacobi"])[1]
    assert values[3] > 1.5 * values[10] > 0


@pytest.mark.slow
def test_estimate_within_factor_three_of_the_truth(case):
    """10 modes at the stable step multiple (k = 2): the estimate (not fitted to this case) within a
    factor 3 of the true Eq. 24 RMSE."""
    model, cmap, probe, driven = case["model"], case["cmap"], case["probe"], case["driven"]
    rec = dy.make_recorder(model.n_spheres, [probe], [driven], field_stride=STRIDE, energy=False)
    _, full, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap), STEPS, rec, chunk=500)
    rmap = rom.reduced_map(model, case["basis"])
    k = rom.stable_step_multiple(model, rmap, divides=STRIDE)[0]
    assert k == 2
    _, red, histories = case["reduced"](case["basis"].modes, k)
    truth = metrics.rmse_percent(*metrics.shared_frames(full, red))
    per_frame, percent = est.error_estimate(model, rmap, red, histories, jacobi_inv=case["jacobi"])
    assert 1 / 3 <= percent / truth <= 3, f"estimate {percent:.3g} %, true RMSE {truth:.3g} %"
