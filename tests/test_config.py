"""Typed experiment configs: the shipped files, the paper's numbers, overrides, the TOML writer,
and a fuzz test that the loader never fails with anything but ConfigError."""
from __future__ import annotations

import copy
import dataclasses
import math
import re
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxdem_pod.app import config as C
from jaxdem_pod.app.config import (ConfigError, ExperimentConfig, default_config, dumps_toml,
                                   load_config, parse_config)

ROOT = Path(__file__).resolve().parents[1]
EXP_DIR = ROOT / "experiments"
DOCS = ROOT / "docs" / "configs.md"
FILES = {
    "beam_vibration": dict(experiment="beam_vibration"),
    "plate_density_sweep": dict(experiment="plate_density_sweep"),
    "beam_vibration_elastic": dict(experiment="beam_vibration"),
    "plate_density_sweep_elastic": dict(experiment="plate_density_sweep"),
    "uniaxial_tension": dict(experiment="uniaxial", uniaxial_mode="tension"),
    "uniaxial_compression": dict(experiment="uniaxial", uniaxial_mode="compression"),
    "uniaxial_tension_rotations": dict(experiment="uniaxial", uniaxial_mode="tension"),
    "uniaxial_compression_rotations": dict(experiment="uniaxial", uniaxial_mode="compression"),
    "calibrate_beam": dict(experiment="calibrate"),
}


def _experiments_md() -> str | None:
    for p in (ROOT / "shared" / "reference" / "experiments.md",
              ROOT.parent / "shared" / "reference" / "experiments.md",
              Path("/work/shared/reference/experiments.md")):
        if p.is_file():
            return p.read_text()
    return None


# ------------------------------------------------------------------------------ shipped files

def test_every_experiment_file_is_known():
    assert sorted(p.stem for p in EXP_DIR.glob("*.toml")) == sorted(FILES)


@pytest.mark.parametrize("stem", sorted(FILES))
def test_file_loads_to_exact_defaults(stem):
    cfg = load_config(EXP_DIR / f"{stem}.toml")
    assert isinstance(cfg, ExperimentConfig)
    assert cfg == default_config(name=stem, **FILES[stem])
    assert cfg.name == stem
    assert cfg.specimen.path.is_file()
    hash(cfg)   # frozen and hashable (usable as a static jit argument)


@pytest.mark.parametrize("stem", sorted(FILES))
def test_file_writes_every_key_with_a_comment(stem):
    text = (EXP_DIR / f"{stem}.toml").read_text()
    doc = tomllib.loads(text)
    cfg = load_config(EXP_DIR / f"{stem}.toml")
    assert doc == tomllib.loads(cfg.toml_text)     # every resolved key is spelled out
    for line in text.splitlines():
        if "=" in line and not line.lstrip().startswith("#") and not line.startswith("["):
            assert "#" in line, f"{stem}: no comment on {line!r}"


@pytest.mark.parametrize("stem", sorted(FILES))
def test_toml_text_round_trip(stem):
    cfg = load_config(EXP_DIR / f"{stem}.toml")
    again = parse_config(cfg.toml_text)
    assert again == cfg
    assert again.toml_text == cfg.toml_text
    over = load_config(EXP_DIR / f"{stem}.toml", ["time.steps=17", "material.density=4400"])
    assert parse_config(over.toml_text) == over
    assert over.time.steps == 17 and over.material.density == 4400.0


def test_dataclass_defaults_are_the_beam():
    beam = default_config("beam_vibration")
    assert beam.material == C.MaterialConfig()
    assert beam.time == C.TimeConfig()
    assert beam.load == C.LoadConfig()
    assert beam.rom == C.RomConfig()
    assert beam.snapshots == C.SnapshotsConfig()
    # Hyper-reduction is on by default (issue 17): the hrom case runs beside the plain reduced ones.
    assert beam.hyper_reduction == C.HyperReductionConfig(tolerance=1e-4, modes=10)
    assert beam.sweep is None and beam.uniaxial is None and beam.calibrate is None


