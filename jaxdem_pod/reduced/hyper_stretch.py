"""Hyper-reduced stretches of an adaptive run: after each mode update the reduced model runs on a
sampled sub-assembly of slots (ECSW, `reduced.hyper`), retrained incrementally.

- Training: the slot forces of the full-order snapshot stretch (recorded every step) on the new
  basis, g_e(t) = (Phi_i - Phi_j)^T F_e(t) at `frames` evenly spaced steps (no replay); with
  rotations the slots' torques too (recorded with the forces, `contributions_from_forces`).
- Exact slots (weight 1): every bond of a prescribed sphere (so reactions, the uniaxial stress, are
  the full model's), every live late contact, and every bond in the damage zone: its damage history
  kappa grew during the snapshot stretch or in the last catch-up, or its normal strain is within
  `zone` of max(kappa, eps0) (it is about to damage). The ECSW fit (`hyper.fit_weights`) covers
  the rest, warm-started from the previous update's set.
- The sub-model is padded to fixed capacities (grown by `margin` when outgrown), so every stretch
  of a run reuses one compiled program.
- Histories: sampled slots carry the full law's history through the stretch. The others are frozen
  and, at the switch back to full order, brought to the end state by one law evaluation over the
  whole stretch (w = w_end, dt dv = w_end - w_start, and with rotations the spin terms from the
  change of r theta; `_catch_up`, whose accuracy it states); a slot whose damage grows in that
  catch-up was in the damage zone unseen and is exact from the next update on.

Units: SI (m, N); steps count the model's base dt.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..dem import cpm
from ..dem import dynamics as dy
from ..dem import slots as sl
from . import hyper
from .rom import ReducedMap


def slot_pairs(model: dy.Model) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) of every slot, bonds then contacts (the order of `Recording.slot_forces`)."""
    return (np.concatenate([np.asarray(model.bonds.i), np.asarray(model.contacts.i)]),
            np.concatenate([np.asarray(model.bonds.j), np.asarray(model.contacts.j)]))


def contributions_from_forces(model: dy.Model, basis, slot_forces, frames: int) -> np.ndarray:
    """g_e(t) = (Phi_i - Phi_j)^T F_e(t) [T, S, m] (N) of recorded slot forces [n, S, 3] at `frames`
    evenly spaced steps (the ECSW training set of a stretch). With rotations (slot rows [n, S, 9]:
    F, T_i / r_i, T_j / r_j; basis [6N, m]) the torques add R_i^T T_i / r_i + R_j^T T_j / r_j, R
    the rotation rows of the basis (`hyper.slot_contributions`)."""
    forces = np.asarray(slot_forces)
    pick = np.unique(np.linspace(0, forces.shape[0] - 1, min(frames, forces.shape[0])).round().astype(int))
    i, j = slot_pairs(model)
    n = model.n_spheres
    phi = np.asarray(basis).reshape(-1, 3, np.shape(basis)[1])  # [N or 2N, 3, m]: translations, then rotations
    # The ends' rows of each slot: F acts on u_i - u_j, T_i / r_i on r theta_i, T_j / r_j on r theta_j.
    d = phi[i] - phi[j] if not model.rotations else np.concatenate([phi[i] - phi[j], phi[n + i], phi[n + j]], axis=1)
    return np.einsum("tsk,skm->tsm", forces[pick], d, optimize=True)


def _omega(model: dy.Model, hist: sl.SlotHistory) -> np.ndarray:
    const = dy.contact_constants(model)
    omega = cpm.damage(hist.kappa, const, model.material.dam_law, model.material.never_damage)
    return np.asarray(jnp.where(hist.cohesive, omega, 1.0))


def _normal_strain(model: dy.Model, u) -> np.ndarray:
    """(d - L0) / L0 of every bond at displacements u [3N] (host side, bonds made at step 0)."""
    u3 = np.asarray(u).reshape(-1, 3)
    sep0 = np.asarray(sl.stack3(model.bonds.sep0))
    i, j = np.asarray(model.bonds.i), np.asarray(model.bonds.j)
    l0 = np.linalg.norm(sep0, axis=1)
    return (np.linalg.norm(sep0 + u3[j] - u3[i], axis=1) - l0) / l0


