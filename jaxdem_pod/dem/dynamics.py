"""One explicit leapfrog integrator over generalised coordinates, run as a chunked `lax.scan`.

    qdot(n+1/2) = qdot(n-1/2) + dt M_q^-1 f_q(u(q(n), t_n))        (paper Eqs. 2-4; reduced: Eqs. 20-22)
    q(n+1)      = q(n) + dt qdot(n+1/2)

A coordinate map says how q becomes displacements u [3N] and how forces become f_q: `FullMap`
(q = u on the free DOFs, M_q = diag(m)) or `reduced.rom.ReducedMap` (u_f = u_ref + Phi q,
M_q = Phi^T M Phi). Prescribed DOFs are never part of q: they follow the loads exactly in both.
Everything else (the CPM force, loads, damping, recorders, the scan) is shared.

Units: SI throughout (m, s, kg, N, J). DOF k of the flat vectors is axis k % 3 of sphere k // 3.
"""
from __future__ import annotations

import dataclasses
import functools
import time as _time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..pytree import pytree_dataclass, static_field
from . import cpm
from .loads import PrescribedMotion


@pytree_dataclass
class Model:
    """Full-order DEM model. x0 [N, 3] (m), volumes [N] (m^3), dt the base time step (s),
    damping the YADE local-damping coefficient lambda (paper Eq. 23)."""

    x0: jax.Array
    radii: jax.Array
    volumes: jax.Array
    material: cpm.CpmMaterial
    law: cpm.LawOptions
    bonds: cpm.Slots
    contacts: cpm.Slots
    loads: PrescribedMotion
    dt: float
    damping: float

    @property
    def n_spheres(self) -> int:
        return int(self.x0.shape[0])

    @property
    def free(self):
        return ~self.loads.prescribed

    def dof_masses(self):
        """Mass of each DOF [3N] (kg): rho (4/3) pi r^3, repeated over the three axes."""
        return jnp.repeat(self.material.density * self.volumes, 3)


@pytree_dataclass
class State:
    """Integrator state at step n: coordinates q(n), velocities qdot(n-1/2), slot histories, and
    n, the step counter in units of the model's base dt (so reduced runs with dt = k dt_base land
    on full-order times)."""

    q: jax.Array
    qdot: jax.Array
    bonds: cpm.SlotHistory
    contacts: cpm.SlotHistory
    n: jax.Array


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

    def project(self, f):
        return jnp.where(self.free, f, 0.0)

    def accelerate(self, fq):
        return fq / self.mass

    def kinetic_energy(self, qdot):
        """0.5 qdot^T M qdot over the free DOFs (J)."""
        return 0.5 * jnp.sum(jnp.where(self.free, self.mass * qdot * qdot, 0.0))

    def coordinates(self, u):
        return jnp.where(self.free, u, 0.0)


def full_map(model: Model) -> FullMap:
    return FullMap(mass=model.dof_masses(), free=model.free)


@pytree_dataclass
class Recorder:
    """What the scan records. probe_dofs: [P, 3] DOF indices of the probe spheres; groups: [G, N]
    0/1 weights of sphere groups whose received bond force is recorded (reactions, N);
    field_stride: displacement fields are kept every field_stride steps; sphere_damage: also keep,
    at the same frames, each sphere's mean bond damage omega (for ParaView)."""

    probe_dofs: jax.Array
    groups: jax.Array
    field_stride: int = static_field(default=10)
    energy: bool = static_field(default=True)
    sphere_damage: bool = static_field(default=False)