# ------------------------------------------------------------------------- experiments.md values

def test_defaults_match_experiments_md_numbers():
    beam = default_config("beam_vibration")
    plate = default_config("plate_density_sweep")
    ten = default_config("uniaxial", uniaxial_mode="tension")
    com = default_config("uniaxial", uniaxial_mode="compression")
    cal = default_config("calibrate")
    m = beam.material
    # Table 1
    assert (m.density, m.young, m.poisson, m.sigma_t) == (4800.0, 24e9, 0.2, 3.5e6)
    assert m.friction_angle == math.atan(0.8)
    assert (m.eps_crack_onset, m.rel_ductility, m.int_radius) == (1e-4, 30.0, 1.5)
    assert beam.damping.snapshot == 0.3 and beam.damping.run == 0.0
    # Application 1
    assert beam.supports == (C.GroupConfig("y", -0.2, 7e-3),)
    assert beam.load.group == C.GroupConfig("y", 0.2, 7e-3)
    assert beam.load.kind == "sine" and beam.load.direction == (0.0, 0.0, 1.0)
    assert (beam.load.amplitude, beam.load.frequency) == (8.0e-5, 2.5e3)
    assert (beam.time.dt, beam.time.steps) == (7.545e-7, 6000)
    assert math.isclose(beam.time.dt * beam.time.steps, 4.527e-3, rel_tol=1e-3)
    assert beam.probe.point == (0.0106, 0.0087, 0.0129)
    assert beam.snapshots.steps == 1000
    assert beam.rom.modes == (5, 10, 20, 50, 100)
    assert beam.specimen.packing == "beam"
    # Application 2
    assert plate.specimen.packing == "plate"
    assert {(g.axis, g.face, g.within) for g in plate.supports} == {
        ("x", -0.1, 7e-3), ("x", 0.1, 7e-3), ("y", -0.06, 7e-3)}
    assert plate.load.group == C.GroupConfig("y", 0.06, 7e-3, x_range=(-0.02, 0.02))
    assert (plate.load.amplitude, plate.load.frequency) == (1.0e-5, 1.5e3)
    assert (plate.time.dt, plate.time.steps) == (6.524e-7, 6000)
    assert plate.probe.point == (-0.0317, -0.0463, -0.0089)
    assert plate.sweep.train_densities == (3600.0, 4000.0, 4400.0, 4800.0, 5200.0)
    assert plate.sweep.predict_densities == (3680.0, 3910.0, 4200.0, 4670.0, 5050.0)
    assert plate.sweep.snapshots_per_density == 1000 and plate.sweep.modes == 23
    assert plate.sweep.kfold is True and plate.rom.modes == (23,)
    # Application 3
    assert (ten.uniaxial.strain_rate, ten.time.steps, ten.time.dt) == (0.15, 3300, 7.545e-7)
    assert (com.uniaxial.strain_rate, com.time.steps, com.time.dt) == (0.5, 3500, 7.545e-7)
    for u in (ten, com):
        assert (u.uniaxial.length, u.uniaxial.radius) == (0.4, 0.02241)
        assert u.supports == (C.GroupConfig("y", -0.2, 7e-3),)
        assert u.load.kind == "velocity" and u.load.group == C.GroupConfig("y", 0.2, 7e-3)
        assert u.adaptive.n_snapshots == 100 and u.adaptive.fixed_snapshot_steps == 1000
        assert u.adaptive.fixed_modes == (10, 20, 50)
        assert u.damping.run == 0.0
    assert ten.load.velocity == (0.0, 0.15 * 0.4, 0.0)
    assert com.load.velocity == (0.0, -0.5 * 0.4, 0.0)
    assert ten.adaptive.modes == 20 and com.adaptive.modes == 32
    # T_cycle = cycle_steps * dt (paper: 8.30e-4, 4.15e-4, 2.49e-4 s; 5.28e-4, 3.78e-4, 2.64e-4 s)
    for u, tc, updates in ((ten, (8.30e-4, 4.15e-4, 2.49e-4), (3, 6, 10)),
                           (com, (5.28e-4, 3.78e-4, 2.64e-4), (5, 7, 10))):
        for n, t, k in zip(u.adaptive.cycle_steps, tc, updates):
            assert math.isclose(n * u.time.dt, t, rel_tol=5e-3)
            assert u.time.steps // n == k
    # calibration on the beam's setup
    for sec in ("specimen", "material", "supports", "load", "time", "probe", "damping",
                "snapshots"):
        assert getattr(cal, sec) == getattr(beam, sec)
    assert cal.calibrate.true_value_map == {"density": 4370.0, "young": 2.61e10}


