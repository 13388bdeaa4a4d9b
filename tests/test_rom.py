"""The reduced model as a coordinate map: exactness, stability limit, energy, prescribed DOFs."""
import numpy as np
import pytest

from jaxdem_pod.dem import cpm, dynamics as dy, loads as ld, model as md, specimen as sp
from jaxdem_pod.reduced import pod, rom

from conftest import BEAM_DT, sub_block


@pytest.fixture(scope="module")
def setting(block):
    fixed = sp.spheres_near_plane(block, "y", float(block.positions[:, 1].min()), 7e-3)
    driven = sp.spheres_near_plane(block, "y", float(block.positions[:, 1].max()), 7e-3)
    material = cpm.CpmMaterial(never_damage=True)
    free_loads = ld.LoadBuilder(block.n_spheres).fix(fixed).build()
    model, _ = md.build_model(block, material, free_loads, BEAM_DT)
    rng = np.random.default_rng(0)
    q0 = np.where(np.asarray(model.free), rng.standard_normal(3 * block.n_spheres) * 1e-9, 0.0)
    cmap = dy.full_map(model)
    rec = dy.make_recorder(block.n_spheres, [0], [driven], field_stride=2)
    _, r, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap, q0=q0), 400, rec)
    basis = pod.pod_basis(r.fields, np.asarray(model.free), n_modes=12)
    return block, material, fixed, driven, model, q0, basis


def test_stability_limit_of_reduced_step(setting):
    """At 0.95 of 2 / omega_max (omega_max from Phi^T K Phi and Phi^T M Phi) the reduced run stays
    bounded over 5000 steps; at 1.05 it diverges."""
    block, material, fixed, driven, model, q0, basis = setting
    rmap = rom.reduced_map(model, basis)
    dt_crit = rom.critical_time_step(rom.reduced_omega_max(model, rmap))
    assert dt_crit > 2 * BEAM_DT  # a 12-mode basis allows a much larger step than the full model
    growth = {}
    for factor in (0.95, 1.05):
        m, _ = md.build_model(block, material, model.loads, factor * dt_crit, check_time_step=False)
        r_map = rom.reduced_map(m, basis)
        state0 = rom.reduced_state(m, r_map, dy.initial_state(m, dy.full_map(m), q0=q0))
        rec = dy.make_recorder(block.n_spheres, [0], [driven], field_stride=500)
        try:
            _, r, _ = dy.simulate(m, r_map, state0, 5000, rec, chunk=500)
            growth[factor] = np.abs(r.fields).max() / np.abs(r.fields[0]).max()
        except dy.SimulationBlowUp:
            growth[factor] = np.inf
    assert growth[0.95] < 10.0
    assert growth[1.05] > 1e6


def test_full_rank_basis_reproduces_full_model(setting):
    block, material, fixed, driven, _, _, _ = setting
    loads = ld.LoadBuilder(block.n_spheres).fix(fixed).sine(driven, (0, 0, 1), 2e-6, 2.5e3).build()
    model, _ = md.build_model(block, cpm.CpmMaterial(), loads, BEAM_DT)
    free = np.asarray(model.free)
    eye = np.eye(free.size)[:, free]
    rmap = rom.reduced_map(model, pod.Basis(modes=eye, values=np.ones(free.sum()), mean=np.zeros(free.size)))
    rec = dy.make_recorder(block.n_spheres, [0], [driven], field_stride=10)
    cmap = dy.full_map(model)
    _, rf, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap), 600, rec)
    _, rr, _ = dy.simulate(model, rmap, dy.initial_state(model, rmap), 600, rec)
    assert np.abs(rr.fields - rf.fields).max() <= 1e-10 * np.abs(rf.fields).max()
    np.testing.assert_allclose(rr.kinetic_energy, rf.kinetic_energy, rtol=1e-9, atol=1e-12 * rf.kinetic_energy.max())



