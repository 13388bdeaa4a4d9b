"""The config of Application 1 (cantilevered beam, `app.beam`): the shared sections with the
beam's defaults (the sections' own), POD snapshots, reduced runs and optional hyper-reduction."""
from __future__ import annotations

from .schema import ConfigError, Experiment, Variant, fmt
from .sections import (COMMON, SPHERE_DIAMETER, GroupConfig, HyperReductionConfig, LoadConfig, MaterialConfig,
                       RomConfig, SnapshotsConfig, SpecimenConfig)


def check_rom_modes(c) -> None:
    if c.rom.modes[-1] > c.snapshots.count:
        raise ConfigError(f"rom.modes: at most the number of snapshots (snapshots.steps // snapshots.stride = "
                          f"{c.snapshots.count}) (got {fmt(list(c.rom.modes))})")


EXPERIMENT = Experiment(
    "beam_vibration", "jaxdem_pod.app.beam",
    COMMON + (SnapshotsConfig, RomConfig, HyperReductionConfig),
    {"": Variant("beam_vibration", """\
# Application 1: cantilevered beam, high-frequency suppression (experiments.md).
# Cases: (i) full order undamped, (ii) full order damped (damping.snapshot), (iii) reduced order
# undamped with the basis from case (ii)'s first snapshots.steps steps, for each rom.modes.
# (iv) hrom_m<hyper_reduction.modes>: the hyper-reduced (ECSW) run beside them; remove the
# [hyper_reduction] section to turn it off.
# Every key is written out; docs/configs.md documents them.
""", {"hyper_reduction": HyperReductionConfig(tolerance=1e-4, modes=10)}),
     "elastic": Variant("beam_vibration_elastic", """\
# Application 1 in the paper's regime: the beam of beam_vibration.toml with no bond damage and a
# smooth start, on a shorter, thicker beam; same cases, keys and results schema. What differs from
# the paper's literal reconstruction (beam_vibration.toml), and why:
# - material.eps_crack_onset = 1e-2 (no damage): the paper's Table 1 gives no damage onset; with
#   1e-4 the undamped run damages heavily (mean bond damage 0.27) and spreads energy over many modes.
# - load.ramp_periods = 1 (smooth start): the sudden start's broadband free vibration never decays
#   in the undamped runs.
# - a 0.2 m beam of radius 31.53 mm (packaged packing beam_200mm, 2044 spheres; fixed face
#   y = -0.1 m, driven face y = +0.1 m): the 0.4 m beam is driven at 0.93 of its first bending
#   frequency. Probe P: the sphere nearest the same point as in beam_vibration.toml (sphere 738).
# Everything else as beam_vibration.toml (A 8e-5 m, f 2.5 kHz, dt 7.545e-7 s, 6000 steps, density
# 4800 kg/m^3, damped (0.3) snapshots of the first 1000 steps).
# Every key is written out; docs/configs.md documents them.
""", {
        "specimen": SpecimenConfig("beam_200mm"),
        "material": MaterialConfig(eps_crack_onset=1e-2),
        "supports": (GroupConfig("y", -0.1, SPHERE_DIAMETER),),
        "load": LoadConfig(group=GroupConfig("y", 0.1, SPHERE_DIAMETER), ramp_periods=1.0),
        # 1e-3: 192 of the 12985 bonds, hrom_m10 1.08x rom_m10's RMSE (1e-4: 410 bonds, 1.04x);
        # the elastic beam needs fewer slots for the same fit than the damaging one (NOTES.md).
        "hyper_reduction": HyperReductionConfig(tolerance=1e-3, modes=10),
    })},
    checks=(check_rom_modes,),
)
