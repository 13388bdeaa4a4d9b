"""Gradient-based calibration of CPM parameters against an observed probe history.

Core: `calibrate(loss_fn, start, ...)` minimises a differentiable loss of a dict of positive
parameters with optax L-BFGS (default) or Adam. Bounds come from the reparametrisation
p_i = start_i exp(z_i): every p_i stays positive and the optimiser works on O(1) numbers z_i
(relative changes) whatever the units, so density (1e3 kg/m^3) and young (1e10 Pa) are equally
scaled. The core never prints; an `on_iteration` callback sees progress.

`probe_loss` builds the loss of the issue: the relative L2 misfit of the probe's z-displacement
history, through the full-order or the reduced model (`studies.grad.probe_history`).

`run_calibration(config, out_dir)` is the experiment behind `jaxdem-pod calibrate CONFIG`: a
synthetic observation at `calibrate.true_values` (full order), a POD basis from a damped snapshot
run at the start values, a reduced-order fit, a full-order check, and - when the reduced model's
optimum misses the tolerance - a short full-order refinement. It writes DIR/<config name>.h5.
"""
from __future__ import annotations

import dataclasses
import io as _io
import time
from pathlib import Path
from typing import Callable

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..dem import dynamics as dy
from ..reduced import pod, rom
from . import grad as gr

OPTIMIZERS = ("lbfgs", "adam")


@dataclasses.dataclass
class Iteration:
    """What `on_iteration` sees after each optimiser iteration."""

    iteration: int  # 1-based
    loss: float  # loss at the new iterate (dimensionless for probe_loss)
    values: dict[str, float]  # parameters at the new iterate (their units)
    wall_time_s: float  # this iteration (after compilation)


@dataclasses.dataclass
class CalibrationResult:
    """values: fitted parameters; losses: loss after each iteration; iteration_times_s: wall time
    of each iteration; compile_time_s: compilation of the optimiser step."""

    values: dict[str, float]
    losses: list[float]
    iteration_times_s: list[float]
    compile_time_s: float
    stopped: str  # "criterion", "max_iterations", "no_progress", "stalled"

    @property
    def iterations(self) -> int:
        return len(self.losses)


def calibrate(loss_fn: Callable[[dict], jax.Array], start: dict[str, float], *, optimizer: str = "lbfgs",
              learning_rate: float = 1e-2, max_iterations: int = 100,
              stop: Callable[[dict[str, float]], bool] | None = None,
              on_iteration: Callable[[Iteration], None] | None = None,
              stall_iterations: int = 3, stall_tol: float = 1e-9) -> CalibrationResult:
    """Minimise loss_fn(params) over positive parameters, starting from `start`.

    loss_fn must be a pure JAX function of a dict {name: scalar} (it is jitted together with the
    optimiser step). optimizer "lbfgs" is optax.lbfgs (zoom line search, so one iteration may
    evaluate the loss several times; learning_rate is not used), "adam" is optax.adam(learning_rate)
    with learning_rate in units of relative change per iteration. Stops after max_iterations, when
    stop(values) is true, when an iteration leaves the parameters unchanged, or when the loss has
    changed by less than stall_tol (relative) for stall_iterations iterations in a row (a model
    whose optimum misses the target, e.g. a reduced one, otherwise spends every iteration there).
    """
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"calibrate.optimizer: must be one of {', '.join(OPTIMIZERS)} (got {optimizer!r})")
    if max_iterations < 1:
        raise ValueError(f"calibrate.max_iterations: must be >= 1 (got {max_iterations})")
    names = list(start)
    scale = jnp.asarray([float(start[n]) for n in names])
    if not bool(jnp.all(scale > 0)):
        raise ValueError(f"calibrate: start values must be > 0 (got {start})")

    def values_of(z):
        p = scale * jnp.exp(z)
        return {n: p[i] for i, n in enumerate(names)}

    def f(z):
        return loss_fn(values_of(z))

    z = jnp.zeros(len(names))
    if optimizer == "lbfgs":
        opt = optax.lbfgs()
        value_and_grad = optax.value_and_grad_from_state(f)

        def step(z, state):
            value, g = value_and_grad(z, state=state)
            updates, state = opt.update(g, state, z, value=value, grad=g, value_fn=f)
            z = optax.apply_updates(z, updates)
            # The line search leaves the loss at the accepted point in the state.
            return z, state, optax.tree_utils.tree_get(state, "value")
    else:
        opt = optax.adam(learning_rate)
        value_and_grad = jax.value_and_grad(f)

        def step(z, state):
            _, g = value_and_grad(z)
            updates, state = opt.update(g, state, z)
            z = optax.apply_updates(z, updates)
            return z, state, f(z)

    state = opt.init(z)
    t0 = time.perf_counter()
    compiled = jax.jit(step).lower(z, state).compile()
    compile_time = time.perf_counter() - t0
    losses, times = [], []
    stopped = "max_iterations"
    stalled = 0
    for it in range(1, max_iterations + 1):
        t0 = time.perf_counter()
        z_new, state, loss = compiled(z, state)
        loss = float(loss)
        times.append(time.perf_counter() - t0)
        losses.append(loss)
        values = {n: float(v) for n, v in values_of(z_new).items()}
        if on_iteration is not None:
            on_iteration(Iteration(iteration=it, loss=loss, values=values, wall_time_s=times[-1]))
        unchanged = bool(jnp.all(z_new == z))
        z = z_new
        if stop is not None and stop(values):
            stopped = "criterion"
            break
        if unchanged:
            stopped = "no_progress"
            break
        stalled = stalled + 1 if len(losses) > 1 and abs(losses[-2] - loss) <= stall_tol * abs(losses[-2]) else 0
        if stalled >= stall_iterations:
            stopped = "stalled"
            break
    return CalibrationResult(values={n: float(v) for n, v in values_of(z).items()}, losses=losses,
                             iteration_times_s=times, compile_time_s=compile_time, stopped=stopped)


