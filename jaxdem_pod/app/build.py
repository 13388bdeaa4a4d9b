"""From a typed experiment config to the engine's objects (specimen, material, loads, model)."""
from __future__ import annotations

import dataclasses

import numpy as np

from ..dem import cpm, dynamics as dy, loads as ld, model as md, specimen as sp
from .config import ExperimentConfig, GroupConfig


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

    def recorder(self, field_stride: int | None = None, groups=None) -> dy.Recorder:
        stride = self.config.output.field_stride if field_stride is None else field_stride
        return dy.make_recorder(self.specimen.n_spheres, [self.probe],
                                [self.driven] if groups is None else groups, field_stride=stride,
                                sphere_damage=True)


def group_members(specimen: sp.Specimen, group: GroupConfig) -> np.ndarray:
    ranges = {a: r for a, r in (("x", group.x_range), ("y", group.y_range), ("z", group.z_range)) if r is not None}
    return sp.spheres_near_plane(specimen, group.axis, group.face, group.within, ranges)


def material_of(config: ExperimentConfig, density: float | None = None) -> cpm.CpmMaterial:
    m = config.material
    return cpm.CpmMaterial(
        density=m.density if density is None else density, young=m.young, poisson=m.poisson,
        sigma_t=m.sigma_t, friction_angle=m.friction_angle, eps_crack_onset=m.eps_crack_onset,
        rel_ductility=m.rel_ductility, equiv_strain_shear_contrib=m.equiv_strain_shear_contrib,
        dam_law=m.dam_law,
    )


def law_of(config: ExperimentConfig) -> cpm.LawOptions:
    return cpm.LawOptions(eps_soft=config.material.eps_soft, rel_kn_soft=config.material.rel_kn_soft)


def loads_of(config: ExperimentConfig, specimen: sp.Specimen):
    builder = ld.LoadBuilder(specimen.n_spheres)
    fixed = [group_members(specimen, g) for g in config.supports]
    for members in fixed:
        builder.fix(members)
    driven = group_members(specimen, config.load.group)
    if config.load.kind == "sine":
        builder.sine(driven, config.load.direction, config.load.amplitude, config.load.frequency)
    else:
        builder.constant_velocity(driven, config.load.velocity)
    fixed = np.unique(np.concatenate(fixed)) if fixed else np.zeros(0, int)
    return builder.build(), fixed, driven


def build_setup(config: ExperimentConfig, density: float | None = None, damping: float | None = None) -> Setup:
    """Specimen, loads and model of an experiment (optionally at another density or damping)."""
    specimen = sp.load_packing(config.specimen.path if hasattr(config.specimen, "path") else config.specimen.packing)
    loads, fixed, driven = loads_of(config, specimen)
    model, contacts = md.build_model(
        specimen, material_of(config, density), loads, config.time.dt,
        damping=config.damping.run if damping is None else damping, law=law_of(config),
        int_radius=config.material.int_radius,
    )
    probe = sp.nearest_sphere(specimen, config.probe.point)
    return Setup(config=config, specimen=specimen, model=model, contacts=contacts, probe=probe,
                 fixed=fixed, driven=driven)
