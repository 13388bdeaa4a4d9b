"""The reduced (Galerkin-projected) model as a coordinate map of the one leapfrog integrator.

u_f = u_ref + Phi q on the free DOFs, M_q = Phi^T M Phi, f_q = Phi^T f(u) (paper Eqs. 20-22, without
Eq. 20's stray leading Phi). Prescribed DOFs follow the loads exactly (Phi has zero rows there).
`dem.dynamics.simulate` runs it unchanged: same force, loads, damping, scan and recorders.

How a step gets the slots' relative motion and f_q (`slot_motion`, `slot_project`), by size:
- few modes and slots (m S <= SLOT_TABLE_SIZE: small bases, hyper-reduced sub-models): the law
  only needs each slot's relative motion, so the map keeps, per slot s = (i, j), the basis
  difference B_s = Phi_j - Phi_i [3, m] (`SlotBasis`); w_s = B_s q + (u_ref,j - u_ref,i) and
  dv_s = B_s qdot come from one product with (q, qdot), f_q = -sum_s B_s^T F_s from one more, and
  only the slots that touch a prescribed DOF gather the loads' motion. No u [3N], no row gathers,
  no scatter-add;
- otherwise B (3 S m entries, S ~ 5.6 N) no longer fits in cache and costs more than the
  full-order assembly (`dem.assembly`): u and v from one product with Phi^T, then the row gathers
  and the scatter-add, and f_q = Phi^T f.
Phi is stored transposed ([m, 3N], `basis_t`): XLA:CPU's products with the [3N, m] layout cost
several times more inside the step (benchmarks/README.md has the measurements).
"""
from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from ..dem import assembly as asm
from ..dem import dynamics as dy
from ..pytree import pytree_dataclass, replace
from .pod import Basis


@pytree_dataclass
class SlotBasis:
    """One slot set's share of a reduced map: diff [m, 3 S] = Phi_j - Phi_i (the basis rows of
    sphere j minus those of sphere i, per axis: column c S + s is axis c of slot s); ref [3, S] (m)
    the same difference of u_ref on the free DOFs; edge [E] the slots with a prescribed DOF at
    either end (their relative motion also has a prescribed part). diff is kept flat: reshaped from
    [m, 3, S] inside the scan, XLA:CPU copied it (or ran its products slowly) at every step, 40 us
    of a hyper-reduced beam step of 70 (docs/rom-accuracy.md, hyper-reduction)."""

    diff: jax.Array
    ref: jax.Array
    edge: jax.Array

    def motion(self, slots, q, qdot, pu, pv):
        """(w, dv, None) of every slot (`dem.assembly.SlotMotion`); pu, pv: [N, 3] prescribed displacement
        (m) and velocity (m/s), zero on free DOFs."""
        r = (jnp.stack([q, qdot]) @ self.diff).reshape(2, 3, -1)
        if self.edge.shape[0] == self.ref.shape[1]:  # every slot (`slot_basis(every_edge=True)`): no scatter
            w = r[0] + self.ref + (pu[slots.j] - pu[slots.i]).T
            return tuple(w), tuple(r[1] + (pv[slots.j] - pv[slots.i]).T), None
        i, j = slots.i[self.edge], slots.j[self.edge]
        w = (r[0] + self.ref).at[:, self.edge].add((pu[j] - pu[i]).T)
        dv = r[1].at[:, self.edge].add((pv[j] - pv[i]).T)
        return tuple(w), tuple(dv), None

    def project(self, force):
        """-sum_s B_s^T F_s [m] (N) of slot forces F on sphere i ((x, y, z) of [S])."""
        return -(self.diff @ jnp.concatenate(force))


def slot_differences(basis, slots) -> jax.Array:
    """B_s = Phi_j - Phi_i [S, 3, m] of each slot (i, j) of basis [3N, m] (of a [6N, m] basis with
    rotations: its translation rows, the first 3N)."""
    phi = jnp.asarray(basis).reshape(-1, 3, basis.shape[1])
    return phi[slots.j] - phi[slots.i]


def slot_basis(model: dy.Model, basis, u_ref, slots, every_edge: bool = False) -> SlotBasis:
    """The `SlotBasis` of `slots` (the model's bonds or contacts) in basis [3N, m] about u_ref [3N].
    every_edge: every slot takes the prescribed part (zero where neither end is prescribed), so
    that the table's shapes depend on the slot count alone (padded sub-models share a program)."""
    n = model.n_spheres
    ur = jnp.where(model.free, jnp.asarray(u_ref), 0.0).reshape(n, 3)
    try:
        prescribed = ~np.asarray(model.free).reshape(n, 3).all(axis=1)
        edge = np.flatnonzero(prescribed[np.asarray(slots.i)] | prescribed[np.asarray(slots.j)])
    except jax.errors.TracerArrayConversionError:  # traced: every slot takes the prescribed part
        every_edge = True
    if every_edge:
        edge = np.arange(slots.size)
    diff = jnp.transpose(slot_differences(basis, slots), (2, 1, 0))  # [m, 3, S]
    return SlotBasis(diff=diff.reshape(diff.shape[0], -1), ref=(ur[slots.j] - ur[slots.i]).T,
                     edge=jnp.asarray(edge, jnp.int32))


