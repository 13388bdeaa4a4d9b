"""The chunk loop every run goes through: single runs (`dynamics.simulate`), batched sweeps
(`studies.sweep.run_batch`) and the hyper-reduced and adaptive runs built on them.

A run is advanced in chunks of jitted `dynamics.run_chunk` scans; between chunks (on the host,
never inside the scan) the records are checked for blow-ups, converted to `Recording`s and shown
to a progress callback. What differs between a single and a batched run (how a chunk is compiled
and called, what is checked after it) is a `ChunkedRun`.
"""
from __future__ import annotations

import time as _time
from typing import Callable, Hashable

import jax
import numpy as np

from .recording import ChunkInfo, Recording, SimulationBlowUp

__all__ = ["ChunkedRun", "ChunkInfo", "Recording", "SimulationBlowUp", "chunk_schedule", "drive"]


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
    `program(n_blocks, block, state) -> (cache key, lower)`: `lower()` compiles a callable
    state -> (state, fields, records) whose outputs have a leading member axis when `batched`.
    `before` may replace the state (and the run's own model) before a chunk, `after` checks the
    chunk's result, `culprit(i, state)` names the first offending coordinate of member i.
    """

    batched = False
    members = 1
    k = 1
    dts: list = []

    def before(self, state):
        return state

    def program(self, n_blocks: int, block: int, state) -> tuple[Hashable, Callable]:
        raise NotImplementedError

    def after(self, state, steps_done: int) -> None:
        return None

    def culprit(self, i: int, state) -> str:
        return ""


def drive(run: ChunkedRun, state, n_steps: int, field_stride: int, *, chunk: int = 200,
          ke_limits=None, on_chunk: Callable[[ChunkInfo], None] | None = None,
          label: Callable[[int], str] | None = None) -> tuple[object, list[Recording], dict]:
    """The chunk loop of every run: `chunk_schedule` chunks of about `chunk` steps, each compiled
    once per shape (compilation timed apart from the run), records converted to `Recording`s, and
    between chunks (never inside the scan): non-finite values or kinetic energy above
    ke_limits[i] (J) stop the run with SimulationBlowUp carrying member i's records before the bad
    step (its message starts with label(i)); `run.after` may raise its own errors; `on_chunk` sees progress.
    Returns the final state, one Recording per member and timings {"wall_time_s", "compile_time_s"}."""
    parts: list[list[Recording]] = [[] for _ in range(run.members)]
    limits = list(ke_limits) if ke_limits is not None else [None] * run.members
    done = 0
    wall = comp = 0.0
    compiled: dict = {}
    for n_blocks, block in chunk_schedule(n_steps, field_stride, chunk):
        state = run.before(state)
        key, lower = run.program(n_blocks, block, state)
        if key not in compiled:
            t0 = _time.perf_counter()
            compiled[key] = lower()
            comp += _time.perf_counter() - t0
        t0 = _time.perf_counter()
        n_first = np.atleast_1d(np.asarray(jax.device_get(state.n)))
        new_state, fields, recs = compiled[key](state)
        recs, fields = jax.device_get((recs, fields))
        wall += _time.perf_counter() - t0
        if not run.batched:
            recs, fields = jax.tree.map(lambda a: np.asarray(a)[None], (recs, fields))
        chunk_parts = []
        for i in range(run.members):
            part = Recording.from_records({key_: np.asarray(v[i]) for key_, v in recs.items()}, fields[i],
                                          int(n_first[i]), run.k, run.dts[i], n_blocks, block)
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
