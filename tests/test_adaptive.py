"""Adaptive mode updates (reduced/adaptive.py) and Application 3's runner (app/uniaxial.py).

The small specimen is the conftest block (489 spheres, |y| <= 0.05 m): face y = -0.05 fixed, face
y = +0.05 pulled at 0.2 m/s (strain rate 2 1/s), so bonds near the loaded end damage within a few
hundred steps.
"""
import types
from pathlib import Path

import h5py
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.app.config import load_config
from jaxdem_pod.app.experiments import run_experiment
from jaxdem_pod.dem import dynamics as dy, loads as ld, model as md, specimen as sp
from jaxdem_pod.reduced import adaptive as ad, pod, rom

from conftest import BEAM_DT

ROOT = Path(__file__).resolve().parents[1]
TOL = 1e-6  # relative jump allowed at a switch


@pytest.fixture(scope="module")
def pulled_block(block, material):
    """(model, recorder, probe index) of the block in tension."""
    fixed = sp.spheres_near_plane(block, "y", -0.05, 7e-3)
    driven = sp.spheres_near_plane(block, "y", 0.05, 7e-3)
    loads = ld.LoadBuilder(block.n_spheres).fix(fixed).constant_velocity(driven, (0.0, 0.2, 0.0)).build()
    model, _ = md.build_model(block, material, loads, BEAM_DT)
    probe = sp.nearest_sphere(block, (0.0, 0.0, 0.0))
    return model, dy.make_recorder(block.n_spheres, [probe], [driven]), probe


def _probe_u(model, cmap, state, probe):
    u = np.where(np.asarray(model.free), np.asarray(cmap.displacement(state.q)), 0.0)
    return u[3 * probe: 3 * probe + 3]


def _rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(a))


def test_switches_are_continuous(pulled_block):
    """Kinetic energy and probe displacement carry over both switch directions (checked here
    independently of the jumps the module measures), and every switch of a cyclic run is below
    1e-6 relative."""
    model, recorder, probe = pulled_block
    full = dy.full_map(model)
    state, rec, _ = dy.simulate(model, full, dy.initial_state(model, full), 60, dy.Recorder(
        probe_dofs=recorder.probe_dofs, groups=recorder.groups, field_stride=1))
    basis = pod.pod_basis(rec.fields, np.asarray(model.free), n_modes=8)
    rmap, red, sw = ad.enter_reduced(model, basis, state)
    ke_full, ke_red = float(full.kinetic_energy(state.qdot)), float(rmap.kinetic_energy(red.qdot))
    assert ke_full > 0 and abs(ke_red - ke_full) / ke_full < TOL
    assert _rel(_probe_u(model, full, state, probe), _probe_u(model, rmap, red, probe)) < TOL
    assert sw.ke_jump < TOL and sw.u_jump < TOL and sw.v_jump < TOL

    red, _, _ = dy.simulate(model, rmap, red, 40, recorder)
    back, sw = ad.leave_reduced(model, rmap, red)
    ke_red, ke_back = float(rmap.kinetic_energy(red.qdot)), float(full.kinetic_energy(back.qdot))
    assert abs(ke_back - ke_red) / ke_red < TOL
    assert _rel(_probe_u(model, rmap, red, probe), _probe_u(model, full, back, probe)) < TOL
    assert sw.ke_jump < TOL and sw.u_jump < TOL

    out = ad.run_cyclic(model, dy.initial_state(model, full), 300, recorder, cycle_steps=100, n_snapshots=30,
                        n_modes=8)
    assert len(out.switches) == 6 and out.full_order_steps == 90
    assert [p.order for p in out.phases] == ["full", "reduced"] * 3
    for s in out.switches:
        assert s.ke_jump < TOL and s.u_jump < TOL, s
    assert out.recording.steps.tolist() == list(range(300))
    assert out.recording.field_steps.tolist() == list(range(0, 300, recorder.field_stride))


