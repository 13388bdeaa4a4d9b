"""Energy-conserving sampling and weighting (ECSW) over CPM slots: the hyper-reduced model.

The reduced force is a sum over slots e (bonds and late-contact slots) of their projected
contributions, f_q = Phi^T f = sum_e g_e with g_e = (Phi_i - Phi_j)^T F_e, F_e the slot's force on
sphere i (N) and Phi_i the three rows of the basis for sphere i. ECSW (Farhat et al. 2014) keeps a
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

from ..dem import cpm
from ..dem import slots as sl
from ..dem import dynamics as dy
from .rom import ReducedMap


def slot_contributions(basis, slots: sl.Slots, force) -> jax.Array:
    """g_e = (Phi_i - Phi_j)^T F_e [S, m] (N) for slot forces F_e on sphere i ((x, y, z) of [S] or
    [S, 3]; cpm-law 4.14)."""
    phi = basis.reshape(-1, 3, basis.shape[1])
    force = sl.stack3(force) if isinstance(force, tuple) else force
    return jnp.einsum("sk,skm->sm", force, phi[slots.i] - phi[slots.j])


@functools.partial(jax.jit, static_argnames=("k", "n_frames", "stride"))
def _training_scan(model, cmap, basis, state, k, n_frames, stride):
    recorder = dy.make_recorder(model.n_spheres, energy=False)
    step = functools.partial(dy.leapfrog_step, model, cmap, recorder, k)

    def frame(s, _):
        # The slot forces the next step will apply: the same force call as in leapfrog_step.
        _, _, _, _, (out_b, out_c), _ = dy.step_force(model, cmap, s, k)
        g = jnp.concatenate([slot_contributions(basis, model.bonds, out_b.force),
                             slot_contributions(basis, model.contacts, out_c.force)])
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


def sparse_nnls(a: np.ndarray, b: np.ndarray, tolerance: float, max_active: int | None = None):
    """Lawson-Hanson active-set NNLS min ||a w - b||, w >= 0, stopped as soon as
    ||a w - b|| <= tolerance ||b|| (the greedy, sparse variant ECSW uses). Returns (w, relative residual).

    The least-squares problem on the active set is kept as a QR factorisation grown one column at
    a time (Gram-Schmidt, re-orthogonalised) and downdated by Givens rotations when a weight hits
    zero, so a fit with p active columns costs O(rows p^2) and never refactorises.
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
    residual = b.copy()

    def solve(q, r):
        return scipy.linalg.solve_triangular(r, q.T @ b) if r.size else np.zeros(0)

    while np.linalg.norm(residual) > tolerance * b_norm and len(active) < max_active:
        grad = a.T @ residual
        grad[active] = -np.inf
        j = int(np.argmax(grad))
        if grad[j] <= 0:
            break
        col = a[:, j].copy()
        for _ in range(2):  # twice is enough for orthogonality to round-off (Kahan-Parlett)
            col -= q @ (q.T @ col)
        nrm = np.linalg.norm(col)
        if nrm <= 1e-13 * np.linalg.norm(a[:, j]):
            break  # the column is in the span of the active set: no further progress possible
        r = np.block([[r, (q.T @ a[:, j])[:, None]], [np.zeros((1, r.shape[1])), np.array([[nrm]])]])
        q = np.hstack([q, (col / nrm)[:, None]])
        active.append(j)
        z = solve(q, r)
        while np.any(z <= 0):
            # Step back to the boundary of the feasible set and drop the columns that hit zero.
            wa = w[active]
            neg = z <= 0
            alpha = np.min(wa[neg] / (wa[neg] - z[neg]))
            wa = wa + alpha * (z - wa)
            keep = wa > 1e-14 * max(1.0, float(wa.max()))
            w[active] = np.where(keep, wa, 0.0)
            for pos in np.flatnonzero(~keep)[::-1]:
                q, r = scipy.linalg.qr_delete(q, r, int(pos), which="col")
            active = [c for c, kk in zip(active, keep) if kk]
            z = solve(q, r)
        w[:] = 0.0
        w[active] = z
        residual = b - a[:, active] @ z
    return w, float(np.linalg.norm(residual) / b_norm)


def fit_weights(contributions: np.ndarray, tolerance: float, max_active: int | None = None) -> Sampling:
    """ECSW weights from training contributions g_e(t) [T, S, m] (N): the target is the unweighted
    sum sum_e g_e(t), stacked over snapshots and modes. tolerance 0 keeps every slot with weight 1
    (the plain reduced model, exactly)."""
    if tolerance < 0:
        raise ValueError(f"hyper_reduction.tolerance: must be >= 0 (got {tolerance})")
    t, s, m = contributions.shape
    if tolerance == 0:
        return Sampling(slots=np.arange(s), weights=np.ones(s), tolerance=0.0, residual=0.0, n_slots=s)
    a = np.ascontiguousarray(np.transpose(contributions, (0, 2, 1)).reshape(t * m, s))
    b = a.sum(axis=1)
    w, res = sparse_nnls(a, b, tolerance, max_active)
    keep = np.flatnonzero(w > 0)
    return Sampling(slots=keep, weights=w[keep], tolerance=float(tolerance), residual=res, n_slots=s)


