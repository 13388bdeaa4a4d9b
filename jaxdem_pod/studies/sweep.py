"""Batched runs: one model at a batch of parameters as ONE vmapped, jitted, chunked scan.

A sweep member is a (model, coordinate map, state) triple that differs from the others only in
some leaves: material parameters (any `CpmMaterial` field, e.g. the density of the plate sweep,
experiments.md Application 2), the damping, the DOF masses of a `FullMap`, or the reduced masses
/ basis of a `ReducedMap` (paper Eqs. 20-22). `run_batch` stacks only the leaves that differ,
vmaps `dynamics.run_chunk` over them (all other leaves are broadcast, so bonds, loads and the
recorder stay single copies) and runs it through the one chunk driver of `dynamics.simulate`
(`dem.driver.drive`): a Python loop over jitted chunks, with a NaN / blow-up check and a progress
callback between chunks. The bonds run the law the model carries (the permanent-bond fast path
where the bonds cannot break). The reduced
model is the same scan with another coordinate map, so full-order and reduced sweeps share it.

Late contacts: inside a vmapped scan a `cond` becomes a `select` that evaluates both branches, so
the late-contact candidate list is never rebuilt inside a sweep. Instead, between chunks, every
member's displacement is checked against the candidates' half-skin criterion
(`ContactCandidates.needs_rebuild`), and `LateContactError` is raised if any member would need a
rebuild (then run that member alone with `dynamics.simulate(..., contact_manager=...)`, which
also cuts and redoes a chunk inside which a sphere passed half the skin). Sweep models carry no
`skin_origin`, so their steps record no displacement since the build and cost what they did. The
plate's displacements (1e-5 m) are far below half the skin (1.75e-3 m).

Sharding: the batch axis is laid out over a 1-D `jax.sharding.Mesh` named "batch" with a
`NamedSharding(mesh, P("batch"))` on every stacked leaf (broadcast leaves are replicated,
`P()`); the batch is padded to a multiple of the device count by repeating the last member, and
the padding is dropped from the results. Members never talk to each other, so XLA partitions the
vmapped scan into independent per-device programs with no communication. The code only uses
`jax.devices()`: under multi-GPU (one process, several local devices) it is unchanged, and under
`jax.distributed.initialize()` (one process per host) `jax.devices()` lists the global devices, the
mesh spans all hosts and the same `jit` runs SPMD; only the host-side reads of the results
(`jax.device_get`) would then need `jax.experimental.multihost_utils.process_allgather`, or each
process reads its addressable shards.

k-fold: `kfold_splits` splits any list of parameter values into any number of folds
(leave-one-out by default), the validation of Application 2.

Units: SI throughout (m, s, kg, N, J).
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from ..dem import cpm, driver
from ..dem import dynamics as dy
from ..pytree import replace


class LateContactError(RuntimeError):
    """A sweep member moved more than half the contact skin: its late-contact list would need a
    rebuild, which a vmapped sweep does not do."""


def material_batch(model: dy.Model, **fields: Sequence[float]) -> list[dy.Model]:
    """Copies of `model` whose material differs in the given CpmMaterial fields, one per entry.

    Example: material_batch(model, density=[3600.0, 4000.0]) -> two models (kg/m^3). All field
    sequences must have the same length; the other leaves are shared (the same objects).
    """
    names = {f.name for f in dataclasses.fields(cpm.CpmMaterial) if not f.metadata.get("static")}
    unknown = sorted(set(fields) - names)
    if unknown:
        raise ValueError(f"material_batch: {unknown[0]!r} is not a traced CpmMaterial field ({', '.join(sorted(names))})")
    lengths = {len(v) for v in fields.values()}
    if len(lengths) != 1:
        raise ValueError(f"material_batch: give sequences of one length (got lengths {sorted(lengths)})")
    n = lengths.pop()
    return [replace(model, material=replace(model.material, **{k: float(v[i]) for k, v in fields.items()}))
            for i in range(n)]


def _same(a, b) -> bool:
    if a is b:
        return True
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and bool(np.array_equal(a, b))


def stack_members(trees: Sequence) -> tuple[object, object]:
    """Stack pytrees of one structure along a new leading batch axis, only where they differ.

    Returns (stacked tree, in_axes tree): a leaf equal in every member is kept once with axis None
    (broadcast by vmap, replicated by sharding); the others are stacked with axis 0.
    """
    flat = [jax.tree.flatten(t) for t in trees]
    treedef = flat[0][1]
    if any(d != treedef for _, d in flat):
        raise ValueError("sweep members: models, maps and states must have one tree structure")
    leaves, axes = [], []
    for column in zip(*(f for f, _ in flat)):
        if all(_same(column[0], c) for c in column[1:]):
            leaves.append(column[0])
            axes.append(None)
        else:
            leaves.append(jnp.stack([jnp.asarray(c) for c in column]))
            axes.append(0)
    return jax.tree.unflatten(treedef, leaves), jax.tree.unflatten(treedef, axes)


def _shard(tree, axes, mesh: Mesh | None):
    """Place stacked leaves with P("batch") and broadcast leaves replicated over `mesh`."""
    if mesh is None:
        return tree
    flat, treedef = jax.tree.flatten(tree)
    flat_axes = jax.tree.leaves(axes, is_leaf=lambda x: x is None)
    placed = [jax.device_put(leaf, NamedSharding(mesh, P("batch") if ax == 0 else P()))
              for leaf, ax in zip(flat, flat_axes)]
    return jax.tree.unflatten(treedef, placed)


def batch_mesh(devices=None) -> Mesh:
    """A 1-D mesh named "batch" over `devices` (default: all of jax.devices())."""
    return Mesh(np.asarray(jax.devices() if devices is None else devices), ("batch",))


@functools.lru_cache(maxsize=None)
def _batched_fn(treedefs, axes_key, k: int, n_blocks: int, block: int):
    """jit(vmap(run_chunk)) for one set of in_axes (cached: axes are part of the trace); each
    member also returns its displacement field at the end of the chunk (the late-contact check)."""
    (m_def, c_def, s_def), (m_axes, c_axes, s_axes) = treedefs, axes_key
    m_axes = jax.tree.unflatten(m_def, list(m_axes))
    c_axes = jax.tree.unflatten(c_def, list(c_axes))
    s_axes = jax.tree.unflatten(s_def, list(s_axes))

    def member(model, cmap, recorder, state):
        state, fields, recs = dy.run_chunk(model, cmap, recorder, k, n_blocks, block, state)
        u = jnp.where(model.free, cmap.displacement(state.q), model.loads.displacement(state.n * model.dt))
        return state, fields, recs, u[:3 * model.n_spheres]  # translations (with rotations u is [6N])

    return jax.jit(jax.vmap(member, in_axes=(m_axes, c_axes, None, s_axes)))


def _axes_key(tree, axes) -> tuple:
    """The in_axes leaves (None or 0) as a hashable tuple, one per leaf of `tree` in its leaf
    order (flattened up to the tree's structure: a None field of the tree, such as a reduced map
    without slot tables, is no leaf, while a None axis is)."""
    return tuple(jax.tree.structure(tree).flatten_up_to(axes))


class _Batch(driver.ChunkedRun):
    """The members stacked where they differ, one vmapped chunk for all of them."""

    batched = True

    def __init__(self, models, cmaps, recorder, k, candidates, mesh):
        self.members, self.k, self.recorder = len(models), k, recorder
        self.dts = [float(m.dt) for m in models]
        self.model, m_axes = stack_members(models)
        self.cmap, c_axes = stack_members(cmaps)
        self.model, self.cmap = _shard(self.model, m_axes, mesh), _shard(self.cmap, c_axes, mesh)
        self.mesh, self.candidates = mesh, candidates
        self.defs = tuple(jax.tree.structure(t) for t in (self.model, self.cmap))
        self.axes = (_axes_key(self.model, m_axes), _axes_key(self.cmap, c_axes))
        self.u = None

    def program(self, n_blocks, block, state):
        s_axes = jax.tree.map(lambda _: 0, state)
        fn = _batched_fn(self.defs + (jax.tree.structure(state),), self.axes + (_axes_key(state, s_axes),), self.k,
                         n_blocks, block)
        devices = () if self.mesh is None else tuple(str(d) for d in self.mesh.devices.flat)
        key = ("batch", self.k, n_blocks, block, self.axes, devices,
               driver.signature(self.model, self.cmap, self.recorder, state))
        return key, lambda: fn.lower(self.model, self.cmap, self.recorder, state).compile()

    def call(self, compiled, state):
        state, fields, recs, self.u = compiled(self.model, self.cmap, self.recorder, state)
        return state, fields, recs

    def after(self, state, steps_done):
        u = np.asarray(jax.device_get(self.u))
        for i, cand in enumerate(self.candidates[: self.members]):
            if cand is not None and cand.needs_rebuild(u[i]):
                raise LateContactError(
                    f"sweep member {i}: a sphere moved more than half the contact skin "
                    f"({0.5 * cand.skin:.3e} m) by step {int(np.asarray(state.n)[i])}; a vmapped sweep does not "
                    f"rebuild the late-contact list: run this member alone with dynamics.simulate(..., "
                    f"contact_manager=...) or build the model with a larger skin")

    def culprit(self, i, state):
        return dy.culprit(self.cmap, jax.tree.map(lambda a: a[i], state))


def run_batch(models: Sequence[dy.Model], cmaps: Sequence, states: Sequence[dy.State], n_steps: int,
              recorder: dy.Recorder, *, k: int = 1, chunk: int = 200, ke_limits: Sequence[float | None] | None = None,
              on_chunk: Callable[[dy.ChunkInfo], None] | None = None, candidates=None,
              devices=None) -> tuple[list[dy.State], list[dy.Recording], dict]:
    """Run every member (models[i], cmaps[i], states[i]) for n_steps steps of k * dt as one vmapped scan.

    The chunk loop is `dem.driver.drive`, as for `dynamics.simulate`, so each member's result
    equals its own `simulate` run to round-off. Between chunks: non-finite values or kinetic
    energy above ke_limits[i] (J) raise `dynamics.SimulationBlowUp` naming the member; with
    `candidates` (a `dem.contacts.ContactCandidates`, or one per member) a member that moved more
    than half the skin raises `LateContactError`. `devices`: shard the batch over these devices
    (see the module docstring); None runs on the default device. Returns the final states, the
    recordings and timings {"wall_time_s", "compile_time_s"} of the whole batch.
    """
    n = len(models)
    if not (n == len(cmaps) == len(states)) or n == 0:
        raise ValueError(f"run_batch: need as many models, maps and states, at least one (got {n}, {len(cmaps)}, {len(states)})")
    if n_steps < 1:
        raise ValueError(f"steps: must be >= 1 (got {n_steps})")
    mesh = batch_mesh(devices) if devices is not None else None
    pad = (-n) % (mesh.size if mesh is not None else 1)
    members = list(zip(models, cmaps, states)) + [(models[-1], cmaps[-1], states[-1])] * pad
    cands = list(candidates) if isinstance(candidates, (list, tuple)) else [candidates] * n
    run = _Batch([m for m, _, _ in members], [c for _, c, _ in members], recorder, k, cands, mesh)
    run.members = n  # padding members run but are neither checked nor returned
    # The state is carried through the scan, so every leaf gets a batch axis.
    state = _stack_state([s for _, _, s in members])
    state = _shard(state, jax.tree.map(lambda _: 0, state), mesh)
    limits = list(ke_limits) if ke_limits is not None else [None] * n
    state, recordings, timings = driver.drive(run, state, n_steps, recorder.field_stride, chunk=chunk,
                                              ke_limits=limits, on_chunk=on_chunk,
                                              label=lambda i: f"sweep member {i}: ")
    finals = [jax.tree.map(lambda a, i=i: a[i], state) for i in range(n)]
    return finals, recordings, timings


def _stack_state(states: Sequence[dy.State]) -> dy.State:
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *states)


@dataclasses.dataclass(frozen=True)
class Fold:
    """One k-fold split: indices into the value list (held out, kept) and the values themselves."""

    index: int
    test: tuple[int, ...]
    train: tuple[int, ...]
    test_values: tuple
    train_values: tuple


def kfold_splits(values: Sequence, n_folds: int | None = None) -> list[Fold]:
    """Split `values` into n_folds contiguous folds (default len(values): leave one out).

    Fold i holds out the i-th block of about len(values) / n_folds values (the first
    len % n_folds folds get one more) and keeps the rest, in order; every value is held out once.
    """
    values = list(values)
    n = len(values)
    n_folds = n if n_folds is None else int(n_folds)
    if not 2 <= n_folds <= n:
        raise ValueError(f"n_folds: must be in 2..{n} for {n} values (got {n_folds})")
    sizes = [n // n_folds + (1 if i < n % n_folds else 0) for i in range(n_folds)]
    folds, start = [], 0
    for i, size in enumerate(sizes):
        test = tuple(range(start, start + size))
        train = tuple(j for j in range(n) if j not in test)
        folds.append(Fold(index=i, test=test, train=train, test_values=tuple(values[j] for j in test),
                          train_values=tuple(values[j] for j in train)))
        start += size
    return folds
