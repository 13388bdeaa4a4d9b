"""The errors stored with every reduced case (`app.metrics.reduced_run_errors`), against
hand-derived values."""
from types import SimpleNamespace

import numpy as np
import pytest

from jaxdem_pod.app import metrics

FREE = np.array([True, True, False])  # DOF 2 is prescribed


def _basis(modes, mean=None):
    modes = np.asarray(modes, float).reshape(3, -1)
    return SimpleNamespace(modes=modes, mean=np.zeros(3) if mean is None else np.asarray(mean, float),
                           n_modes=modes.shape[1])


def test_projection_of_two_frames_onto_one_mode():
    # Basis e0. Frame (3, 4, 0) -> (3, 0, 0): ratio 4/5. Frame (1, 1, 2): the prescribed 2 stays
    # exact, (1, 0, 2): ratio 1/sqrt(6).
    u = np.array([[3.0, 4.0, 0.0], [1.0, 1.0, 2.0]])
    got = metrics.projection_rmse_percent(u, _basis([1.0, 0.0, 0.0]), FREE)
    assert got == pytest.approx(100 * np.sqrt((0.64 + 1 / 6) / 2), rel=1e-12)


def test_projection_of_an_affine_basis_keeps_its_reference():
    # u_ref = (1, 1, 0): (3, 4, 0) - u_ref = (2, 3, 0) -> (2, 0, 0) + u_ref = (3, 1, 0): ratio 3/5
    # (projecting u itself and adding u_ref would give (4, 1, 0), ratio sqrt(10)/5).
    u = np.array([[3.0, 4.0, 0.0]])
    got = metrics.projection_rmse_percent(u, _basis([1.0, 0.0, 0.0], mean=[1.0, 1.0, 0.0]), FREE)
    assert got == pytest.approx(60.0, rel=1e-12)


def test_projection_is_zero_for_a_basis_that_holds_the_truth():
    rng = np.random.default_rng(0)
    free = np.ones(30, bool)
    free[:6] = False
    shape = np.where(free, rng.normal(size=30), 0.0)
    u = np.outer(np.sin(np.linspace(0.1, 3.0, 12)), shape)
    u[:, ~free] = rng.normal(size=(12, 6))  # prescribed motion: exact in any reduced run
    modes = np.stack([shape, np.where(free, rng.normal(size=30), 0.0)], axis=1) * 7.0  # not orthonormal
    assert metrics.projection_rmse_percent(u, SimpleNamespace(modes=modes, mean=np.zeros(30), n_modes=2), free) < 1e-12


def test_projection_is_a_floor_above_the_best_basis_bound():
    rng = np.random.default_rng(1)
    u = rng.normal(size=(40, 24)) * np.linspace(1.0, 3.0, 40)[:, None]
    free = np.ones(24, bool)
    free[-3:] = False
    q, _ = np.linalg.qr(np.where(free[:, None], rng.normal(size=(24, 5)), 0.0))
    basis = SimpleNamespace(modes=q, mean=np.zeros(24), n_modes=5)
    proj = metrics.projection_rmse_percent(u, basis, free)
    assert proj >= metrics.basis_rmse_floor(u, basis, free) > 1.0
    # Any coefficients in that basis do worse than the projection's.
    other = u.copy()
    other[:, free] = (u[:, free] @ q[free] * 1.1) @ q[free].T
    assert metrics.rmse_percent(u, other) > proj


def test_global_error_weighs_frames_by_size():
    full = np.array([[3.0, 4.0], [0.0, 10.0]])
    rom = full + np.array([[0.15, 0.0], [0.0, 0.4]])  # Eq. 24 ratios 0.03 and 0.04
    assert metrics.global_error_percent(full, rom) == pytest.approx(100 * np.sqrt(0.1825 / 125), rel=1e-12)
    with pytest.raises(ValueError):
        metrics.global_error_percent(np.zeros((2, 2)), rom)
    with pytest.raises(ValueError):
        metrics.global_error_percent(full, rom[:, :1])


