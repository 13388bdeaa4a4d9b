"""The paper's-regime variants (experiments/*_elastic.toml) and load.ramp_periods through the
config path: config -> build_setup -> a run."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from jaxdem_pod.app import beam, plate
from jaxdem_pod.app.build import build_setup
from jaxdem_pod.app.config import ConfigError, default_config, load_config, parse_config
from jaxdem_pod.dem import dynamics as dy
from jaxdem_pod.dem import specimen as sp

EXP = Path(__file__).resolve().parents[1] / "experiments"


def test_elastic_beam_resolves_to_the_short_undamaged_smoothly_started_beam():
    cfg = load_config(EXP / "beam_vibration_elastic.toml")
    default = load_config(EXP / "beam_vibration.toml")
    assert cfg.experiment == "beam_vibration" and cfg.name == "beam_vibration_elastic"
    assert beam.case_names(cfg) == beam.case_names(default)
    assert cfg.specimen.packing == "beam_200mm"
    assert (cfg.material.eps_crack_onset, cfg.load.ramp_periods) == (1e-2, 1.0)
    assert [(g.axis, g.face, g.within) for g in cfg.supports] == [("y", -0.1, 7e-3)]
    assert (cfg.load.group.axis, cfg.load.group.face, cfg.load.group.within) == ("y", 0.1, 7e-3)
    # Everything else is the default beam's.
    assert (cfg.load.amplitude, cfg.load.frequency, cfg.load.direction) == (8e-5, 2.5e3, (0.0, 0.0, 1.0))
    assert (cfg.time, cfg.damping, cfg.snapshots, cfg.rom, cfg.output, cfg.probe) == \
        (default.time, default.damping, default.snapshots, default.rom, default.output, default.probe)
    assert dataclasses.replace(cfg.material, eps_crack_onset=1e-4) == default.material
    spec = sp.load_packing(cfg.specimen.path)
    assert spec.n_spheres == 2044 and np.all(spec.radii == 3.5e-3)
    np.testing.assert_allclose(np.ptp(spec.positions[:, 1]) + 7e-3, 0.2, atol=4e-3)   # L = 0.2 m
    setup = build_setup(cfg)
    assert (setup.fixed.size, setup.driven.size, setup.probe) == (61, 61, 738)
    assert np.all(spec.positions[setup.fixed, 1] < -0.093) and np.all(spec.positions[setup.driven, 1] > 0.093)


def test_elastic_plate_is_the_default_plate_without_damage_and_with_a_ramp():
    cfg = load_config(EXP / "plate_density_sweep_elastic.toml")
    default = load_config(EXP / "plate_density_sweep.toml")
    assert cfg.experiment == "plate_density_sweep" and cfg.name == "plate_density_sweep_elastic"
    assert plate.case_names(cfg) == plate.case_names(default)
    assert cfg.material == dataclasses.replace(default.material, eps_crack_onset=1e-2)
    assert cfg.load == dataclasses.replace(default.load, ramp_periods=1.0)
    for section in ("specimen", "supports", "time", "probe", "damping", "output", "run", "rom", "sweep"):
        assert getattr(cfg, section) == getattr(default, section), section


def test_negative_ramp_is_a_config_error_and_velocity_loads_have_none():
    with pytest.raises(ConfigError, match=r"load\.ramp_periods: must be a number >= 0 \(got -1\)"):
        load_config(EXP / "beam_vibration.toml", ["load.ramp_periods=-1"])
    cfg = load_config(EXP / "uniaxial_tension.toml")
    assert cfg.load.kind == "velocity" and cfg.load.ramp_periods is None
    assert load_config(EXP / "beam_vibration.toml").load.ramp_periods == 0.0


def test_ramped_config_drives_the_face_with_the_raised_cosine_envelope():
    base = load_config(EXP / "beam_vibration.toml")
    spec = sp.load_packing(base.specimen.path)
    # Probe a driven sphere: its displacement is the prescribed one.
    driven = build_setup(base).driven
    point = spec.positions[driven[0]].tolist()
    cfg = load_config(EXP / "beam_vibration.toml", ["load.ramp_periods=1", f"probe.point={point}"])
    setup = build_setup(cfg)
    assert setup.probe == driven[0]
    model = setup.model
    amp, f, dt = 8e-5, 2.5e3, 7.545e-7
    period = 1.0 / f
    n_steps = int(1.25 * period / dt)   # past the end of the ramp (n T = T, 530 steps)
    _, rec, _ = dy.simulate(model, dy.full_map(model), dy.initial_state(model, dy.full_map(model)), n_steps,
                            setup.recorder(field_stride=50, energy=False, sphere_damage=False), chunk=200)
    t = rec.time
    env = np.where(t < period, 0.5 * (1 - np.cos(np.pi * t / period)), 1.0)
    expected = amp * np.sin(2 * np.pi * f * t) * env
    uz = rec.probe_displacement[:, 0, 2]
    np.testing.assert_allclose(uz, expected, rtol=0, atol=1e-12 * amp)
    assert np.abs(rec.probe_displacement[:, 0, :2]).max() == 0.0
    # The envelope matters: a quarter period in, u is 0.5 (1 - cos(pi / 4)) = 0.146 of the sudden start's.
    i = int(round(period / 4 / dt))
    assert uz[i] == pytest.approx(0.5 * (1 - np.cos(np.pi * t[i] / period)) * amp * np.sin(2 * np.pi * f * t[i]),
                                  rel=1e-9)
    assert 0.14 < uz[i] / (amp * np.sin(2 * np.pi * f * t[i])) < 0.15


def test_the_name_picks_the_variant_of_keys_left_out(tmp_path):
    # An optional section (hyper_reduction) is on only where the file has it, even empty.
    short = parse_config('experiment = "beam_vibration"\nname = "beam_vibration_elastic"\n[hyper_reduction]\n')
    assert short == default_config("beam_vibration", name="beam_vibration_elastic")
    assert (short.specimen.packing, short.load.ramp_periods, short.supports[0].face) == ("beam_200mm", 1.0, -0.1)
    # The file's stem is the default name, so it picks the variant as well.
    path = tmp_path / "plate_density_sweep_elastic.toml"
    path.write_text('experiment = "plate_density_sweep"\n')
    assert load_config(path).material.eps_crack_onset == 1e-2
    # Any other name: the experiment's first (the paper's literal) defaults.
    other = parse_config('experiment = "beam_vibration"\nname = "run2"\n')
    assert (other.specimen.packing, other.load.ramp_periods, other.material.eps_crack_onset) == ("beam", 0.0, 1e-4)
