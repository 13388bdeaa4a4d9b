"""One explicit leapfrog integrator over generalised coordinates, run as a chunked `lax.scan`.

    qdot(n+1/2) = qdot(n-1/2) + dt M_q^-1 f_q(u(q(n), t_n))        (paper Eqs. 2-4; reduced: Eqs. 20-22)
    q(n+1)      = q(n) + dt qdot(n+1/2)

A coordinate map (`CoordinateMap`) says how q becomes displacements u [3N] and how forces become
f_q: `FullMap` (q = u on the free DOFs, M_q = diag(m)) or `reduced.rom.ReducedMap`
(u_f = u_ref + Phi q, M_q = Phi^T M Phi). Prescribed DOFs are never part of q: they follow the
loads exactly in both. Everything else (the CPM force, loads, damping, recorders, the scan and the
chunk driver `simulate`/`drive`) is shared, and so is the bond law the model carries.

Units: SI throughout (m, s, kg, N, J). DOF k of the flat vectors is axis k % 3 of sphere k // 3.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from ..pytree import pytree_dataclass, static_field
from . import assembly as asm
from .assembly import contact_constants, internal_force
from . import cpm, energy
from . import slots as sl
from .loads import PrescribedMotion
from .driver import ChunkedRun, ChunkInfo, Recording, SimulationBlowUp, drive, signature
from .recording import Recorder, block_with_frame_force, frame_force, kinetic_energy_limit, make_recorder

__all__ = ["Model", "State", "CoordinateMap", "FullMap", "full_map", "Recorder", "make_recorder", "internal_force",
           "prescribed_motion", "force_inputs", "step_force", "leapfrog_step", "run_chunk", "simulate", "initial_state",
           "sphere_damage", "kinetic_energy_limit", "contact_constants", "local_damping", "culprit",
           # what simulate returns and raises
           "Recording", "ChunkInfo", "SimulationBlowUp"]


@pytree_dataclass
class Model:
    """Full-order DEM model. x0 [N, 3] (m), volumes [N] (m^3), dt the base time step (s),
    damping the YADE local-damping coefficient lambda (paper Eq. 23); law: the Law2 options;
    bond_law: the CPM law the bonds run (`cpm.select_law`, chosen once on the host; late contacts
    always run the general law); rotations: 6 DOFs per sphere, the rotations scaled by the radius
    (`dem.assembly`), loads and DOF vectors [6N]; skin_origin: the translations [N, 3] (m) at the
    last late-contact candidate build, set by `dem.model.ContactManager` so that every step
    records how far the spheres moved since (empty, [0, 3]: not tracked; an array, not None, so
    that sweeps stack and vmap the model as before)."""

    x0: jax.Array
    radii: jax.Array
    volumes: jax.Array
    material: cpm.CpmMaterial
    law: cpm.LawOptions
    bonds: sl.Slots
    contacts: sl.Slots
    loads: PrescribedMotion
    dt: float
    damping: float
    bond_law: cpm.CpmLaw = static_field(default=cpm.CpmLaw())
    rotations: bool = static_field(default=False)
    skin_origin: jax.Array = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def n_spheres(self) -> int:
        return int(self.x0.shape[0])

    @property
    def free(self):
        return ~self.loads.prescribed

    def dof_masses(self):
        """Mass of each DOF [3N] (kg): rho (4/3) pi r^3, repeated over the three axes; with rotations
        [6N], then I / r^2 = (2/5) m for the rotations r theta."""
        m = self.material.density * self.volumes
        if not self.rotations:
            return jnp.repeat(m, 3)
        return jnp.concatenate([jnp.repeat(m, 3), jnp.repeat(0.4 * m, 3)])


@pytree_dataclass
class State:
    """Integrator state at step n: coordinates q(n), velocities qdot(n-1/2), slot histories, and
    n, the step counter in units of the model's base dt (so reduced runs with dt = k dt_base land
    on full-order times)."""

    q: jax.Array
    qdot: jax.Array
    bonds: sl.SlotHistory
    contacts: sl.SlotHistory
    n: jax.Array


@runtime_checkable
class CoordinateMap(Protocol):
    """The interface the integrator needs from generalised coordinates q (full or reduced).

    `mass` is M_q (a [3N] diagonal for full order, an [m, m] matrix for reduced order, kg). Vectors
    u, v, f are full-order [3N] arrays (m, m/s, N); prescribed entries of u and v are overwritten by
    the loads, and `project` must give prescribed DOFs no generalised force.
    """

    mass: jax.Array

    def displacement(self, q) -> jax.Array:
        """u(q) on all DOFs [3N] (m)."""

    def velocity(self, qdot) -> jax.Array:
        """v(qdot) on all DOFs [3N] (m/s)."""

    def rows(self, q, dofs) -> jax.Array:
        """v(qdot) (or the part of u(q) linear in q) at the given DOFs only, without building the whole vector."""

    def displacement_rows(self, q, dofs) -> jax.Array:
        """u(q) at the given DOFs only (m)."""

    def project(self, f) -> jax.Array:
        """The generalised force f_q of a full-order force f [3N] (N)."""

    def slot_motion(self, model, q, qdot, prescribed) -> tuple:
        """The relative motion of every slot's spheres the law needs at (q, qdot): (bonds, contacts
        or None), `assembly.SlotMotion`s; prescribed DOFs follow `prescribed` (`prescribed_motion`)."""

    def slot_project(self, model, out_b, out_c) -> jax.Array:
        """The generalised force f_q of the slots' law outputs (N)."""

    def accelerate(self, fq) -> jax.Array:
        """qddot = M_q^-1 f_q."""

    def kinetic_energy(self, qdot) -> jax.Array:
        """0.5 qdot^T M_q qdot over the free DOFs (J)."""

    def coordinates(self, u) -> jax.Array:
        """The coordinates q closest to a full-order displacement field u [3N]."""


