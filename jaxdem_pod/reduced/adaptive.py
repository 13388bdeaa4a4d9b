"""Adaptive mode updates: runs that switch between the full-order and the reduced-order model.

Two schedules over the one leapfrog integrator (`dem.dynamics.simulate`; the reduced model is only
another coordinate map, `rom.ReducedMap`):

- cyclic (paper section 5.1, after Ceccato et al. 2018): cycles of T_cycle steps; the first N_s
  steps of every cycle run full order and record the displacement field u_f(t) at every step (the
  snapshots, paper Eq. 12), then the reduced model (Eqs. 20-22) with the POD basis of those
  snapshots (Eqs. 17-18) runs to the end of the cycle;
- indicator-driven (beyond the paper): the reduced model runs in short chunks; between chunks an
  error indicator is evaluated and, when it passes a tolerance, the run goes back to full order for
  N_s steps and the basis is rebuilt from those snapshots. The indicator is the growth of the mean
  bond damage since the basis was built, Delta mean(omega) (dimensionless, from the damage record
  every step already has): a basis of undamaged snapshots cannot represent the localised strain
  of new cracks. (The mass-weighted fraction of the force outside the basis' span,
  ||M^-1/2 (f - M Phi M_q^-1 Phi^T f)|| / ||M^-1/2 f||, was measured as well: it sits at 0.95-1.0
  through the whole tension run, whatever the actual error, so it cannot drive updates.)

With rotations both schedules also guard against localisation by rolling (`rolling_ratio`): a
full-order snapshot window in which the spheres' rotation increments r Delta theta reach
`rolling_tolerance` times their translation increments Delta u is not followed by a reduced
stretch; the run stays full order (to the end of the cycle, or for another window). In the
compression beam with rotations the ratio is at most 0.055 on the hardening branch (to step
2300) and 0.35-0.9 once the spheres roll in a band (from step 2800): there the motion of the next
50-250 steps lies 40-75 % outside the span of the window's snapshots (all 99 modes, the lifting
and the velocity included), and no basis of them follows the softening (docs/rotations.md 9.5).

Switching keeps the state continuous (`enter_reduced`, `leave_reduced`):

- full -> reduced: the reference displacement is the switch-time field, u_ref = u(t_s), with q = 0,
  so u is carried exactly. The velocity v(t_s - dt/2) is made part of the basis (one extra column,
  orthogonalised against the POD modes), so its mass-weighted projection qdot = M_q^-1 Phi^T M v is
  exact and so is the kinetic energy;
- reduced -> full: u_f = u_ref + Phi q and v_f = Phi qdot (exact);
- bond and contact histories are carried untouched, prescribed DOFs follow the loads in both models.

Units: SI (m, s, kg, N, J). Steps count the model's base dt.
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable

import numpy as np

from ..dem import dynamics as dy
from ..pytree import replace
from . import estimate, hyper, pod, rom
from .switching import Switch, enter_reduced, leave_reduced

# simulate(model, cmap, state, n_steps, recorder, label, k=1) -> (state, recording, timings); the app
# passes its runner's `Context.simulate` (progress, blow-up guard), the default is `dy.simulate`.
Simulate = Callable[..., tuple]


def _plain_simulate(model, cmap, state, n_steps, recorder, label, k=1):
    return dy.simulate(model, cmap, state, n_steps, recorder, k=k)


@dataclasses.dataclass(frozen=True)
class Phase:
    """One stretch of base steps [start, start + steps) in one order; n_modes = 0 for full order;
    k base steps per integrator step."""

    order: str  # "full" or "reduced"
    start: int
    steps: int
    n_modes: int
    k: int = 1


@dataclasses.dataclass
class AdaptiveRun:
    """Result of an adaptive run. recording: the phases' records concatenated (fields every
    recorder.field_stride steps); indicator: [k, 2] rows (step, value) of the checks made;
    bases: the POD bases built at the updates; reduced_bases: the bases [3N, m'] the reduced
    stretches ran in (POD modes, the lifting columns and the switch velocity); rolling: [w, 2] rows
    (step at the end of the window, `rolling_ratio`) of the snapshot windows checked (none without
    a rolling tolerance; the ratio is 0 without rotations); error_estimate: with `estimate_error`,
    [frames] (%, one per field frame of `recording`) the a-posteriori estimate of the error each
    plain reduced stretch adds from its switch state (`reduced.estimate`, start_step the switch),
    0 on full-order frames: what an earlier stretch left in the state is not carried."""

    state: dy.State
    recording: dy.Recording
    phases: list[Phase]
    switches: list[Switch]
    timings: dict
    indicator: np.ndarray
    bases: list[pod.Basis]
    reduced_bases: list[np.ndarray]
    rolling: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    error_estimate: np.ndarray | None = None

    @property
    def full_order_steps(self) -> int:
        return sum(p.steps for p in self.phases if p.order == "full")


def rolling_ratio(model: dy.Model, fields) -> float:
    """||r Delta theta|| / ||Delta u|| (1) over the free DOFs between the first and the last of
    the displacement fields [F, 6N] of a rotating model (translations u then rotations r theta,
    m): how much the spheres roll against how much they move. 0 without rotations."""
    if not model.rotations:
        return 0.0
    free = np.asarray(model.free)
    d = np.where(free, np.asarray(fields[-1]) - np.asarray(fields[0]), 0.0)
    n3 = 3 * model.n_spheres
    move = np.linalg.norm(d[:n3])
    return float(np.linalg.norm(d[n3:]) / move) if move > 0 else 0.0


def _with_stride(recorder: dy.Recorder, stride: int) -> dy.Recorder:
    return replace(recorder, field_stride=int(stride))


class _Runner:
    """Bookkeeping shared by the schedules: phases, switches, records and timings; with
    `hyper_reduction` (a `hyper_stretch.HyperStretches`) the reduced stretches run on its sampled
    sub-models."""

    def __init__(self, model, state, recorder, simulate, n_modes, label, lifting=None, max_step_multiple=1,
                 safety=0.9, hyper_reduction=None, rolling_tolerance=None, estimate_error=None):
        self.model, self.state, self.recorder = model, state, recorder
        # estimate_error: () -> the model's block-Jacobi stiffness (memoised), or None (no estimate).
        self.jacobi = estimate_error
        self.estimates: list[tuple[np.ndarray, np.ndarray]] = []  # (field steps, % per frame) per stretch
        self._stretch_recs: list[dy.Recording] = []
        self.rolling_tolerance = rolling_tolerance
        self.rolling: list[tuple[int, float]] = []
        self.lifting, self.hyper = lifting, hyper_reduction
        self.max_step_multiple, self.safety = int(max_step_multiple), safety
        self.k = 1  # base steps per reduced step of the current basis
        self.simulate, self.n_modes, self.label = simulate, n_modes, label
        self.stride = recorder.field_stride
        self.parts: list[dy.Recording] = []
        self.phases: list[Phase] = []
        self.switches: list[Switch] = []
        self.bases: list[pod.Basis] = []
        self.reduced_bases: list[np.ndarray] = []
        self.timings = {"wall_time_s": 0.0, "compile_time_s": 0.0, "update_time_s": 0.0,
                        "error_estimate_time_s": 0.0, "error_estimate_setup_time_s": 0.0}
        self.rmap = None  # the reduced map while in reduced order
        self.stretch = None  # the hyper-reduced stretch under way
        self._stretch_parts = 0

    @property
    def step(self) -> int:
        return int(self.state.n)

    def _run(self, model, cmap, recorder, n_steps, order, n_modes, k=1):
        """n_steps base steps taken k at a time with `recorder` (its stride in integrator steps)."""
        start = self.step
        state, rec, timings = self.simulate(model, cmap, self.state, n_steps // k, recorder,
                                            f"{self.label}/{order}@{start}", k=k)
        for key in ("wall_time_s", "compile_time_s"):
            self.timings[key] += float(timings.get(key, 0.0))
        self.state = state
        if self.phases and self.phases[-1].order == order and self.phases[-1].n_modes == n_modes \
                and self.phases[-1].k == k and self.phases[-1].start + self.phases[-1].steps == start:
            last = self.phases[-1]
            self.phases[-1] = dataclasses.replace(last, steps=last.steps + n_steps)
        else:
            self.phases.append(Phase(order, start, n_steps, n_modes, k))
        return rec

    def _estimate_stretch(self) -> None:
        """The error estimate of the plain reduced stretch that ends now, from its switch state."""
        if not self._stretch_recs:
            return
        t0 = time.perf_counter()
        jacobi_inv = self.jacobi()
        t1 = time.perf_counter()
        rec = dy.Recording.concatenate(self._stretch_recs)
        # The stretch's first frame is its switch, where the reduced state is exact.
        per_frame, _ = estimate.error_estimate(self.model, self.rmap, rec, (self.state.bonds, self.state.contacts),
                                               jacobi_inv=jacobi_inv, start_step=int(rec.field_steps[0]))
        self.estimates.append((rec.field_steps, per_frame))
        self._stretch_recs = []
        self.timings["error_estimate_setup_time_s"] += t1 - t0
        self.timings["error_estimate_time_s"] += time.perf_counter() - t1

    def _leave(self) -> None:
        if self.rmap is None:
            return
        self._estimate_stretch()
        t0 = time.perf_counter()
        if self.stretch is not None:
            self.state = self.hyper.leave(self.stretch, self.rmap, self.state)
            if self.recorder.sphere_damage:
                # Within a hyper-reduced stretch the unsampled bonds are frozen: their frames get
                # the damage the stretch ends with (damage only grows, so this bounds it above).
                damage = np.asarray(dy.sphere_damage(self.model, self.state.bonds))
                for i in range(self._stretch_parts, len(self.parts)):
                    p = self.parts[i]
                    self.parts[i] = dataclasses.replace(p, sphere_damage=np.tile(damage, (p.field_steps.size, 1)))
            self.stretch = None
        self.state, sw = leave_reduced(self.model, self.rmap, self.state)
        self.timings["update_time_s"] += time.perf_counter() - t0
        self.switches.append(sw)
        self.rmap = None

    def full_snapshots(self, n_steps: int) -> None:
        """n_steps full-order steps recording the field at every step; then the basis of those
        fields and the switch to reduced order (unless the run has ended)."""
        self._leave()
        self._snapshot_start = self.state
        recorder = replace(self.recorder, field_stride=1, slot_forces=self.hyper is not None)
        rec = self._run(self.model, dy.full_map(self.model), recorder, n_steps, "full", 0)
        self._snapshots = rec
        self.parts.append(dataclasses.replace(rec.subsample_fields(self.stride), slot_forces=None))
        return rec

    def rolls(self) -> bool:
        """Whether the last snapshot window rolled past the rolling tolerance (`rolling_ratio`;
        never without rotations, where it is 0), so that no reduced stretch may follow it."""
        if self.rolling_tolerance is None:
            return False
        value = rolling_ratio(self.model, self._snapshots.fields)
        self.rolling.append((self.step, value))
        return value > self.rolling_tolerance

    def to_reduced(self) -> None:
        t0 = time.perf_counter()
        snaps = self._snapshots
        n_modes = min(self.n_modes, snaps.fields.shape[0])
        # Method of snapshots: an eigen-decomposition of the 100 x 100 Gram matrix, ~15x cheaper
        # than an SVD of the snapshots here (NOTES.md, issue 17).
        basis = pod.pod_basis(snaps.fields, np.asarray(self.model.free), n_modes=n_modes, method="snapshots")
        self.bases.append(basis)
        u_switch, _, _ = dy.force_inputs(self.model, dy.full_map(self.model), self.state)
        self.rmap, self.state, sw = enter_reduced(self.model, basis, self.state, self.lifting)
        self.reduced_bases.append(np.asarray(self.rmap.basis))
        self.switches.append(sw)
        self.k = 1
        if self.max_step_multiple > 1:
            # The reduced stable step of this basis at the switch state (Phi^T K Phi by JVPs).
            self.k, _, _ = rom.stable_step_multiple(self.model, self.rmap, safety=self.safety, state=self.state,
                                                    max_multiple=self.max_step_multiple)
        if self.hyper is not None:
            self.stretch = self.hyper.enter(self.rmap, snaps, self._snapshot_start, self.state, u_switch)
            self.state = self.stretch.sub.state(self.state)
            self._stretch_parts = len(self.parts)
        self.timings["update_time_s"] += time.perf_counter() - t0

    def reduced(self, n_steps: int) -> None:
        # Field records at every multiple of the output stride inside this stretch: the stretch's
        # own stride must divide both the output stride and its offset from the last multiple,
        # and the step multiple k must divide that stride and the stretch (else a smaller k).
        stride = math.gcd(self.stride, self.step % self.stride) or self.stride
        fit = math.gcd(stride, n_steps)
        k = max(d for d in range(1, self.k + 1) if fit % d == 0)
        recorder = _with_stride(self.recorder, stride // k)
        n_modes = int(self.rmap.basis.shape[1])
        if self.stretch is None:
            estimating = self.jacobi is not None
            rec = self._run(self.model, self.rmap, replace(recorder, frame_forces=estimating), n_steps, "reduced",
                            n_modes, k)
            if estimating:
                self._stretch_recs.append(rec)
                rec = dataclasses.replace(rec, frame_forces=None)
        else:
            sub = self.stretch.sub
            rec = self._run(sub.model, sub.cmap, sub.recorder(recorder), n_steps, "reduced", n_modes, k)
            rec = dataclasses.replace(rec, fields=hyper.full_fields(self.model, self.rmap, sub, rec),
                                      damage=self.hyper.damage_rows(self.stretch, rec.damage), sphere_damage=None)
        self.parts.append(rec.subsample_fields(self.stride))
        return rec

    def finish(self, indicator=()) -> AdaptiveRun:
        self._leave()
        recording = dy.Recording.concatenate(self.parts)
        per_frame = None
        if self.jacobi is not None:
            per_frame = np.zeros(recording.field_steps.shape[0])
            for steps, values in self.estimates:
                _, mine, theirs = np.intersect1d(recording.field_steps, steps, return_indices=True)
                per_frame[mine] = values[theirs]
        return AdaptiveRun(state=self.state, recording=recording, phases=self.phases, error_estimate=per_frame,
                           switches=self.switches, timings=self.timings,
                           indicator=np.asarray(indicator, float).reshape(-1, 2), bases=self.bases,
                           reduced_bases=self.reduced_bases,
                           rolling=np.asarray(self.rolling, float).reshape(-1, 2))


def run_cyclic(model: dy.Model, state: dy.State, n_steps: int, recorder: dy.Recorder, *, cycle_steps: int,
               n_snapshots: int, n_modes: int, simulate: Simulate = _plain_simulate,
               label: str = "adaptive", lifting=None, max_step_multiple: int = 1, hyper_reduction=None,
               rolling_tolerance: float | None = None, estimate_error=None) -> AdaptiveRun:
    """Cyclic mode updates (paper section 5.1): every cycle of `cycle_steps` steps starts with
    `n_snapshots` full-order steps (snapshots every step), then runs reduced order with their
    `n_modes`-mode POD basis (plus `lifting`, [3N, e] columns such as `rom.static_lifting`, and
    the switch velocity) to the end of the cycle. With max_step_multiple > 1 the reduced stretches
    take k base steps at a time, k the largest multiple within 0.9 x the basis' own stable step
    (2 / omega_max of Phi^T K Phi, Phi^T M Phi at the switch), at most max_step_multiple; their
    records are then every k base steps. With `hyper_reduction` (`hyper_stretch.HyperStretches`)
    the reduced stretches are hyper-reduced, retrained at every update. With `rolling_tolerance`
    (rotating models) a cycle whose snapshots roll past it (`rolling_ratio`) runs full order to its
    end. With `estimate_error` (() -> `estimate.block_jacobi(model)`, memoised) every plain reduced
    stretch gets its error estimate (`AdaptiveRun.error_estimate`). The run starts and ends in full
    order (the returned state is a full-order state)."""
    if not 1 <= n_snapshots <= cycle_steps:
        raise ValueError(f"n_snapshots: must be in 1..cycle_steps = {cycle_steps} (got {n_snapshots})")
    run = _Runner(model, state, recorder, simulate, n_modes, label, lifting, max_step_multiple,
                  hyper_reduction=hyper_reduction, rolling_tolerance=rolling_tolerance, estimate_error=estimate_error)
    done = 0
    while done < n_steps:
        in_cycle = min(cycle_steps, n_steps - done)
        n_full = min(n_snapshots, in_cycle)
        run.full_snapshots(n_full)
        if in_cycle > n_full:
            if run.rolls():
                run.full_snapshots(in_cycle - n_full)
            else:
                run.to_reduced()
                run.reduced(in_cycle - n_full)
        done += in_cycle
    return run.finish()


def run_indicator(model: dy.Model, state: dy.State, n_steps: int, recorder: dy.Recorder, *, n_snapshots: int,
                  n_modes: int, tolerance: float, check_every: int = 30, simulate: Simulate = _plain_simulate,
                  label: str = "indicator", lifting=None, max_step_multiple: int = 1,
                  hyper_reduction=None, rolling_tolerance: float | None = None, estimate_error=None) -> AdaptiveRun:
    """Indicator-driven mode updates: `n_snapshots` full-order steps build a basis, then reduced
    order runs in chunks of `check_every` steps (a multiple of the recorder's field stride keeps
    one compiled chunk shape); after each chunk the indicator, the growth of the mean bond damage
    since the basis was built, is compared with `tolerance` and, when larger, the run returns to
    full order for n_snapshots steps and rebuilds the basis from them (plus `lifting` and the switch
    velocity, the step multiple and `hyper_reduction`, as in `run_cyclic`). With `rolling_tolerance`
    (rotating models) a window whose snapshots roll past it (`rolling_ratio`) is followed by
    another full-order window instead of a reduced stretch; `estimate_error` as in `run_cyclic`.
    indicator rows: (step, value)."""
    run = _Runner(model, state, recorder, simulate, n_modes, label, lifting, max_step_multiple,
                  hyper_reduction=hyper_reduction, rolling_tolerance=rolling_tolerance, estimate_error=estimate_error)
    checks = []
    end = int(state.n) + n_steps
    while run.step < end:
        snap = run.full_snapshots(min(n_snapshots, end - run.step))
        if run.step >= end:
            break
        if run.rolls():
            continue
        built_at = float(snap.damage[-1, 0])
        run.to_reduced()
        while run.step < end:
            rec = run.reduced(min(check_every, end - run.step))
            value = float(rec.damage[-1, 0]) - built_at
            checks.append((run.step, value))
            if value > tolerance:
                break
    return run.finish(checks)
