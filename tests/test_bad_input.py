"""Bad input is rejected up front, with a message that names the problem (file, line, parameter)."""
import dataclasses

import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import cpm, dynamics as dy, loads as ld, model as md, specimen as sp

BEAM_P_WAVE_DT = 3.5e-3 * np.sqrt(4800 / 24e9)  # 1.5652e-6 s (cpm-law 9.1)


def write_csv(tmp_path, text, name="packing.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


GOOD = "x,y,z,r\n0,0,0,0.0035\n0.007,0,0,0.0035\n0,0.007,0,0.0035\n"


@pytest.fixture(scope="module")
def tiny():
    """Three touching spheres (bonded), loads for all three."""
    return sp.Specimen(positions=np.array([[0, 0, 0], [0.007, 0, 0], [0, 0.007, 0]], float),
                       radii=np.full(3, 3.5e-3))


def build(spec, material=None, dt=1e-6, **kw):
    loads = ld.LoadBuilder(spec.n_spheres).fix([0]).build()
    return md.build_model(spec, material or cpm.CpmMaterial(), loads, dt, **kw)


# --- packing files ---------------------------------------------------------------------------


def test_good_csv_loads(tmp_path):
    spec = sp.load_packing(write_csv(tmp_path, GOOD))
    assert spec.n_spheres == 3 and spec.radii.tolist() == [0.0035] * 3


def test_missing_packing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"file not found: .*nope\.csv"):
        sp.load_packing(tmp_path / "nope.csv")


def test_unknown_packaged_name():
    with pytest.raises(FileNotFoundError, match="beem"):
        sp.load_packing("beem")


@pytest.mark.parametrize("header", ["x,y,z\n", "a,b,c,d\n", "0,0,0,0.0035\n", ""])
def test_bad_header(tmp_path, header):
    path = write_csv(tmp_path, header + "0,0,0,0.0035\n")
    with pytest.raises(ValueError, match=r"packing .*packing\.csv: first line must be the header 'x,y,z,r'"):
        sp.load_packing(path)


def test_non_number(tmp_path):
    path = write_csv(tmp_path, GOOD + "0.01,abc,0,0.0035\n")
    with pytest.raises(ValueError, match=r"line 5: not a number in '0\.01,abc,0,0\.0035'"):
        sp.load_packing(path)


def test_three_columns(tmp_path):
    path = write_csv(tmp_path, "x,y,z,r\n0,0,0,0.0035\n0.007,0,0\n")
    with pytest.raises(ValueError, match="line 3: expected 4 comma-separated numbers, got 3"):
        sp.load_packing(path)


def test_header_only(tmp_path):
    with pytest.raises(ValueError, match="no spheres"):
        sp.load_packing(write_csv(tmp_path, "x,y,z,r\n"))


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_non_finite_coordinate(tmp_path, value):
    path = write_csv(tmp_path, GOOD + f"0.01,{value},0,0.0035\n")
    with pytest.raises(ValueError, match=r"packing .*: positions: sphere 3 has a non-finite coordinate"):
        sp.load_packing(path)


@pytest.mark.parametrize("radius", ["0", "-0.0035", "nan"])
def test_bad_radius(tmp_path, radius):
    path = write_csv(tmp_path, "x,y,z,r\n0,0,0,0.0035\n0.007,0,0," + radius + "\n")
    with pytest.raises(ValueError, match=r"radii: sphere 1 has radius .*; radii must be finite and > 0"):
        sp.load_packing(path)


def test_specimen_shapes():
    with pytest.raises(ValueError, match=r"positions: must have shape \[N, 3\]"):
        sp.Specimen(positions=np.zeros((3, 2)), radii=np.ones(3))
    with pytest.raises(ValueError, match=r"radii: must have shape \[3\]"):
        sp.Specimen(positions=np.zeros((3, 3)), radii=np.ones(2))


def test_coincident_spheres(tmp_path):
    """A duplicated row loads (the file is well-formed) but cannot become a model."""
    spec = sp.load_packing(write_csv(tmp_path, GOOD + "0.007,0,0,0.0035\n"))
    with pytest.raises(ValueError, match=r"spheres 1 and 3 are coincident"):
        build(spec)


# --- material and time step --------------------------------------------------------------------


@pytest.mark.parametrize("density", [-4800.0, 0.0, float("nan")])
def test_bad_density(tiny, density):
    with pytest.raises(ValueError, match=r"material\.density: must be > 0"):
        build(tiny, cpm.CpmMaterial(density=density))
    with pytest.raises(ValueError, match="density: must be a finite number > 0"):
        sp.sphere_masses(tiny.radii, density)


@pytest.mark.parametrize("field,value", [("young", 0.0), ("poisson", -0.2), ("sigma_t", -1.0),
                                         ("friction_angle", 2.0), ("eps_crack_onset", 0.0),
                                         ("rel_ductility", 1.0)])
def test_bad_material_parameter(tiny, field, value):
    with pytest.raises(ValueError, match=rf"material\.{field}: must be"):
        build(tiny, dataclasses.replace(cpm.CpmMaterial(), **{field: value}))


def test_dam_law_2(tiny):
    with pytest.raises(ValueError, match=r"material\.dam_law: must be 0 or 1 \(got 2\)"):
        build(tiny, cpm.CpmMaterial(dam_law=2))
    with pytest.raises(ValueError, match="dam_law: must be 0 or 1"):
        cpm.damage(np.array([1e-3]), cpm.mix_materials(cpm.CpmMaterial()), 2, False)


@pytest.mark.parametrize("dt", [0.0, -1e-7, float("nan"), float("inf")])
def test_bad_dt(tiny, dt):
    with pytest.raises(ValueError, match=r"time\.dt: must be a finite number > 0"):
        build(tiny, dt=dt)


