"""Metrics against hand-derived values."""
import numpy as np
import pytest

from jaxdem_pod.app import metrics


def test_rmse_of_one_percent_scaling_is_one_percent():
    u = np.random.default_rng(0).normal(size=(50, 30))
    assert metrics.rmse_percent(u, 1.01 * u) == pytest.approx(1.0, rel=1e-12)


def test_rmse_skips_zero_rows_and_accepts_n_by_3():
    u = np.random.default_rng(1).normal(size=(4, 5, 3))
    u[0] = 0.0  # the undeformed initial state
    rom = 1.01 * u
    rom[0] = 1.0  # ignored: no relative error exists where u_full = 0
    assert metrics.rmse_percent(u, rom) == pytest.approx(1.0, rel=1e-12)


def test_rmse_averages_squared_ratios():
    full = np.array([[3.0, 4.0], [0.0, 10.0]])
    rom = full + np.array([[0.15, 0.0], [0.0, 0.4]])  # ratios 0.03 and 0.04
    assert metrics.rmse_percent(full, rom) == pytest.approx(100 * np.sqrt(0.00125), rel=1e-12)


def test_rmse_errors():
    with pytest.raises(ValueError):
        metrics.rmse_percent(np.zeros((3, 2)), np.ones((3, 2)))
    with pytest.raises(ValueError):
        metrics.rmse_percent(np.ones((3, 2)), np.ones((3, 3)))


def test_relative_l2():
    assert metrics.relative_l2([3.0, 4.0], [3.0, 0.0]) == pytest.approx(4 / 3)
    with pytest.raises(ValueError):
        metrics.relative_l2([1.0], [0.0])


DT = 1e-6
T = np.arange(1000) * DT  # 1 ms: whole periods of 1 kHz and 20 kHz


def test_band_power_of_sines():
    fast = 2.0 * np.sin(2 * np.pi * 20e3 * T)
    slow = 2.0 * np.sin(2 * np.pi * 1e3 * T)
    # Parseval: all of a sine's power, n A^2 / 2, sits at its frequency.
    assert metrics.band_power(fast, DT, 10e3) == pytest.approx(1000 * 4 / 2, rel=1e-10)
    assert metrics.band_power(slow, DT, 10e3) < 1e-20
    assert metrics.band_power(slow, DT, 0.0) == pytest.approx(np.sum(slow**2), rel=1e-10)
    assert metrics.band_power(fast, DT, 20e3) < 1e-20  # strictly above f_min


def test_band_power_whole_spectrum_is_parseval_sum():
    x = np.random.default_rng(2).normal(size=101)
    assert metrics.band_power(x, DT, -1.0) == pytest.approx(np.sum(x**2), rel=1e-12)
    x = x[:100]
    assert metrics.band_power(x, DT, -1.0) == pytest.approx(np.sum(x**2), rel=1e-12)


def test_high_frequency_ratio():
    slow = np.sin(2 * np.pi * 1e3 * T)
    fast = np.sin(2 * np.pi * 20e3 * T)
    assert metrics.high_frequency_ratio(slow + 0.1 * fast, slow + fast, DT, 10e3) == pytest.approx(0.01)
    with pytest.raises(ValueError):
        metrics.high_frequency_ratio(fast, np.zeros_like(T), DT, 10e3)


def test_band_power_upper_edge_is_included():
    fast = 2.0 * np.sin(2 * np.pi * 20e3 * T)
    assert metrics.band_power(fast, DT, 10e3, 20e3) == pytest.approx(1000 * 4 / 2, rel=1e-10)
    assert metrics.band_power(fast, DT, 10e3, 19e3) < 1e-20


def test_high_frequency_split_separates_resolved_modes_from_noise():
    slow, mode, noise = (np.sin(2 * np.pi * f * T) for f in (1e3, 20e3, 100e3))
    full = slow + mode + 3.0 * noise  # mode power 1, noise power 9 (per unit n / 2)
    reduced = slow + 2.0 * mode + 0.3 * noise
    split = metrics.high_frequency_split(reduced, full, DT, 10e3, 50e3)
    assert split["hf_power_floor"] == pytest.approx(1 / 10)
    assert split["hf_band_ratio"] == pytest.approx(4.0)
    assert split["hf_noise_ratio"] == pytest.approx(0.01)
    # The ratio is the floor times the band ratio plus the rest times the noise ratio.
    ratio = metrics.high_frequency_ratio(reduced, full, DT, 10e3)
    assert ratio == pytest.approx(0.1 * 4.0 + 0.9 * 0.01)
    with pytest.raises(ValueError):
        metrics.high_frequency_split(reduced, np.zeros_like(T), DT, 10e3, 50e3)