def make_recorder(n_spheres: int, probes=(), groups=(), field_stride: int = 10, energy: bool = True,
                  sphere_damage: bool = False) -> Recorder:
    probes = np.asarray(probes, np.int64).reshape(-1)
    if probes.size and (probes.min() < 0 or probes.max() >= n_spheres):
        raise ValueError(f"probe: sphere index out of range 0..{n_spheres - 1} (got {probes.tolist()})")
    w = np.zeros((len(groups), n_spheres))
    for g, members in enumerate(groups):
        members = np.asarray(members, np.int64).reshape(-1)
        if members.size == 0:
            raise ValueError(f"group {g}: empty sphere group")
        if members.min() < 0 or members.max() >= n_spheres:
            raise ValueError(f"group {g}: sphere index out of range 0..{n_spheres - 1}")
        w[g, members] = 1.0
    if field_stride < 1:
        raise ValueError(f"field_stride: must be >= 1 (got {field_stride})")
    return Recorder(probe_dofs=jnp.asarray(3 * probes[:, None] + np.arange(3)[None, :], jnp.int32),
                    groups=jnp.asarray(w), field_stride=int(field_stride), energy=energy,
                    sphere_damage=sphere_damage)


def contact_constants(model: Model) -> cpm.ContactConstants:
    return cpm.mix_materials(model.material)


def _slot_force(model, const, slots, hist, u3, v3, dt, step):
    w = u3[slots.j] - u3[slots.i]
    dv = v3[slots.j] - v3[slots.i]
    out, hist = cpm.cpm_law(const, model.law, model.material, slots, hist, w, dv, dt, 1.0, step)
    return out, hist


def _assemble(n, parts):
    """Sum contact forces onto spheres: +F on i, -F on j (cpm-law 4.14). parts: (i [S], j [S],
    force on i [S, 3]) triples; one scatter-add over all of them."""
    idx = jnp.concatenate([jnp.concatenate([i, j]) for i, j, _ in parts])
    val = jnp.concatenate([jnp.concatenate([f, -f]) for _, _, f in parts])
    return jax.ops.segment_sum(val, idx, num_segments=n)


def internal_force(model: Model, u, v, dt, bonds, contacts: cpm.SlotHistory, step, *,
                   bond_kernel: cpm.PermanentBonds | None = None):
    """Bond and contact forces on every sphere, flattened [3N] (N), with the updated histories.

    u: displacements [3N] (m) at this step; v: velocities [3N] (m/s) of the half step before it.
    With `bond_kernel` (see `cpm.permanent_bond_law`) the bonds take the permanent-bond fast path:
    `bonds` is then a `cpm.BondState` and the bond outputs a `cpm.BondOutputs`.
    """
    n = model.n_spheres
    u3, v3 = u.reshape(n, 3), v.reshape(n, 3)
    const = contact_constants(model)
    if bond_kernel is None:
        out_b, bonds = _slot_force(model, const, model.bonds, bonds, u3, v3, dt, step)
        out_c, contacts = _slot_force(model, const, model.contacts, contacts, u3, v3, dt, step)
        f = _assemble(n, ((model.bonds.i, model.bonds.j, out_b.force), (model.contacts.i, model.contacts.j,
                                                                           out_c.force)))
        return f.reshape(-1), bonds, contacts, (out_b, out_c)
    pb = bond_kernel
    # One row gather of (u, v) per bond end: XLA:CPU gathers rows far faster than 12 scalar
    # gathers, and the barrier keeps it from re-evaluating the prescribed motion inside them.
    uv = jax.lax.optimization_barrier(jnp.concatenate([u3, v3], axis=1))
    d = uv[pb.j] - uv[pb.i]
    w, dv = tuple(d[:, c] for c in range(3)), tuple(d[:, 3 + c] for c in range(3))
    out_b, bonds = cpm.permanent_bond_law(const, model.law, model.material, pb, bonds, w, dv, dt / pb.l0)
    parts = [(pb.i, pb.j, jnp.stack(out_b.force, axis=1))]
    if pb.contacts:
        out_c, contacts = _slot_force(model, const, model.contacts, contacts, u3, v3, dt, step)
        parts.append((model.contacts.i, model.contacts.j, out_c.force))
    else:
        # Only inert padding slots (r_sum = 0): they can never become live, so the law is skipped.
        out_c = _inert_outputs(model.contacts)
    return _assemble(n, parts).reshape(-1), bonds, contacts, (out_b, out_c)


