"""POD bases (reduced/pod.py): snapshot matrix (paper Eq. 12), SVD and POD values (Eqs. 17-18),
captured energy (Eq. 8), truncation, mean removal, the three SVD paths and HDF5 storage."""
import h5py
import numpy as np
import pytest

from jaxdem_pod.reduced import pod


def _fields(rng, frames=60, spheres=40, rank=12, decay=0.6):
    """Fields [F, 3N] with singular values decay^i (well separated) and two prescribed spheres."""
    n = 3 * spheres
    u, _ = np.linalg.qr(rng.normal(size=(n, rank)))
    v, _ = np.linalg.qr(rng.normal(size=(frames, rank)))
    fields = (v * decay ** np.arange(rank)) @ u.T * 1e-4
    free = np.ones(n, bool)
    free[:6] = False
    fields[:, :6] = rng.normal(size=(frames, 6))  # prescribed motion: must not enter the basis
    return fields, free


def test_snapshot_matrix_holds_free_dofs_only():
    rng = np.random.default_rng(0)
    fields, free = _fields(rng)
    x, mean = pod.snapshot_matrix(fields, free)
    assert x.shape == (free.sum(), fields.shape[0])
    np.testing.assert_array_equal(x, fields[:, free].T)
    assert np.all(mean == 0)
    xm, mean = pod.snapshot_matrix(fields, free, mean_removal=True)
    np.testing.assert_allclose(xm.mean(axis=1), 0.0, atol=1e-20)
    np.testing.assert_allclose(mean[free], fields[:, free].mean(axis=0))
    assert np.all(mean[~free] == 0)


def test_pod_values_are_squared_singular_values_and_modes_orthonormal():
    rng = np.random.default_rng(1)
    fields, free = _fields(rng)
    basis = pod.pod_basis(fields, free)
    s = np.linalg.svd(fields[:, free].T, compute_uv=False)
    assert basis.n_modes == 12  # the rank: zero singular values are dropped
    np.testing.assert_allclose(basis.values[:12], s[:12] ** 2, rtol=1e-10)
    np.testing.assert_allclose(basis.modes.T @ basis.modes, np.eye(12), atol=1e-12)
    assert np.all(basis.modes[~free] == 0)
    # Full rank: the snapshots are reproduced exactly.
    x = fields[:, free].T
    phi = basis.modes[free]
    np.testing.assert_allclose(phi @ (phi.T @ x), x, atol=1e-12 * np.abs(x).max())


def test_captured_energy_and_truncation():
    rng = np.random.default_rng(2)
    fields, free = _fields(rng)
    basis = pod.pod_basis(fields, free)
    e = pod.captured_energy(basis.values[:12])
    lam = basis.values[:12]
    np.testing.assert_allclose(e, np.cumsum(lam) / lam.sum())
    assert e[-1] == pytest.approx(1.0)
    for tol in (1e-1, 1e-3, 1e-6):
        m = pod.pod_basis(fields, free, energy_tol=tol).n_modes
        assert e[m - 1] >= 1 - tol - 1e-12 and (m == 1 or e[m - 2] < 1 - tol)
    b5 = pod.pod_basis(fields, free, n_modes=5)
    assert b5.n_modes == 5
    np.testing.assert_allclose(b5.modes, basis.modes[:, :5], atol=1e-12)
    np.testing.assert_allclose(basis.truncate(5).modes, b5.modes, atol=1e-12)


@pytest.mark.parametrize("method", ["svd", "snapshots", "randomized"])
def test_svd_paths_agree(method):
    rng = np.random.default_rng(3)
    fields, free = _fields(rng, frames=300, spheres=200, rank=40, decay=0.8)
    ref = pod.pod_basis(fields, free, n_modes=10, method="svd")
    got = pod.pod_basis(fields, free, n_modes=10, method=method)
    np.testing.assert_allclose(got.values[:10], ref.values[:10], rtol=1e-9)
    np.testing.assert_allclose(got.modes, ref.modes, atol=1e-8)  # signs are fixed by pod_basis


def test_randomized_svd_of_an_operator_never_formed():
    """x = D A with D diagonal, known only by its products: the leading singular values and
    vectors of the explicit matrix (LAPACK), to round-off for a spectrum that decays."""
    rng = np.random.default_rng(5)
    a = _fields(rng, frames=200, spheres=100, rank=30, decay=0.7)[0].T  # [300, 200]
    d = rng.uniform(0.5, 2.0, size=a.shape[0])
    u_ref, s_ref, _ = np.linalg.svd(d[:, None] * a, full_matrices=False)
    u, s = pod.randomized_svd(lambda w: d[:, None] * (a @ w), lambda y: a.T @ (d[:, None] * y), a.shape, 8, seed=1)
    assert u.shape == (300, 8) and s.shape == (8,)
    np.testing.assert_allclose(s, s_ref[:8], rtol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(u * u_ref[:, :8], axis=0)), 1.0, atol=1e-9)  # same directions up to sign


def test_auto_uses_randomized_for_few_modes_of_a_large_matrix():
    rng = np.random.default_rng(4)
    fields, free = _fields(rng, frames=500, spheres=300, rank=150, decay=0.9)
    ref = pod.pod_basis(fields, free, n_modes=23, method="svd")
    auto = pod.pod_basis(fields, free, n_modes=23)
    assert auto.values.size == 100  # the randomized path keeps rank 100
    np.testing.assert_allclose(auto.values[:23], ref.values[:23], rtol=1e-9)
    np.testing.assert_allclose(auto.modes, ref.modes, atol=1e-7)


def test_save_and_load(tmp_path):
    rng = np.random.default_rng(5)
    fields, free = _fields(rng)
    basis = pod.pod_basis(fields, free, n_modes=4, mean_removal=True)
    with h5py.File(tmp_path / "b.h5", "w") as f:
        pod.save_basis(f.create_group("basis"), basis)
    with h5py.File(tmp_path / "b.h5", "r") as f:
        back = pod.load_basis(f["basis"])
        assert f["basis/pod_values"].attrs["units"] == "m^2"
    for name in ("modes", "values", "mean"):
        np.testing.assert_array_equal(getattr(back, name), getattr(basis, name))


def test_bad_input():
    rng = np.random.default_rng(6)
    fields, free = _fields(rng)
    with pytest.raises(ValueError, match="not both"):
        pod.pod_basis(fields, free, n_modes=3, energy_tol=0.1)
    with pytest.raises(ValueError, match="all snapshots are zero"):
        pod.pod_basis(np.zeros_like(fields), free)
    with pytest.raises(ValueError, match="modes: must be in"):
        pod.pod_basis(fields, free, n_modes=0)
    with pytest.raises(ValueError, match="DOFs"):
        pod.pod_basis(fields[:, :-3], free)
    with pytest.raises(ValueError, match="energy_tol"):
        pod.pod_basis(fields, free, energy_tol=1.5)
    with pytest.raises(ValueError, match="svd method"):
        pod.pod_basis(fields, free, method="qr")
