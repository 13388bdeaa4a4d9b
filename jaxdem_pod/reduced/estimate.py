"""A-posteriori error estimate of a reduced (Galerkin POD) run from its own recording alone.

No full-order run is needed. The error e = u - u_r of the reduced run u_r against the full-order
solution u obeys, to first order, the full-order equation of motion linearised about the
specimen's state and driven by the force the basis cannot carry:

    M e'' + K e = r(t),    e(0) = e'(0) = 0,

K the tangent stiffness at zero displacement with the bond histories the run reached at its end
(N/m): the rest stiffness for an elastic run, the secant stiffness of the
damaged specimen otherwise (damage lowers its frequencies towards the drive, and the error's
resonant growth with them; at rest the default beam's error came out 3x lower). M the lumped
masses (kg), r the residual of the reduced trajectory (N). This error-transport equation is solved in a small space W = [Phi, Psi]: the
run's basis Phi and n_enrich directions Psi that the residual excites. So the estimate has the
out-of-span error (the part of the truth the basis cannot carry) and the in-span error it feeds
back through the coupling Phi^T K Psi, with their dynamic (resonant) amplification: a static
compliance misses both.

1. Residual at the field frames j (times t_j, s): the full-order internal force f_j = f(u_j,
   history_j) [3N] (N) that the reduced run's own step from frame j evaluated, with the bond
   histories (incremental shear, damage kappa) of that same trajectory at step resolution, kept
   by the recorder (`dem.recording.Recorder.frame_forces`). An undamped Galerkin run accelerates
   with M Phi qddot = P f_j, P = M Phi M_q^-1 Phi^T (M_q = Phi^T M Phi), so the full-order
   equation is violated by r_j = (I - P) f_j on the free DOFs; Phi^T r_j = 0, and r_j = 0 for a
   basis spanning every free DOF. No acceleration has to be differentiated.
2. Enrichment: Psi = the first n_enrich left singular vectors of the frames' quasi-static error
   shapes D^-1 r_j (D the 3x3 sphere blocks of K, `block_jacobi`), made M-orthogonal to Phi and
   M-orthonormal.
3. Transport: the eigenpairs (omega_i, v_i) of (W^T K W, W^T M W) (m + n_enrich Jacobian-vector
   products), and per mode the exact response of y_i'' + omega_i^2 y_i = v_i^T W^T r(t) with r
   linear in time between field frames, from rest; e_j = W V y(t_j).

Per frame: est_j = 100 CALIBRATION |e_j| / |u_j| (percent; |.| the Euclidean norm over the
displacement DOFs, the rotations' rows of a rotating model left out as Eq. 24 does; frames with
u_j = 0 skipped); for the run: percent = sqrt(mean_j est_j^2), the paper's Eq. 24
RMSE that it estimates. The time step (k > 1) is not modelled (on the shipped runs its share is
small: docs/rom-accuracy.md).

Hyper-reduced runs: `app.estimates.hyper_estimated_error` (the plain run's estimate and the
deviation from it): their sub-model never assembles the full-order force.

Cost: the run assembles its full-order force at each field frame (one scatter-add over the slots,
no law evaluation); K enters through the slots' own tangents (`reduced.tangent`): 3 linearised law
evaluations (9 with rotations) per run and per model (D) whatever m + n_enrich, and K's quadratic
form on the m + n_enrich columns summed slot by slot.
Units: SI (m, s, kg, N); results in percent.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import scipy.linalg
import scipy.signal

from ..dem import dynamics as dy
from . import pod
from .tangent import block_jacobi, rest_histories, stiffness_form

__all__ = ["CALIBRATION", "N_ENRICH", "FrameResiduals", "error_estimate", "eq24_percent", "block_jacobi", "stiffness_form", "enrichment",
           "frame_residuals", "residual_factors", "rest_histories", "modal_response", "transported_error"]

# Factor on the transported error (dimensionless), calibrated once on the shipped experiments
# (docs/rom-accuracy.md, benchmarks/error_estimate.py): the equation as it stands read 0.19-1.34x the
# true RMSE over their 52 reduced cases, low where damage or the larger step adds error it does not
# model and never above 1.34x; 2 is the geometric middle of that range (1.98), so the estimate errs
# on the safe side and every case lies within a factor 3 (any factor in 1.79-2.24 would).
CALIBRATION = 2.0
# Directions of the enrichment Psi beyond the basis.
N_ENRICH = 20
# Power iterations of the enrichment's range finder: 2 instead of pod's 3 saves two of the nine
# passes over the frame forces; the estimate moved by 0.5 % at most (0.01-0.47 % on five shipped
# cases; 1 iteration: up to 4 %).
POWER_ITERATIONS = 2
# Enrichment directions (unit vectors) whose squared M-norm after the projection off Phi falls below
# this fraction of the largest DOF mass are dropped: they lay in span(Phi) (a basis of every free DOF).
RANK_TOL = 1e-8


@dataclasses.dataclass(frozen=True)
class FrameResiduals:
    """The residuals R = F - C P^T [frames, 3N] (N) of `frame_residuals`, kept as factors so that R
    is never formed: F the frames' full-order forces on the free DOFs [frames, 3N] (N), C = F Phi
    M_q^-T [frames, m] and P = M Phi on the free DOFs [3N, m]. A product with R costs one with F
    and O((frames + 3N) m) more."""

    forces: np.ndarray
    coeffs: np.ndarray
    mass_basis: np.ndarray

    def __matmul__(self, w):
        """R w [frames, p] of w [3N, p]."""
        return self.forces @ w - self.coeffs @ (self.mass_basis.T @ w)

    def rmatmul(self, y):
        """R^T y [3N, p] of y [frames, p]."""
        return self.forces.T @ y - self.mass_basis @ (self.coeffs.T @ y)

    def dense(self) -> np.ndarray:
        return self.forces - self.coeffs @ self.mass_basis.T

    def astype(self, dtype) -> "FrameResiduals":
        return FrameResiduals(*(np.asarray(a, dtype) for a in (self.forces, self.coeffs, self.mass_basis)))


def _host_basis(rmap) -> np.ndarray:
    """Phi [3N, m] on the host, transposed by numpy: `rmap.basis` is an eager jax transpose, which
    compiles once per shape (50-100 ms, more than the rest of a 10-mode estimate's products)."""
    return np.asarray(rmap.basis_t).T


def residual_factors(model: dy.Model, rmap, forces) -> FrameResiduals:
    """The residuals r_j = (I - M Phi M_q^-1 Phi^T) f_j on the free DOFs of full-order forces
    forces [F, 3N] (N), as factors (`FrameResiduals`)."""
    free = np.asarray(model.free)
    f = np.asarray(forces)
    if np.any(f[:, ~free]):  # the recorder's frame forces are zero there already: no copy then
        f = np.where(free, f, 0.0)
    phi = _host_basis(rmap)
    mass_basis = np.where(free[:, None], np.asarray(model.dof_masses())[:, None] * phi, 0.0)
    return FrameResiduals(forces=f, coeffs=(f @ phi) @ np.asarray(rmap.mass_inv).T, mass_basis=mass_basis)


def frame_residuals(model: dy.Model, rmap, forces) -> np.ndarray:
    """r_j = (I - M Phi M_q^-1 Phi^T) f_j [F, 3N] (N) on the free DOFs of full-order forces
    forces [F, 3N] (N): what of each force the Galerkin run's acceleration M Phi qddot leaves out."""
    return residual_factors(model, rmap, forces).dense()


def _blocks_times(blocks, z):
    """blockdiag(blocks) z [B*3, p] for blocks [B, 3, 3] and z [B*3, p]: one batched 3x3 product."""
    return np.matmul(blocks, z.reshape(blocks.shape[0], 3, -1)).reshape(z.shape)


def enrichment(model: dy.Model, rmap, residuals: FrameResiduals, jacobi_inv, n: int = N_ENRICH) -> np.ndarray:
    """Psi [3N, n'] (1/sqrt(kg)), n' <= n: the first n left singular vectors of the quasi-static
    error shapes D^-1 r_j of the residuals (`FrameResiduals`, F frames), made M-orthogonal to the
    basis and M-orthonormal (Psi^T M Psi = I). Directions the residual does not reach are dropped."""
    # The range finder only has to find directions: in single precision its six passes over the
    # frame forces move half the bytes (the estimate moved by < 1e-5 relative), and what follows
    # (the M-orthogonalisation, the transport) is double again.
    r32 = residuals.astype(np.float32)
    d_inv = np.asarray(jacobi_inv, np.float32)
    d_inv_t = np.transpose(d_inv, (0, 2, 1))
    n_dofs, n_frames = residuals.forces.shape[1], residuals.forces.shape[0]
    # X = D^-1 R^T by its products only (X w = D^-1 (R^T w), X^T y = R (D^-T y)): neither R nor X is
    # formed, and only the n leading directions are found (a fraction of the [F, F] Gram matrix).
    u, s = pod.randomized_svd(lambda w: _blocks_times(d_inv, r32.rmatmul(w.astype(np.float32))),
                              lambda y: r32 @ _blocks_times(d_inv_t, y.astype(np.float32)), (n_dofs, n_frames), n,
                              seed=0, power_iterations=POWER_ITERATIONS)
    u, s = np.asarray(u, np.float64), np.asarray(s, np.float64)
    if s.size == 0 or s[0] <= 0.0:
        return np.zeros((n_dofs, 0))
    # Singular values below 1e-6 of the largest are round-off.
    u = u[:, : min(n, int(np.sum(s > 1e-6 * s[0])))]
    phi, m = _host_basis(rmap), np.asarray(model.dof_masses())
    u = u - phi @ (np.asarray(rmap.mass_inv) @ (phi.T @ (m[:, None] * u)))
    w, v = np.linalg.eigh(u.T @ (m[:, None] * u))  # M-orthonormalise, dropping what lay in span(Phi)
    keep = w > RANK_TOL * m.max()  # the columns had unit Euclidean norm, so M-norm^2 <= max mass
    return u @ (v[:, keep] / np.sqrt(w[keep]))


def _interval(omega, w2, y, v, h_prev, h, tau):
    """(y, v) after an interval of length tau (s) from (y, v) under h linear from h_prev to h:
    y = (a + b s) / w^2 + C cos(w s) + D sin(w s), s the time since the interval began."""
    a, b = h_prev, (h - h_prev) / tau
    c0, d0 = y - a / w2, (v - b / w2) / omega
    cos, sin = np.cos(omega * tau), np.sin(omega * tau)
    return (a + b * tau) / w2 + c0 * cos + d0 * sin, b / w2 + omega * (d0 * cos - c0 * sin)


def _two_step_weights(omega, tau):
    """(alpha, gamma) [n] of the exact two-step relation of y'' + w^2 y = h over equal intervals tau
    with h linear on each: y_j - 2 cos(w tau) y_{j-1} + y_{j-2} = alpha (h_j + h_{j-2}) + gamma h_{j-1},
    alpha = (1 - sin(th) / th) / w^2, gamma = 2 (sin(th) / th - cos(th)) / w^2, th = w tau (the
    second difference of the Green's function sin(w t) / w is a kernel symmetric about tau, so the
    relation holds for any h linear between the samples). Series for small th, where both lose digits."""
    th = omega * tau
    small = th < 1e-2
    th_c, w2_c = np.where(small, 1.0, th), np.where(small, 1.0, omega ** 2)  # where the closed form is used
    sinc, th2 = np.sin(th_c) / th_c, th ** 2
    alpha = np.where(small, tau ** 2 * (1 / 6 - th2 / 120 + th2 ** 2 / 5040), (1 - sinc) / w2_c)
    gamma = np.where(small, 2 * tau ** 2 * (1 / 3 - th2 / 30 + th2 ** 2 / 840), 2 * (sinc - np.cos(th_c)) / w2_c)
    return alpha, gamma


def modal_response(omega, forcing, times) -> np.ndarray:
    """y [F, n]: the exact response of y_i'' + omega_i^2 y_i = h_i(t) (omega [n] rad/s > 0) from rest
    at t = 0, h linear in time between its values forcing [F, n] at times [F] (s, increasing, >= 0)
    and from 0 at t = 0 (the run starts at rest) to forcing[0].

    Interval by interval up to the second frame after t = 0; from there, where the frames are
    evenly spaced (field frames are), the same exact solution as the two-step recurrence of
    `_two_step_weights`, run per mode by scipy.signal.lfilter (a Python loop over 600-1000 frames
    was a tenth of the estimate)."""
    omega = np.maximum(np.asarray(omega, float), 1e-300)
    w2 = omega ** 2
    times, forcing = np.asarray(times, float), np.asarray(forcing, float)
    n_frames = times.size
    out = np.zeros((n_frames, omega.size))
    y, v = np.zeros_like(omega), np.zeros_like(omega)
    t_prev, h_prev = 0.0, np.zeros_like(omega)
    steps = np.diff(times)
    first = int(np.searchsorted(times, 0.0, side="right"))  # frames at t = 0 stay at rest
    loop_to = n_frames
    # The recurrence from frame first + 2 on needs equal intervals between the frames from `first` on.
    if n_frames - first > 2 and np.allclose(steps[first:], steps[first], rtol=1e-9, atol=0.0):
        loop_to = first + 2
    for j in range(loop_to):
        t, h = times[j], forcing[j]
        if t > t_prev:
            y, v = _interval(omega, w2, y, v, h_prev, h, t - t_prev)
        out[j] = y
        t_prev, h_prev = t, h
    if loop_to < n_frames:
        alpha, gamma = _two_step_weights(omega, steps[loop_to - 1])
        rhs = alpha * (forcing[loop_to:] + forcing[loop_to - 2: -2]) + gamma * forcing[loop_to - 1: -1]
        cos2 = 2.0 * np.cos(omega * steps[loop_to - 1])
        y0, y1 = out[loop_to - 2], out[loop_to - 1]
        for i in range(omega.size):
            out[loop_to:, i] = scipy.signal.lfilter([1.0], [1.0, -cos2[i], 1.0], rhs[:, i],
                                                    zi=[cos2[i] * y1[i] - y0[i], -y1[i]])[0]
    return out


def transported_error(model: dy.Model, rmap, psi, residuals: FrameResiduals, times, histories) -> np.ndarray:
    """|e(t_j)| [F] (m) at times [F] (s) of the error-transport equation M e'' + K e = r(t) in
    W = [Phi, psi], K the stiffness of `stiffness_form` with the given (bond, contact) histories,
    r the residuals (`FrameResiduals`) at those times, linear in time in between. With rotations the
    equation runs on all 6N DOFs and |e| is that of the displacements (the 3N rows Eq. 24 measures)."""
    w = np.concatenate([_host_basis(rmap), np.asarray(psi)], axis=1)
    kw = stiffness_form(model, w, histories)
    mw = w.T @ (np.asarray(model.dof_masses())[:, None] * w)
    w2, v = scipy.linalg.eigh(0.5 * (kw + kw.T), mw)  # v^T mw v = I
    # R Phi = F Phi - C (Phi^T M Phi) = 0: the Galerkin residual has no component along the basis,
    # so the forcing needs the products with Psi only (m fewer columns in this pass over F).
    forcing = (residuals @ np.asarray(psi)) @ v[-psi.shape[1]:]
    y = modal_response(np.sqrt(np.maximum(w2, 0.0)), forcing, times)
    wu = w[: 3 * model.n_spheres]
    gram = v.T @ (wu.T @ wu) @ v  # |W_u v y|^2 = y^T gram y
    return np.sqrt(np.maximum(np.einsum("fi,ij,fj->f", y, gram, y), 0.0))


def eq24_percent(per_frame, fields) -> float:
    """sqrt of the mean square of per-frame relative errors per_frame [F] (%) over the frames whose
    displacement fields [F, ...] (m) are not zero: the paper's Eq. 24 RMSE of those values (%)."""
    return _rms(per_frame, np.any(np.asarray(fields).reshape(len(per_frame), -1) != 0, axis=1))


def _rms(per_frame, keep) -> float:
    return float(np.sqrt(np.mean(np.asarray(per_frame)[keep] ** 2))) if np.any(keep) else 0.0


def error_estimate(model: dy.Model, rmap, recording, histories=None, *, jacobi_inv=None, n_enrich: int = N_ENRICH,
                   calibration: float | None = None, start_step: int = 0) -> tuple[np.ndarray, float]:
    """Estimated Eq. 24 error of a reduced run from its recording alone (the module docstring).

    Args:
        model: the full-order model the reduced run used (loads, bonds, material, dt).
        rmap: the run's `rom.ReducedMap` (basis Phi [3N, m], mass_inv).
        recording: the run's `dy.Recording`, recorded with `frame_forces`: fields [F, 3N] (m),
            field_steps [F] (base steps) and frame_forces [F, 3N] (N) are used.
        histories: the (bond, contact) histories at the end of the run (its final state's
            `bonds`, `contacts`) for K; None: the specimen as built (`rest_histories`).
        jacobi_inv: `block_jacobi(model)` to reuse between runs of one model.
        n_enrich: directions of the enrichment beyond the basis (`enrichment`).
        calibration: factor on the transported error (default CALIBRATION).
        start_step: the base step the reduced run started from, where its error and error rate are
            zero (0; an adaptive run's switch to reduced order, whose state is exact there).

    Returns:
        (per_frame [F] percent, percent): the estimated relative error of each field frame and the
        run's estimated Eq. 24 RMSE (percent), sqrt of the mean square over frames with u != 0.
    """
    if recording.frame_forces is None:
        raise ValueError("error_estimate: the run must be recorded with frame_forces (dy.make_recorder(..., frame_forces=True))")
    fields = np.asarray(recording.fields)
    n_frames = fields.shape[0]
    fields = fields.reshape(n_frames, -1)[:, : 3 * model.n_spheres]
    scale = CALIBRATION if calibration is None else float(calibration)
    residuals = residual_factors(model, rmap, recording.frame_forces)
    jacobi_inv = block_jacobi(model) if jacobi_inv is None else jacobi_inv
    psi = enrichment(model, rmap, residuals, jacobi_inv, n_enrich)
    times = (np.asarray(recording.field_steps, np.int64) - int(start_step)) * float(model.dt)
    if psi.shape[1] == 0:  # no residual at all: the reduced run is the full one
        err = np.zeros(n_frames)
    else:
        err = transported_error(model, rmap, psi, residuals, times,
                                rest_histories(model) if histories is None else histories)
    unorm = np.linalg.norm(fields, axis=1)
    keep = unorm > 0
    per_frame = np.where(keep, 100.0 * scale * err / np.where(keep, unorm, 1.0), 0.0)
    return per_frame, _rms(per_frame, keep)
