"""Application 3: uniaxial tension and compression with adaptive mode updates (paper section 5,
Figs. 12-14).

Cases:
- `full`: the full-order run;
- `rom_fixed_m<m>`: reduced order from t = 0 with the m-mode POD basis of the first
  adaptive.fixed_snapshot_steps displacement fields (every step) of the full run, no updates, and
  the a-posteriori estimate of its field error (`app.estimates`, as the beam's and plate's);
- `adaptive_T<T>`: cyclic mode updates, cycles of T steps whose first adaptive.n_snapshots steps
  run full order (paper section 5.1; `reduced.adaptive.run_cyclic`), adaptive.modes modes, plus
  (adaptive.lifting, beyond the paper) the static lifting of the end motion in every basis;
- `adaptive_indicator`: updates when the damage-growth indicator passes
  adaptive.indicator_tolerance (`reduced.adaptive.run_indicator`).
With rotations both adaptive schedules run full order wherever a snapshot window rolls past
adaptive.rolling_tolerance (`reduced.adaptive.rolling_ratio`).

Conventions: stress = -F_y / (pi R^2), with F_y the y component of the bond force that the loaded
spheres (y = +L/2) receive from the rest of the specimen, so that tension is POSITIVE (the
specimen pulls the end back, F_y < 0) and compression negative (Pa); strain = end displacement /
L, positive in tension (1). Step n pairs the force computed from u(t_n) with the end displacement
u_p(t_n), as in the packaged YADE reference jaxdem_pod/data/yade_beam_tension.npz (whose raw stress is
F_y / (pi R^2), negative in tension). The peak stress is the extreme in the loading direction (max in
tension, min in compression): after fracture the free end rebounds and the stress of the opposite
sign can be larger in magnitude. The config is declared in `app.uniaxial_config`.
"""
from __future__ import annotations

import functools
import time
from importlib import resources

import numpy as np

from ..dem import dynamics as dy
from ..reduced import adaptive as ad
from ..reduced import estimate, pod, rom
from . import metrics, plots, report
from .build import build_setup
from .estimates import estimated_error
from .experiments import Context, case_result

# The YADE run of the tension set-up (tests/yade/beam_reference.py tension), shipped with the package.
YADE_TENSION = resources.files("jaxdem_pod") / "data" / "yade_beam_tension.npz"


def case_names(config) -> list[str]:
    a = config.adaptive
    names = ["full"] + [f"rom_fixed_m{m}" for m in a.fixed_modes] + [f"adaptive_T{t}" for t in a.cycle_steps]
    if a.indicator:
        names.append("adaptive_indicator")
    return names


def stress_strain(config, rec: dy.Recording) -> tuple[np.ndarray, np.ndarray]:
    """(stress [n] Pa, tension positive; strain [n] 1) of a recording whose recorder's only group
    is the loaded end (see the module docstring)."""
    u = config.uniaxial
    stress = -rec.group_force[:, 0, 1] / (np.pi * u.radius ** 2)
    strain = u.end_velocity * rec.time / u.length
    return stress, strain


def peak(config, stress, strain) -> tuple[float, float]:
    """(peak stress Pa, strain there): the extreme in the loading direction."""
    sign = 1.0 if config.uniaxial.mode == "tension" else -1.0
    i = int(np.argmax(sign * np.asarray(stress)))
    return float(stress[i]), float(strain[i])


def _result(ctx: Context, rec: dy.Recording, timings: dict, attrs: dict, full=None, **kw):
    cfg = ctx.config
    stress, strain = stress_strain(cfg, rec)
    p, e = peak(cfg, stress, strain)
    attrs = {"peak_stress_pa": p, "strain_at_peak": e, **attrs}
    if full is not None:
        pf, ef = peak(cfg, full.stress, full.strain)
        attrs.update(curve_l2_error=metrics.curve_l2_error(strain, stress, full.strain, full.stress),
                     peak_stress_error=(p - pf) / pf, strain_at_peak_error=(e - ef) / ef)
    return case_result(rec, timings, stress=stress, strain=strain, attrs=attrs, **kw)


def _add(a: dict, b: dict) -> dict:
    return {k: a.get(k, 0.0) + b.get(k, 0.0) for k in ("wall_time_s", "compile_time_s")}


