"""Proper orthogonal decomposition of displacement snapshots.

Snapshot matrix X = [u_f(t_1) ... u_f(t_F)] of the free DOFs (paper Eq. 12); POD modes are its
left singular vectors and POD values the squared singular values (Eqs. 17-18); the energy captured
by m modes is sum_{i<=m} lambda_i / sum_i lambda_i (Eq. 8). Bases are stored on all 3N DOFs with
zero rows on the prescribed ones, so Phi^T f never sees a prescribed DOF and u = u_ref + Phi q
leaves prescribed DOFs to the loads.
"""
from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Basis:
    """modes: [3N, m] orthonormal columns, zero on prescribed DOFs; values: POD values of all
    computed modes [k] (m^2, before truncation); mean: [3N] snapshot mean (zeros unless removed)."""

    modes: np.ndarray
    values: np.ndarray
    mean: np.ndarray

    @property
    def n_modes(self) -> int:
        return int(self.modes.shape[1])

    def truncate(self, n_modes: int) -> "Basis":
        if not 1 <= n_modes <= self.modes.shape[1]:
            raise ValueError(f"modes: must be in 1..{self.modes.shape[1]} (got {n_modes})")
        return Basis(modes=self.modes[:, :n_modes], values=self.values, mean=self.mean)


def snapshot_matrix(fields, free, mean_removal: bool = False):
    """X [n_free, F] from displacement fields [F, 3N] (paper Eq. 12), and the mean [3N] removed."""
    fields = np.asarray(fields, np.float64).reshape(len(fields), -1)
    free = np.asarray(free, bool)
    if fields.shape[1] != free.shape[0]:
        raise ValueError(f"snapshots: fields have {fields.shape[1]} DOFs, the model {free.shape[0]}")
    if fields.shape[0] < 1:
        raise ValueError("snapshots: need at least one snapshot")
    x = fields[:, free]
    full_mean = np.zeros(free.shape[0])
    if not mean_removal:
        return x.T, full_mean  # no second copy: large snapshot sets (60k DOFs x 10k) are GBs each
    mean = x.mean(axis=0)
    full_mean[free] = mean
    return (x - mean).T, full_mean


def captured_energy(values) -> np.ndarray:
    """Cumulative fraction of POD energy captured by the first m modes, m = 1..k (paper Eq. 8)."""
    v = np.asarray(values, np.float64)
    return np.cumsum(v) / np.sum(v)


def thin_svd(x: np.ndarray, method: str, rank: int | None, seed: int):
    """(U, s): left singular vectors and singular values of x [n, F] by `method` (svd,
    snapshots, randomized: the leading `rank`, default 100, by a range finder with 10 extra
    columns and three power iterations)."""
    n, f = x.shape
    if method == "svd":
        # LAPACK's gesdd through numpy: XLA's CPU SVD (jnp.linalg.svd) took ~10x longer here
        # (2.4 s vs 0.26 s for the adaptive runs' 5961 x 100 snapshots, NOTES.md).
        u, s, _ = np.linalg.svd(x, full_matrices=False)
        return u, s
    if method == "snapshots":
        # Method of snapshots: eigen-decomposition of the F x F correlation X^T X, so memory is
        # O(n F + F^2) instead of an n x n problem; U = X V / s.
        c = x.T @ x
        w, v = np.linalg.eigh(c)
        order = np.argsort(w)[::-1]
        w, v = np.clip(w[order], 0.0, None), v[:, order]
        keep = w > w[0] * 1e-28 if w[0] > 0 else np.zeros_like(w, bool)
        s = np.sqrt(w[keep])
        return (x @ v[:, keep]) / s, s
    if method == "randomized":
        return randomized_svd(lambda w: x @ w, lambda y: x.T @ y, x.shape, rank or 100, seed)
    raise ValueError(f"svd method: must be one of auto, svd, snapshots, randomized (got {method!r})")


