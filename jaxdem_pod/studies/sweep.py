"""Batched runs: one model at a batch of parameters as ONE vmapped, jitted, chunked scan.

A sweep member is a (model, coordinate map, state) triple that differs from the others only in
some leaves: material parameters (any `CpmMaterial` field, e.g. the density of the plate sweep,
experiments.md Application 2), the damping, the DOF masses of a `FullMap`, or the reduced masses
/ basis of a `ReducedMap` (paper Eqs. 20-22). `run_batch` stacks only the leaves that differ,
vmaps `dynamics._run_blocks` over them (all other leaves are broadcast, so bonds, loads and the
recorder stay single copies) and runs the same chunk schedule as `dynamics.simulate`: a Python loop
over jitted chunks, with a NaN / blow-up check and a progress callback between chunks. The reduced
model is the same scan with another coordinate map, so full-order and reduced sweeps share it.

Late contacts: inside a vmapped scan a `cond` becomes a `select` that evaluates both branches, so
the late-contact candidate list is never rebuilt inside a sweep. Instead, between chunks, every
member's displacement is checked against the candidates' half-skin criterion
(`ContactCandidates.needs_rebuild`), and `LateContactError` is raised if any member would need a
rebuild (then run that member alone with `dynamics.simulate(..., contact_manager=...)`). The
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
import time as _time
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from ..dem import dynamics as dy
from ..dem import cpm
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
    """jit(vmap(_run_blocks)) for one set of in_axes (cached: axes are part of the trace)."""
    (m_def, c_def, s_def), (m_axes, c_axes, s_axes) = treedefs, axes_key
    m_axes = jax.tree.unflatten(m_def, list(m_axes))
    c_axes = jax.tree.unflatten(c_def, list(c_axes))
    s_axes = jax.tree.unflatten(s_def, list(s_axes))

    def member(model, cmap, recorder, state):
        state, fields, recs = dy._run_blocks(model, cmap, recorder, k, n_blocks, block, state)
        u = jnp.where(model.free, cmap.displacement(state.q), model.loads.displacement(state.n * model.dt))
        return state, fields, recs, u

    return jax.jit(jax.vmap(member, in_axes=(m_axes, c_axes, None, s_axes)))


def _axes_key(axes) -> tuple:
    """The in_axes leaves (None or 0) as a hashable tuple, in the tree's leaf order."""
    return tuple(jax.tree.leaves(axes, is_leaf=lambda x: x is None))


@dataclasses.dataclass
class BatchChunkInfo:
    """Passed to the per-chunk callback: steps done of each member's run, wall and compile time (s)."""

    done: int
    total: int
    wall_time: float
    compile_time: float


