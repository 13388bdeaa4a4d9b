"""The experiment runner: cases, progress, checkpoints and resume around the engine's runs.

Each experiment's runner module (named by its schema: `beam`, `plate`, `uniaxial`,
`calibration`) has `case_names(config)` and `run(ctx)`; `run` asks the context for its cases
(`Context.case`, `Context.cases`: read when stored, computed when wanted or needed by another
case, written when wanted) and for simulations (`Context.simulate`, `Context.run_batch`: progress,
the kinetic-energy guard and checkpoints every `run.checkpoint_every` chunks). The context owns
the results file.
"""
from __future__ import annotations

import dataclasses
import importlib
import sys
import time as _time
from pathlib import Path
from typing import Callable, Sequence

import jax
import numpy as np
from tqdm import tqdm

from ..dem import dynamics as dy
from ..dem import specimen as sp
from ..studies import sweep
from . import io
from .errors import ExperimentBlewUp
from .schema import ExperimentConfig


def state_fields(result: io.CaseResult) -> np.ndarray:
    """[F, 3N] (or [F, 6N] with rotations: u, then r theta; m) of a results case: the generalised
    DOFs its recording had, for snapshots (`case_result` keeps the rotations in extra)."""
    fields = np.asarray(result.fields).reshape(len(result.fields), -1)
    rot = result.extra.get("rotation_fields")
    return fields if rot is None else np.concatenate([fields, np.asarray(rot).reshape(len(rot), -1)], axis=1)


def case_result(rec: dy.Recording, timings: dict, *, probe: int = 0, stress=None, strain=None,
                modes=None, pod_values=None, dt=None, extra=None, units=None, attrs=None,
                error_estimate=None) -> io.CaseResult:
    """A results-file case from a recording (probe `probe` of the recorder's probes)."""
    n_frames = rec.fields.shape[0]
    extra, units = dict(extra or {}), dict(units or {})
    fields = rec.fields
    if rec.probe_angular_velocity is not None:
        # With rotations the fields are [u; r theta]: the displacements stay `fields`.
        half = fields.shape[1] // 2
        fields, extra["rotation_fields"] = fields[:, :half], fields[:, half:].reshape(n_frames, -1, 3)
        extra["probe_angular_velocity"] = rec.probe_angular_velocity[:, probe]
        extra["rotational_kinetic_energy"] = rec.rotational_kinetic_energy
        units.update({"extra/rotation_fields": "m (radius times rotation angle)",
                      "extra/probe_angular_velocity": "rad/s", "extra/rotational_kinetic_energy": "J"})
    if rec.sphere_damage is not None:
        extra["damage_fields"] = rec.sphere_damage
        units["extra/damage_fields"] = "1"
    attrs = dict(attrs or {})
    balance = rec.energy_balance()
    if balance is not None:
        # Energy created by the law (YADE's CPM at large slip, docs/rotations.md 7): flagged, not fixed.
        extra["external_work"], extra["dissipation"], bad = balance
        units.update({"extra/external_work": "J", "extra/dissipation": "J"})
        attrs["energy_balance_violation_step"] = -1 if bad is None else bad
    return io.CaseResult(
        time=rec.time, probe_displacement=rec.probe_displacement[:, probe],
        probe_velocity=rec.probe_velocity[:, probe], probe_acceleration=rec.probe_acceleration[:, probe],
        kinetic_energy=rec.kinetic_energy, fields=fields.reshape(n_frames, -1, 3),
        field_steps=rec.field_steps, stress=stress, strain=strain, modes=modes, pod_values=pod_values,
        dt=dt, error_estimate=error_estimate, extra=extra, units=units, attrs=attrs,
        wall_time_s=float(timings.get("wall_time_s", 0.0)), compile_time_s=float(timings.get("compile_time_s", 0.0)),
    )


def _recording_arrays(rec: dy.Recording) -> dict:
    return {f.name: getattr(rec, f.name) for f in dataclasses.fields(dy.Recording) if getattr(rec, f.name) is not None}


def _recording_from(arrays: dict) -> dy.Recording:
    return dy.Recording(**{f.name: arrays.get(f.name) for f in dataclasses.fields(dy.Recording)})


