"""The calibration experiment (`jaxdem-pod calibrate CONFIG`): fit [calibrate] parameters to a
synthetic probe history by gradients (`studies.calibrate`), through the experiment runner.

Observation: full-order run (damping.run) at calibrate.true_values over calibrate.steps steps.
Start: true (1 + start_offset) for every parameter. With calibrate.reduced, the fit runs through
a calibrate.modes-mode POD basis of a damped (damping.snapshot) full-order run at the start
values and is followed by a full-order check at the fitted values; if that fit misses
calibrate.tolerance (relative parameter error), a full-order refinement uses the iterations left
of calibrate.max_iterations. One progress line per iteration. The results file holds the group
`calibration` (fitted values, loss and iteration-time histories, the observation, the summary as
attributes); `--resume` of a finished calibration only reports it. The config is declared in
`app.calibration_config`.
"""
from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from ..dem import dynamics as dy
from ..reduced import pod, rom
from ..studies import calibrate as cal
from ..studies import grad as gr
from .build import build_setup
from .experiments import Context

GROUP = "calibration"


def case_names(config) -> list[str]:
    return [GROUP]


def run(ctx: Context) -> str:
    stored = ctx.writer.read_group(GROUP)
    if stored is None:
        arrays, attrs, units = fit(ctx)
        ctx.writer.write_group(GROUP, arrays, attrs, units)
    else:
        attrs = stored[1]
    return (f"[done] {attrs['iterations']} iterations ({attrs['phases']}), full-order loss "
            f"{attrs['full_order_loss']:.4e}, max parameter error {100 * attrs['max_relative_error']:.3f}%, "
            f"{attrs['wall_time_s']:.1f} s")


def _params(values: dict) -> dict:
    return {n: jnp.float64(v) for n, v in values.items()}


def fit(ctx: Context) -> tuple[dict, dict, dict]:
    """The calibration: (arrays, attributes, units) of the results group."""
    config = ctx.config
    c = config.calibrate
    truth = c.true_value_map
    start = {n: v * (1.0 + c.start_offset) for n, v in truth.items()}
    unsupported = set(truth) - set(gr.MATERIAL_PARAMETERS)
    if unsupported:
        raise ValueError(f"calibrate.parameters: {sorted(unsupported)} not differentiable here; "
                         f"use {list(gr.MATERIAL_PARAMETERS)}")
    n_steps = int(c.steps)
    chunk = cal.chunk_dividing(n_steps)
    t_total = time.perf_counter()
    setup = build_setup(config, damping=config.damping.run)
    model, probe = setup.model, setup.probe

    # Synthetic observation: the full-order model at the true values.
    recorder = gr.probe_recorder(model, [probe])
    observed = np.asarray(jax.jit(lambda p: gr.probe_history(p, model, recorder, n_steps, chunk=chunk))(
        _params(truth))[:, 0, 2])
    full_loss = cal.probe_loss(model, probe, observed, n_steps, chunk=chunk)

    def stop(values):
        return max(cal.relative_errors(values, truth).values()) <= c.tolerance

    def progress(phase):
        def show(it: cal.Iteration):
            vals = "  ".join(f"{n} {v:.6g} ({100 * (v / truth[n] - 1.0):+.3f}%)" for n, v in it.values.items())
            ctx.log(f"[{phase}] iter {it.iteration:3d}  loss {it.loss:.4e}  {vals}  {it.wall_time_s:.2f} s")
        return show

    phases = []
    summary: dict = {"steps": n_steps, "optimizer": c.optimizer, "reduced": bool(c.reduced)}
    summary["cost_per_iteration_full_s"] = cal.value_and_grad_seconds(full_loss, _params(start))
    current = dict(start)
    if c.reduced:
        # Basis at the start values only: the truth is unknown to a real calibration.
        snap_model = gr.apply_parameters(build_setup(config, damping=config.damping.snapshot).model, _params(start))
        cmap = dy.full_map(snap_model)
        _, recording, _ = ctx.simulate("snapshots", snap_model, cmap, dy.initial_state(snap_model, cmap), n_steps,
                                       setup.recorder(field_stride=config.snapshots.stride), label="snapshots")
        basis = pod.pod_basis(recording.fields, np.asarray(model.free), n_modes=c.modes)
        rmap = rom.reduced_map(model, basis)  # also validates the basis (host-side checks)
        k, _, _ = rom.stable_step_multiple(model, rmap, divides=n_steps)
        summary["reduced_step_multiple"] = k
        reduced_loss = cal.probe_loss(model, probe, observed, n_steps, chunk=cal.chunk_dividing(n_steps // k),
                                      basis=basis.modes, k=k)
        summary["cost_per_iteration_reduced_s"] = cal.value_and_grad_seconds(reduced_loss, _params(start))
        # The reduced model's optimum is off the truth by its own model error, so once its loss
        # stops falling (1e-5 relative, two iterations) the remaining iterations go to full order.
        res = cal.calibrate(reduced_loss, current, optimizer=c.optimizer, learning_rate=c.learning_rate,
                            max_iterations=c.max_iterations, stop=stop, on_iteration=progress("reduced"),
                            stall_iterations=2, stall_tol=1e-5)
        phases.append(("reduced", res))
        current = res.values
        summary["reduced_phase_full_order_loss"] = float(jax.jit(full_loss)(_params(current)))
        ctx.log(f"[check] full-order loss at the reduced fit {summary['reduced_phase_full_order_loss']:.4e}")
    used = sum(r.iterations for _, r in phases)
    if not stop(current) and used < c.max_iterations:
        res = cal.calibrate(full_loss, current, optimizer=c.optimizer, learning_rate=c.learning_rate,
                            max_iterations=c.max_iterations - used, stop=stop, on_iteration=progress("full"))
        phases.append(("full", res))
        current = res.values
    summary["full_order_loss"] = float(jax.jit(full_loss)(_params(current)))
    summary["iterations"] = sum(r.iterations for _, r in phases)
    summary["phases"] = ",".join(f"{name}:{r.iterations}" for name, r in phases)
    for name, r in phases:
        # Measured per phase: an L-BFGS iteration may evaluate the loss more than once.
        summary[f"{name}_mean_iteration_s"] = float(np.mean(r.iteration_times_s))
        summary[f"{name}_stopped"] = r.stopped
    summary["wall_time_s"] = time.perf_counter() - t_total
    summary["optimizer_compile_time_s"] = sum(r.compile_time_s for _, r in phases)
    errors = cal.relative_errors(current, truth)
    summary["max_relative_error"] = max(errors.values())
    summary["converged"] = bool(stop(current))

    arrays = {**current, "loss": np.concatenate([r.losses for _, r in phases]),
              "iteration_time": np.concatenate([r.iteration_times_s for _, r in phases]), "observed": observed}
    units = {**{n: gr.PARAMETERS[n].split(" ")[0] for n in current}, "loss": "1", "iteration_time": "s",
             "observed": "m"}
    attrs = {}
    for n in current:
        attrs.update({f"true_{n}": truth[n], f"start_{n}": start[n], f"relative_error_{n}": errors[n]})
    return arrays, {**attrs, **summary}, units