def run_batch(models: Sequence[dy.Model], cmaps: Sequence, states: Sequence[dy.State], n_steps: int,
              recorder: dy.Recorder, *, k: int = 1, chunk: int = 200, ke_limits: Sequence[float | None] | None = None,
              on_chunk: Callable[[BatchChunkInfo], None] | None = None, candidates=None,
              devices=None) -> tuple[list[dy.State], list[dy.Recording], dict]:
    """Run every member (models[i], cmaps[i], states[i]) for n_steps steps of k * dt as one vmapped scan.

    The chunk schedule, records and field schedule are those of `dynamics.simulate` (fields every
    recorder.field_stride steps), so each member's result equals its own `simulate` run to
    round-off. Between chunks: non-finite values or kinetic energy above ke_limits[i] (J) raise
    `dynamics.SimulationBlowUp` naming the member; with `candidates` (a
    `dem.contacts.ContactCandidates`, or one per member) a member that moved more than half the
    skin raises `LateContactError`. `devices`: shard the batch over these devices (see the module
    docstring); None runs on the default device. Returns the final states, the recordings and
    timings {"wall_time_s", "compile_time_s"} of the whole batch.
    """
    n = len(models)
    if not (n == len(cmaps) == len(states)) or n == 0:
        raise ValueError(f"run_batch: need as many models, maps and states, at least one (got {n}, {len(cmaps)}, {len(states)})")
    if n_steps < 1:
        raise ValueError(f"steps: must be >= 1 (got {n_steps})")
    mesh = batch_mesh(devices) if devices is not None else None
    pad = (-n) % (mesh.size if mesh is not None else 1)
    members = [(m, c, s) for m, c, s in zip(models, cmaps, states)] + [(models[-1], cmaps[-1], states[-1])] * pad
    model, m_axes = stack_members([m for m, _, _ in members])
    cmap, c_axes = stack_members([c for _, c, _ in members])
    # The state is carried through the scan, so every leaf gets a batch axis.
    state = _stack_state([s for _, _, s in members])
    s_axes = jax.tree.map(lambda _: 0, state)
    model, cmap, state = _shard(model, m_axes, mesh), _shard(cmap, c_axes, mesh), _shard(state, s_axes, mesh)
    m_def, c_def, s_def = (jax.tree.structure(t) for t in (model, cmap, state))
    m_key, c_key, s_key = (_axes_key(a) for a in (m_axes, c_axes, s_axes))
    dt = [float(m.dt) for m in models]
    ke_limits = list(ke_limits) if ke_limits is not None else [None] * n
    cands = candidates if isinstance(candidates, (list, tuple)) else [candidates] * n

    parts: list[list[dy.Recording]] = [[] for _ in range(n)]
    done = 0
    wall = comp = 0.0
    compiled: dict = {}
    for n_blocks, block in dy.chunk_schedule(n_steps, recorder.field_stride, chunk):
        if (n_blocks, block) not in compiled:
            t0 = _time.perf_counter()
            fn = _batched_fn((m_def, c_def, s_def), (m_key, c_key, s_key), k, n_blocks, block)
            compiled[(n_blocks, block)] = fn.lower(model, cmap, recorder, state).compile()
            comp += _time.perf_counter() - t0
        t0 = _time.perf_counter()
        n_first = np.asarray(jax.device_get(state.n))
        new_state, fields, recs, u = compiled[(n_blocks, block)](model, cmap, recorder, state)
        recs, fields, u = jax.device_get((recs, fields, u))
        wall += _time.perf_counter() - t0
        m = n_blocks * block
        for i in range(n):
            steps = int(n_first[i]) + k * np.arange(m)
            rec_i = {key: np.asarray(val[i]) for key, val in recs.items()}
            bad = dy._first_bad_step(rec_i, steps, ke_limits[i])
            if bad is not None:
                raise dy.SimulationBlowUp(
                    f"sweep member {i}: simulation blew up at step {bad} (t = {bad * dt[i]:.6e} s): non-finite "
                    f"values or kinetic energy above {ke_limits[i]} J",
                    bad, bad * dt[i], dy.Recording.concatenate(parts[i]) if parts[i] else None)
            if cands[i] is not None and cands[i].needs_rebuild(u[i]):
                raise LateContactError(
                    f"sweep member {i}: a sphere moved more than half the contact skin "
                    f"({0.5 * cands[i].skin:.3e} m) by step {steps[-1] + k}; a vmapped sweep does not rebuild the "
                    f"late-contact list: run this member alone with dynamics.simulate(..., contact_manager=...) "
                    f"or build the model with a larger skin")
            parts[i].append(dy.Recording.from_records(rec_i, fields[i], int(n_first[i]), k, dt[i], n_blocks, block))
        state = new_state
        done += m
        if on_chunk is not None:
            on_chunk(BatchChunkInfo(done=done, total=n_steps, wall_time=wall, compile_time=comp))
    finals = [jax.tree.map(lambda a, i=i: a[i], state) for i in range(n)]
    return finals, [dy.Recording.concatenate(p) for p in parts], {"wall_time_s": wall, "compile_time_s": comp}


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
