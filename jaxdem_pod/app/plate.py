"""Application 2: granular plate, density sweep and forward prediction (paper section 4.2, Table 3, Figs. 6-10).

Cases (<rho> is the density in kg/m^3, as an integer when integral, e.g. rho3600):
- train/<rho>: damped (damping.snapshot) full-order runs at sweep.train_densities, one vmapped batch;
  their displacement fields every `stride` = time.steps // sweep.snapshots_per_density steps are the
  snapshots (1000 per density, paper Eq. 26).
- full/<rho>: undamped full-order truth at sweep.predict_densities.
- rom/<rho>: undamped reduced prediction in the pooled basis of all training snapshots (sweep.modes
  modes); reduced masses Phi^T M(rho) Phi per density, one vmapped batch.
- own_basis/<rho>: the paper's "POD benchmark": a basis from the predicted density's own damped
  run (not stored), then an undamped reduced run.
- kfold_truth/<rho>: undamped full-order runs at the training densities (the k-fold truth).
- kfold/<rho>: leave <rho> out of the training set, pooled basis of the others, predict <rho>.

Every case stores fields on the snapshot schedule (every `stride` steps; output.field_stride is not
used here), so the RMSE (paper Eq. 24, whole displacement vector) compares the same steps; the
reduced step k dt divides `stride`. The reduced cases' error attrs (`metrics.reduced_run_errors`:
rmse_percent, rmse_lower_bound_percent, rmse_projection_percent, rmse_global_percent) are against the
full-order truth; rom cases also carry rmse_vs_own_basis_percent (own_basis as the reference).
Full-order cases store the per-sphere damage at the field frames (extra/damage_fields).
"""
from __future__ import annotations

import functools
import time as _time

import jax
import numpy as np

from ..dem import dynamics as dy
from ..dem import model as md
from ..reduced import estimate, hyper, pod, rom
from ..studies import sweep
from . import hyper_case, metrics, plots, report
from .estimates import estimated_error
from .build import build_setup, reduced_step
from .experiments import Context, case_result, state_fields

PAPER_RMSE = {3680.0: 0.7048, 3910.0: 0.7592, 4200.0: 0.8213, 4670.0: 0.9117, 5050.0: 0.7787}


def rho_name(value: float) -> str:
    """'rho3600' for 3600.0; non-integral densities keep their digits ('rho3600.5')."""
    v = float(value)
    return f"rho{int(v)}" if v.is_integer() else f"rho{v:g}"


def names(prefix: str, densities) -> list[str]:
    return [f"{prefix}/{rho_name(d)}" for d in densities]


def case_names(config) -> list[str]:
    s = config.sweep
    out = names("train", s.train_densities)
    for prefix in ("full", "rom", "own_basis"):
        out += names(prefix, s.predict_densities)
    if s.kfold:
        out += names("kfold_truth", s.train_densities) + names("kfold", s.train_densities)
    if config.hyper_reduction is not None:
        out += names("hrom", s.predict_densities)
    return out