def _inert_outputs(slots: cpm.Slots) -> cpm.SlotOutputs:
    z = jnp.zeros(slots.size)
    z3 = jnp.zeros((slots.size, 3))
    f = jnp.zeros(slots.size, bool)
    return cpm.SlotOutputs(force=z3, eps_n=z, sigma_n=z, sigma_t=z3, omega=jnp.ones(slots.size), active=f,
                           removed=f, created=f)


def local_damping(a, qdot, dt, damping):
    """YADE's non-viscous damping per component (paper Eq. 23, cpm-law 8): the acceleration is
    scaled by (1 - lambda sign(a (v + dt a / 2))) with the on-step velocity estimate."""
    return a * (1.0 - damping * jnp.sign(a * (qdot + 0.5 * dt * a)))


def _prescribed(model: Model, t, dt):
    """Prescribed displacement at t, the velocity the force sees, on-step velocity and acceleration [3N].

    The force at step n sees (u_p(t_n+1) - u_p(t_n)) / dt on prescribed DOFs: YADE sets a kinematic
    body's velocity before the step, so its shear increments run one step ahead. Matching that
    convention takes the beam's probe error against YADE from 2.7% to 0.16% (tests/yade/README.md).
    """
    lp = model.loads.displacement
    up, um, uf = lp(t), lp(t - dt), lp(t + dt)
    return up, (uf - up) / dt, (uf - um) / (2 * dt), (uf - 2 * up + um) / (dt * dt)


def leapfrog_step(model: Model, cmap, recorder: Recorder, k: int, state: State, *,
                  bond_kernel: cpm.PermanentBonds | None = None):
    """Advance one step of size k * model.dt; returns the new state and this step's records.

    `bond_kernel`: see `internal_force` (state.bonds is then a `cpm.BondState`)."""
    dt = k * model.dt
    t = state.n * model.dt
    free = model.free
    up, vp_half, vp_on, ap = _prescribed(model, t, dt)
    u = jnp.where(free, cmap.displacement(state.q), up)
    v = jnp.where(free, cmap.velocity(state.qdot), vp_half)
    f, bonds, contacts, (out_b, out_c) = internal_force(model, u, v, dt, state.bonds, state.contacts, state.n,
                                                        bond_kernel=bond_kernel)
    a = local_damping(cmap.accelerate(cmap.project(f)), state.qdot, dt, model.damping)
    qdot = state.qdot + dt * a
    q = state.q + dt * qdot

    rows = recorder.probe_dofs
    on_step = 0.5 * (state.qdot + qdot)
    mass = model.dof_masses()
    ke = cmap.kinetic_energy(on_step) + 0.5 * jnp.sum(jnp.where(free, 0.0, mass * vp_on * vp_on))
    rec = {
        "probe_displacement": u[rows],
        "probe_velocity": jnp.where(free[rows], cmap.rows(on_step, rows), vp_on[rows]),
        "probe_acceleration": jnp.where(free[rows], cmap.rows(a, rows), ap[rows]),
        "kinetic_energy": ke,
        "group_force": recorder.groups @ f.reshape(-1, 3),
        "damage": jnp.stack([jnp.mean(out_b.omega), jnp.max(out_b.omega),
                             jnp.sum(out_c.active).astype(jnp.float64)]),
    }
    if recorder.energy:
        const = contact_constants(model)
        e_c = jnp.sum(cpm.slot_elastic_energy(const, model.contacts, contacts, out_c))
        if bond_kernel is None:
            e_b = jnp.sum(cpm.slot_elastic_energy(const, model.bonds, bonds, out_b))
        else:
            e_b = jnp.sum(cpm.permanent_bond_energy(const, bond_kernel, bonds, out_b))
        rec["bond_energy"] = e_b + e_c
    return State(q=q, qdot=qdot, bonds=bonds, contacts=contacts, n=state.n + k), rec


