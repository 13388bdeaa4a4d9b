"""Application 1: cantilevered beam, high-frequency suppression (paper section 4, Table 2, Figs. 2-4).

Cases: full_undamped (i), full_damped (ii, damping.snapshot), rom_m<m> (iii: undamped reduced runs
in the basis of case (ii)'s first snapshots.steps displacement fields), hrom_m<m> with
[hyper_reduction]. The config is declared in `app.beam_config`.
"""
from __future__ import annotations

import dataclasses
import functools
import time

import numpy as np

from ..dem import dynamics as dy
from ..dem import model as md
from ..reduced import estimate, pod, rom
from . import hyper_case, metrics, plots, report
from .estimates import estimated_error
from .build import build_setup, reduced_step
from .experiments import Context, case_result

PAPER_RMSE = {5: 1.1178, 10: 0.3339, 20: 0.3313, 50: 0.3270, 100: 0.3181}
PAPER_POV = (1.867e-3, 5.438e-4, 2.086e-5, 3.243e-6, 2.217e-6, 8.367e-7)
HF_CUTOFF = 10e3  # Hz: "high frequency" in the suppression measure


def case_names(config) -> list[str]:
    names = ["full_undamped", "full_damped"] + [f"rom_m{m}" for m in config.rom.modes]
    if config.hyper_reduction is not None:
        names.append(f"hrom_m{config.hyper_reduction.modes}")
    return names


@dataclasses.dataclass
class Snapshots:
    """The damped run's first snapshots.steps steps (fields every snapshots.stride steps), its
    end state and timings, and the POD basis of those fields."""
    basis: pod.Basis
    recording: dy.Recording
    state: dy.State
    timings: dict
    pod_time_s: float

    @property
    def offline_time_s(self) -> float:
        """What every reduced case needs before its run: the snapshot run (wall) and its SVD, s."""
        return self.timings["wall_time_s"] + self.pod_time_s


def run(ctx: Context) -> str:
    cfg = ctx.config
    setup = build_setup(cfg)
    reduced = [n for n in case_names(cfg) if n.startswith(("rom_", "hrom_"))]
    # The damped snapshot run is case (ii)'s beginning and every reduced run's basis (and the
    # report's figures); a run of the undamped full case alone skips it.
    snaps = snapshot_run(ctx, setup) if ctx.pending("full_damped") or ctx.wanted_any(reduced) else None
    basis = snaps.basis if snaps else None
    # One block-Jacobi stiffness for every reduced case's error estimate, made when first needed.
    jacobi = functools.cache(lambda: estimate.block_jacobi(setup.model))
    ctx.case("full_damped", lambda: damped_case(ctx, setup, snaps))
    full = ctx.case("full_undamped", lambda: undamped_case(ctx, setup))

    results = {}
    for m in cfg.rom.modes if basis is not None else ():
        if m <= basis.n_modes:
            name = f"rom_m{m}"
            res = ctx.case(name, lambda: run_reduced(ctx, name, setup, basis.truncate(m), full, snaps.offline_time_s,
                                                      jacobi))
            if res is not None:
                results[name] = res
    hr = cfg.hyper_reduction
    if hr is not None and basis is not None and hr.modes <= basis.n_modes:
        name = f"hrom_m{hr.modes}"
        res = ctx.case(name, lambda: hyper_case.run_hyper_reduced(
            ctx, name, setup.model, setup.probe, lambda s: setup.recorder(field_stride=s), basis.truncate(hr.modes),
            full, results.get(f"rom_m{hr.modes}"), n_steps=cfg.time.steps, field_stride=cfg.output.field_stride,
            training_steps=min(cfg.snapshots.steps, cfg.time.steps), offline_s=snaps.offline_time_s))
        if res is not None:
            results[name] = res
    return _report(ctx, setup, basis, full, results)


def snapshot_run(ctx: Context, setup) -> Snapshots:
    """Damped run's first snapshots.steps steps, fields every snapshots.stride steps, and their POD."""
    cfg = ctx.config
    model = md.model_with_damping(setup.model, cfg.damping.snapshot)
    cmap = dy.full_map(model)
    n_snap = min(cfg.snapshots.steps, cfg.time.steps)
    state, recording, timings = ctx.simulate("full_damped", model, cmap, dy.initial_state(model, cmap), n_snap,
                                             setup.recorder(field_stride=cfg.snapshots.stride),
                                             label="full_damped (snapshots)")
    t0 = time.perf_counter()
    basis = pod.pod_basis(recording.fields, np.asarray(model.free), mean_removal=cfg.rom.mean_removal)
    return Snapshots(basis, recording, state, timings, time.perf_counter() - t0)


