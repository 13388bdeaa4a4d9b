"""Results files: schema round trip, crash safety, resume, checkpoints, listing."""
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

from jaxdem_pod.app import io, results

CONFIG = '[experiment]\nname = "beam"\nsteps = 6000\n'


def make_case(n=7, n_spheres=4, frames=3, seed=0, **kwargs) -> io.CaseResult:
    rng = np.random.default_rng(seed)
    base = dict(
        time=np.arange(n) * 7.545e-7,
        probe_displacement=rng.normal(size=(n, 3)),
        probe_velocity=rng.normal(size=(n, 3)),
        probe_acceleration=rng.normal(size=(n, 3)),
        kinetic_energy=rng.random(n),
        fields=rng.normal(size=(frames, n_spheres, 3)),
        field_steps=np.arange(frames) * 2,
        wall_time_s=1.5,
        compile_time_s=0.25,
    )
    base.update(kwargs)
    return io.CaseResult(**base)


def full_case() -> io.CaseResult:
    rng = np.random.default_rng(1)
    return make_case(
        stress=rng.normal(size=7) * 1e6,
        strain=np.linspace(0, 1e-3, 7),
        modes=rng.normal(size=(12, 5)),
        pod_values=np.array([3.0, 2.0, 1.0]),
        dt=7.545e-7,
        extra={"damage": rng.random((3, 4)), "bonds": {"count": np.arange(4)}},
        units={"extra/damage": "1", "pod_values": "1"},
        attrs={"rmse_percent": 0.3339, "n_modes": 10, "kind": "reduced", "damped": True},
    )


def assert_same(a: io.CaseResult, b: io.CaseResult) -> None:
    for name in results.DATASETS:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=name)
    assert a.dt == b.dt
    assert a.wall_time_s == b.wall_time_s and a.compile_time_s == b.compile_time_s
    assert a.attrs == b.attrs
    assert a.units == b.units


def test_round_trip_all_fields_nested_names_and_units(tmp_path):
    final = tmp_path / "beam.h5"
    full, minimal = full_case(), make_case(seed=3)
    with io.ResultsWriter(final, CONFIG, "beam") as w:
        w.write_case("kfold/fold0/rho4000", full)
        w.write_case("train/rho3600", minimal)
        assert w.has_case("train/rho3600") and not w.has_case("train")
        assert_same(w.read_case("kfold/fold0/rho4000"), full)
    assert sorted(os.listdir(tmp_path)) == ["beam.h5"]

    results = io.read_results(final)
    attrs = results["attrs"]
    assert attrs["config"] == CONFIG and attrs["experiment"] == "beam"
    assert attrs["complete"] is True
    for key in ("package_version", "jax_version", "start_time", "host"):
        assert attrs[key]
    assert sorted(results["cases"]) == ["kfold/fold0/rho4000", "train/rho3600"]
    back = results["cases"]["kfold/fold0/rho4000"]
    assert_same(back, full)
    np.testing.assert_array_equal(back.extra["damage"], full.extra["damage"])
    np.testing.assert_array_equal(back.extra["bonds"]["count"], np.arange(4))
    assert_same(results["cases"]["train/rho3600"], minimal)

    with h5py.File(final, "r") as f:
        g = f["kfold/fold0/rho4000"]
        expected = {"time": "s", "probe/displacement": "m", "probe/velocity": "m/s",
                    "probe/acceleration": "m/s^2", "kinetic_energy": "J", "fields": "m",
                    "field_steps": "step", "stress": "Pa", "strain": "1", "modes": "1",
                    "pod_values": "1", "dt": "s", "extra/damage": "1",
                    "extra/bonds/count": "unspecified"}
        for path, units in expected.items():
            assert g[path].attrs["units"] == units, path
        assert g["dt"].shape == ()
        assert g.attrs["wall_time_s"] == 1.5 and g.attrs["rmse_percent"] == 0.3339


def test_rewriting_a_case_replaces_it(tmp_path):
    with io.ResultsWriter(tmp_path / "a.h5", CONFIG, "a") as w:
        w.write_case("c", make_case(seed=0))
        w.write_case("c", make_case(seed=5, n=4))
        assert w.read_case("c").time.shape == (4,)
        assert w.case_names() == ["c"]


@pytest.mark.parametrize("name", ["", "a//b", "/a", "checkpoints/x", "c/inner"])
def test_bad_case_names(tmp_path, name):
    with io.ResultsWriter(tmp_path / "a.h5", CONFIG, "a") as w:
        w.write_case("c", make_case())
        with pytest.raises(ValueError):
            w.write_case(name, make_case())


def test_shape_errors():
    with pytest.raises(ValueError, match="probe_velocity"):
        make_case(probe_velocity=np.zeros((6, 3)))
    with pytest.raises(ValueError, match="field_steps"):
        make_case(field_steps=[0, 1])
    with pytest.raises(ValueError, match="together"):
        make_case(stress=np.zeros(7))


def test_exception_leaves_incomplete_file_only(tmp_path):
    final = tmp_path / "plate.h5"
    with pytest.raises(RuntimeError, match="boom"):
        with io.ResultsWriter(final, CONFIG, "plate") as w:
            w.write_case("done", make_case())
            raise RuntimeError("boom")
    assert sorted(os.listdir(tmp_path)) == ["plate.incomplete.h5"]
    with h5py.File(tmp_path / "plate.incomplete.h5", "r") as f:
        assert not f.attrs["complete"]
        assert f.attrs["error"] == "RuntimeError: boom"
        assert "done/time" in f