def _run_blocks(model, cmap, recorder, k, n_blocks, block, state, bond_path: cpm.BondFastPath | None = None):
    """n_blocks x block steps; the displacement field is recorded at the start of every block.

    bond_path (static; from `bond_fast_path`, host side) turns on the permanent-bond fast path:
    the bond history is carried as a `cpm.BondState` inside the scan and converted back at the end.
    """
    hist0 = state.bonds
    kernel = None
    if bond_path is not None:
        kernel = cpm.permanent_bonds(model.bonds, hist0, bond_path)
        state = dataclasses.replace(state, bonds=cpm.to_bond_state(hist0))
    step = functools.partial(leapfrog_step, model, cmap, recorder, k, bond_kernel=kernel)

    def one_block(s, _):
        frame = {"fields": jnp.where(model.free, cmap.displacement(s.q), model.loads.displacement(s.n * model.dt))}
        if recorder.sphere_damage:
            frame["sphere_damage"] = sphere_damage(model, s.bonds)
        s, recs = jax.lax.scan(lambda c, _: step(c), s, None, length=block)
        return s, (frame, recs)

    state, (frames, recs) = jax.lax.scan(one_block, state, None, length=n_blocks)
    if bond_path is not None:
        state = dataclasses.replace(state, bonds=cpm.from_bond_state(hist0, state.bonds))
    recs = jax.tree.map(lambda a: a.reshape((n_blocks * block,) + a.shape[2:]), recs)
    if recorder.sphere_damage:
        recs["sphere_damage_frames"] = frames["sphere_damage"]
    return state, frames["fields"], recs


def sphere_damage(model: Model, bonds) -> jax.Array:
    """Mean damage omega of each sphere's bonds [N] (0 for a sphere without bonds)."""
    omega = cpm.damage(bonds.kappa, contact_constants(model), model.material.dam_law, model.material.never_damage)
    if hasattr(bonds, "cohesive"):
        omega = jnp.where(bonds.cohesive, omega, 1.0)
    idx = jnp.concatenate([model.bonds.i, model.bonds.j])
    total = jax.ops.segment_sum(jnp.concatenate([omega, omega]), idx, num_segments=model.n_spheres)
    count = jax.ops.segment_sum(jnp.ones_like(idx, jnp.float64), idx, num_segments=model.n_spheres)
    return total / jnp.maximum(count, 1.0)


run_blocks = jax.jit(_run_blocks, static_argnames=("k", "n_blocks", "block", "bond_path"))


def bond_fast_path(model: Model, state: State) -> cpm.BondFastPath | None:
    """Host side: the permanent-bond fast path for this model and state, or None (general law)."""
    path = cpm.bond_fast_path(model.material, model.law, contact_constants(model), model.bonds, state.bonds)
    return None if path is None else contacts_fast_path(model, path)


def contacts_fast_path(model: Model, path: cpm.BondFastPath) -> cpm.BondFastPath:
    """`path` with `contacts` False when every late-contact slot is inert padding (host side)."""
    r_sum = np.asarray(model.contacts.r_sum)
    return dataclasses.replace(path, contacts=bool(np.any(r_sum != 0)))


def initial_state(model: Model, cmap, q0=None, qdot0=None, n0: int = 0) -> State:
    """State at rest (or at given coordinates q0 and half-step velocities qdot0) at step n0."""
    from . import cpm as _cpm

    size = cmap.mass.shape[0]
    q0 = jnp.zeros(size) if q0 is None else jnp.asarray(q0)
    qdot0 = jnp.zeros(size) if qdot0 is None else jnp.asarray(qdot0)
    return State(q=q0, qdot=qdot0, bonds=_cpm.bond_history(model.bonds),
                 contacts=_cpm.empty_history(model.contacts), n=jnp.asarray(n0, jnp.int64))


