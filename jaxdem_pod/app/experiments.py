"""The experiment runner: cases, progress, checkpoints and resume around `dem.dynamics.simulate`.

Each application module (`beam`, `plate`, `uniaxial`) declares its case names and a `run(ctx)`
that asks the context for simulations; the context owns the results file, the progress bar, the
checkpoints every `run.checkpoint_every` chunks, and the blow-up guard.
"""
from __future__ import annotations

import dataclasses
import importlib
import sys
import time as _time
from pathlib import Path

import jax
import numpy as np
from tqdm import tqdm

from ..dem import dynamics as dy
from . import io
from .config import ExperimentConfig

APPLICATIONS = {
    "beam_vibration": "jaxdem_pod.app.beam",
    "plate_density_sweep": "jaxdem_pod.app.plate",
    "uniaxial": "jaxdem_pod.app.uniaxial",
}


def case_result(rec: dy.Recording, timings: dict, *, probe: int = 0, stress=None, strain=None,
                modes=None, pod_values=None, dt=None, extra=None, units=None, attrs=None) -> io.CaseResult:
    """A results-file case from a recording (probe `probe` of the recorder's probes)."""
    n_frames = rec.fields.shape[0]
    extra, units = dict(extra or {}), dict(units or {})
    if rec.sphere_damage is not None:
        extra["damage_fields"] = rec.sphere_damage
        units["extra/damage_fields"] = "1"
    return io.CaseResult(
        time=rec.time, probe_displacement=rec.probe_displacement[:, probe],
        probe_velocity=rec.probe_velocity[:, probe], probe_acceleration=rec.probe_acceleration[:, probe],
        kinetic_energy=rec.kinetic_energy, fields=rec.fields.reshape(n_frames, -1, 3),
        field_steps=rec.field_steps, stress=stress, strain=strain, modes=modes, pod_values=pod_values,
        dt=dt, extra=extra, units=units, attrs=attrs or {},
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
        self.cases = list(cases)
        if only:
            unknown = [c for c in only if not any(c == k or k.startswith(c + "/") for k in self.cases)]
            if unknown:
                raise ValueError(f"--only: unknown case {unknown[0]!r}; this experiment has: {', '.join(self.cases)}")
        self.only = tuple(only) if only else None
        self.vtk = vtk or config.output.vtk
        self.progress = progress
        self.path = self.out_dir / f"{config.name}.h5"
        self.writer = io.ResultsWriter(self.path, config.toml_text, config.experiment, resume=resume)
        self.figures: list[Path] = []

    def wanted(self, case: str) -> bool:
        return self.only is None or any(case == c or case.startswith(c + "/") for c in self.only)

    def done(self, case: str) -> bool:
        return self.writer.has_case(case)

    def write(self, case: str, result: io.CaseResult, specimen=None) -> None:
        """Store a finished case (and, with --vtk, its fields as a ParaView series in DIR/vtk/)."""
        self.writer.write_case(case, result)
        io.delete_checkpoint(self.writer, case)
        if self.vtk and specimen is not None:
            from . import vtk
            stem = case.replace("/", "_")
            damage = result.extra.get("damage_fields")
            vtk.write_vtk_series(self.out_dir / "vtk" / f"{self.config.name}_{stem}", stem, specimen.positions,
                                 specimen.radii, result.fields, result.field_steps * self.config.time.dt,
                                 point_data=None if damage is None else {"damage": damage})

    def read(self, case: str) -> io.CaseResult:
        return self.writer.read_case(case)

    def simulate(self, case: str, model: dy.Model, cmap, state: dy.State, n_steps: int, recorder: dy.Recorder,
                 *, k: int = 1, contacts=None, label: str | None = None):
        """`dy.simulate` with a progress bar, a kinetic-energy guard, and checkpoints that a later
        `--resume` continues from (bit-identically: the chunk schedule is the same)."""
        chunk = self.config.time.chunk
        parts: list[dy.Recording] = []
        done = 0
        ckpt = io.load_checkpoint(self.writer, case) if self.writer else None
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
        bar = tqdm(total=n_steps, initial=done, desc=label or case, unit="step", disable=not self.progress,
                   file=sys.stderr, dynamic_ncols=True, leave=True)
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

        ke_limit = self._ke_limit(model)
        try:
            state, _, timings = dy.simulate(model, cmap, state, n_steps - done, recorder, k=k, chunk=chunk,
                                            ke_limit=ke_limit, on_chunk=on_chunk, contact_manager=contacts)
        except dy.SimulationBlowUp as err:
            bar.close()
            rec = dy.Recording.concatenate(parts[:1] + [err.recording]) if ckpt is not None else err.recording
            if rec.steps.shape[0]:
                self.writer.write_case(case, case_result(rec, {}, attrs={"incomplete": True, "error": str(err)}))
            raise
        bar.close()
        return state, dy.Recording.concatenate(parts), timings

    def _ke_limit(self, model: dy.Model) -> float | None:
        """Kinetic energy no physical run of this model reaches: ke_growth_limit times that of the
        whole specimen moving at the fastest prescribed speed."""
        loads = model.loads
        speed = float(np.max(np.abs(np.asarray(loads.velocity)), initial=0.0))
        amp = np.asarray(loads.sine_amplitude)
        if amp.size:
            speed = max(speed, float(np.max(np.abs(amp).max(axis=1) * 2 * np.pi * np.asarray(loads.sine_frequency))))
        if speed == 0:
            return None
        mass = float(np.sum(np.asarray(model.material.density) * np.asarray(model.volumes)))
        return self.config.run.ke_growth_limit * 0.5 * mass * speed ** 2

    def figure(self, path: Path) -> Path:
        self.figures.append(Path(path))
        return Path(path)

    def finish(self) -> Path:
        return self.writer.finish()

    def abort(self, message: str) -> Path:
        return self.writer.abort(message)


def run_experiment(config: ExperimentConfig, out_dir: Path, only=None, vtk: bool = False, resume: bool = False,
                   progress: bool = True) -> Path:
    """Run an experiment's cases; returns the results file. Figures and a Markdown report are
    written next to it."""
    if config.experiment not in APPLICATIONS:
        raise ValueError(f"experiment: {config.experiment!r} is run by 'jaxdem-pod calibrate', not 'run'"
                         if config.experiment == "calibrate" else f"experiment: unknown {config.experiment!r}")
    app = importlib.import_module(APPLICATIONS[config.experiment])
    ctx = Context(config, out_dir, only, app.case_names(config), vtk=vtk, resume=resume, progress=progress)
    t0 = _time.perf_counter()
    try:
        summary = app.run(ctx)
    except BaseException as err:
        ctx.abort(f"{type(err).__name__}: {err}")
        raise
    ctx.writer.set_attr("wall_time_s", _time.perf_counter() - t0)
    path = ctx.finish()
    if summary and progress:
        print(summary)
    return path