def damped_case(ctx: Context, setup, snaps: Snapshots):
    """Case (ii): the snapshot run continued to time.steps, fields every output.field_stride steps."""
    cfg = ctx.config
    damped = md.model_with_damping(setup.model, cfg.damping.snapshot)
    done = snaps.recording.steps.shape[0]
    parts, timings = [snaps.recording.subsample_fields(cfg.output.field_stride)], dict(snaps.timings)
    if cfg.time.steps > done:
        _, rest, t2 = ctx.simulate("full_damped_rest", damped, dy.full_map(damped), snaps.state, cfg.time.steps - done,
                                   setup.recorder(), label="full_damped")
        parts.append(rest)
        timings = {k: timings[k] + t2[k] for k in timings}
    return case_result(dy.Recording.concatenate(parts), timings,
                       attrs={"damping": cfg.damping.snapshot, "kind": "full"})


def undamped_case(ctx: Context, setup):
    """Case (i): the undamped full-order run (late contacts on)."""
    model, cmap = setup.model, dy.full_map(setup.model)
    _, rec, timings = ctx.simulate("full_undamped", model, cmap, dy.initial_state(model, cmap), ctx.config.time.steps,
                                   setup.recorder(), contacts=setup.contacts)
    return case_result(rec, timings, attrs={"damping": ctx.config.damping.run, "kind": "full"})


