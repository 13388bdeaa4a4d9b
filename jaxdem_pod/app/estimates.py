"""The a-posteriori error estimate of a reduced case (issue 16; `reduced.estimate`): computed from
the case's own recording, no full-order run, within a budget of the run's force evaluations."""
from __future__ import annotations

import time

import numpy as np

from ..dem import dynamics as dy
from ..reduced import estimate


def estimated_error(model: dy.Model, rmap, recording: dy.Recording, k: int, *, jacobi=None,
                    force_cost_ratio: float = 1.0) -> tuple[np.ndarray, dict]:
    """(error_estimate [frames] %, attrs) of a reduced run of `model` in `rmap` (its basis; for a
    hyper-reduced run the plain reduced map of the same basis) with step multiple k.

    attrs: error_estimate_percent (the run's estimated Eq. 24 RMSE, %), error_estimate_time_s (s)
    and error_estimate_frame_stride (every how many field frames the residual was evaluated: the
    estimate costs one full-order force per evaluated frame and m + n_enrich linearised forces,
    `estimate.frame_stride_for_budget`, each step of the run costing 1 / force_cost_ratio full
    forces). jacobi: `estimate.block_jacobi(model)` to share."""
    t0 = time.perf_counter()
    stride = estimate.frame_stride_for_budget(recording.fields.shape[0], int(recording.steps.shape[0]),
                                              force_cost_ratio=force_cost_ratio, n_modes=int(rmap.basis.shape[1]))
    per_frame, percent = estimate.error_estimate(model, rmap, recording, k=k, frame_stride=stride, jacobi_inv=jacobi)
    return per_frame, {"error_estimate_percent": percent, "error_estimate_frame_stride": stride,
                       "error_estimate_time_s": time.perf_counter() - t0}


def hyper_estimated_error(plain, recording: dy.Recording) -> tuple[np.ndarray, dict]:
    """(error_estimate [frames] %, attrs) of a hyper-reduced run from the plain reduced case of the
    same basis (`plain`: its results case, with its own error_estimate): per frame, the plain
    run's estimate and the hyper-reduced run's own deviation from the plain run (relative to its
    |u|) in quadrature. Neither needs a full-order run; a full-order residual per frame would cost
    more than the hyper-reduced run itself (its steps are rom_step / hrom_step times cheaper).
    Frames the plain run did not store count its estimate's RMS."""
    t0 = time.perf_counter()
    fields = np.asarray(recording.fields).reshape(recording.fields.shape[0], -1)
    plain_fields = np.asarray(plain.fields).reshape(plain.fields.shape[0], -1)
    _, ia, ib = np.intersect1d(recording.field_steps, plain.field_steps, return_indices=True)
    unorm = np.linalg.norm(fields, axis=1)
    keep = unorm > 0
    plain_est = np.full(fields.shape[0], float(plain.attrs["error_estimate_percent"]))
    plain_est[ia] = np.asarray(plain.error_estimate)[ib]
    deviation = np.zeros(fields.shape[0])
    deviation[ia] = np.linalg.norm(fields[ia] - plain_fields[ib], axis=1)
    deviation = np.where(keep, 100.0 * deviation / np.where(keep, unorm, 1.0), 0.0)
    per_frame = np.where(keep, np.hypot(plain_est, deviation), 0.0)
    percent = float(np.sqrt(np.mean(per_frame[keep] ** 2))) if keep.any() else 0.0
    return per_frame, {"error_estimate_percent": percent, "error_estimate_frame_stride": 0,
                       "error_estimate_time_s": time.perf_counter() - t0}
