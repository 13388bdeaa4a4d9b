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


def hyper_estimated_error(plain, recording: dy.Recording) -> tuple[np.ndarray, dict]:
    """(error_estimate [frames] %, attrs) of a hyper-reduced run from the plain reduced case of the
    same basis (`plain`: its results case, with its own error_estimate): per frame, the plain
    run's estimate and the hyper-reduced run's own deviation from the plain run (relative to its
    |u|) in quadrature. Neither needs a full-order run; a full-order residual per frame would cost
    more than the hyper-reduced run itself (its steps are rom_step / hrom_step times cheaper).
    Frames the plain run did not store count its estimate's RMS."""
    t0 = time.perf_counter()
    plain_fields = np.asarray(plain.fields).reshape(plain.fields.shape[0], -1)
    # With rotations the recording has [u; r theta]; the plain case keeps the displacements.
    fields = np.asarray(recording.fields).reshape(recording.fields.shape[0], -1)[:, : plain_fields.shape[1]]
    _, ia, ib = np.intersect1d(recording.field_steps, plain.field_steps, return_indices=True)
    unorm = np.linalg.norm(fields, axis=1)
    keep = unorm > 0
    plain_est = np.full(fields.shape[0], float(plain.attrs["error_estimate_percent"]))
    plain_est[ia] = np.asarray(plain.error_estimate)[ib]
    deviation = np.zeros(fields.shape[0])
    deviation[ia] = np.linalg.norm(fields[ia] - plain_fields[ib], axis=1)
    deviation = np.where(keep, 100.0 * deviation / np.where(keep, unorm, 1.0), 0.0)
    per_frame = np.where(keep, np.hypot(plain_est, deviation), 0.0)
    return per_frame, {"error_estimate_percent": estimate.eq24_percent(per_frame, fields),
                       "error_estimate_time_s": time.perf_counter() - t0}
