"""The config of Application 1 (cantilevered beam, `app.beam`): the shared sections with the
beam's defaults (the sections' own), POD snapshots, reduced runs and optional hyper-reduction."""
from __future__ import annotations

from .schema import ConfigError, Experiment, Variant, fmt
from .sections import COMMON, HyperReductionConfig, RomConfig, SnapshotsConfig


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
# Optional: add a [hyper_reduction] section (tolerance = 1e-4, modes = 10) to turn it on.
# Every key is written out; docs/configs.md documents them.
""")},
    checks=(check_rom_modes,),
)
