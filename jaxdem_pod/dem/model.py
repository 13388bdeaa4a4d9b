"""Building a full-order model from a specimen, and keeping its late-contact list current."""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..pytree import replace
from . import contacts as _contacts
from . import cpm
from .dynamics import Model, State
from .loads import PrescribedMotion, with_rotations
from .specimen import Specimen, check_no_coincident


def p_wave_time_step(radii, density, young) -> float:
    """YADE's PWaveTimeStep: min over spheres of r sqrt(rho / E) (s)."""
    return float(np.min(np.asarray(radii)) * np.sqrt(float(density) / float(young)))


def validate_material(material: cpm.CpmMaterial) -> None:
    """One-line errors naming the parameter and its allowed range."""
    checks = [
        ("density", material.density, lambda v: v > 0, "> 0 (kg/m^3)"),
        ("young", material.young, lambda v: v > 0, "> 0 (Pa)"),
        ("poisson", material.poisson, lambda v: v > 0, "> 0 (shear/normal stiffness ratio)"),
        ("sigma_t", material.sigma_t, lambda v: v >= 0, ">= 0 (Pa)"),
        ("friction_angle", material.friction_angle, lambda v: 0 <= v < np.pi / 2, "in [0, pi/2) rad"),
        ("eps_crack_onset", material.eps_crack_onset, lambda v: v > 0, "> 0"),
        ("rel_ductility", material.rel_ductility, lambda v: v > 1, "> 1"),
        ("equiv_strain_shear_contrib", material.equiv_strain_shear_contrib, lambda v: v >= 0, ">= 0"),
    ]
    for name, value, ok, allowed in checks:
        v = float(value)
        if not (np.isfinite(v) and ok(v)):
            raise ValueError(f"material.{name}: must be {allowed} (got {v!r})")
    if material.dam_law not in (0, 1):
        raise ValueError(f"material.dam_law: must be 0 or 1 (got {material.dam_law!r})")


def build_model(specimen: Specimen, material: cpm.CpmMaterial, loads: PrescribedMotion, dt: float, *,
                damping: float = 0.0, law: cpm.LawOptions | None = None, int_radius: float = 1.5,
                skin: float | None = None, contact_capacity: int | None = None,
                check_time_step: bool = True, permanent_bonds: bool = True,
                rotations: bool = False) -> tuple[Model, "ContactManager"]:
    """Bonds at t = 0 for pairs within int_radius (r_i + r_j), late-contact candidates within
    skin (m, default one sphere radius) of touching, and checks of every input.

    rotations: the spheres rotate (YADE's default; docs/rotations.md). `loads` may then be given
    on 6N DOFs, or on 3N (`loads.with_rotations` extends them: fully prescribed spheres are held).

    The bonds run the permanent-bond law when they cannot break (`cpm.select_law`; the same
    arithmetic without creation and removal) unless permanent_bonds is False.

    Raises ValueError for a non-physical material, dt <= 0 or above the P-wave limit
    r sqrt(rho / E), damping outside [0, 1), coincident spheres.
    """
    validate_material(material)
    dt = float(dt)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"time.dt: must be a finite number > 0 (got {dt!r})")
    dt_p = p_wave_time_step(specimen.radii, material.density, material.young)
    if check_time_step and dt > dt_p:
        raise ValueError(f"time.dt: {dt:.4e} s is above the P-wave limit r sqrt(rho/E) = {dt_p:.4e} s; "
                         f"use dt <= {dt_p:.4e} s (YADE's examples use 0.8 of it)")
    if not (0.0 <= damping < 1.0):
        raise ValueError(f"damping: must be in [0, 1) (got {damping!r})")
    if rotations and loads.prescribed.shape == (3 * specimen.n_spheres,):
        loads = with_rotations(loads)
    if loads.prescribed.shape != ((6 if rotations else 3) * specimen.n_spheres,):
        raise ValueError("loads: built for a different number of spheres (or DOFs per sphere)")
    check_no_coincident(specimen)
    bonds = _contacts.bond_slots(specimen, int_radius)
    bonded = np.stack([np.asarray(bonds.i), np.asarray(bonds.j)], axis=1)
    skin = float(specimen.radii.max()) if skin is None else float(skin)
    cand = _contacts.find_candidates(specimen, np.zeros((specimen.n_spheres, 3)), bonded, skin, contact_capacity)
    law = law or cpm.LawOptions()
    model = Model(
        x0=specimen.positions, radii=specimen.radii, volumes=4.0 / 3.0 * np.pi * specimen.radii ** 3,
        material=material, law=law, bonds=bonds,
        contacts=_contacts.candidate_slots(specimen, cand), loads=loads, dt=dt, damping=float(damping),
        bond_law=cpm.select_law(material, law, cpm.mix_materials(material), permanent=permanent_bonds),
        rotations=bool(rotations),
    )
    return model, ContactManager(specimen=specimen, bonded=bonded, candidates=cand)


