"""The slot-level force pipeline every coordinate map shares: the relative motion of each slot's
two spheres -> the CPM law -> the forces on the spheres.

A slot's law only needs the relative displacement w = u_j - u_i (m) and velocity dv = v_j - v_i
(m/s) of its spheres, as (x, y, z) tuples of [S] arrays (`SlotMotion`). A full-order map gets them
by gathering rows of u and v (`gather_motion`) and assembles the slot forces by a scatter-add
(`scatter_forces`); a reduced map may get both straight from the generalised coordinates
(`reduced.rom.ReducedMap`). The law itself (`slot_law`) is the same call for every map.

Forces: +F on sphere i, -F on sphere j (cpm-law 4.14), N. Units SI.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from . import cpm
from . import slots as sl

SlotMotion = tuple  # (w, dv): relative displacement (m) and velocity (m/s), each (x, y, z) of [S]


def gather_motion(model, u, v) -> tuple[SlotMotion, SlotMotion | None]:
    """(bond motion, contact motion or None while every contact slot is padding) from full-order
    displacements u [3N] (m) and velocities v [3N] (m/s)."""
    n = model.n_spheres
    # One row gather of (u, v) per slot end: XLA:CPU gathers rows far faster than 12 scalar
    # gathers, and the barrier keeps it from re-evaluating the prescribed motion inside them.
    uv = jax.lax.optimization_barrier(jnp.concatenate([u.reshape(n, 3), v.reshape(n, 3)], axis=1))

    def motion(slots):
        d = uv[slots.j] - uv[slots.i]
        return tuple(d[:, c] for c in range(3)), tuple(d[:, 3 + c] for c in range(3))

    return motion(model.bonds), (motion(model.contacts) if model.contacts.live else None)


def slot_law(model, motion_b: SlotMotion, motion_c: SlotMotion | None, dt, bonds: sl.SlotHistory,
             contacts: sl.SlotHistory, step):
    """The law on every slot for a step of dt (s): (bond history, contact history, (bond outputs,
    contact outputs)). Bonds run `model.bond_law`, late contacts the general law (skipped, inert
    outputs, when motion_c is None)."""
    const = cpm.mix_materials(model.material)
    out_b, bonds = model.bond_law(const, model.law, model.material, model.bonds, bonds, *motion_b, dt, step)
    if motion_c is not None:
        law = cpm.CpmLaw(cap=model.bond_law.cap, xi=model.bond_law.xi, prestress=model.bond_law.prestress)
        out_c, contacts = law(const, model.law, model.material, model.contacts, contacts, *motion_c, dt, step)
    else:
        out_c = inert_outputs(model.contacts)
    return bonds, contacts, (out_b, out_c)


def scatter_forces(model, out_b: sl.SlotOutputs, out_c: sl.SlotOutputs) -> jax.Array:
    """Bond and contact forces on every sphere, flattened [3N] (N), by one scatter-add."""
    parts = [(model.bonds, out_b.force)] + ([(model.contacts, out_c.force)] if model.contacts.live else [])
    idx = jnp.concatenate([jnp.concatenate([s.i, s.j]) for s, _ in parts])
    val = jnp.concatenate([jnp.concatenate([f, -f]) for f in (sl.stack3(f) for _, f in parts)])
    return jax.ops.segment_sum(val, idx, num_segments=model.n_spheres).reshape(-1)


def group_force(model, groups, out_b: sl.SlotOutputs, out_c: sl.SlotOutputs) -> jax.Array:
    """[G, 3] (N): the slot force each sphere group receives (groups: [G, N] 0/1 weights), summed
    slot by slot, (w_i - w_j) F, so no per-sphere force vector is needed."""
    parts = [(model.bonds, out_b.force)] + ([(model.contacts, out_c.force)] if model.contacts.live else [])
    return sum((groups[:, s.i] - groups[:, s.j]) @ sl.stack3(f) for s, f in parts)


def inert_outputs(slots: sl.Slots) -> sl.SlotOutputs:
    z = jnp.zeros(slots.size)
    f = jnp.zeros(slots.size, bool)
    return sl.SlotOutputs(force=(z, z, z), eps_n=z, sigma_n=z, sigma_t=(z, z, z), omega=jnp.ones(slots.size),
                          active=f, removed=f, created=f)