def _num(s: str) -> float:
    return float(s)


def test_defaults_match_experiments_md_text():
    md = _experiments_md()
    if md is None:
        pytest.skip("shared/reference/experiments.md not available")
    beam = default_config("beam_vibration")
    plate = default_config("plate_density_sweep")
    ten = default_config("uniaxial", uniaxial_mode="tension")
    com = default_config("uniaxial", uniaxial_mode="compression")

    def row(name):
        return re.search(rf"\| {re.escape(name)}[^|]*\| ([^|]+)\|", md).group(1).split()[0]

    m = beam.material
    assert _num(row("density rho")) == m.density
    assert _num(row("Young's modulus E")) == m.young
    assert _num(row("Poisson ratio")) == m.poisson
    assert _num(row("initial cohesion")) == m.sigma_t
    assert row("friction angle") == "atan(0.8)" and m.friction_angle == math.atan(0.8)
    assert _num(row("crack onset strain")) == m.eps_crack_onset
    assert _num(row("relative ductility")) == m.rel_ductility
    assert _num(row("bond detection factor").rstrip(":")) == m.int_radius
    assert f"lambda = {beam.damping.snapshot}" in md

    times = re.findall(r"dt = ([0-9.e-]+) s, (\d+) steps", md)
    assert [(float(a), int(b)) for a, b in times] == [
        (beam.time.dt, beam.time.steps), (plate.time.dt, plate.time.steps),
        (ten.time.dt, ten.time.steps)]
    assert f"strain rate 0.5 1/s, {com.time.steps} steps" in md
    assert f"strain rate {ten.uniaxial.strain_rate} 1/s" in md
    amps = re.findall(r"A = ([0-9.e-]+) m, f = ([0-9.e-]+) Hz", md)
    assert [(float(a), float(f)) for a, f in amps] == [
        (beam.load.amplitude, beam.load.frequency), (plate.load.amplitude, plate.load.frequency)]
    probes = re.findall(r"nearest \(([-0-9., ]+)\)", md)
    assert [tuple(float(x) for x in p.split(",")) for p in probes] == [
        beam.probe.point, plate.probe.point]
    dens = re.search(r"Training densities ([0-9, ]+) kg", md).group(1)
    assert tuple(float(x) for x in dens.split(",")) == plate.sweep.train_densities
    pred = re.search(r"unseen densities ([0-9, ]+);", md).group(1)
    assert tuple(float(x) for x in pred.split(",")) == plate.sweep.predict_densities
    assert f"basis of {plate.sweep.modes} modes" in md
    assert f"{plate.sweep.snapshots_per_density} snapshots each" in md
    assert "for 5, 10, 20, 50, 100 modes" in md and beam.rom.modes == (5, 10, 20, 50, 100)
    assert f"first {beam.snapshots.steps} steps" in md
    assert f"radius {ten.uniaxial.radius} m" in md and "L = 0.4 m" in md
    assert f"|x| <= {plate.load.group.x_range[1]} m" in md
    assert "within 7e-3 m" in md and all(g.within == 7e-3 for g in beam.supports + plate.supports)
    assert f"N_s = {ten.adaptive.n_snapshots}" in md
    assert f"{ten.adaptive.modes} modes" in md and f"{com.adaptive.modes} modes" in md


# ------------------------------------------------------------------------------------ overrides