def probe_loss(model: dy.Model, probe: int, observed, n_steps: int, *, chunk: int = 100, basis=None,
               checkpoint: bool = True, k: int = 1) -> Callable[[dict], jax.Array]:
    """params -> relative L2 misfit ||z(params) - observed|| / ||observed|| of the probe sphere's
    z-displacement history (observed: [n_steps] m, record i at t = i dt), full order
    (basis None) or reduced (basis [3N, m]; its mass is rebuilt from params' density). The run
    takes k base steps per integrator step (the reduced model's larger stable step) and is
    compared with every k-th observation; chunk counts integrator steps."""
    observed = jnp.asarray(observed)
    if observed.shape != (n_steps,):
        raise ValueError(f"observed: must have shape ({n_steps},) (got {tuple(observed.shape)})")
    recorder = gr.probe_recorder(model, [probe])
    seen = observed[::k]

    def loss(params):
        h = gr.probe_history(params, model, recorder, n_steps, chunk=chunk, basis=basis, checkpoint=checkpoint, k=k)
        return gr.relative_l2(h[:, 0, 2], seen)

    return loss


def relative_errors(values: dict[str, float], truth: dict[str, float]) -> dict[str, float]:
    return {n: abs(values[n] / truth[n] - 1.0) for n in values}


def _chunk_of(n_steps: int, preferred: int = 100) -> int:
    """Largest divisor of n_steps not above `preferred` (chunks must tile the run)."""
    return max(c for c in range(1, min(preferred, n_steps) + 1) if n_steps % c == 0)


def _timed_value_and_grad(loss, params, repeats: int = 2) -> float:
    """Wall time (s) of one compiled loss + gradient evaluation, the cost of an iteration."""
    vg = jax.jit(jax.value_and_grad(loss)).lower(params).compile()
    jax.block_until_ready(vg(params))
    t0 = time.perf_counter()
    for _ in range(repeats):
        jax.block_until_ready(vg(params))
    return (time.perf_counter() - t0) / repeats


