"""Crashes, resume, blow-ups, determinism (issue: reliability)."""
import functools
import os
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

import jaxdem_pod  # noqa: F401
from jaxdem_pod.app import cli, io
from jaxdem_pod.app.build import build_setup
from jaxdem_pod.app.config import load_config
from jaxdem_pod.app.experiments import Context, run_experiment
from jaxdem_pod.dem import dynamics as dy
from jaxdem_pod.dem import model as md

ROOT = Path(__file__).resolve().parents[1]
BEAM = ROOT / "experiments" / "beam_vibration.toml"
SMALL = ["time.steps=400", "time.chunk=50", "run.checkpoint_every=1", "snapshots.steps=100", "rom.modes=[5]"]


def _arrays(path, case):
    with h5py.File(path, "r") as f:
        out = {}
        f[case].visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
        return out


def _cli(out, *extra):
    args = [sys.executable, "-m", "jaxdem_pod.app.cli", "run", str(BEAM), "--out", str(out), "--only", "full_undamped"]
    for s in SMALL:
        args += ["--set", s]
    return args + list(extra)


def test_sigkill_then_resume_is_bit_identical(tmp_path):
    ref_dir, run_dir = tmp_path / "ref", tmp_path / "run"
    # The three processes compile the same programs: a shared persistent cache compiles them once.
    env = dict(os.environ, PYTHONUNBUFFERED="1", JAX_COMPILATION_CACHE_DIR=str(tmp_path / "jax_cache"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    subprocess.run(_cli(ref_dir), check=True, capture_output=True, timeout=600, env=env)
    proc = subprocess.Popen(_cli(run_dir), stderr=subprocess.PIPE, env=env)
    seen = b""
    deadline = time.time() + 300
    # Kill once the progress bar of full_undamped is past 250 of 400 steps: with a checkpoint after
    # every 50-step chunk, at least one checkpoint of that case is on disk by then.
    while proc.poll() is None and time.time() < deadline:
        ready, _, _ = select.select([proc.stderr], [], [], 1.0)
        if ready:
            seen += os.read(proc.stderr.fileno(), 4096)
        if re.search(rb"full_undamped: .*?\b(2[5-9]\d|3\d\d)/400", seen):
            break
    assert proc.poll() is None, "the run finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (run_dir / "beam_vibration.h5").exists()
    assert (run_dir / "beam_vibration.h5.partial").exists()
    with h5py.File(run_dir / "beam_vibration.h5.partial", "r") as f:
        assert "full_undamped" in f["checkpoints"]
    subprocess.run(_cli(run_dir, "--resume"), check=True, capture_output=True, timeout=600, env=env)
    a, b = _arrays(ref_dir / "beam_vibration.h5", "full_undamped"), _arrays(run_dir / "beam_vibration.h5", "full_undamped")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_two_runs_are_bit_identical(tmp_path):
    cfg = load_config(BEAM, SMALL + ["time.steps=150"])
    paths = [run_experiment(cfg, tmp_path / f"r{i}", only=("full_undamped", "rom_m5"), progress=False) for i in range(2)]
    for case in ("full_undamped", "rom_m5"):
        a, b = _arrays(paths[0], case), _arrays(paths[1], case)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{case}/{k}")


def test_blow_up_stops_with_step_and_keeps_partial_file(tmp_path):
    cfg = load_config(BEAM, SMALL)
    setup = build_setup(cfg)
    # Three times the beam's time step, past leapfrog's stability limit (the P-wave check would
    # reject it as input, so it is switched off here to make the run blow up on purpose).
    model, _ = md.build_model(setup.specimen, setup.model.material, setup.model.loads, 3 * cfg.time.dt,
                              check_time_step=False)
    ctx = Context(cfg, tmp_path, None, ["full_undamped"], progress=False)
    cmap = dy.full_map(model)
    with pytest.raises(dy.SimulationBlowUp) as err:
        try:
            ctx.simulate("full_undamped", model, cmap, dy.initial_state(model, cmap), 4000, setup.recorder())
        except BaseException as e:
            ctx.abort(str(e))
            raise
    assert "blew up at step" in str(err.value) and err.value.step > 0
    assert not (tmp_path / "beam_vibration.h5").exists()
    incomplete = tmp_path / "beam_vibration.incomplete.h5"
    assert incomplete.exists()
    with h5py.File(incomplete, "r") as f:
        assert not f.attrs["complete"]
        assert f["full_undamped"]["time"].shape[0] < err.value.step + 1
        assert f["full_undamped"].attrs["incomplete"]


def test_ke_limit_catches_runaway_energy():
    z = np.zeros((3, 1, 3))
    rec = dy.Recording(steps=np.array([10, 11, 12]), time=np.zeros(3), probe_displacement=z.copy(), probe_velocity=z,
                       probe_acceleration=z, kinetic_energy=np.array([1.0, 2.0, 1e9]), group_force=z,
                       damage=np.zeros((3, 3)), bond_energy=None, fields=np.zeros((1, 3)), field_steps=np.array([10]))
    assert rec.first_bad_step(ke_limit=1e6) == 12
    assert rec.first_bad_step(ke_limit=None) is None
    rec.probe_displacement[1, 0, 0] = np.nan
    assert rec.first_bad_step(ke_limit=None) == 11


def test_results_reader_sees_incomplete_marker(tmp_path):
    path = tmp_path / "x.h5"
    with pytest.raises(RuntimeError):
        with io.ResultsWriter(path, "a = 1", "beam_vibration"):
            raise RuntimeError("boom")
    assert not path.exists() and (tmp_path / "x.incomplete.h5").exists()


def test_cli_reports_a_blow_up_in_one_line_and_exits_3(tmp_path, capsys, monkeypatch, block):
    """Ten times the beam's time step (the P-wave check, which would reject it as input, switched
    off) on the conftest block: `jaxdem-pod run` prints one line with the step, the offending
    sphere and the partial file, and exits with status 3 (documented in the help)."""
    csv = tmp_path / "block.csv"
    np.savetxt(csv, np.column_stack([block.positions, block.radii]), delimiter=",", header="x,y,z,r", comments="")
    monkeypatch.setattr(md, "build_model", functools.partial(md.build_model, check_time_step=False))
    out = tmp_path / "out"
    code = cli.main(["run", str(BEAM), "--out", str(out), "--only", "full_undamped", "--steps", "100",
                     "--set", f"specimen.packing={csv}", "--set", "supports.0.face=-0.05",
                     "--set", "load.group.face=0.05", "--set", "probe.point=[0.0, 0.0, 0.0]",
                     "--set", "time.dt=7.5e-6", "--set", "time.chunk=20"])
    captured = capsys.readouterr()
    assert code == cli.EXIT_BLOWUP == 3
    assert captured.out == "" and "Traceback" not in captured.err
    (line,) = [x for x in captured.err.splitlines() if x.startswith("jaxdem-pod")]
    m = re.fullmatch(r"jaxdem-pod: error: simulation blew up at step (\d+) \(t = \S+ s\): .*; first offending "
                     r"sphere \d+ \(axis [xyz]\); partial results in (\S+)", line)
    assert m, line
    partial = out / "beam_vibration.incomplete.h5"
    assert Path(m.group(2)) == partial and not (out / "beam_vibration.h5").exists()
    with h5py.File(partial, "r") as f:
        assert not f.attrs["complete"] and f.attrs["error"].startswith("SimulationBlowUp: simulation blew up")
        assert f["full_undamped"].attrs["incomplete"]
        assert f["full_undamped"]["time"].shape[0] <= int(m.group(1))
    assert "3    a simulation blew up" in cli.build_parser().epilog
