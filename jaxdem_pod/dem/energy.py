"""The energy balance of a run: the work the prescribed motion does on the specimen against the
energy the specimen holds (J).

Energy enters the free spheres and the bonds only through the bonds of the prescribed spheres. The
force at step n sees the prescribed DOFs at u_p(t_n) in the normal strain but, in the shear
increment, one base step ahead (YADE's kinematic-body convention, `dynamics.prescribed_motion`).
So the work the slots take from the driver in step n (`load_work`) pairs the normal part of each
slot force with the on-step increment dt v_p(t_n) and its shear part (and the torques) with the
increment one base step ahead, dt v_p(t_n + dt_base), v_p the centred difference of the loads:

    dW(n) = -dt sum_p (f_p^normal(n) v_p(t_n) + f_p^shear(n) v_p(t_n + dt_base))

(f_p: the slot forces on prescribed DOF p, N; with rotations T / r on r theta). With W(n) its sum
since the first record and E(n) = (kinetic energy of the free DOFs) + (bond energy), the dissipation
D(n) = W(n) - (E(n) - E(n0)) (local damping, damage, plasticity) is never negative in a physical
run: on the four-sphere elastic cluster of tests/test_rotations_reduced.py |D| stays below 4e-4 of
the work over 2000 steps (pairing the shear part with v_p(t_n) too drifts to +19 %, with the
forward difference to -40 %). YADE's CPM with rotations creates energy at large slip per step
(docs/rotations.md 7, 9.3): D falls below zero and the kinetic energy passes all the work ever
done. `balance` finds the first step where D < -(tolerance times the largest energy seen so far
(W, E and E(n0)) + |dW(n)|): the tolerance covers the O(dt) difference between the on-step
energies and the leapfrog's exact invariant, |dW(n)| the start of a drive.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import slots as sl

# Default tolerance of `balance` (fraction of the largest energy level of the run).
BALANCE_TOLERANCE = 0.05


def prescribed_kinetic_energy(model, v_on) -> jnp.ndarray:
    """1/2 sum_p m_p v_p^2 (J) of the prescribed DOFs at the on-step velocity v_on [3N or 6N] (m/s)."""
    return 0.5 * jnp.sum(jnp.where(model.free, 0.0, model.dof_masses() * v_on * v_on))


def ahead_velocity(model, t, dt):
    """v_p(t + dt_base) [3N or 6N] (m/s): the centred difference over a step of dt (s) of the loads
    one base step after t (s), the velocity of the prescribed DOFs the shear increments see."""
    lead = model.dt
    return (model.loads.displacement(t + lead + dt) - model.loads.displacement(t + lead - dt)) / (2 * dt)


def prescribed_slots(model, slots: sl.Slots) -> np.ndarray:
    """Indices of the slots with a prescribed DOF (translation or rotation) at either sphere: the
    only slots the prescribed motion does work on (host side)."""
    n = model.n_spheres
    held = ~np.asarray(model.free).reshape(-1, n, 3).all(axis=(0, 2))
    return np.flatnonzero(held[np.asarray(slots.i)] | held[np.asarray(slots.j)])


def load_work(model, out_b: sl.SlotOutputs, out_c: sl.SlotOutputs, v_on, v_ahead, dt, bonds=None) -> jnp.ndarray:
    """dW (J): the work the slots take from the prescribed motion in one step of dt (s), from the
    slot outputs (force +F on i, -F on j, its shear part A sigma_t; torques over the radii T_i / r_i,
    T_j / r_j with rotations), summed slot by slot; v_on, v_ahead [3N or 6N] (m/s): the prescribed velocity on the
    step and one base step ahead (`ahead_velocity`; module docstring). bonds: the bond slots to sum
    over, `prescribed_slots` (the others take no work; on the uniaxial beam 3 % of the bonds), or
    None: every bond. Contact slots are all summed (a candidate rebuild changes them)."""
    n = model.n_spheres
    von, vah = (jnp.where(model.free, 0.0, v) for v in (v_on, v_ahead))
    rows = jnp.concatenate([von[:3 * n].reshape(n, 3), vah[:3 * n].reshape(n, 3)], axis=1)
    bond_part = (model.bonds, out_b) if bonds is None else jax.tree.map(lambda a: a[bonds], (model.bonds, out_b))
    parts = [bond_part] + ([(model.contacts, out_c)] if model.contacts.live else [])
    power = 0.0
    for s, out in parts:
        # The barrier keeps XLA from recomputing the law inside the gathers' fusions (without it the
        # work records made a rotating step 2.2x dearer).
        force, sigma_t = jax.lax.optimization_barrier((sl.stack3(out.force), sl.stack3(out.sigma_t)))
        a, b = rows[s.i], rows[s.j]
        shear = jnp.where(out.active[:, None], s.area[:, None] * sigma_t, 0.0)
        power = power + jnp.sum((force - shear) * (a[:, :3] - b[:, :3]) + shear * (a[:, 3:] - b[:, 3:]))
    if model.rotations:
        spin = vah[3 * n:].reshape(n, 3)  # r omega (m/s), the rate of the generalised DOFs r theta
        # Unconditional: a lax.cond on prescribed spins made XLA materialise the torques for its
        # operands and cost the rotating beam 14 ns per bond-step (with `bonds` the sum is over 3 %).
        power = power + _torque_power(parts, spin)
    return -dt * power


def _torque_power(parts, spin):
    """sum T_i . omega_i + T_j . omega_j (W) over the slot sets `parts`, as (T_i / r_i) . (r_i omega_i)
    + (T_j / r_j) . (r_j omega_j) from the law's torques over r (N) and spin = r omega [N, 3] (m/s)."""
    return sum(jnp.sum(sl.stack3(out.torque[0]) * spin[s.i] + sl.stack3(out.torque[1]) * spin[s.j])
               for s, out in parts)


def balance(steps, load_work, kinetic_energy, prescribed_kinetic_energy, bond_energy,
            tolerance: float = BALANCE_TOLERANCE) -> tuple[np.ndarray, np.ndarray, int | None]:
    """(W [n], D [n], first violating step or None) of a run's records (host side, J).

    W(n): the work of the prescribed motion since the first record (the centred increments of
    `load_work`, half of the first and of the n-th); D(n) = W(n) - (E(n) - E(n0)) with E the free
    DOFs' kinetic energy plus the bond energy. The violating step is the first where
    D < -(tolerance max(W, E, E(n0)) over the steps so far + |dW(n)|) (module docstring)."""
    dw = np.asarray(load_work, float)
    work = np.cumsum(dw) - 0.5 * dw - 0.5 * dw[:1]
    stored = np.asarray(kinetic_energy) - np.asarray(prescribed_kinetic_energy) + np.asarray(bond_energy)
    dissipation = work - (stored - stored[:1])
    level = np.maximum.accumulate(np.maximum(np.maximum(np.abs(work), stored), stored[:1]))
    bad = np.flatnonzero(dissipation < -(tolerance * level + np.abs(dw)))
    return work, dissipation, (int(np.asarray(steps)[bad[0]]) if bad.size else None)
