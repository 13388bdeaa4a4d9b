"""The command line: malformed configs and options give one error line and exit status 2."""
from __future__ import annotations

import os
import subprocess
import sys
import types
from pathlib import Path

import pytest

from jaxdem_pod.app import cli

ROOT = Path(__file__).resolve().parents[1]
BEAM = (ROOT / "experiments" / "beam_vibration.toml").read_text()
PLATE = (ROOT / "experiments" / "plate_density_sweep.toml").read_text()
UNIAX = (ROOT / "experiments" / "uniaxial_tension.toml").read_text()


def _edit(text: str, old: str, new: str) -> str:
    """Replace the first occurrence of ``old`` that starts a line (comments are left alone)."""
    lines = text.split("\n")
    for i, line in enumerate(lines):
        if line.startswith(old) or (old.startswith("within") and old in line and "group" in line):
            lines[i] = line.replace(old, new, 1)
            return "\n".join(lines)
    raise AssertionError(f"no line starts with {old!r}")


def _fake_module(monkeypatch, name: str, source: str) -> types.ModuleType:
    """Install a stand-in module (its functions' globals carry ``name``, like the real one)."""
    mod = types.ModuleType(name)
    exec(compile(source, f"<{name}>", "exec"), mod.__dict__)
    monkeypatch.setitem(sys.modules, name, mod)
    return mod


@pytest.fixture
def runner(monkeypatch):
    """A recording stand-in for jaxdem_pod.app.experiments.run_experiment."""
    mod = _fake_module(monkeypatch, "jaxdem_pod.app.experiments", """
calls = []
def run_experiment(config, out_dir, only=None, vtk=False, resume=False):
    calls.append(dict(config=config, out_dir=out_dir, only=only, vtk=vtk, resume=resume))
    if only and "bogus" in only:
        raise ValueError("--only: unknown case 'bogus'; cases of beam_vibration: full, damped, rom")
""")
    return mod


