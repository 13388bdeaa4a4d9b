"""Energy-conserving sampling and weighting (ECSW) over CPM slots: the hyper-reduced model.

The reduced force is a sum over slots e (bonds and late-contact slots) of their projected
contributions, f_q = Phi^T f = sum_e g_e with g_e = (Phi_i - Phi_j)^T F_e, F_e the slot's force on
sphere i (N) and Phi_i the three rows of the basis for sphere i. With rotations (`Model.rotations`,
DOFs [u; r theta]) the slot's torques enter too: g_e += R_i^T T_e,i / r_i + R_j^T T_e,j / r_j, R_i
the three rotation rows of sphere i (the generalised force of r theta is T / r, dem.assembly). ECSW (Farhat et al. 2014) keeps a
small set E of slots with weights w_e >= 0 such that, over training snapshots t,

    || sum_e w_e g_e(t) - sum_e g_e(t) ||  <=  tau || sum_e g_e(t) ||            (norm over t and modes)

found by a sparse non-negative least-squares fit. Because each kept slot's force is that of a real
CPM slot with its cross-section scaled by w_e (the force is area * stress), the weighted sum is the
power of a weighted sub-assembly of bonds: the reduced dynamics stays that of a mechanical system
and its (weighted) bond energy is bounded in an undamped run.

Online the hyper-reduced model is a *sub-model*: only the spheres the kept slots touch (plus the
probes, the prescribed spheres and a few spheres that make q recoverable from the recorded fields),
renumbered; the kept slots with area w_e A_e; the loads restricted to those DOFs; and a
`ReducedMap` with the basis rows of those spheres but the FULL reduced mass Phi^T M Phi. So the
paper's Eqs. 20-22 are integrated by the same `dem.dynamics.simulate`, with f_q replaced by the
weighted sampled sum; a step costs O(|E| m) instead of O(n_bonds m).
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from ..dem import slots as sl
from ..dem import dynamics as dy
from . import rom
from .rom import ReducedMap


def slot_contributions(basis, slots: sl.Slots, force, torque=None) -> jax.Array:
    """g_e = (Phi_i - Phi_j)^T F_e [S, m] (N) for slot forces F_e on sphere i ((x, y, z) of [S] or
    [S, 3]; cpm-law 4.14). With rotations (basis [6N, m]): torque, the slot's (T_i / r_i, T_j / r_j)
    (N, `SlotOutputs.torque`: the law returns the torques over the radii) add R_i^T T_i / r_i +
    R_j^T T_j / r_j."""
    force = sl.stack3(force) if isinstance(force, tuple) else force
    g = -jnp.einsum("sk,skm->sm", force, rom.slot_differences(basis, slots))
    if torque is None:
        return g
    basis = jnp.asarray(basis)
    n = basis.shape[0] // 6
    rot = basis[3 * n:].reshape(n, 3, -1)
    for idx, t in zip((slots.i, slots.j), torque):
        g = g + jnp.einsum("sk,skm->sm", sl.stack3(t), rot[idx])
    return g


@functools.partial(jax.jit, static_argnames=("k", "n_frames", "stride"))
def _training_scan(model, cmap, basis, state, k, n_frames, stride):
    recorder = dy.make_recorder(model.n_spheres, energy=False)
    step = functools.partial(dy.leapfrog_step, model, cmap, recorder, k)

    def frame(s, _):
        # The slot forces the next step will apply: the same force call as in leapfrog_step.
        _, _, _, (out_b, out_c), _ = dy.step_force(model, cmap, s, k)
        # out.torque is None without rotations.
        g = jnp.concatenate([slot_contributions(basis, model.bonds, out_b.force, out_b.torque),
                             slot_contributions(basis, model.contacts, out_c.force, out_c.torque)])
        s, _ = jax.lax.scan(lambda c, _: step(c), s, None, length=stride)
        return s, g

    return jax.lax.scan(frame, state, None, length=n_frames)


def training_contributions(model: dy.Model, cmap, basis, state: dy.State, n_steps: int, stride: int,
                           *, k: int = 1) -> np.ndarray:
    """Replay a run (any coordinate map: e.g. the damped full-order snapshot run, or the plain
    reduced run) for n_steps steps of size k dt and return the slot contributions g_e(t) [T, S, m] (N)
    at every stride-th step, T = n_steps // stride. Slots are the model's bonds, then its contacts;
    the bond history is the run's own, so damage along the training run is seen by the fit."""
    if stride < 1 or n_steps < stride:
        raise ValueError(f"training: need 1 <= stride <= steps (got stride {stride}, steps {n_steps})")
    _, g = _training_scan(model, cmap, jnp.asarray(basis), state, k, n_steps // stride, stride)
    return np.asarray(g)


@dataclasses.dataclass(frozen=True)
class Sampling:
    """ECSW result: indices of the kept slots (into bonds ++ contacts), their weights w_e >= 0
    (dimensionless), the tolerance tau asked for and the relative residual reached on the training set."""

    slots: np.ndarray
    weights: np.ndarray
    tolerance: float
    residual: float
    n_slots: int


def sparse_nnls(a: np.ndarray, b: np.ndarray, tolerance: float, max_active: int | None = None, *,
                start=(), growth: float = 0.25):
    """Greedy active-set NNLS min ||a w - b||, w >= 0, stopped as soon as ||a w - b|| <= tolerance
    ||b|| (the sparse variant ECSW uses). Returns (w, relative residual).

    Each iteration adds the columns of largest positive gradient a^T (b - a w): one at first, then
    up to `growth` times the active-set size at once (so a fit of p columns takes O(log p)
    gradient evaluations, the dominant cost, instead of p), solves the least-squares problem on
    the active set, and steps back to the feasible set dropping the columns whose weight hits zero
    (Lawson-Hanson). `start`: columns to begin with (a warm start, e.g. the previous fit's set);
    those with a non-positive least-squares weight are dropped first. The active set is kept as a QR
    factorisation grown column by column (Gram-Schmidt, re-orthogonalised) and downdated by Givens
    rotations, never refactorised.
    """
    rows, n = a.shape
    b_norm = float(np.linalg.norm(b))
    w = np.zeros(n)
    if b_norm == 0.0:
        return w, 0.0
    max_active = min(rows, n) if max_active is None else max_active
    active: list[int] = []
    q = np.zeros((rows, 0))
    r = np.zeros((0, 0))

    def add(q, r, j):
        col = a[:, j].copy()
        for _ in range(2):  # twice is enough for orthogonality to round-off (Kahan-Parlett)
            col -= q @ (q.T @ col)
        nrm = np.linalg.norm(col)
        if nrm <= 1e-13 * np.linalg.norm(a[:, j]):
            return q, r, False  # in the span of the active set
        r = np.block([[r, (q.T @ a[:, j])[:, None]], [np.zeros((1, r.shape[1])), np.array([[nrm]])]])
        return np.hstack([q, (col / nrm)[:, None]]), r, True

    def solve(q, r):
        return scipy.linalg.solve_triangular(r, q.T @ b) if r.size else np.zeros(0)

    def drop(q, r, active, keep):
        for pos in np.flatnonzero(~keep)[::-1]:
            q, r = scipy.linalg.qr_delete(q, r, int(pos), which="col")
            q, r = q[:, :r.shape[1]], r[:r.shape[1]]  # stay economic (a square q keeps a spare column)
        return q, r, [c for c, kk in zip(active, keep) if kk]

    for j in dict.fromkeys(int(c) for c in start):
        q, r, ok = add(q, r, j)
        active += [j] if ok else []
    z = solve(q, r)
    while np.any(z <= 0):  # a warm start: no feasible point to step back to, so drop and refit
        q, r, active = drop(q, r, active, z > 0)
        z = solve(q, r)
    w[active] = z
    residual = b - a[:, active] @ z if active else b.copy()
    single = False  # after a batch that made no progress, add one column at a time (Lawson-Hanson)
    for _ in range(4 * n + 10):  # LH terminates in exact arithmetic; the cap guards round-off cycles
        if np.linalg.norm(residual) <= tolerance * b_norm or len(active) >= max_active:
            break
        grad = a.T @ residual
        grad[active] = -np.inf
        batch = 1 if single else max(1, min(int(growth * len(active)), max_active - len(active)))
        floor = 1e-14 * float(np.abs(grad[np.isfinite(grad)]).max(initial=0.0))
        picks = [int(j) for j in np.argsort(grad)[::-1][:batch] if grad[j] > floor]
        new = []
        for j in picks:
            q, r, ok = add(q, r, j)
            if ok:
                active.append(j)
                new.append(j)
        if not new:
            break  # no column improves the fit
        before = float(np.linalg.norm(residual))
        z = solve(q, r)
        while np.any(z <= 0):
            wa = w[active]
            fresh = np.isin(active, new)
            if np.any(fresh & (z <= 0)):
                # A column that entered at zero weight and wants a negative one: it goes back out.
                q, r, active = drop(q, r, active, ~(fresh & (z <= 0)))
                new = [j for j in new if j in active]
                z = solve(q, r)
                continue
            # Step back to the boundary of the feasible set and drop the columns that hit zero.
            neg = z <= 0
            alpha = np.min(wa[neg] / (wa[neg] - z[neg]))
            wa = wa + alpha * (z - wa)
            keep = (wa > 1e-14 * max(1.0, float(wa.max()))) | (fresh & (z > 0))
            w[active] = np.where(keep, wa, 0.0)
            q, r, active = drop(q, r, active, keep)
            z = solve(q, r)
        w[:] = 0.0
        w[active] = z
        residual = b - a[:, active] @ z
        progress = float(np.linalg.norm(residual)) < before * (1 - 1e-13)
        if single and not progress:
            break  # round-off: nothing left to gain
        single = not progress
    return w, float(np.linalg.norm(residual) / b_norm)


def fit_weights(contributions: np.ndarray, tolerance: float, max_active: int | None = None, *,
                start: "Sampling | None" = None) -> Sampling:
    """ECSW weights from training contributions g_e(t) [T, S, m] (N): the target is the unweighted
    sum sum_e g_e(t), stacked over snapshots and modes. tolerance 0 keeps every slot with weight 1
    (the plain reduced model, exactly). `start`: an earlier fit whose slots begin the active set
    (incremental retraining after a basis update)."""
    if tolerance < 0:
        raise ValueError(f"hyper_reduction.tolerance: must be >= 0 (got {tolerance})")
    t, s, m = contributions.shape
    if tolerance == 0:
        return Sampling(slots=np.arange(s), weights=np.ones(s), tolerance=0.0, residual=0.0, n_slots=s)
    a = np.ascontiguousarray(np.transpose(contributions, (0, 2, 1)).reshape(t * m, s))
    b = a.sum(axis=1)
    w, res = sparse_nnls(a, b, tolerance, max_active, start=() if start is None else start.slots)
    keep = np.flatnonzero(w > 0)
    return Sampling(slots=keep, weights=w[keep], tolerance=float(tolerance), residual=res, n_slots=s)


@dataclasses.dataclass(frozen=True)
class SubModel:
    """The hyper-reduced model: `model` and `cmap` run with `dy.simulate`; `spheres` [n] are the
    full-model indices of its spheres (sub-model sphere a is full sphere spheres[a]; padding spheres,
    fixed and unbonded, come after them); `bonds_kept`, `contacts_kept`: the full-model slots its
    first bond and contact slots are (padding slots after them); `recover` [m, n_obs] maps the
    sub-model's free displacements at `observed` DOFs minus u_ref to q (least squares; exact
    because the observed rows of Phi have full column rank); `key_recover` [m, m] does the same
    from the m DOFs `key_dofs` alone (the pivots of Phi^T, whose spheres the sub-model keeps)."""

    model: dy.Model
    cmap: ReducedMap
    spheres: np.ndarray
    observed: np.ndarray
    recover: np.ndarray
    bonds_kept: np.ndarray
    contacts_kept: np.ndarray
    key_dofs: np.ndarray
    key_recover: np.ndarray

    @property
    def n_bonds(self) -> int:
        return int(self.bonds_kept.size)

    @property
    def n_contacts(self) -> int:
        return int(self.contacts_kept.size)

    def recorder(self, recorder: dy.Recorder) -> dy.Recorder:
        """The full model's recorder restricted to the sub-model (probes renumbered, groups cut)."""
        index = np.full(int(np.asarray(recorder.groups).shape[1]), -1, np.int64)
        index[self.spheres] = np.arange(self.spheres.size)
        probes = index[np.asarray(recorder.probe_dofs)[:, 0] // 3]
        if np.any(probes < 0):
            raise ValueError("hyper-reduction: a probe sphere is not in the sub-model; pass it to sub_model")
        groups = np.zeros((np.asarray(recorder.groups).shape[0], self.model.n_spheres))
        groups[:, : self.spheres.size] = np.asarray(recorder.groups)[:, self.spheres]
        return dy.Recorder(probe_dofs=jnp.asarray(3 * probes[:, None] + np.arange(3)[None, :], jnp.int32),
                           groups=jnp.asarray(groups), field_stride=recorder.field_stride, energy=recorder.energy,
                           work=recorder.work)

    def coordinates(self, fields) -> np.ndarray:
        """q [F, m] from the sub-model's recorded fields [F, 3n] (m)."""
        f = np.asarray(fields).reshape(len(fields), -1)
        u_ref = np.asarray(self.cmap.u_ref)
        return (f[:, self.observed] - u_ref[self.observed]) @ self.recover.T

    def full_dofs(self, dofs, n_full: int) -> np.ndarray:
        """The DOF indices in the full model (n_full spheres) of sub-model DOFs: translations 3a + c,
        and with rotations the rotation rows 3 n_sub + 3a + c, of sub sphere a = full sphere spheres[a]."""
        dofs = np.asarray(dofs)
        n_sub = self.model.n_spheres
        local = dofs % (3 * n_sub)
        return (dofs >= 3 * n_sub) * 3 * n_full + 3 * self.spheres[local // 3] + local % 3

    def state(self, state: dy.State) -> dy.State:
        """The sub-model's state from a reduced state of the full model in the same basis: the same
        q, qdot and step, the kept slots' histories (padding slots start empty)."""
        def cut(hist, kept, fresh):
            return jax.tree.map(lambda f, h: f.at[: kept.size].set(h[kept]), fresh, hist)
        return dataclasses.replace(state, bonds=cut(state.bonds, self.bonds_kept, sl.bond_history(self.model.bonds)),
                                   contacts=cut(state.contacts, self.contacts_kept,
                                                sl.empty_history(self.model.contacts)))

    def merge(self, state: dy.State, sub_state: dy.State) -> dy.State:
        """A reduced state of the full model: `state`'s slot histories with the kept slots' replaced
        by the sub-model's, and the sub-model's q, qdot and step."""
        def put(hist, kept, sub_hist):
            return jax.tree.map(lambda h, s: h.at[kept].set(s[: kept.size]), hist, sub_hist)
        return dataclasses.replace(sub_state, bonds=put(state.bonds, self.bonds_kept, sub_state.bonds),
                                   contacts=put(state.contacts, self.contacts_kept, sub_state.contacts))


def sub_model(model: dy.Model, rmap: ReducedMap, sampling: Sampling, keep_spheres=(),
              capacity: tuple[int, int, int] | None = None) -> SubModel:
    """Build the hyper-reduced sub-model of `model` in the reduced map `rmap` (see module docstring).

    keep_spheres: full-model spheres that must be in it besides those of the kept slots (probes).
    Every prescribed sphere is kept too, so the recorded kinetic energy (which includes the
    prescribed spheres, experiments.md) is the full model's. Late-contact slots keep their t = 0
    candidates (the plain reduced run does not rebuild them either). capacity: (bond slots,
    contact slots, spheres) to pad to with inert slots and fixed unbonded spheres, so that
    sub-models of different samplings share one compiled program (raises ValueError when the
    sampling does not fit).
    """
    n = model.n_spheres
    nb = model.bonds.size
    phi = np.asarray(rmap.basis)
    free = np.asarray(model.free)
    sel_b = sampling.slots < nb
    bonds_keep, bonds_w = sampling.slots[sel_b], sampling.weights[sel_b]
    cont_keep, cont_w = sampling.slots[~sel_b] - nb, sampling.weights[~sel_b]
    # m DOFs where Phi is best conditioned (pivoted QR of Phi_f^T): their spheres make q recoverable.
    free_dofs = np.flatnonzero(free)
    piv = scipy.linalg.qr(phi[free_dofs].T, pivoting=True, mode="r")[1]
    recon = free_dofs[piv[: phi.shape[1]]] % (3 * n) // 3  # DOF 3N + k is a rotation of sphere k // 3
    spheres = np.unique(np.concatenate([
        np.asarray(model.bonds.i)[bonds_keep], np.asarray(model.bonds.j)[bonds_keep],
        np.asarray(model.contacts.i)[cont_keep], np.asarray(model.contacts.j)[cont_keep],
        np.flatnonzero(~free[:3 * n].reshape(n, 3).all(axis=1)), recon, np.asarray(keep_spheres, np.int64),
    ]).astype(np.int64))
    # At least one (inert) contact slot so that every array of the step keeps a non-zero size.
    cap_b, cap_c, cap_n = capacity or (bonds_keep.size, max(1, cont_keep.size), spheres.size)
    if bonds_keep.size > cap_b or cont_keep.size > cap_c or spheres.size > cap_n:
        raise ValueError(f"hyper-reduction: the sampling ({bonds_keep.size} bonds, {cont_keep.size} contacts, "
                         f"{spheres.size} spheres) exceeds the capacity {capacity}")
    index = np.full(n, -1, np.int64)
    index[spheres] = np.arange(spheres.size)
    dofs = (3 * spheres[:, None] + np.arange(3)[None, :]).ravel()
    pad_n = cap_n - spheres.size

    def padded(a, fill):
        """The sub-model's rows of a full-model DOF array a [3N or 6N, ...] (translations, then the
        rotations with them), each block padded to the capacity with `fill`."""
        blocks = [dofs] if not model.rotations else [dofs, 3 * n + dofs]
        return np.concatenate([np.concatenate([a[b], np.full((3 * pad_n,) + a.shape[1:], fill, a.dtype)])
                               for b in blocks])

    x0 = np.concatenate([np.asarray(model.x0)[spheres], np.zeros((pad_n, 3))])
    radii = np.concatenate([np.asarray(model.radii)[spheres], np.full(pad_n, float(np.asarray(model.radii)[0]))])
    bonds = sl.pad_slots(sl.subset_slots(model.bonds, bonds_keep, index, bonds_w), cap_b)
    contacts = sl.pad_slots(sl.subset_slots(model.contacts, cont_keep, index, cont_w), cap_c)
    lp = model.loads
    loads = dataclasses.replace(
        lp, prescribed=jnp.asarray(padded(np.asarray(lp.prescribed), True)),
        sine_amplitude=jnp.asarray(padded(np.asarray(lp.sine_amplitude).T, 0.0).T),
        velocity=jnp.asarray(padded(np.asarray(lp.velocity), 0.0)))
    volumes = np.concatenate([np.asarray(model.volumes)[spheres], np.full(pad_n, float(np.asarray(model.volumes)[0]))])
    sub = dataclasses.replace(model, x0=jnp.asarray(x0), radii=jnp.asarray(radii), volumes=jnp.asarray(volumes),
                              bonds=bonds, contacts=contacts, loads=loads)
    # Full reduced mass: only the force is hyper-reduced, so the kinetic energy and the stable
    # step are exactly those of the plain reduced model.
    basis = padded(phi, 0.0)
    cmap = rom.with_slots(sub, jnp.asarray(basis), padded(np.asarray(rmap.u_ref), 0.0), rmap.mass, rmap.mass_inv,
                          every_edge=capacity is not None)
    observed = np.flatnonzero(np.asarray(sub.free))
    recover = np.linalg.pinv(basis[observed])
    # The m pivoted DOFs alone determine q too (Phi's rows there are its best-conditioned m x m block).
    key_full = free_dofs[piv[: phi.shape[1]]]
    local = key_full % (3 * n)
    key_dofs = (key_full >= 3 * n) * 3 * cap_n + 3 * index[local // 3] + local % 3
    return SubModel(model=sub, cmap=cmap, spheres=spheres, observed=observed, recover=recover,
                    bonds_kept=bonds_keep, contacts_kept=cont_keep, key_dofs=key_dofs,
                    key_recover=np.linalg.inv(phi[key_full]))


class Capacity:
    """Slot and sphere capacities shared by the sub-models of one run (`sub_model`'s capacity):
    sub-models of equal capacities share one compiled program (the plate's five densities, the
    stretches of an adaptive run). `fit` grows them to `margin` times a sub-model's own sizes when
    it does not fit (a new program then), and keeps them otherwise."""

    def __init__(self, margin: float = 1.3):
        self.margin = float(margin)
        self.value: tuple[int, int, int] | None = None

    def fit(self, model: dy.Model, rmap: ReducedMap, sampling: Sampling, keep_spheres=()) -> SubModel:
        need = sub_model(model, rmap, sampling, keep_spheres)
        size = (need.n_bonds, max(1, need.n_contacts), int(need.spheres.size))
        if self.value is None or any(s > c for s, c in zip(size, self.value)):
            self.value = tuple(int(np.ceil(self.margin * s)) for s in size)
        return sub_model(model, rmap, sampling, keep_spheres, self.value)


def full_fields(model: dy.Model, rmap: ReducedMap, sub: SubModel, recording: dy.Recording) -> np.ndarray:
    """Full-model displacement fields [F, 3N] (m) of a hyper-reduced run: u_f = u_ref + Phi q on the
    free DOFs (q recovered from the sub-model's fields), the loads on the prescribed ones."""
    q = sub.coordinates(recording.fields)
    u = np.asarray(rmap.u_ref)[None, :] + q @ np.asarray(rmap.basis).T
    t = recording.field_steps * float(model.dt)
    up = np.asarray(jax.vmap(model.loads.displacement)(jnp.asarray(t)))
    return np.where(np.asarray(model.free)[None, :], u, up)
