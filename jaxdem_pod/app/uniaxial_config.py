"""The config of Application 3 (uniaxial tension and compression with adaptive mode updates,
`app.uniaxial`): the shared sections, the uniaxial test (its load is derived from it, there is no
[load] section) and the adaptive runs; ``uniaxial.mode`` picks the defaults of the whole config."""
from __future__ import annotations

from .schema import ConfigError, Experiment, Variant, boolean, choice, fmt, int_list, integer, key, number, table
from .sections import COMMON, SPHERE_DIAMETER, GroupConfig, LoadConfig, ModelConfig, TimeConfig


@table("uniaxial", "Uniaxial test: the loaded end y = +length/2 moves rigidly along y (x, z held);\n"
                   "the load is derived from this section (no [load] section).",
       notes="The face y = +length/2 (spheres within 7e-3 of it) moves rigidly along y at `strain_rate * length` "
             "(m/s), + in tension and - in compression, x and z held: the derived `config.load` is "
             "`LoadConfig(kind=\"velocity\", group={axis=\"y\", face=length/2, within=7e-3}, velocity=(0, "
             "+-strain_rate*length, 0))`. `mode` selects the defaults of the whole config (the files "
             "uniaxial_tension.toml and uniaxial_compression.toml); `--set uniaxial.mode=compression` on "
             "uniaxial_tension.toml changes the mode only and keeps its written tension values.")
class UniaxialConfig:
    mode: str = key("tension", choice(("tension", "compression")), "-",
                    "tension (+y) or compression (-y); sets the other defaults")
    strain_rate: float = key(0.15, number(0), "1/s",
                             "strain rate magnitude; the loaded end moves at strain_rate * length")
    length: float = key(0.4, number(0), "m", "specimen length (strain = end displacement / length)")
    radius: float = key(0.02241, number(0), "m", "specimen radius (stress = force / (pi radius^2))")

    @property
    def end_velocity(self) -> float:
        """Signed y velocity of the loaded end (m/s): + in tension, - in compression."""
        v = self.strain_rate * self.length
        return v if self.mode == "tension" else -v


@table("adaptive", "Adaptive mode updates: each cycle runs n_snapshots full-order steps, then reduced order.",
       notes="Cycles of `cycle_steps` steps (T_cycle = cycle_steps dt: tension 8.30e-4, 4.15e-4, 2.49e-4 s; "
             "compression 5.28e-4, 3.78e-4, 2.64e-4 s); each starts with `n_snapshots` full-order steps that "
             "collect snapshots, then runs reduced order to the end of the cycle. `indicator_tolerance` 0.02 was "
             "chosen from a sweep of 0.001-0.03 (NOTES.md). `rolling_tolerance` acts only with `model.rotations`: "
             "failure by rolling is run full order (`reduced.adaptive.rolling_ratio`; 0.1 against 0.05 and 0.2, "
             "docs/rotations.md 9.5). Checked: every cycle is longer than `n_snapshots`, "
             "`modes <= n_snapshots`, and the largest `fixed_modes` is at most `fixed_snapshot_steps` (which is "
             "not checked against `time.steps`; the runner uses at most `time.steps` steps).")
class AdaptiveConfig:
    n_snapshots: int = key(100, integer(2), "steps", "full-order steps (snapshots) at the start of each cycle")
    cycle_steps: tuple[int, ...] = key((1100, 550, 330), int_list(1, increasing=False), "steps",
                                       "cycle lengths to run (one adaptive run each); each > n_snapshots")
    modes: int = key(20, integer(1), "-", "modes of the updated bases")
    fixed_modes: tuple[int, ...] = key((10, 20, 50), int_list(1), "-", "modes of the runs without updates")
    fixed_snapshot_steps: int = key(1000, integer(2), "steps",
                                    "the runs without updates take their basis from the first this many steps")
    indicator_tolerance: float = key(2e-2, number(0), "-", "tolerance of the mode-update error indicator (growth "
                                                           "of the mean bond damage since the basis was built)")
    indicator: bool = key(True, boolean(), "-", "also run indicator-driven updates")
    rolling_tolerance: float = key(0.1, number(0), "-", "with rotations: no reduced stretch follows a snapshot "
                                                        "window whose rotation increments r dtheta exceed this "
                                                        "fraction of its translation increments (rolling failure)")
    lifting: bool = key(True, boolean(), "-", "add the static lifting of the end motion to every updated basis "
                                              "(beyond the paper; false = the paper's bases)")
    max_step_multiple: int = key(1, integer(1), "-", "reduced stretches take up to this many base steps at a time, "
                                                     "within 0.9 x each basis' stable step (1 = the paper's base dt)")

    def validate(self) -> None:
        for n in self.cycle_steps:
            if n <= self.n_snapshots:
                raise ConfigError(f"adaptive.cycle_steps: each must be an integer > adaptive.n_snapshots = "
                                  f"{self.n_snapshots} (got {fmt(list(self.cycle_steps))})")
        if self.fixed_modes[-1] > self.fixed_snapshot_steps:
            raise ConfigError(f"adaptive.fixed_modes: at most adaptive.fixed_snapshot_steps = "
                              f"{self.fixed_snapshot_steps} (got {fmt(list(self.fixed_modes))})")
        if self.modes > self.n_snapshots:
            raise ConfigError(f"adaptive.modes: must be an integer <= adaptive.n_snapshots = {self.n_snapshots} "
                              f"(got {self.modes})")