# (id, config text or None for the beam file, extra argv, text the error line must contain)
CASES = [
    ("unknown_key", _edit(BEAM, "dt = ", "dtt = "), [], "time.dtt: unknown key in [time]"),
    ("unknown_section", BEAM + "\n[solver]\ntol = 1\n", [], "solver: unknown key at top level"),
    ("wrong_type", _edit(BEAM, "density = 4800.0", 'density = "heavy"'), [], "material.density: must be a number"),
    ("bool_as_number", _edit(BEAM, "young = 2.4e10", "young = true"), [], "material.young: must be a number"),
    ("negative_density", _edit(BEAM, "density = 4800.0", "density = -4800"), [], "material.density: must be a number > 0 (got -4800)"),
    ("dt_zero", _edit(BEAM, "dt = 7.545e-7", "dt = 0.0"), [], "time.dt: must be a number > 0"),
    ("dt_negative", _edit(BEAM, "dt = 7.545e-7", "dt = -1e-7"), [], "time.dt: must be a number > 0"),
    ("dt_nan", _edit(BEAM, "dt = 7.545e-7", "dt = nan"), [], "time.dt: must be a number > 0 (got nan)"),
    ("frequency_inf", _edit(BEAM, "frequency = 2500.0", "frequency = inf"), [], "load.frequency:"),
    ("steps_zero", _edit(BEAM, "steps = 6000", "steps = 0"), [], "time.steps: must be an integer >= 1"),
    ("steps_float", _edit(BEAM, "steps = 6000", "steps = 1.5"), [], "time.steps: must be an integer >= 1 (got 1.5)"),
    ("missing_packing", _edit(BEAM, 'packing = "beam"', 'packing = "no_such.csv"'), [], "specimen.packing: file not found"),
    ("malformed_toml", _edit(BEAM, "steps = 6000", "steps = = 6000"), [], "invalid TOML"),
    ("bad_experiment", _edit(BEAM, 'experiment = "beam_vibration"', 'experiment = "beam"'), [], "experiment: must be one of beam_vibration"),
    ("missing_experiment", _edit(BEAM, 'experiment = "beam_vibration"', ""), [], "experiment: required key missing"),
    ("bad_load_kind", _edit(BEAM, 'kind = "sine"', 'kind = "ramp"'), [], "load.kind: must be one of sine, velocity"),
    ("direction_len2", _edit(BEAM, "direction = [0.0, 0.0, 1.0]", "direction = [0.0, 1.0]"), [], "load.direction: must be a list of 3"),
    ("direction_zero", _edit(BEAM, "direction = [0.0, 0.0, 1.0]", "direction = [0, 0, 0]"), [], "load.direction:"),
    ("negative_amplitude", _edit(BEAM, "amplitude = 8e-5", "amplitude = -8e-5"), [], "load.amplitude: must be a number > 0"),
    ("velocity_with_sine", _edit(BEAM, 'kind = "sine"', 'kind = "sine"\nvelocity = [0, 1, 0]'), [], "load.velocity: not allowed when load.kind = 'sine'"),
    ("damping_1.5", _edit(BEAM, "snapshot = 0.3", "snapshot = 1.5"), [], "damping.snapshot: must be a number in [0, 1)"),
    ("friction_angle_range", _edit(BEAM, "friction_angle = 0.6747409422235527", "friction_angle = 2.0"), [], "material.friction_angle: must be a number in (0, pi/2)"),
    ("dam_law_2", _edit(BEAM, "dam_law = 1", "dam_law = 2"), [], "material.dam_law: must be 0 or 1"),
    ("int_radius_small", _edit(BEAM, "int_radius = 1.5", "int_radius = 0.5"), [], "material.int_radius: must be a number >= 1"),
    ("group_missing_axis", _edit(BEAM, 'axis = "y"                                   # normal', "# normal"), [], "supports.0.axis: required key missing"),
    ("group_bad_range", _edit(BEAM, "within = 0.007 }", "within = 0.007, x_range = [1, 0] }"), [], "load.group.x_range:"),
    ("probe_string", _edit(BEAM, "point = [0.0106, 0.0087, 0.0129]", 'point = "P"'), [], "probe.point: must be a list of 3"),
    ("modes_not_increasing", _edit(BEAM, "modes = [5, 10, 20, 50, 100]", "modes = [5, 20, 10]"), [], "rom.modes: must be a non-empty list of strictly increasing"),
    ("other_experiment_section", BEAM + "\n[sweep]\nmodes = 23\n", [], "sweep: section not allowed for experiment 'beam_vibration'"),
    ("load_in_uniaxial", UNIAX + '\n[load]\nkind = "sine"\n', [], "load: section not allowed for experiment 'uniaxial'"),
    ("empty_train_densities", _edit(PLATE, "train_densities = [3600.0, 4000.0, 4400.0, 4800.0, 5200.0]", "train_densities = []"), [], "sweep.train_densities: must be a non-empty list"),
    ("cycle_shorter_than_snapshots", _edit(UNIAX, "cycle_steps = [1100, 550, 330]", "cycle_steps = [1100, 50]"), [], "adaptive.cycle_steps: each must be an integer > adaptive.n_snapshots"),
    ("unknown_set_key", None, ["--set", "material.densty=4400"], "material.densty: unknown key in [material]"),
    ("unknown_set_section", None, ["--set", "solver.tol=1"], "solver: unknown key at top level"),
    ("bad_set_value_type", None, ["--set", "time.steps=many"], "time.steps: must be an integer >= 1 (got 'many')"),
    ("set_without_equals", None, ["--set", "time.steps"], "expected key=value"),
    ("ambiguous_set_key", None, ["--set", "modes=3"], "modes: ambiguous key"),
    ("steps_option_zero", None, ["--steps", "0"], "time.steps: must be an integer >= 1 (got 0)"),
    ("steps_option_text", None, ["--steps", "ten"], "time.steps: must be an integer >= 1 (got 'ten')"),
    ("only_empty", None, ["--only", ","], "argument --only"),
    ("unknown_option", None, ["--bogus"], "unrecognized arguments: --bogus"),
]


