"""`jaxdem-pod run` smoke run of Application 1 through the CLI, read back with `jaxdem-pod info`.

The plate and uniaxial experiments have their smoke runs in test_sweep.py and test_adaptive.py.
"""
from pathlib import Path

import h5py
import numpy as np
import pytest

from jaxdem_pod.app import cli

ROOT = Path(__file__).resolve().parents[1]

UNITS = {"time": "s", "probe/displacement": "m", "probe/velocity": "m/s", "probe/acceleration": "m/s^2",
         "kinetic_energy": "J", "fields": "m"}


def test_beam_smoke_run_schema_and_info(tmp_path, capsys):
    out = tmp_path / "res"
    code = cli.main(["run", str(ROOT / "experiments" / "beam_vibration.toml"), "--out", str(out), "--steps", "50",
                     "--set", "snapshots.steps=20", "--set", "rom.modes=[5]", "--vtk"])
    assert code == 0
    path = out / "beam_vibration.h5"
    with h5py.File(path, "r") as f:
        assert f.attrs["complete"] and "experiment = \"beam_vibration\"" in f.attrs["config"]
        for key in ("package_version", "jax_version", "start_time", "host"):
            assert key in f.attrs
        assert set(f) >= {"full_undamped", "full_damped", "rom_m5"}
        n_spheres = 1987
        for case in ("full_undamped", "full_damped", "rom_m5"):
            g = f[case]
            n = g["time"].shape[0]
            assert g["probe/displacement"].shape == (n, 3)
            assert g["fields"].shape[1:] == (n_spheres, 3) and g["fields"].shape[0] == g["field_steps"].shape[0]
            for name, unit in UNITS.items():
                assert g[name].attrs["units"] == unit, (case, name)
            assert g.attrs["wall_time_s"] > 0 and g.attrs["compile_time_s"] > 0
        assert f["full_undamped"]["time"].shape == (50,)
        np.testing.assert_allclose(np.diff(f["full_undamped"]["time"][()]), 7.545e-7, rtol=1e-12)
        for case in ("full_undamped", "full_damped"):   # full order: per-sphere damage at the field frames
            d = f[case]["extra/damage_fields"]
            assert d.shape == (f[case]["field_steps"].shape[0], n_spheres) and 0 <= d[:].min() <= d[:].max() <= 1
        rom = f["rom_m5"]
        a = rom.attrs
        # The best 5-mode basis <= this basis' projection <= the run itself (Eq. 24, %).
        assert 0 <= a["rmse_lower_bound_percent"] <= a["rmse_projection_percent"] <= a["rmse_percent"]
        assert a["rmse_global_percent"] > 0 and a["rmse_frames"] == 5
        # Offline: the snapshot run, its SVD and the stable step (JVP linearisation, compiled on first use).
        assert a["offline_time_s"] > 0
        # The a-posteriori estimate: one value per field frame, from the reduced run alone.
        assert rom["error_estimate"].shape == (5,) and rom["error_estimate"].attrs["units"] == "%"
        assert a["error_estimate_percent"] > 0 and a["error_estimate_time_s"] > 0
        assert a["error_estimate_setup_time_s"] > 0  # the model's first estimate: block Jacobi and compilation
        # The HF ratio splits at the basis' highest frequency into the resolved band and the noise above.
        assert 0 < a["hf_power_floor"] < 1 and a["hf_band_ratio"] >= 0 and a["hf_noise_ratio"] >= 0
        assert a["hf_power_ratio"] == pytest.approx(a["hf_power_floor"] * a["hf_band_ratio"]
                                                    + (1 - a["hf_power_floor"]) * a["hf_noise_ratio"], rel=1e-9)
        assert rom["modes"].shape == (3 * n_spheres, 5) and rom["pod_values"].shape[0] >= 5
        k = rom.attrs["k"]
        assert rom["dt"][()] == k * 7.545e-7 and rom["time"].shape == (50 // k,)
    assert (out / "beam_vibration.md").exists() and (out / "beam_vibration_fig4_probe.png").stat().st_size > 1000
    assert (out / "vtk" / "beam_vibration_full_undamped" / "full_undamped.pvd").exists()
    capsys.readouterr()
    assert cli.main(["info", str(path)]) == 0
    text = capsys.readouterr().out
    assert "rom_m5" in text and "probe/displacement" in text and "[m]" in text