class _Plate:
    """The shared pieces of one run: the base model, recorder, schedule and timings."""

    def __init__(self, ctx: Context):
        cfg = ctx.config
        self.ctx, self.cfg = ctx, cfg
        self.setup = build_setup(cfg, damping=0.0)
        self.model = self.setup.model
        self.steps = cfg.time.steps
        self.n_snap = min(cfg.sweep.snapshots_per_density, self.steps)
        self.stride = max(1, self.steps // self.n_snap)
        self.free = np.asarray(self.model.free)
        self.devices = jax.devices() if len(jax.devices()) > 1 else None
        self.timings: dict[str, float] = {}

    @functools.cached_property
    def jacobi(self):
        """Block-Jacobi stiffness of the error estimates (`estimate.block_jacobi`): the stiffness
        does not depend on the density, so one serves every member and case."""
        return estimate.block_jacobi(self.model)

    def recorder(self, stride: int, damage: bool = False, frame_forces: bool = False) -> dy.Recorder:
        """Probe, driven-face force and fields every `stride` steps; with `damage` also the
        per-sphere damage at the field frames (the full-order cases' extra/damage_fields), with
        `frame_forces` the full-order force there (the reduced cases' error estimate)."""
        return self.setup.recorder(field_stride=stride, energy=False, sphere_damage=damage, frame_forces=frame_forces)

    def _time(self, key: str, seconds: float) -> None:
        self.timings[key] = self.timings.get(key, 0.0) + seconds

    def batch(self, label: str, models, cmaps, k: int = 1, damage: bool = False, frame_forces: bool = False):
        """One vmapped batch over `models`; returns final states, recordings and timings."""
        return self.ctx.run_batch(label, models, cmaps, self.steps // k,
                                  self.recorder(self.stride // k, damage, frame_forces), k=k,
                                  candidates=self.setup.contacts.candidates, devices=self.devices)

    def full_batch(self, label: str, densities, damping: float):
        models = sweep.material_batch(md.model_with_damping(self.model, damping), density=densities)
        t0 = _time.perf_counter()
        _, recs, timings = self.batch(label, models, [dy.full_map(m) for m in models], damage=True)
        self._time(label, _time.perf_counter() - t0)
        return recs, timings

    def full_cases(self, prefix: str, densities, damping: float) -> list:
        """Full-order runs at `densities`, one batch, as cases prefix/<rho>."""
        recs, timings = self.full_batch(prefix, densities, damping)
        return [self.result(rec, timings, len(recs), {"kind": "full", "density": float(d), "damping": damping})
                for d, rec in zip(densities, recs)]

    def basis(self, label: str, fields_list) -> pod.Basis:
        """Pooled POD basis of the first n_snap fields of each run (paper Eq. 26), sweep.modes modes
        (its SVD time, s, is added to timings[label])."""
        t0 = _time.perf_counter()
        fields = np.concatenate([f[: self.n_snap] for f in fields_list])
        b = pod.pod_basis(fields, self.free, n_modes=min(self.cfg.sweep.modes, fields.shape[0]),
                          mean_removal=self.cfg.rom.mean_removal)
        self._time(label, _time.perf_counter() - t0)
        return b

    def reduced_cases(self, prefix: str, densities, bases, truths, offline_s: float = 0.0) -> list:
        """Undamped reduced runs, member i at densities[i] in bases[i], compared with truths[i] (or
        None); one k (the smallest of the members' stable multiples, a divisor of the stride) for
        the whole batch. offline_s: what the batch needed before (its SVDs, its own snapshot runs),
        s; each member's offline_time_s is its even share of that and of the stable steps."""
        t0 = _time.perf_counter()
        models = sweep.material_batch(self.model, density=densities)
        rmaps = [rom.reduced_map(m, b) for m, b in zip(models, bases)]
        steps = [reduced_step(self.cfg, m, r, divides=self.stride) for m, r in zip(models, rmaps)]
        k = min(s.k for s in steps)
        t_step = _time.perf_counter() - t0
        self._time(f"{prefix} (stable step)", t_step)
        t0 = _time.perf_counter()
        finals, recs, timings = self.batch(prefix, models, rmaps, k=k, frame_forces=True)
        self._time(prefix, _time.perf_counter() - t0)
        out = []
        for d, b, s, rec, truth, model, rmap, final in zip(densities, bases, steps, recs, truths, models, rmaps, finals):
            per_frame, est = estimated_error(model, rmap, rec, final, lambda: self.jacobi)
            a = {"kind": "reduced", "density": float(d), "n_modes": b.n_modes, "k": k, "omega_max_rad_s": s.omega_max,
                 "dt_critical_s": s.dt_critical, "damping": 0.0,
                 "offline_time_s": (offline_s + t_step) / len(densities), **est}
            if truth is not None:
                a.update(metrics.reduced_run_errors(truth, rec, b, self.free))
            if float(d) in PAPER_RMSE and prefix == "rom":
                a["paper_rmse_percent"] = PAPER_RMSE[float(d)]
            out.append(self.result(rec, timings, len(recs), a, basis=b, dt=k * float(self.model.dt),
                                   error_estimate=per_frame))
        return out

    def result(self, rec: dy.Recording, timings: dict, n: int, attrs: dict, basis: pod.Basis | None = None,
               dt: float | None = None, error_estimate=None):
        """A case from one member of a batch of n: the batch's wall time split evenly."""
        share = {key: v / n for key, v in timings.items()}
        attrs = {**attrs, "batch_size": n, "batch_wall_time_s": timings["wall_time_s"],
                 "batch_compile_time_s": timings["compile_time_s"]}
        return case_result(rec, share, modes=None if basis is None else basis.modes,
                           pod_values=None if basis is None else basis.values, dt=dt or float(self.model.dt),
                           attrs=attrs, error_estimate=error_estimate)


def run(ctx: Context) -> str:
    cfg, s = ctx.config, ctx.config.sweep
    p = _Plate(ctx)
    train_d, pred_d = list(s.train_densities), list(s.predict_densities)
    want = lambda prefix: ctx.wanted_any([n for n in case_names(cfg) if n.startswith(prefix + "/")])  # noqa: E731

    # Full-order truth at the unseen densities; damped training runs, whose fields are the snapshots.
    truth = ctx.cases(names("full", pred_d), lambda: p.full_cases("full", pred_d, 0.0),
                      needed=want("rom") or want("own_basis"))
    train = ctx.cases(names("train", train_d), lambda: p.full_cases("train", train_d, cfg.damping.snapshot),
                      needed=want("rom") or (s.kfold and want("kfold")))
    train_fields = {d: state_fields(train[f"train/{rho_name(d)}"]) for d in train_d} if train else {}
    pooled = p.basis("svd (pooled)", list(train_fields.values())) if train_fields else None
    truths = [truth.get(f"full/{rho_name(d)}") for d in pred_d]

    def own_basis():
        """The paper's POD benchmark: each unseen density in the basis of its own damped run."""
        recs, timings = p.full_batch("own_basis damped", pred_d, cfg.damping.snapshot)
        bases = [p.basis("svd (own basis)", [r.fields]) for r in recs]
        return p.reduced_cases("own_basis", pred_d, bases, truths,
                               offline_s=timings["wall_time_s"] + p.timings["svd (own basis)"])
    own = ctx.cases(names("own_basis", pred_d), own_basis, needed=want("rom"))

    def predictions():
        """Forward predictions at the unseen densities in the pooled basis."""
        # Offline: the pooled SVD; the shared damped training runs are cases of their own.
        out = p.reduced_cases("rom", pred_d, [pooled] * len(pred_d), truths, offline_s=p.timings["svd (pooled)"])
        for d, res in zip(pred_d, out):
            o = own.get(f"own_basis/{rho_name(d)}")
            if o is not None:
                res.attrs["rmse_vs_own_basis_percent"] = metrics.rmse_on_shared_steps(o, res)[0]
        return out
    preds = ctx.cases(names("rom", pred_d), predictions) if pooled is not None else {}

    hrom = {}
    hr = cfg.hyper_reduction
    if hr is not None and pooled is not None:
        # One hyper-reduced prediction per unseen density (weights trained on its own replay of
        # the plain reduced run over the whole horizon), in the pooled basis cut to hr.modes, at
        # the rom batch's step so that the two compare step for step.
        basis = pooled.truncate(min(hr.modes, pooled.n_modes))
        # One capacity for the five sub-models, so one compiled program: compiled per density they
        # took ~2 s each, 10 s together against the five full runs' 17-24 s (NOTES.md, issue 17).
        # The padding costs per step (1.3x the slots: 1.35x), so it stays a tenth above the first
        # density's sampling; a density that outgrows it compiles a program of its own.
        capacity = hyper.Capacity(margin=1.1)
        for d, model in zip(pred_d, sweep.material_batch(p.model, density=pred_d)):
            n, rom_case = f"hrom/{rho_name(d)}", preds.get(f"rom/{rho_name(d)}")

            def hyper_reduced():
                t0 = _time.perf_counter()
                res = hyper_case.run_hyper_reduced(
                    ctx, n, model, p.setup.probe, p.recorder, basis, truth.get(f"full/{rho_name(d)}"), rom_case,
                    n_steps=p.steps, field_stride=p.stride, training_steps=p.steps,
                    k=None if rom_case is None else rom_case.attrs["k"],
                    offline_s=p.timings.get("svd (pooled)", 0.0) / len(pred_d), capacity=capacity)
                res.attrs["density"] = float(d)
                p._time("hrom", _time.perf_counter() - t0)
                return res
            res = ctx.case(n, hyper_reduced)
            if res is not None:
                hrom[n] = res

    kfold = {}
    if s.kfold:
        ktruth = ctx.cases(names("kfold_truth", train_d), lambda: p.full_cases("kfold_truth", train_d, 0.0),
                           needed=want("kfold"))
        folds = sweep.kfold_splits(train_d)
        held = [f.test_values[0] for f in folds]

        def validation():
            """Leave each training density out: predict it in the pooled basis of the others."""
            bases = [p.basis("svd (k-fold)", [train_fields[d] for d in f.train_values]) for f in folds]
            out = p.reduced_cases("kfold", held, bases, [ktruth.get(f"kfold_truth/{rho_name(d)}") for d in held],
                                  offline_s=p.timings["svd (k-fold)"])
            for f, res in zip(folds, out):
                res.attrs["train_densities"] = ", ".join(f"{v:g}" for v in f.train_values)
            return out
        kfold = ctx.cases(names("kfold", held), validation)

    for key, v in p.timings.items():
        ctx.writer.set_attr(f"time_{key.replace(' ', '_').replace('(', '').replace(')', '')}_s", v)
    return _report(ctx, p, pooled, truth, preds, own, kfold, pred_d, train_d, hrom)


def _report(ctx: Context, p: _Plate, pooled, truth, preds, own, kfold, pred_d, train_d, hrom) -> str:
    out, stem = ctx.out_dir, ctx.config.name
    x = p.setup.specimen.positions
    figs = [plots.plot_plan_view(x, {"fixed": (p.setup.fixed, "tab:blue", 8),
                                     "driven: u_z = A sin(2 pi f t)": (p.setup.driven, "tab:red", 10)},
                                 (p.setup.probe, f"probe Q (z = {x[p.setup.probe][2] * 1e3:.1f} mm)"),
                                 out / f"{stem}_fig6_geometry.png", title=f"Plate: {x.shape[0]} spheres (paper Fig. 6)")]
    if pooled is not None:
        figs.append(plots.plot_pod_values(pooled.values, out / f"{stem}_fig7_pod_values.png", n=100,
                                          title=f"POD values of the pooled snapshots ({len(train_d)} densities, m^2)"))
        figs.append(plots.plot_mode_shapes(x, pooled.modes[:, :6], out / f"{stem}_fig8_modes.png",
                                           n=6, view_axes=(0, 1), pod_values=pooled.values[:6],
                                           title="First six pooled POD modes (view from +z)"))

    def histories(kind):
        panels = {}
        for d in pred_d:
            series = {}
            for label, src, name in (("full order", truth, "full"), ("ROM (pooled)", preds, "rom"),
                                     ("POD benchmark (own basis)", own, "own_basis")):
                r = src.get(f"{name}/{rho_name(d)}")
                if r is not None:
                    series[label] = (r.time, r.probe_displacement[:, 2] if kind == "uz" else r.kinetic_energy)
            panels[f"rho = {d:g} kg/m^3"] = series
        return panels

    if truth or preds:
        figs.append(plots.plot_history_panels(histories("uz"), out / f"{stem}_fig9_probe_uz.png", "u_z(Q) [m]",
                                              "Probe Q z displacement: truth vs predictions (paper Fig. 9)",
                                              reference="full order"))
        figs.append(plots.plot_history_panels(histories("ke"), out / f"{stem}_fig10_kinetic_energy.png", "KE [J]",
                                              "Total kinetic energy (paper Fig. 10)", reference="full order"))
    rows = []
    for d in pred_d:
        r, o = preds.get(f"rom/{rho_name(d)}"), own.get(f"own_basis/{rho_name(d)}")
        rows.append([d, None if r is None else r.attrs.get("rmse_percent"), PAPER_RMSE.get(float(d)),
                     None if o is None else o.attrs.get("rmse_percent"),
                     None if r is None else r.attrs.get("rmse_vs_own_basis_percent"),
                     None if r is None else r.attrs.get("k"),
                     *(None if r is None else r.attrs.get(a) for a in metrics.REDUCED_ERRORS[1:]),
                     None if r is None else r.attrs.get("error_estimate_percent"),
                     *metrics.speed_ups(truth.get(f"full/{rho_name(d)}"), r)])
    table3 = report.markdown_table(["density (kg/m^3)", "RMSE % ROM vs full (ours)", "RMSE % (paper)",
                                    "RMSE % own basis vs full", "RMSE % ROM vs own basis", "k = dt_r/dt",
                                    "lower bound % (best basis of that size for the truth)",
                                    "projection % (truth onto the pooled basis)", "global error % ROM vs full",
                                    "estimated RMSE % (from the reduced run alone: docs/rom-accuracy.md)", "speed-up vs full (online)",
                                    "speed-up vs full (end to end)"], rows)
    if any(r[1] is not None for r in rows):
        figs.append(plots.plot_table_bars([f"{r[0]:g}" for r in rows], [r[1] if r[1] is not None else np.nan for r in rows],
                                          [r[2] if r[2] is not None else np.nan for r in rows],
                                          out / f"{stem}_table3_rmse.png", ylabel="RMSE (%)", xlabel="density (kg/m^3)"))
    krows = [[d, kfold[f"kfold/{rho_name(d)}"].attrs.get("train_densities"),
              kfold[f"kfold/{rho_name(d)}"].attrs.get("rmse_percent"), kfold[f"kfold/{rho_name(d)}"].attrs.get("k")]
             for d in train_d if f"kfold/{rho_name(d)}" in kfold]
    ktable = report.markdown_table(["held-out density", "basis from", "RMSE % vs full (kfold_truth)", "k"], krows)
    hrows = [[r.attrs.get("density"), *(r.attrs.get(a) for a in metrics.REDUCED_ERRORS), r.attrs.get("error_estimate_percent"),
              r.attrs.get("rmse_vs_rom_percent"), r.attrs.get("n_sampled_bonds"), r.attrs.get("n_bonds"),
              r.attrs.get("k"),
              r.attrs.get("rom_step_cost_s", np.nan) / r.attrs["step_cost_s"] if r.attrs.get("step_cost_s") else None,
              r.attrs.get("offline_time_s"), *metrics.speed_ups(truth.get(f"full/{rho_name(r.attrs['density'])}"), r)]
             for r in (hrom or {}).values()]
    htable = report.markdown_table(["density (kg/m^3)", "RMSE % vs full", "lower bound %", "projection %",
                                    "global error %", "estimated RMSE % (from the reduced run alone)", "RMSE % vs rom", "sampled bonds", "bonds", "k",
                                    "rom / hrom cost per step", "offline s", "speed-up vs full (online)",
                                    "speed-up vs full (end to end)"], hrows) if hrows else None
    trows = [[key, v] for key, v in p.timings.items()]
    ttable = report.markdown_table(["part", "wall s (incl. compilation)"], trows)
    sections = [
        ("Table 3: forward prediction RMSE (Eq. 24, fields every "
         f"{p.stride} steps, {ctx.config.sweep.modes} modes)", table3, []),
        ("k-fold validation (leave one training density out)",
         ktable + "\nTruth: the undamped full-order runs stored as cases kfold_truth/<rho>.\n", []),
        *([("Hyper-reduced predictions (hrom/<rho>, ECSW over bonds)", htable, [])] if htable else []),
        ("Timing split", ttable + f"\nAll runs of one kind are one vmapped batch on {len(jax.devices())} device(s)"
                                  " (hrom: one run per density).\n", []),
        ("Figures", "Fig. 6 geometry, Fig. 7 pooled POD values, Fig. 8 first modes, Fig. 9 probe Q u_z, "
                    "Fig. 10 kinetic energy, Table 3 as bars.", figs),
    ]
    report.write_report(out / f"{stem}.md", "Application 2: granular plate, density sweep", sections)
    return "\n".join(["", "Table 3 (RMSE, %)", table3, "", "k-fold", ktable, *(["", "Hyper-reduced", htable] if htable else []),
                      "", "Timings", ttable])