def run_calibration(config, out_dir) -> dict:
    """Fit config.calibrate.parameters to a synthetic probe history and write DIR/<config.name>.h5.

    Observation: full-order run (damping.run) at calibrate.true_values over calibrate.steps steps.
    Start: true (1 + start_offset) for every parameter (the config's definition). With
    calibrate.reduced, the fit runs through a calibrate.modes-mode POD basis of a damped
    (damping.snapshot) full-order run at the start values, and is followed by a full-order check
    at the fitted values; if that fit misses calibrate.tolerance (relative parameter error), a
    full-order refinement uses the iterations left of calibrate.max_iterations. Prints one
    progress line per iteration. Returns the summary written to the file's attributes.
    """
    from ..app import build, io

    cal = config.calibrate
    truth = cal.true_value_map
    start = {n: v * (1.0 + cal.start_offset) for n, v in truth.items()}
    unsupported = set(truth) - set(gr.MATERIAL_PARAMETERS)
    if unsupported:
        raise ValueError(f"calibrate.parameters: {sorted(unsupported)} not differentiable here; "
                         f"use {list(gr.MATERIAL_PARAMETERS)}")
    n_steps = int(cal.steps)
    chunk = _chunk_of(n_steps)
    t_total = time.perf_counter()
    setup = build.build_setup(config, damping=config.damping.run)
    model, probe = setup.model, setup.probe
    as_params = lambda d: {n: jnp.float64(v) for n, v in d.items()}  # noqa: E731

    # Synthetic observation: the full-order model at the true values.
    recorder = gr.probe_recorder(model, [probe])
    observed = np.asarray(jax.jit(lambda p: gr.probe_history(p, model, recorder, n_steps, chunk=chunk))(
        as_params(truth))[:, 0, 2])
    full_loss = probe_loss(model, probe, observed, n_steps, chunk=chunk)

    def stop(values):
        return max(relative_errors(values, truth).values()) <= cal.tolerance

    def progress(phase):
        def show(it: Iteration):
            vals = "  ".join(f"{n} {v:.6g} ({100 * (v / truth[n] - 1.0):+.3f}%)" for n, v in it.values.items())
            print(f"[{phase}] iter {it.iteration:3d}  loss {it.loss:.4e}  {vals}  {it.wall_time_s:.2f} s", flush=True)
        return show

    phases = []
    summary: dict = {"steps": n_steps, "optimizer": cal.optimizer, "reduced": bool(cal.reduced)}
    summary["cost_per_iteration_full_s"] = _timed_value_and_grad(full_loss, as_params(start))
    current = dict(start)
    if cal.reduced:
        # Basis at the start values only: the truth is unknown to a real calibration.
        snap_setup = build.build_setup(config, damping=config.damping.snapshot)
        snap_model = gr.apply_parameters(snap_setup.model, as_params(start))
        cmap = dy.full_map(snap_model)
        stride = config.snapshots.stride if config.snapshots else 1
        _, recording, _ = dy.simulate(snap_model, cmap, dy.initial_state(snap_model, cmap), n_steps,
                                      setup.recorder(field_stride=stride))
        basis = pod.pod_basis(recording.fields, np.asarray(model.free), n_modes=cal.modes)
        rmap = rom.reduced_map(model, basis)  # also validates the basis (host-side checks)
        k = rom.step_multiple(model.dt, rom.critical_time_step(rom.reduced_omega_max(model, rmap)),
                              load_period=model.loads.fastest_period(), divides=n_steps)
        summary["reduced_step_multiple"] = k
        reduced_loss = probe_loss(model, probe, observed, n_steps, chunk=_chunk_of(n_steps // k), basis=basis.modes,
                                  k=k)
        summary["cost_per_iteration_reduced_s"] = _timed_value_and_grad(reduced_loss, as_params(start))
        # The reduced model's optimum is off the truth by its own model error, so once its loss
        # stops falling (1e-5 relative, two iterations) the remaining iterations go to full order.
        res = calibrate(reduced_loss, current, optimizer=cal.optimizer, learning_rate=cal.learning_rate,
                        max_iterations=cal.max_iterations, stop=stop, on_iteration=progress("reduced"),
                        stall_iterations=2, stall_tol=1e-5)
        phases.append(("reduced", res))
        current = res.values
        summary["reduced_phase_full_order_loss"] = float(jax.jit(full_loss)(as_params(current)))
        print(f"[check] full-order loss at the reduced fit {summary['reduced_phase_full_order_loss']:.4e}", flush=True)
    used = sum(r.iterations for _, r in phases)
    if not stop(current) and used < cal.max_iterations:
        res = calibrate(full_loss, current, optimizer=cal.optimizer, learning_rate=cal.learning_rate,
                        max_iterations=cal.max_iterations - used, stop=stop, on_iteration=progress("full"))
        phases.append(("full", res))
        current = res.values
    summary["full_order_loss"] = float(jax.jit(full_loss)(as_params(current)))
    summary["iterations"] = sum(r.iterations for _, r in phases)
    summary["phases"] = ",".join(f"{name}:{r.iterations}" for name, r in phases)
    for name, r in phases:
        # Measured per phase: an L-BFGS iteration may evaluate the loss more than once.
        summary[f"{name}_mean_iteration_s"] = float(np.mean(r.iteration_times_s))
        summary[f"{name}_stopped"] = r.stopped
    summary["wall_time_s"] = time.perf_counter() - t_total
    summary["optimizer_compile_time_s"] = sum(r.compile_time_s for _, r in phases)
    errors = relative_errors(current, truth)
    summary["max_relative_error"] = max(errors.values())
    summary["converged"] = bool(stop(current))
    print(f"[done] {summary['iterations']} iterations ({summary['phases']}), full-order loss "
          f"{summary['full_order_loss']:.4e}, max parameter error {100 * summary['max_relative_error']:.3f}%, "
          f"{summary['wall_time_s']:.1f} s", flush=True)

    buf = _io.BytesIO()
    with h5py.File(buf, "w") as f:
        f.attrs["experiment"] = config.experiment
        f.attrs["config"] = config.toml_text
        f.attrs["package_version"] = __import__("jaxdem_pod").__version__
        f.attrs["jax_version"] = jax.__version__
        f.attrs["complete"] = True
        g = f.create_group("calibration")
        for n, v in current.items():
            g.create_dataset(n, data=v).attrs["units"] = gr.PARAMETERS[n].split(" ")[0]
            g.attrs[f"true_{n}"] = truth[n]
            g.attrs[f"start_{n}"] = start[n]
            g.attrs[f"relative_error_{n}"] = errors[n]
        g.create_dataset("loss", data=np.concatenate([r.losses for _, r in phases])).attrs["units"] = "1"
        g.create_dataset("iteration_time", data=np.concatenate([r.iteration_times_s for _, r in phases])
                         ).attrs["units"] = "s"
        g.create_dataset("observed", data=observed).attrs["units"] = "m"
        for key, value in summary.items():
            g.attrs[key] = value
    io.atomic_write_bytes(Path(out_dir) / f"{config.name}.h5", buf.getvalue())
    return summary
