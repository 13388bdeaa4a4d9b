"""From a typed experiment config to the engine's objects (specimen, material, loads, model)."""
from __future__ import annotations

import dataclasses

import numpy as np

from ..dem import cpm, dynamics as dy, loads as ld, model as md, specimen as sp
from ..dem.energy import prescribed_slots
from ..reduced import rom
from .schema import ExperimentConfig
from .sections import GroupConfig

_MATERIAL_FIELDS = [f.name for f in dataclasses.fields(cpm.CpmMaterial)]


@dataclasses.dataclass
class Setup:
    """Everything a run of one experiment needs besides its schedule."""

    config: ExperimentConfig
    specimen: sp.Specimen
    model: dy.Model
    contacts: md.ContactManager
    probe: int
    fixed: np.ndarray
    driven: np.ndarray

    def recorder(self, field_stride: int | None = None, groups=None, *, energy: bool = True,
                 sphere_damage: bool = True, frame_forces: bool = False) -> dy.Recorder:
        """The experiment's recorder: its probe, the driven group's force (or ``groups``) and the
        fields every ``field_stride`` steps (default output.field_stride); with energy and
        rotations also the work of the loads (the energy balance, `dem.energy`: YADE's CPM with
        rotations can create energy, docs/rotations.md 9.6; translation-only runs keep their cost);
        frame_forces: also the full-order force at the field frames (the error estimate of plain
        reduced runs)."""
        stride = self.config.output.field_stride if field_stride is None else field_stride
        work = energy and self.model.rotations
        return dy.make_recorder(self.specimen.n_spheres, [self.probe], [self.driven] if groups is None else groups,
                                field_stride=stride, energy=energy, sphere_damage=sphere_damage, work=work,
                                frame_forces=frame_forces,
                                work_bonds=prescribed_slots(self.model, self.model.bonds) if work else None)


def group_members(specimen: sp.Specimen, group: GroupConfig) -> np.ndarray:
    ranges = {a: r for a, r in (("x", group.x_range), ("y", group.y_range), ("z", group.z_range)) if r is not None}
    return sp.spheres_near_plane(specimen, group.axis, group.face, group.within, ranges)


def material_of(config: ExperimentConfig, density: float | None = None) -> cpm.CpmMaterial:
    """The config's CpmMaterial (the [material] keys of that name), optionally at another density."""
    values = {f: getattr(config.material, f) for f in _MATERIAL_FIELDS if hasattr(config.material, f)}
    if density is not None:
        values["density"] = density
    return cpm.CpmMaterial(**values)


def law_of(config: ExperimentConfig) -> cpm.LawOptions:
    return cpm.LawOptions(eps_soft=config.material.eps_soft, rel_kn_soft=config.material.rel_kn_soft)


def loads_of(config: ExperimentConfig, specimen: sp.Specimen):
    builder = ld.LoadBuilder(specimen.n_spheres)
    fixed = [group_members(specimen, g) for g in config.supports]
    for members in fixed:
        builder.fix(members)
    driven = group_members(specimen, config.load.group)
    if config.load.kind == "sine":
        builder.sine(driven, config.load.direction, config.load.amplitude, config.load.frequency,
                     ramp_periods=config.load.ramp_periods)
    else:
        builder.constant_velocity(driven, config.load.velocity)
    fixed = np.unique(np.concatenate(fixed)) if fixed else np.zeros(0, int)
    return builder.build(), fixed, driven


def build_setup(config: ExperimentConfig, density: float | None = None, damping: float | None = None) -> Setup:
    """Specimen, loads and model of an experiment (optionally at another density or damping)."""
    specimen = sp.load_packing(config.specimen.path)
    loads, fixed, driven = loads_of(config, specimen)
    model, contacts = md.build_model(
        specimen, material_of(config, density), loads, config.time.dt,
        damping=config.damping.run if damping is None else damping, law=law_of(config),
        int_radius=config.material.int_radius, rotations=config.model.rotations,
    )
    probe = sp.nearest_sphere(specimen, config.probe.point)
    return Setup(config=config, specimen=specimen, model=model, contacts=contacts, probe=probe,
                 fixed=fixed, driven=driven)


@dataclasses.dataclass(frozen=True)
class ReducedStep:
    """A reduced run's step: k base steps of dt, within the stable step of its basis."""

    k: int
    omega_max: float  # rad/s, highest frequency of the reduced model (Phi^T K Phi)
    dt_critical: float  # s


def reduced_step(config: ExperimentConfig, model: dy.Model, rmap, divides: int) -> ReducedStep:
    """`rom.stable_step_multiple` with the config's rom.safety and rom.min_steps_per_period, k a
    divisor of ``divides`` (so the records land on the full runs' field steps)."""
    return ReducedStep(*rom.stable_step_multiple(model, rmap, safety=config.rom.safety,
                                                 min_steps_per_period=config.rom.min_steps_per_period,
                                                 divides=divides))
