"""Switching between the full-order and a reduced model with the state kept continuous
(`reduced.adaptive`'s mode updates): full -> reduced with u_ref = u(t_s), q = 0 and the switch
velocity made part of the basis (so its mass-weighted projection, and the kinetic energy, are
exact); reduced -> full with u_f = u_ref + Phi q, v_f = Phi qdot; each switch reports its jumps.
Units: SI (m, m/s, J)."""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..dem import dynamics as dy
from . import pod, rom

__all__ = ["Switch", "switch_basis", "enter_reduced", "leave_reduced"]


@dataclasses.dataclass(frozen=True)
class Switch:
    """Continuity of one switch at base step `step`: relative jumps of the kinetic energy (J/J),
    of the displacement field and of the velocity field (max-norm over the free DOFs, relative to
    the field's max-norm before the switch)."""

    step: int
    direction: str  # "full->reduced" or "reduced->full"
    ke_jump: float
    u_jump: float
    v_jump: float


def _fields_at(model: dy.Model, cmap, state: dy.State):
    """Displacement and half-step velocity fields [3N] of a state on the free DOFs (zero elsewhere)."""
    free = model.free
    return (jnp.where(free, cmap.displacement(state.q), 0.0), jnp.where(free, cmap.velocity(state.qdot), 0.0))


def _jump(before, after) -> float:
    scale = float(jnp.max(jnp.abs(before)))
    diff = float(jnp.max(jnp.abs(after - before)))
    return diff / scale if scale > 0 else diff


def _switch(model, cmap_a, state_a, cmap_b, state_b, direction) -> Switch:
    ua, va = _fields_at(model, cmap_a, state_a)
    ub, vb = _fields_at(model, cmap_b, state_b)
    ke_a, ke_b = float(cmap_a.kinetic_energy(state_a.qdot)), float(cmap_b.kinetic_energy(state_b.qdot))
    ke_jump = abs(ke_b - ke_a) / ke_a if ke_a > 0 else abs(ke_b - ke_a)
    return Switch(step=int(state_a.n), direction=direction, ke_jump=ke_jump, u_jump=_jump(ua, ub),
                  v_jump=_jump(va, vb))


def switch_basis(model: dy.Model, modes, velocity, extra=None) -> np.ndarray:
    """The POD modes [3N, m] with the columns of `extra` ([3N, e], e.g. the static lifting of
    the prescribed motion, `rom.static_lifting`) and then the velocity field [3N] appended as
    orthonormal columns.

    Each appended column is the vector minus its (Euclidean) projection onto the columns before
    it, normalised; it is left out when it lies in their span already (relative remainder below
    1e-10) or is zero.
    """
    phi = np.asarray(modes)
    free = np.asarray(model.free)
    extra = np.zeros((phi.shape[0], 0)) if extra is None else np.asarray(extra).reshape(phi.shape[0], -1)
    for col in [*extra.T, np.asarray(velocity)]:
        w = np.where(free, col, 0.0)
        norm = np.linalg.norm(w)
        if norm == 0:
            continue
        # Two Gram-Schmidt passes: one leaves round-off of the size of the projection itself.
        w = w / norm
        for _ in range(2):
            w = w - phi @ (phi.T @ w)
        rest = np.linalg.norm(w)
        if rest >= 1e-10:
            phi = np.concatenate([phi, (w / rest)[:, None]], axis=1)
    return phi


def enter_reduced(model: dy.Model, basis: pod.Basis, state: dy.State, extra=None
                  ) -> tuple[rom.ReducedMap, dy.State, Switch]:
    """Full-order state -> reduced model with u_ref = u(t_s), q = 0, the columns of `extra` and
    the switch velocity in the basis (see the module docstring); returns the map, the reduced
    state and the switch's jumps."""
    full = dy.full_map(model)
    u, v = _fields_at(model, full, state)
    rmap = rom.reduced_map(model, switch_basis(model, basis.modes, v, extra), u_ref=u)
    reduced = rom.reduced_state(model, rmap, state, full)
    return rmap, reduced, _switch(model, full, state, rmap, reduced, "full->reduced")


def leave_reduced(model: dy.Model, rmap: rom.ReducedMap, state: dy.State) -> tuple[dy.State, Switch]:
    """Reduced state -> full order (u_f = u_ref + Phi q, v_f = Phi qdot), with the switch's jumps."""
    full_state = rom.full_state_from_reduced(model, rmap, state)
    return full_state, _switch(model, rmap, state, dy.full_map(model), full_state, "reduced->full")
