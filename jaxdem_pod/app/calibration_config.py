"""The config of the calibration (`app.calibration`, `jaxdem-pod calibrate`): the beam's setup,
POD snapshots for the reduced model, and the fit."""
from __future__ import annotations

from .schema import (ConfigError, Experiment, NameTable, Variant, boolean, choice, integer, key, name_list,
                     number, table)
from .sections import COMMON, MaterialConfig, SnapshotsConfig

# Material parameters a calibration may fit (continuous ones; int_radius changes the bond
# topology and dam_law is discrete).
CALIBRATABLE = ("density", "young", "poisson", "sigma_t", "friction_angle", "eps_crack_onset", "rel_ductility")


def _material_check(name: str):
    return MaterialConfig.__schema__.by_name[name].type.check


@table("calibrate", "Gradient-based calibration of material parameters against a synthetic target.",
       notes="A synthetic target is generated with `true_values`; the fit starts from `true * (1 + "
             "start_offset)`. In the loaded `CalibrateConfig`, `true_values` is a tuple aligned with "
             "`parameters` (`true_value_map` gives the dict). `true_values` needs one entry for each name in "
             "`parameters` (missing entries fall back to the default table), and no others; each value is "
             "checked with the range of its `[material]` key.")
class CalibrateConfig:
    """``true_values[i]`` is the value of ``parameters[i]`` (TOML: a table keyed by name)."""
    parameters: tuple[str, ...] = key(("density", "young"), name_list(CALIBRATABLE), "-",
                                      "material parameters to fit: " + ", ".join(CALIBRATABLE))
    true_values: tuple[float, ...] = key((4370.0, 2.61e10),
                                         NameTable("calibrate.parameters", CALIBRATABLE, _material_check),
                                         "material units", "values that generate the synthetic target, one per "
                                                           "parameter")
    start_offset: float = key(0.2, number(-1, 1), "-",
                              "relative offset of the initial guess: start = true (1 + offset)")
    steps: int = key(500, integer(1), "-", "steps of each forward run in the loss")
    max_iterations: int = key(100, integer(1), "-", "optimizer iterations at most")
    optimizer: str = key("lbfgs", choice(("lbfgs", "adam")), "-", "optax optimizer")
    learning_rate: float = key(1e-2, number(0), "-", "learning rate (adam; lbfgs initial step)")
    reduced: bool = key(True, boolean(), "-", "differentiate through the reduced-order model")
    modes: int = key(10, integer(1), "-", "POD modes of the reduced model")
    tolerance: float = key(5e-3, number(0), "-", "stop when the relative parameter error is below this")

    @property
    def true_value_map(self) -> dict[str, float]:
        return dict(zip(self.parameters, self.true_values))


def check_calibrate_modes(c) -> None:
    if c.calibrate.modes > c.snapshots.count:
        raise ConfigError(f"calibrate.modes: must be an integer <= the number of snapshots (snapshots.steps // "
                          f"snapshots.stride = {c.snapshots.count}) (got {c.calibrate.modes})")


EXPERIMENT = Experiment(
    "calibrate", "jaxdem_pod.app.calibration",
    COMMON + (SnapshotsConfig, CalibrateConfig),
    {"": Variant("calibrate_beam", """\
# Gradient-based calibration of material parameters on the beam of Application 1: a synthetic
# target generated with calibrate.true_values, fitted from start = true * (1 + start_offset).
# Run with: jaxdem-pod calibrate experiments/calibrate_beam.toml
# Every key is written out; docs/configs.md documents them.
""")},
    checks=(check_calibrate_modes,),
)
