"""Differentiable probe histories: reverse- and forward-mode derivatives through the chunked scan.

`probe_history(params, model, recorder, n_steps)` is a pure JAX function of a dict of parameters
(any subset of `PARAMETERS`), built on `dem.dynamics.run_chunk` (the jit-free scan over steps).
The run is a `lax.scan` over chunks of `chunk` steps; with `checkpoint=True` each chunk is wrapped
in `jax.checkpoint`, so reverse mode keeps only the integrator state at chunk boundaries and
recomputes one chunk's per-step residuals at a time: memory grows with n_steps / chunk (plus one
chunk of step residuals), not with n_steps. Forward mode (`jax.jvp`) needs no checkpointing.

Both models use the same function: `basis=None` runs the full-order model, a POD basis runs the
reduced one, whose mass Phi^T M Phi is rebuilt from the (differentiated) density on every call.

The CPM law is only piecewise smooth (damage onset, plasticity, contact creation and removal,
sign() in the local damping); see docs/gradients.md for what the derivatives mean there.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ..dem import dynamics as dy
from ..pytree import replace
from ..reduced import rom

# Differentiable inputs of `probe_history` and their units.
PARAMETERS = {
    "density": "kg/m^3",
    "young": "Pa",
    "poisson": "1 (shear/normal stiffness ratio)",
    "sigma_t": "Pa (cohesion)",
    "amplitude": "1 (factor on the model's sine_amplitude)",
    "q0": "m (initial coordinates: [3N] full order, [m] modal amplitudes reduced)",
}
MATERIAL_PARAMETERS = ("density", "young", "poisson", "sigma_t")


def apply_parameters(model: dy.Model, params: dict) -> dy.Model:
    """The model with the material and load-amplitude entries of `params` substituted.

    `amplitude` scales every sinusoid of the prescribed motion (1 = the model's own amplitude);
    `q0` is not a model quantity (it enters the initial state) and is ignored here.
    """
    unknown = set(params) - set(PARAMETERS)
    if unknown:
        raise ValueError(f"parameters: unknown {sorted(unknown)}; allowed {list(PARAMETERS)}")
    material = replace(model.material, **{k: params[k] for k in MATERIAL_PARAMETERS if k in params})
    loads = model.loads
    if "amplitude" in params:
        loads = replace(loads, sine_amplitude=params["amplitude"] * loads.sine_amplitude)
    return replace(model, material=material, loads=loads)


def coordinate_map(model: dy.Model, basis=None, u_ref=None):
    """FullMap, or the ReducedMap of `basis` [3N, m] whose mass comes from this model's (possibly
    traced) density (`reduced.rom.reduced_map`)."""
    return dy.full_map(model) if basis is None else rom.reduced_map(model, basis, u_ref)


def probe_recorder(model: dy.Model, probes) -> dy.Recorder:
    """The smallest recorder for `probe_history`: probe spheres only, no groups, no energy."""
    return dy.make_recorder(model.n_spheres, probes, (), field_stride=1, energy=False)


def probe_history(params: dict, model: dy.Model, recorder: dy.Recorder, n_steps: int, *, chunk: int = 100,
                  basis=None, u_ref=None, checkpoint: bool = True, k: int = 1) -> jax.Array:
    """Probe displacements [n_steps // k, P, 3] (m) of a run from rest (plus `params["q0"]`).

    params: dict of JAX scalars (or the [3N] / [m] array q0), see `PARAMETERS`; anything not in
    it keeps the model's value. The run has n_steps base steps (of model.dt, s) taken k at a time
    and split into chunks of `chunk` integrator steps; n_steps must be a multiple of k * chunk.
    Record i is the displacement at the start of integrator step i (t = i k dt). Pure and
    differentiable in params (jax.grad, jax.jvp, jax.jacfwd); jit it with the non-param
    arguments closed over or static. checkpoint=True recomputes each chunk in the backward pass
    (memory ~ n_steps / chunk states); False stores every step's residuals (for comparison).
    """
    if n_steps < 1 or chunk < 1 or k < 1 or n_steps % (k * chunk):
        raise ValueError(f"steps: n_steps ({n_steps}) must be a positive multiple of k * chunk ({k} x {chunk})")
    model = apply_parameters(model, params)
    cmap = coordinate_map(model, basis, u_ref)
    state = dy.initial_state(model, cmap)
    if "q0" in params:
        state = replace(state, q=state.q + jnp.asarray(params["q0"]))

    def one_chunk(s):
        s, _, recs = dy.run_chunk(model, cmap, recorder, k, 1, chunk, s)
        return s, recs["probe_displacement"]

    if checkpoint:
        # prevent_cse=False is safe (and faster) under scan, which already stops CSE across iterations.
        one_chunk = jax.checkpoint(one_chunk, prevent_cse=False)
    _, hist = jax.lax.scan(lambda s, _: one_chunk(s), state, None, length=n_steps // (k * chunk))
    return hist.reshape((-1,) + hist.shape[2:])


def relative_l2(history, observed) -> jax.Array:
    """||history - observed|| / ||observed|| (dimensionless)."""
    return jnp.sqrt(jnp.sum((history - observed) ** 2) / jnp.sum(observed ** 2))