def test_abort(tmp_path):
    w = io.ResultsWriter(tmp_path / "x.h5", CONFIG, "x")
    assert w.abort("stopped by user") == tmp_path / "x.incomplete.h5"
    assert w.closed
    assert io.read_results(tmp_path / "x.incomplete.h5")["attrs"]["error"] == "stopped by user"
    assert not (tmp_path / "x.h5").exists()


def test_resume_partial_and_incomplete(tmp_path):
    final = tmp_path / "beam.h5"
    w = io.ResultsWriter(final, CONFIG, "beam")
    w.write_case("first", make_case(seed=1))
    start = w.file.attrs["start_time"]
    w.file.close()  # as if the process had died: only the .partial is left
    assert os.listdir(tmp_path) == ["beam.h5.partial"]

    with pytest.raises(ValueError, match="config"):
        io.ResultsWriter(final, CONFIG + "x = 1\n", "beam", resume=True)
    assert os.listdir(tmp_path) == ["beam.h5.partial"]

    with pytest.raises(KeyError):
        with io.ResultsWriter(final, CONFIG, "beam", resume=True) as w:
            assert w.has_case("first") and w.file.attrs["start_time"] == start
            w.write_case("second", make_case(seed=2))
            raise KeyError("lost")
    assert os.listdir(tmp_path) == ["beam.incomplete.h5"]

    with io.ResultsWriter(final, CONFIG, "beam", resume=True) as w:
        assert w.case_names() == ["first", "second"]
        assert "error" not in w.file.attrs
        w.write_case("third", make_case(seed=3))
    assert os.listdir(tmp_path) == ["beam.h5"]
    results = io.read_results(final)
    assert sorted(results["cases"]) == ["first", "second", "third"]
    assert results["attrs"]["complete"] is True and "resume_time" in results["attrs"]
    assert_same(results["cases"]["first"], make_case(seed=1))


def test_fresh_run_replaces_old_results_only_when_done(tmp_path):
    final = tmp_path / "a.h5"
    with io.ResultsWriter(final, CONFIG, "a") as w:
        w.write_case("old", make_case())
    w = io.ResultsWriter(final, CONFIG, "a")
    w.write_case("new", make_case())
    assert list(io.read_results(final)["cases"]) == ["old"]
    w.finish()
    assert list(io.read_results(final)["cases"]) == ["new"]


def test_sigkill_mid_run_leaves_no_final_file(tmp_path):
    final = tmp_path / "beam.h5"
    child = textwrap.dedent(f"""
        import os, signal, sys
        import numpy as np
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_io import make_case, CONFIG
        from jaxdem_pod.app import io
        w = io.ResultsWriter({str(final)!r}, CONFIG, "beam")
        w.write_case("train/rho3600", make_case(seed=4))
        io.save_checkpoint(w, "train/rho4000", {{"state": {{"x": np.ones((4, 3))}}}}, {{"step": 17}})
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True)
    assert proc.returncode == -9, proc.stderr
    assert os.listdir(tmp_path) == ["beam.h5.partial"]

    arrays, attrs = io.load_checkpoint(tmp_path / "beam.h5.partial", "train/rho4000")
    assert attrs == {"step": 17}
    with io.ResultsWriter(final, CONFIG, "beam", resume=True) as w:
        assert w.has_case("train/rho3600")
        assert_same(w.read_case("train/rho3600"), make_case(seed=4))
        np.testing.assert_array_equal(io.load_checkpoint(w, "train/rho4000")[0]["state"]["x"],
                                      np.ones((4, 3)))
    assert os.listdir(tmp_path) == ["beam.h5"]


def test_checkpoints(tmp_path):
    with io.ResultsWriter(tmp_path / "c.h5", CONFIG, "c") as w:
        assert io.load_checkpoint(w, "case") is None
        io.save_checkpoint(w, "case", {"u": np.zeros(3), "bonds": {"d": np.ones(2)}}, {"step": 1})
        io.save_checkpoint(w, "case", {"u": np.ones(3), "t": 2.5}, {"step": 2})
        arrays, attrs = io.load_checkpoint(w, "case")
        assert attrs == {"step": 2} and sorted(arrays) == ["t", "u"]
        np.testing.assert_array_equal(arrays["u"], np.ones(3))
        assert float(arrays["t"]) == 2.5
        assert w.case_names() == []
        io.delete_checkpoint(w, "case")
        assert io.load_checkpoint(w, "case") is None
    assert io.load_checkpoint(tmp_path / "missing.h5", "case") is None


def test_describe(tmp_path):
    final = tmp_path / "beam.h5"
    with io.ResultsWriter(final, CONFIG, "beam") as w:
        w.write_case("kfold/fold0/rho4000", full_case())
        io.save_checkpoint(w, "pending", {"u": np.zeros(2)}, {})
    text = io.describe(final, config_lines=2)
    assert "kfold/fold0/rho4000" in text
    assert "(3, 4, 3)" in text and "[m/s^2]" in text and "(12, 5)" in text
    assert "rmse_percent=0.3339" in text and "kind='reduced'" in text
    assert '| name = "beam"' in text and "steps = 6000" not in text
    assert "complete: True" in text and "checkpoints: pending" in text


def test_atomic_writes(tmp_path):
    target = tmp_path / "sub" / "report.md"
    assert io.atomic_write_text(target, "one") == target
    io.atomic_write_text(target, "two")
    io.atomic_write_bytes(tmp_path / "b.bin", b"\x00\x01")
    assert target.read_text() == "two"
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01"
    assert os.listdir(target.parent) == ["report.md"]
