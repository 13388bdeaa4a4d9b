"""Strict, typed experiment configuration (TOML).

    cfg = load_config("experiments/beam_vibration.toml", overrides=["material.density=4400"])

Everything the loader rejects raises :class:`ConfigError` (a ``ValueError``) with a one-line
message that names the full dotted key and what is allowed, e.g.
``material.density: must be a number > 0 (got -4800)``. Unknown keys and sections are errors at
every level; so are wrong types (a bool is not a number; an int is accepted where a float is
expected), NaN and infinities, values out of range, vectors of the wrong length and sections
that belong to another experiment.

The defaults of every field are the paper's setups, reconstructed in
``shared/reference/experiments.md``; :func:`default_config` builds them, and the files in
``experiments/`` spell them out key by key. ``docs/configs.md`` documents every key.

The loaded :class:`ExperimentConfig` is frozen and hashable. ``config.toml_text`` is the fully
resolved configuration (every key, defaults and ``--set`` overrides included) re-serialised as
TOML, so that results files store exactly what ran: ``parse_config(cfg.toml_text) == cfg``.
"""
from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

__all__ = [
    "ConfigError",
    "EXPERIMENTS",
    "PACKAGED_PACKINGS",
    "CALIBRATABLE",
    "GroupConfig",
    "SpecimenConfig",
    "MaterialConfig",
    "LoadConfig",
    "TimeConfig",
    "ProbeConfig",
    "DampingConfig",
    "OutputConfig",
    "RunConfig",
    "SnapshotsConfig",
    "RomConfig",
    "HyperReductionConfig",
    "SweepConfig",
    "UniaxialConfig",
    "AdaptiveConfig",
    "CalibrateConfig",
    "ExperimentConfig",
    "load_config",
    "parse_config",
    "default_config",
    "dumps_toml",
    "commented_toml",
    "field_docs",
    "sections_of",
    "packaged_packing_path",
]

EXPERIMENTS = ("beam_vibration", "plate_density_sweep", "uniaxial", "calibrate")
PACKAGED_PACKINGS = ("beam", "plate")
# Material parameters a calibration may fit (continuous ones; int_radius changes the bond
# topology and dam_law is discrete).
CALIBRATABLE = ("density", "young", "poisson", "sigma_t", "friction_angle",
                "eps_crack_onset", "rel_ductility")


class ConfigError(ValueError):
    """An invalid configuration; the message is one line and names the dotted key."""

    def __init__(self, message: str):
        super().__init__(str(message).replace("\r", "\\r").replace("\n", "\\n"))


# --------------------------------------------------------------------------------------------
# dataclasses (field defaults = the beam of Application 1; default_config() has the others)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class GroupConfig:
    """Spheres whose centre lies within ``within`` of the plane ``axis = face`` (and inside the
    optional coordinate ranges). Every DOF of a group is prescribed."""
    axis: str = "y"
    face: float = -0.2
    within: float = 7e-3
    x_range: tuple[float, float] | None = None
    y_range: tuple[float, float] | None = None
    z_range: tuple[float, float] | None = None


@dataclass(frozen=True)
class SpecimenConfig:
    # "beam" / "plate" (packaged) or the absolute path of a CSV file (x,y,z,r per line).
    packing: str = "beam"

    @property
    def path(self) -> Path:
        """The packing CSV file."""
        if self.packing in PACKAGED_PACKINGS:
            return packaged_packing_path(self.packing)
        return Path(self.packing)


@dataclass(frozen=True)
class MaterialConfig:
    density: float = 4800.0
    young: float = 24e9
    poisson: float = 0.2
    sigma_t: float = 3.5e6
    friction_angle: float = math.atan(0.8)
    eps_crack_onset: float = 1e-4
    rel_ductility: float = 30.0
    int_radius: float = 1.5
    dam_law: int = 1
    equiv_strain_shear_contrib: float = 0.0
    eps_soft: float = 1.0
    rel_kn_soft: float = 0.3


@dataclass(frozen=True)
class LoadConfig:
    """A driven group. kind "sine": u(t) = amplitude * sin(2 pi frequency t) * direction
    (direction is a unit vector); kind "velocity": u(t) = velocity * t. The fields of the other
    kind are None."""
    group: GroupConfig = GroupConfig("y", 0.2, 7e-3)
    kind: str = "sine"
    direction: tuple[float, float, float] | None = (0.0, 0.0, 1.0)
    amplitude: float | None = 8e-5
    frequency: float | None = 2.5e3
    velocity: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class TimeConfig:
    dt: float = 7.545e-7
    steps: int = 6000
    chunk: int = 200


@dataclass(frozen=True)
class ProbeConfig:
    point: tuple[float, float, float] = (0.0106, 0.0087, 0.0129)


@dataclass(frozen=True)
class DampingConfig:
    snapshot: float = 0.3   # local damping of the snapshot (training) runs
    run: float = 0.0        # local damping of the main runs


@dataclass(frozen=True)
class OutputConfig:
    field_stride: int = 10
    vtk: bool = False


@dataclass(frozen=True)
class RunConfig:
    checkpoint_every: int = 10      # chunks; 0 = never
    ke_growth_limit: float = 1e3


@dataclass(frozen=True)
class SnapshotsConfig:
    steps: int = 1000
    stride: int = 1


@dataclass(frozen=True)
class RomConfig:
    modes: tuple[int, ...] = (5, 10, 20, 50, 100)
    safety: float = 0.9
    min_steps_per_period: int = 40
    mean_removal: bool = False


@dataclass(frozen=True)
class HyperReductionConfig:
    tolerance: float = 1e-4
    modes: int = 10


@dataclass(frozen=True)
class SweepConfig:
    train_densities: tuple[float, ...] = (3600.0, 4000.0, 4400.0, 4800.0, 5200.0)
    predict_densities: tuple[float, ...] = (3680.0, 3910.0, 4200.0, 4670.0, 5050.0)
    snapshots_per_density: int = 1000
    modes: int = 23
    kfold: bool = True


@dataclass(frozen=True)
class UniaxialConfig:
    mode: str = "tension"
    strain_rate: float = 0.15       # 1/s, magnitude
    length: float = 0.4
    radius: float = 0.02241

    @property
    def end_velocity(self) -> float:
        """Signed y velocity of the loaded end (m/s): + in tension, - in compression."""
        v = self.strain_rate * self.length
        return v if self.mode == "tension" else -v


@dataclass(frozen=True)
class AdaptiveConfig:
    n_snapshots: int = 100
    cycle_steps: tuple[int, ...] = (1100, 550, 330)
    modes: int = 20
    fixed_modes: tuple[int, ...] = (10, 20, 50)
    fixed_snapshot_steps: int = 1000
    indicator_tolerance: float = 2e-2
    indicator: bool = True
    lifting: bool = True
    max_step_multiple: int = 1


