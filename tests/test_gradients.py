"""Derivatives through the chunked scan (studies.grad), full order and reduced.

Specimen: the beam's spheres with |y| <= 0.03 m (296 spheres), face y = -0.03 fixed, face
y = +0.03 driven along z at 2.5 kHz, 200 steps of the beam's dt. The amplitude (1e-6 m, bond
strains ~1e-5 < eps0 = 1e-4) is small enough that no bond damages, so the loss is smooth and
central differences converge; with damage the loss is only piecewise smooth (docs/gradients.md).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import cpm, dynamics as dy, loads as ld, model as md, specimen as sp
from jaxdem_pod.reduced import pod
from jaxdem_pod.studies import grad as gr

from conftest import BEAM_DT, sub_block

STEPS, CHUNK, AMPLITUDE = 200, 50, 1e-6
REF = {"density": 4370.0, "young": 2.61e10, "amplitude": 1.0}
# Central differences with a relative step 1e-6: truncation O(h^2) ~ 1e-12 relative, round-off
# ~ eps_64 / h ~ 1e-10 relative, both far below the 1e-5 tolerance.
FD_STEP = 1e-6


@pytest.fixture(scope="module")
def small():
    spec = sub_block(sp.load_packing("beam"), 0.03)
    fixed = sp.spheres_near_plane(spec, "y", -0.03, 7e-3)
    driven = sp.spheres_near_plane(spec, "y", 0.03, 7e-3)
    loads = ld.LoadBuilder(spec.n_spheres).fix(fixed).sine(driven, (0.0, 0.0, 1.0), AMPLITUDE, 2.5e3).build()
    material = cpm.CpmMaterial(density=REF["density"], young=REF["young"])
    model, _ = md.build_model(spec, material, loads, BEAM_DT)
    probe = sp.nearest_sphere(spec, np.zeros(3))
    recorder = gr.probe_recorder(model, [probe])
    # Reduced basis from a damped run at the reference values (5 modes); it also shows no damage.
    damped = md.model_with_damping(model, 0.3)
    cmap = dy.full_map(damped)
    _, rec, _ = dy.simulate(damped, cmap, dy.initial_state(damped, cmap), STEPS,
                            dy.make_recorder(spec.n_spheres, [probe], field_stride=1))
    assert rec.damage[:, 1].max() == 0.0
    basis = pod.pod_basis(rec.fields, np.asarray(model.free), n_modes=5).modes
    # Target: the reference run at 5% other values, so the misfit and its gradient are non-zero.
    target = {"density": 1.05 * REF["density"], "young": 0.95 * REF["young"], "amplitude": 1.05}
    observed = {name: gr.probe_history(_p(target), model, recorder, STEPS, chunk=CHUNK, basis=b)[:, 0, 2]
                for name, b in (("full", None), ("reduced", basis))}
    return model, recorder, basis, observed


def _p(values):
    return {k: jnp.float64(v) for k, v in values.items()}


def _loss(small, kind, checkpoint=True):
    model, recorder, basis, observed = small
    b = basis if kind == "reduced" else None

    def loss(params):
        h = gr.probe_history(params, model, recorder, STEPS, chunk=CHUNK, basis=b, checkpoint=checkpoint)
        return gr.relative_l2(h[:, 0, 2], observed[kind])
    return loss


@pytest.fixture(scope="module", params=["full", "reduced"])
def derivatives(request, small):
    """Reverse-mode gradient, forward-mode directional derivatives and the jitted loss."""
    loss = _loss(small, request.param)
    p0 = _p(REF)
    grad = jax.jit(jax.grad(loss))(p0)
    jvp = jax.jit(lambda t: jax.jvp(loss, (p0,), (t,))[1])
    return request.param, jax.jit(loss), grad, jvp


@pytest.mark.parametrize("name", ["density", "young", "amplitude"])
def test_reverse_mode_matches_central_differences(derivatives, name):
    kind, loss, grad, _ = derivatives
    p0 = _p(REF)
    h = FD_STEP * REF[name]
    fd = (loss({**p0, name: p0[name] + h}) - loss({**p0, name: p0[name] - h})) / (2 * h)
    assert abs(float(grad[name]) - float(fd)) <= 1e-5 * abs(float(fd)), (kind, name, float(grad[name]), float(fd))


def test_forward_mode_matches_reverse_mode(derivatives):
    kind, _, grad, jvp = derivatives
    for name in REF:
        tangent = {k: jnp.float64(1.0 if k == name else 0.0) for k in REF}
        fwd = float(jvp(tangent))
        assert abs(fwd - float(grad[name])) <= 1e-9 * abs(fwd), (kind, name, fwd, float(grad[name]))


def test_checkpointed_gradient_equals_plain(small):
    p0 = _p(REF)
    with_ckpt = jax.jit(jax.grad(_loss(small, "full", checkpoint=True)))(p0)
    plain = jax.jit(jax.grad(_loss(small, "full", checkpoint=False)))(p0)
    for name in REF:
        np.testing.assert_allclose(float(with_ckpt[name]), float(plain[name]), rtol=1e-12, atol=0)


def test_all_parameters_forward_and_reverse(small):
    """poisson, sigma_t and the initial displacements q0 too: jvp along a random direction of all
    parameters equals the reverse-mode gradient's projection on it."""
    model, recorder, _, observed = small
    n = 3 * model.n_spheres
    rng = np.random.default_rng(0)
    q0 = jnp.where(model.free, 1e-8 * jnp.asarray(rng.standard_normal(n)), 0.0)
    p0 = {**_p(REF), "poisson": jnp.float64(0.2), "sigma_t": jnp.float64(3.5e6), "q0": q0}
    # Tangent in relative units for the scalars (so every term contributes), m for q0.
    t = {k: jnp.float64(rng.standard_normal()) * v for k, v in p0.items() if k != "q0"}
    t["q0"] = jnp.where(model.free, 1e-8 * jnp.asarray(rng.standard_normal(n)), 0.0)

    def loss(params):
        h = gr.probe_history(params, model, recorder, STEPS, chunk=CHUNK)
        return gr.relative_l2(h[:, 0, 2], observed["full"])

    fwd = float(jax.jit(lambda t: jax.jvp(loss, (p0,), (t,))[1])(t))
    g = jax.jit(jax.grad(loss))(p0)
    rev = float(sum(jnp.sum(g[k] * t[k]) for k in p0))
    assert np.isfinite(float(jnp.sum(g["q0"] ** 2))) and float(jnp.sum(g["q0"] ** 2)) > 0
    assert abs(fwd - rev) <= 1e-9 * abs(fwd)


def test_history_needs_whole_chunks(small):
    model, recorder, _, _ = small
    with pytest.raises(ValueError, match="multiple"):
        gr.probe_history(_p(REF), model, recorder, 120, chunk=CHUNK)