@dataclasses.dataclass
class ContactManager:
    """Rebuilds the late-contact candidates between chunks once a sphere has moved more than half
    the skin since the last build (or when the driver asks), growing the slot capacity when the
    candidates outgrow it. The model it hands out carries the build's displacements
    (`Model.skin_origin`), so each step records how far the spheres have moved since; a chunk in
    which that passed half the skin is cut there and redone (`cut`, `dem.driver.drive`): no pair
    can then close its gap of more than the skin unseen. rebuilds and redos count both."""

    specimen: Specimen
    bonded: np.ndarray
    candidates: _contacts.ContactCandidates
    rebuilds: int = 0
    redos: int = 0

    def restore(self, model: Model, pairs, u_at_build, capacity: int) -> Model:
        """The model with the candidate list of a checkpoint (for resuming a run bit-identically)."""
        pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
        self.candidates = _contacts.ContactCandidates(pairs=pairs, capacity=int(capacity),
                                                      skin=self.candidates.skin, u_at_build=np.asarray(u_at_build))
        return replace(model, contacts=_contacts.candidate_slots(self.specimen, self.candidates),
                       skin_origin=np.zeros((0, 3)))

    def before_chunk(self, model: Model, cmap, state: State, rebuild: bool = False) -> tuple[Model, State]:
        """The model and state for the next chunk: candidates rebuilt at `state` when a sphere has
        moved more than half the skin since the last build, or when `rebuild` asks and the last
        build was not at these displacements."""
        u = np.where(np.asarray(model.free), np.asarray(cmap.displacement(state.q)),
                     np.asarray(model.loads.displacement(float(state.n) * float(model.dt))))[:3 * model.n_spheres]
        at_build = np.array_equal(u.reshape(-1, 3), self.candidates.u_at_build)
        if not (self.candidates.needs_rebuild(u) or (rebuild and not at_build)):
            if model.skin_origin.shape[0] == 0:
                model = replace(model, skin_origin=jnp.asarray(self.candidates.u_at_build))
            return model, state
        new = _contacts.find_candidates(self.specimen, u, self.bonded, self.candidates.skin,
                                        self.candidates.capacity)
        slots = _contacts.candidate_slots(self.specimen, new)
        hist = _contacts.carry_history(self.candidates, state.contacts, new, slots)
        self.candidates = new
        self.rebuilds += 1
        return replace(model, contacts=slots, skin_origin=jnp.asarray(new.u_at_build)), replace(state, contacts=hist)

    def cut(self, recs) -> int | None:
        """The index, within a chunk's records, of the first step whose force saw a sphere more
        than half the skin from the last build (its late contacts may be missing), or None."""
        hits = np.flatnonzero(np.asarray(recs["skin_displacement"]) > 0.5 * self.candidates.skin)
        if hits.size == 0:
            return None
        self.redos += 1
        return int(hits[0])


def model_with_damping(model: Model, damping: float) -> Model:
    return replace(model, damping=float(damping))


def with_general_law(model: Model) -> Model:
    """The model with its bonds on the general law (creation and removal masks kept)."""
    return replace(model, bond_law=dataclasses.replace(model.bond_law, permanent=False))