def first_steps(ctx: Context, setup):
    """The full run's first adaptive.fixed_snapshot_steps steps with every step's field (the
    fixed bases' snapshots): (end state, recording, timings)."""
    model = setup.model
    cmap = dy.full_map(model)
    return ctx.simulate("full_snapshots", model, cmap, dy.initial_state(model, cmap), _fixed_steps(ctx.config),
                        setup.recorder(field_stride=1), contacts=setup.contacts, label="full (snapshots)")


def full_case(ctx: Context, setup, head):
    """Case `full`: ``head`` (`first_steps`) continued to time.steps, fields every
    output.field_stride steps."""
    cfg = ctx.config
    steps, model = cfg.time.steps, setup.model
    state, first, timings = head
    parts = [first.subsample_fields(cfg.output.field_stride)]
    if steps > first.steps.shape[0]:
        _, rest, t2 = ctx.simulate("full", model, dy.full_map(model), state, steps - first.steps.shape[0],
                                   setup.recorder(), contacts=setup.contacts, label="full")
        parts.append(rest)
        timings = _add(timings, t2)
    return _result(ctx, dy.Recording.concatenate(parts), timings, {"kind": "full", "full_order_steps": steps})


def run_fixed(ctx: Context, setup, name: str, basis: pod.Basis, full, jacobi):
    """Case `rom_fixed_m<m>` in `basis`, with its error estimate (`estimated_error`; jacobi: the
    model's memoised `estimate.block_jacobi`)."""
    cfg = ctx.config
    model = setup.model
    rmap = rom.reduced_map(model, basis)
    final, rec, timings = ctx.simulate(name, model, rmap, dy.initial_state(model, rmap), cfg.time.steps,
                                       setup.recorder(frame_forces=True))
    per_frame, est = estimated_error(model, rmap, rec, final, jacobi)
    attrs = {"kind": "reduced", "n_modes": basis.n_modes, "full_order_steps": 0,
             "offline_snapshot_steps": _fixed_steps(cfg), **est}
    if full is not None:  # the field errors the estimate stands for (Eq. 24 and its floors)
        attrs.update(metrics.reduced_run_errors(full, rec, basis, np.asarray(model.free)))
    return _result(ctx, rec, timings, attrs, full, modes=basis.modes, pod_values=basis.values, error_estimate=per_frame)


def _adaptive_result(ctx: Context, out: ad.AdaptiveRun, attrs: dict, full):
    sw = out.switches
    # The run's wall time includes its updates (POD, switches, stable steps), done between stretches.
    timings = {**out.timings, "wall_time_s": out.timings["wall_time_s"] + out.timings["update_time_s"]}
    attrs = {**attrs, "full_order_steps": out.full_order_steps, "n_updates": len(out.bases),
             "update_time_s": out.timings["update_time_s"],
             "max_switch_ke_jump": max((s.ke_jump for s in sw), default=0.0),
             "max_switch_u_jump": max((s.u_jump for s in sw), default=0.0)}
    extra = {"phase_start": np.array([p.start for p in out.phases]),
             "phase_full_order": np.array([p.order == "full" for p in out.phases]),
             "phase_step_multiple": np.array([p.k for p in out.phases]),
             "indicator": out.indicator}
    units = {"extra/phase_start": "step", "extra/phase_full_order": "1", "extra/phase_step_multiple": "1",
             "extra/indicator": "step, 1"}
    kw = {}
    if out.error_estimate is not None:
        n3 = out.recording.fields.shape[1] // (2 if ctx.config.model.rotations else 1)  # the displacements
        attrs.update(error_estimate_percent=estimate.eq24_percent(out.error_estimate, out.recording.fields[:, :n3]),
                     error_estimate_time_s=out.timings["error_estimate_time_s"],
                     error_estimate_setup_time_s=out.timings["error_estimate_setup_time_s"])
        kw["error_estimate"] = out.error_estimate
    if ctx.config.model.rotations:
        # The rolling guard's checks (step, rotation / translation increment of the window).
        extra["rolling"] = out.rolling
        units["extra/rolling"] = "step, 1"
        attrs["rolling_tolerance"] = ctx.config.adaptive.rolling_tolerance
    return _result(ctx, out.recording, timings, attrs, full, extra=extra, units=units, **kw)