def _beam_text() -> str:
    return (EXP_DIR / "beam_vibration.toml").read_text()


def test_dotted_overrides():
    cfg = load_config(EXP_DIR / "beam_vibration.toml",
                      ["material.density=4400", "time.steps=100", "rom.modes=[5,10]",
                       "load.group.within=8e-3", "supports.0.face=-0.19", "output.vtk=true",
                       "name=quick"])
    assert cfg.material.density == 4400.0 and isinstance(cfg.material.density, float)
    assert cfg.time.steps == 100 and cfg.rom.modes == (5, 10)
    assert cfg.load.group.within == 8e-3 and cfg.supports[0].face == -0.19
    assert cfg.output.vtk is True and cfg.name == "quick"
    assert 'density = 4400.0' in cfg.toml_text and "steps = 100" in cfg.toml_text


def test_overrides_into_defaults_not_written_in_the_file():
    cfg = parse_config('experiment = "beam_vibration"\n',
                       overrides=["load.group.face=0.19", "supports.0.within=0.006",
                                  "hyper_reduction.modes=4"])
    assert cfg.load.group == C.GroupConfig("y", 0.19, 7e-3)
    assert cfg.supports == (C.GroupConfig("y", -0.2, 6e-3),)
    assert cfg.hyper_reduction == C.HyperReductionConfig(modes=4)


def test_bare_unique_override():
    cfg = load_config(EXP_DIR / "beam_vibration.toml", ["density=4400", "dt=5e-7"])
    assert cfg.material.density == 4400.0 and cfg.time.dt == 5e-7
    cfg = load_config(EXP_DIR / "uniaxial_tension.toml", ["within=0.008"])   # no load: unique
    assert cfg.supports[0].within == 0.008


@pytest.mark.parametrize("key, stem", [("modes", "beam_vibration"), ("steps", "beam_vibration"),
                                       ("face", "plate_density_sweep"),
                                       ("density", "calibrate_beam")])
def test_ambiguous_bare_override(key, stem):
    with pytest.raises(ConfigError, match=rf"^{key}: ambiguous key"):
        load_config(EXP_DIR / f"{stem}.toml", [f"{key}=3"])


@pytest.mark.parametrize("ov, msg", [
    ("material.densty=1", r"^material\.densty: unknown key in \[material\]"),
    ("densty=1", r"^densty: unknown key"),
    ("foo.bar=1", r"^foo: unknown key at top level"),
    ("sweep.modes=3", r"^sweep: section not allowed for experiment 'beam_vibration'"),
    ("supports.5.face=0", r"^supports\.5\.face: unknown key"),
    ("load.group.wide=1", r"^load\.group\.wide: unknown key"),
    ("time.steps.x=1", r"^time\.steps\.x: unknown key"),
    ("material.density", r"expected key=value"),
    ("material.density=abc", r"^material\.density: must be a number > 0 \(got 'abc'\)$"),
    ("time.steps=1.5", r"^time\.steps: must be an integer >= 1 \(got 1\.5\)$"),
])
def test_bad_overrides(ov, msg):
    with pytest.raises(ConfigError, match=msg):
        load_config(EXP_DIR / "beam_vibration.toml", [ov])


def test_override_experiment_switches_schema():
    cfg = parse_config('experiment = "beam_vibration"\n', overrides=["experiment=uniaxial",
                                                                     "uniaxial.mode=compression"])
    assert cfg.experiment == "uniaxial" and cfg.time.steps == 3500 and cfg.adaptive.modes == 32


# ------------------------------------------------------------------------ messages and checks