@dataclasses.dataclass(frozen=True)
class SubModel:
    """The hyper-reduced model: `model` and `cmap` run with `dy.simulate`; `spheres` [n] are the
    full-model indices of its spheres (sub-model sphere a is full sphere spheres[a]); `recover`
    [m, n_obs] maps the sub-model's free displacements at `observed` DOFs minus u_ref to q (least
    squares; exact because the observed rows of Phi have full column rank)."""

    model: dy.Model
    cmap: ReducedMap
    spheres: np.ndarray
    observed: np.ndarray
    recover: np.ndarray
    n_bonds: int
    n_contacts: int

    def recorder(self, recorder: dy.Recorder) -> dy.Recorder:
        """The full model's recorder restricted to the sub-model (probes renumbered, groups cut)."""
        index = np.full(int(np.asarray(recorder.groups).shape[1]), -1, np.int64)
        index[self.spheres] = np.arange(self.spheres.size)
        probes = index[np.asarray(recorder.probe_dofs)[:, 0] // 3]
        if np.any(probes < 0):
            raise ValueError("hyper-reduction: a probe sphere is not in the sub-model; pass it to sub_model")
        groups = np.asarray(recorder.groups)[:, self.spheres]
        return dy.Recorder(probe_dofs=jnp.asarray(3 * probes[:, None] + np.arange(3)[None, :], jnp.int32),
                           groups=jnp.asarray(groups), field_stride=recorder.field_stride, energy=recorder.energy)

    def coordinates(self, fields) -> np.ndarray:
        """q [F, m] from the sub-model's recorded fields [F, 3n] (m)."""
        f = np.asarray(fields).reshape(len(fields), -1)
        u_ref = np.asarray(self.cmap.u_ref)
        return (f[:, self.observed] - u_ref[self.observed]) @ self.recover.T


def sub_model(model: dy.Model, rmap: ReducedMap, sampling: Sampling, keep_spheres=()) -> SubModel:
    """Build the hyper-reduced sub-model of `model` in the reduced map `rmap` (see module docstring).

    keep_spheres: full-model spheres that must be in it besides those of the kept slots (probes).
    Every prescribed sphere is kept too, so the recorded kinetic energy (which includes the
    prescribed spheres, experiments.md) is the full model's. Late-contact slots keep their t = 0
    candidates (the plain reduced run does not rebuild them either).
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
    recon = free_dofs[piv[: phi.shape[1]]] // 3
    spheres = np.unique(np.concatenate([
        np.asarray(model.bonds.i)[bonds_keep], np.asarray(model.bonds.j)[bonds_keep],
        np.asarray(model.contacts.i)[cont_keep], np.asarray(model.contacts.j)[cont_keep],
        np.flatnonzero(~free.reshape(n, 3).all(axis=1)), recon, np.asarray(keep_spheres, np.int64),
    ]).astype(np.int64))
    index = np.full(n, -1, np.int64)
    index[spheres] = np.arange(spheres.size)
    dofs = (3 * spheres[:, None] + np.arange(3)[None, :]).ravel()

    x0, radii = np.asarray(model.x0)[spheres], np.asarray(model.radii)[spheres]
    bonds = sl.subset_slots(model.bonds, bonds_keep, index, bonds_w)
    # At least one (inert) contact slot so that every array of the step keeps a non-zero size.
    contacts = sl.pad_slots(sl.subset_slots(model.contacts, cont_keep, index, cont_w), max(1, cont_keep.size))
    lp = model.loads
    loads = dataclasses.replace(lp, prescribed=jnp.asarray(np.asarray(lp.prescribed)[dofs]),
                                sine_amplitude=jnp.asarray(np.asarray(lp.sine_amplitude)[:, dofs]),
                                velocity=jnp.asarray(np.asarray(lp.velocity)[dofs]))
    sub = dataclasses.replace(model, x0=jnp.asarray(x0), radii=jnp.asarray(radii),
                              volumes=jnp.asarray(np.asarray(model.volumes)[spheres]),
                              bonds=bonds, contacts=contacts, loads=loads)
    # Full reduced mass: only the force is hyper-reduced, so the kinetic energy and the stable
    # step are exactly those of the plain reduced model.
    cmap = ReducedMap(basis=jnp.asarray(phi[dofs]), u_ref=jnp.asarray(np.asarray(rmap.u_ref)[dofs]),
                      mass=rmap.mass, mass_inv=rmap.mass_inv, dof_mass=sub.dof_masses())
    observed = np.flatnonzero(np.asarray(sub.free))
    recover = np.linalg.pinv(phi[dofs][observed])
    return SubModel(model=sub, cmap=cmap, spheres=spheres, observed=observed, recover=recover,
                    n_bonds=int(bonds_keep.size), n_contacts=int(cont_keep.size))


def full_fields(model: dy.Model, rmap: ReducedMap, sub: SubModel, recording: dy.Recording) -> np.ndarray:
    """Full-model displacement fields [F, 3N] (m) of a hyper-reduced run: u_f = u_ref + Phi q on the
    free DOFs (q recovered from the sub-model's fields), the loads on the prescribed ones."""
    q = sub.coordinates(recording.fields)
    u = np.asarray(rmap.u_ref)[None, :] + q @ np.asarray(rmap.basis).T
    t = recording.field_steps * float(model.dt)
    up = np.asarray(jax.vmap(model.loads.displacement)(jnp.asarray(t)))
    return np.where(np.asarray(model.free)[None, :], u, up)