class Context:
    """One run of one experiment: results writer, case selection, progress and checkpoints."""

    def __init__(self, config: ExperimentConfig, out_dir: Path, only, cases, *, vtk=False, resume=False,
                 progress=True):
        self.config = config
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.case_names = list(cases)
        if only:
            unknown = [c for c in only if not any(c == k or k.startswith(c + "/") for k in self.case_names)]
            if unknown:
                raise ValueError(f"--only: unknown case {unknown[0]!r}; this experiment has: "
                                 f"{', '.join(self.case_names)}")
        self.only = tuple(only) if only else None
        self.vtk = vtk or config.output.vtk
        self.progress = progress
        self.path = self.out_dir / f"{config.name}.h5"
        self.writer = io.ResultsWriter(self.path, config.toml_text, config.experiment, resume=resume)
        self._specimen = None

    # -- the case lifecycle

    def wanted(self, case: str) -> bool:
        return self.only is None or any(case == c or case.startswith(c + "/") for c in self.only)

    def wanted_any(self, cases: Sequence[str]) -> bool:
        return any(self.wanted(c) for c in cases)

    def done(self, case: str) -> bool:
        return self.writer.has_case(case)

    def pending(self, case: str) -> bool:
        """Wanted and not stored yet: this invocation computes it."""
        return self.wanted(case) and not self.done(case)

    def case(self, name: str, compute: Callable[[], io.CaseResult], *, needed: bool = False) -> io.CaseResult | None:
        """Case ``name``: read when stored; else computed when wanted or ``needed`` (by another
        case), and written when wanted. None when it is neither stored nor asked for."""
        return self.cases([name], lambda: [compute()], needed=needed).get(name)

    def cases(self, names: Sequence[str], compute: Callable[[], Sequence[io.CaseResult]], *,
              needed: bool = False) -> dict[str, io.CaseResult]:
        """Cases computed together (one vmapped batch), ``compute()`` giving one result per name:
        read when all are stored; else computed when one is wanted or ``needed``, and the wanted
        ones not stored yet written. {} when neither."""
        names = list(names)
        if all(self.done(n) for n in names):
            return {n: self.read(n) for n in names}
        if not (needed or self.wanted_any(names)):
            return {}
        results = dict(zip(names, compute(), strict=True))
        for n, result in results.items():
            if self.pending(n):
                self.write(n, result)
        return results

    def write(self, case: str, result: io.CaseResult) -> None:
        """Store a finished case (and, with --vtk, its fields as a ParaView series in DIR/vtk/); warn
        on stderr when its energy balance is violated (`dem.energy`)."""
        self.warn_energy(case, result)
        self.writer.write_case(case, result)
        io.delete_checkpoint(self.writer, case)
        if self.vtk:
            from . import vtk
            if self._specimen is None:
                self._specimen = sp.load_packing(self.config.specimen.path)
            stem = case.replace("/", "_")
            vtk.write_vtk_series(self.out_dir / "vtk" / f"{self.config.name}_{stem}", stem, self._specimen.positions,
                                 self._specimen.radii, result.fields, result.field_steps * self.config.time.dt,
                                 point_data=vtk.case_point_data(result.extra, self._specimen.radii))

    @staticmethod
    def warn_energy(case: str, result: io.CaseResult) -> None:
        """One line on stderr when the case's stored energy exceeds the work of its loads."""
        bad = int(result.attrs.get("energy_balance_violation_step", -1))
        if bad >= 0:
            print(f"warning: {case}: the stored energy (kinetic + bond) exceeds the work of the loads from step "
                  f"{bad} on: energy created by the contact law, results after it are not physical "
                  f"(docs/rotations.md sections 7, 9.6)", file=sys.stderr, flush=True)

    def read(self, case: str) -> io.CaseResult:
        return self.writer.read_case(case)

    # -- progress

    def progress_bar(self, total: int, label: str, initial: int = 0):
        return tqdm(total=total, initial=initial, desc=label, unit="step", disable=not self.progress,
                    file=sys.stderr, dynamic_ncols=True, leave=True)

    def log(self, line: str) -> None:
        """One progress line on stdout (shown with progress on)."""
        if self.progress:
            print(line, flush=True)

    # -- simulations

    def simulate(self, case: str, model: dy.Model, cmap, state: dy.State, n_steps: int, recorder: dy.Recorder,
                 *, k: int = 1, contacts=None, label: str | None = None, chunk_factor: int = 1):
        """`dy.simulate` with a progress bar, a kinetic-energy guard, and checkpoints that a later
        `--resume` continues from (bit-identically: the chunk schedule is the same). Chunks are
        `time.chunk` steps, times chunk_factor for runs whose steps are that much cheaper (each
        chunk costs a few ms of host round trip, which a full-order chunk does not notice)."""
        chunk = self.config.time.chunk * int(chunk_factor)
        parts: list[dy.Recording] = []
        done = 0
        ckpt = io.load_checkpoint(self.writer, case)
        if ckpt is not None:
            arrays, attrs = ckpt
            leaves = [np.asarray(arrays["state"][f"{i:04d}"]) for i in range(len(arrays["state"]))]
            state = jax.tree.unflatten(jax.tree.structure(state), [jax.numpy.asarray(v) for v in leaves])
            parts.append(_recording_from(arrays["recording"]))
            done = int(attrs["done"])
            if contacts is not None and "contacts" in arrays:
                model = contacts.restore(model, arrays["contacts"]["pairs"], arrays["contacts"]["u_at_build"],
                                         int(attrs["contact_capacity"]))
        every = self.config.run.checkpoint_every
        bar = self.progress_bar(n_steps, label or case, initial=done)
        chunks = [0]

        def on_chunk(info: dy.ChunkInfo):
            parts.append(info.recording)
            bar.update(info.recording.steps.shape[0])
            chunks[0] += 1
            if every and chunks[0] % every == 0 and done + info.done < n_steps:
                rec = dy.Recording.concatenate(parts)
                arrays = {"state": {f"{i:04d}": np.asarray(v) for i, v in enumerate(jax.tree.leaves(info.state))},
                          "recording": _recording_arrays(rec)}
                attrs = {"done": done + info.done}
                if contacts is not None:
                    # The late-contact candidates (and so the slot capacity) may have been rebuilt.
                    arrays["contacts"] = {"pairs": contacts.candidates.pairs, "u_at_build": contacts.candidates.u_at_build}
                    attrs["contact_capacity"] = contacts.candidates.capacity
                io.save_checkpoint(self.writer, case, arrays, attrs)

        try:
            state, _, timings = dy.simulate(model, cmap, state, n_steps - done, recorder, k=k, chunk=chunk,
                                            ke_limit=self.ke_limit(model), on_chunk=on_chunk,
                                            contact_manager=contacts)
        except dy.SimulationBlowUp as err:
            bar.close()
            rec = dy.Recording.concatenate(parts[:1] + [err.recording]) if ckpt is not None else err.recording
            if rec.steps.shape[0]:
                result = case_result(rec, {}, attrs={"incomplete": True, "error": str(err)})
                self.warn_energy(case, result)
                self.writer.write_case(case, result)
            raise
        bar.close()
        return state, dy.Recording.concatenate(parts), timings

    def run_batch(self, label: str, models: Sequence[dy.Model], cmaps: Sequence, n_steps: int,
                  recorder: dy.Recorder, *, k: int = 1, candidates=None, devices=None):
        """`sweep.run_batch` of every member from its initial state, with a progress bar and the
        kinetic-energy guard; returns the final states, the recordings and the batch's timings."""
        bar = self.progress_bar(n_steps, f"{label} (batch of {len(models)})")
        last = [0]

        def on_chunk(info: dy.ChunkInfo):
            bar.update(info.done - last[0])
            last[0] = info.done

        states = [dy.initial_state(m, c) for m, c in zip(models, cmaps)]
        try:
            finals, recs, timings = sweep.run_batch(models, cmaps, states, n_steps, recorder, k=k,
                                               chunk=self.config.time.chunk,
                                               ke_limits=[self.ke_limit(m) for m in models], on_chunk=on_chunk,
                                               candidates=candidates, devices=devices)
        finally:
            bar.close()
        return finals, recs, timings

    def ke_limit(self, model: dy.Model) -> float | None:
        """The blow-up guard of this experiment's runs: `dy.kinetic_energy_limit` with run.ke_growth_limit."""
        return dy.kinetic_energy_limit(model, self.config.run.ke_growth_limit)

    def finish(self) -> Path:
        return self.writer.finish()

    def abort(self, message: str) -> Path:
        return self.writer.abort(message)


def run_experiment(config: ExperimentConfig, out_dir: Path, only=None, vtk: bool = False, resume: bool = False,
                   progress: bool = True) -> Path:
    """Run an experiment's cases; returns the results file. Figures and a Markdown report are
    written next to it. A simulation that blows up raises :class:`ExperimentBlewUp` (the
    results computed so far kept in ``DIR/<name>.incomplete.h5``)."""
    app = importlib.import_module(config.spec.runner)
    ctx = Context(config, out_dir, only, app.case_names(config), vtk=vtk, resume=resume, progress=progress)
    t0 = _time.perf_counter()
    try:
        summary = app.run(ctx)
    except dy.SimulationBlowUp as err:
        raise ExperimentBlewUp(err, ctx.abort(f"{type(err).__name__}: {err}")) from err
    except BaseException as err:
        ctx.abort(f"{type(err).__name__}: {err}")
        raise
    ctx.writer.set_attr("wall_time_s", _time.perf_counter() - t0)
    path = ctx.finish()
    if summary and progress:
        print(summary)
    return path
