"""The hyper-reduced (ECSW) case of an experiment, shared by the beam (`hrom_m<m>`) and the plate
(`hrom/rho<value>`): train the bond weights on a replay of the plain reduced run, run the
sub-model in the one integrator, reconstruct the fields and compare with the full and the plain
reduced runs."""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from ..dem import dynamics as dy
from ..reduced import hyper, pod, rom
from . import metrics
from .estimates import hyper_estimated_error
from .build import reduced_step
from .experiments import Context, case_result


# A hyper-reduced step costs 1/20-1/50 of a full one, so its chunks are this many times longer: a
# chunk of 200 steps took 6 ms, half of it the host round trip between chunks (NOTES.md, issue 17),
# and the checks and checkpoints still come far more often in wall time than the full run's.
HYPER_CHUNK_FACTOR = 10


def run_hyper_reduced(ctx: Context, name: str, model: dy.Model, probe: int, recorder: Callable[[int], dy.Recorder],
                      basis: pod.Basis, full=None, plain=None, *, n_steps: int, field_stride: int,
                      training_steps: int, k: int | None = None, offline_s: float = 0.0,
                      capacity: hyper.Capacity | None = None) -> "io.CaseResult":  # noqa: F821
    """Undamped hyper-reduced run of `model` in `basis`: the plain reduced model with the force
    replaced by a weighted sum over sampled bonds (reduced.hyper), integrated by the same scan.

    Training replays the plain reduced run over its first `training_steps` base steps and fits
    the weights to hyper_reduction.tolerance. recorder(stride) gives the experiment's recorder
    with fields every `stride` integrator steps; fields land every `field_stride` base steps.
    `full`, `plain`: the full-order and plain reduced cases to compare with (attributes
    `metrics.reduced_run_errors` against `full`, rmse_vs_rom_percent, per-step costs), when
    given. k: base steps per reduced step; default the largest stable multiple (as the plain
    reduced runs choose it). offline_s: what the case needed before this call (its share of
    snapshot runs and SVD), s; the stored offline_time_s adds the stable step, the training
    replay and the fit. The error estimate builds on `plain`'s (`hyper_estimated_error`); without
    a plain case the case has none (the sub-model never assembles the full-order force).
    capacity: shared by the hyper-reduced cases of one run (`hyper.Capacity`), so that their
    sub-models compile once; None: the sub-model at its own size.
    """
    cfg = ctx.config
    t_step = time.perf_counter()
    rmap = rom.reduced_map(model, basis)
    step = reduced_step(cfg, model, rmap, divides=field_stride)
    dt_crit = step.dt_critical
    k = step.k if k is None else k
    n_train = training_steps // k
    t0 = time.perf_counter()
    # At most ~200 training frames: enough rows (frames x modes) for the fit, bounded memory [T, S, m].
    g = hyper.training_contributions(model, rmap, rmap.basis, dy.initial_state(model, rmap), n_train,
                                     max(1, -(-n_train // 200)), k=k)
    t1 = time.perf_counter()
    sampling = hyper.fit_weights(g, cfg.hyper_reduction.tolerance)
    t2 = time.perf_counter()
    sub = hyper.sub_model(model, rmap, sampling, [probe]) if capacity is None else capacity.fit(model, rmap, sampling,
                                                                                               [probe])
    n_int = n_steps // k
    _, rec, timings = ctx.simulate(name, sub.model, sub.cmap, dy.initial_state(sub.model, sub.cmap), n_int,
                                   sub.recorder(recorder(field_stride // k)), k=k, chunk_factor=HYPER_CHUNK_FACTOR)
    sub_fields = rec.fields
    rec = dy.Recording(**{**rec.__dict__, "fields": hyper.full_fields(model, rmap, sub, rec), "sphere_damage": None})
    attrs = {"kind": "hyper_reduced", "n_modes": basis.n_modes, "k": k, "dt_critical_s": dt_crit,
             "tolerance": sampling.tolerance, "training_residual": sampling.residual,
             "n_sampled_bonds": sub.n_bonds, "n_sampled_contacts": sub.n_contacts,
             "n_bonds": model.bonds.size, "n_sub_spheres": int(sub.spheres.size),
             "training_frames": int(g.shape[0]), "training_time_s": t1 - t0, "fit_time_s": t2 - t1,
             "step_cost_s": timings["wall_time_s"] / n_int, "offline_time_s": offline_s + t2 - t_step}
    if full is not None:
        attrs.update(metrics.reduced_run_errors(full, rec, basis, np.asarray(model.free)))
    if plain is not None:
        attrs["rmse_vs_rom_percent"] = metrics.rmse_on_shared_steps(plain, rec)[0]
    if plain is not None:
        attrs["rom_step_cost_s"] = plain.wall_time_s / (n_steps // plain.attrs["k"])
    per_frame = None
    if plain is not None and plain.error_estimate is not None:
        per_frame, est = hyper_estimated_error(plain, sub, sub_fields, rec.field_steps, rmap, np.asarray(model.free))
        attrs.update(est)
    extra = {"sampled_slots": sampling.slots, "weights": sampling.weights}
    units = {"extra/sampled_slots": "1", "extra/weights": "1"}
    if rec.bond_energy is not None:  # recorders with energy: the bounded-energy check of the undamped run
        extra["bond_energy"], units["extra/bond_energy"] = rec.bond_energy, "J"
    return case_result(rec, timings, modes=basis.modes, dt=k * model.dt, extra=extra, units=units, attrs=attrs,
                       error_estimate=per_frame)
