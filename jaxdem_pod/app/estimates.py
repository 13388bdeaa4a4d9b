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