@dataclass(frozen=True)
class CalibrateConfig:
    """``true_values[i]`` is the value of ``parameters[i]`` (TOML: a table keyed by name)."""
    parameters: tuple[str, ...] = ("density", "young")
    true_values: tuple[float, ...] = (4370.0, 2.61e10)
    start_offset: float = 0.2
    steps: int = 500
    max_iterations: int = 100
    optimizer: str = "lbfgs"
    learning_rate: float = 1e-2
    reduced: bool = True
    modes: int = 10
    tolerance: float = 5e-3

    @property
    def true_value_map(self) -> dict[str, float]:
        return dict(zip(self.parameters, self.true_values))


@dataclass(frozen=True)
class ExperimentConfig:
    """A complete, validated experiment. Sections that the experiment does not have are None;
    for ``uniaxial`` the ``load`` is derived from ``[uniaxial]`` (it is not a TOML section)."""
    experiment: str
    name: str
    specimen: SpecimenConfig
    material: MaterialConfig
    supports: tuple[GroupConfig, ...]
    load: LoadConfig
    time: TimeConfig
    probe: ProbeConfig
    damping: DampingConfig
    output: OutputConfig
    run: RunConfig
    snapshots: SnapshotsConfig | None = None
    rom: RomConfig | None = None
    hyper_reduction: HyperReductionConfig | None = None
    sweep: SweepConfig | None = None
    uniaxial: UniaxialConfig | None = None
    adaptive: AdaptiveConfig | None = None
    calibrate: CalibrateConfig | None = None
    toml_text: str = ""

    def to_dict(self) -> dict[str, Any]:
        """The TOML document (nested dicts/lists) that :func:`parse_config` turns back into this
        config; every key written out."""
        return _to_dict(self)


# --------------------------------------------------------------------------------------------
# value validators
# --------------------------------------------------------------------------------------------

class _Bad(Exception):
    pass


def _fmt(v: Any, limit: int = 60) -> str:
    """A short one-line rendering of a TOML value for error messages."""
    if isinstance(v, bool):
        s = "true" if v else "false"
    elif isinstance(v, str):
        s = repr(v)
    elif isinstance(v, float):
        s = repr(v)
    elif isinstance(v, dict):
        s = "{" + ", ".join(f"{k} = {_fmt(x, limit)}" for k, x in v.items()) + "}"
    elif isinstance(v, list):
        s = "[" + ", ".join(_fmt(x, limit) for x in v) + "]"
    else:
        s = repr(v)
    s = s.replace("\n", " ")
    return s if len(s) <= limit else s[: limit - 3] + "..."


def _g(x: float) -> str:
    return repr(x) if not float(x).is_integer() or abs(x) >= 1e16 else str(int(x))


class _V:
    """A validator: ``desc`` completes 'key: <desc> (got ...)'; ``conv`` converts or raises _Bad."""

    def __init__(self, desc: str, conv: Callable[[Any], Any], toml_type: str = ""):
        self.desc = desc
        self.conv = conv
        self.toml_type = toml_type

    def __call__(self, key: str, value: Any) -> Any:
        try:
            return self.conv(value)
        except _Bad:
            raise ConfigError(f"{key}: {self.desc} (got {_fmt(value)})") from None