# Largest m x (bonds + live contact slots) whose per-slot tables the map keeps: on the beam
# (11173 bonds) they beat the full-order assembly up to m ~ 15 (benchmarks/reduced_step.py).
SLOT_TABLE_SIZE = 150_000


@pytree_dataclass
class ReducedMap:
    """basis_t = Phi^T [m, 3N] (`basis` is Phi [3N, m]); u_ref [3N] (m); mass [m, m] = Phi^T M Phi
    (kg); mass_inv its inverse; dof_mass [3N] (kg); bonds, contacts: the `SlotBasis` of the model's
    slots (contacts: of none while they are all padding), or both None when they would be too
    large (module docstring)."""

    basis_t: jax.Array
    u_ref: jax.Array
    mass: jax.Array
    mass_inv: jax.Array
    dof_mass: jax.Array
    bonds: SlotBasis | None = None
    contacts: SlotBasis | None = None

    @property
    def basis(self):
        return self.basis_t.T

    def displacement(self, q):
        return self.u_ref + q @ self.basis_t

    def velocity(self, qdot):
        return qdot @ self.basis_t

    def rows(self, q, dofs):
        return jnp.tensordot(q, self.basis_t[:, dofs], axes=1)

    def displacement_rows(self, q, dofs):
        return self.u_ref[dofs] + self.rows(q, dofs)

    def project(self, f):
        return self.basis_t @ f

    def slot_motion(self, model, q, qdot, prescribed):
        if self.bonds is None:
            uv = jnp.stack([q, qdot]) @ self.basis_t
            return asm.gather_motion(model, jnp.where(model.free, self.u_ref + uv[0], prescribed[0]),
                                     jnp.where(model.free, uv[1], prescribed[1]))
        if self.bonds.diff.shape[1] != 3 * model.bonds.size:
            raise ValueError("reduced map: built for another model's slots (rom.reduced_map(model, ...))")
        pu, pv = (jnp.where(model.free, 0.0, p).reshape(-1, 3) for p in prescribed[:2])
        return (self.bonds.motion(model.bonds, q, qdot, pu, pv),
                self.contacts.motion(model.contacts, q, qdot, pu, pv) if model.contacts.live else None)

    def slot_project(self, model, out_b, out_c):
        if self.bonds is None:
            return self.project(asm.scatter_forces(model, out_b, out_c))
        fq = self.bonds.project(out_b.force)
        return fq + self.contacts.project(out_c.force) if model.contacts.live else fq

    def accelerate(self, fq):
        return self.mass_inv @ fq

    def kinetic_energy(self, qdot):
        return 0.5 * qdot @ (self.mass @ qdot)

    def coordinates(self, u):
        """Mass-weighted projection q = M_q^-1 Phi^T M (u - u_ref): the reduced state closest to u
        in the kinetic-energy norm (used to enter the reduced model from a full-order state)."""
        return self.velocity_coordinates(u - self.u_ref)

    def velocity_coordinates(self, v):
        """qdot = M_q^-1 Phi^T M v, the mass-weighted projection of a velocity field [3N]."""
        return self.mass_inv @ (self.basis_t @ (self.dof_mass * v))


def reduced_mass(model: dy.Model, basis) -> jax.Array:
    """Phi^T M Phi (kg), with M the diagonal DOF masses (differentiable in the density)."""
    phi = jnp.asarray(basis)
    return phi.T @ (model.dof_masses()[:, None] * phi)


def reduced_map(model: dy.Model, basis: Basis | jax.Array, u_ref=None) -> ReducedMap:
    """The reduced coordinate map of `basis` ([3N, m], or a `Basis` whose mean is the default
    u_ref). Its mass is rebuilt from the model's density, so it may be traced (gradients); the
    shape and zero-rows checks run whenever the basis is concrete."""
    phi = jnp.asarray(basis.modes if isinstance(basis, Basis) else basis)
    n_dofs = model.free.shape[0]
    if phi.ndim != 2 or phi.shape[0] != n_dofs:
        raise ValueError(f"basis: must have shape [{n_dofs}, m] (got {tuple(phi.shape)})")
    try:
        prescribed_rows = np.abs(np.asarray(phi)[~np.asarray(model.free)])
    except jax.errors.TracerArrayConversionError:  # traced (gradients): checked where it was made
        prescribed_rows = np.zeros(0)
    if np.any(prescribed_rows > 0):
        raise ValueError("basis: has non-zero rows on prescribed DOFs; build it with pod_basis(..., free)")
    if u_ref is None:
        u_ref = basis.mean if isinstance(basis, Basis) else jnp.zeros(phi.shape[0])
    mass = reduced_mass(model, phi)
    return with_slots(model, phi, u_ref, mass, jnp.linalg.inv(mass))