@pytest.mark.slow  # ~30 s on the loaded 2-core machine (two compiled programs with rotations)
def test_full_rank_basis_reproduces_full_model_with_rotations(beam):
    """With rotations (6N DOFs, r theta) the identity basis of every free DOF runs the full model:
    displacements, rotations and kinetic energy (rotational part included) to round-off, on a
    drive that damages bonds and spins the spheres (issue 18 item 3). A 0.05 m slice of the beam
    keeps the dense 6N basis cheap."""
    small = sub_block(beam, 0.025)
    fixed = sp.spheres_near_plane(small, "y", float(small.positions[:, 1].min()), 7e-3)
    driven = sp.spheres_near_plane(small, "y", float(small.positions[:, 1].max()), 7e-3)
    loads = ld.LoadBuilder(small.n_spheres).fix(fixed).sine(driven, (0.6, 0, 0.8), 2e-5, 2.5e3).build()
    model, _ = md.build_model(small, cpm.CpmMaterial(), loads, BEAM_DT, rotations=True)
    free = np.asarray(model.free)
    assert free.size == 6 * small.n_spheres and free[3 * small.n_spheres:].sum() > 0
    rmap = rom.reduced_map(model, np.eye(free.size)[:, free])
    rec = dy.make_recorder(small.n_spheres, [0], [driven], field_stride=10)
    cmap = dy.full_map(model)
    _, rf, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap), 300, rec)
    _, rr, _ = dy.simulate(model, rmap, dy.initial_state(model, rmap), 300, rec)
    n3 = 3 * small.n_spheres
    rot = np.abs(rf.fields[:, n3:]).max()
    assert rot > 1e-3 * np.abs(rf.fields[:, :n3]).max()  # the spheres do rotate
    assert rf.damage[-1, 1] > 0.1  # and bonds damage
    assert np.abs(rr.fields[:, :n3] - rf.fields[:, :n3]).max() <= 1e-10 * np.abs(rf.fields[:, :n3]).max()
    assert np.abs(rr.fields[:, n3:] - rf.fields[:, n3:]).max() <= 1e-10 * rot
    np.testing.assert_allclose(rr.kinetic_energy, rf.kinetic_energy, rtol=1e-9, atol=1e-12 * rf.kinetic_energy.max())
    np.testing.assert_allclose(rr.rotational_kinetic_energy, rf.rotational_kinetic_energy, rtol=1e-8,
                               atol=1e-12 * rf.rotational_kinetic_energy.max())


def test_reduced_run_prescribed_dofs_exact_and_energy_bounded(setting):
    block, material, fixed, driven, model, q0, basis = setting
    loads = ld.LoadBuilder(block.n_spheres).fix(fixed).sine(driven, (0, 0, 1), 1e-8, 2.5e3).build()
    m, _ = md.build_model(block, material, loads, BEAM_DT)
    # The driven spheres are prescribed here: drop their rows from the basis and re-orthonormalise.
    driven_free = np.linalg.qr(np.where(np.asarray(m.free)[:, None], basis.modes, 0.0))[0]
    rmap = rom.reduced_map(m, driven_free)
    rec = dy.make_recorder(block.n_spheres, [0], [driven], field_stride=5)
    _, r, _ = dy.simulate(m, rmap, dy.initial_state(m, rmap), 2000, rec)
    presc = ~np.asarray(m.free)
    expected = np.stack([np.asarray(m.loads.displacement(n * m.dt)) for n in r.field_steps])
    assert np.abs(r.fields[:, presc] - expected[:, presc]).max() <= 1e-15
    # Free vibration of the reduced model (fixed support only): kinetic + bond energy does not drift.
    # Step to step it oscillates by a few percent: the recorded kinetic energy uses the on-step mean
    # of the two half-step velocities, whose error is O((omega dt)^2); so windowed means are compared.
    free_run = rom.reduced_state(model, rmap, dy.initial_state(model, dy.full_map(model), q0=q0))
    _, rv, _ = dy.simulate(model, rom.reduced_map(model, basis), free_run, 5000,
                           dy.make_recorder(block.n_spheres, [0], [driven], field_stride=1000))
    total = rv.kinetic_energy + rv.bond_energy
    first, last = total[:1000].mean(), total[-1000:].mean()
    assert abs(last - first) / first < 5e-3


def test_linearisation_sees_the_prescribed_velocity_the_step_sees(setting):
    """Phi^T K Phi (rom.reduced_stiffness) is linearised at the velocities the integrator's force
    sees: (u_p(t_n+1) - u_p(t_n)) / dt on prescribed DOFs (YADE's kinematic convention,
    dy.prescribed_motion). A fast sine makes the backward difference differ measurably."""
    import jax
    import jax.numpy as jnp

    block, material, fixed, driven, _, _, basis = setting
    loads = ld.LoadBuilder(block.n_spheres).fix(fixed).sine(driven, (0, 0.6, 0.8), 2e-6, 1.0 / (16 * BEAM_DT)).build()
    model, _ = md.build_model(block, material, loads, BEAM_DT)
    rmap = rom.reduced_map(model, np.where(np.asarray(model.free)[:, None], basis.modes, 0.0))
    state = dy.initial_state(model, rmap, n0=5)
    phi = np.asarray(rmap.basis)
    free = model.free
    t, dt = 5 * BEAM_DT, BEAM_DT
    lp = model.loads.displacement
    up = lp(t)

    def k_reduced(vp):
        u = jnp.where(free, 0.0, up)
        v = jnp.where(free, 0.0, vp)

        def force(delta):
            delta = jnp.where(free, delta, 0.0)
            return dy.internal_force(model, u + delta, v + delta / dt, dt, state.bonds, state.contacts, state.n)[0]
        kphi = jax.vmap(lambda c: -jnp.where(free, jax.jvp(force, (jnp.zeros_like(u),), (c,))[1], 0.0),
                        in_axes=1, out_axes=1)(jnp.asarray(phi))
        kr = phi.T @ np.asarray(kphi)
        return 0.5 * (kr + kr.T)

    forward, backward = k_reduced((lp(t + dt) - up) / dt), k_reduced((up - lp(t - dt)) / dt)
    scale = np.abs(forward).max()
    assert np.abs(forward - backward).max() > 1e-9 * scale  # the two conventions are distinguishable here
    np.testing.assert_allclose(np.asarray(rom.reduced_stiffness(model, rmap, state)), forward, rtol=0,
                               atol=1e-12 * scale)