@dataclasses.dataclass
class Stretch:
    """The sub-model of one hyper-reduced stretch and what leaving it needs."""

    sub: hyper.SubModel
    frozen: dy.State  # the reduced state at the switch, full slot histories
    u_start: np.ndarray  # displacement field at the switch [3N] (m)
    frozen_damage: tuple[float, float, float]  # (sum, max) of omega over unsampled bonds, their live contacts


class HyperStretches:
    """Hyper-reduction of the reduced stretches of one adaptive run (see the module docstring).

    tolerance: ECSW tolerance of the fit; frames: training frames per snapshot stretch; zone:
    fraction of max(kappa, eps0) above which a bond's normal strain makes it exact; keep_spheres:
    spheres the sub-model must contain (probes)."""

    def __init__(self, model: dy.Model, tolerance: float = 1e-2, *, frames: int = 20, zone: float = 0.8,
                 keep_spheres=(), margin: float = 1.3):
        self.model, self.tolerance, self.frames, self.zone = model, float(tolerance), int(frames), float(zone)
        self.keep_spheres = np.asarray(keep_spheres, np.int64)
        self.sampling: hyper.Sampling | None = None
        self.capacity = hyper.Capacity(margin)
        self.pending = np.zeros(model.bonds.size, bool)  # bonds whose damage grew unseen
        i, j = np.asarray(model.bonds.i), np.asarray(model.bonds.j)
        fixed = ~np.asarray(model.free).reshape(-1, 3).all(axis=1)
        self.boundary = fixed[i] | fixed[j]
        self.history: list[dict] = []

    def exact(self, start: dy.State, switch: dy.State, u_switch) -> np.ndarray:
        """Indices (bonds ++ contacts) of the slots kept exact with weight 1 at this update."""
        m = self.model
        kappa0, kappa1 = np.asarray(start.bonds.kappa), np.asarray(switch.bonds.kappa)
        eps0 = float(np.asarray(dy.contact_constants(m).eps0))
        near = _normal_strain(m, u_switch) >= self.zone * np.maximum(kappa1, eps0)
        bonds = self.boundary | (kappa1 > kappa0) | near | self.pending
        contacts = np.asarray(switch.contacts.active)
        return np.concatenate([np.flatnonzero(bonds), m.bonds.size + np.flatnonzero(contacts)])

    def enter(self, rmap: ReducedMap, snapshots: dy.Recording, start: dy.State, reduced: dy.State,
              u_switch) -> Stretch:
        """The sub-model for the stretch that begins at `reduced` (the reduced state at the switch,
        in rmap), trained on the snapshot stretch's slot forces; `start` is the full state where
        that snapshot stretch began."""
        g = contributions_from_forces(self.model, rmap.basis, snapshots.slot_forces, self.frames)
        exact = self.exact(start, reduced, u_switch)
        rest = np.setdiff1d(np.arange(g.shape[1]), exact)
        t, _, m = g.shape
        # The exact slots carry weight 1, so the fit targets the sum over the others alone.
        a = np.ascontiguousarray(np.transpose(g[:, rest], (0, 2, 1)).reshape(t * m, rest.size))
        warm = () if self.sampling is None else np.flatnonzero(np.isin(rest, self.sampling.slots))
        w, residual = hyper.sparse_nnls(a, a.sum(axis=1), self.tolerance, start=warm)
        picked = np.flatnonzero(w > 0)
        slots = np.concatenate([exact, rest[picked]])
        order = np.argsort(slots)
        weights = np.concatenate([np.ones(exact.size), w[picked]])[order]
        self.sampling = hyper.Sampling(slots=slots[order], weights=weights, tolerance=self.tolerance,
                                       residual=residual, n_slots=g.shape[1])
        sub = self._sub_model(rmap)
        kept_b = np.zeros(self.model.bonds.size, bool)
        kept_b[sub.bonds_kept] = True
        omega = _omega(self.model, reduced.bonds)[~kept_b]
        live = np.asarray(reduced.contacts.active).copy()
        live[sub.contacts_kept] = False
        self.history.append({"step": int(reduced.n), "exact": int(exact.size), "sampled": int(picked.size),
                             "residual": residual})
        return Stretch(sub=sub, frozen=reduced, u_start=np.asarray(u_switch),
                       frozen_damage=(float(omega.sum()), float(omega.max(initial=0.0)), float(live.sum())))

    def _sub_model(self, rmap: ReducedMap) -> hyper.SubModel:
        return self.capacity.fit(self.model, rmap, self.sampling, self.keep_spheres)

    def damage_rows(self, stretch: Stretch, rows) -> np.ndarray:
        """The recorder's damage rows [n, 3] of a stretch (mean and max over the sub-model's bond
        slots, its live contacts) as the whole model's: unsampled bonds at their frozen damage."""
        rows = np.asarray(rows)
        cap = stretch.sub.model.bonds.size
        total, frozen_max, frozen_live = stretch.frozen_damage
        mean = (rows[:, 0] * cap + total) / self.model.bonds.size
        return np.stack([mean, np.maximum(rows[:, 1], frozen_max), rows[:, 2] + frozen_live], axis=1)

    def leave(self, stretch: Stretch, rmap: ReducedMap, sub_state: dy.State) -> dy.State:
        """The reduced state of the full model at the end of the stretch: the sampled slots'
        histories from the sub-model, the others caught up over the whole stretch."""
        m = self.model
        state = dataclasses.replace(stretch.frozen, q=sub_state.q, qdot=sub_state.qdot, n=sub_state.n)
        u_end, _, _ = dy.force_inputs(m, rmap, state)
        caught = _catch_up(m, stretch.frozen, stretch.u_start, u_end, sub_state.n)
        grew = np.asarray(caught.bonds.kappa) > np.asarray(stretch.frozen.bonds.kappa)
        grew[stretch.sub.bonds_kept] = False
        self.pending = grew
        return stretch.sub.merge(caught, sub_state)