@pytest.mark.parametrize("edit, message", [
    (("density = 4800.0", "density = -4800"), "material.density: must be a number > 0 (got -4800)"),
    (("dt = 7.545e-7", "dtt = 7.545e-7"), "time.dtt: unknown key in [time]; allowed: chunk, dt, steps"),
    (('experiment = "beam_vibration"', 'experiment = "foo"'),
     "experiment: must be one of beam_vibration, plate_density_sweep, uniaxial, calibrate (got 'foo')"),
    (("young = 2.4e10", "young = true"), "material.young: must be a number > 0 (got true)"),
    (("steps = 6000", "steps = nan"), "time.steps: must be an integer >= 1 (got nan)"),
    (("dt = 7.545e-7", "dt = inf"), "time.dt: must be a number > 0 (got inf)"),
    (("point = [0.0106, 0.0087, 0.0129]", "point = [0.0106, 0.0087]"),
     "probe.point: must be a list of 3 finite numbers (got [0.0106, 0.0087])"),
    (("snapshot = 0.3", "snapshot = 1.0"), "damping.snapshot: must be a number in [0, 1) (got 1.0)"),
])
def test_exact_messages(edit, message):
    text = _beam_text()
    assert edit[0] in text
    with pytest.raises(ConfigError) as e:
        parse_config(text.replace(edit[0], edit[1], 1), EXP_DIR)
    assert str(e.value) == message


def test_ints_accepted_as_floats_and_direction_normalised():
    cfg = parse_config(_beam_text().replace("density = 4800.0", "density = 4800")
                       .replace("direction = [0.0, 0.0, 1.0]", "direction = [0, 0, 2]"), EXP_DIR)
    assert cfg.material.density == 4800.0 and type(cfg.material.density) is float
    assert cfg.load.direction == (0.0, 0.0, 1.0)
    cfg = parse_config('experiment = "beam_vibration"\n[load]\ndirection = [1, 1, 0]\n')
    assert math.isclose(math.hypot(*cfg.load.direction), 1.0) and parse_config(cfg.toml_text) == cfg


def test_load_kind_velocity():
    cfg = parse_config('experiment = "beam_vibration"\n[load]\nkind = "velocity"\n')
    assert cfg.load.velocity == (0.0, 0.06, 0.0) and cfg.load.amplitude is None
    assert parse_config(cfg.toml_text) == cfg
    with pytest.raises(ConfigError, match=r"^load\.amplitude: not allowed when load\.kind = 'velocity'"):
        parse_config('experiment = "beam_vibration"\n[load]\nkind = "velocity"\namplitude = 1e-5\n')


def test_sections_of_other_experiments_rejected():
    with pytest.raises(ConfigError, match=r"^load: section not allowed for experiment 'uniaxial'"):
        parse_config('experiment = "uniaxial"\n[load]\nkind = "sine"\n')
    with pytest.raises(ConfigError, match=r"^rom: section not allowed for experiment 'calibrate'"):
        parse_config('experiment = "calibrate"\n[rom]\n')
    with pytest.raises(ConfigError, match=r"^bogus: unknown key at top level"):
        parse_config('experiment = "calibrate"\n[bogus]\n')


def test_missing_experiment():
    with pytest.raises(ConfigError, match=r"^experiment: required key missing"):
        parse_config("[time]\ndt = 1e-7\n")


def test_packing_paths(tmp_path):
    (tmp_path / "sub").mkdir()
    csv = tmp_path / "sub" / "mine.csv"
    csv.write_text("x,y,z,r\n0,0,0,0.0035\n")
    f = tmp_path / "exp.toml"
    f.write_text('experiment = "beam_vibration"\n[specimen]\npacking = "sub/mine.csv"\n')
    cfg = load_config(f)
    assert cfg.name == "exp" and cfg.specimen.path == csv.resolve()
    assert parse_config(cfg.toml_text, "/") == cfg          # stored as an absolute path
    f.write_text('experiment = "beam_vibration"\n[specimen]\npacking = "nope.csv"\n')
    with pytest.raises(ConfigError, match=r"^specimen\.packing: file not found"):
        load_config(f)
    assert default_config("plate_density_sweep").specimen.path.name == "plate.csv"


