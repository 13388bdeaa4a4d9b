"""A tiny calibration (app.calibration through the experiment runner): 296 spheres of the beam,
200 steps, density only, through a 5-mode reduced model; recovery within 0.5% and the HDF5 layout."""
from pathlib import Path

import h5py
import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.app import config as cf, io
from jaxdem_pod.app.experiments import run_experiment
from jaxdem_pod.dem import specimen as sp
from jaxdem_pod.studies import calibrate as cal

from conftest import sub_block

ROOT = Path(__file__).resolve().parents[1]
OVERRIDES = [
    "name=tiny", "specimen.packing=block.csv",
    "supports.0.face=-0.03", "load.group.face=0.03", "load.amplitude=2e-6", "probe.point=[0.0, 0.0, 0.0]",
    'calibrate.parameters=["density"]', "calibrate.true_values={density = 4370.0}",
    "calibrate.steps=200", "calibrate.modes=5", "calibrate.max_iterations=30",
]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("calibrate")
    spec = sub_block(sp.load_packing("beam"), 0.03)
    np.savetxt(out / "block.csv", np.column_stack([spec.positions, spec.radii]), delimiter=",",
               header="x,y,z,r", comments="")
    text = (ROOT / "experiments" / "calibrate_beam.toml").read_text()
    config = cf.parse_config(text, base_dir=out, overrides=OVERRIDES)
    path = run_experiment(config, out, progress=False)
    with h5py.File(path) as f:
        summary = dict(f["calibration"].attrs)
    return path, summary


def test_recovers_density(tiny):
    path, summary = tiny
    with h5py.File(path) as f:
        density = float(f["calibration/density"][()])
    assert abs(density / 4370.0 - 1.0) <= 5e-3
    assert summary["iterations"] <= 30


def test_results_layout(tiny):
    path, summary = tiny
    with h5py.File(path) as f:
        g = f["calibration"]
        assert g["density"].shape == () and g["density"].attrs["units"] == "kg/m^3"
        loss = np.asarray(g["loss"])
        assert loss.shape == (summary["iterations"],) and np.all(np.isfinite(loss))
        assert g.attrs["true_density"] == 4370.0
        assert np.isclose(g.attrs["start_density"], 4370.0 * 1.2)
        for key in ("full_order_loss", "iterations", "wall_time_s", "cost_per_iteration_full_s",
                    "cost_per_iteration_reduced_s"):
            assert key in g.attrs, key
        assert f.attrs["complete"]
        assert g.attrs["reduced_step_multiple"] >= 1
    assert not list(path.parent.glob("*.tmp"))
    text = io.describe(path)
    assert "calibration:" in text and "density" in text and "loss" in text


def test_rejects_unknown_optimizer():
    with pytest.raises(ValueError, match="optimizer"):
        cal.calibrate(lambda p: p["density"] ** 2, {"density": 1.0}, optimizer="sgd")


def test_through_the_runner_and_resume_reports_without_refitting(tiny, monkeypatch, capsys):
    """The calibration file is written by the runner's ResultsWriter (provenance, completeness)
    and `--resume` of a finished calibration reads it instead of fitting again."""
    from jaxdem_pod.app import calibration

    path, summary = tiny
    with h5py.File(path) as f:
        assert f.attrs["experiment"] == "calibrate" and "host" in f.attrs and "start_time" in f.attrs
        loss = np.asarray(f["calibration/loss"])
    monkeypatch.setattr(calibration, "fit", lambda ctx: pytest.fail("a finished calibration was fitted again"))
    text = (ROOT / "experiments" / "calibrate_beam.toml").read_text()
    config = cf.parse_config(text, base_dir=path.parent, overrides=OVERRIDES)
    assert run_experiment(config, path.parent, resume=True) == path
    assert capsys.readouterr().out.startswith(f"[done] {summary['iterations']} iterations")
    with h5py.File(path) as f:
        np.testing.assert_array_equal(f["calibration/loss"], loss)
        assert f.attrs["complete"] and "resume_time" in f.attrs
