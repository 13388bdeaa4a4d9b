"""The a-posteriori error estimate of a reduced case (issue 16; `reduced.estimate`): computed from
the case's own recording (its full-order force at the field frames, `Recorder.frame_forces`), no
full-order run."""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from ..dem import dynamics as dy
from ..reduced import estimate


def estimated_error(model: dy.Model, rmap, recording: dy.Recording, final: dy.State, jacobi: Callable
                    ) -> tuple[np.ndarray, dict]:
    """(error_estimate [frames] %, attrs) of a plain reduced run of `model` in `rmap`, recorded with
    frame_forces, whose final state is `final` (its bond histories give the stiffness).

    attrs: error_estimate_percent (the run's estimated Eq. 24 RMSE, %), error_estimate_time_s
    (s: m + n_enrich linearised forces and the transport; the frames' forces came with the run)
    and error_estimate_setup_time_s (s: what the model's estimates share, the block-Jacobi
    stiffness and the one compilation of the linearised force, as a run's compile_time_s is kept
    apart from its wall_time_s; nonzero in the first case of each model only).
    jacobi: () -> `estimate.block_jacobi(model)`, memoised by the caller over the cases of one
    model."""
    t0 = time.perf_counter()
    jacobi_inv = jacobi()
    t1 = time.perf_counter()
    per_frame, percent = estimate.error_estimate(model, rmap, recording, (final.bonds, final.contacts),
                                                 jacobi_inv=jacobi_inv)
    return per_frame, {"error_estimate_percent": percent, "error_estimate_time_s": time.perf_counter() - t1,
                       "error_estimate_setup_time_s": t1 - t0}


def hyper_estimated_error(plain, field_steps, q, rmap) -> tuple[np.ndarray, dict]:
    """(error_estimate [frames] %, attrs) of a hyper-reduced run from the plain reduced case of the
    same basis (`plain`: its results case, with its own error_estimate): per frame, the plain
    run's estimate and the hyper-reduced run's own deviation from the plain run (relative to its
    |u|) in quadrature. Neither needs a full-order run; a full-order residual per frame would cost
    more than the hyper-reduced run itself (its steps are rom_step / hrom_step times cheaper).
    Frames the plain run did not store count its estimate's RMS.

    field_steps [F], q [F, m]: the hyper-reduced run's field frames and its reduced coordinates
    there (`hyper.SubModel.coordinates`); rmap: the `rom.ReducedMap` of the basis. Both runs' fields
    are u_ref + Phi q on the free DOFs and the loads on the prescribed ones, so the deviation is
    |Phi_u dq| (Phi_u the displacement rows) with the plain run's q from its stored fields by least
    squares: one pass over those fields (the hyper-reduced run's full fields are never read; their
    difference cost more than its 1200 steps)."""
    t0 = time.perf_counter()
    plain_fields = np.asarray(plain.fields).reshape(plain.fields.shape[0], -1)  # displacements [F, 3N]
    phi_u = np.asarray(rmap.basis_t)[:, : plain_fields.shape[1]].T  # [3N, m]; with rotations the u rows
    u_ref = np.asarray(rmap.u_ref)[: plain_fields.shape[1]]
    gram = phi_u.T @ phi_u
    _, ia, ib = np.intersect1d(field_steps, plain.field_steps, return_indices=True)
    y = plain_fields[ib] @ phi_u if ib.size < plain_fields.shape[0] else plain_fields @ phi_u  # Phi_u^T u_p
    u2 = np.einsum("ij,ij->i", plain_fields, plain_fields)[ib]  # |u_p|^2
    q_plain = np.linalg.solve(gram, (y - u_ref @ phi_u).T).T
    q = np.asarray(q)
    dq = q[ia] - q_plain
    dev2 = np.maximum(np.einsum("fi,ij,fj->f", dq, gram, dq), 0.0)  # |Phi_u dq|^2
    # |u| of the hyper-reduced run: u_p + Phi_u dq where the plain run has the frame, else the free
    # DOFs' |u_ref + Phi_u q| (the loads' part unknown there; such frames take the plain RMS).
    unorm = np.sqrt(np.maximum(np.einsum("fi,ij,fj->f", q, gram, q) + 2.0 * q @ (phi_u.T @ u_ref) + u_ref @ u_ref, 0.0))
    unorm[ia] = np.sqrt(np.maximum(u2 + 2.0 * np.einsum("fi,fi->f", y, dq) + dev2, 0.0))
    keep = unorm > 0
    plain_est = np.full(len(field_steps), float(plain.attrs["error_estimate_percent"]))
    plain_est[ia] = np.asarray(plain.error_estimate)[ib]
    deviation = np.zeros(len(field_steps))
    deviation[ia] = np.sqrt(dev2)
    deviation = np.where(keep, 100.0 * deviation / np.where(keep, unorm, 1.0), 0.0)
    per_frame = np.where(keep, np.hypot(plain_est, deviation), 0.0)
    return per_frame, {"error_estimate_percent": estimate.eq24_percent(per_frame, unorm),
                       "error_estimate_time_s": time.perf_counter() - t0}