def test_dt_above_p_wave_limit(beam):
    loads = ld.LoadBuilder(beam.n_spheres).build()
    assert md.p_wave_time_step(beam.radii, 4800, 24e9) == pytest.approx(1.5652e-6, rel=1e-4)
    with pytest.raises(ValueError, match=r"time\.dt: 1\.5660e-06 s is above the P-wave limit .* = 1\.5652e-06 s"):
        md.build_model(beam, cpm.CpmMaterial(), loads, 1.566e-6)


@pytest.fixture(scope="module")
def tiny_model(tiny):
    # The three-sphere specimen has the beam's r, rho and E: a dt just below the limit is accepted.
    return build(tiny, dt=0.999 * BEAM_P_WAVE_DT)


def test_dt_just_below_p_wave_limit_is_accepted(tiny_model):
    model, _ = tiny_model
    assert model.dt == 0.999 * BEAM_P_WAVE_DT and model.bonds.size == 3


@pytest.mark.parametrize("damping", [-0.1, 1.0, 1.5, float("nan")])
def test_damping_out_of_range(tiny, damping):
    with pytest.raises(ValueError, match=r"damping: must be in \[0, 1\)"):
        build(tiny, damping=damping)


@pytest.mark.parametrize("int_radius", [0.99, 0.0, -1.5, float("nan")])
def test_int_radius_below_one(tiny, int_radius):
    with pytest.raises(ValueError, match="int_radius: must be >= 1"):
        build(tiny, int_radius=int_radius)


def test_no_bonds():
    spec = sp.Specimen(positions=np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], float), radii=np.full(3, 3.5e-3))
    with pytest.raises(ValueError, match="no bonds were formed"):
        build(spec)


def test_loads_for_other_specimen(tiny):
    loads = ld.LoadBuilder(4).fix([0]).build()
    with pytest.raises(ValueError, match="loads: built for a different number of spheres"):
        md.build_model(tiny, cpm.CpmMaterial(), loads, 1e-6)


# --- probes, groups, loads -----------------------------------------------------------------------


@pytest.mark.parametrize("point", [(0.1, 0.0, 0.0), (0.0, 0.25, 0.0), (0.0, 0.0, -0.03)])
def test_probe_outside_specimen(beam, point):
    with pytest.raises(ValueError, match=r"probe point .* lies outside the specimen's bounding box"):
        sp.nearest_sphere(beam, point)


def test_probe_not_a_point(beam):
    with pytest.raises(ValueError, match="probe point: must be 3 finite numbers"):
        sp.nearest_sphere(beam, (0.0, float("nan"), 0.0))
    with pytest.raises(ValueError, match="probe point: must be 3 finite numbers"):
        sp.nearest_sphere(beam, (0.0, 0.0))


def test_empty_sphere_group(beam):
    with pytest.raises(ValueError, match=r"group: no sphere centre within 0\.007 m of the plane y = 0\.3"):
        sp.spheres_near_plane(beam, "y", 0.3, 7e-3)
    with pytest.raises(ValueError, match="group: no sphere centre within .* in ranges"):
        sp.spheres_near_plane(beam, "y", 0.2, 7e-3, ranges={"x": (0.5, 0.6)})
    with pytest.raises(ValueError, match="group: no sphere centre inside the box"):
        sp.spheres_in_box(beam, (1, 1, 1), (2, 2, 2))
    for call in (lambda b: b.fix([]), lambda b: b.sine([], (0, 0, 1), 1e-5, 1e3),
                 lambda b: b.constant_velocity(np.array([], int), (0, 0, 1))):
        with pytest.raises(ValueError, match="load: empty sphere group"):
            call(ld.LoadBuilder(beam.n_spheres))


def test_bad_group_arguments(beam):
    with pytest.raises(ValueError, match="within: must be > 0"):
        sp.spheres_near_plane(beam, "y", 0.2, 0.0)
    with pytest.raises(ValueError, match="axis: must be one of x, y, z"):
        sp.spheres_near_plane(beam, "w", 0.2, 7e-3)
    with pytest.raises(ValueError, match=r"load: sphere index out of range 0\.\.1986"):
        ld.LoadBuilder(beam.n_spheres).fix([1987])
    with pytest.raises(ValueError, match="load direction: must be a non-zero 3-vector"):
        ld.LoadBuilder(beam.n_spheres).sine([0], (0, 0, 0), 1e-5, 1e3)
    with pytest.raises(ValueError, match="sine load: amplitude must be finite and frequency > 0"):
        ld.LoadBuilder(beam.n_spheres).sine([0], (0, 0, 1), 1e-5, 0.0)
    with pytest.raises(ValueError, match="velocity load: must be a finite 3-vector"):
        ld.LoadBuilder(beam.n_spheres).constant_velocity([0], (0, float("nan"), 0))


def test_bad_run_arguments(tiny_model):
    model, _ = tiny_model
    cmap = dy.full_map(model)
    with pytest.raises(ValueError, match="field_stride: must be >= 1"):
        dy.make_recorder(3, [0], [], field_stride=0)
    rec = dy.make_recorder(3, [0], [])
    with pytest.raises(ValueError, match="steps: must be >= 1"):
        dy.simulate(model, cmap, dy.initial_state(model, cmap), 0, rec)


def test_recorder_rejects_empty_group_and_bad_probe():
    with pytest.raises(ValueError, match="empty"):
        dy.make_recorder(3, [0], [[]])
    with pytest.raises(ValueError, match="probe"):
        dy.make_recorder(3, [7], [])
