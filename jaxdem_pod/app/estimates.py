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


def hyper_estimated_error(plain, sub, sub_fields, field_steps, rmap, free) -> tuple[np.ndarray, dict]:
    """(error_estimate [frames] %, attrs) of a hyper-reduced run from the plain reduced case of the
    same basis (`plain`: its results case, with its own error_estimate): per frame, the plain
    run's estimate and the hyper-reduced run's own deviation from the plain run (relative to its
    |u|) in quadrature. Neither needs a full-order run; a full-order residual per frame would cost
    more than the hyper-reduced run itself (its steps are rom_step / hrom_step times cheaper).
    Frames the plain run did not store count its estimate's RMS.

    sub: the run's `hyper.SubModel`, sub_fields [F, 3n] its recorded fields at field_steps [F];
    rmap: the plain run's `rom.ReducedMap`; free [3N or 6N]: the full model's free DOFs. Both runs'
    fields are u_ref + Phi q on the free DOFs and the loads on the prescribed ones, so the deviation
    is |Phi_u dq| (Phi_u the displacement rows) and |u|^2 that of u_ref + Phi_u q plus the loads'
    (every prescribed sphere is in the sub-model).
    q comes from the fields at the sub-model's m key DOFs (`SubModel.key_recover`), the plain run's
    from the same DOFs of its fields: neither run's full fields are read in full (their difference
    cost more than the hyper-reduced run's 1200 steps)."""
    t0 = time.perf_counter()
    plain_fields = np.asarray(plain.fields).reshape(plain.fields.shape[0], -1)  # displacements [F, 3N]
    n_u = plain_fields.shape[1]
    phi_u = np.asarray(rmap.basis_t)[:, :n_u].T  # [3N, m]; with rotations the displacement rows
    u_ref = np.asarray(rmap.u_ref)[:n_u]
    sub_fields = np.asarray(sub_fields).reshape(len(sub_fields), -1)
    u_ref_sub = np.asarray(sub.cmap.u_ref)
    q = (sub_fields[:, sub.key_dofs] - u_ref_sub[sub.key_dofs]) @ sub.key_recover.T
    key = sub.full_dofs(sub.key_dofs, n_u // 3)
    _, ia, ib = np.intersect1d(field_steps, plain.field_steps, return_indices=True)
    if np.all(key < n_u):  # the key DOFs are displacements: the plain fields have them
        q_plain = (plain_fields[np.ix_(ib, key)] - u_ref[key]) @ sub.key_recover.T
    else:  # a rotation among them: least squares on the plain run's displacements
        q_plain = np.linalg.lstsq(phi_u, (plain_fields[ib] - u_ref).T, rcond=None)[0].T
    moving = sub.model.loads.moving_dofs()
    loads = sub_fields[:, moving[moving < 3 * sub.model.n_spheres]]  # displacements only
    presc2 = np.einsum("ij,ij->i", loads, loads)
    gram = phi_u.T @ phi_u
    ref_free = np.where(np.asarray(free)[:n_u], u_ref, 0.0)
    free2 = np.einsum("fi,ij,fj->f", q, gram, q) + 2.0 * q @ (phi_u.T @ ref_free) + ref_free @ ref_free
    unorm = np.sqrt(np.maximum(free2 + presc2, 0.0))
    dq = q[ia] - q_plain
    keep = unorm > 0
    plain_est = np.full(len(field_steps), float(plain.attrs["error_estimate_percent"]))
    plain_est[ia] = np.asarray(plain.error_estimate)[ib]
    deviation = np.zeros(len(field_steps))
    deviation[ia] = np.sqrt(np.maximum(np.einsum("fi,ij,fj->f", dq, gram, dq), 0.0))
    deviation = np.where(keep, 100.0 * deviation / np.where(keep, unorm, 1.0), 0.0)
    per_frame = np.where(keep, np.hypot(plain_est, deviation), 0.0)
    return per_frame, {"error_estimate_percent": estimate.eq24_percent(per_frame, unorm),
                       "error_estimate_time_s": time.perf_counter() - t0}
