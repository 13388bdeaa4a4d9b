"""A-posteriori error estimate of a reduced (Galerkin POD) run from its stored field frames alone.

No full-order run is needed. The error e = u - u_r of the reduced run u_r against the full-order
solution u obeys, to first order, the full-order equation of motion linearised about the
specimen's state and driven by the force the basis cannot carry:

    M e'' + K e = r(t),    e(0) = e'(0) = 0,

K the tangent stiffness at zero displacement with the bond histories the replay (1.) reaches at
the end of the run (N/m): the rest stiffness for an elastic run, the secant stiffness of the
damaged specimen otherwise (damage lowers its frequencies towards the drive, and the error's
resonant growth with them; at rest the default beam's error came out 3x lower). M the lumped
masses (kg), r the residual of the reduced trajectory (N). This error-transport equation is solved in a small space W = [Phi, Psi]: the
run's basis Phi and n_enrich directions Psi that the residual excites. So the estimate has the
out-of-span error (the part of the truth the basis cannot carry) and the in-span error it feeds
back through the coupling Phi^T K Psi, with their dynamic (resonant) amplification: a static
compliance misses both.

1. Residual at the field frames j (times t_j, s): the CPM bond histories (incremental shear,
   damage kappa) are replayed at frame resolution along the reduced trajectory, one full-order
   force f_j = f(u_j, history_j) [3N] (N) per frame (prescribed DOFs of the shear increment one
   reduced step ahead, as the integrator's force sees them). An undamped Galerkin run accelerates
   with M Phi qddot = P f_j, P = M Phi M_q^-1 Phi^T (M_q = Phi^T M Phi), so the full-order
   equation is violated by r_j = (I - P) f_j on the free DOFs; Phi^T r_j = 0, and r_j = 0 for a
   basis spanning every free DOF. No acceleration has to be differentiated.
2. Enrichment: Psi = the first n_enrich left singular vectors of the frames' quasi-static error
   shapes D^-1 r_j (D the 3x3 sphere blocks of K, `block_jacobi`), made M-orthogonal to Phi and
   M-orthonormal.
3. Transport: the eigenpairs (omega_i, v_i) of (W^T K W, W^T M W) (m + n_enrich Jacobian-vector
   products), and per mode the exact response of y_i'' + omega_i^2 y_i = v_i^T W^T r(t) with r
   linear in time between evaluated frames, from rest; e_j = W V y(t_j).

Per frame: est_j = 100 CALIBRATION |e_j| / |u_j| (percent; |.| the Euclidean norm over all DOFs;
frames with u_j = 0 skipped); for the run: percent = sqrt(mean_j est_j^2), the paper's Eq. 24
RMSE that it estimates. The time step (k > 1) is not modelled (on the shipped runs its share is
small: docs/rom-accuracy.md).

Hyper-reduced runs: `app.estimates.hyper_estimated_error` (the plain run's estimate and the
deviation from it), as a full-order force per frame costs more than such a run.

Cost: one full-order force evaluation per evaluated frame and m + n_enrich linearised evaluations
per run, plus 3 x (colours) linearised evaluations once per model (D). `frame_stride` thins the
evaluated frames (the residual in between is interpolated) to stay under a fraction of the run
(`frame_stride_for_budget`).
Units: SI (m, s, kg, N); results in percent.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from ..dem import dynamics as dy
from . import rom

__all__ = ["CALIBRATION", "N_ENRICH", "error_estimate", "frame_stride_for_budget", "block_jacobi", "enrichment",
           "modal_response", "transported_error"]

# Factor on the transported error (dimensionless). 1: the equation above as it stands; checked (not
# fitted) on the shipped experiments, see docs/rom-accuracy.md and benchmarks/error_estimate.py.
CALIBRATION = 1.0
# Directions of the enrichment Psi beyond the basis.
N_ENRICH = 20
# Enrichment directions (unit vectors) whose squared M-norm after the projection off Phi falls below
# this fraction of the largest DOF mass are dropped: they lay in span(Phi) (a basis of every free DOF).
RANK_TOL = 1e-8
# Columns per compiled stiffness evaluation, frames per compiled replay (shapes padded to these).
COLUMN_CHUNK = 32
FRAME_CHUNK = 64
# Cost of one linearised force evaluation (JVP) in full-order force evaluations (measured on the beam).
JVP_COST = 2.0
# Fewest frames at which the residual is evaluated (the transport needs its time course).
MIN_FRAMES = 30


def _greedy_colouring(n: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Colour [n] of each sphere such that no two spheres joined by a slot share a colour (host side)."""
    neighbours = [[] for _ in range(n)]
    for a, b in zip(i.tolist(), j.tolist()):
        if a != b:
            neighbours[a].append(b)
            neighbours[b].append(a)
    colour = -np.ones(n, np.int64)
    for s in np.argsort([-len(x) for x in neighbours], kind="stable"):
        used = {colour[t] for t in neighbours[s]}
        c = 0
        while c in used:
            c += 1
        colour[s] = c
    return colour


