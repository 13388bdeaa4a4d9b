"""Gradient-based calibration of CPM parameters against an observed probe history.

Core: `calibrate(loss_fn, start, ...)` minimises a differentiable loss of a dict of positive
parameters with optax L-BFGS (default) or Adam. Bounds come from the reparametrisation
p_i = start_i exp(z_i): every p_i stays positive and the optimiser works on O(1) numbers z_i
(relative changes) whatever the units, so density (1e3 kg/m^3) and young (1e10 Pa) are equally
scaled. The core never prints; an `on_iteration` callback sees progress.

`probe_loss` builds the loss of the issue: the relative L2 misfit of the probe's z-displacement
history, through the full-order or the reduced model (`studies.grad.probe_history`).

The experiment around it (`jaxdem-pod calibrate CONFIG`: synthetic target, snapshots, reduced fit,
full-order refinement, results file) is `app.calibration`.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Callable

import jax
import jax.numpy as jnp
import optax

from ..dem import dynamics as dy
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


def chunk_dividing(n_steps: int, preferred: int = 100) -> int:
    """Largest divisor of n_steps not above `preferred` (chunks must tile the run)."""
    return max(c for c in range(1, min(preferred, n_steps) + 1) if n_steps % c == 0)


def value_and_grad_seconds(loss, params, repeats: int = 2) -> float:
    """Wall time (s) of one compiled loss + gradient evaluation, the cost of an iteration."""
    vg = jax.jit(jax.value_and_grad(loss)).lower(params).compile()
    jax.block_until_ready(vg(params))
    t0 = time.perf_counter()
    for _ in range(repeats):
        jax.block_until_ready(vg(params))
    return (time.perf_counter() - t0) / repeats
