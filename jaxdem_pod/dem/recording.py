"""What a run records: the scan's recorder (`Recorder`, jax), the host-side records of a run and
the errors a run reports (numpy, SI units)."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..pytree import pytree_dataclass, static_field
from . import assembly as asm
from . import energy


@pytree_dataclass
class Recorder:
    """What the scan records. probe_dofs: [P, 3] DOF indices of the probe spheres; groups: [G, N]
    0/1 weights of sphere groups whose received bond force is recorded (reactions, N);
    field_stride: displacement fields are kept every field_stride steps; sphere_damage: also keep,
    at the same frames, each sphere's mean bond damage omega (for ParaView); slot_forces: also keep
    every step's force of every slot (bonds, then contacts; training data of hyper-reduction); work:
    with energy, also the work of the prescribed motion and the prescribed DOFs' kinetic energy
    (`dem.energy`, the energy balance; off by default: it gathers the loads at every slot, or at
    work_bonds only, the bond slots `energy.prescribed_slots` of the recorded model);
    frame_forces: also keep, at the field frames, the full-order internal force the step from
    that frame evaluates (the residual of a reduced run's trajectory, `reduced.estimate`)."""

    probe_dofs: jax.Array
    groups: jax.Array
    field_stride: int = static_field(default=10)
    energy: bool = static_field(default=True)
    sphere_damage: bool = static_field(default=False)
    slot_forces: bool = static_field(default=False)
    work: bool = static_field(default=False)
    frame_forces: bool = static_field(default=False)
    work_bonds: jax.Array | None = None


def make_recorder(n_spheres: int, probes=(), groups=(), field_stride: int = 10, energy: bool = True,
                  sphere_damage: bool = False, slot_forces: bool = False, work: bool = False,
                  frame_forces: bool = False, work_bonds=None) -> Recorder:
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
                    sphere_damage=sphere_damage, slot_forces=slot_forces, work=work,
                    frame_forces=frame_forces,
                    work_bonds=None if work_bonds is None else jnp.asarray(work_bonds, jnp.int32))


def frame_force(model, out_b, out_c) -> jax.Array:
    """The full-order internal force [3N] (N, zero on prescribed DOFs) of a step's slot law
    outputs: the scatter-add over every slot, which a reduced map's step otherwise skips
    (`reduced.rom.SlotBasis`), at the field frames only."""
    return jnp.where(model.free, asm.scatter_forces(model, out_b, out_c), 0.0)


