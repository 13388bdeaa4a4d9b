"""Config sections that several experiments share. The class defaults are the beam of
Application 1 (shared/reference/experiments.md); the experiments' own defaults are declared in
their ``*_config`` modules, beside their runners."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from ..dem.cpm import CpmMaterial, LawOptions
from ..dem.specimen import PACKAGED_PACKINGS, packaged_packing_path
from .schema import (ArrayOf, ConfigError, Tag, boolean, choice, fmt, group, int_list, integer, key, number,
                     range2, table, text, vec3)

_CPM = {f.name: f.default for f in dataclasses.fields(CpmMaterial)}
_LAW = {f.name: f.default for f in dataclasses.fields(LawOptions)}
SPHERE_DIAMETER = 7e-3   # m, of the packaged packings: the default thickness of a group


@group
class GroupConfig:
    """Spheres whose centre lies within ``within`` of the plane ``axis = face`` (and inside the
    optional coordinate ranges). Every DOF of a group is prescribed."""
    axis: str = key("y", choice(("x", "y", "z")), "-", "normal of the plane that selects the group (required)",
                    required=True)
    face: float = key(-0.2, number(), "m", "position of that plane along axis (required)", required=True)
    within: float = key(SPHERE_DIAMETER, number(0), "m",
                        "spheres whose centre is closer than this to the plane belong to the group")
    x_range: tuple[float, float] | None = key(None, range2(), "m", "optional: keep only spheres with lo <= x <= hi")
    y_range: tuple[float, float] | None = key(None, range2(), "m", "optional: keep only spheres with lo <= y <= hi")
    z_range: tuple[float, float] | None = key(None, range2(), "m", "optional: keep only spheres with lo <= z <= hi")


def _resolve_packing(s: "SpecimenConfig", base_dir: Path) -> "SpecimenConfig":
    if s.packing in PACKAGED_PACKINGS:
        return s
    try:
        path = (base_dir / Path(s.packing).expanduser()).resolve()
        ok = path.is_file()
    except (OSError, ValueError, RuntimeError):
        path, ok = base_dir / s.packing, False
    if not ok:
        raise ConfigError(f"specimen.packing: file not found: {fmt(str(path), 200)} (relative paths are relative "
                          f"to the config file's directory; packaged names: "
                          f"{', '.join(PACKAGED_PACKINGS)}) (got {fmt(s.packing)})")
    return SpecimenConfig(str(path))


@table("specimen", "Specimen: the sphere packing.", resolve=_resolve_packing,
       notes="A packaged name wins over a file of the same name; the loaded config stores a CSV path as an "
             "absolute path.")
class SpecimenConfig:
    packing: str = key("beam", text(f"a packaged name ({', '.join(PACKAGED_PACKINGS)}) or a CSV file path"), "-",
                       f"packaged packing ({', '.join(PACKAGED_PACKINGS)}) or CSV path (x,y,z,r columns), relative "
                       "to the config file")

    @property
    def path(self) -> Path:
        """The packing CSV file."""
        if self.packing in PACKAGED_PACKINGS:
            return packaged_packing_path(self.packing)
        return Path(self.packing)


@table("material", "CPM material (YADE's concrete particle model).",
       notes="YADE's CPM (reduced public law; see `shared/reference/cpm-law.md`, and docs/rotations.md with "
             "`[model] rotations = true`). The defaults "
             "are those of `dem.cpm.CpmMaterial` and `dem.cpm.LawOptions`. Checked: `rel_ductility > 1` when "
             "`dam_law = 0` (linear softening).")
class MaterialConfig:
    density: float = key(_CPM["density"], number(0), "kg/m^3", "sphere density rho")
    young: float = key(_CPM["young"], number(0), "Pa", "CPM bond normal modulus E (young)")
    poisson: float = key(_CPM["poisson"], number(0), "-", "CPM shear/normal stiffness ratio K_T/K_N (poisson)")
    sigma_t: float = key(_CPM["sigma_t"], number(0), "Pa", "initial cohesion (sigmaT)")
    friction_angle: float = key(_CPM["friction_angle"], number(0, math.pi / 2, hi_label="pi/2"), "rad",
                                "friction angle (atan 0.8)")
    eps_crack_onset: float = key(_CPM["eps_crack_onset"], number(0), "-",
                                 "tensile strain at damage onset (epsCrackOnset)")
    rel_ductility: float = key(_CPM["rel_ductility"], number(0), "-",
                               "relative ductility (relDuctility); > 1 when dam_law = 0")
    int_radius: float = key(1.5, number(1, lo_open=False), "-",
                            "bond detection factor: pairs closer than int_radius (r1 + r2) at t = 0 are bonded")
    dam_law: int = key(_CPM["dam_law"], choice((0, 1)), "-", "damage law: 1 exponential, 0 linear softening (damLaw)")
    equiv_strain_shear_contrib: float = key(_CPM["equiv_strain_shear_contrib"], number(0, lo_open=False), "-",
                                            "weight of shear strain in the equivalent strain (equivStrainShearContrib)")
    eps_soft: float = key(_LAW["eps_soft"], number(), "-", "compressive cap strain (epsSoft); the cap is off unless < 0")
    rel_kn_soft: float = key(_LAW["rel_kn_soft"], number(0, 1, lo_open=False, hi_open=False), "-",
                             "slope factor of the compressive cap (relKnSoft)")

    def validate(self) -> None:
        if self.dam_law == 0 and not self.rel_ductility > 1:
            raise ConfigError(f"material.rel_ductility: must be a number > 1 when material.dam_law = 0 "
                              f"(got {fmt(self.rel_ductility)})")


SUPPORTS = ArrayOf(
    "supports", GroupConfig, (GroupConfig("y", -0.2, SPHERE_DIAMETER),),
    "fixed groups: one [[supports]] table per group (all DOFs fixed)\n"
    "group keys: axis, face [m], within [m], optional x_range/y_range/z_range = [lo, hi] [m]",
    notes="A non-empty array of group tables, all DOFs fixed:\n\n"
          "```toml\n[[supports]]\naxis = \"x\"\nface = -0.1\nwithin = 7e-3\n```")


@table("load", "Driven group: group = {axis, face [m], within [m], optional x_range/y_range/z_range [m]}.\n"
               "kind = \"sine\" uses direction, amplitude, frequency; kind = \"velocity\" uses velocity.",
       tag=Tag("kind", {"sine": ("direction", "amplitude", "frequency", "ramp_periods"), "velocity": ("velocity",)},
               {"velocity": {"velocity": (0.0, 0.06, 0.0)}}),
       notes="`kind = \"sine\"` prescribes u(t) = amplitude r(t) sin(2 pi frequency t) direction, u(0) = 0; with "
             "`ramp_periods = 0` (the default) r = 1, a sudden start at full velocity; with n > 0 the sine's "
             "amplitude rises with a raised-cosine envelope over its first n periods, r(t) = 0.5 (1 - cos(pi t / "
             "(n T))) for t < n T = n / frequency, then 1 (a smooth start); `kind = \"velocity\"` prescribes "
             "u(t) = velocity t. The keys of the other kind are rejected (`load.velocity: not allowed when load.kind = 'sine'`); switching `kind` gives the new "
             "kind's defaults (velocity: `[0.0, 0.06, 0.0]`). In the loaded `LoadConfig` the fields of the other "
             "kind are `None`.")
class LoadConfig:
    """A driven group. kind "sine": u(t) = amplitude * r(t) * sin(2 pi frequency t) * direction
    (direction is a unit vector; r the raised-cosine ramp over the first ramp_periods periods, 1
    when 0); kind "velocity": u(t) = velocity * t. The fields of the other kind are None."""
    group: GroupConfig = key(GroupConfig("y", 0.2, SPHERE_DIAMETER), GroupConfig, "-",
                             "driven spheres: a group table {axis, face, within, x_range, y_range, z_range}")
    kind: str = key("sine", choice(("sine", "velocity")), "-", "prescribed motion: sine or velocity")
    direction: tuple[float, float, float] | None = key((0.0, 0.0, 1.0), vec3(nonzero=True), "-",
                                                       "sine: direction of the displacement (normalised)")
    amplitude: float | None = key(8e-5, number(0), "m", "sine: displacement amplitude A")
    frequency: float | None = key(2.5e3, number(0), "Hz", "sine: frequency f; u = A sin(2 pi f t) direction")
    ramp_periods: float | None = key(0.0, number(0, lo_open=False), "periods",
                                     "sine: the sine's amplitude rises with a raised-cosine envelope over its first "
                                     "n periods (0: sudden start)")
    velocity: tuple[float, float, float] | None = key(None, vec3(), "m/s",
                                                      "velocity: constant velocity of the group; u = velocity t")


@table("time", "Time stepping: step n is at t = n dt.")
class TimeConfig:
    dt: float = key(7.545e-7, number(0), "s", "time step")
    steps: int = key(6000, integer(1), "-", "number of steps of the main runs")
    chunk: int = key(200, integer(1), "-", "steps per jitted scan chunk (progress, NaN checks, checkpoints)")


@table("probe", "Probe sphere (histories of its displacement, velocity, acceleration).")
class ProbeConfig:
    point: tuple[float, float, float] = key((0.0106, 0.0087, 0.0129), vec3(), "m",
                                            "the probe is the sphere whose centre is nearest this point")


@table("damping", "YADE-style local damping factors lambda, in [0, 1).",
       notes="YADE-style local damping (paper Eq. 23) acting on full-order accelerations.")
class DampingConfig:
    snapshot: float = key(0.3, number(0, 1, lo_open=False), "-", "local (YADE) damping of the snapshot runs")
    run: float = key(0.0, number(0, 1, lo_open=False), "-", "local damping of the main (full- and reduced-order) runs")


@table("output", "Results output.")
class OutputConfig:
    field_stride: int = key(10, integer(1), "steps", "stride of the stored displacement fields")
    vtk: bool = key(False, boolean(), "-", "also write VTK files of the stored fields")


@table("run", "Run control.")
class RunConfig:
    checkpoint_every: int = key(10, integer(0), "chunks", "checkpoint every this many chunks; 0 = never")
    ke_growth_limit: float = key(1e3, number(1), "-", "abort when the kinetic energy grows by more than this "
                                                      "factor over one chunk (blow-up)")


@table("snapshots", "POD snapshots: displacement fields of the damped run.",
       notes="Checked: `stride < steps` (at least two snapshots), and the largest `rom.modes` (beam) or "
             "`calibrate.modes` is at most `steps // stride`. `steps` is not checked against `time.steps` (so "
             "`--steps` can shorten a run); the runner uses at most `time.steps` steps.")
class SnapshotsConfig:
    steps: int = key(1000, integer(2), "steps", "snapshots come from the first this many steps of the damped run "
                                                "(capped at time.steps)")
    stride: int = key(1, integer(1), "steps", "take a snapshot every this many steps")

    @property
    def count(self) -> int:
        return self.steps // self.stride

    def validate(self) -> None:
        if self.stride >= self.steps:
            raise ConfigError(f"snapshots.stride: must be an integer in [1, snapshots.steps - 1] = "
                              f"[1, {self.steps - 1}] (at least 2 snapshots) (got {self.stride})")


@table("rom", "Reduced-order (POD/Galerkin) runs.")
class RomConfig:
    modes: tuple[int, ...] = key((5, 10, 20, 50, 100), int_list(1), "-", "numbers of POD modes of the reduced runs")
    safety: float = key(0.9, number(0, 1, hi_open=False), "-", "safety factor on the reduced stable time step")
    min_steps_per_period: int = key(40, integer(2), "-",
                                    "at least this many steps per period of the highest retained mode")
    mean_removal: bool = key(False, boolean(), "-", "subtract the snapshot mean (u_ref) before the SVD")


@table("hyper_reduction", "", optional=True,
       notes="Absent by default (`config.hyper_reduction is None`: off); present, even empty, turns it on with "
             "these defaults. The beam adds the case `hrom_m<modes>` (the damped run's basis cut to `modes`, "
             "weights trained on the plain reduced run's first `snapshots.steps` steps); the plate adds "
             "`hrom/rho<value>` for every predicted density (the pooled basis cut to `modes`, at most "
             "`sweep.modes`; weights trained on that density's own plain reduced run over the whole horizon, at "
             "the `rom/` cases' step). `tolerance` is the relative residual of the non-negative least-squares "
             "fit; 0 keeps every bond with weight 1.")
class HyperReductionConfig:
    tolerance: float = key(1e-4, number(0, lo_open=False), "-", "hyper-reduction tolerance")
    modes: int = key(10, integer(1), "-", "force modes of the hyper-reduction")


@table("model", "Degrees of freedom of the spheres.",
       notes="`rotations = true`: 6 DOFs per sphere, as YADE runs the CPM by default (docs/rotations.md): angular "
             "velocities with the inertia 2/5 m r^2 and the same local damping, the spin terms and the twist in "
             "the shear strain, torques of the shear force at the contact point. Fully prescribed spheres (supports, "
             "the driven group) have their rotations held. The rotations are carried as r theta (m), so that "
             "snapshots, bases and reduced coordinates weigh them like displacements; only the full-order runs "
             "are checked against YADE with rotations (the reduced cases run, unverified).")
class ModelConfig:
    rotations: bool = key(False, boolean(), "-", "the spheres rotate (YADE's default); false = translations only "
                                                 "(the paper's model)")


COMMON = (SpecimenConfig, MaterialConfig, ModelConfig, SUPPORTS, LoadConfig, TimeConfig, ProbeConfig,
          DampingConfig, OutputConfig, RunConfig)