def block_jacobi(model: dy.Model) -> jax.Array:
    """Inverses [N, 3, 3] (m/N) of the 3x3 sphere blocks of the tangent stiffness K (N/m) of the free
    DOFs at rest. Prescribed DOFs get a zero inverse (no error there).

    K is the tangent of `rom.stiffness_operator` (the increment applied as one step would be), probed
    with 3 x (colours) Jacobian-vector products: a unit displacement of axis c of every sphere of one
    colour, no two of which share a bond, gives column c of each of their diagonal blocks."""
    n = model.n_spheres
    ii = np.concatenate([np.asarray(model.bonds.i), np.asarray(model.contacts.i)]) if model.contacts.live \
        else np.asarray(model.bonds.i)
    jj = np.concatenate([np.asarray(model.bonds.j), np.asarray(model.contacts.j)]) if model.contacts.live \
        else np.asarray(model.bonds.j)
    colour = _greedy_colouring(n, ii, jj)
    n_col = int(colour.max()) + 1
    probes = np.zeros((n_col * 3, n, 3))
    for c in range(n_col):
        for ax in range(3):
            probes[3 * c + ax, colour == c, ax] = 1.0
    blocks = _stiffness_columns(model, jnp.asarray(probes.reshape(n_col * 3, 3 * n)))
    # blocks[p] = K probe_p reshaped [N, 3]; sphere s of colour c: column ax of its block is row s of probe (c, ax).
    kb = np.asarray(blocks).reshape(n_col, 3, n, 3)[colour, :, np.arange(n), :]  # [N, ax(col), 3(row)]
    kb = np.transpose(kb, (0, 2, 1))
    free = np.asarray(model.free).reshape(n, 3)
    kb = np.where(free[:, :, None] & free[:, None, :], kb, 0.0) + np.where(~free, 1.0, 0.0)[:, :, None] * np.eye(3)
    inv = np.linalg.inv(0.5 * (kb + np.transpose(kb, (0, 2, 1))))
    return jnp.asarray(np.where(free[:, :, None] & free[:, None, :], inv, 0.0))


@jax.jit
def _replay(model, fields, steps):
    """Internal forces [F, 3N] (N) at the frames (fields [F, 3N] m at base steps `steps` [F]) with
    the bond histories replayed from rest along the frames, and the (bond, contact) histories
    after the last frame; prescribed DOFs of the shear increment one base step ahead, as the
    integrator's force sees them at any step multiple (`dy.prescribed_motion`)."""
    cmap = dy.full_map(model)
    state0 = dy.initial_state(model, cmap)
    free = model.free

    def shear_path(u, n):
        return jnp.where(free, u, model.loads.displacement((n + 1) * model.dt))

    def body(carry, x):
        bonds, contacts, s_prev, n_prev = carry
        u, n = x
        s = shear_path(u, n)
        span = jnp.maximum(n - n_prev, 1) * model.dt
        f, bonds, contacts, _ = dy.internal_force(model, u, (s - s_prev) / span, span, bonds, contacts, n)
        return (bonds, contacts, s, n), f

    # Before the first frame: at rest at step 0 (no prescribed increment yet: s = u_p(0) = 0).
    s0 = jnp.zeros_like(fields[0])
    carry = (state0.bonds, state0.contacts, s0, jnp.asarray(0, steps.dtype))
    (bonds, contacts, _, _), forces = jax.lax.scan(body, carry, (fields, steps))
    return forces, (bonds, contacts)


