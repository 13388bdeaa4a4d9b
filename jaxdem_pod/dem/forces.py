"""The internal force of a full-order state: every slot's CPM law, assembled onto the spheres.

With rotations (`Model.rotations`) the generalised DOF vector is [u (3N, m); r theta (3N, m)]:
each sphere's rotation is carried scaled by its radius, so that snapshots and bases weigh it like
a displacement. Its velocity is r omega (m/s), its generalised force T / r (N) and its mass
I / r^2 = (2/5) m (kg). The law then receives the spin terms of each slot (`slots.SlotSpin`) and
returns the torques of the shear force at the contact point (docs/rotations.md sections 2.2-2.5).

Units: SI throughout. DOF k < 3N is axis k % 3 of sphere k // 3; DOF 3N + k the rotation about
axis k % 3 of sphere k // 3.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from . import cpm
from . import slots as sl


def contact_constants(model) -> cpm.ContactConstants:
    return cpm.mix_materials(model.material)


def internal_force(model, u, v, dt, bonds: sl.SlotHistory, contacts: sl.SlotHistory, step):
    """Bond and contact forces on every sphere, flattened [3N] (N; with rotations [6N]: forces,
    then torques / r), the updated histories and the law outputs (bonds, contacts). u:
    displacements [3N] (m; with rotations [6N], see the module docstring) at this step; v:
    velocities of the half step before it (m/s). Bonds run `model.bond_law`, late contacts the
    general law (skipped while every contact slot is padding). Forces: +F on i, -F on j
    (cpm-law 4.14); torques: +T_i on i, +T_j on j (rotations.md 2.5)."""
    n = model.n_spheres
    const = contact_constants(model)
    rotations = model.rotations
    cols = [u[:3 * n].reshape(n, 3), v[:3 * n].reshape(n, 3)]
    if rotations:
        spin = v[3 * n:].reshape(n, 3)
        cols += [spin, spin / model.radii[:, None], model.radii[:, None]]
    # One row gather of (u, v[, r omega, omega, r]) per slot end: XLA:CPU gathers rows far faster
    # than 12 scalar gathers, and the barrier keeps it from re-evaluating the prescribed motion
    # inside them.
    rows = jax.lax.optimization_barrier(jnp.concatenate(cols, axis=1))

    def law_on(law, slots, hist):
        a, b = rows[slots.i], rows[slots.j]
        d = b[:, :6] - a[:, :6]
        w, dv = tuple(d[:, c] for c in range(3)), tuple(d[:, 3 + c] for c in range(3))
        spin = None
        if rotations:
            s = b[:, 6:12] + a[:, 6:12]
            spin = sl.SlotSpin(surface=sl.split3(s[:, :3]), twist=sl.split3(s[:, 3:]), r_i=a[:, 12], r_j=b[:, 12])
        return law(const, model.law, model.material, slots, hist, w, dv, dt, step, spin=spin)

    out_b, bonds = law_on(model.bond_law, model.bonds, bonds)
    parts = [(model.bonds, out_b)]
    if model.contacts.live:
        out_c, contacts = law_on(cpm.CpmLaw(cap=model.bond_law.cap, xi=model.bond_law.xi,
                                            prestress=model.bond_law.prestress), model.contacts, contacts)
        parts.append((model.contacts, out_c))
    else:
        out_c = _inert_outputs(model.contacts, rotations)
    idx = jnp.concatenate([jnp.concatenate([s.i, s.j]) for s, _ in parts])
    if not rotations:
        val = jnp.concatenate([jnp.concatenate([f, -f]) for f in (sl.stack3(o.force) for _, o in parts)])
        return jax.ops.segment_sum(val, idx, num_segments=n).reshape(-1), bonds, contacts, (out_b, out_c)
    # The barrier keeps XLA from recomputing the law inside each column of the scatter's operand.
    val = jnp.concatenate([jnp.concatenate([jnp.concatenate([f, -f]), jnp.concatenate([ti, tj])], axis=1)
                           for f, ti, tj in jax.lax.optimization_barrier(
                               [(sl.stack3(o.force), sl.stack3(o.torque[0]), sl.stack3(o.torque[1])) for _, o in parts])])
    total = jax.ops.segment_sum(val, idx, num_segments=n)
    f = jnp.concatenate([total[:, :3].reshape(-1), (total[:, 3:] / model.radii[:, None]).reshape(-1)])
    return f, bonds, contacts, (out_b, out_c)


def _inert_outputs(slots: sl.Slots, rotations: bool) -> sl.SlotOutputs:
    z = jnp.zeros(slots.size)
    f = jnp.zeros(slots.size, bool)
    return sl.SlotOutputs(force=(z, z, z), eps_n=z, sigma_n=z, sigma_t=(z, z, z), omega=jnp.ones(slots.size),
                          active=f, removed=f, created=f, torque=((z, z, z), (z, z, z)) if rotations else None)