def uniaxial_load(sections: dict) -> LoadConfig:
    """The derived load of the uniaxial runs: the face y = +length/2 moves rigidly along y."""
    u = sections["uniaxial"]
    return LoadConfig(group=GroupConfig("y", u.length / 2, SPHERE_DIAMETER), kind="velocity", direction=None,
                      amplitude=None, frequency=None, ramp_periods=None, velocity=(0.0, u.end_velocity, 0.0))


_HEADER = """\
# Application 3: uniaxial {mode} with adaptive mode updates (experiments.md).
# No [load] section: the load is derived from [uniaxial] (the face y = +length/2 moves at
# {sign}strain_rate * length along y, x and z held).
# Every key is written out; docs/configs.md documents them.
"""

_ROTATIONS_HEADER = """\
# Application 3 with rotations: uniaxial {mode} as in uniaxial_{mode}.toml, with the spheres
# rotating ([model] rotations = true, YADE's default; docs/rotations.md), {steps}.
# No [load] section: the load is derived from [uniaxial] (the face y = +length/2 moves at
# {sign}strain_rate * length along y, x and z held; the end spheres do not rotate).
# Every key is written out; docs/configs.md documents them.
"""
_TENSION = {"uniaxial": UniaxialConfig("tension", 0.15, 0.4, 0.02241),
            "adaptive": AdaptiveConfig(cycle_steps=(1100, 550, 330), modes=20),
            "time": TimeConfig(dt=7.545e-7, steps=3300, chunk=200)}
_COMPRESSION = {"uniaxial": UniaxialConfig("compression", 0.5, 0.4, 0.02241),
                "adaptive": AdaptiveConfig(cycle_steps=(700, 500, 350), modes=32),
                "time": TimeConfig(dt=7.545e-7, steps=3500, chunk=200)}

EXPERIMENT = Experiment(
    "uniaxial", "jaxdem_pod.app.uniaxial",
    tuple(s for s in COMMON if s is not LoadConfig) + (UniaxialConfig, AdaptiveConfig),
    {"tension": Variant("uniaxial_tension", _HEADER.format(mode="tension", sign="+"), _TENSION),
     "compression": Variant("uniaxial_compression", _HEADER.format(mode="compression", sign="-"), _COMPRESSION),
     "tension/rotations": Variant("uniaxial_tension_rotations", _ROTATIONS_HEADER.format(
         mode="tension", sign="+", steps="3300 steps as without rotations\n# (YADE's run of this set-up peaks at "
                                         "step 1541 and has fallen by 91 % at step 3300)"),
         {**_TENSION, "model": ModelConfig(rotations=True)}),
     "compression/rotations": Variant("uniaxial_compression_rotations", _ROTATIONS_HEADER.format(
         mode="compression", sign="-", steps="4000 steps\n# (the paper's 3500 end at YADE's peak, step 3479; by "
                                             "step 4000 YADE's stress has fallen by 66 %)"),
         {**_COMPRESSION, "model": ModelConfig(rotations=True),
          "time": TimeConfig(dt=7.545e-7, steps=4000, chunk=200)})},
    selector=("uniaxial", "mode"),
    derived={"load": ("[uniaxial]", uniaxial_load)},
)
