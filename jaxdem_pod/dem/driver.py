"""The chunk loop every run goes through: single runs (`dynamics.simulate`), batched sweeps
(`studies.sweep.run_batch`) and the hyper-reduced and adaptive runs built on them.

A run is advanced in chunks of jitted `dynamics.run_chunk` scans; between chunks (on the host,
never inside the scan) the records are checked for blow-ups, converted to `Recording`s and shown
to a progress callback. What differs between a single and a batched run (how a chunk is compiled
and called, what is checked after it) is a `ChunkedRun`.
"""
from __future__ import annotations

import collections
import time as _time
from typing import Callable, Hashable

import jax
import numpy as np

from .recording import ChunkInfo, Recording, SimulationBlowUp

__all__ = ["ChunkedRun", "ChunkInfo", "Recording", "SimulationBlowUp", "chunk_schedule", "drive", "signature"]

# Compiled chunk programs, shared by every run of a process: the stretches of an adaptive run, the
# cases of an experiment and the tests reuse one program per shape instead of compiling per call.
_COMPILED: collections.OrderedDict = collections.OrderedDict()
_COMPILED_MAX = 64


def signature(*trees) -> tuple:
    """What a compiled program depends on besides values: tree structures (static fields
    included), leaf shapes and dtypes."""
    leaves, treedef = jax.tree.flatten(trees)
    return treedef, tuple((np.shape(x), np.dtype(getattr(x, "dtype", None) or np.result_type(x)).str) for x in leaves)