def with_slots(model: dy.Model, basis, u_ref, mass, mass_inv, every_edge: bool = False) -> ReducedMap:
    """The ReducedMap of basis [3N, m] and u_ref [3N] (m) on `model`'s slots, with the given
    reduced mass [m, m] (kg) and its inverse; per-slot tables when they are small enough
    (`SLOT_TABLE_SIZE`) and the spheres do not rotate (the tables carry no spin terms);
    every_edge: as in `slot_basis`."""
    basis, u_ref = jnp.asarray(basis), jnp.asarray(u_ref)
    cmap = ReducedMap(basis_t=basis.T, u_ref=u_ref, mass=mass, mass_inv=mass_inv, dof_mass=model.dof_masses())
    contacts = model.contacts if model.contacts.live else dataclasses.replace(
        model.contacts, i=model.contacts.i[:0], j=model.contacts.j[:0])
    if model.rotations or basis.shape[1] * (model.bonds.size + contacts.size) > SLOT_TABLE_SIZE:
        return cmap
    return dataclasses.replace(cmap, bonds=slot_basis(model, basis, u_ref, model.bonds, every_edge),
                               contacts=slot_basis(model, basis, u_ref, contacts, every_edge))


def _force_at(model, state: dy.State, u, v, dt):
    f, _, _, _ = dy.internal_force(model, u, v, dt, state.bonds, state.contacts, state.n)
    return f


def stiffness_operator(model: dy.Model, state: dy.State, u, v, dt):
    """delta -> K delta (N), the tangent of the internal force for a displacement increment delta
    applied as one integrator step would (u + delta, v + delta / dt), so the shear stiffness, which
    the CPM law applies to increments, is included. Prescribed DOFs are held (delta = 0 there)."""
    free = model.free

    def f_of(delta):
        delta = jnp.where(free, delta, 0.0)
        return _force_at(model, state, u + delta, v + delta / dt, dt)

    _, jvp = jax.linearize(f_of, jnp.zeros_like(u))
    return lambda delta: -jnp.where(free, jvp(delta), 0.0)


def static_lifting(model: dy.Model, state: dy.State, direction, *, rtol: float = 1e-9,
                   max_iterations: int = 20_000, guess=None) -> np.ndarray:
    """psi [3N] (m per m): the quasi-static response of the free DOFs to a unit displacement of
    the prescribed DOFs along `direction` ([3N], only its prescribed entries count), i.e. the
    solution of K_ff psi = -K_fp d with the tangent K of the force at `state` (zero on the
    prescribed DOFs). Conjugate gradients on Jacobian-vector products; K is never assembled.

    A basis that contains psi can follow a prescribed motion quasi-statically: without it the
    free spheres next to a driven face see the face move against a field confined to the POD
    span (the lifting that the paper leaves to future work). K_ff must be symmetric positive
    definite, which holds for the undamaged elastic state of a supported specimen; raises
    ValueError when the solve does not converge. `guess`: a starting psi (e.g. an earlier one).
    """
    d = jnp.where(model.free, 0.0, jnp.asarray(direction, dtype=jnp.float64))
    if not bool(jnp.any(d != 0)):
        raise ValueError("direction: zero on every prescribed DOF")
    x0 = jnp.zeros_like(d) if guess is None else jnp.where(model.free, jnp.asarray(guess).reshape(d.shape), 0.0)
    psi, residual = _lifting_solve(model, state, d, x0, rtol, max_iterations)
    residual = float(residual)
    if not np.isfinite(residual) or residual > 1e3 * rtol:
        raise ValueError(f"static_lifting: conjugate gradients did not converge (relative residual "
                         f"{residual:.3g}); K_ff is not positive definite at this state")
    return np.asarray(psi)


@functools.partial(jax.jit, static_argnums=(4, 5))
def _lifting_solve(model, state, d, x0, rtol, max_iterations):
    """(psi, relative residual) of K_ff psi = -K_fp d, one compiled call (linearisation included)."""
    cmap = dy.full_map(model)
    u, v, _ = dy.force_inputs(model, cmap, state)
    free = model.free
    kop = stiffness_operator(model, state, u, v, model.dt)

    def f_of_prescribed(delta):
        delta = jnp.where(free, 0.0, delta)
        return _force_at(model, state, u + delta, v + delta / model.dt, model.dt)

    rhs = jnp.where(free, jax.jvp(f_of_prescribed, (jnp.zeros_like(u),), (d,))[1], 0.0)
    psi, _ = jax.scipy.sparse.linalg.cg(kop, rhs, x0, tol=rtol, maxiter=max_iterations)
    residual = jnp.linalg.norm(kop(psi) - rhs) / jnp.linalg.norm(rhs)
    return jnp.where(free, psi, 0.0), residual


