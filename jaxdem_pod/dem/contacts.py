"""Pair search: bonds at t = 0 and candidate pairs for late (cohesionless, frictional) contacts.

Both use a jax-md cell-list neighbour list. Allocation happens on the host, between chunks, never
inside jit: the list is allocated afresh at the exact size jax-md counts (plus margin), so its
overflow can not go unnoticed and its reallocation loop is never used.

jax-md pitfalls handled here: it silently falls back to an O(N^2) search when the box holds fewer
than three cells per side, so the box passed to it is padded to at least three cells; it casts
some inputs to float32 under x64, so positions are passed as float64 arrays.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import partition, space

from . import slots as sl
from .specimen import Specimen


@functools.lru_cache(maxsize=16)
def _neighbor_fn(box: tuple, cutoff: float):
    """jax-md's neighbour-list functions for one box and cutoff, kept: a new one compiles its
    search afresh (about 1 s even for 4 spheres), a kept one answers in tens of ms."""
    disp, _ = space.free()
    return partition.neighbor_list(disp, jnp.asarray(box, jnp.float64), cutoff, dr_threshold=0.0,
                                   capacity_multiplier=1.25, format=partition.OrderedSparse)


def candidate_pairs(positions, cutoff: float) -> np.ndarray:
    """All pairs (i < j) with centre distance <= cutoff (m), as an int array [P, 2], sorted."""
    x = np.asarray(positions, np.float64)
    if not cutoff > 0:
        raise ValueError(f"cutoff: must be > 0 (got {cutoff})")
    lo = x.min(axis=0) - cutoff
    extent = x.max(axis=0) + cutoff - lo
    # The box rounded up to whole cutoffs, so that the rebuilds of a run reuse one search
    # (`_neighbor_fn`); the padding is empty space, the pairs found are the same.
    box = np.ceil(np.maximum(extent, 3.01 * cutoff) / cutoff) * cutoff
    nbrs = _neighbor_fn(tuple(float(b) for b in box), float(cutoff)).allocate(jnp.asarray(x - lo, jnp.float64))
    if bool(nbrs.did_buffer_overflow):
        raise RuntimeError("neighbour list overflowed at allocation")
    idx = np.asarray(nbrs.idx)
    keep = idx[0] < x.shape[0]
    pairs = np.sort(idx[:, keep].T, axis=1)
    d = np.linalg.norm(x[pairs[:, 1]] - x[pairs[:, 0]], axis=1)
    pairs = pairs[d <= cutoff]
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return np.unique(pairs[order], axis=0)


def bond_pairs(specimen: Specimen, int_radius: float) -> np.ndarray:
    """Pairs bonded at step 0: centre distance <= int_radius (r_i + r_j) (YADE's intRadius)."""
    if not int_radius >= 1.0:
        raise ValueError(f"int_radius: must be >= 1 (got {int_radius})")
    x, r = specimen.positions, specimen.radii
    pairs = candidate_pairs(x, int_radius * 2.0 * float(r.max()))
    d = np.linalg.norm(x[pairs[:, 1]] - x[pairs[:, 0]], axis=1)
    return pairs[d <= int_radius * (r[pairs[:, 0]] + r[pairs[:, 1]])]


def bond_slots(specimen: Specimen, int_radius: float) -> sl.Slots:
    pairs = bond_pairs(specimen, int_radius)
    if pairs.shape[0] == 0:
        raise ValueError("specimen: no bonds were formed; are the spheres too far apart for int_radius?")
    return sl.make_slots(specimen.positions, specimen.radii, pairs[:, 0], pairs[:, 1])


@dataclasses.dataclass(frozen=True)
class ContactCandidates:
    """Host-side bookkeeping of the late-contact slots.

    pairs: [P, 2] candidate pairs (not bonded) within r_i + r_j + skin at the last build;
    capacity: slot array size (>= P); u_at_build: displacements [N, 3] at the last build (m).
    """

    pairs: np.ndarray
    capacity: int
    skin: float
    u_at_build: np.ndarray

    def needs_rebuild(self, u) -> bool:
        """True once some sphere has moved more than half the skin since the last build."""
        moved = np.linalg.norm(np.asarray(u).reshape(-1, 3) - self.u_at_build, axis=1)
        return bool(moved.max(initial=0.0) > 0.5 * self.skin)


def find_candidates(specimen: Specimen, u, bonded: np.ndarray, skin: float,
                    capacity: int | None = None) -> ContactCandidates:
    """Non-bonded pairs whose gap at displacements u is below skin; capacity grows with margin."""
    if not skin > 0:
        raise ValueError(f"skin: must be > 0 (got {skin})")
    u = np.asarray(u, np.float64).reshape(-1, 3)
    x = specimen.positions + u
    r = specimen.radii
    pairs = candidate_pairs(x, 2.0 * float(r.max()) + skin)
    d = np.linalg.norm(x[pairs[:, 1]] - x[pairs[:, 0]], axis=1)
    pairs = pairs[d <= r[pairs[:, 0]] + r[pairs[:, 1]] + skin]
    if bonded.size and pairs.size:
        n = specimen.n_spheres
        is_bonded = np.isin(pairs[:, 0].astype(np.int64) * n + pairs[:, 1], bonded[:, 0].astype(np.int64) * n + bonded[:, 1])
        pairs = pairs[~is_bonded]
    need = pairs.shape[0]
    if capacity is None or capacity < need:
        capacity = max(16, int(np.ceil(1.5 * need)) + 16, capacity or 0)
    return ContactCandidates(pairs=pairs, capacity=int(capacity), skin=float(skin), u_at_build=u.copy())


def candidate_slots(specimen: Specimen, cand: ContactCandidates) -> sl.Slots:
    slots = sl.make_slots(specimen.positions, specimen.radii, cand.pairs[:, 0], cand.pairs[:, 1])
    return sl.pad_slots(slots, cand.capacity)


def carry_history(old: ContactCandidates, old_hist: sl.SlotHistory, new: ContactCandidates,
                  new_slots: sl.Slots) -> sl.SlotHistory:
    """History on the new slots: live contacts keep theirs (matched by pair), the rest start empty.

    A live contact whose pair left the candidate set would be a contact whose spheres moved apart
    by more than the skin within one chunk; that is reported instead of silently dropped.
    """
    hist = sl.empty_history(new_slots)
    active = np.asarray(old_hist.active)[: old.pairs.shape[0]]
    if not active.any():
        return hist
    n = int(max(old.pairs.max(initial=0), new.pairs.max(initial=0))) + 1
    key_old = old.pairs[active, 0].astype(np.int64) * n + old.pairs[active, 1]
    key_new = new.pairs[:, 0].astype(np.int64) * n + new.pairs[:, 1]
    pos = {k: p for p, k in enumerate(key_new)}
    src = np.flatnonzero(active)
    missing = [k for k in key_old if k not in pos]
    if missing:
        raise RuntimeError(f"{len(missing)} live contacts left the candidate list; increase the skin")
    dst = np.array([pos[k] for k in key_old])
    return jax.tree.map(lambda new, old: new.at[dst].set(old[src]), hist, old_hist)