def end_lifting(model) -> np.ndarray:
    """[3N, 1]: the static lifting (`rom.static_lifting`, undamaged state) of the loaded end's
    motion, m per m of end displacement."""
    d = np.asarray(model.loads.displacement(model.dt) - model.loads.displacement(0.0))
    state = dy.initial_state(model, dy.full_map(model))
    return rom.static_lifting(model, state, d / np.abs(d).max())[:, None]


def run_adaptive(ctx: Context, setup, name: str, full, cycle_steps: int | None, jacobi, lifting=None,
                 offline_s: float = 0.0):
    """Cyclic (cycle_steps given) or indicator-driven updates through the runner's `simulate`;
    `lifting` ([3N, e] or None) joins every updated basis; offline_s: the time it took (s);
    jacobi: the model's memoised `estimate.block_jacobi` (the reduced stretches' error estimates)."""
    cfg, a = ctx.config, ctx.config.adaptive
    model = setup.model
    cmap = dy.full_map(model)

    def simulate(model, cmap, state, n_steps, recorder, label, k=1):
        case = label.replace("/", "_").replace("@", "_")
        return ctx.simulate(case, model, cmap, state, n_steps, recorder, label=label, k=k)

    common = dict(n_snapshots=a.n_snapshots, n_modes=a.modes, simulate=simulate, label=name, lifting=lifting,
                  max_step_multiple=a.max_step_multiple, rolling_tolerance=a.rolling_tolerance, estimate_error=jacobi)
    state = dy.initial_state(model, cmap)
    if cycle_steps is not None:
        out = ad.run_cyclic(model, state, cfg.time.steps, setup.recorder(), cycle_steps=cycle_steps, **common)
        attrs = {"kind": "adaptive", "offline_time_s": offline_s, "cycle_steps": cycle_steps, "n_modes": a.modes, "lifting": lifting is not None,
                 "max_step_multiple": a.max_step_multiple}
    else:
        out = ad.run_indicator(model, state, cfg.time.steps, setup.recorder(), tolerance=a.indicator_tolerance,
                               **common)
        attrs = {"kind": "adaptive_indicator", "offline_time_s": offline_s, "indicator_tolerance": a.indicator_tolerance, "n_modes": a.modes,
                 "lifting": lifting is not None, "max_step_multiple": a.max_step_multiple}
    return _adaptive_result(ctx, out, attrs, full)


def yade_check(config, full) -> dict | None:
    """Full-order tension run against the YADE reference (same beam, load and dt), when it applies."""
    if config.uniaxial.mode != "tension":
        return None
    with YADE_TENSION.open("rb") as f:
        ref = dict(np.load(f))
    n = min(len(ref["stress"]), len(full.stress))
    y_stress, y_strain = -ref["stress"][:n], ref["strain"][:n]
    if not np.allclose(y_strain, full.strain[:n], rtol=1e-9, atol=1e-15):
        return None
    py, ey = peak(config, y_stress, y_strain)
    p, e = peak(config, full.stress[:n], full.strain[:n])
    return {"peak_stress_pa": p, "yade_peak_stress_pa": py, "strain_at_peak": e, "yade_strain_at_peak": ey,
            "curve_l2_error": metrics.curve_l2_error(full.strain[:n], full.stress[:n], y_strain, y_stress),
            "strain": y_strain, "stress": y_stress}


def run(ctx: Context) -> str:
    cfg, a = ctx.config, ctx.config.adaptive
    setup = build_setup(cfg)
    fixed = {f"rom_fixed_m{m}": m for m in a.fixed_modes}
    # The full run's first steps are the full case's beginning and the fixed bases' snapshots.
    head = first_steps(ctx, setup) if not ctx.done("full") or any(ctx.pending(n) for n in fixed) else None
    full = ctx.case("full", lambda: full_case(ctx, setup, head), needed=True)
    results = {"full": full}
    jacobi = functools.cache(lambda: estimate.block_jacobi(setup.model))
    for name, m in fixed.items():
        results[name] = ctx.case(name, lambda: run_fixed(
            ctx, setup, name, pod.pod_basis(head[1].fields, np.asarray(setup.model.free), n_modes=m), full, jacobi))
    lifting = functools.cache(lambda: _timed(lambda: end_lifting(setup.model)) if a.lifting else (None, 0.0))
    runs = {f"adaptive_T{t}": t for t in a.cycle_steps} | ({"adaptive_indicator": None} if a.indicator else {})
    for name, t in runs.items():
        # Every adaptive case needs the lifting: each counts its time as offline, though it is computed once.
        results[name] = ctx.case(name, lambda: run_adaptive(ctx, setup, name, full, t, jacobi, *lifting()))
    return _report(ctx, {n: r for n, r in results.items() if r is not None}, yade_check(cfg, full))


