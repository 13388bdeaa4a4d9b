"""Hyper-reduction (ECSW over CPM slots, reduced.hyper): exactness at tolerance 0, the NNLS fit,
and a sampled run close to the plain reduced one on a small driven block of the beam."""
import numpy as np
import pytest
import scipy.optimize

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import cpm, dynamics as dy, loads as ld, model as md, specimen as sp
from jaxdem_pod.reduced import hyper, pod, rom

from conftest import BEAM_DT, sub_block

N_STEPS = 400
STRIDE = 10


@pytest.fixture(scope="module")
def case(beam, material):
    """Block |y| <= 0.03 m: face y = -0.03 fixed, y = +0.03 driven (3e-5 m, 2.5 kHz, along (1, 0, 1));
    6-mode basis from a damped (0.3) run; the plain undamped reduced run and its training replay."""
    spec = sub_block(beam, 0.03)
    n = spec.n_spheres
    fixed = sp.spheres_near_plane(spec, "y", -0.03, 7e-3)
    driven = sp.spheres_near_plane(spec, "y", 0.03, 7e-3)
    loads = ld.LoadBuilder(n).fix(fixed).sine(driven, (1.0, 0.0, 1.0), 3e-5, 2.5e3).build()
    model, _ = md.build_model(spec, material, loads, BEAM_DT, damping=0.0)
    damped = md.model_with_damping(model, 0.3)
    fm = dy.full_map(damped)
    _, snaps, _ = dy.simulate(damped, fm, dy.initial_state(damped, fm), 300, dy.make_recorder(n, field_stride=5))
    basis = pod.pod_basis(snaps.fields, np.asarray(model.free), n_modes=6)
    rmap = rom.reduced_map(model, basis)
    probe = sp.nearest_sphere(spec, (0.0, 0.0, 0.0))
    rec = dy.make_recorder(n, [probe], [driven], field_stride=STRIDE)
    _, plain, _ = dy.simulate(model, rmap, dy.initial_state(model, rmap), N_STEPS, rec)
    g = hyper.training_contributions(model, rmap, rmap.basis, dy.initial_state(model, rmap), N_STEPS, 5)
    return dict(model=model, rmap=rmap, probe=probe, rec=rec, plain=plain, g=g)


def _hyper_run(case, sampling):
    sub = hyper.sub_model(case["model"], case["rmap"], sampling, [case["probe"]])
    _, rec, _ = dy.simulate(sub.model, sub.cmap, dy.initial_state(sub.model, sub.cmap), N_STEPS,
                            sub.recorder(case["rec"]))
    return sub, rec, hyper.full_fields(case["model"], case["rmap"], sub, rec)


def test_contributions_sum_to_reduced_force(case, rng):
    """sum_e g_e = Phi^T f (paper Eq. 22) at a random displacement."""
    model, rmap = case["model"], case["rmap"]
    u = rng.normal(scale=1e-6, size=3 * model.n_spheres)
    state = dy.initial_state(model, rmap)
    f, _, _, (ob, oc) = dy.internal_force(model, u, 0 * u, model.dt, state.bonds, state.contacts, 0)
    g = (np.asarray(hyper.slot_contributions(rmap.basis, model.bonds, ob.force)).sum(0)
         + np.asarray(hyper.slot_contributions(rmap.basis, model.contacts, oc.force)).sum(0))
    np.testing.assert_allclose(g, np.asarray(rmap.basis.T @ f), rtol=1e-12, atol=1e-12 * np.abs(g).max())


def test_tolerance_zero_reproduces_plain_reduced_run(case):
    """All slots at unit weight: the sub-model run is the plain reduced run to round-off."""
    sampling = hyper.fit_weights(case["g"], 0.0)
    assert sampling.slots.size == case["g"].shape[1] and np.all(sampling.weights == 1.0)
    _, rec, fields = _hyper_run(case, sampling)
    plain = case["plain"]
    scale = np.abs(plain.fields).max()
    np.testing.assert_allclose(fields, plain.fields, rtol=0, atol=1e-10 * scale)
    for name in ("probe_displacement", "kinetic_energy", "bond_energy", "group_force"):
        ref = getattr(plain, name)
        np.testing.assert_allclose(getattr(rec, name), ref, rtol=0, atol=1e-10 * np.abs(ref).max(), err_msg=name)


def test_nnls_fit_meets_tolerance(case):
    """The ECSW fit reproduces the training reduced forces to the tolerance with few, non-negative weights."""
    g = case["g"]
    t, s, m = g.shape
    a = np.transpose(g, (0, 2, 1)).reshape(t * m, s)
    b = a.sum(axis=1)
    for tol in (1e-2, 1e-3):
        sampling = hyper.fit_weights(g, tol)
        assert np.all(sampling.weights > 0)
        res = np.linalg.norm(a[:, sampling.slots] @ sampling.weights - b) / np.linalg.norm(b)
        assert res <= tol * (1 + 1e-9)
        assert sampling.residual == pytest.approx(res, rel=1e-6)
        assert sampling.slots.size < s / 4


