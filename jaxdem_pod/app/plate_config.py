"""The config of Application 2 (granular plate, density sweep, `app.plate`): the shared sections
with the plate's defaults, reduced runs, optional hyper-reduction and the sweep."""
from __future__ import annotations

from .schema import ConfigError, Experiment, Variant, boolean, fmt, integer, key, positive_list, table
from .sections import (COMMON, SPHERE_DIAMETER, GroupConfig, HyperReductionConfig, LoadConfig, MaterialConfig,
                       ProbeConfig, RomConfig, SpecimenConfig, TimeConfig)


@table("sweep", "Density sweep: training runs, forward predictions, k-fold validation.",
       notes="Training runs are damped (`damping.snapshot`); predictions are undamped reduced-order runs; "
             "`material.density` is replaced by each swept density. Checked: with `kfold = true`, at least 2 "
             "training densities.")
class SweepConfig:
    train_densities: tuple[float, ...] = key((3600.0, 4000.0, 4400.0, 4800.0, 5200.0), positive_list(), "kg/m^3",
                                             "densities of the damped training runs")
    predict_densities: tuple[float, ...] = key((3680.0, 3910.0, 4200.0, 4670.0, 5050.0),
                                               positive_list(allow_empty=True), "kg/m^3",
                                               "unseen densities of the undamped reduced predictions")
    snapshots_per_density: int = key(1000, integer(2), "-",
                                     "snapshots per training run, uniformly sampled over the run")
    modes: int = key(23, integer(1), "-", "modes of the global (all-densities) basis")
    kfold: bool = key(True, boolean(), "-", "leave-one-density-out validation")

    def validate(self) -> None:
        if self.kfold and len(self.train_densities) < 2:
            raise ConfigError("sweep.train_densities: k-fold validation (sweep.kfold = true) needs at "
                              f"least 2 densities (got {fmt(list(self.train_densities))})")


def _plate_load(ramp_periods: float = 0.0) -> LoadConfig:
    """The plate's driven patch: u_z = 1e-5 m sin(2 pi 1.5 kHz t) on the spheres within a sphere
    diameter of y = 0.06 m with |x| <= 0.02 m."""
    return LoadConfig(group=GroupConfig("y", 0.06, SPHERE_DIAMETER, x_range=(-0.02, 0.02)), kind="sine",
                      direction=(0.0, 0.0, 1.0), amplitude=1e-5, frequency=1.5e3, ramp_periods=ramp_periods)


_PLATE = {
    "specimen": SpecimenConfig("plate"),
    "supports": (GroupConfig("x", -0.1, SPHERE_DIAMETER), GroupConfig("x", 0.1, SPHERE_DIAMETER),
                 GroupConfig("y", -0.06, SPHERE_DIAMETER)),
    "load": _plate_load(),
    "time": TimeConfig(dt=6.524e-7, steps=6000, chunk=200),
    "probe": ProbeConfig((-0.0317, -0.0463, -0.0089)),
    "rom": RomConfig(modes=(23,)),
    # 3e-3 rather than 1e-2: hrom/<rho> within 0.89-1.08x of rom/<rho>'s RMSE on both plates (1e-2:
    # up to 1.94x on the elastic one) for ~160-270 of the 9945 bonds instead of ~115-230 (NOTES.md).
    "hyper_reduction": HyperReductionConfig(tolerance=3e-3, modes=23),
}

EXPERIMENT = Experiment(
    "plate_density_sweep", "jaxdem_pod.app.plate",
    COMMON + (RomConfig, HyperReductionConfig, SweepConfig),
    {"": Variant("plate_density_sweep", """\
# Application 2: granular plate, density sweep and forward prediction (experiments.md).
# Damped training runs at sweep.train_densities, a global basis of sweep.modes modes, undamped
# reduced predictions at sweep.predict_densities, and leave-one-out k-fold validation.
# material.density is overridden by the swept densities.
# The [hyper_reduction] section adds hrom/<rho> cases (hyper-reduced predictions); remove it to
# turn them off.
# Every key is written out; docs/configs.md documents them.
""", _PLATE),
     "elastic": Variant("plate_density_sweep_elastic", """\
# Application 2 in the paper's regime: the plate of plate_density_sweep.toml with no bond damage
# and a smooth start; same cases, keys and results schema. What differs from the paper's literal
# reconstruction (plate_density_sweep.toml), and why:
# - material.eps_crack_onset = 1e-2 (no damage): the paper's Table 1 gives no damage onset.
# - load.ramp_periods = 1 (smooth start): the sudden start's broadband free vibration never decays
#   in the undamped runs.
# Everything else as plate_density_sweep.toml.
# Every key is written out; docs/configs.md documents them.
""", {**_PLATE, "material": MaterialConfig(eps_crack_onset=1e-2), "load": _plate_load(ramp_periods=1.0)})},
)