@dataclasses.dataclass
class Recording:
    """Host-side records of a run, every step unless stated (numpy, SI)."""

    steps: np.ndarray  # [n] base-dt step index of each record
    time: np.ndarray  # [n] s
    probe_displacement: np.ndarray  # [n, P, 3] m
    probe_velocity: np.ndarray  # [n, P, 3] m/s
    probe_acceleration: np.ndarray  # [n, P, 3] m/s^2
    kinetic_energy: np.ndarray  # [n] J
    group_force: np.ndarray  # [n, G, 3] N
    damage: np.ndarray  # [n, 3]: mean bond omega, max bond omega, live late contacts
    bond_energy: np.ndarray | None  # [n] J
    fields: np.ndarray  # [F, 3N] m
    field_steps: np.ndarray  # [F]
    sphere_damage: np.ndarray | None = None  # [F, N] mean bond damage per sphere at the field frames

    _FRAME_FIELDS = ("fields", "field_steps", "sphere_damage")

    def subsample_fields(self, stride: int) -> "Recording":
        """The same recording with field frames kept only at steps that are multiples of stride."""
        keep = self.field_steps % stride == 0
        return dataclasses.replace(self, **{name: getattr(self, name)[keep] for name in self._FRAME_FIELDS
                                            if getattr(self, name) is not None})

    @staticmethod
    def from_records(recs: dict, fields, n_first: int, k: int, dt: float, n_blocks: int, block: int) -> "Recording":
        """A chunk's host-side records (the per-step dict of `leapfrog_step`, the block fields of
        `_run_blocks`), starting at base step n_first with steps of k base steps of dt (s)."""
        steps = n_first + k * np.arange(n_blocks * block)
        return Recording(
            steps=steps, time=steps * dt, probe_displacement=recs["probe_displacement"],
            probe_velocity=recs["probe_velocity"], probe_acceleration=recs["probe_acceleration"],
            kinetic_energy=recs["kinetic_energy"], group_force=recs["group_force"], damage=recs["damage"],
            bond_energy=recs.get("bond_energy"), fields=np.asarray(fields),
            field_steps=n_first + k * block * np.arange(n_blocks), sphere_damage=recs.get("sphere_damage_frames"),
        )

    @staticmethod
    def concatenate(parts: list["Recording"]) -> "Recording":
        def cat(name):
            vals = [getattr(p, name) for p in parts]
            return None if vals[0] is None else np.concatenate(vals)
        return Recording(**{f.name: cat(f.name) for f in dataclasses.fields(Recording)})


class SimulationBlowUp(RuntimeError):
    """The run produced non-finite values or runaway kinetic energy; `recording` holds what was
    computed up to the last good chunk, `step` the first bad step."""

    def __init__(self, message, step, time, recording):
        super().__init__(message)
        self.step, self.time, self.recording = step, time, recording


def _first_bad_step(recs, steps, ke_limit):
    bad = ~np.isfinite(recs["kinetic_energy"]) | ~np.isfinite(recs["probe_displacement"]).all(axis=(1, 2))
    if ke_limit is not None:
        bad |= recs["kinetic_energy"] > ke_limit
    hits = np.flatnonzero(bad)
    return None if hits.size == 0 else int(steps[hits[0]])


def _culprit(state: State, cmap) -> str:
    qdot = np.asarray(state.qdot)
    q = np.asarray(state.q)
    bad = ~np.isfinite(q) | ~np.isfinite(qdot)
    idx = int(np.flatnonzero(bad)[0]) if bad.any() else int(np.argmax(np.abs(np.nan_to_num(qdot, nan=np.inf))))
    if isinstance(cmap, FullMap):
        return f"sphere {idx // 3} (axis {'xyz'[idx % 3]})"
    return f"mode {idx}"


@dataclasses.dataclass
class ChunkInfo:
    """Passed to the per-chunk callback (progress bars, checkpoints)."""

    done: int  # steps of this run completed
    total: int
    state: State
    recording: Recording
    wall_time: float
    compile_time: float