@jax.jit
def _catch_up(model: dy.Model, frozen: dy.State, u_start, u_end, step) -> dy.State:
    """Every slot's history advanced from u_start to u_end ([3N], or [6N] with rotations: u, then
    r theta) by one law evaluation: w = w_end and dt dv = w_end - w_start (dt = 1 s, dv the change
    of w), i.e. the whole stretch as one step; with rotations the spin terms likewise carry the
    change of r theta over the stretch. Over 200 steps of the test block the caught-up shear
    strain of the elastic bonds is off by 4 % of its change (10 % with rotations), and catching
    up along the stretch's 20 field frames instead changes that by < 0.1 %: the remainder is not
    the path between frames."""
    n = model.n_spheres
    const = dy.contact_constants(model)
    u_start, u_end = jnp.asarray(u_start), jnp.asarray(u_end)
    u0, u1 = u_start[: 3 * n].reshape(n, 3), u_end[: 3 * n].reshape(n, 3)
    turn = (u_end[3 * n:] - u_start[3 * n:]).reshape(n, 3) if model.rotations else None

    def advance(law, slots, hist):
        w1 = u1[slots.j] - u1[slots.i]
        dw = w1 - (u0[slots.j] - u0[slots.i])
        spin = None if turn is None else sl.SlotSpin(spin_i=sl.split3(turn[slots.i]), spin_j=sl.split3(turn[slots.j]),
                                                     inv_r_i=1.0 / model.radii[slots.i],
                                                     inv_r_j=1.0 / model.radii[slots.j])
        return law(const, model.law, model.material, slots, hist, sl.split3(w1), sl.split3(dw), 1.0, step,
                   spin=spin)[1]

    general = dataclasses.replace(model.bond_law, permanent=False)
    return dataclasses.replace(frozen, bonds=advance(model.bond_law, model.bonds, frozen.bonds),
                               contacts=advance(general, model.contacts, frozen.contacts))