def test_cross_checks():
    with pytest.raises(ConfigError, match=r"^adaptive\.cycle_steps: each must be"):
        parse_config('experiment = "uniaxial"\n[adaptive]\ncycle_steps = [1100, 50]\n')
    with pytest.raises(ConfigError, match=r"^sweep\.train_densities: k-fold"):
        parse_config('experiment = "plate_density_sweep"\n[sweep]\ntrain_densities = [4000]\n')
    with pytest.raises(ConfigError, match=r"^rom\.modes: at most the number of snapshots"):
        parse_config('experiment = "beam_vibration"\n[snapshots]\nsteps = 50\n')
    with pytest.raises(ConfigError, match=r"^material\.rel_ductility: must be a number > 1 when"):
        parse_config('experiment = "beam_vibration"\n[material]\ndam_law = 0\nrel_ductility = 0.5\n')
    with pytest.raises(ConfigError, match=r"^calibrate\.true_values\.poisson: required key missing"):
        parse_config('experiment = "calibrate"\n[calibrate]\nparameters = ["poisson"]\n')
    cfg = parse_config('experiment = "calibrate"\n[calibrate]\nparameters = ["young"]\n')
    assert cfg.calibrate.true_values == (2.61e10,)


def test_unreadable_files(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("experiment = \n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(bad)
    bad.write_bytes(b"experiment = \"\xff\"\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(bad)


def test_writer_handles_general_toml():
    doc = {"a": 1, "b": "q\"\\\n\x7f\u00e9", "c": [1, 2.5, [True, {}]], "t": {"x y": {"k": -0.0}},
           "arr": [{"p": 1}, {"p": 2}], "n": float("inf"), "e": []}
    assert tomllib.loads(dumps_toml(doc)) == doc


def test_docs_list_every_key():
    text = DOCS.read_text()
    for sec, rows in C.field_docs().items():
        for key, *_ in rows:
            assert re.search(rf"\|\s*`{re.escape(key)}`\s*\|", text), f"docs: {sec}.{key} missing"
    for sec in C.SECTIONS:
        assert f"[{sec}]" in text or f"[[{sec}]]" in text, sec


# ----------------------------------------------------------------------------------------- fuzz

_BASES = [default_config(**kw).to_dict() for kw in FILES.values()]
_scalars = st.one_of(
    st.integers(-(2 ** 70), 2 ** 70), st.integers(-3, 10),
    st.floats(allow_nan=True, allow_infinity=True), st.just(float("nan")),
    st.booleans(), st.text(max_size=6), st.sampled_from(["x", "y", "sine", "velocity", "beam",
                                                         "plate", "tension", "lbfgs", "density"]),
)
_values = st.recursive(_scalars, lambda c: st.one_of(
    st.lists(c, max_size=4), st.dictionaries(st.text(min_size=1, max_size=5), c, max_size=3)),
    max_leaves=6)
_KNOWN_KEYS = sorted({k for rows in C.field_docs().values() for k, *_ in rows}
                     | set(C.SECTIONS))


def _perturbed(v):
    """Values near a valid one: scaled numbers, shifted ints, shortened lists, flipped bools."""
    if isinstance(v, bool):
        return st.sampled_from([not v, 1, "true"])
    if isinstance(v, int):
        return st.one_of(st.integers(-2, 2).map(lambda d: v + d), st.just(float(v)))
    if isinstance(v, float):
        return st.one_of(st.floats(-0.5, 2.5).map(lambda f: v * f), st.just(-v), st.just(0.0),
                         st.integers(-5, 5))
    if isinstance(v, list) and v:
        return st.one_of(st.lists(st.sampled_from(v), max_size=len(v) + 1),
                         st.just(v[::-1]), st.just(v[:-1]))
    return _values


def _paths(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield prefix + (i,)
            yield from _paths(v, prefix + (i,))


def _container(doc, path):
    node = doc
    for p in path[:-1]:
        node = node[p]
    return node


def _check(text, overrides=()):
    try:
        cfg = parse_config(text, EXP_DIR, overrides)
    except ConfigError as e:
        assert "\n" not in str(e) and str(e)
        return
    assert isinstance(cfg, ExperimentConfig)
    hash(cfg)
    assert parse_config(cfg.toml_text) == cfg


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_fuzz_mutated_configs_raise_only_config_error(data):
    doc = copy.deepcopy(data.draw(st.sampled_from(_BASES)))
    for _ in range(data.draw(st.integers(1, 4))):
        paths = list(_paths(doc))[::-1]   # hypothesis favours index 0: make that a leaf
        op = data.draw(st.sampled_from(["set", "perturb", "perturb", "delete", "nan", "add",
                                         "add_known"]))
        if op in ("add", "add_known"):
            tables = [()] + [p for p in paths if isinstance(_container(doc, p)[p[-1]], dict)]
            where = data.draw(st.sampled_from(tables))
            node = doc if where == () else _container(doc, where)[where[-1]]
            key = data.draw(st.sampled_from(_KNOWN_KEYS) if op == "add_known"
                            else st.text(min_size=1, max_size=8))
            node[key] = data.draw(_values)
            continue
        if not paths:
            break
        path = paths[data.draw(st.integers(0, len(paths) - 1))]
        parent = _container(doc, path)
        if op == "perturb":
            parent[path[-1]] = data.draw(_perturbed(parent[path[-1]]))
        elif op == "delete":
            del parent[path[-1]]
        elif op == "nan":
            parent[path[-1]] = float("nan")
        else:
            parent[path[-1]] = data.draw(_values)
    _check(dumps_toml(doc))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(sorted(FILES)), st.lists(st.tuples(
    st.one_of(st.sampled_from(_KNOWN_KEYS), st.text(max_size=10),
              st.builds(lambda a, b: f"{a}.{b}", st.sampled_from(C.SECTIONS + ("load.group", "supports.0", "calibrate.true_values")),
                        st.sampled_from(_KNOWN_KEYS))),
    st.one_of(st.text(max_size=12), st.integers().map(str), st.floats().map(repr),
              st.sampled_from(["[5, 10]", "[]", "true", "{}", "nan", "-1", "[1, 2, 3]", "'x'"]))),
    max_size=3))
def test_fuzz_overrides_raise_only_config_error(stem, pairs):
    text = (EXP_DIR / f"{stem}.toml").read_text()
    _check(text, [f"{k}={v}" for k, v in pairs])


# ------------------------------------------------------------------------- generated files

def test_generated_docs_and_experiment_files_match_the_schema():
    """docs/configs.md and experiments/*.toml are what the schema generates (regenerate with
    `python -m jaxdem_pod.app.schema --write`)."""
    files = C.generated_files(ROOT)
    assert set(files) == {DOCS} | {EXP_DIR / f"{stem}.toml" for stem in FILES}
    for path, text in files.items():
        assert path.read_text() == text, f"{path.relative_to(ROOT)} differs from the schema; regenerate it"


def test_docs_table_rows_are_the_declared_keys():
    """Every row of a key table in docs/configs.md is a declared key with its unit and doc."""
    text = DOCS.read_text()
    for sec, rows in C.field_docs().items():
        for key, allowed, unit, meaning in rows:
            assert f"| `{key}` | {allowed} | {unit} |" in text and f"| {meaning} |" in text, (sec, key)


def test_material_defaults_are_the_engines():
    from jaxdem_pod.dem import cpm
    m, law = C.MaterialConfig(), cpm.LawOptions()
    for f in dataclasses.fields(cpm.CpmMaterial):
        if hasattr(m, f.name):
            assert getattr(m, f.name) == f.default, f.name
    assert (m.eps_soft, m.rel_kn_soft) == (law.eps_soft, law.rel_kn_soft)


def test_key_types_and_sections_follow_their_protocols():
    from jaxdem_pod.app.schema import ArrayOf, KeyType, Section
    for exp in C.SCHEMA.experiments.values():
        for sec in exp.sections:
            assert isinstance(sec, Section), sec.name
            fields = sec.item.fields if isinstance(sec, ArrayOf) else sec.fields
            for f in fields:
                assert isinstance(f.type, KeyType), (sec.name, f.name)