def randomized_svd(apply, apply_t, shape: tuple[int, int], rank: int, seed: int, power_iterations: int = 3):
    """(U, s): the leading `rank` left singular vectors and singular values of a matrix x of shape
    (n, f) known only by its products apply(w) = x w (w [f, p]) and apply_t(y) = x^T y (y [n, p]):
    a range finder with 10 extra columns and `power_iterations` power iterations (Halko et al.
    2011), so x is never formed (the error estimate's x = D^-1 R^T, `reduced.estimate`)."""
    n, f = shape
    r = min(rank, n, f)
    p = min(r + 10, n, f)
    y = apply(np.random.default_rng(seed).standard_normal((f, p)))
    for _ in range(power_iterations):
        y = apply(apply_t(np.linalg.qr(y)[0]))
    q = np.linalg.qr(y)[0]
    ub, s, _ = np.linalg.svd(apply_t(q).T, full_matrices=False)
    return (q @ ub)[:, :r], s[:r]


def pod_basis(fields, free, *, n_modes: int | None = None, energy_tol: float | None = None,
              mean_removal: bool = False, method: str = "auto", seed: int = 0) -> Basis:
    """POD basis of displacement fields [F, 3N] on the free DOFs.

    Truncation: `n_modes`, or the fewest modes whose captured energy (Eq. 8) reaches 1 - energy_tol,
    or (neither) every mode with a non-zero singular value. Mode signs are fixed (largest entry
    positive) so that bases are reproducible.
    """
    x, mean = snapshot_matrix(fields, free, mean_removal)
    rank = n_modes
    if method == "auto" and n_modes is not None and energy_tol is None and 4 * max(n_modes, 100) < min(x.shape):
        # A few modes of a large snapshot matrix (the plate's 5000 snapshots): a randomized
        # range finder of rank >= 100 with three power iterations gets the leading modes to
        # round-off at a fraction of the full decomposition's cost; values then holds rank entries.
        method, rank = "randomized", max(n_modes, 100)
    elif method == "auto":
        method = "svd" if min(x.shape) <= 4000 else "snapshots"
    u, s = thin_svd(x, method, rank, seed)
    values = s ** 2
    nonzero = int(np.sum(s > s[0] * 1e-13)) if s.size and s[0] > 0 else 0
    if nonzero == 0:
        raise ValueError("snapshots: all snapshots are zero; nothing to decompose")
    if n_modes is not None and energy_tol is not None:
        raise ValueError("give n_modes or energy_tol, not both")
    if n_modes is None:
        m = nonzero
        if energy_tol is not None:
            if not 0 <= energy_tol < 1:
                raise ValueError(f"energy_tol: must be in [0, 1) (got {energy_tol})")
            m = int(np.searchsorted(captured_energy(values[:nonzero]), 1.0 - energy_tol - 1e-15) + 1)
    else:
        m = int(n_modes)
        if not 1 <= m <= u.shape[1]:
            raise ValueError(f"modes: must be in 1..{u.shape[1]} (the snapshot rank bound) (got {n_modes})")
    u = u[:, :m]
    if method == "snapshots":
        # X V / s is orthonormal only to eps (s_0 / s_i)^2; one Cholesky QR pass restores it to
        # round-off at the cost of two n x m x m products (Householder QR where the modes kept
        # are too close to dependent for Cholesky).
        try:
            u = np.linalg.solve(np.linalg.cholesky(u.T @ u), u.T).T
        except np.linalg.LinAlgError:
            q, r = np.linalg.qr(u)
            u = q * np.where(np.diag(r) < 0, -1.0, 1.0)
    signs = np.sign(u[np.argmax(np.abs(u), axis=0), np.arange(m)])
    u = u * np.where(signs == 0, 1.0, signs)
    free = np.asarray(free, bool)
    modes = np.zeros((free.shape[0], m))
    modes[free] = u
    return Basis(modes=modes, values=values, mean=mean)


def save_basis(group, basis: Basis) -> None:
    """Write a basis into an open h5py group (datasets modes, pod_values, mean)."""
    for name, arr, unit in (("modes", basis.modes, "1"), ("pod_values", basis.values, "m^2"), ("mean", basis.mean, "m")):
        if name in group:
            del group[name]
        group.create_dataset(name, data=arr).attrs["units"] = unit


def load_basis(group) -> Basis:
    return Basis(modes=np.asarray(group["modes"]), values=np.asarray(group["pod_values"]),
                 mean=np.asarray(group["mean"]))