def reduced_stiffness(model: dy.Model, rmap: ReducedMap, state: dy.State | None = None):
    """Phi^T K Phi [m, m] (N/m) from m Jacobian-vector products of the force (K is never assembled)."""
    if state is None:
        state = dy.initial_state(model, rmap)
    return _reduced_stiffness(model, rmap, state)


@jax.jit
def _reduced_stiffness(model, rmap, state):
    # One compiled program per shape: linearising outside jit re-traced the force op by op and
    # recompiled the tangent at every call (most of a small reduced case's cost). The columns go
    # through the tangent one at a time (lax.map): vmapped, XLA:CPU's batched gathers and scatters
    # cost 1.5-2.4x more, 6-7x with rotations (m = 10-100, beam; NOTES.md).
    u, v, _ = dy.force_inputs(model, rmap, state)
    kop = stiffness_operator(model, state, u, v, model.dt)
    kr = rmap.basis.T @ jax.lax.map(kop, rmap.basis.T).T
    return 0.5 * (kr + kr.T)


def reduced_omega_max(model: dy.Model, rmap: ReducedMap, state: dy.State | None = None) -> float:
    """Largest eigenfrequency (rad/s) of (Phi^T K Phi, Phi^T M Phi)."""
    kr = np.asarray(reduced_stiffness(model, rmap, state))
    mr = np.asarray(rmap.mass)
    lower = np.linalg.cholesky(mr)
    li = np.linalg.inv(lower)
    w = np.linalg.eigvalsh(li @ kr @ li.T)
    return float(np.sqrt(max(w.max(), 0.0)))


def critical_time_step(omega_max: float) -> float:
    """Leapfrog stability limit 2 / omega_max (s)."""
    return 2.0 / omega_max if omega_max > 0 else math.inf


def step_multiple(dt_base: float, dt_critical: float, *, safety: float = 0.9,
                  load_period: float = math.inf, min_steps_per_period: int = 40,
                  divides: int | None = None) -> int:
    """Largest k with k dt_base <= safety dt_critical and k dt_base <= load_period / min_steps_per_period;
    with `divides`, k is also a divisor of it (so records land on the full run's field steps)."""
    k = max(1, int(np.floor(safety * dt_critical / dt_base * (1 + 1e-12))))
    if math.isfinite(load_period):
        k = max(1, min(k, int(np.floor(load_period / (min_steps_per_period * dt_base) * (1 + 1e-12)))))
    if divides:
        while divides % k:
            k -= 1
    return k


def stable_step_multiple(model: dy.Model, rmap: ReducedMap, *, safety: float = 0.9, min_steps_per_period: int = 40,
                         divides: int | None = None, state: dy.State | None = None,
                         max_multiple: int | None = None) -> tuple[int, float, float]:
    """(k, omega_max rad/s, dt_critical s) of a reduced model: its largest eigenfrequency
    (`reduced_omega_max` at `state`, default at rest), the leapfrog limit 2 / omega_max, and the
    step multiple of `step_multiple` under the model's fastest load period, at most max_multiple."""
    omega = reduced_omega_max(model, rmap, state)
    dt_crit = critical_time_step(omega)
    k = step_multiple(model.dt, dt_crit, safety=safety, load_period=model.loads.fastest_period(),
                      min_steps_per_period=min_steps_per_period, divides=divides)
    return (k if max_multiple is None else min(k, int(max_multiple))), omega, dt_crit


def reduced_state(model: dy.Model, rmap: ReducedMap, full_state: dy.State, full_cmap=None) -> dy.State:
    """Enter the reduced model from a full-order state: displacements and velocities projected
    (mass-weighted), bond history carried over untouched."""
    full_cmap = full_cmap or dy.full_map(model)
    u = full_cmap.displacement(full_state.q)
    v = full_cmap.velocity(full_state.qdot)
    return replace(full_state, q=rmap.coordinates(u), qdot=rmap.velocity_coordinates(v))


def full_state_from_reduced(model: dy.Model, rmap: ReducedMap, state: dy.State) -> dy.State:
    """Lift a reduced state back to full order (u = u_ref + Phi q on free DOFs)."""
    free = model.free
    return replace(state, q=jnp.where(free, rmap.displacement(state.q), 0.0),
                   qdot=jnp.where(free, rmap.velocity(state.qdot), 0.0))