def _report(ctx: Context, results: dict, yade: dict | None) -> str:
    cfg = ctx.config
    out, stem, mode = ctx.out_dir, cfg.name, cfg.uniaxial.mode
    full = results["full"]
    fixed = {n: r for n, r in results.items() if n.startswith("rom_fixed")}
    adaptive = {n: r for n, r in results.items() if n.startswith("adaptive")}
    ref = {"full": (full.strain, full.stress)}
    if yade is not None:
        ref["YADE (full order)"] = (yade["strain"], yade["stress"])
    figs = [
        plots.plot_stress_strain({**ref, **{n: (r.strain, r.stress) for n, r in fixed.items()}},
                                 out / f"{stem}_fig12_fixed_basis.png",
                                 title=f"{mode}: fixed bases (first {_fixed_steps(cfg)} steps) vs full order (Fig. 12)"),
        plots.plot_stress_strain({"full": (full.strain, full.stress), **{n: (r.strain, r.stress) for n, r in adaptive.items()}},
                                 out / f"{stem}_fig13_adaptive.png",
                                 title=f"{mode}: adaptive mode updates vs full order (Fig. 13)"),
        plots.plot_time_series(full.time, {n: (r.time, np.abs(r.probe_displacement[:, 1])) for n, r in results.items()},
                               out / f"{stem}_fig14_probe_uy.png", ylabel="|u_y| of P [m]",
                               title=f"{mode}: |u_y| of probe P (Fig. 14)"),
    ]
    rows = [[n, r.attrs["peak_stress_pa"] / 1e6, r.attrs["strain_at_peak"] * 1e3,
             r.attrs.get("peak_stress_error"), r.attrs.get("strain_at_peak_error"), r.attrs.get("curve_l2_error"),
             r.attrs.get("error_estimate_percent"), r.attrs["full_order_steps"], r.attrs.get("n_updates"), r.wall_time_s,
             r.compile_time_s,
             r.attrs.get("offline_time_s"), *(metrics.speed_ups(full, r) if r is not full else (None, None))]
            for n, r in results.items()]
    table = report.markdown_table(["case", "peak stress [MPa]", "strain at peak [1e-3]", "peak error (rel.)",
                                   "strain-at-peak error (rel.)", "curve L2 error vs full",
                                   "estimated field RMSE % (fixed bases, from the reduced run alone)", "full-order steps",
                                   "bases built", "wall s", "compile s", "offline s", "online speed-up",
                                   "end-to-end speed-up"], rows)
    sections = [("Cases vs the full-order run", table, [])]
    lines = ["", table]
    if yade is not None:
        text = (f"Full-order peak {yade['peak_stress_pa'] / 1e6:.6g} MPa at strain {yade['strain_at_peak']:.4g}; "
                f"YADE {yade['yade_peak_stress_pa'] / 1e6:.6g} MPa at {yade['yade_strain_at_peak']:.4g}; "
                f"curve L2 difference {yade['curve_l2_error']:.3g}.")
        sections.append(("Full order vs YADE (jaxdem_pod/data/yade_beam_tension.npz)", text, []))
        lines += ["", text]
    sections.append(("Figures", "Fig. 12 fixed bases, Fig. 13 adaptive updates, Fig. 14 |u_y| of P.", figs))
    report.write_report(out / f"{stem}.md", f"Application 3: uniaxial {mode}", sections)
    return "\n".join(lines)


def _timed(compute):
    """(compute(), its wall time in s)."""
    t0 = time.perf_counter()
    return compute(), time.perf_counter() - t0


def _fixed_steps(config) -> int:
    return min(config.adaptive.fixed_snapshot_steps, config.time.steps)