def _as_float(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _Bad
    try:
        f = float(v)
    except OverflowError:
        raise _Bad from None
    if not math.isfinite(f):
        raise _Bad
    return f


def _as_int(v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _Bad
    return v


def _interval(lo, hi, lo_open, hi_open, hi_label=None) -> tuple[str, Callable[[float], bool]]:
    if lo is None and hi is None:
        return "", lambda x: True
    if hi is None:
        return (f" > {_g(lo)}" if lo_open else f" >= {_g(lo)}",
                (lambda x: x > lo) if lo_open else (lambda x: x >= lo))
    if lo is None:
        return (f" < {_g(hi)}" if hi_open else f" <= {_g(hi)}",
                (lambda x: x < hi) if hi_open else (lambda x: x <= hi))
    text = f" in {'(' if lo_open else '['}{_g(lo)}, {hi_label or _g(hi)}{')' if hi_open else ']'}"

    def ok(x):
        return (x > lo if lo_open else x >= lo) and (x < hi if hi_open else x <= hi)
    return text, ok


def number(lo=None, hi=None, lo_open=True, hi_open=True, hi_label=None) -> _V:
    text, ok = _interval(lo, hi, lo_open, hi_open, hi_label)

    def conv(v):
        f = _as_float(v)
        if not ok(f):
            raise _Bad
        return f
    return _V(f"must be a number{text}" if text else "must be a finite number", conv, "float")


def integer(lo=None, hi=None) -> _V:
    text, ok = _interval(lo, hi, False, False)

    def conv(v):
        i = _as_int(v)
        if not ok(i):
            raise _Bad
        return i
    return _V(f"must be an integer{text}", conv, "int")


def boolean() -> _V:
    def conv(v):
        if not isinstance(v, bool):
            raise _Bad
        return v
    return _V("must be true or false", conv, "bool")


def choice(options: Sequence[Any]) -> _V:
    def conv(v):
        for o in options:
            if type(v) is type(o) and v == o:
                return v
        raise _Bad
    if all(isinstance(o, int) for o in options):
        desc = "must be " + " or ".join(str(o) for o in options)
    else:
        desc = "must be one of " + ", ".join(str(o) for o in options)
    return _V(desc, conv, "str")


def vec3(nonzero: bool = False) -> _V:
    def conv(v):
        if not isinstance(v, list) or len(v) != 3:
            raise _Bad
        t = tuple(_as_float(x) for x in v)
        if nonzero:
            n = math.sqrt(sum(x * x for x in t))
            if not n > 0 or not math.isfinite(n):
                raise _Bad
            if abs(n - 1.0) > 1e-12:
                t = tuple(x / n for x in t)
        return t
    desc = "must be a list of 3 finite numbers"
    return _V(desc + (", not all zero (it is normalised)" if nonzero else ""), conv, "vec3")


def range2() -> _V:
    def conv(v):
        if not isinstance(v, list) or len(v) != 2:
            raise _Bad
        lo, hi = (_as_float(x) for x in v)
        if not lo <= hi:
            raise _Bad
        return (lo, hi)
    return _V("must be a list [lo, hi] of 2 finite numbers with lo <= hi", conv, "range")


def int_list(lo: int = 1, increasing: bool = True) -> _V:
    def conv(v):
        if not isinstance(v, list) or not v:
            raise _Bad
        t = tuple(_as_int(x) for x in v)
        if any(x < lo for x in t):
            raise _Bad
        if increasing and any(b <= a for a, b in zip(t, t[1:])):
            raise _Bad
        return t
    order = "strictly increasing " if increasing else ""
    return _V(f"must be a non-empty list of {order}integers >= {lo}", conv, "ints")


def positive_list(allow_empty: bool = False) -> _V:
    def conv(v):
        if not isinstance(v, list) or (not v and not allow_empty):
            raise _Bad
        t = tuple(_as_float(x) for x in v)
        if any(not x > 0 for x in t) or len(set(t)) != len(t):
            raise _Bad
        return t
    what = "a list" if allow_empty else "a non-empty list"
    return _V(f"must be {what} of distinct numbers > 0", conv, "floats")


def _valid_text(v: Any) -> str:
    if not isinstance(v, str) or not v:
        raise _Bad
    try:
        v.encode("utf-8")
    except UnicodeEncodeError:
        raise _Bad from None
    return v


_NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*\Z")


def _name(v: Any) -> str:
    v = _valid_text(v)
    if not _NAME_RE.match(v):
        raise _Bad
    return v


NAME = _V("must be a non-empty file name stem of letters, digits, '_', '-' and '.'", _name, "str")
PACKING = _V("must be a non-empty string: a packaged name (beam, plate) or a CSV file path",
             _valid_text, "str")
EXPERIMENT = choice(EXPERIMENTS)


# --------------------------------------------------------------------------------------------
# schema: sections -> keys (validator, unit, meaning). Also the source of docs and comments.
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _F:
    key: str
    check: _V
    unit: str
    doc: str


def _f(key, check, unit, doc):
    return _F(key, check, unit, doc)


_GROUP_FIELDS = (
    _f("axis", choice(("x", "y", "z")), "-", "normal of the plane that selects the group (required)"),
    _f("face", number(), "m", "position of that plane along axis (required)"),
    _f("within", number(0), "m", "spheres whose centre is closer than this to the plane belong to the group"),
    _f("x_range", range2(), "m", "optional: keep only spheres with lo <= x <= hi"),
    _f("y_range", range2(), "m", "optional: keep only spheres with lo <= y <= hi"),
    _f("z_range", range2(), "m", "optional: keep only spheres with lo <= z <= hi"),
)
_GROUP_REQUIRED = ("axis", "face")

_PARAMETERS = _V("must be a non-empty list of distinct names from " + ", ".join(CALIBRATABLE),
                 lambda v: _param_list(v))


def _param_list(v: Any) -> tuple[str, ...]:
    if not isinstance(v, list) or not v:
        raise _Bad
    if any(not isinstance(x, str) or x not in CALIBRATABLE for x in v) or len(set(v)) != len(v):
        raise _Bad
    return tuple(v)


_FIELDS: dict[str, tuple[_F, ...]] = {
    "specimen": (
        _f("packing", PACKING, "-", "packaged packing (beam, plate) or CSV path (x,y,z,r columns), relative to the config file"),
    ),
    "material": (
        _f("density", number(0), "kg/m^3", "sphere density rho"),
        _f("young", number(0), "Pa", "CPM bond normal modulus E (young)"),
        _f("poisson", number(0), "-", "CPM shear/normal stiffness ratio K_T/K_N (poisson)"),
        _f("sigma_t", number(0), "Pa", "initial cohesion (sigmaT)"),
        _f("friction_angle", number(0, math.pi / 2, hi_label="pi/2"), "rad", "friction angle (atan 0.8)"),
        _f("eps_crack_onset", number(0), "-", "tensile strain at damage onset (epsCrackOnset)"),
        _f("rel_ductility", number(0), "-", "relative ductility (relDuctility); > 1 when dam_law = 0"),
        _f("int_radius", number(1, lo_open=False), "-", "bond detection factor: pairs closer than int_radius (r1 + r2) at t = 0 are bonded"),
        _f("dam_law", choice((0, 1)), "-", "damage law: 1 exponential, 0 linear softening (damLaw)"),
        _f("equiv_strain_shear_contrib", number(0, lo_open=False), "-", "weight of shear strain in the equivalent strain (equivStrainShearContrib)"),
        _f("eps_soft", number(), "-", "compressive cap strain (epsSoft); the cap is off unless < 0"),
        _f("rel_kn_soft", number(0, 1, lo_open=False, hi_open=False), "-", "slope factor of the compressive cap (relKnSoft)"),
    ),
    "load": (
        _f("group", _V("must be a table", lambda v: v, "group"), "-", "driven spheres: a group table {axis, face, within, x_range, y_range, z_range}"),
        _f("kind", choice(("sine", "velocity")), "-", "prescribed motion: sine or velocity"),
        _f("direction", vec3(nonzero=True), "-", "sine: direction of the displacement (normalised)"),
        _f("amplitude", number(0), "m", "sine: displacement amplitude A"),
        _f("frequency", number(0), "Hz", "sine: frequency f; u = A sin(2 pi f t) direction"),
        _f("velocity", vec3(), "m/s", "velocity: constant velocity of the group; u = velocity t"),
    ),
    "time": (
        _f("dt", number(0), "s", "time step"),
        _f("steps", integer(1), "-", "number of steps of the main runs"),
        _f("chunk", integer(1), "-", "steps per jitted scan chunk (progress, NaN checks, checkpoints)"),
    ),
    "probe": (
        _f("point", vec3(), "m", "the probe is the sphere whose centre is nearest this point"),
    ),
    "damping": (
        _f("snapshot", number(0, 1, lo_open=False), "-", "local (YADE) damping of the snapshot runs"),
        _f("run", number(0, 1, lo_open=False), "-", "local damping of the main (full- and reduced-order) runs"),
    ),
    "output": (
        _f("field_stride", integer(1), "steps", "stride of the stored displacement fields"),
        _f("vtk", boolean(), "-", "also write VTK files of the stored fields"),
    ),
    "run": (
        _f("checkpoint_every", integer(0), "chunks", "checkpoint every this many chunks; 0 = never"),
        _f("ke_growth_limit", number(1), "-", "abort when the kinetic energy grows by more than this factor over one chunk (blow-up)"),
    ),
    "snapshots": (
        _f("steps", integer(2), "steps", "snapshots come from the first this many steps of the damped run (capped at time.steps)"),
        _f("stride", integer(1), "steps", "take a snapshot every this many steps"),
    ),
    "rom": (
        _f("modes", int_list(1), "-", "numbers of POD modes of the reduced runs"),
        _f("safety", number(0, 1, hi_open=False), "-", "safety factor on the reduced stable time step"),
        _f("min_steps_per_period", integer(2), "-", "at least this many steps per period of the highest retained mode"),
        _f("mean_removal", boolean(), "-", "subtract the snapshot mean (u_ref) before the SVD"),
    ),
    "hyper_reduction": (
        _f("tolerance", number(0, lo_open=False), "-", "hyper-reduction tolerance"),
        _f("modes", integer(1), "-", "force modes of the hyper-reduction"),
    ),
    "sweep": (
        _f("train_densities", positive_list(), "kg/m^3", "densities of the damped training runs"),
        _f("predict_densities", positive_list(allow_empty=True), "kg/m^3", "unseen densities of the undamped reduced predictions"),
        _f("snapshots_per_density", integer(2), "-", "snapshots per training run, uniformly sampled over the run"),
        _f("modes", integer(1), "-", "modes of the global (all-densities) basis"),
        _f("kfold", boolean(), "-", "leave-one-density-out validation"),
    ),
    "uniaxial": (
        _f("mode", choice(("tension", "compression")), "-", "tension (+y) or compression (-y); sets the other defaults"),
        _f("strain_rate", number(0), "1/s", "strain rate magnitude; the loaded end moves at strain_rate * length"),
        _f("length", number(0), "m", "specimen length (strain = end displacement / length)"),
        _f("radius", number(0), "m", "specimen radius (stress = force / (pi radius^2))"),
    ),
    "adaptive": (
        _f("n_snapshots", integer(2), "steps", "full-order steps (snapshots) at the start of each cycle"),
        _f("cycle_steps", int_list(1, increasing=False), "steps", "cycle lengths to run (one adaptive run each); each > n_snapshots"),
        _f("modes", integer(1), "-", "modes of the updated bases"),
        _f("fixed_modes", int_list(1), "-", "modes of the runs without updates"),
        _f("fixed_snapshot_steps", integer(2), "steps", "the runs without updates take their basis from the first this many steps"),
        _f("indicator_tolerance", number(0), "-", "tolerance of the mode-update error indicator (growth of the mean bond damage since the basis was built)"),
        _f("indicator", boolean(), "-", "also run indicator-driven updates"),
        _f("lifting", boolean(), "-", "add the static lifting of the end motion to every updated basis (beyond the paper; false = the paper's bases)"),
        _f("max_step_multiple", integer(1), "-", "reduced stretches take up to this many base steps at a time, within 0.9 x each basis' stable step (1 = the paper's base dt)"),
    ),
    "calibrate": (
        _f("parameters", _PARAMETERS, "-", "material parameters to fit: " + ", ".join(CALIBRATABLE)),
        _f("true_values", _V("must be a table {name = value} with one value for each of calibrate.parameters", lambda v: v), "material units", "values that generate the synthetic target, one per parameter"),
        _f("start_offset", number(-1, 1), "-", "relative offset of the initial guess: start = true (1 + offset)"),
        _f("steps", integer(1), "-", "steps of each forward run in the loss"),
        _f("max_iterations", integer(1), "-", "optimizer iterations at most"),
        _f("optimizer", choice(("lbfgs", "adam")), "-", "optax optimizer"),
        _f("learning_rate", number(0), "-", "learning rate (adam; lbfgs initial step)"),
        _f("reduced", boolean(), "-", "differentiate through the reduced-order model"),
        _f("modes", integer(1), "-", "POD modes of the reduced model"),
        _f("tolerance", number(0), "-", "stop when the relative parameter error is below this"),
    ),
}
_SUPPORTS_DOC = "fixed groups: one [[supports]] table per group (all DOFs fixed)"
_TOP_FIELDS = (
    _f("experiment", EXPERIMENT, "-", "which application (required)"),
    _f("name", NAME, "-", "results file stem; default: the config file's stem"),
)

_SECTION_ORDER = ("specimen", "material", "supports", "load", "time", "probe", "damping", "output",
                  "run", "snapshots", "rom", "hyper_reduction", "sweep", "uniaxial", "adaptive",
                  "calibrate")
_COMMON = ("specimen", "material", "supports", "load", "time", "probe", "damping", "output", "run")
_SECTIONS: dict[str, tuple[str, ...]] = {
    "beam_vibration": _COMMON + ("snapshots", "rom", "hyper_reduction"),
    "plate_density_sweep": _COMMON + ("rom", "hyper_reduction", "sweep"),
    "uniaxial": tuple(s for s in _COMMON if s != "load") + ("uniaxial", "adaptive"),
    "calibrate": _COMMON + ("snapshots", "calibrate"),
}
_OPTIONAL_SECTIONS = ("hyper_reduction",)   # absent = None (off)
_LOAD_KIND_KEYS = {"sine": ("direction", "amplitude", "frequency"), "velocity": ("velocity",)}
_CLASSES = {
    "specimen": SpecimenConfig, "material": MaterialConfig, "time": TimeConfig,
    "probe": ProbeConfig, "damping": DampingConfig, "output": OutputConfig, "run": RunConfig,
    "snapshots": SnapshotsConfig, "rom": RomConfig, "hyper_reduction": HyperReductionConfig,
    "sweep": SweepConfig, "uniaxial": UniaxialConfig, "adaptive": AdaptiveConfig,
    "calibrate": CalibrateConfig,
}


def sections_of(experiment: str) -> tuple[str, ...]:
    """The TOML sections that ``experiment`` accepts."""
    return _SECTIONS[experiment]


# --------------------------------------------------------------------------------------------
# defaults (experiments.md)
# --------------------------------------------------------------------------------------------

_W = 7e-3   # one sphere diameter
_BEAM_FIXED = GroupConfig("y", -0.2, _W)
_BEAM_DRIVEN = GroupConfig("y", 0.2, _W)
_VELOCITY_DEFAULT = (0.0, 0.06, 0.0)


def _uniaxial_load(u: UniaxialConfig) -> LoadConfig:
    """The derived load of the uniaxial runs: the face y = +length/2 moves rigidly along y."""
    return LoadConfig(group=GroupConfig("y", u.length / 2, _W), kind="velocity", direction=None,
                      amplitude=None, frequency=None, velocity=(0.0, u.end_velocity, 0.0))


def _defaults_raw(experiment: str, uniaxial_mode: str = "tension") -> ExperimentConfig:
    common = dict(specimen=SpecimenConfig("beam"), material=MaterialConfig(),
                  supports=(_BEAM_FIXED,), load=LoadConfig(), time=TimeConfig(),
                  probe=ProbeConfig(), damping=DampingConfig(), output=OutputConfig(),
                  run=RunConfig())
    if experiment == "beam_vibration":
        return ExperimentConfig(experiment, "beam_vibration", **common,
                                snapshots=SnapshotsConfig(), rom=RomConfig())
    if experiment == "plate_density_sweep":
        common.update(
            specimen=SpecimenConfig("plate"),
            supports=(GroupConfig("x", -0.1, _W), GroupConfig("x", 0.1, _W),
                      GroupConfig("y", -0.06, _W)),
            load=LoadConfig(group=GroupConfig("y", 0.06, _W, x_range=(-0.02, 0.02)), kind="sine",
                            direction=(0.0, 0.0, 1.0), amplitude=1e-5, frequency=1.5e3),
            time=TimeConfig(dt=6.524e-7, steps=6000, chunk=200),
            probe=ProbeConfig((-0.0317, -0.0463, -0.0089)))
        return ExperimentConfig(experiment, "plate_density_sweep", **common,
                                rom=RomConfig(modes=(23,)), sweep=SweepConfig())
    if experiment == "uniaxial":
        if uniaxial_mode == "tension":
            u = UniaxialConfig("tension", 0.15, 0.4, 0.02241)
            a = AdaptiveConfig(cycle_steps=(1100, 550, 330), modes=20)
            steps = 3300
        else:
            u = UniaxialConfig("compression", 0.5, 0.4, 0.02241)
            a = AdaptiveConfig(cycle_steps=(700, 500, 350), modes=32)
            steps = 3500
        common.update(load=_uniaxial_load(u), time=TimeConfig(dt=7.545e-7, steps=steps, chunk=200))
        return ExperimentConfig(experiment, f"uniaxial_{uniaxial_mode}", **common,
                                uniaxial=u, adaptive=a)
    if experiment == "calibrate":
        return ExperimentConfig(experiment, "calibrate_beam", **common,
                                snapshots=SnapshotsConfig(), calibrate=CalibrateConfig())
    raise ConfigError(f"experiment: {EXPERIMENT.desc} (got {_fmt(experiment)})")


def default_config(experiment: str, *, uniaxial_mode: str = "tension",
                   name: str | None = None) -> ExperimentConfig:
    """The paper's setup for ``experiment`` (uniaxial: ``uniaxial_mode`` "tension" or
    "compression"), with its toml_text. ``name`` defaults to the matching file stem in
    experiments/ (beam_vibration, plate_density_sweep, uniaxial_tension, uniaxial_compression,
    calibrate_beam)."""
    if uniaxial_mode not in ("tension", "compression"):
        raise ConfigError(f"uniaxial.mode: must be one of tension, compression (got {_fmt(uniaxial_mode)})")
    cfg = _defaults_raw(experiment, uniaxial_mode)
    if name is not None:
        cfg = dataclasses.replace(cfg, name=NAME("name", name))
    return dataclasses.replace(cfg, toml_text=dumps_toml(_to_dict(cfg), header=_HEADER))


def packaged_packing_path(name: str) -> Path:
    """Path of a packaged packing CSV ("beam" or "plate")."""
    return Path(str(resources.files("jaxdem_pod").joinpath("data", f"{name}.csv")))


# --------------------------------------------------------------------------------------------
# parsing
# --------------------------------------------------------------------------------------------

def load_config(path: str | Path, overrides: Iterable[str] = ()) -> ExperimentConfig:
    """Load and validate a TOML config file; ``overrides`` are ``key=value`` strings (--set).
    The packing path is relative to the file's directory; ``name`` defaults to its stem."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{p}: config file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, not a config file") from None
    except OSError as e:
        raise ConfigError(f"{p}: cannot read config file ({e.strerror or e})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"{p}: invalid TOML: not UTF-8 text ({e.reason} at byte {e.start})") from None
    return parse_config(text, p.resolve().parent, overrides, default_name=p.stem, source=str(p))


def parse_config(text: str, base_dir: str | Path = ".", overrides: Iterable[str] = (), *,
                 default_name: str | None = None, source: str = "config") -> ExperimentConfig:
    """Parse and validate TOML ``text``; relative packing paths are relative to ``base_dir``.
    ``name`` defaults to ``default_name``, else to the experiment's default name."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: invalid TOML: {_one_line(str(e))}") from None
    except (TypeError, ValueError) as e:   # pragma: no cover - defensive
        raise ConfigError(f"{source}: invalid TOML: {_one_line(str(e))}") from None
    overrides = [overrides] if isinstance(overrides, str) else list(overrides)
    _apply_overrides(raw, overrides)
    return _build(raw, Path(base_dir), default_name)


def _one_line(s: str) -> str:
    return " ".join(part.strip() for part in s.splitlines() if part.strip())


def _table(key: str, v: Any, header: str | None = None) -> dict:
    if not isinstance(v, dict):
        raise ConfigError(f"{key}: must be a table ({header or '[' + key + ']'}) (got {_fmt(v)})")
    return v


def _unknown(where: str, tbl: dict, allowed: Sequence[str], context: str) -> None:
    for k in tbl:
        if k not in allowed:
            raise ConfigError(f"{where}{k}: unknown key in {context}; allowed: "
                              + ", ".join(sorted(allowed)))


def _plain_section(raw: dict, sec: str, default: Any) -> Any:
    tbl = _table(sec, raw.get(sec, {}))
    fields = _FIELDS[sec]
    _unknown(f"{sec}.", tbl, [f.key for f in fields], f"[{sec}]")
    vals = {f.key: (f.check(f"{sec}.{f.key}", tbl[f.key]) if f.key in tbl else getattr(default, f.key))
            for f in fields}
    return type(default)(**vals)


def _group(key: str, v: Any, header: str) -> GroupConfig:
    tbl = _table(key, v, header)
    names = [f.key for f in _GROUP_FIELDS]
    _unknown(f"{key}.", tbl, names, f"the group {key}")
    vals: dict[str, Any] = {}
    for f in _GROUP_FIELDS:
        if f.key in tbl:
            vals[f.key] = f.check(f"{key}.{f.key}", tbl[f.key])
        elif f.key in _GROUP_REQUIRED:
            raise ConfigError(f"{key}.{f.key}: required key missing; {f.check.desc}")
    return GroupConfig(**vals)


def _supports(raw: dict, default: tuple[GroupConfig, ...]) -> tuple[GroupConfig, ...]:
    if "supports" not in raw:
        return default
    v = raw["supports"]
    if not isinstance(v, list) or not v or not all(isinstance(x, dict) for x in v):
        raise ConfigError("supports: must be a non-empty array of group tables ([[supports]] "
                          f"with axis, face, within) (got {_fmt(v)})")
    return tuple(_group(f"supports.{i}", x, "[[supports]]") for i, x in enumerate(v))


def _load(raw: dict, default: LoadConfig) -> LoadConfig:
    tbl = _table("load", raw.get("load", {}))
    fields = {f.key: f for f in _FIELDS["load"]}
    _unknown("load.", tbl, list(fields), "[load]")
    kind = fields["kind"].check("load.kind", tbl["kind"]) if "kind" in tbl else default.kind
    if kind == default.kind:
        base = default
    elif kind == "velocity":
        base = LoadConfig(default.group, "velocity", None, None, None, _VELOCITY_DEFAULT)
    else:
        base = LoadConfig(default.group, "sine")
    other = [k for k2, ks in _LOAD_KIND_KEYS.items() if k2 != kind for k in ks]
    for k in tbl:
        if k in other:
            raise ConfigError(f"load.{k}: not allowed when load.kind = '{kind}'; allowed keys: "
                              + ", ".join(sorted(("group", "kind") + _LOAD_KIND_KEYS[kind])))
    vals: dict[str, Any] = {"kind": kind}
    vals["group"] = _group("load.group", tbl["group"], "load.group = {...}") if "group" in tbl else base.group
    for k in ("direction", "amplitude", "frequency", "velocity"):
        vals[k] = fields[k].check(f"load.{k}", tbl[k]) if k in tbl else getattr(base, k)
    return LoadConfig(**vals)


def _calibrate(raw: dict, default: CalibrateConfig) -> CalibrateConfig:
    tbl = _table("calibrate", raw.get("calibrate", {}))
    fields = _FIELDS["calibrate"]
    _unknown("calibrate.", tbl, [f.key for f in fields], "[calibrate]")
    vals: dict[str, Any] = {}
    for f in fields:
        if f.key in ("parameters", "true_values"):
            continue
        vals[f.key] = f.check(f"calibrate.{f.key}", tbl[f.key]) if f.key in tbl else getattr(default, f.key)
    params = _PARAMETERS("calibrate.parameters", tbl["parameters"]) if "parameters" in tbl else default.parameters
    given = _table("calibrate.true_values", tbl.get("true_values", {}),
                   "true_values = {name = value, ...}")
    for k in given:
        if k not in params:
            raise ConfigError(f"calibrate.true_values.{k}: unknown key; allowed: the names in "
                              f"calibrate.parameters ({', '.join(params)})")
    dmap = default.true_value_map
    mat = {f.key: f for f in _FIELDS["material"]}
    truths = []
    for p in params:
        if p in given:
            truths.append(mat[p].check(f"calibrate.true_values.{p}", given[p]))
        elif p in dmap:
            truths.append(dmap[p])
        else:
            raise ConfigError(f"calibrate.true_values.{p}: required key missing (one value for "
                              f"each of calibrate.parameters); {mat[p].check.desc}")
    return CalibrateConfig(parameters=params, true_values=tuple(truths), **vals)


def _resolve_packing(packing: str, base_dir: Path) -> str:
    if packing in PACKAGED_PACKINGS:
        path = packaged_packing_path(packing)
        if not path.is_file():   # pragma: no cover - broken installation
            raise ConfigError(f"specimen.packing: packaged packing file missing: {path}")
        return packing
    try:
        path = (base_dir / Path(packing).expanduser()).resolve()
        ok = path.is_file()
    except (OSError, ValueError, RuntimeError):
        path, ok = base_dir / packing, False
    if not ok:
        raise ConfigError(f"specimen.packing: file not found: {_fmt(str(path), 200)} (relative paths are relative "
                          f"to the config file's directory; packaged names: "
                          f"{', '.join(PACKAGED_PACKINGS)}) (got {_fmt(packing)})")
    return str(path)


def _build(raw: dict, base_dir: Path, default_name: str | None) -> ExperimentConfig:
    if "experiment" not in raw:
        raise ConfigError(f"experiment: required key missing; {EXPERIMENT.desc}")
    experiment = EXPERIMENT("experiment", raw["experiment"])
    allowed = ("experiment", "name") + _SECTIONS[experiment]
    for k in raw:
        if k in allowed:
            continue
        if k in _SECTION_ORDER:
            owners = [e for e in EXPERIMENTS if k in _SECTIONS[e]]
            extra = " (its load is derived from [uniaxial])" if k == "load" else ""
            raise ConfigError(f"{k}: section not allowed for experiment '{experiment}'{extra} "
                              f"(it belongs to {', '.join(owners)}); allowed: "
                              + ", ".join(sorted(allowed)))
        raise ConfigError(f"{k}: unknown key at top level; allowed: " + ", ".join(sorted(allowed)))

    mode = "tension"
    if experiment == "uniaxial":
        utbl = _table("uniaxial", raw.get("uniaxial", {}))
        if "mode" in utbl:
            mode = _FIELDS["uniaxial"][0].check("uniaxial.mode", utbl["mode"])
    d = _defaults_raw(experiment, mode)

    if "name" in raw:
        name = NAME("name", raw["name"])
    elif default_name is not None:
        name = NAME("name (default: the config file's stem)", default_name)
    else:
        name = d.name

    vals: dict[str, Any] = {"experiment": experiment, "name": name}
    for sec in _SECTIONS[experiment]:
        if sec == "supports":
            vals[sec] = _supports(raw, d.supports)
        elif sec == "load":
            vals[sec] = _load(raw, d.load)
        elif sec == "calibrate":
            vals[sec] = _calibrate(raw, d.calibrate)
        elif sec in _OPTIONAL_SECTIONS:
            vals[sec] = _plain_section(raw, sec, HyperReductionConfig()) if sec in raw else None
        else:
            vals[sec] = _plain_section(raw, sec, getattr(d, sec))
    vals["specimen"] = SpecimenConfig(_resolve_packing(vals["specimen"].packing, base_dir))
    if experiment == "uniaxial":
        vals["load"] = _uniaxial_load(vals["uniaxial"])
    cfg = ExperimentConfig(**vals)
    _cross_checks(cfg)
    return dataclasses.replace(cfg, toml_text=dumps_toml(_to_dict(cfg), header=_HEADER))


def _cross_checks(c: ExperimentConfig) -> None:
    m = c.material
    if m.dam_law == 0 and not m.rel_ductility > 1:
        raise ConfigError(f"material.rel_ductility: must be a number > 1 when material.dam_law = 0 "
                          f"(got {_fmt(m.rel_ductility)})")
    if c.snapshots is not None:
        s = c.snapshots
        if s.stride >= s.steps:
            raise ConfigError(f"snapshots.stride: must be an integer in [1, snapshots.steps - 1] = "
                              f"[1, {s.steps - 1}] (at least 2 snapshots) (got {s.stride})")
        n_snap = s.steps // s.stride
        if c.rom is not None and c.rom.modes[-1] > n_snap:
            raise ConfigError(f"rom.modes: at most the number of snapshots (snapshots.steps // "
                              f"snapshots.stride = {n_snap}) (got {_fmt(list(c.rom.modes))})")
        if c.calibrate is not None and c.calibrate.modes > n_snap:
            raise ConfigError(f"calibrate.modes: must be an integer <= the number of snapshots "
                              f"(snapshots.steps // snapshots.stride = {n_snap}) (got {c.calibrate.modes})")
    if c.sweep is not None and c.sweep.kfold and len(c.sweep.train_densities) < 2:
        raise ConfigError("sweep.train_densities: k-fold validation (sweep.kfold = true) needs at "
                          f"least 2 densities (got {_fmt(list(c.sweep.train_densities))})")
    if c.adaptive is not None:
        a = c.adaptive
        for n in a.cycle_steps:
            if n <= a.n_snapshots:
                raise ConfigError(f"adaptive.cycle_steps: each must be an integer > "
                                  f"adaptive.n_snapshots = {a.n_snapshots} (got {_fmt(list(a.cycle_steps))})")
        if a.fixed_modes[-1] > a.fixed_snapshot_steps:
            raise ConfigError(f"adaptive.fixed_modes: at most adaptive.fixed_snapshot_steps = "
                              f"{a.fixed_snapshot_steps} (got {_fmt(list(a.fixed_modes))})")
        if a.modes > a.n_snapshots:
            raise ConfigError(f"adaptive.modes: must be an integer <= adaptive.n_snapshots = "
                              f"{a.n_snapshots} (got {a.modes})")


# --------------------------------------------------------------------------------------------
# --set overrides
# --------------------------------------------------------------------------------------------

def _parse_value(text: str) -> Any:
    """A TOML value (``4400``, ``[5, 10]``, ``true``, ``"x"``, ``{a = 1}``), else the bare string."""
    try:
        doc = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        return text
    if list(doc) != ["v"]:
        return text
    return doc["v"]


def _leaf_paths(raw: dict, experiment: str) -> list[tuple[Any, ...]]:
    """Every settable leaf key of ``experiment`` (for bare-key lookup)."""
    d = _defaults_raw(experiment)
    paths: list[tuple[Any, ...]] = [("experiment",), ("name",)]
    for sec in _SECTIONS[experiment]:
        if sec == "supports":
            v = raw.get("supports")
            n = len(v) if isinstance(v, list) else len(d.supports)
            paths += [("supports", i, f.key) for i in range(n) for f in _GROUP_FIELDS]
        elif sec == "load":
            paths += [("load", "group", f.key) for f in _GROUP_FIELDS]
            paths += [("load", f.key) for f in _FIELDS["load"] if f.key != "group"]
        elif sec == "calibrate":
            paths += [("calibrate", f.key) for f in _FIELDS["calibrate"] if f.key != "true_values"]
            params = raw.get("calibrate", {}).get("parameters") if isinstance(raw.get("calibrate"), dict) else None
            if not isinstance(params, list):
                params = list(d.calibrate.parameters)
            paths += [("calibrate", "true_values", p) for p in params if p in CALIBRATABLE]
        else:
            paths += [(sec, f.key) for f in _FIELDS[sec]]
    return paths


def _dotted(path: Sequence[Any]) -> str:
    return ".".join(str(p) for p in path)


def _resolve_override_key(key: str, raw: dict, experiment: str | None) -> tuple[Any, ...]:
    parts = key.split(".")
    if any(not p for p in parts):
        raise ConfigError(f"--set {key}: malformed key (expected section.key, e.g. material.density)")
    if parts[0] == "experiment" and len(parts) == 1:
        return ("experiment",)
    if experiment is None:
        raise ConfigError(f"--set {key}: the config needs a valid 'experiment' before other keys can be set")
    sections = _SECTIONS[experiment]
    top = ("experiment", "name") + sections
    if len(parts) == 1:
        if parts[0] in top:
            if parts[0] == "name":
                return ("name",)
            raise ConfigError(f"{parts[0]}: is a section; --set needs one of its keys, e.g. "
                              f"{parts[0]}.<key>")
        cands = [p for p in _leaf_paths(raw, experiment) if p[-1] == parts[0]]
        if not cands:
            raise ConfigError(f"{parts[0]}: unknown key (in --set); no section of experiment "
                              f"'{experiment}' has it (sections: {', '.join(sorted(sections))})")
        if len(cands) > 1:
            raise ConfigError(f"{parts[0]}: ambiguous key (in --set); use one of "
                              + ", ".join(sorted(_dotted(c) for c in cands)))
        return cands[0]
    sec = parts[0]
    if sec not in top or sec in ("experiment", "name"):
        if sec in _SECTION_ORDER:
            raise ConfigError(f"{sec}: section not allowed for experiment '{experiment}' (in --set); "
                              "allowed: " + ", ".join(sorted(top)))
        raise ConfigError(f"{sec}: unknown key at top level (in --set); allowed: " + ", ".join(sorted(top)))
    rest = parts[1:]
    group_keys = [f.key for f in _GROUP_FIELDS]
    if sec == "supports":
        n = len(raw["supports"]) if isinstance(raw.get("supports"), list) else len(_defaults_raw(experiment).supports)
        if not (rest[0].isascii() and rest[0].isdigit()) or int(rest[0]) >= n:
            raise ConfigError(f"{key}: unknown key (in --set); use supports.N.<key> with N in "
                              f"0..{n - 1} and <key> one of {', '.join(sorted(group_keys))}")
        if len(rest) == 1:
            return ("supports", int(rest[0]))
        if len(rest) == 2 and rest[1] in group_keys:
            return ("supports", int(rest[0]), rest[1])
        raise ConfigError(f"{key}: unknown key in the group supports.{rest[0]} (in --set); allowed: "
                          + ", ".join(sorted(group_keys)))
    keys = [f.key for f in _FIELDS[sec]]
    if rest[0] not in keys:
        raise ConfigError(f"{sec}.{rest[0]}: unknown key in [{sec}] (in --set); allowed: "
                          + ", ".join(sorted(keys)))
    if len(rest) == 1:
        return (sec, rest[0])
    if sec == "load" and rest[0] == "group" and len(rest) == 2:
        if rest[1] in group_keys:
            return ("load", "group", rest[1])
        raise ConfigError(f"{key}: unknown key in the group load.group (in --set); allowed: "
                          + ", ".join(sorted(group_keys)))
    if sec == "calibrate" and rest[0] == "true_values" and len(rest) == 2:
        if rest[1] in CALIBRATABLE:
            return ("calibrate", "true_values", rest[1])
        raise ConfigError(f"{key}: unknown key (in --set); allowed: calibrate.true_values.<name> "
                          f"with <name> one of {', '.join(CALIBRATABLE)}")
    raise ConfigError(f"{key}: unknown key (in --set); {sec}.{rest[0]} has no sub-keys")


def _apply_overrides(raw: dict, overrides: Sequence[str]) -> None:
    pairs = []
    for ov in overrides:
        if not isinstance(ov, str) or "=" not in ov:
            raise ConfigError(f"--set {_fmt(ov)}: expected key=value (e.g. material.density=4400)")
        k, _, v = ov.partition("=")
        pairs.append((k.strip(), v.strip()))
    # 'experiment' first: the other keys are looked up in its schema
    pairs.sort(key=lambda kv: kv[0] != "experiment")
    for k, v in pairs:
        experiment = raw.get("experiment") if raw.get("experiment") in EXPERIMENTS else None
        if k != "experiment" and experiment is None:   # report the experiment problem itself
            if "experiment" not in raw:
                raise ConfigError(f"experiment: required key missing; {EXPERIMENT.desc}")
            EXPERIMENT("experiment", raw["experiment"])
        path = _resolve_override_key(k, raw, experiment)
        _set_path(raw, path, _parse_value(v), experiment)


def _set_path(raw: dict, path: tuple[Any, ...], value: Any, experiment: str | None) -> None:
    node: Any = raw
    for i, p in enumerate(path[:-1]):
        where = _dotted(path[: i + 1])
        if isinstance(p, int):
            node = node[p]
            continue
        if p not in node:
            # materialise replace-as-a-whole units from the defaults so a single key can change
            if p == "supports" and experiment is not None:
                node[p] = [_group_dict(g) for g in _defaults_raw(experiment).supports]
            elif p == "group" and path[0] == "load" and experiment is not None:
                node[p] = _group_dict(_defaults_raw(experiment).load.group)
            else:
                node[p] = {}
        node = node[p]
        if isinstance(path[i + 1], int):
            if not isinstance(node, list) or path[i + 1] >= len(node):
                raise ConfigError(f"{where}: must be an array of tables ([[{where}]]) (got {_fmt(node)})")
            if not isinstance(node[path[i + 1]], dict):
                raise ConfigError(f"{where}.{path[i + 1]}: must be a table (got {_fmt(node[path[i + 1]])})")
        elif not isinstance(node, dict):
            raise ConfigError(f"{where}: must be a table (got {_fmt(node)})")
    node[path[-1]] = value


# --------------------------------------------------------------------------------------------
# TOML writer
# --------------------------------------------------------------------------------------------

_HEADER = "# jaxdem-pod configuration, fully resolved (every key written out)"
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+\Z")


def _group_dict(g: GroupConfig) -> dict[str, Any]:
    d: dict[str, Any] = {"axis": g.axis, "face": g.face, "within": g.within}
    for k in ("x_range", "y_range", "z_range"):
        if getattr(g, k) is not None:
            d[k] = list(getattr(g, k))
    return d


def _plain(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def _to_dict(c: ExperimentConfig) -> dict[str, Any]:
    out: dict[str, Any] = {"experiment": c.experiment, "name": c.name}
    for sec in _SECTIONS[c.experiment]:
        obj = getattr(c, sec)
        if sec == "supports":
            out[sec] = [_group_dict(g) for g in obj]
        elif sec == "load":
            d = {"group": _group_dict(obj.group), "kind": obj.kind}
            for k in _LOAD_KIND_KEYS[obj.kind]:
                d[k] = _plain(getattr(obj, k))
            out[sec] = d
        elif sec == "calibrate":
            out[sec] = {f.key: (dict(zip(obj.parameters, obj.true_values)) if f.key == "true_values"
                                else _plain(getattr(obj, f.key))) for f in _FIELDS[sec]}
        elif obj is None:
            continue
        else:
            out[sec] = {f.key: _plain(getattr(obj, f.key)) for f in _FIELDS[sec]}
    return out


def _key(k: str) -> str:
    return k if _BARE_KEY.match(k) else _str(k)


def _str(s: str) -> str:
    out = ['"']
    for ch in s:
        o = ord(ch)
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif o < 0x20 or o == 0x7F:
            out.append(f"\\u{o:04x}")
        elif 0xD800 <= o <= 0xDFFF:
            raise ValueError("a string with a lone surrogate cannot be written as TOML")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _float_str(x: float) -> str:
    """Shortest exact text of a finite float: positional in [1e-3, 1e5), else like 2.4e10."""
    if x == 0 or 1e-3 <= abs(x) < 1e5:
        return repr(x)
    for p in range(17):
        s = f"{x:.{p}e}"
        if float(s) == x:
            break
    mant, exp = s.split("e")
    return f"{mant}e{int(exp)}"


def _val(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return _float_str(v)
    if isinstance(v, str):
        return _str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_val(x) for x in v) + "]"
    if isinstance(v, dict):
        if not v:
            return "{}"
        return "{ " + ", ".join(f"{_key(k)} = {_val(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def dumps_toml(doc: dict[str, Any], header: str | None = None,
               comments: Callable[[str, str], str | None] | None = None,
               section_comments: Callable[[str], str | None] | None = None) -> str:
    """Write a TOML document (nested dicts and lists of TOML values). Top-level dicts become
    [tables], top-level non-empty lists of dicts become [[arrays of tables]], deeper dicts are
    inline tables. ``comments(section, key)`` may give an end-of-line comment per key (section ""
    for top-level keys), ``section_comments(section)`` a comment line above each header."""
    lines: list[str] = [header] if header else []

    def kv(sec: str, k: str, v: Any) -> str:
        line = f"{_key(k)} = {_val(v)}"
        c = comments(sec, k) if comments else None
        return f"{line:<44} # {c}" if c else line

    def head(sec: str, text: str) -> None:
        if lines:
            lines.append("")
        c = section_comments(sec) if section_comments else None
        if c:
            lines.extend(f"# {x}" if x else "#" for x in c.split("\n"))
        lines.append(text)

    for k, v in doc.items():
        if not isinstance(v, dict) and not _is_table_array(v):
            lines.append(kv("", k, v))
    for k, v in doc.items():
        if isinstance(v, dict):
            head(k, f"[{_key(k)}]")
            lines.extend(kv(k, k2, v2) for k2, v2 in v.items())
        elif _is_table_array(v):
            for i, entry in enumerate(v):
                if i == 0:
                    head(k, f"[[{_key(k)}]]")
                else:
                    lines.append("")
                    lines.append(f"[[{_key(k)}]]")
                lines.extend(kv(k, k2, v2) for k2, v2 in entry.items())
    return "\n".join(lines) + "\n"


def field_docs() -> dict[str, tuple[tuple[str, str, str, str], ...]]:
    """{section: ((key, allowed values, unit, meaning), ...)}; "" is the top level, "group" the
    keys of a sphere group (supports entries, load.group)."""
    out = {"": tuple((f.key, f.check.desc.removeprefix("must be "), f.unit, f.doc) for f in _TOP_FIELDS),
           "group": tuple((f.key, f.check.desc.removeprefix("must be "), f.unit, f.doc) for f in _GROUP_FIELDS)}
    for sec, fields in _FIELDS.items():
        out[sec] = tuple((f.key, f.check.desc.removeprefix("must be "), f.unit, f.doc) for f in fields)
    return out


def commented_toml(cfg: ExperimentConfig, header: str) -> str:
    """``cfg`` as TOML with a unit/meaning comment on every key (used for experiments/*.toml)."""
    docs = {sec: {f.key: f for f in fields} for sec, fields in _FIELDS.items()}
    docs[""] = {f.key: f for f in _TOP_FIELDS}
    docs["supports"] = {f.key: f for f in _GROUP_FIELDS}

    def comment(sec: str, key: str) -> str | None:
        f = docs.get(sec, {}).get(key)
        if f is None:
            return None
        unit = f"[{f.unit}] " if f.unit not in ("-", "") else ""
        return f"{unit}{f.doc}"

    def section_comment(sec: str) -> str | None:
        return _SECTION_DOCS.get(sec)

    return dumps_toml(_to_dict(cfg), header=header, comments=comment, section_comments=section_comment)


_SECTION_DOCS = {
    "specimen": "Specimen: the sphere packing.",
    "material": "CPM material (YADE's concrete particle model, translations only).",
    "supports": _SUPPORTS_DOC + "\ngroup keys: axis, face [m], within [m], optional x_range/y_range/z_range = [lo, hi] [m]",
    "load": "Driven group: group = {axis, face [m], within [m], optional x_range/y_range/z_range [m]}.\n"
            "kind = \"sine\" uses direction, amplitude, frequency; kind = \"velocity\" uses velocity.",
    "time": "Time stepping: step n is at t = n dt.",
    "probe": "Probe sphere (histories of its displacement, velocity, acceleration).",
    "damping": "YADE-style local damping factors lambda, in [0, 1).",
    "output": "Results output.",
    "run": "Run control.",
    "snapshots": "POD snapshots: displacement fields of the damped run.",
    "rom": "Reduced-order (POD/Galerkin) runs.",
    "sweep": "Density sweep: training runs, forward predictions, k-fold validation.",
    "uniaxial": "Uniaxial test: the loaded end y = +length/2 moves rigidly along y (x, z held);\n"
                "the load is derived from this section (no [load] section).",
    "adaptive": "Adaptive mode updates: each cycle runs n_snapshots full-order steps, then reduced order.",
    "calibrate": "Gradient-based calibration of material parameters against a synthetic target.",
}