def test_reduced_run_errors_use_the_shared_frames_only():
    u = np.array([[3.0, 4.0, 0.0], [1.0, 1.0, 2.0]])
    truth = SimpleNamespace(field_steps=np.array([0, 10, 20]), fields=np.concatenate([np.full((1, 3), 9.0), u]))
    pred_u = u.copy()
    pred_u[:, 1] = 0.0  # the projection onto e0 itself
    pred = SimpleNamespace(field_steps=np.array([10, 20, 30]), fields=np.concatenate([pred_u, np.ones((1, 3))]))
    got = metrics.reduced_run_errors(truth, pred, _basis([1.0, 0.0, 0.0]), FREE)
    expect = 100 * np.sqrt((0.64 + 1 / 6) / 2)
    assert got["rmse_frames"] == 2
    assert got["rmse_percent"] == pytest.approx(expect, rel=1e-12)
    assert got["rmse_projection_percent"] == pytest.approx(expect, rel=1e-12)
    assert got["rmse_global_percent"] == pytest.approx(100 * np.sqrt(17 / 31), rel=1e-12)
    # One mode on two free DOFs: the best line through the unit frames (0.6, 0.8), (1, 1)/sqrt(2).
    s = np.linalg.svd(np.array([[0.6, 0.8], [1.0, 1.0]]) / np.array([[1.0], [np.sqrt(6)]]), compute_uv=False)
    assert got["rmse_lower_bound_percent"] == pytest.approx(100 * np.sqrt(s[1] ** 2 / 2), rel=1e-12)


def test_speed_ups_count_compilation_and_offline_work():
    """Online: full wall / case wall; end to end: full (wall + compile) / case (wall + compile + offline)."""
    full = SimpleNamespace(wall_time_s=100.0, compile_time_s=20.0, attrs={})
    case = SimpleNamespace(wall_time_s=4.0, compile_time_s=2.0, attrs={"offline_time_s": 14.0})
    assert metrics.speed_ups(full, case) == (25.0, 6.0)
    assert metrics.speed_ups(None, case) == (None, None)
    assert metrics.speed_ups(full, SimpleNamespace(wall_time_s=2.0, compile_time_s=0.0, attrs={})) == (50.0, 60.0)


def test_errors_of_a_rotating_run_are_those_of_its_displacements():
    """A rotating recording has [u; r theta] (6N), its full-order results case u (3N): the errors
    compare u, and the floors use the basis' displacement rows. One sphere, basis (1, 0, 0 | 0, 1, 0)
    / sqrt(2): its u rows span e0, so the truth (3, 4, 0) projects to (3, 0, 0), 80 %."""
    from jaxdem_pod.reduced import pod
    truth = SimpleNamespace(field_steps=np.array([10]), fields=np.array([[3.0, 4.0, 0.0]]))
    run = SimpleNamespace(field_steps=np.array([10]), fields=np.array([[3.0, 1.0, 0.0, 7.0, 7.0, 7.0]]))
    basis = pod.Basis(modes=np.array([[1.0], [0.0], [0.0], [0.0], [1.0], [0.0]]) / np.sqrt(2), values=np.ones(1),
                      mean=np.zeros(6))
    free = np.array([True, True, False, True, True, True])
    got = metrics.reduced_run_errors(truth, run, basis, free)
    assert got["rmse_percent"] == pytest.approx(60.0, rel=1e-12)  # |(0, 3, 0)| / |(3, 4, 0)|
    assert got["rmse_global_percent"] == pytest.approx(60.0, rel=1e-12)
    assert got["rmse_projection_percent"] == pytest.approx(80.0, rel=1e-12)
    assert metrics.rmse_on_shared_steps(truth, run) == (pytest.approx(60.0, rel=1e-12), 1)