@pytree_dataclass
class FullMap:
    """Full order: q = u on all 3N DOFs (prescribed entries are carried but never used)."""

    mass: jax.Array  # [3N]
    free: jax.Array  # [3N] bool

    def displacement(self, q):
        return q

    def velocity(self, qdot):
        return qdot

    def rows(self, q, dofs):
        return q[dofs]

    def displacement_rows(self, q, dofs):
        return q[dofs]

    def project(self, f):
        return jnp.where(self.free, f, 0.0)

    def slot_motion(self, model, q, qdot, prescribed):
        return asm.gather_motion(model, jnp.where(self.free, q, prescribed[0]), jnp.where(self.free, qdot, prescribed[1]))

    def slot_project(self, model, out_b, out_c):
        return self.project(asm.scatter_forces(model, out_b, out_c))

    def accelerate(self, fq):
        return fq / self.mass

    def kinetic_energy(self, qdot):
        return 0.5 * jnp.sum(jnp.where(self.free, self.mass * qdot * qdot, 0.0))

    def coordinates(self, u):
        return jnp.where(self.free, u, 0.0)


def full_map(model: Model) -> FullMap:
    return FullMap(mass=model.dof_masses(), free=model.free)


def local_damping(a, qdot, dt, damping):
    """YADE's non-viscous damping per component (paper Eq. 23, cpm-law 8): the acceleration is
    scaled by (1 - lambda sign(a (v + dt a / 2))) with the on-step velocity estimate."""
    return a * (1.0 - damping * jnp.sign(a * (qdot + 0.5 * dt * a)))