def chunk_schedule(n_steps: int, field_stride: int, chunk: int):
    """(n_blocks, block) of each chunk covering n_steps: chunks of about `chunk` steps made of
    blocks of field_stride steps (one field frame per block), then the remainder."""
    if n_steps < 1:
        raise ValueError(f"steps: must be >= 1 (got {n_steps})")
    per_chunk = max(1, chunk // field_stride) * field_stride
    done = 0
    while done < n_steps:
        left = n_steps - done
        if left >= per_chunk:
            n_blocks, block = per_chunk // field_stride, field_stride
        elif left >= field_stride:
            n_blocks, block = left // field_stride, field_stride
        else:
            n_blocks, block = 1, left
        done += n_blocks * block
        yield n_blocks, block


def simulate(model: Model, cmap, state: State, n_steps: int, recorder: Recorder, *, k: int = 1,
             chunk: int = 200, ke_limit: float | None = None,
             on_chunk: Callable[[ChunkInfo], None] | None = None,
             contact_manager=None, permanent_bonds: bool = True) -> tuple[State, Recording, dict]:
    """Run n_steps steps of size k * model.dt from `state`, in chunks of about `chunk` steps.

    The bonds take the permanent-bond fast path (`bond_fast_path`, the same law to round-off)
    whenever the model and the starting state allow it, unless permanent_bonds is False.

    Between chunks (never inside the scan): non-finite values or kinetic energy above ke_limit (J)
    stop the run with SimulationBlowUp carrying the partial recording; `contact_manager` (see
    `dem.model.ContactManager`) may rebuild the late-contact candidates, which returns a new model
    and state; `on_chunk` sees progress. Returns the final state, the recording and timings
    {"wall_time_s", "compile_time_s"} (compilation measured separately from the run).
    """
    parts: list[Recording] = []
    done = 0
    wall = comp = 0.0
    compiled: dict = {}
    # Checked once: the fast path leaves active, cohesive and w0 untouched, so bonds that are
    # permanent at the start stay so; only the contact flag follows the rebuilt candidates.
    path = bond_fast_path(model, state) if permanent_bonds else None
    for n_blocks, block in chunk_schedule(n_steps, recorder.field_stride, chunk):
        if contact_manager is not None:
            model, state = contact_manager.before_chunk(model, cmap, state)
            path = None if path is None else contacts_fast_path(model, path)
        key = (n_blocks, block, path, jax.tree.structure(model), tuple(np.shape(l) for l in jax.tree.leaves(model)))
        if key not in compiled:
            t0 = _time.perf_counter()
            compiled[key] = run_blocks.lower(model, cmap, recorder, k, n_blocks, block, state, path).compile()
            comp += _time.perf_counter() - t0
        t0 = _time.perf_counter()
        n_first = int(state.n)
        new_state, fields, recs = compiled[key](model, cmap, recorder, state)
        recs = jax.device_get(recs)
        fields = np.asarray(fields)
        wall += _time.perf_counter() - t0
        m = n_blocks * block
        part = Recording.from_records(recs, fields, n_first, k, float(model.dt), n_blocks, block)
        steps = part.steps
        bad = _first_bad_step(recs, steps, ke_limit)
        if bad is not None:
            good = Recording(**{
                f.name: None if getattr(part, f.name) is None else getattr(part, f.name)[
                    (part.field_steps if f.name in Recording._FRAME_FIELDS else part.steps) < bad]
                for f in dataclasses.fields(Recording)})
            partial = Recording.concatenate(parts + [good])
            raise SimulationBlowUp(
                f"simulation blew up at step {bad} (t = {bad * float(model.dt):.6e} s): "
                f"non-finite values or kinetic energy above {ke_limit} J; first offending {_culprit(new_state, cmap)}",
                bad, bad * float(model.dt), partial)
        state = new_state
        parts.append(part)
        done += m
        if on_chunk is not None:
            on_chunk(ChunkInfo(done=done, total=n_steps, state=state, recording=part, wall_time=wall,
                               compile_time=comp))
    return state, Recording.concatenate(parts), {"wall_time_s": wall, "compile_time_s": comp}