def block_with_frame_force(step, state, block: int):
    """`block` steps of step(state, frame) -> (state, records) from `state`, the first (the
    block's field frame) with frame = True, whose records carry "frame_force": (state, per-step
    records, that force [n_dofs]). The first step is peeled off the scan: a force kept through the
    scan's carry behind a per-step `lax.cond` made XLA store every step's slot forces (+12 % on the
    elastic beam's rom_m10 at k = 5, against +0-2 % now)."""
    state, first = step(state, True)
    force = first.pop("frame_force")
    state, rest = jax.lax.scan(lambda s, _: step(s, False), state, None, length=block - 1)
    return state, jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, rest), force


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
    frame_forces: np.ndarray | None = None  # [F, 3N] N: full-order internal force at the field frames (free DOFs)
    slot_forces: np.ndarray | None = None  # [n, S, 3] N: force on sphere i of every slot (bonds, then contacts);
    # with rotations [n, S, 9]: the force, then T_i / r_i and T_j / r_j (N)
    # With rotations (fields are then [F, 6N]: u, then r theta, m):
    probe_angular_velocity: np.ndarray | None = None  # [n, P, 3] rad/s
    rotational_kinetic_energy: np.ndarray | None = None  # [n] J, included in kinetic_energy
    # With energy and work (dem.energy): the work of the prescribed motion in each step, the prescribed DOFs' share of kinetic_energy
    load_work: np.ndarray | None = None  # [n] J
    prescribed_kinetic_energy: np.ndarray | None = None  # [n] J

    FRAME_FIELDS = ("fields", "field_steps", "sphere_damage", "frame_forces")

    def _select(self, keep_steps, keep_frames) -> "Recording":
        def pick(name):
            value = getattr(self, name)
            return None if value is None else value[keep_frames if name in self.FRAME_FIELDS else keep_steps]
        return Recording(**{f.name: pick(f.name) for f in dataclasses.fields(Recording)})

    def subsample_fields(self, stride: int) -> "Recording":
        """The same recording with field frames (and their damage) kept only at steps that are
        multiples of stride."""
        return self._select(slice(None), self.field_steps % stride == 0)

    def without_first_frame(self) -> "Recording":
        """The same records without the first field frame (and its damage)."""
        return self._select(slice(None), slice(1, None))

    def before(self, step: int) -> "Recording":
        """The records of the steps before `step` (and the field frames before it)."""
        return self._select(self.steps < step, self.field_steps < step)

    @staticmethod
    def from_records(recs: dict, fields, n_first: int, k: int, dt: float, n_blocks: int, block: int) -> "Recording":
        """A chunk's host-side records (the per-step dict of `dynamics.leapfrog_step`, the block
        fields of `dynamics.run_chunk`), starting at base step n_first with steps of k base steps
        of dt (s)."""
        steps = n_first + k * np.arange(n_blocks * block)
        return Recording(
            steps=steps, time=steps * dt, probe_displacement=recs["probe_displacement"],
            probe_velocity=recs["probe_velocity"], probe_acceleration=recs["probe_acceleration"],
            kinetic_energy=recs["kinetic_energy"], group_force=recs["group_force"], damage=recs["damage"],
            bond_energy=recs.get("bond_energy"), fields=np.asarray(fields),
            field_steps=n_first + k * block * np.arange(n_blocks), sphere_damage=recs.get("sphere_damage_frames"),
            frame_forces=recs.get("frame_forces"),
            slot_forces=recs.get("slot_forces"), probe_angular_velocity=recs.get("probe_angular_velocity"),
            rotational_kinetic_energy=recs.get("rotational_kinetic_energy"), load_work=recs.get("load_work"),
            prescribed_kinetic_energy=recs.get("prescribed_kinetic_energy"),
        )

    @staticmethod
    def concatenate(parts: list["Recording"]) -> "Recording":
        def cat(name):
            vals = [getattr(p, name) for p in parts]
            return None if vals[0] is None else np.concatenate(vals)
        return Recording(**{f.name: cat(f.name) for f in dataclasses.fields(Recording)})

    def energy_balance(self, tolerance: float = energy.BALANCE_TOLERANCE):
        """(W [n], D [n], first step whose dissipation is below -tolerance of the run's energy, or
        None) of a recording with energy records (`dem.energy.balance`, J); None without them."""
        if self.load_work is None or self.bond_energy is None:
            return None
        return energy.balance(self.steps, self.load_work, self.kinetic_energy, self.prescribed_kinetic_energy,
                              self.bond_energy, tolerance)

    def first_bad_step(self, ke_limit: float | None = None) -> int | None:
        """The first step whose records are non-finite or whose kinetic energy exceeds ke_limit (J)."""
        bad = ~np.isfinite(self.kinetic_energy) | ~np.isfinite(self.probe_displacement).all(axis=(1, 2))
        if ke_limit is not None:
            bad |= self.kinetic_energy > ke_limit
        hits = np.flatnonzero(bad)
        return None if hits.size == 0 else int(self.steps[hits[0]])


def kinetic_energy_limit(model, growth: float) -> float | None:
    """Kinetic energy no physical run of this model reaches (J): `growth` times that of the whole
    specimen moving at the fastest prescribed speed; None without prescribed motion (host side)."""
    loads = model.loads
    speed = float(np.max(np.abs(np.asarray(loads.velocity)), initial=0.0))
    amp = np.asarray(loads.sine_amplitude)
    if amp.size:
        speed = max(speed, float(np.max(np.abs(amp).max(axis=1) * 2 * np.pi * np.asarray(loads.sine_frequency))))
    if speed == 0:
        return None
    mass = float(np.sum(np.asarray(model.material.density) * np.asarray(model.volumes)))
    return growth * 0.5 * mass * speed ** 2


class SimulationBlowUp(RuntimeError):
    """The run produced non-finite values or runaway kinetic energy; `recording` holds what was
    computed before the first bad step, `step` that step, `culprit` the first offending DOF."""

    def __init__(self, message, step, time, recording, culprit: str = ""):
        super().__init__(message)
        self.step, self.time, self.recording, self.culprit = step, time, recording, culprit


@dataclasses.dataclass
class ChunkInfo:
    """Passed to the per-chunk callback (progress bars, checkpoints): steps of this run completed,
    the state after the chunk (stacked over members for a batch), this chunk's recording of each
    member, and the wall and compile time so far (s)."""

    done: int
    total: int
    state: object
    recordings: list[Recording]
    wall_time: float
    compile_time: float

    @property
    def recording(self) -> Recording:
        """The chunk's recording of a single run."""
        return self.recordings[0]