def test_step_multiple_keeps_the_driven_face_one_base_step_ahead(setting):
    """dy.prescribed_motion: the velocity the force sees on prescribed DOFs is the forward difference
    over dt at k = 1 and (u_p(t + dt_b) - u_p(t + dt_b - dt)) / dt for dt = k dt_b, so the shear the
    bonds accumulate over n steps telescopes to u_p(t_(n-1) + dt_b) - u_p(dt_b - dt): one base step
    ahead, as in the full model, whatever k."""
    block, _, fixed, driven, _, _, _ = setting
    loads = ld.LoadBuilder(block.n_spheres).fix(fixed).sine(driven, (0, 0, 1), 2e-6, 2.5e3).build()
    model, _ = md.build_model(block, cpm.CpmMaterial(never_damage=True), loads, BEAM_DT)
    lp = model.loads.displacement
    j = int(np.flatnonzero(~np.asarray(model.free))[-1])
    for k in (1, 3):
        dt = k * BEAM_DT
        v = np.array([np.asarray(dy.prescribed_motion(model, n * dt, k)[1])[j] for n in range(40)])
        np.testing.assert_allclose(np.sum(v * dt), float(lp(39 * dt + BEAM_DT)[j] - lp(BEAM_DT - dt)[j]), rtol=1e-9)
        np.testing.assert_allclose(v[7], float((lp(7 * dt + BEAM_DT)[j] - lp(7 * dt + BEAM_DT - dt)[j]) / dt),
                                   rtol=1e-12)


def test_step_multiple_costs_little_accuracy(block):
    """An undamped elastic vibration (2e-6 m at 2.5 kHz, ramped in over a period) in a 10-mode POD
    basis of the damped run: Eq. 24 against the full run is 0.63 % at k = 1 and stays within 20 % of
    that at k = 3 (0.71 %; with the driven face leading by k base steps it was 11 %)."""
    from jaxdem_pod.app import metrics

    fixed = sp.spheres_near_plane(block, "y", -0.05, 7e-3)
    driven = sp.spheres_near_plane(block, "y", 0.05, 7e-3)
    probe = sp.nearest_sphere(block, (0.0, 0.0, 0.0))
    material = cpm.CpmMaterial(eps_crack_onset=1e-2)
    loads = ld.LoadBuilder(block.n_spheres).fix(fixed).sine(driven, (0, 0, 1), 8e-6, 2.5e3, ramp_periods=1).build()
    undamped, _ = md.build_model(block, material, loads, BEAM_DT, damping=0.0)
    damped, _ = md.build_model(block, material, loads, BEAM_DT, damping=0.3)
    cmap = dy.full_map(undamped)

    def rec(stride):
        return dy.make_recorder(block.n_spheres, [probe], [driven], field_stride=stride, energy=False)

    _, snaps, _ = dy.simulate(damped, cmap, dy.initial_state(damped, cmap), 1000, rec(1), chunk=500)
    _, full, _ = dy.simulate(undamped, cmap, dy.initial_state(undamped, cmap), 2400, rec(6), chunk=600)
    rmap = rom.reduced_map(undamped, pod.pod_basis(snaps.fields, np.asarray(undamped.free), n_modes=10))
    rmse = {}
    for k in (1, 3):
        _, red, _ = dy.simulate(undamped, rmap, dy.initial_state(undamped, rmap), 2400 // k, rec(6 // k), k=k,
                                chunk=600 // k)
        rmse[k] = metrics.rmse_percent(full.fields, red.fields)
    assert rmse[1] < 1.0
    assert rmse[3] < 1.2 * rmse[1]