def test_shared_capacity_gives_one_program_and_the_same_run(case):
    """Sub-models of two fits (1e-2: 138 bonds, then 1e-3: 299) through one `hyper.Capacity` of
    margin 2.5: the first sets it to 2.5x its sizes, the second fits inside (the same array shapes:
    one compiled program); the padded sub-model runs as its own-size one to round-off; every slot
    at weight 1 does not fit and grows it to 2.5x its own sizes."""
    from jaxdem_pod.dem.driver import signature
    model, rmap, probe = case["model"], case["rmap"], case["probe"]
    coarse, fine = hyper.fit_weights(case["g"], 1e-2), hyper.fit_weights(case["g"], 1e-3)
    shared = hyper.Capacity(margin=2.5)
    a = shared.fit(model, rmap, coarse, [probe])
    first = shared.value
    assert first[0] == int(np.ceil(2.5 * np.sum(coarse.slots < model.bonds.size))) == a.model.bonds.size
    b = shared.fit(model, rmap, fine, [probe])
    assert shared.value == first and b.n_bonds > a.n_bonds
    assert signature(a.model, a.cmap) == signature(b.model, b.cmap)
    _, _, own_fields = _hyper_run(case, fine)
    _, padded, _ = dy.simulate(b.model, b.cmap, dy.initial_state(b.model, b.cmap), N_STEPS, b.recorder(case["rec"]))
    np.testing.assert_allclose(hyper.full_fields(model, rmap, b, padded), own_fields,
                               rtol=0, atol=1e-12 * np.abs(case["plain"].fields).max())
    every = hyper.fit_weights(case["g"], 0.0)
    shared.fit(model, rmap, every, [probe])
    assert shared.value[0] == int(np.ceil(2.5 * model.bonds.size)) > first[0]


def test_sparse_nnls_matches_scipy_optimum(rng):
    """Run to the end (tolerance 0) it is Lawson-Hanson: the optimum of scipy's nnls; with b in the
    cone of a few columns it stops at the tolerance."""
    a = rng.normal(size=(40, 120))
    b = rng.normal(size=40)
    w, res = hyper.sparse_nnls(a, b, 0.0)
    w_ref, r_ref = scipy.optimize.nnls(a, b)
    assert np.all(w >= 0)
    assert res * np.linalg.norm(b) == pytest.approx(r_ref, rel=1e-8)
    w_true = np.zeros(120)
    w_true[[3, 17, 60, 99]] = [1.0, 2.0, 0.5, 3.0]
    w, res = hyper.sparse_nnls(np.abs(a), np.abs(a) @ w_true, 1e-10)
    assert res <= 1e-10 and np.count_nonzero(w) <= 40


def test_sampled_run_close_to_plain_reduced_run(case):
    """ECSW at tolerance 1e-3: a fraction of the bonds, fields and probe within 1% of the plain reduced run,
    and the kinetic energy (which includes the prescribed spheres) bounded like the plain one's."""
    sampling = hyper.fit_weights(case["g"], 1e-3)
    sub, rec, fields = _hyper_run(case, sampling)
    plain = case["plain"]
    assert sub.n_bonds < case["model"].bonds.size / 4
    assert np.abs(fields - plain.fields).max() < 1e-2 * np.abs(plain.fields).max()
    assert np.abs(rec.probe_displacement - plain.probe_displacement).max() < 1e-2 * np.abs(plain.probe_displacement).max()
    assert rec.kinetic_energy.max() < 1.1 * plain.kinetic_energy.max()


def test_hyper_estimate_from_reduced_coordinates_matches_fields(case):
    """The hyper-reduced case's deviation from the plain run, computed from q at the sub-model's
    observed DOFs and the loads' part, is |u_h - u_p| / |u_h| of the full fields themselves; its
    frames the plain run lacks take the plain RMS."""
    import types

    from jaxdem_pod.app.estimates import hyper_estimated_error

    model, plain = case["model"], case["plain"]
    # The sampling (so the compiled program) of test_sampled_run_close_to_plain_reduced_run.
    sub, rec, fields = _hyper_run(case, hyper.fit_weights(case["g"], 1e-3))
    frames = plain.fields.shape[0]
    kept = np.delete(np.arange(frames), 3)  # frame 3 is missing from the plain case
    given = types.SimpleNamespace(fields=plain.fields[kept], field_steps=plain.field_steps[kept],
                                  error_estimate=np.linspace(1.0, 2.0, kept.size), attrs={"error_estimate_percent": 1.7})
    per_frame, attrs = hyper_estimated_error(given, sub, rec.fields, rec.field_steps, case["rmap"], np.asarray(model.free))
    u_h, u_p = fields.reshape(frames, -1), np.asarray(plain.fields).reshape(frames, -1)
    norm = np.linalg.norm(u_h, axis=1)
    dev = 100 * np.linalg.norm(u_h - u_p, axis=1) / np.where(norm > 0, norm, 1.0)
    assert dev[1:].max() > 1e-3  # the sampled run does deviate
    np.testing.assert_allclose(per_frame[kept[1:]], np.hypot(given.error_estimate[1:], dev[kept[1:]]), rtol=1e-8)
    assert per_frame[0] == 0.0 and norm[0] == 0.0  # at rest: skipped
    assert per_frame[3] == pytest.approx(1.7)  # no plain frame: the plain run's RMS
    assert attrs["error_estimate_percent"] == pytest.approx(np.sqrt(np.mean(per_frame[1:] ** 2)))