@pytest.mark.parametrize("text, extra, needle", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_malformed_config_exits_2_with_one_line(tmp_path, capsys, runner, text, extra, needle):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(BEAM if text is None else text)
    code = cli.main(["run", str(cfg), "--out", str(tmp_path / "out"), *extra])
    out, err = capsys.readouterr()
    assert code == 2
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("jaxdem-pod: error: ")
    assert needle in lines[0]
    assert "Traceback" not in err and out == ""
    assert runner.calls == []


def test_missing_config_file(tmp_path, capsys, runner):
    assert cli.main(["run", str(tmp_path / "nope.toml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "config file not found" in err and "nope.toml" in err


def test_run_calls_the_runner(tmp_path, capsys, runner):
    cfg = tmp_path / "beam.toml"
    cfg.write_text(BEAM)
    code = cli.main(["run", str(cfg), "--out", str(tmp_path / "o"), "--only", "full,rom",
                     "--only", "damped", "--set", "material.density=4400", "--set", "time.steps=50",
                     "--steps", "20", "--vtk", "--resume"])
    assert code == 0, capsys.readouterr().err
    (call,) = runner.calls
    assert call["out_dir"] == tmp_path / "o" and isinstance(call["out_dir"], Path)
    assert call["only"] == ("full", "rom", "damped")
    assert call["vtk"] is True and call["resume"] is True
    c = call["config"]
    assert c.time.steps == 20 and c.material.density == 4400.0 and c.output.vtk is True
    assert c.name == "beam_vibration"   # written in the file (the stem is only the default)


def test_run_defaults(tmp_path, monkeypatch, runner):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["run", str(ROOT / "experiments" / "beam_vibration.toml")]) == 0
    (call,) = runner.calls
    assert call["only"] is None and call["vtk"] is False and call["resume"] is False
    assert call["out_dir"] == Path("./results")


def test_unknown_only_case_from_the_runner_exits_2(tmp_path, capsys, runner):
    code = cli.main(["run", str(ROOT / "experiments" / "beam_vibration.toml"),
                     "--out", str(tmp_path), "--only", "bogus"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert err.startswith("jaxdem-pod: error: --only: unknown case 'bogus'")


def test_engine_bugs_propagate(tmp_path, monkeypatch):
    # a ValueError raised inside a library (not by jaxdem_pod's own checks) is a bug: traceback
    lib = _fake_module(monkeypatch, "some_numeric_library",
                       "def solve():\n    raise ValueError('shapes (3,) and (4,) not aligned')\n")
    _fake_module(monkeypatch, "jaxdem_pod.app.experiments",
                 "import some_numeric_library\n"
                 "def run_experiment(config, out_dir, only=None, vtk=False, resume=False):\n"
                 "    some_numeric_library.solve()\n")
    assert lib
    with pytest.raises(ValueError, match="not aligned"):
        cli.main(["run", str(ROOT / "experiments" / "beam_vibration.toml"), "--out", str(tmp_path)])
    _fake_module(monkeypatch, "jaxdem_pod.app.experiments",
                 "def run_experiment(config, out_dir, only=None, vtk=False, resume=False):\n"
                 "    raise RuntimeError('boom')\n")
    with pytest.raises(RuntimeError, match="boom"):
        cli.main(["run", str(ROOT / "experiments" / "beam_vibration.toml"), "--out", str(tmp_path)])


def test_keyboard_interrupt_exits_130(tmp_path, capsys, monkeypatch):
    _fake_module(monkeypatch, "jaxdem_pod.app.experiments",
                 "def run_experiment(config, out_dir, only=None, vtk=False, resume=False):\n"
                 "    raise KeyboardInterrupt\n")
    code = cli.main(["run", str(ROOT / "experiments" / "beam_vibration.toml"), "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 130 and err.count("\n") == 1 and "interrupted" in err


def test_calibrate_command(tmp_path, capsys, runner):
    code = cli.main(["calibrate", str(ROOT / "experiments" / "calibrate_beam.toml"),
                     "--out", str(tmp_path), "--steps", "30", "--set", "calibrate.optimizer=adam", "--resume"])
    assert code == 0, capsys.readouterr().err
    (call,) = runner.calls
    config = call["config"]
    assert call["out_dir"] == tmp_path and config.time.steps == 30 and config.calibrate.optimizer == "adam"
    assert call["resume"] is True and call["only"] is None
    # the calibration has its own command
    code = cli.main(["run", str(ROOT / "experiments" / "calibrate_beam.toml"), "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "is run by 'jaxdem-pod calibrate'" in err
    assert len(runner.calls) == 1
    # a config of another experiment is an input error
    code = cli.main(["calibrate", str(ROOT / "experiments" / "beam_vibration.toml")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "experiment:" in err
    code = cli.main(["calibrate", str(ROOT / "experiments" / "calibrate_beam.toml"),
                     "--set", "calibrate.optimizer=sgd"])
    err = capsys.readouterr().err
    assert code == 2 and "calibrate.optimizer: must be one of lbfgs, adam (got 'sgd')" in err


def test_info(tmp_path, capsys, monkeypatch):
    code = cli.main(["info", str(tmp_path / "missing.h5")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "no such file" in err
    _fake_module(monkeypatch, "jaxdem_pod.app.io",
                 "def describe(path):\n"
                 "    if path.suffix != '.h5':\n"
                 "        raise OSError('not an HDF5 file')\n"
                 "    return f'results file {path.name}'\n")
    f = tmp_path / "r.h5"
    f.write_bytes(b"")
    assert cli.main(["info", str(f)]) == 0
    assert capsys.readouterr().out.strip() == "results file r.h5"
    g = tmp_path / "r.txt"
    g.write_text("x")
    assert cli.main(["info", str(g)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot read results file" in err


def test_help_and_version(capsys):
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("jaxdem-pod ")
    assert cli.main(["run", "--help"]) == 0
    text = capsys.readouterr().out
    for opt in ("--out", "--only", "--set", "--steps", "--vtk", "--resume", "default: ./results"):
        assert opt in text
    assert cli.main(["calibrate", "--help"]) == 0
    text = capsys.readouterr().out
    for opt in ("--out", "--set", "--steps"):
        assert opt in text
    assert cli.main(["info", "--help"]) == 0
    assert cli.main(["--help"]) == 0
    assert "calibrate" in capsys.readouterr().out
    assert cli.main([]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_subprocess_bad_config(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(_edit(BEAM, "density = 4800.0", "density = -4800"))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-m", "jaxdem_pod.app.cli", "run", "bad.toml"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0] == "jaxdem-pod: error: material.density: must be a number > 0 (got -4800)"
    assert "Traceback" not in proc.stderr and proc.stdout == ""