def test_one_full_cycle_equals_the_full_run(pulled_block):
    """T_cycle = N_s = all steps: the cyclic scheme is the full-order run."""
    model, recorder, _ = pulled_block
    full = dy.full_map(model)
    ref_state, ref, _ = dy.simulate(model, full, dy.initial_state(model, full), 200, recorder)
    out = ad.run_cyclic(model, dy.initial_state(model, full), 200, recorder, cycle_steps=200, n_snapshots=200,
                        n_modes=5)
    assert out.full_order_steps == 200 and not out.switches and not out.bases
    np.testing.assert_allclose(out.recording.group_force, ref.group_force, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(out.recording.probe_displacement, ref.probe_displacement, rtol=1e-10, atol=1e-18)
    np.testing.assert_allclose(out.recording.fields, ref.fields, rtol=1e-10, atol=1e-18)
    np.testing.assert_array_equal(out.recording.field_steps, ref.field_steps)
    np.testing.assert_allclose(np.asarray(out.state.q), np.asarray(ref_state.q), rtol=1e-10, atol=1e-18)


def test_indicator_updates_follow_damage(pulled_block):
    """A zero tolerance rebuilds the basis as soon as damage grows; an infinite one never does."""
    model, recorder, _ = pulled_block
    full = dy.full_map(model)
    kw = dict(n_snapshots=20, n_modes=6, check_every=20)
    never = ad.run_indicator(model, dy.initial_state(model, full), 200, recorder, tolerance=np.inf, **kw)
    eager = ad.run_indicator(model, dy.initial_state(model, full), 200, recorder, tolerance=0.0, **kw)
    assert never.full_order_steps == 20 and len(never.bases) == 1
    assert eager.full_order_steps > 20 and len(eager.bases) > 1
    assert np.all(never.indicator[:, 1] >= 0)
    for s in eager.switches:
        assert s.ke_jump < TOL and s.u_jump < TOL, s


def test_rolling_ratio_hand_values():
    """||r dtheta|| / ||du|| over the free DOFs between the window's first and last field: du =
    (3, 0, 0 | 0, 4, 0) m, r dtheta = (0, 0, 1) m on sphere 0 (sphere 1's rotation is prescribed
    and left out) gives 1 / 5; without rotations the ratio is 0."""
    free = np.ones(12, bool)
    free[9:] = False  # sphere 1's rotations held
    model = types.SimpleNamespace(rotations=True, n_spheres=2, free=free)
    first = np.full(12, 0.7)
    last = first + np.array([3, 0, 0, 0, 4, 0, 0, 0, 1, 9, 9, 9], float)
    assert ad.rolling_ratio(model, np.stack([first, 0 * first, last])) == pytest.approx(0.2, rel=1e-15)
    assert ad.rolling_ratio(types.SimpleNamespace(rotations=False, n_spheres=2, free=free[:6]), np.zeros((2, 6))) == 0.0


def test_rolling_windows_run_full_order(pulled_block, monkeypatch):
    """A snapshot window that rolls past the tolerance is followed by full order, not by a reduced
    stretch: the cyclic run stays full order to the end of the cycle and the indicator-driven run
    takes another window, so with every window rolling both are the full-order run. A ratio
    below the tolerance changes nothing (the translation-only runs: the ratio is 0). The shapes
    are test_switches_are_continuous's, so the compiled chunks are shared."""
    model, recorder, _ = pulled_block
    full = dy.full_map(model)
    kw = dict(n_snapshots=30, n_modes=8)
    plain = ad.run_cyclic(model, dy.initial_state(model, full), 300, recorder, cycle_steps=100, **kw)
    guarded = ad.run_cyclic(model, dy.initial_state(model, full), 300, recorder, cycle_steps=100,
                            rolling_tolerance=0.0, **kw)
    np.testing.assert_array_equal(guarded.recording.fields, plain.recording.fields)
    assert guarded.rolling.tolist() == [[30, 0.0], [130, 0.0], [230, 0.0]]
    monkeypatch.setattr(ad, "rolling_ratio", lambda model, fields: 0.5)
    cyclic = ad.run_cyclic(model, dy.initial_state(model, full), 300, recorder, cycle_steps=100,
                           rolling_tolerance=0.1, **kw)
    indicator = ad.run_indicator(model, dy.initial_state(model, full), 300, recorder, tolerance=0.02,
                                 rolling_tolerance=0.1, check_every=20, **kw)
    for out in (cyclic, indicator):
        assert out.full_order_steps == 300 and not out.bases and not out.switches
        assert [p.order for p in out.phases] == ["full"]
        assert out.recording.field_steps.tolist() == list(range(0, 300, recorder.field_stride))
    np.testing.assert_allclose(indicator.recording.fields, cyclic.recording.fields, rtol=1e-12, atol=1e-20)
    assert cyclic.rolling[:, 0].tolist() == [30, 130, 230]
    assert indicator.rolling[:, 0].tolist() == list(range(30, 300, 30))


@pytest.fixture(scope="module")
def lifting(pulled_block):
    """(end motion direction d, its static lifting psi), [3N] each."""
    model = pulled_block[0]
    d = np.asarray(model.loads.displacement(model.dt) - model.loads.displacement(0.0))
    d = d / np.abs(d).max()
    return d, rom.static_lifting(model, dy.initial_state(model, dy.full_map(model)), d)


def test_static_lifting_is_in_equilibrium(pulled_block, lifting):
    """The prescribed motion d plus its lifting psi is a static equilibrium of the free DOFs: the
    internal force of the displacement eps (d + psi) vanishes on them to first order, while eps d
    alone leaves the spheres next to the driven face unbalanced; psi stays zero on prescribed DOFs."""
    model, _, _ = pulled_block
    d, psi = lifting
    free = np.asarray(model.free)
    assert np.all(psi[~free] == 0) and np.any(psi[free] != 0)
    state = dy.initial_state(model, dy.full_map(model))
    eps = 1e-9  # m: far below any damage or plasticity threshold

    def free_force(u):
        u = jnp.asarray(u)
        f = dy.internal_force(model, u, u / model.dt, model.dt, state.bonds, state.contacts, state.n)[0]
        return np.abs(np.asarray(f)[free]).max()

    unbalanced = free_force(eps * d)
    assert unbalanced > 0
    assert free_force(eps * (d + psi)) < 1e-6 * unbalanced
    # Pulling the y = +0.05 face along +y stretches the block: psi_y grows from the fixed face.
    psi_y = psi.reshape(-1, 3)[:, 1][free.reshape(-1, 3)[:, 1]]
    assert 0 < psi_y.mean() < 1 and psi_y.min() > -0.1 and psi_y.max() < 1.1


def test_cyclic_run_with_lifting_is_continuous_and_holds_the_mode(pulled_block, lifting):
    """Every reduced stretch runs in a basis that contains the lifting psi (which the POD modes of
    its snapshots alone do not span) and the switch velocity, orthonormal; switches are continuous."""
    model, recorder, _ = pulled_block
    _, psi = lifting
    full = dy.full_map(model)
    out = ad.run_cyclic(model, dy.initial_state(model, full), 300, recorder, cycle_steps=100, n_snapshots=30,
                        n_modes=8, lifting=psi[:, None])
    for s in out.switches:
        assert s.ke_jump < TOL and s.u_jump < TOL, s
    assert len(out.reduced_bases) == len(out.bases) == 3
    for pod_basis, phi in zip(out.bases, out.reduced_bases):
        assert phi.shape[1] == pod_basis.n_modes + 2  # the lifting and the switch velocity
        np.testing.assert_allclose(phi.T @ phi, np.eye(phi.shape[1]), atol=1e-12)
        assert np.linalg.norm(psi - phi @ (phi.T @ psi)) < 1e-10 * np.linalg.norm(psi)
        pod_only = pod_basis.modes
        assert np.linalg.norm(psi - pod_only @ (pod_only.T @ psi)) > 1e-3 * np.linalg.norm(psi)


def test_adaptive_records_one_damage_frame_per_field_frame(pulled_block):
    """The snapshot stretches record fields every step; what an adaptive run keeps (fields and the
    per-sphere damage alike) is on the output stride only."""
    model, recorder, _ = pulled_block
    rec = dy.Recorder(probe_dofs=recorder.probe_dofs, groups=recorder.groups, field_stride=recorder.field_stride,
                      energy=recorder.energy, sphere_damage=True)
    full = dy.full_map(model)
    out = ad.run_cyclic(model, dy.initial_state(model, full), 200, rec, cycle_steps=100, n_snapshots=30, n_modes=4)
    assert out.recording.field_steps.tolist() == list(range(0, 200, rec.field_stride))
    assert out.recording.sphere_damage.shape == (out.recording.fields.shape[0], model.n_spheres)


def test_uniaxial_smoke(tmp_path):
    """60 steps of the tension experiment with small adaptive settings: cases, stress, strain."""
    overrides = ["time.steps=60", "adaptive.cycle_steps=[30]", "adaptive.n_snapshots=10",
                 "adaptive.fixed_snapshot_steps=20", "adaptive.modes=5", "adaptive.fixed_modes=[5]"]
    cfg = load_config(ROOT / "experiments" / "uniaxial_tension.toml", overrides)
    path = run_experiment(cfg, tmp_path, progress=False)
    expected = ["full", "rom_fixed_m5", "adaptive_T30", "adaptive_indicator"]
    with h5py.File(path, "r") as f:
        cases = f["cases"] if "cases" in f else f
        for name in expected:
            assert name in cases, list(cases)
            g = cases[name]
            assert g["stress"].shape == (60,) and g["strain"].shape == (60,)
            assert np.all(np.diff(g["strain"][()]) > 0)
            for key in ("peak_stress_pa", "strain_at_peak", "full_order_steps"):
                assert key in g.attrs
        assert cases["adaptive_T30"].attrs["full_order_steps"] == 20
        assert cases["full"]["stress"][10] > 0  # tension positive
        # The fixed basis' a-posteriori estimate: one value per field frame (every 10 steps), from
        # the reduced run alone; the first frame (rest, u = 0) has none.
        fixed = cases["rom_fixed_m5"]
        assert fixed["error_estimate"].shape == (6,) and fixed["error_estimate"][0] == 0
        assert np.all(fixed["error_estimate"][1:] > 0) and fixed.attrs["error_estimate_percent"] > 0
        assert 0 <= fixed.attrs["rmse_lower_bound_percent"] <= fixed.attrs["rmse_projection_percent"] \
            <= fixed.attrs["rmse_percent"] and fixed.attrs["rmse_frames"] == 6
        # Adaptive: each reduced stretch's estimate from its switch state, 0 on full-order frames
        # (T30 with 10 snapshot steps: the frames at steps 0 and 30 are full order, 10 and 40 the
        # switches, where the reduced state is exact, 20 and 50 inside the reduced stretches).
        est = cases["adaptive_T30"]["error_estimate"][()]
        assert est.shape == (6,) and est[0] == est[1] == est[3] == est[4] == 0 and est[2] > 0 and est[5] > 0
        assert cases["adaptive_T30"].attrs["error_estimate_percent"] > 0
    # the packaged YADE reference of the tension set-up lines up with these 60 steps
    assert "Full order vs YADE" in (tmp_path / "uniaxial_tension.md").read_text()


def test_uniaxial_vtk_of_every_case(tmp_path):
    """output.vtk = true: the full and the adaptive cases as ParaView series with the damage."""
    overrides = ["time.steps=30", "adaptive.cycle_steps=[25]", "adaptive.n_snapshots=10", "adaptive.indicator=false",
                 "adaptive.fixed_snapshot_steps=20", "adaptive.modes=5", "adaptive.fixed_modes=[5]", "output.vtk=true"]
    cfg = load_config(ROOT / "experiments" / "uniaxial_tension.toml", overrides)
    run_experiment(cfg, tmp_path, only=("full", "adaptive_T25"), progress=False)
    for name in ("full", "adaptive_T25"):
        series = tmp_path / "vtk" / f"uniaxial_tension_{name}"
        assert (series / f"{name}.pvd").read_text().count("<DataSet ") == 3, name
        assert 'Name="damage"' in (series / f"{name}_0002.vtu").read_text()


def test_yade_tension_reference_ships_with_the_package():
    """The uniaxial report's YADE comparison reads package data (a wheel has no tests/), declared
    as package data in pyproject.toml, and lines up with the tension set-up."""
    import tomllib
    from jaxdem_pod.app import uniaxial

    package = Path(jaxdem_pod.__file__).resolve().parent
    path = Path(str(uniaxial.YADE_TENSION)).resolve()
    assert path.is_file() and path.is_relative_to(package)
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["jaxdem_pod"]
    assert any(path.relative_to(package).match(g) for g in globs)
    cfg = load_config(ROOT / "experiments" / "uniaxial_tension.toml")
    ref = np.load(path)
    full = types.SimpleNamespace(stress=-ref["stress"], strain=ref["strain"])
    check = uniaxial.yade_check(cfg, full)
    assert check["curve_l2_error"] == 0.0 and check["peak_stress_pa"] == check["yade_peak_stress_pa"] > 4e6


def test_reduced_stretches_take_the_bases_stable_step(pulled_block):
    """max_step_multiple > 1: reduced stretches take k base steps at a time where their basis'
    stable step allows (full-order stretches never do); records stay on base steps (every k in a
    stretch), the fields on every multiple of the output stride, and the switches continuous."""
    model, recorder, _ = pulled_block
    full = dy.full_map(model)
    out = ad.run_cyclic(model, dy.initial_state(model, full), 300, recorder, cycle_steps=100, n_snapshots=30,
                        n_modes=4, max_step_multiple=5)
    reduced = [p for p in out.phases if p.order == "reduced"]
    assert reduced and all(p.k >= 1 for p in reduced) and any(p.k > 1 for p in reduced)
    assert all(p.k == 1 for p in out.phases if p.order == "full")
    for p in reduced:
        inside = out.recording.steps[(out.recording.steps >= p.start) & (out.recording.steps < p.start + p.steps)]
        np.testing.assert_array_equal(np.diff(inside), p.k)
    assert np.all(np.diff(out.recording.steps) > 0)
    assert out.recording.field_steps.tolist() == list(range(0, 300, recorder.field_stride))
    for s in out.switches:
        assert s.ke_jump < TOL and s.u_jump < TOL, s
    assert np.all(np.isfinite(out.recording.group_force))
