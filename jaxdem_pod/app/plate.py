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
reduced step k dt divides `stride`. Case attr rmse_percent is against the full-order truth; rom
cases also carry rmse_vs_own_basis_percent (own_basis as the reference).
"""
from __future__ import annotations

import sys
import time as _time

import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from ..dem import dynamics as dy  # noqa: E402
from ..dem import model as md  # noqa: E402
from ..reduced import pod, rom  # noqa: E402
from ..studies import sweep  # noqa: E402
from . import hyper_case, metrics, plots, report  # noqa: E402
from .build import build_setup  # noqa: E402
from .experiments import Context, case_result  # noqa: E402

PAPER_RMSE = {3680.0: 0.7048, 3910.0: 0.7592, 4200.0: 0.8213, 4670.0: 0.9117, 5050.0: 0.7787}


def rho_name(value: float) -> str:
    """'rho3600' for 3600.0; non-integral densities keep their digits ('rho3600.5')."""
    v = float(value)
    return f"rho{int(v)}" if v.is_integer() else f"rho{v:g}"


def case_names(config) -> list[str]:
    s = config.sweep
    names = [f"train/{rho_name(r)}" for r in s.train_densities]
    for prefix in ("full", "rom", "own_basis"):
        names += [f"{prefix}/{rho_name(r)}" for r in s.predict_densities]
    if s.kfold:
        for prefix in ("kfold_truth", "kfold"):
            names += [f"{prefix}/{rho_name(r)}" for r in s.train_densities]
    if config.hyper_reduction is not None:
        names += [f"hrom/{rho_name(r)}" for r in s.predict_densities]
    return names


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

    def recorder(self, stride: int) -> dy.Recorder:
        return dy.make_recorder(self.setup.specimen.n_spheres, [self.setup.probe], [self.setup.driven],
                                field_stride=stride, energy=False)

    def _time(self, key: str, seconds: float) -> None:
        self.timings[key] = self.timings.get(key, 0.0) + seconds

    def batch(self, label: str, models, cmaps, k: int = 1):
        """One vmapped batch over `models`, with a progress bar; returns recordings and timings."""
        ctx = self.ctx
        n_steps = self.steps // k
        bar = tqdm(total=n_steps, desc=f"{label} (batch of {len(models)})", unit="step", disable=not ctx.progress,
                   file=sys.stderr, dynamic_ncols=True)
        last = [0]

        def on_chunk(info: sweep.BatchChunkInfo):
            bar.update(info.done - last[0])
            last[0] = info.done

        states = [dy.initial_state(m, c) for m, c in zip(models, cmaps)]
        try:
            _, recs, timings = sweep.run_batch(
                models, cmaps, states, n_steps, self.recorder(self.stride // k), k=k, chunk=self.cfg.time.chunk,
                ke_limits=[ctx._ke_limit(m) for m in models], on_chunk=on_chunk,
                candidates=self.setup.contacts.candidates, devices=self.devices)
        finally:
            bar.close()
        return recs, timings

    def full_batch(self, label: str, densities, damping: float):
        models = sweep.material_batch(md.model_with_damping(self.model, damping), density=densities)
        t0 = _time.perf_counter()
        recs, timings = self.batch(label, models, [dy.full_map(m) for m in models])
        self._time(label, _time.perf_counter() - t0)
        return recs, timings

    def basis(self, label: str, fields_list) -> pod.Basis:
        """Pooled POD basis of the first n_snap fields of each run (paper Eq. 26), sweep.modes modes."""
        t0 = _time.perf_counter()
        fields = np.concatenate([f[: self.n_snap] for f in fields_list])
        b = pod.pod_basis(fields, self.free, n_modes=min(self.cfg.sweep.modes, fields.shape[0]),
                          mean_removal=self.cfg.rom.mean_removal)
        self._time(label, _time.perf_counter() - t0)
        return b

    def reduced_batch(self, label: str, densities, bases):
        """Undamped reduced runs, member i at densities[i] in bases[i]; one k (the smallest of the
        members' stable multiples, a divisor of the stride) for the whole batch."""
        cfg = self.cfg
        t0 = _time.perf_counter()
        models = sweep.material_batch(self.model, density=densities)
        rmaps = [rom.reduced_map(m, b) for m, b in zip(models, bases)]
        omegas = [rom.reduced_omega_max(m, r) for m, r in zip(models, rmaps)]
        ks = [rom.step_multiple(self.model.dt, rom.critical_time_step(w), safety=cfg.rom.safety,
                                load_period=self.model.loads.fastest_period(),
                                min_steps_per_period=cfg.rom.min_steps_per_period, divides=self.stride)
              for w in omegas]
        k = min(ks)
        self._time(f"{label} (stable step)", _time.perf_counter() - t0)
        t0 = _time.perf_counter()
        recs, timings = self.batch(label, models, rmaps, k=k)
        self._time(label, _time.perf_counter() - t0)
        attrs = [{"kind": "reduced", "density": float(d), "n_modes": b.n_modes, "k": k, "omega_max_rad_s": w,
                  "dt_critical_s": rom.critical_time_step(w), "damping": 0.0}
                 for d, b, w in zip(densities, bases, omegas)]
        return recs, timings, attrs, k

    def result(self, rec: dy.Recording, timings: dict, n: int, attrs: dict, basis: pod.Basis | None = None,
               dt: float | None = None):
        """A case from one member of a batch of n: the batch's wall time split evenly."""
        share = {key: v / n for key, v in timings.items()}
        attrs = {**attrs, "batch_size": n, "batch_wall_time_s": timings["wall_time_s"],
                 "batch_compile_time_s": timings["compile_time_s"]}
        return case_result(rec, share, modes=None if basis is None else basis.modes,
                           pod_values=None if basis is None else basis.values, dt=dt or float(self.model.dt),
                           attrs=attrs)


def _fields(res) -> np.ndarray:
    return np.asarray(res.fields).reshape(res.fields.shape[0], -1)


def _rmse(reference, prediction) -> tuple[float, int]:
    """Eq. 24 over the field steps the two share (%), and how many there were."""
    common, ia, ib = np.intersect1d(reference.field_steps, prediction.field_steps, return_indices=True)
    return metrics.rmse_percent(_fields(reference)[ia], _fields(prediction)[ib]), int(common.size)


def _full_cases(ctx: Context, p: _Plate, prefix: str, densities, damping: float, need: bool) -> dict:
    """Full-order cases prefix/<rho>: read when all are stored, else run as one batch (when wanted
    or needed by another case) and write the wanted ones."""
    names = [f"{prefix}/{rho_name(d)}" for d in densities]
    if all(ctx.done(n) for n in names):
        return {n: ctx.read(n) for n in names}
    if not (need or any(ctx.wanted(n) for n in names)):
        return {}
    recs, timings = p.full_batch(prefix, densities, damping)
    out = {}
    for n, d, rec in zip(names, densities, recs):
        out[n] = p.result(rec, timings, len(names), {"kind": "full", "density": float(d), "damping": damping})
        if ctx.wanted(n) and not ctx.done(n):
            ctx.write(n, out[n])
    return out


def _reduced_cases(ctx: Context, p: _Plate, prefix: str, densities, bases, truths: dict) -> dict:
    names = [f"{prefix}/{rho_name(d)}" for d in densities]
    if all(ctx.done(n) for n in names):
        return {n: ctx.read(n) for n in names}
    recs, timings, attrs, k = p.reduced_batch(prefix, densities, bases)
    out = {}
    for n, rec, a, b, truth in zip(names, recs, attrs, bases, truths):
        if truth is not None:
            a["rmse_percent"], a["rmse_frames"] = _rmse(truth, rec)
            span = b.n_modes + bool(np.any(b.mean))
            a["rmse_lower_bound_percent"] = metrics.rmse_lower_bound_percent(
                _fields(truth), np.asarray(p.model.free), [span])[span]
        if float(a["density"]) in PAPER_RMSE and prefix == "rom":
            a["paper_rmse_percent"] = PAPER_RMSE[float(a["density"])]
        out[n] = p.result(rec, timings, len(names), a, basis=b, dt=k * float(p.model.dt))
    return out


def run(ctx: Context) -> str:
    cfg = ctx.config
    s = cfg.sweep
    p = _Plate(ctx)
    train_d, pred_d = list(s.train_densities), list(s.predict_densities)
    want = lambda prefix: any(ctx.wanted(n) for n in case_names(cfg) if n.startswith(prefix + "/"))  # noqa: E731

    truth = _full_cases(ctx, p, "full", pred_d, 0.0, need=want("rom") or want("own_basis"))
    train = _full_cases(ctx, p, "train", train_d, cfg.damping.snapshot,
                        need=want("rom") or (s.kfold and want("kfold")))
    train_fields = {d: np.asarray(train[f"train/{rho_name(d)}"].fields).reshape(-1, 3 * p.model.n_spheres)
                    for d in train_d} if train else {}

    pooled = p.basis("svd (pooled)", list(train_fields.values())) if train_fields else None
    truths = [truth.get(f"full/{rho_name(d)}") for d in pred_d]

    own = {}
    if want("own_basis") or want("rom"):
        own_names = [f"own_basis/{rho_name(d)}" for d in pred_d]
        if all(ctx.done(n) for n in own_names):
            own = {n: ctx.read(n) for n in own_names}
        else:
            recs, _ = p.full_batch("own_basis damped", pred_d, cfg.damping.snapshot)
            bases = [p.basis("svd (own basis)", [r.fields]) for r in recs]
            own = _reduced_cases(ctx, p, "own_basis", pred_d, bases, truths)
            for n, res in own.items():
                if ctx.wanted(n) and not ctx.done(n):
                    ctx.write(n, res)

    preds = {}
    if want("rom") and pooled is not None:
        preds = _reduced_cases(ctx, p, "rom", pred_d, [pooled] * len(pred_d), truths)
        for d in pred_d:
            n, o = f"rom/{rho_name(d)}", own.get(f"own_basis/{rho_name(d)}")
            if o is not None and "rmse_vs_own_basis_percent" not in preds[n].attrs:
                preds[n].attrs["rmse_vs_own_basis_percent"] = _rmse(o, preds[n])[0]
            if ctx.wanted(n) and not ctx.done(n):
                ctx.write(n, preds[n])

    hrom = {}
    hr = cfg.hyper_reduction
    if hr is not None and want("hrom") and pooled is not None:
        # One hyper-reduced prediction per unseen density (weights trained on its own replay of
        # the plain reduced run over the whole horizon), in the pooled basis cut to hr.modes, at
        # the rom batch's step so that the two compare step for step.
        basis = pooled.truncate(min(hr.modes, pooled.n_modes))
        for d, model in zip(pred_d, sweep.material_batch(p.model, density=pred_d)):
            n = f"hrom/{rho_name(d)}"
            if not ctx.done(n):
                t0 = _time.perf_counter()
                res = hyper_case.run_hyper_reduced(
                    ctx, n, model, p.setup.probe, p.recorder, basis, truth.get(f"full/{rho_name(d)}"),
                    preds.get(f"rom/{rho_name(d)}"), n_steps=p.steps, field_stride=p.stride, training_steps=p.steps,
                    k=preds[f"rom/{rho_name(d)}"].attrs["k"] if f"rom/{rho_name(d)}" in preds else None)
                res.attrs["density"] = float(d)
                p._time("hrom", _time.perf_counter() - t0)
                ctx.write(n, res)
            hrom[n] = ctx.read(n)

    kfold, ktruth = {}, {}
    if s.kfold and (want("kfold") or want("kfold_truth")):
        ktruth = _full_cases(ctx, p, "kfold_truth", train_d, 0.0, need=want("kfold"))
        if want("kfold"):
            folds = sweep.kfold_splits(train_d)
            bases = [p.basis("svd (k-fold)", [train_fields[d] for d in f.train_values]) for f in folds]
            held = [f.test_values[0] for f in folds]
            kfold = _reduced_cases(ctx, p, "kfold", held, bases,
                                   [ktruth.get(f"kfold_truth/{rho_name(d)}") for d in held])
            for f, (n, res) in zip(folds, kfold.items()):
                res.attrs["train_densities"] = ", ".join(f"{v:g}" for v in f.train_values)
                if ctx.wanted(n) and not ctx.done(n):
                    ctx.write(n, res)

    for key, v in p.timings.items():
        ctx.writer.set_attr(f"time_{key.replace(' ', '_').replace('(', '').replace(')', '')}_s", v)
    return _report(ctx, p, pooled, truth, preds, own, kfold, pred_d, train_d, hrom)


def _geometry_figure(p: _Plate, path):
    """Fig. 6: the plate seen from +z, supports, loaded spheres and probe Q."""
    x = p.setup.specimen.positions
    fig, ax = plt.subplots(figsize=(7.0, 4.4), layout="constrained")
    ax.scatter(x[:, 0] * 1e3, x[:, 1] * 1e3, s=6, c="0.8", label="free")
    ax.scatter(x[p.setup.fixed, 0] * 1e3, x[p.setup.fixed, 1] * 1e3, s=8, c="tab:blue", label="fixed")
    ax.scatter(x[p.setup.driven, 0] * 1e3, x[p.setup.driven, 1] * 1e3, s=10, c="tab:red",
               label="driven: u_z = A sin(2 pi f t)")
    q = x[p.setup.probe]
    ax.scatter([q[0] * 1e3], [q[1] * 1e3], s=80, marker="*", c="k", label=f"probe Q (z = {q[2] * 1e3:.1f} mm)")
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title(f"Plate: {x.shape[0]} spheres (paper Fig. 6)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _panels(path, densities, series_of, ylabel: str, title: str, logy: bool = False):
    """One panel per density, several histories each (Figs. 9 and 10)."""
    fig, axes = plt.subplots(len(densities), 1, figsize=(7.0, 2.0 * len(densities) + 0.6), sharex=True,
                             layout="constrained", squeeze=False)
    for ax, d in zip(axes[:, 0], densities):
        for label, (t, y) in series_of(d).items():
            ax.plot(np.asarray(t) * 1e3, y, lw=1.0, label=label, ls="--" if label != "full order" else "-")
        ax.set_ylabel(ylabel)
        ax.set_title(f"rho = {d:g} kg/m^3", fontsize=9)
        if logy:
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[-1, 0].set_xlabel("time [ms]")
    fig.suptitle(title)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _report(ctx: Context, p: _Plate, pooled, truth, preds, own, kfold, pred_d, train_d, hrom=None) -> str:
    out, stem = ctx.out_dir, ctx.config.name
    figs = [_geometry_figure(p, out / f"{stem}_fig6_geometry.png")]
    if pooled is not None:
        figs.append(plots.plot_pod_values(pooled.values, out / f"{stem}_fig7_pod_values.png", n=100,
                                          title=f"POD values of the pooled snapshots ({len(train_d)} densities, m^2)"))
        figs.append(plots.plot_mode_shapes(p.setup.specimen.positions, pooled.modes[:, :6], out / f"{stem}_fig8_modes.png",
                                           n=6, view_axes=(0, 1), pod_values=pooled.values[:6],
                                           title="First six pooled POD modes (view from +z)"))

    def histories(kind):
        def of(d):
            series = {}
            for label, src, name in (("full order", truth, "full"), ("ROM (pooled)", preds, "rom"),
                                     ("POD benchmark (own basis)", own, "own_basis")):
                r = src.get(f"{name}/{rho_name(d)}")
                if r is not None:
                    series[label] = (r.time, r.probe_displacement[:, 2] if kind == "uz" else r.kinetic_energy)
            return series
        return of

    if truth or preds:
        figs.append(_panels(out / f"{stem}_fig9_probe_uz.png", pred_d, histories("uz"), "u_z(Q) [m]",
                            "Probe Q z displacement: truth vs predictions (paper Fig. 9)"))
        figs.append(_panels(out / f"{stem}_fig10_kinetic_energy.png", pred_d, histories("ke"), "KE [J]",
                            "Total kinetic energy (paper Fig. 10)"))
    rows = []
    for d in pred_d:
        r, o = preds.get(f"rom/{rho_name(d)}"), own.get(f"own_basis/{rho_name(d)}")
        rows.append([d, None if r is None else r.attrs.get("rmse_percent"), PAPER_RMSE.get(float(d)),
                     None if o is None else o.attrs.get("rmse_percent"),
                     None if r is None else r.attrs.get("rmse_vs_own_basis_percent"),
                     None if r is None else r.attrs.get("k"),
                     None if r is None else r.attrs.get("rmse_lower_bound_percent")])
    table3 = report.markdown_table(["density (kg/m^3)", "RMSE % ROM vs full (ours)", "RMSE % (paper)",
                                    "RMSE % own basis vs full", "RMSE % ROM vs own basis", "k = dt_r/dt",
                                    "lower bound % (best basis of that size for the truth)"], rows)
    if any(r[1] is not None for r in rows):
        figs.append(plots.plot_table_bars([f"{r[0]:g}" for r in rows], [r[1] if r[1] is not None else np.nan for r in rows],
                                          [r[2] if r[2] is not None else np.nan for r in rows],
                                          out / f"{stem}_table3_rmse.png", ylabel="RMSE (%)", xlabel="density (kg/m^3)"))
    krows = [[d, kfold[f"kfold/{rho_name(d)}"].attrs.get("train_densities"),
              kfold[f"kfold/{rho_name(d)}"].attrs.get("rmse_percent"), kfold[f"kfold/{rho_name(d)}"].attrs.get("k")]
             for d in train_d if f"kfold/{rho_name(d)}" in kfold]
    ktable = report.markdown_table(["held-out density", "basis from", "RMSE % vs full (kfold_truth)", "k"], krows)
    hrows = [[r.attrs.get("density"), r.attrs.get("rmse_percent"), r.attrs.get("rmse_vs_rom_percent"),
              r.attrs.get("n_sampled_bonds"), r.attrs.get("n_bonds"), r.attrs.get("k"),
              r.attrs.get("rom_step_cost_s", np.nan) / r.attrs["step_cost_s"] if r.attrs.get("step_cost_s") else None]
             for r in (hrom or {}).values()]
    htable = report.markdown_table(["density (kg/m^3)", "RMSE % vs full", "RMSE % vs rom", "sampled bonds", "bonds",
                                    "k", "rom / hrom cost per step"], hrows) if hrows else None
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
