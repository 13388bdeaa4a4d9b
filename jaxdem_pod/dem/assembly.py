"""The slot-level force pipeline every coordinate map shares: the relative motion of each slot's
two spheres -> the CPM law -> the forces (and torques) on the spheres.

A slot's law only needs the relative displacement w = u_j - u_i (m) and velocity dv = v_j - v_i
(m/s) of its spheres, as (x, y, z) tuples of [S] arrays, and with rotations the spin terms
(`slots.SlotSpin`): a `SlotMotion` (w, dv, spin or None). A full-order map gets them by gathering
rows of u and v (`gather_motion`) and assembles the slot forces by a scatter-add
(`scatter_forces`); a reduced map may get both straight from the generalised coordinates
(`reduced.rom.ReducedMap`). The law itself (`slot_law`) is the same call for every map.

With rotations (`Model.rotations`) the generalised DOF vector is [u (3N, m); r theta (3N, m)]:
each sphere's rotation is carried scaled by its radius, so that snapshots and bases weigh it like
a displacement. Its velocity is r omega (m/s), its generalised force T / r (N) and its mass
I / r^2 = (2/5) m (kg) (docs/rotations.md section 9).

Forces: +F on sphere i, -F on sphere j (cpm-law 4.14); torques +T_i on i, +T_j on j
(rotations.md 2.5), which the law returns already divided by the radii (`cpm.slot_force`). Units SI. DOF k < 3N is axis k % 3 of sphere k // 3; DOF 3N + k the rotation
about axis k % 3 of sphere k // 3.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from . import cpm
from . import slots as sl

SlotMotion = tuple  # (w, dv, spin): relative displacement (m), velocity (m/s), each (x, y, z) of [S]; SlotSpin or None


def contact_constants(model) -> cpm.ContactConstants:
    return cpm.mix_materials(model.material)


def gather_motion(model, u, v) -> tuple[SlotMotion, SlotMotion | None]:
    """(bond motion, contact motion or None while every contact slot is padding) from full-order
    displacements u and velocities v ([3N], or [6N] with rotations; m, m/s)."""
    n = model.n_spheres
    # One row gather of (u, v) per slot end, and with rotations a second one of (r omega, 1 / r):
    # XLA:CPU gathers rows far faster than scalar gathers, and with the spin in rows of its own the
    # translation part of the law reads the same compact rows as without rotations (one 10-column
    # row gather cost 4 % more per bond-step).
    rows = jnp.concatenate([u[:3 * n].reshape(n, 3), v[:3 * n].reshape(n, 3)], axis=1)
    spin_rows = (jnp.concatenate([v[3 * n:].reshape(n, 3), 1.0 / model.radii[:, None]], axis=1)
                 if model.rotations else None)

    def motion(slots):
        d = rows[slots.j] - rows[slots.i]
        spin = None
        if spin_rows is not None:
            a, b = spin_rows[slots.i], spin_rows[slots.j]
            spin = sl.SlotSpin(spin_i=sl.split3(a[:, :3]), spin_j=sl.split3(b[:, :3]), inv_r_i=a[:, 3], inv_r_j=b[:, 3])
        return tuple(d[:, c] for c in range(3)), tuple(d[:, 3 + c] for c in range(3)), spin

    return motion(model.bonds), (motion(model.contacts) if model.contacts.live else None)


def slot_law(model, motion_b: SlotMotion, motion_c: SlotMotion | None, dt, bonds: sl.SlotHistory,
             contacts: sl.SlotHistory, step):
    """The law on every slot for a step of dt (s): (bond history, contact history, (bond outputs,
    contact outputs)). Bonds run `model.bond_law`, late contacts the general law (skipped, inert
    outputs, when motion_c is None)."""
    const = contact_constants(model)

    def run(law, slots, hist, motion):
        w, dv, spin = motion
        return law(const, model.law, model.material, slots, hist, w, dv, dt, step, spin=spin)

    out_b, bonds = run(model.bond_law, model.bonds, bonds, motion_b)
    if motion_c is not None:
        law = cpm.CpmLaw(cap=model.bond_law.cap, xi=model.bond_law.xi, prestress=model.bond_law.prestress)
        out_c, contacts = run(law, model.contacts, contacts, motion_c)
    else:
        out_c = inert_outputs(model.contacts, model.rotations)
    return bonds, contacts, (out_b, out_c)


def scatter_forces(model, out_b: sl.SlotOutputs, out_c: sl.SlotOutputs) -> jax.Array:
    """Bond and contact forces on every sphere, flattened [3N] (N), by one scatter-add; with
    rotations [6N]: the forces, then the torques / r (N)."""
    n = model.n_spheres
    parts = [(model.bonds, out_b)] + ([(model.contacts, out_c)] if model.contacts.live else [])
    idx = jnp.concatenate([jnp.concatenate([s.i, s.j]) for s, _ in parts])
    if not model.rotations:
        val = jnp.concatenate([jnp.concatenate([f, -f]) for f in (sl.stack3(o.force) for _, o in parts)])
        return jax.ops.segment_sum(val, idx, num_segments=n).reshape(-1)
    # One [2S, 6] operand: two scatters, a transposed [6, 2S] operand or an interleaved one were
    # slower on XLA:CPU (docs/rotations.md 9.4).
    val = jnp.concatenate([jnp.concatenate([jnp.concatenate([f, -f]), jnp.concatenate([ti, tj])], axis=1)
                           for f, ti, tj in ((sl.stack3(o.force), sl.stack3(o.torque[0]), sl.stack3(o.torque[1]))
                                             for _, o in parts)])
    total = jax.ops.segment_sum(val, idx, num_segments=n)
    return jnp.concatenate([total[:, :3].reshape(-1), total[:, 3:].reshape(-1)])


def internal_force(model, u, v, dt, bonds: sl.SlotHistory, contacts: sl.SlotHistory, step):
    """Bond and contact forces on every sphere, flattened [3N] (N; with rotations [6N], see
    `scatter_forces`), the updated histories and the law outputs (bonds, contacts). u:
    displacements at this step, v: velocities of the half step before it ([3N] or [6N]; m, m/s)."""
    motion_b, motion_c = gather_motion(model, u, v)
    bonds, contacts, outs = slot_law(model, motion_b, motion_c, dt, bonds, contacts, step)
    return scatter_forces(model, *outs), bonds, contacts, outs


def group_force(model, groups, out_b: sl.SlotOutputs, out_c: sl.SlotOutputs) -> jax.Array:
    """[G, 3] (N): the slot force each sphere group receives (groups: [G, N] 0/1 weights), summed
    slot by slot, (w_i - w_j) F, so no per-sphere force vector is needed."""
    parts = [(model.bonds, out_b.force)] + ([(model.contacts, out_c.force)] if model.contacts.live else [])
    return sum((groups[:, s.i] - groups[:, s.j]) @ sl.stack3(f) for s, f in parts)


def slot_rows(out: sl.SlotOutputs, rotations: bool) -> jax.Array:
    """[S, 3] a slot's force on sphere i (N); with rotations [S, 9]: the force, then T_i / r_i and
    T_j / r_j (N). The row layout of `Recording.slot_forces` and of the slots' tangents."""
    if not rotations:
        return sl.stack3(out.force)
    return jnp.concatenate([sl.stack3(out.force)] + [sl.stack3(t) for t in out.torque], axis=1)


def inert_outputs(slots: sl.Slots, rotations: bool = False) -> sl.SlotOutputs:
    z = jnp.zeros(slots.size)
    f = jnp.zeros(slots.size, bool)
    return sl.SlotOutputs(force=(z, z, z), eps_n=z, sigma_n=z, sigma_t=(z, z, z), omega=jnp.ones(slots.size),
                          active=f, removed=f, created=f, torque=((z, z, z), (z, z, z)) if rotations else None)