def test_peak_stress_keeps_sign():
    strain = np.linspace(0, -2e-3, 5)
    stress = np.array([0.0, -10e6, -25e6, 5e6, -1e6])
    assert metrics.peak_stress(stress, strain) == (-25e6, -1e-3)


def test_curve_l2_error():
    strain_b = np.linspace(0, 1e-3, 11)
    stress_b = 3e10 * strain_b
    strain_a = np.linspace(0, 1e-3, 7)  # different grid, same straight line: exact
    assert metrics.curve_l2_error(strain_a, 3e10 * strain_a, strain_b, stress_b) == pytest.approx(0, abs=1e-14)
    assert metrics.curve_l2_error(strain_a, 3.3e10 * strain_a, strain_b, stress_b) == pytest.approx(0.1)
    # compression: decreasing strain
    assert metrics.curve_l2_error(-strain_a, -3.3e10 * strain_a, -strain_b, -stress_b) == pytest.approx(0.1)
    # a stops at half the strain: compared only where it exists
    half = strain_b[:6]
    assert metrics.curve_l2_error(half, 3.3e10 * half, strain_b, stress_b) == pytest.approx(0.1)
    with pytest.raises(ValueError):
        metrics.curve_l2_error([0, 1, 0.5], [0, 1, 2], strain_b, stress_b)


def _random_history(rng, steps=40, dofs=30, rank=6):
    """Frames of rank `rank` plus small noise; DOF 0 and 1 prescribed (not in the span test)."""
    u = rng.normal(size=(steps, rank)) @ rng.normal(size=(rank, dofs))
    u += 1e-3 * rng.normal(size=u.shape)
    u[0] = 0.0
    free = np.ones(dofs, bool)
    free[:2] = False
    return u, free


def test_rmse_bound_is_below_every_basis_projection():
    rng = np.random.default_rng(3)
    u, free = _random_history(rng)
    bound = metrics.rmse_lower_bound_percent(u, free, [1, 3, 6])
    for m in (1, 3, 6):
        for _ in range(20):
            phi, _ = np.linalg.qr(rng.normal(size=(free.sum(), m)))
            proj = u.copy()
            proj[:, free] = (u[:, free] @ phi) @ phi.T  # best q(t) in this basis at every frame
            assert metrics.rmse_percent(u, proj) >= bound[m] - 1e-12
    assert bound[1] > bound[3] > bound[6] > 0


def test_rmse_bound_is_attained_by_unit_frame_pod_and_zero_at_full_rank():
    rng = np.random.default_rng(4)
    u, free = _random_history(rng)
    m = 3
    keep = np.linalg.norm(u, axis=1) > 0
    unit = u[keep][:, free] / np.linalg.norm(u[keep], axis=1)[:, None]
    phi = np.linalg.svd(unit, full_matrices=False)[2][:m].T
    proj = u.copy()
    proj[:, free] = (u[:, free] @ phi) @ phi.T
    bound = metrics.rmse_lower_bound_percent(u, free, [m, free.sum(), 10_000])
    assert bound[m] == pytest.approx(metrics.rmse_percent(u, proj), rel=1e-10)
    assert bound[free.sum()] < 1e-10 and bound[10_000] < 1e-10


def test_rmse_bound_counts_prescribed_dofs_as_exact():
    # All motion in prescribed DOFs: any basis is exact there, the bound is zero.
    u = np.zeros((5, 4))
    u[1:, 0] = np.arange(1, 5)
    free = np.array([False, True, True, True])
    assert metrics.rmse_lower_bound_percent(u, free, [0, 1]) == {0: 0.0, 1: 0.0}
    with pytest.raises(ValueError, match="free"):
        metrics.rmse_lower_bound_percent(u, free[:3], [1])