def run_reduced(ctx: Context, name: str, setup, basis: pod.Basis, full, offline_s: float, jacobi
                ) -> "io.CaseResult":  # noqa: F821
    """Undamped reduced run; dt = k dt_full with k from the reduced stable step (Phi^T K Phi).
    offline_s: the snapshot run and SVD it needed (s); offline_time_s adds the stable step.
    jacobi: () -> the model's `estimate.block_jacobi` for the error estimate (memoised)."""
    cfg = ctx.config
    model = setup.model
    t0 = time.perf_counter()
    rmap = rom.reduced_map(model, basis)
    step = reduced_step(cfg, model, rmap, divides=cfg.output.field_stride)
    k = step.k
    t_step = time.perf_counter() - t0
    rec = setup.recorder(field_stride=cfg.output.field_stride // k, frame_forces=True)
    final, recording, timings = ctx.simulate(name, model, rmap, dy.initial_state(model, rmap), cfg.time.steps // k,
                                             rec, k=k)
    attrs = {"kind": "reduced", "n_modes": basis.n_modes, "k": k, "omega_max_rad_s": step.omega_max,
             "dt_critical_s": step.dt_critical, "offline_time_s": offline_s + t_step}
    per_frame, est = estimated_error(model, rmap, recording, final, jacobi)
    attrs.update(est)
    if full is not None:
        # With the floors of any basis of this size and of this basis on this truth: they
        # separate the basis' and the reduced dynamics' share of the error.
        attrs.update(metrics.reduced_run_errors(full, recording, basis, np.asarray(model.free)))
        uz_full = full.probe_displacement[:, 2]
        uz_rom = recording.probe_displacement[:, 0, 2]
        attrs["peak_uz_ratio"] = float(np.abs(uz_rom).max() / np.abs(uz_full).max())
        # Compare accelerations on the reduced run's time grid (every k-th full step).
        az_full = full.probe_acceleration[::k, 2][: recording.steps.shape[0]]
        az_rom = recording.probe_acceleration[:, 0, 2]
        attrs["hf_power_ratio"] = metrics.high_frequency_ratio(az_rom, az_full, k * model.dt, HF_CUTOFF)
        # Above 10 kHz the full run has resolved vibration modes below the basis' highest frequency
        # as well as noise above it: the split says which part of the ratio a faithful run must keep.
        attrs.update(metrics.high_frequency_split(az_rom, az_full, k * model.dt, HF_CUTOFF,
                                                  step.omega_max / (2 * np.pi)))
        if PAPER_RMSE.get(basis.n_modes) is not None:
            attrs["paper_rmse_percent"] = PAPER_RMSE[basis.n_modes]
    return case_result(recording, timings, modes=basis.modes, pod_values=basis.values, dt=k * model.dt, attrs=attrs,
                       error_estimate=per_frame)


def _series(r) -> dict:
    return dict(time=r.time, acceleration=r.probe_acceleration[:, 2], velocity=r.probe_velocity[:, 2],
                displacement=r.probe_displacement[:, 2], kinetic_energy=r.kinetic_energy)


def _report(ctx: Context, setup, basis: pod.Basis, full, results) -> str:
    cfg = ctx.config
    out = ctx.out_dir
    stem = cfg.name
    dt = setup.model.dt
    rows = [[m, r.attrs.get("rmse_percent", float("nan")), *(r.attrs.get(a) for a in metrics.REDUCED_ERRORS[1:]),
             PAPER_RMSE.get(m), r.attrs["k"], r.attrs["dt_critical_s"] / dt, r.wall_time_s]
            for m, r in ((int(n.removeprefix("rom_m")), r) for n, r in results.items() if n.startswith("rom_m"))]
    figs = []
    if basis is not None:
        figs.append(plots.plot_pod_values(basis.values, out / f"{stem}_fig2_pod_values.png", n=100,
                                          reference={"paper": np.array(PAPER_POV)},
                                          title="First 100 POD values (raw sum of squares over snapshots, m^2); "
                                                "paper: markers"))
        figs.append(plots.plot_mode_shapes(setup.specimen.positions, basis.modes[:, :6], out / f"{stem}_fig3_modes.png",
                                           n=6, view_axes=(1, 2), pod_values=basis.values[:6]))
    series = {name: _series(ctx.read(name)) for name in ("full_undamped", "full_damped") if ctx.done(name)}
    pick = next((n for n in ("rom_m10", *results) if n in results), None)
    if pick:
        series[pick] = _series(results[pick])
    if series:
        figs.append(plots.plot_probe_histories(next(iter(series.values()))["time"], series,
                                               out / f"{stem}_fig4_probe.png",
                                               title="Probe P (z) and total kinetic energy (paper Fig. 4)"))
    if rows:
        figs.append(plots.plot_table_bars([r[0] for r in rows], [r[1] for r in rows],
                                          [r[5] if r[5] is not None else np.nan for r in rows],
                                          out / f"{stem}_table2_rmse.png", ylabel="RMSE (%)", xlabel="modes"))
    pov = report.markdown_table(["mode", "POD value (ours, m^2)", "ours / ours[0]", "paper", "paper / paper[0]"],
                                [[i + 1, basis.values[i], basis.values[i] / basis.values[0], PAPER_POV[i],
                                  PAPER_POV[i] / PAPER_POV[0]] for i in range(min(6, basis.values.size))]
                                ) if basis is not None else "(no damped snapshot run in this invocation)"
    extra = [[n, r.attrs.get("k"), *(r.attrs.get(a) for a in metrics.REDUCED_ERRORS), r.attrs.get("error_estimate_percent"),
              r.attrs.get("peak_uz_ratio"),
              *(r.attrs.get(a) for a in ("hf_power_ratio", "hf_power_floor", "hf_noise_ratio")),
              r.wall_time_s, r.attrs.get("offline_time_s"), *metrics.speed_ups(full, r)]
             for n, r in results.items()]
    table2 = report.markdown_table(["modes", "RMSE % (ours)", "lower bound % (best m-mode basis)",
                                    "projection % (this basis)", "global error %", "RMSE % (paper)",
                                    "k = dt_r/dt", "dt_crit/dt", "wall s"], rows)
    table_x = report.markdown_table(["case", "k", "RMSE %", "lower bound %", "projection %", "global %",
                                     "estimated RMSE % (from the reduced run alone: docs/rom-accuracy.md)",
                                     "peak |u_z| ratio", "power > 10 kHz ratio",
                                     "its floor (full run's share below f_max)", "power > f_max ratio", "wall s",
                                     "offline s",
                                     "speed-up vs full (online)", "speed-up vs full (end to end)"], extra)
    sections = [("Table 2: RMSE vs number of modes (Eq. 24, fields every output.field_stride steps). The lower "
                 "bound is the Eq. 24 error of the best m-dimensional basis for the full undamped run itself "
                 "(metrics.rmse_lower_bound_percent): no reduced run of that size can go below it; the projection "
                 "is the Eq. 24 error of the truth projected onto the basis used (metrics.projection_rmse_percent): "
                 "no run in that basis can go below it; the global error is sqrt(sum_t |e_t|^2 / sum_t |u_t|^2)",
                 table2, []),
                ("POD values (first six; snapshot matrix of the damped run's first steps, m)", pov, []),
                ("Reduced runs vs full undamped", table_x, []),
                ("Figures", "Fig. 2 POD values, Fig. 3 first six modes, Fig. 4 probe P histories, Table 2 as bars.", figs)]
    report.write_report(out / f"{stem}.md", "Application 1: cantilevered beam", sections)
    return "\n".join(["", "Table 2 (RMSE, %)", table2, "", table_x])