def _residual(model, rmap, f):
    """(I - M Phi M_q^-1 Phi^T) f on the free DOFs (N), and Phi^T f (the reduced force), of a
    full-order force f [3N] (N)."""
    f = jnp.where(model.free, f, 0.0)
    fq = rmap.basis.T @ f
    return jnp.where(model.free, f - model.dof_masses() * (rmap.basis @ (rmap.mass_inv @ fq)), 0.0), fq


def _rest_stiffness(model, histories=None):
    """The tangent stiffness operator u -> K u (N) of the free DOFs at zero displacement
    (`rom.stiffness_operator`), with the bonds as built or with given (bond, contact) histories
    (damage kappa, shear): the secant stiffness of a damaged specimen."""
    cmap = dy.full_map(model)
    state = dy.initial_state(model, cmap)
    if histories is not None:
        state = dataclasses.replace(state, bonds=histories[0], contacts=histories[1])
    u, v, _ = dy.force_inputs(model, cmap, state)
    return rom.stiffness_operator(model, state, u, v, model.dt)


@jax.jit
def _stiffness_chunk(model, histories, columns):
    """K c (N) for each row c [COLUMN_CHUNK, 3N] of columns, K of `_rest_stiffness`."""
    return jax.vmap(_rest_stiffness(model, histories))(columns)


