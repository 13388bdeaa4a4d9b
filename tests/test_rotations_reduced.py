"""Everything else with rotations (issue 18 item 3): hyper-reduction, gradients, sweeps,
checkpoint resume, VTK output, the error estimate, and the energy-balance warning.

Specimen: the beam's block |y| <= 0.03 m (296 spheres, 1565 bonds, as tests/test_hyper.py and
test_gradients.py) with `rotations=True`: face y = -0.03 fixed (rotations held), face y = +0.03
driven along (1, 0, 1) at 2.5 kHz, so the free spheres roll (probe |omega| ~ 1 rad/s at 1e-6 m,
~ 20 rad/s at 3e-5 m). The long runs (hyper-reduction, gradients, estimate) are slow tests.
"""
import base64
import dataclasses
import functools
import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.app import io, metrics, vtk
from jaxdem_pod.app.config import load_config
from jaxdem_pod.app.experiments import Context, case_result
from jaxdem_pod.dem import cpm, dynamics as dy, energy, loads as ld, model as md, specimen as sp
from jaxdem_pod.reduced import adaptive, estimate, hyper, hyper_stretch, pod, rom
from jaxdem_pod.studies import calibrate, grad as gr, sweep

from conftest import BEAM_DT, sub_block
from test_reliability import BEAM

HALF = 0.03  # m