def prescribed_motion(model: Model, t, k: int = 1):
    """Prescribed displacement at t, the velocity the force sees, on-step velocity and acceleration [3N]
    for a step of dt = k model.dt (s).

    The force at step n sees (u_p(t_n + dt) - u_p(t_n)) / dt on prescribed DOFs at k = 1: YADE sets
    a kinematic body's velocity before the step, so its shear increments run one step ahead.
    Matching that convention takes the beam's probe error against YADE from 2.7% to 0.16%
    (tests/yade/README.md). A step of k > 1 keeps the lead at one base step:
    (u_p(t + model.dt) - u_p(t + model.dt - dt)) / dt, so the accumulated shear on the driven face
    is u_p one base step ahead as in the full model, not k (the forward difference over dt made
    the reduced runs at k = 3-5 several times less accurate than at k = 1). Every force evaluation
    at a state (the step, linearisations, training replays) uses it.
    """
    lp = model.loads.displacement
    dt = k * model.dt
    up, um, uf = lp(t), lp(t - dt), lp(t + dt)
    # At k = 1 both forms are the same difference; the first keeps full-order runs bit for bit.
    v_force = (uf - up) / dt if k == 1 else (lp(t + model.dt) - lp(t + model.dt - dt)) / dt
    return up, v_force, (uf - um) / (2 * dt), (uf - 2 * up + um) / (dt * dt)


def force_inputs(model: Model, cmap, state: State, k: int = 1):
    """(u, v, prescribed): the displacements [3N] (m) and velocities [3N] (m/s) the force at
    `state` sees for a step of k model.dt, and `prescribed_motion` there."""
    prescribed = prescribed_motion(model, state.n * model.dt, k)
    u = jnp.where(model.free, cmap.displacement(state.q), prescribed[0])
    v = jnp.where(model.free, cmap.velocity(state.qdot), prescribed[1])
    return u, v, prescribed


def step_force(model: Model, cmap, state: State, k: int):
    """What the step of size k model.dt from `state` evaluates: (f_q, new bond and contact
    histories, law outputs (bonds, contacts), prescribed (u_p, v_force, v_on, a_on)). The slots'
    relative motion and the projection of their forces come from the map (`CoordinateMap.slot_motion`,
    `slot_project`), at the same state and prescribed motion as `force_inputs`."""
    prescribed = prescribed_motion(model, state.n * model.dt, k)
    motion_b, motion_c = cmap.slot_motion(model, state.q, state.qdot, prescribed)
    bonds, contacts, outs = asm.slot_law(model, motion_b, motion_c, k * model.dt, state.bonds, state.contacts,
                                         state.n)
    return cmap.slot_project(model, *outs), bonds, contacts, outs, prescribed


def leapfrog_step(model: Model, cmap, recorder: Recorder, k: int, state: State, frame=False):
    """Advance one step of size k * model.dt; returns the new state and this step's records
    (frame, a Python bool: the step starts a field frame, whose full-order force
    `recorder.frame_forces` keeps)."""
    dt = k * model.dt
    free = model.free
    fq, bonds, contacts, (out_b, out_c), (up, _, vp_on, ap) = step_force(model, cmap, state, k)
    a = local_damping(cmap.accelerate(fq), state.qdot, dt, model.damping)
    qdot = state.qdot + dt * a
    q = state.q + dt * qdot

    rows = recorder.probe_dofs
    on_step = 0.5 * (state.qdot + qdot)
    ke_prescribed = energy.prescribed_kinetic_energy(model, vp_on)
    ke = cmap.kinetic_energy(on_step) + ke_prescribed
    rec = {
        "probe_displacement": jnp.where(free[rows], cmap.displacement_rows(state.q, rows), up[rows]),
        "probe_velocity": jnp.where(free[rows], cmap.rows(on_step, rows), vp_on[rows]),
        "probe_acceleration": jnp.where(free[rows], cmap.rows(a, rows), ap[rows]),
        "kinetic_energy": ke,
        "group_force": asm.group_force(model, recorder.groups, out_b, out_c),
        "damage": jnp.stack([jnp.mean(out_b.omega), jnp.max(out_b.omega),
                             jnp.sum(out_c.active).astype(jnp.float64)]),
    }
    if model.skin_origin.shape[0]:
        # The largest distance a sphere moved since the candidate build, seen by this step's force
        # (a reduced map builds u only when a contact manager tracks it).
        u = jnp.where(free, cmap.displacement(state.q), up)
        moved = u[:3 * model.n_spheres].reshape(-1, 3) - model.skin_origin
        rec["skin_displacement"] = jnp.sqrt(jnp.max(jnp.sum(moved * moved, axis=1)))
    if model.rotations:
        rec.update(_rotation_records(model, cmap, rows, on_step, vp_on))
    if recorder.slot_forces:
        rec["slot_forces"] = jnp.concatenate([asm.slot_rows(o, model.rotations) for o in (out_b, out_c)])
    if recorder.frame_forces and frame:
        rec["frame_force"] = frame_force(model, out_b, out_c)
    if recorder.energy:
        const = contact_constants(model)
        rec["bond_energy"] = (jnp.sum(cpm.elastic_energy(const, model.bonds, bonds, out_b))
                              + jnp.sum(cpm.elastic_energy(const, model.contacts, contacts, out_c)))
        if recorder.work:
            rec.update(load_work=energy.load_work(model, out_b, out_c, vp_on, energy.ahead_velocity(model, state.n * model.dt,
                                                  dt), dt, recorder.work_bonds), prescribed_kinetic_energy=ke_prescribed)
    return State(q=q, qdot=qdot, bonds=bonds, contacts=contacts, n=state.n + k), rec