def _stiffness_columns(model, columns, histories=None):
    """K c (N) [C, 3N] for each row c [3N] of columns [C, 3N], K of `_rest_stiffness` (at rest, or
    with the given histories), COLUMN_CHUNK at a time (bounded memory; one compiled shape per
    model, whatever C)."""
    columns = np.asarray(columns)
    n = columns.shape[0]
    padded = np.zeros((-(-n // COLUMN_CHUNK) * COLUMN_CHUNK, columns.shape[1]))
    padded[:n] = columns
    out = [np.asarray(_stiffness_chunk(model, histories, jnp.asarray(padded[i: i + COLUMN_CHUNK])))
           for i in range(0, padded.shape[0], COLUMN_CHUNK)]
    return np.concatenate(out)[:n]


def frame_stride_for_budget(n_frames: int, n_run_steps: int, budget: float = 0.15,
                            force_cost_ratio: float = 1.0, n_modes: int = 0, n_enrich: int = N_ENRICH) -> int:
    """Smallest frame stride s with the estimate's cost under `budget` x the run's n_run_steps
    steps: (n_frames / s) frame forces plus JVP_COST x (n_modes + n_enrich) linearised evaluations
    (the transport's stiffness), in full-order force evaluations; force_cost_ratio: cost of one
    full-order force evaluation in units of one step of the run (1 for Galerkin runs, > 1 for
    hyper-reduced ones). At least MIN_FRAMES frames are evaluated (the transport needs the
    residual's time course), whatever the budget."""
    allowed = budget * n_run_steps / max(force_cost_ratio, 1e-12) - JVP_COST * (n_modes + n_enrich)
    return max(1, min(int(math.ceil(n_frames / max(allowed, 1.0))), max(1, n_frames // MIN_FRAMES)))


@jax.jit
def _frame_residuals(model, rmap, fields, steps):
    """Residuals r_j = (I - M Phi M_q^-1 Phi^T) f_j [F, 3N] (N, free DOFs) of the frames (fields
    [F, 3N] m at base steps `steps` [F]), f_j the full-order internal force of the replay, and the
    replay's (bond, contact) histories after the last frame."""
    forces, histories = _replay(model, fields, steps)
    return jax.lax.map(lambda f: _residual(model, rmap, f)[0], forces), histories


def enrichment(model: dy.Model, rmap, residuals, jacobi_inv, n: int = N_ENRICH) -> np.ndarray:
    """Psi [3N, n'] (1/sqrt(kg)), n' <= n: the first n left singular vectors of the quasi-static
    error shapes D^-1 r_j of the residuals [F, 3N] (N), made M-orthogonal to the basis and
    M-orthonormal (Psi^T M Psi = I). Directions the residual does not reach are dropped."""
    n_frames = residuals.shape[0]
    shapes = np.einsum("sab,fsb->fsa", np.asarray(jacobi_inv), np.asarray(residuals).reshape(n_frames, -1, 3))
    shapes = shapes.reshape(n_frames, -1)
    # Left singular vectors by the method of snapshots (eigenpairs of the [F, F] Gram matrix: F << 3N).
    s2, vec = np.linalg.eigh(shapes @ shapes.T)
    s2, vec = s2[::-1], vec[:, ::-1]
    if s2.size == 0 or s2[0] <= 0.0:
        return np.zeros((residuals.shape[1], 0))
    # Squared values below 1e-12 of the largest (singular values below 1e-6) are round-off of the Gram matrix.
    top = min(n, int(np.sum(s2 > (RANK_TOL * 1e-4) * s2[0])))
    u = shapes.T @ (vec[:, :top] / np.sqrt(s2[:top]))
    phi, m = np.asarray(rmap.basis), np.asarray(model.dof_masses())
    u = u - phi @ (np.asarray(rmap.mass_inv) @ (phi.T @ (m[:, None] * u)))
    w, v = np.linalg.eigh(u.T @ (m[:, None] * u))  # M-orthonormalise, dropping what lay in span(Phi)
    keep = w > RANK_TOL * m.max()  # the columns had unit Euclidean norm, so M-norm^2 <= max mass
    return u @ (v[:, keep] / np.sqrt(w[keep]))


def modal_response(omega, forcing, times) -> np.ndarray:
    """y [F, n]: the exact response of y_i'' + omega_i^2 y_i = h_i(t) (omega [n] rad/s > 0) from rest
    at t = 0, h linear in time between its values forcing [F, n] at times [F] (s, increasing, > 0)
    and from 0 at t = 0 (the run starts at rest) to forcing[0]."""
    omega = np.maximum(np.asarray(omega, float), 1e-300)
    w2 = omega ** 2
    y, v = np.zeros_like(omega), np.zeros_like(omega)
    out = np.zeros((len(times), omega.size))
    t_prev, h_prev = 0.0, np.zeros_like(omega)
    for j, (t, h) in enumerate(zip(np.asarray(times, float), np.asarray(forcing, float))):
        tau = t - t_prev
        if tau > 0:  # y = (a + b s) / w^2 + C cos(w s) + D sin(w s) on the interval, s = time since t_prev
            a, b = h_prev, (h - h_prev) / tau
            c0, d0 = y - a / w2, (v - b / w2) / omega
            cos, sin = np.cos(omega * tau), np.sin(omega * tau)
            y, v = (a + b * tau) / w2 + c0 * cos + d0 * sin, b / w2 + omega * (d0 * cos - c0 * sin)
        out[j] = y
        t_prev, h_prev = t, h
    return out


def transported_error(model: dy.Model, rmap, psi, residuals, residual_times, times, histories=None) -> np.ndarray:
    """|e(t_j)| [F] (m) at times [F] (s) of the error-transport equation M e'' + K e = r(t) in
    W = [Phi, psi], K the stiffness of `_rest_stiffness` (at rest, or with the given bond
    histories), r the residuals [F', 3N] (N) at residual_times [F'] (a subset of times), linear
    in time in between."""
    w = np.concatenate([np.asarray(rmap.basis), np.asarray(psi)], axis=1)
    kw = _stiffness_columns(model, w.T, histories) @ w
    mw = w.T @ (np.asarray(model.dof_masses())[:, None] * w)
    w2, v = scipy.linalg.eigh(0.5 * (kw + kw.T), mw)  # v^T mw v = I
    forcing = np.asarray(residuals) @ (w @ v)
    full = np.stack([np.interp(times, residual_times, forcing[:, i]) for i in range(forcing.shape[1])], axis=1)
    y = modal_response(np.sqrt(np.maximum(w2, 0.0)), full, times)
    gram = v.T @ (w.T @ w) @ v  # |W v y|^2 = y^T gram y
    return np.sqrt(np.maximum(np.einsum("fi,ij,fj->f", y, gram, y), 0.0))


def error_estimate(model: dy.Model, rmap, recording, *, k: int | None = None, frame_stride: int = 1,
                   jacobi_inv=None, n_enrich: int = N_ENRICH, calibration: float | None = None
                   ) -> tuple[np.ndarray, float]:
    """Estimated Eq. 24 error of a reduced run from its recording alone (the module docstring).

    Args:
        model: the full-order model the reduced run used (loads, bonds, material, dt).
        rmap: the run's `rom.ReducedMap` (basis Phi [3N, m], mass_inv); for a hyper-reduced run the
            ReducedMap of its basis (`rom.reduced_map(model, basis)`).
        recording: the run's `dy.Recording`; fields [F, 3N] (m) and field_steps [F] (base steps) are used.
        k: the run's step multiple (default from recording.steps); the replay's prescribed DOFs lead
            by one base step at any k, so k only documents the run here.
        frame_stride: evaluate the residual at every frame_stride-th frame (the first and the last
            always), linear in time in between; see `frame_stride_for_budget`.
        jacobi_inv: `block_jacobi(model)` to reuse between runs of one model.
        n_enrich: directions of the enrichment beyond the basis (`enrichment`).
        calibration: factor on the transported error (default CALIBRATION).

    Returns:
        (per_frame [F] percent, percent): the estimated relative error of each field frame and the
        run's estimated Eq. 24 RMSE (percent), sqrt of the mean square over frames with u != 0.
    """
    del k
    fields = np.asarray(recording.fields)
    n_frames = fields.shape[0]
    fields = fields.reshape(n_frames, -1)
    steps = np.asarray(recording.field_steps, np.int64)
    scale = CALIBRATION if calibration is None else float(calibration)
    pick = np.unique(np.concatenate([np.arange(0, n_frames, max(1, int(frame_stride))), [n_frames - 1]]))
    # Padded with the last frame to a multiple of FRAME_CHUNK (one compiled replay for most runs;
    # the replay is causal, so the padding changes no earlier frame).
    padded = np.concatenate([pick, np.full(-pick.size % FRAME_CHUNK, pick[-1])])
    residuals, histories = _frame_residuals(model, rmap, jnp.asarray(fields[padded]), jnp.asarray(steps[padded]))
    residuals = np.asarray(residuals)[: pick.size]
    jacobi_inv = block_jacobi(model) if jacobi_inv is None else jacobi_inv
    psi = enrichment(model, rmap, residuals, jacobi_inv, n_enrich)
    times = steps * float(model.dt)
    if psi.shape[1] == 0:  # no residual at all: the reduced run is the full one
        err = np.zeros(n_frames)
    else:
        err = transported_error(model, rmap, psi, residuals, times[pick], times, histories)
    unorm = np.linalg.norm(fields, axis=1)
    keep = unorm > 0
    per_frame = np.where(keep, 100.0 * scale * err / np.where(keep, unorm, 1.0), 0.0)
    percent = float(np.sqrt(np.mean(per_frame[keep] ** 2))) if keep.any() else 0.0
    return per_frame, percent