def rotating_block(beam, material, amplitude=3e-5, damping=0.0):
    """(model, driven face, probe) of the rotating block (module docstring), drive amplitude in m."""
    spec = sub_block(beam, HALF)
    fixed = sp.spheres_near_plane(spec, "y", -HALF, 7e-3)
    driven = sp.spheres_near_plane(spec, "y", HALF, 7e-3)
    loads = ld.LoadBuilder(spec.n_spheres).fix(fixed).sine(driven, (1.0, 0.0, 1.0), amplitude, 2.5e3).build()
    model, _ = md.build_model(spec, material, loads, BEAM_DT, damping=damping, rotations=True)
    return model, driven, sp.nearest_sphere(spec, (0.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def block(beam, material):
    return rotating_block(beam, material)


@pytest.fixture(scope="module")
def cluster():
    """Four bonded spheres (r = 1 mm, six bonds of 2.2 mm), undamped, dt 2e-7 s: sphere 0 fixed
    (rotations held), sphere 3 driven along (1, 0, 1) with 1e-8 m at 20 kHz (elastic), spheres 1
    and 2 free; a cheap rotating model for the default tests."""
    a = 2.2e-3
    x = np.array([[0.0, 0.0, 0.0], [a, 0.0, 0.0], [a / 2, a * np.sqrt(3) / 2, 0.0],
                  [a / 2, a / (2 * np.sqrt(3)), a * np.sqrt(2.0 / 3.0)]])
    loads = ld.LoadBuilder(4).fix([0]).sine([3], (1.0, 0.0, 1.0), 1e-8, 2e4).build()
    model, _ = md.build_model(sp.Specimen(positions=x, radii=np.full(4, 1e-3)), cpm.CpmMaterial(), loads, 2e-7,
                              damping=0.0, rotations=True)
    assert model.bonds.size == 6
    return model


def _pod(model, n_steps, n_modes, every=5):
    """n_modes POD modes (6N rows: u, then r theta) of the model's damped (0.3) run."""
    damped = md.model_with_damping(model, 0.3)
    fm = dy.full_map(damped)
    _, snaps, _ = dy.simulate(damped, fm, dy.initial_state(damped, fm), n_steps,
                              dy.make_recorder(model.n_spheres, field_stride=every, energy=False))
    return pod.pod_basis(snaps.fields, np.asarray(model.free), n_modes=n_modes)


# -- hyper-reduction ------------------------------------------------------------------------------

def test_slot_contributions_with_torques_sum_to_reduced_force(cluster, rng):
    """sum_e g_e = Phi^T f with the torques' share (R_i^T T_i / r_i + R_j^T T_j / r_j) on a
    random 6-mode basis, at a random displacement and spin (on the block too: 3e-15 relative)."""
    model = cluster
    n6 = 6 * model.n_spheres
    basis = np.where(np.asarray(model.free)[:, None], np.linalg.qr(rng.normal(size=(n6, 6)))[0], 0.0)
    u, v = rng.normal(scale=1e-6, size=n6), rng.normal(scale=1e-2, size=n6)
    state = dy.initial_state(model, dy.full_map(model))

    @jax.jit
    def both(model, basis, u, v):
        f, _, _, (ob, oc) = dy.internal_force(model, u, v, model.dt, state.bonds, state.contacts, 0)
        g = sum(hyper.slot_contributions(basis, s, o.force, o.torque).sum(0)
                for s, o in ((model.bonds, ob), (model.contacts, oc)))
        return f, g

    f, g = (np.asarray(a) for a in both(model, basis, u, v))
    ref = basis.T @ f
    torque_part = basis[3 * model.n_spheres:].T @ f[3 * model.n_spheres:]
    assert np.abs(torque_part).max() > 1e-4 * np.abs(ref).max()  # 6.6e-4 here: far above the tolerance
    np.testing.assert_allclose(g, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


@pytest.fixture(scope="module")
def hyper_case(block):
    model, driven, probe = block
    basis = _pod(model, 300, 6)
    rmap = rom.reduced_map(model, basis)
    rec = dy.make_recorder(model.n_spheres, [probe], [driven], field_stride=10, work=True)
    _, plain, _ = dy.simulate(model, rmap, dy.initial_state(model, rmap), 400, rec)
    g = hyper.training_contributions(model, rmap, rmap.basis, dy.initial_state(model, rmap), 400, 5)

    def run(sampling):
        sub = hyper.sub_model(model, rmap, sampling, [probe])
        _, r, _ = dy.simulate(sub.model, sub.cmap, dy.initial_state(sub.model, sub.cmap), 400, sub.recorder(rec))
        return sub, r, hyper.full_fields(model, rmap, sub, r)
    return dict(model=model, plain=plain, g=g, run=run)


@pytest.mark.slow
def test_hyper_reduction_with_rotations(hyper_case):
    """Every slot at weight 1: the sub-model run is the plain rotating reduced run to round-off
    (fields [u; r theta], probe, angular velocity, energies). ECSW at 1e-3 (231 of 1565 bonds
    when measured): fields within 3.1e-4, probe within 2.8e-4, probe omega within 3.5e-3 of the
    plain run's largest value."""
    plain, run = hyper_case["plain"], hyper_case["run"]
    _, rec, fields = run(hyper.fit_weights(hyper_case["g"], 0.0))
    np.testing.assert_allclose(fields, plain.fields, rtol=0, atol=1e-10 * np.abs(plain.fields).max())
    for name in ("probe_displacement", "probe_angular_velocity", "kinetic_energy", "rotational_kinetic_energy",
                 "bond_energy", "group_force", "load_work"):
        ref = getattr(plain, name)
        np.testing.assert_allclose(getattr(rec, name), ref, rtol=0, atol=1e-10 * np.abs(ref).max(), err_msg=name)
    sampling = hyper.fit_weights(hyper_case["g"], 1e-3)
    sub, rec, fields = run(sampling)
    assert sub.n_bonds < hyper_case["model"].bonds.size / 4
    rel = lambda a, b: np.abs(a - b).max() / np.abs(b).max()  # noqa: E731
    assert rel(fields, plain.fields) < 1e-3
    assert rel(rec.probe_displacement, plain.probe_displacement) < 1e-3
    assert rel(rec.probe_angular_velocity, plain.probe_angular_velocity) < 1e-2
    assert rec.kinetic_energy.max() < 1.05 * plain.kinetic_energy.max()


def test_recorded_slot_forces_train_like_a_replay_with_torques(block):
    """The training set of a hyper-reduced mode update (`contributions_from_forces`, from the
    recorded slot rows F, T_i / r_i, T_j / r_j) equals the replay's (`training_contributions`,
    `slot_contributions` with the torques) step by step, and sums to Phi^T f; the torques' share
    is far above round-off."""
    model, driven, probe = block
    basis = np.asarray(_pod(model, 100, 6).modes)
    cmap = dy.full_map(model)
    rec = dy.make_recorder(model.n_spheres, [probe], [driven], field_stride=1, energy=False, slot_forces=True)
    state = dy.initial_state(model, cmap)
    _, r, _ = dy.simulate(model, cmap, state, 40, rec)
    assert r.slot_forces.shape == (40, model.bonds.size + model.contacts.size, 9)
    got = hyper_stretch.contributions_from_forces(model, basis, r.slot_forces, 40)
    ref = hyper.training_contributions(model, cmap, basis, state, 40, 1)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    no_torque = hyper_stretch.contributions_from_forces(model, basis, np.concatenate(
        [r.slot_forces[:, :, :3], np.zeros_like(r.slot_forces[:, :, 3:])], axis=2), 40)
    assert np.abs(got - no_torque).max() > 1e-6 * np.abs(ref).max()


@pytest.mark.slow
@pytest.mark.parametrize("rotations", [True, False])
def test_hyper_reduced_mode_updates_follow_the_plain_ones(beam, material, rotations):
    """Cyclic mode updates on the block (two cycles of 300 steps, 100 snapshots, 6 modes), plain and
    hyper-reduced (ECSW 1e-3; the boundary bonds and the damage zone exact, ~100 of the 1565 bonds
    sampled): the hyper-reduced run follows the plain one. Measured: displacements within 3.3e-2
    (1.1e-2 without rotations) and r theta within 0.17 of their largest value, the same at ECSW
    1e-2; up to the end of the first hyper-reduced stretch r theta is within 2e-2 of its largest value,
    the rest comes after the first switch back, from the frozen slots' one-step catch-up
    (`hyper_stretch._catch_up`: 10 % of the shear strain's change wrong with rotations, 4 % without)."""
    spec = sub_block(beam, HALF)
    fixed = sp.spheres_near_plane(spec, "y", -HALF, 7e-3)
    driven = sp.spheres_near_plane(spec, "y", HALF, 7e-3)
    loads = ld.LoadBuilder(spec.n_spheres).fix(fixed).sine(driven, (1.0, 0.0, 1.0), 3e-5, 2.5e3).build()
    model, _ = md.build_model(spec, material, loads, BEAM_DT, damping=0.0, rotations=rotations)
    probe = sp.nearest_sphere(spec, (0.0, 0.0, 0.0))
    rec = dy.make_recorder(model.n_spheres, [probe], [driven], field_stride=10, energy=False)
    state = dy.initial_state(model, dy.full_map(model))
    run = functools.partial(adaptive.run_cyclic, model, state, 600, rec, cycle_steps=300, n_snapshots=100, n_modes=6)
    plain = run()
    stretches = hyper_stretch.HyperStretches(model, 1e-3, keep_spheres=[probe])
    hyp = run(hyper_reduction=stretches)
    assert len(stretches.history) == 2
    assert all(h["sampled"] < model.bonds.size / 10 and h["residual"] <= 1e-3 for h in stretches.history)
    n = model.n_spheres
    f, ref = hyp.recording.fields, plain.recording.fields
    assert f.shape == ref.shape == (60, (6 if rotations else 3) * n)
    rel = lambda a, b: np.abs(a - b).max() / np.abs(b).max()  # noqa: E731
    assert 0.0 < rel(f[:, :3 * n], ref[:, :3 * n]) < (5e-2 if rotations else 2e-2)
    if rotations:
        assert 0.0 < rel(f[:, 3 * n:], ref[:, 3 * n:]) < 0.25
        first = hyp.recording.field_steps < 300  # the snapshots and the first hyper-reduced stretch
        assert rel(f[first, 3 * n:], ref[first, 3 * n:]) < 2e-2


# -- gradients ------------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("kind", ["full", "reduced"])
def test_gradients_with_rotations_match_central_differences(beam, kind):
    """jax.grad of the calibration loss (`calibrate.probe_loss`, probe z history, 200 steps) of the
    rotating block at 1e-6 m (no bond damages) vs central differences (relative step 1e-6):
    measured 1e-11 to 5e-10 relative for density, young, poisson and amplitude."""
    ref = {"density": 4370.0, "young": 2.61e10, "poisson": 0.2, "amplitude": 1.0}
    model, _, probe = rotating_block(beam, cpm.CpmMaterial(density=ref["density"], young=ref["young"]), 1e-6)
    basis = None if kind == "full" else _pod(model, 200, 5, every=1).modes
    p = lambda values: {k: jnp.float64(v) for k, v in values.items()}  # noqa: E731
    target = {"density": 1.05 * ref["density"], "young": 0.95 * ref["young"], "poisson": 0.21, "amplitude": 1.05}
    observed = gr.probe_history(p(target), model, gr.probe_recorder(model, [probe]), 200, chunk=50,
                                basis=basis)[:, 0, 2]
    loss = calibrate.probe_loss(model, probe, observed, 200, chunk=50, basis=basis)
    grad = jax.jit(jax.grad(loss))(p(ref))
    loss = jax.jit(loss)
    for name, value in ref.items():
        h = 1e-6 * value
        fd = (loss({**p(ref), name: p(ref)[name] + h}) - loss({**p(ref), name: p(ref)[name] - h})) / (2 * h)
        assert float(grad[name]) == pytest.approx(float(fd), rel=1e-6), name


# -- sweeps ---------------------------------------------------------------------------------------

@pytest.mark.slow  # ~5 s: two compilations
def test_vmapped_rotating_sweep_equals_looped_runs(cluster):
    """Two densities, full order: the vmapped batch equals the members run one by one, rotations
    and energy records included."""
    model = cluster
    models = sweep.material_batch(model, density=(4000.0, 5200.0))
    cmaps = [dy.full_map(m) for m in models]
    states = [dy.initial_state(m, c) for m, c in zip(models, cmaps)]
    rec = dy.make_recorder(4, [1], [[3]], field_stride=10, work=True)
    _, batch, _ = sweep.run_batch(models, cmaps, states, 60, rec, chunk=30)
    for m, c, s, r in zip(models, cmaps, states, batch):
        _, single, _ = dy.simulate(m, c, s, 60, rec, chunk=30)
        for name in ("fields", "probe_displacement", "probe_angular_velocity", "kinetic_energy",
                     "rotational_kinetic_energy", "bond_energy", "group_force", "load_work"):
            x, y = getattr(r, name), getattr(single, name)
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-10 * np.abs(y).max(), err_msg=name)
        assert np.abs(single.probe_angular_velocity).max() > 0.1  # rad/s: the spheres do rotate


# -- checkpoints ----------------------------------------------------------------------------------

def test_checkpointed_rotating_run_resumes_bit_for_bit(cluster, tmp_path, monkeypatch):
    """`Context.simulate` with a checkpoint after every 50-step chunk, stopped after the second
    checkpoint and resumed: the recording (fields [u; r theta], omega, energies) equals an
    uninterrupted run's bit for bit."""
    model = cluster
    cfg = load_config(BEAM, ["time.chunk=50", "run.checkpoint_every=1"])
    rec = dy.make_recorder(4, [1], [[3]], field_stride=10, work=True)
    cmap = dy.full_map(model)

    def run(out, resume=False):
        ctx = Context(cfg, out, None, ["rot"], resume=resume, progress=False)
        try:
            return ctx.simulate("rot", model, cmap, dy.initial_state(model, cmap), 200, rec)[1]
        finally:
            ctx.abort("stopped")  # keeps the checkpoints (ResultsWriter.abort)

    reference = run(tmp_path / "ref")
    saved = io.save_checkpoint

    class Stop(Exception):
        pass

    def stop_after_two(writer, name, arrays, attrs):
        saved(writer, name, arrays, attrs)
        if attrs["done"] >= 100:
            raise Stop

    monkeypatch.setattr(io, "save_checkpoint", stop_after_two)
    with pytest.raises(Stop):
        run(tmp_path / "run")
    monkeypatch.setattr(io, "save_checkpoint", saved)
    resumed = run(tmp_path / "run", resume=True)
    for name in ("steps", "fields", "probe_displacement", "probe_angular_velocity", "kinetic_energy",
                 "rotational_kinetic_energy", "bond_energy", "load_work", "group_force"):
        np.testing.assert_array_equal(getattr(resumed, name), getattr(reference, name), err_msg=name)
    assert reference.fields.shape == (20, 6 * model.n_spheres)


# -- VTK ------------------------------------------------------------------------------------------

def _point_data(path):
    piece = ET.parse(path).getroot().find("UnstructuredGrid/Piece")
    out = {}
    for a in piece.find("PointData"):
        raw = base64.b64decode(a.text)
        out[a.get("Name")] = np.frombuffer(raw[8:], "<f8").reshape(-1, int(a.get("NumberOfComponents")))
    return out


def test_vtk_writes_the_rotation_vector(tmp_path, rng):
    """A case with `extra/rotation_fields` (r theta) gets the point data `rotation` = theta (rad)."""
    cfg = load_config(BEAM, [])
    ctx = Context(cfg, tmp_path, None, ["rot"], vtk=True, progress=False)
    spec = sp.load_packing(cfg.specimen.path)
    n, frames = spec.n_spheres, 2
    r_theta = rng.normal(scale=1e-6, size=(frames, n, 3))
    result = io.CaseResult(time=np.zeros(1), probe_displacement=np.zeros((1, 3)), probe_velocity=np.zeros((1, 3)),
                           probe_acceleration=np.zeros((1, 3)), kinetic_energy=np.zeros(1),
                           fields=rng.normal(scale=1e-6, size=(frames, n, 3)), field_steps=np.array([0, 10]),
                           extra={"rotation_fields": r_theta}, wall_time_s=0.0, compile_time_s=0.0)
    ctx.write("rot", result)
    ctx.finish()
    data = _point_data(tmp_path / "vtk" / f"{cfg.name}_rot" / "rot_0001.vtu")
    np.testing.assert_array_equal(data["rotation"], r_theta[1] / spec.radii[:, None])
    np.testing.assert_array_equal(data["displacement"], result.fields[1])


# -- the error estimate ---------------------------------------------------------------------------

def test_block_jacobi_with_rotations_inverts_the_diagonal_blocks(cluster):
    """The estimate's preconditioner of a rotating model: [2N, 3, 3], the inverses of the 3x3
    diagonal blocks of the dense tangent stiffness (24 unit columns), translations then r theta;
    zero on the prescribed spheres 0 and 3 (translations and rotations held)."""
    n = cluster.n_spheres
    inv = np.asarray(estimate.block_jacobi(cluster))
    assert inv.shape == (2 * n, 3, 3)
    state = dy.initial_state(cluster, dy.full_map(cluster))
    u, v, _ = dy.force_inputs(cluster, dy.full_map(cluster), state)
    op = rom.stiffness_operator(cluster, state, u, v, cluster.dt)  # the whole force's tangent, column by column
    k = np.stack([np.asarray(op(jnp.asarray(c))) for c in np.eye(6 * n)])  # row c: K e_c
    # W = I: the form is K itself (K^T = k; K is not exactly symmetric with rotations).
    np.testing.assert_allclose(estimate.stiffness_form(cluster, np.eye(6 * n), estimate.rest_histories(cluster)),
                               k.T, rtol=0, atol=1e-12 * np.abs(k).max())  # the slots' tangents, 9 products
    for b in range(2 * n):
        sphere = b % n
        if sphere in (0, 3):
            np.testing.assert_array_equal(inv[b], 0.0)
            continue
        blk = k[3 * b: 3 * b + 3, 3 * b: 3 * b + 3]
        blk = 0.5 * (blk + blk.T)
        assert np.linalg.cond(blk) < 1e3  # three bonds of different normals: no stiffless axis
        np.testing.assert_allclose(inv[b] @ blk, np.eye(3), atol=1e-10)


@pytest.mark.slow
def test_error_estimate_with_rotations_within_factor_three(block):
    """The rotating block (3e-5 m, undamped), 10 POD modes, 1000 steps at k = 1: the estimate from
    the reduced run alone within a factor 3 of the true Eq. 24 RMSE of the displacements."""
    model, driven, probe = block
    n = model.n_spheres
    basis = _pod(model, 600, 10)
    rec = dy.make_recorder(n, [probe], [driven], field_stride=10, energy=False, frame_forces=True)
    fm = dy.full_map(model)
    _, full, _ = dy.simulate(model, fm, dy.initial_state(model, fm), 1000, rec)
    rmap = rom.reduced_map(model, basis)
    final, red, _ = dy.simulate(model, rmap, dy.initial_state(model, rmap), 1000, rec)
    truth = metrics.rmse_percent(full.fields[:, : 3 * n], red.fields[:, : 3 * n])
    percent = estimate.error_estimate(model, rmap, red, (final.bonds, final.contacts))[1]
    assert 1 / 3 <= percent / truth <= 3, f"estimate {percent:.3g} %, true RMSE {truth:.3g} %"


# -- the energy balance ---------------------------------------------------------------------------

@pytest.mark.slow
def test_energy_balance_of_the_rotating_block(block):
    """The driven rotating block, 300 steps at 3e-5 m: undamped, some bonds yield in shear, so the
    dissipation grows from zero (D(299) = 0.44 W(299) measured), never below -6e-4 of the work
    (the first steps of the drive); with local damping 0.3 it is larger. No warning either way."""
    model, driven, probe = block
    rec = dy.make_recorder(model.n_spheres, [probe], [driven], field_stride=50, work=True)
    last = []
    for damping in (0.0, 0.3):
        m = md.model_with_damping(model, damping)
        cmap = dy.full_map(m)
        work, dissipation, bad = dy.simulate(m, cmap, dy.initial_state(m, cmap), 300, rec)[1].energy_balance()
        assert bad is None
        assert dissipation.min() > -1e-3 * work.max()
        last.append(dissipation[-1] / work[-1])
    assert 0 < last[0] < last[1]


def test_energy_balance_flags_created_energy(cluster, capsys):
    """A bond left with 200 times the yield strain y/G as 'elastic' shear strain (what YADE's return
    keeps once the slip per step exceeds y/G, docs/rotations.md 7.2) pushes its spheres with the
    capped force over the whole excess: the kinetic energy passes the bond energy it started with,
    with no work done (the driven sphere at rest). The balance flags it, the results case stores
    the step and the app warns on stderr; the cluster at rest does not."""
    model = dataclasses.replace(cluster, loads=dataclasses.replace(cluster.loads,
                                                                   sine_amplitude=0 * cluster.loads.sine_amplitude))
    cmap = dy.full_map(model)
    rec = dy.make_recorder(4, [1], [[3]], field_stride=10, work=True)
    at_rest = dy.simulate(model, cmap, dy.initial_state(model, cmap), 200, rec)[1]
    assert at_rest.energy_balance()[2] is None
    const = dy.contact_constants(model)
    excess = 200 * float(const.cohesion) / float(const.shear)
    state = dy.initial_state(model, cmap)
    eps_t = state.bonds.eps_t
    state = dataclasses.replace(state, bonds=dataclasses.replace(state.bonds, eps_t=(eps_t[0], eps_t[1] + excess,
                                                                                     eps_t[2])))
    _, created, _ = dy.simulate(model, cmap, state, 200, rec)
    work, dissipation, bad = created.energy_balance()
    assert np.abs(work).max() == 0.0
    assert created.kinetic_energy.max() > 10 * created.bond_energy[0]
    assert bad is not None and bad < 200
    result = case_result(created, {})
    assert result.attrs["energy_balance_violation_step"] == bad
    np.testing.assert_array_equal(result.extra["dissipation"], dissipation)
    assert case_result(at_rest, {}).attrs["energy_balance_violation_step"] == -1
    Context.warn_energy("pair", case_result(at_rest, {}))
    assert capsys.readouterr().err == ""
    Context.warn_energy("pair", result)
    assert f"warning: pair: the stored energy (kinetic + bond) exceeds the work of the loads from step {bad} " \
        in capsys.readouterr().err


def test_energy_balance_holds_for_the_driven_cluster(cluster):
    """The driven cluster (elastic, undamped, 400 steps): the work of the loads equals the kinetic
    plus bond energy to 4e-4 of the work (dem.energy); with local damping 0.3 the dissipation is
    positive and far larger. No warning."""
    rec = dy.make_recorder(4, [1], [[3]], field_stride=10, work=True)
    spread = []
    for damping in (0.0, 0.3):
        m = md.model_with_damping(cluster, damping)
        cmap = dy.full_map(m)
        r = dy.simulate(m, cmap, dy.initial_state(m, cmap), 400, rec)[1]
        work, dissipation, bad = r.energy_balance()
        assert bad is None and np.abs(r.probe_angular_velocity).max() > 0
        spread.append((np.abs(dissipation).max() / work.max(), dissipation[-1] / work.max()))
    assert spread[0][0] < 1e-3
    assert spread[1][1] > 30 * spread[0][0]


def test_results_case_gives_back_the_snapshot_fields(cluster):
    """A rotating results case keeps u in `fields` and r theta in extra; `state_fields` gives the
    recording's [u; r theta] back exactly (the plate's pooled snapshots are read this way)."""
    from jaxdem_pod.app.experiments import state_fields
    cmap = dy.full_map(cluster)
    rec = dy.simulate(cluster, cmap, dy.initial_state(cluster, cmap), 40,
                      dy.make_recorder(4, [1], [[3]], field_stride=10))[1]
    result = case_result(rec, {"wall_time_s": 0.0, "compile_time_s": 0.0})
    assert np.asarray(result.fields).reshape(len(result.fields), -1).shape[1] == 12
    assert np.abs(rec.fields[:, 12:]).max() > 0  # the spheres did rotate
    np.testing.assert_array_equal(state_fields(result), rec.fields)
