"""The torques of the rotating law (`cpm.slot_force`) and their assembly (`assembly.scatter_forces`):
the generalised force of each rotation r theta is the sum of its slots' T / r with
T = (r - pen / 2) n x A sigma_T (docs/rotations.md 2.5), the same from the permanent-bond law and
from the general law (which takes them from the kept history), on the 489-sphere block in a
random sheared, spinning state."""
import numpy as np
import jax
import jax.numpy as jnp
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import contacts, cpm, dynamics as dy, loads as ld, model as md
from jaxdem_pod.dem import slots as sl

from conftest import BEAM_DT


def test_slot_force_hand_values():
    # One slot along x, r_i = 1 mm, r_j = 2 mm, centres 2.9 mm apart (pen 0.1 mm), A = 2 mm^2.
    slots = sl.Slots(i=jnp.array([0]), j=jnp.array([1]), sep0=(jnp.array([2.9e-3]), jnp.zeros(1), jnp.zeros(1)),
                     r_sum=jnp.array([3e-3]), area=jnp.array([2e-6]))
    spin = sl.SlotSpin(spin_i=sl.zeros3(1), spin_j=sl.zeros3(1), inv_r_i=jnp.array([1e3]), inv_r_j=jnp.array([5e2]))
    n = (jnp.ones(1), jnp.zeros(1), jnp.zeros(1))
    force, (ti, tj) = cpm.slot_force(slots, n, jnp.array([1e6]), (jnp.zeros(1), jnp.array([3e5]), jnp.zeros(1)),
                                     jnp.array([2.9e-3]), spin)
    np.testing.assert_allclose(np.ravel(sl.stack3(force)), [2.0, 0.6, 0.0], rtol=1e-15)
    # n x (A sigma_T) = (0, 0, 0.6 N); arms r - pen / 2 = 0.95 mm and 1.95 mm, divided by r.
    np.testing.assert_allclose(np.ravel(sl.stack3(ti)), [0.0, 0.0, 0.6 * 0.95], rtol=1e-14)
    np.testing.assert_allclose(np.ravel(sl.stack3(tj)), [0.0, 0.0, 0.6 * 1.95 / 2.0], rtol=1e-14)
    assert cpm.slot_force(slots, n, jnp.array([1e6]), sl.zeros3(1), jnp.array([2.9e-3]), spin)[1][0][2][0] == 0.0


@pytest.fixture(scope="module")
def spinning(block, material):
    # build_model's bonds without its late-contact search (seconds, and no contact is live here).
    x, r = block.positions, block.radii
    law = cpm.LawOptions()
    model = dy.Model(x0=x, radii=r, volumes=4.0 / 3.0 * np.pi * r ** 3, material=material, law=law,
                     bonds=contacts.bond_slots(block, 1.5), contacts=sl.pad_slots(sl.make_slots(x, r, [], []), 16),
                     loads=ld.with_rotations(ld.LoadBuilder(block.n_spheres).build()), dt=BEAM_DT, damping=0.0,
                     bond_law=cpm.select_law(material, law, cpm.mix_materials(material)), rotations=True)
    rng = np.random.default_rng(3)
    q = jnp.asarray(2e-6 * rng.standard_normal(6 * block.n_spheres))
    qdot = jnp.asarray(5e-2 * rng.standard_normal(6 * block.n_spheres))
    st = dy.initial_state(model, dy.full_map(model))
    return model, q, qdot, st


_force = jax.jit(lambda m, q, v, s: dy.internal_force(m, q, v, m.dt, s.bonds, s.contacts, s.n))


def test_rotation_forces_are_torques_over_radii(spinning):
    model, q, qdot, st = spinning
    assert model.bond_law.permanent
    f, bonds, _, (out, _) = _force(model, q, qdot, st)
    n_s = model.n_spheres
    i, j = np.asarray(model.bonds.i), np.asarray(model.bonds.j)
    r = np.asarray(model.radii)
    x = np.asarray(model.x0) + np.asarray(q[:3 * n_s]).reshape(-1, 3)
    sep = x[j] - x[i]
    d = np.linalg.norm(sep, axis=1)
    nrm = sep / d[:, None]
    moment = np.cross(nrm, np.asarray(model.bonds.area)[:, None] * np.asarray(sl.stack3(out.sigma_t)))
    half_pen = 0.5 * (r[i] + r[j] - d)
    ref = np.zeros((n_s, 3))
    np.add.at(ref, i, (r[i] - half_pen)[:, None] * moment / r[i][:, None])
    np.add.at(ref, j, (r[j] - half_pen)[:, None] * moment / r[j][:, None])
    got = np.asarray(f[3 * n_s:]).reshape(-1, 3)
    assert np.abs(ref).max() > 1e-3 * np.abs(np.asarray(f[:3 * n_s])).max()  # the shear really turns the spheres
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_general_law_torques_equal_permanent(spinning):
    model, q, qdot, st = spinning
    f_p, b_p, _, _ = _force(model, q, qdot, st)
    f_g, b_g, _, _ = _force(md.with_general_law(model), q, qdot, st)
    scale = np.abs(np.asarray(f_p)).max()
    assert np.abs(np.asarray(f_g) - np.asarray(f_p)).max() <= 1e-14 * scale
    np.testing.assert_allclose(np.asarray(sl.stack3(b_g.eps_t)), np.asarray(sl.stack3(b_p.eps_t)), rtol=0,
                               atol=1e-14 * np.abs(np.asarray(sl.stack3(b_p.eps_t))).max())
