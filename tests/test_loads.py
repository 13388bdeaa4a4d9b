"""Prescribed motions: the raised-cosine start of a sine drive (load.ramp_periods), exact in full
and reduced runs and differentiable; the sudden start is unchanged."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import dynamics as dy, loads as ld, model as md, specimen as sp
from jaxdem_pod.reduced import rom

from conftest import BEAM_DT

A, F = 2e-6, 2.5e3


def _loads(n, driven, ramp):
    return ld.LoadBuilder(n).sine(driven, (0, 0, 1), A, F, ramp_periods=ramp).build()


def test_ramp_envelope_is_smooth_and_reaches_the_sine(block):
    driven = [0]
    # 1.25 periods: sin = 1 where the ramp ends, so a kink of the envelope would show in the velocity.
    loads = _loads(block.n_spheres, driven, 1.25)
    tau = 1.25 / F
    uz = jax.vmap(lambda t: loads.displacement(t)[2])
    vz = jax.vmap(jax.grad(lambda t: loads.displacement(t)[2]))
    assert float(loads.sine_ramp[0]) == pytest.approx(tau, rel=1e-15)
    # Starts at rest: value and velocity zero.
    assert float(uz(jnp.array([0.0]))[0]) == 0.0 and float(vz(jnp.array([0.0]))[0]) == 0.0
    # Hand value inside the ramp: t = tau / 4 -> r = 0.5 (1 - cos(pi / 4)).
    t = tau / 4
    assert float(uz(jnp.array([t]))[0]) == pytest.approx(A * 0.5 * (1 - np.cos(np.pi / 4)) * np.sin(2 * np.pi * F * t),
                                                       rel=1e-13)
    # After the ramp: the plain sine; value and velocity continuous at tau.
    after = np.linspace(tau, 5 * tau, 17)
    np.testing.assert_allclose(np.asarray(uz(jnp.asarray(after))), A * np.sin(2 * np.pi * F * after), rtol=0,
                               atol=1e-18)
    eps = 1e-9 * tau
    for f, scale in ((uz, A), (vz, A * 2 * np.pi * F)):
        lo, hi = (float(f(jnp.array([tau + s]))[0]) for s in (-eps, eps))
        assert abs(hi - lo) <= 1e-6 * scale


def test_no_ramp_is_the_sudden_start_bit_for_bit(block):
    sudden = _loads(block.n_spheres, [0, 1], 0.0)
    t = jnp.linspace(0, 3 / F, 50)
    u = jax.vmap(sudden.displacement)(t)
    ref = jnp.sin(2 * jnp.pi * sudden.sine_frequency * t[:, None]) @ sudden.sine_amplitude
    assert np.array_equal(np.asarray(u), np.asarray(ref))


def test_ramp_is_differentiable_in_its_length(block):
    loads = _loads(block.n_spheres, [0], 1.5)
    t = 0.4 / F

    def uz(tau):
        return loads.__class__(**{**loads.__dict__, "sine_ramp": jnp.array([tau])}).displacement(t)[2]

    tau = float(loads.sine_ramp[0])
    g = float(jax.grad(uz)(tau))
    h = 1e-6 * tau
    fd = (float(uz(tau + h)) - float(uz(tau - h))) / (2 * h)
    assert np.isfinite(g) and g == pytest.approx(fd, rel=1e-6)


@pytest.mark.parametrize("order", ["full", "reduced"])
def test_runs_follow_the_ramped_drive_exactly(block, material, order):
    fixed = sp.spheres_near_plane(block, "y", float(block.positions[:, 1].min()), 7e-3)
    driven = sp.spheres_near_plane(block, "y", float(block.positions[:, 1].max()), 7e-3)
    loads = ld.LoadBuilder(block.n_spheres).fix(fixed).sine(driven, (0, 0, 1), A, F, ramp_periods=1.0).build()
    model, _ = md.build_model(block, material, loads, BEAM_DT)
    if order == "full":
        cmap = dy.full_map(model)
    else:
        free = np.flatnonzero(np.asarray(model.free))
        basis = np.zeros((3 * block.n_spheres, 3))
        basis[free[:3], [0, 1, 2]] = 1.0
        cmap = rom.reduced_map(model, basis)
    rec = dy.make_recorder(block.n_spheres, [int(driven[0])], field_stride=5)
    _, r, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap), 300, rec)
    expected = np.stack([np.asarray(model.loads.displacement(n * BEAM_DT)) for n in r.field_steps])
    pres = ~np.asarray(model.free)
    # To round-off of the sine (evaluated inside the compiled scan here).
    np.testing.assert_allclose(r.fields[:, pres], expected[:, pres], rtol=0, atol=1e-14 * A)
    # The probe is a driven sphere: its recorded velocity starts at zero (no hammer blow).
    assert abs(r.probe_velocity[0, 0, 2]) < 1e-3 * A * 2 * np.pi * F