def chunk_schedule(n_steps: int, field_stride: int, chunk: int):
    """(n_blocks, block) of each chunk covering n_steps: chunks of about `chunk` steps made of
    blocks of field_stride steps (one field frame per block), then the remainder."""
    if n_steps < 1:
        raise ValueError(f"steps: must be >= 1 (got {n_steps})")
    per_chunk = max(1, chunk // field_stride) * field_stride
    done = 0
    while done < n_steps:
        left = n_steps - done
        if left >= per_chunk:
            n_blocks, block = per_chunk // field_stride, field_stride
        elif left >= field_stride:
            n_blocks, block = left // field_stride, field_stride
        else:
            n_blocks, block = 1, left
        done += n_blocks * block
        yield n_blocks, block


class ChunkedRun:
    """How one run, or a batch of runs advanced together, takes a chunk: what `drive` needs.

    Subclasses give `members`, the per-member time step `dts` (s) and step multiple `k`, and
    `program(n_blocks, block, state) -> (cache key, lower)`: `lower()` compiles the chunk, and
    `call(compiled, state) -> (state, fields, records)` runs it on this run's data (outputs with a
    leading member axis when `batched`); the key identifies the compiled program among all runs
    of the process (`signature`), so it must not depend on the run's values.
    `before(state, rebuild)` may replace the state (and the run's own model) before a chunk
    (rebuild: the late-contact candidates must be rebuilt there), `cut(recs)` says at which step
    of a chunk's host-side records its result stops being valid (None: all valid), `after` checks
    the chunk's result, `culprit(i, state)` names the first offending coordinate of member i.
    """

    batched = False
    members = 1
    k = 1
    dts: list = []

    def before(self, state, rebuild: bool = False):
        return state

    def cut(self, recs) -> int | None:
        return None

    def program(self, n_blocks: int, block: int, state) -> tuple[Hashable, Callable]:
        raise NotImplementedError

    def call(self, compiled, state):
        raise NotImplementedError

    def after(self, state, steps_done: int) -> None:
        return None

    def culprit(self, i: int, state) -> str:
        return ""


def _redo(n_blocks: int, block: int, rebuilt: bool, drop: bool, cut: int, steps_left: int, field_stride: int):
    """The pieces (n_blocks, block, rebuild first, drop the first field frame) that replace a piece
    valid only before its step `cut` (>= 1), and the chunk length from then on (None: unchanged).

    Whole blocks before the cut are rerun as they were, then everything left is run in pieces of
    that many blocks, each from a rebuild (the spheres move fast: waiting for half the skin would
    cut every piece again). A cut in the first block reruns the piece from a
    rebuild, and if it already started from one, splits the block at the cut (the second part
    starts mid-block, so its field frame is dropped to keep the frames on the block grid)."""
    if cut >= block:
        b = cut // block
        rest = [(nb, bl, True, False) for nb, bl in chunk_schedule(steps_left - b * block, field_stride, b * block)]
        return [(b, block, rebuilt, drop)] + rest, b * block
    if not rebuilt:
        return [(n_blocks, block, True, drop)], None
    rest = [(n_blocks - 1, block, False, False)] if n_blocks > 1 else []
    return [(1, cut, True, drop), (1, block - cut, True, True)] + rest, None


def drive(run: ChunkedRun, state, n_steps: int, field_stride: int, *, chunk: int = 200,
          ke_limits=None, on_chunk: Callable[[ChunkInfo], None] | None = None,
          label: Callable[[int], str] | None = None) -> tuple[object, list[Recording], dict]:
    """The chunk loop of every run: `chunk_schedule` chunks of about `chunk` steps, each compiled
    once per program key in the process (compilation timed apart from the run; a program compiled
    by an earlier run costs nothing), records converted to `Recording`s, and
    between chunks (never inside the scan): non-finite values or kinetic energy above
    ke_limits[i] (J) stop the run with SimulationBlowUp carrying member i's records before the bad
    step (its message starts with label(i)); `run.after` may raise its own errors; `on_chunk` sees progress.
    A chunk that `run.cut` finds valid only up to some step (a sphere passed half the late-contact
    skin) is discarded and redone from its starting state in smaller pieces (`_redo`), each
    started from a candidate rebuild where needed; without cuts the schedule is `chunk_schedule`'s.
    Returns the final state, one Recording per member and timings {"wall_time_s", "compile_time_s"}."""
    parts: list[list[Recording]] = [[] for _ in range(run.members)]
    limits = list(ke_limits) if ke_limits is not None else [None] * run.members
    done = 0
    wall = comp = 0.0
    pending = collections.deque((nb, bl, False, False) for nb, bl in chunk_schedule(n_steps, field_stride, chunk))
    while pending:
        n_blocks, block, rebuild, drop = pending.popleft()
        state = run.before(state, rebuild)
        key, lower = run.program(n_blocks, block, state)
        if key in _COMPILED:
            _COMPILED.move_to_end(key)
        else:
            t0 = _time.perf_counter()
            _COMPILED[key] = lower()
            comp += _time.perf_counter() - t0
            if len(_COMPILED) > _COMPILED_MAX:
                _COMPILED.popitem(last=False)
        t0 = _time.perf_counter()
        n_first = np.atleast_1d(np.asarray(jax.device_get(state.n)))
        new_state, fields, recs = run.call(_COMPILED[key], state)
        recs, fields = jax.device_get((recs, fields))
        wall += _time.perf_counter() - t0
        cut = run.cut(recs)
        if cut is not None:
            pieces, shorter = _redo(n_blocks, block, rebuild, drop, cut, n_steps - done, field_stride)
            if shorter is not None:
                pending.clear()
            pending.extendleft(reversed(pieces))
            continue
        if not run.batched:
            recs, fields = jax.tree.map(lambda a: np.asarray(a)[None], (recs, fields))
        chunk_parts = []
        for i in range(run.members):
            part = Recording.from_records({key_: np.asarray(v[i]) for key_, v in recs.items()}, fields[i],
                                          int(n_first[i]), run.k, run.dts[i], n_blocks, block)
            if drop:
                part = part.without_first_frame()
            bad = part.first_bad_step(limits[i])
            if bad is not None:
                who = run.culprit(i, new_state)
                raise SimulationBlowUp(
                    f"{label(i) if label else ''}simulation blew up at step {bad} (t = {bad * run.dts[i]:.6e} s): non-finite values "
                    f"or kinetic energy above {limits[i]} J; first offending {who}",
                    bad, bad * run.dts[i], Recording.concatenate(parts[i] + [part.before(bad)]), who)
            chunk_parts.append(part)
        done += n_blocks * block
        run.after(new_state, done)
        state = new_state
        for p, part in zip(parts, chunk_parts):
            p.append(part)
        if on_chunk is not None:
            on_chunk(ChunkInfo(done=done, total=n_steps, state=state, recordings=chunk_parts, wall_time=wall,
                               compile_time=comp))
    return state, [Recording.concatenate(p) for p in parts], {"wall_time_s": wall, "compile_time_s": comp}