def _rotation_records(model: Model, cmap, rows, on_step, vp_on) -> dict:
    """Probe angular velocity omega [P, 3] (rad/s) and rotational kinetic energy 1/2 sum I |omega|^2
    (J, prescribed spins included) on the step."""
    n3, free = 3 * model.n_spheres, model.free
    rot = rows + n3
    omega = jnp.where(free[rot], cmap.rows(on_step, rot), vp_on[rot]) / jnp.asarray(model.radii)[rows // 3]
    v = jnp.where(free, cmap.velocity(on_step), vp_on)[n3:]
    return {"probe_angular_velocity": omega,
            "rotational_kinetic_energy": 0.5 * jnp.sum(model.dof_masses()[n3:] * v * v)}


def run_chunk(model: Model, cmap, recorder: Recorder, k: int, n_blocks: int, block: int, state: State):
    """n_blocks x block steps of size k model.dt (pure, jittable, differentiable, vmappable); the
    displacement field (and the sphere damage) is recorded at the start of every block. Returns
    (state, fields [n_blocks, 3N], per-step records [n_blocks * block, ...])."""
    step = functools.partial(leapfrog_step, model, cmap, recorder, k)

    def one_block(s, _):
        frame = {"fields": jnp.where(model.free, cmap.displacement(s.q), model.loads.displacement(s.n * model.dt))}
        if recorder.sphere_damage:
            frame["sphere_damage"] = sphere_damage(model, s.bonds)
        if recorder.frame_forces:
            s, recs, frame["frame_forces"] = block_with_frame_force(step, s, block)
        else:
            s, recs = jax.lax.scan(lambda c, _: step(c), s, None, length=block)
        return s, (frame, recs)

    state, (frames, recs) = jax.lax.scan(one_block, state, None, length=n_blocks)
    recs = jax.tree.map(lambda a: a.reshape((n_blocks * block,) + a.shape[2:]), recs)
    if recorder.sphere_damage:
        recs["sphere_damage_frames"] = frames["sphere_damage"]
    if recorder.frame_forces:
        recs["frame_forces"] = frames["frame_forces"]
    return state, frames["fields"], recs


run_chunk_jit = jax.jit(run_chunk, static_argnames=("k", "n_blocks", "block"))


def sphere_damage(model: Model, bonds: sl.SlotHistory) -> jax.Array:
    """Mean damage omega of each sphere's bonds [N] (1 for a broken bond; 0 for a sphere without bonds)."""
    omega = cpm.damage(bonds.kappa, contact_constants(model), model.material.dam_law, model.material.never_damage)
    omega = jnp.where(bonds.cohesive, omega, 1.0)
    idx = jnp.concatenate([model.bonds.i, model.bonds.j])
    total = jax.ops.segment_sum(jnp.concatenate([omega, omega]), idx, num_segments=model.n_spheres)
    count = jax.ops.segment_sum(jnp.ones_like(idx, jnp.float64), idx, num_segments=model.n_spheres)
    return total / jnp.maximum(count, 1.0)


def initial_state(model: Model, cmap, q0=None, qdot0=None, n0: int = 0) -> State:
    """State at rest (or at given coordinates q0 and half-step velocities qdot0) at step n0."""
    size = cmap.mass.shape[0]
    q0 = jnp.zeros(size) if q0 is None else jnp.asarray(q0)
    qdot0 = jnp.zeros(size) if qdot0 is None else jnp.asarray(qdot0)
    return State(q=q0, qdot=qdot0, bonds=sl.bond_history(model.bonds),
                 contacts=sl.empty_history(model.contacts), n=jnp.asarray(n0, jnp.int64))


def culprit(cmap, state: State, n_spheres: int | None = None) -> str:
    """The first non-finite (else the fastest) coordinate of a state, as text (host side); with
    n_spheres, coordinates past 3 n_spheres are rotations."""
    qdot = np.asarray(state.qdot)
    bad = ~np.isfinite(np.asarray(state.q)) | ~np.isfinite(qdot)
    idx = int(np.flatnonzero(bad)[0]) if bad.any() else int(np.argmax(np.abs(np.nan_to_num(qdot, nan=np.inf))))
    if not isinstance(cmap, FullMap):
        return f"mode {idx}"
    n3 = qdot.size if n_spheres is None else 3 * n_spheres
    return (f"sphere {idx // 3} (axis {'xyz'[idx % 3]})" if idx < n3 else
            f"sphere {(idx - n3) // 3} (rotation about {'xyz'[idx % 3]})")


class _Single(ChunkedRun):
    def __init__(self, model: Model, cmap, recorder: Recorder, k: int, contact_manager):
        self.model, self.cmap, self.recorder, self.k = model, cmap, recorder, k
        self.contact_manager = contact_manager
        self.dts = [float(model.dt)]

    def before(self, state, rebuild=False):
        if self.contact_manager is not None:
            self.model, state = self.contact_manager.before_chunk(self.model, self.cmap, state, rebuild)
        return state

    def cut(self, recs):
        return None if self.contact_manager is None else self.contact_manager.cut(recs)

    def program(self, n_blocks, block, state):
        key = ("single", self.k, n_blocks, block, signature(self.model, self.cmap, self.recorder, state))
        return key, lambda: run_chunk_jit.lower(self.model, self.cmap, self.recorder, self.k, n_blocks, block,
                                                state).compile()

    def call(self, compiled, state):
        return compiled(self.model, self.cmap, self.recorder, state)

    def culprit(self, i, state):
        return culprit(self.cmap, state, self.model.n_spheres)


def simulate(model: Model, cmap, state: State, n_steps: int, recorder: Recorder, *, k: int = 1,
             chunk: int = 200, ke_limit: float | None = None,
             on_chunk: Callable[[ChunkInfo], None] | None = None,
             contact_manager=None) -> tuple[State, Recording, dict]:
    """Run n_steps steps of size k * model.dt from `state`, in chunks of about `chunk` steps (`drive`).

    Between chunks `contact_manager` (see `dem.model.ContactManager`) may rebuild the late-contact
    candidates, which gives a new model and state; a chunk in which a sphere passed half the skin
    is redone from a rebuild (`drive`), so no late contact is missed. Returns the final state, the recording and
    timings {"wall_time_s", "compile_time_s"} (compilation measured separately from the run).
    """
    state, (recording,), timings = drive(_Single(model, cmap, recorder, k, contact_manager), state, n_steps,
                                         recorder.field_stride, chunk=chunk, ke_limits=[ke_limit], on_chunk=on_chunk)
    return state, recording, timings
