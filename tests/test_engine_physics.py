"""Physics checks of the full-order engine: balance laws, energy, damping, symmetry, boundary
conditions and late contacts (cpm-law.md sections 3, 4, 6, 8; experiments.md conventions).

Energy bookkeeping used below. For the leapfrog scheme
    v(n+1/2) = v(n-1/2) + dt M^-1 f(u(n)),   u(n+1) = u(n) + dt v(n+1/2)
and a conservative linear force f = -K u, the quantity
    H(n) = 1/2 v(n-1/2)^T M v(n+1/2) + U(u(n))
is conserved *exactly*; the engine's recorded kinetic energy uses the on-step velocity
(v(n-1/2) + v(n+1/2)) / 2 instead, which differs from the shadow term by (dt a)^2 m / 8, so the
recorded K + U oscillates at O((omega dt)^2) without drifting. The CPM shear strain grows by
alpha = (r_i + r_j) / d times the tangential relative displacement over L0 (cpm-law 3.4), so the
shear spring's potential is A L0 |sigmaT|^2 / (2 G alpha), not A L0 |sigmaT|^2 / (2 G).
"""
import copy
import functools

import numpy as np
import jax
import jax.numpy as jnp
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import cpm, dynamics as dy, loads as ld, model as md, specimen as sp
from jaxdem_pod.dem import slots as sl
from jaxdem_pod.pytree import replace

from conftest import BEAM_DT, sub_block


def free_model(spec, material, damping=0.0, **kw):
    loads = ld.LoadBuilder(spec.n_spheres).build()
    model, cm = md.build_model(spec, material, loads, BEAM_DT, damping=damping, **kw)
    return model, cm, dy.full_map(model)


@pytest.fixture(scope="module")
def free_block(block, material):
    """The block with no loads at all, undamped: (model, contact manager, map). Built once (the
    pair search costs seconds); tests take copies of the stateful contact manager."""
    return free_model(block, material)


def driven_block_model(spec, material, direction):
    """Fixed face y = -0.05, face y = +0.05 driven along `direction` (3e-5 m at 2.5 kHz), damping 0.3."""
    n = spec.n_spheres
    fixed = sp.spheres_near_plane(spec, "y", -0.05, 7e-3)
    driven = sp.spheres_near_plane(spec, "y", 0.05, 7e-3)
    loads = ld.LoadBuilder(n).fix(fixed).sine(driven, direction, 3e-5, 2.5e3).build()
    model, cm = md.build_model(spec, material, loads, BEAM_DT, damping=0.3)
    return model, cm, driven


@pytest.fixture(scope="module")
def driven_block(block, material):
    return driven_block_model(block, material, (1.0, 0.0, 1.0))


def smooth_field(spec, amp):
    """A smooth (low-mode) displacement field of amplitude amp (m) on the block."""
    x = spec.positions
    L = np.ptp(x[:, 1])
    y = (x[:, 1] - x[:, 1].min()) / L
    q = np.zeros_like(x)
    q[:, 2] = amp * np.sin(np.pi * y)
    q[:, 0] = 0.3 * amp * np.cos(np.pi * y)
    q[:, 1] = 0.2 * amp * np.sin(2 * np.pi * y)
    return q.ravel()


@functools.partial(jax.jit, static_argnames="n_steps")
def _shadow_energy_scan(model, cmap, state, n_steps):
    const = dy.contact_constants(model)
    mass = model.dof_masses()
    rec = dy.make_recorder(model.n_spheres, [0], [], field_stride=1, energy=True)
    bonds = model.bonds

    def body(s, _):
        u = cmap.displacement(s.q)
        _, bh, _, (ob, _) = dy.internal_force(model, u, cmap.velocity(s.qdot), model.dt, s.bonds, s.contacts, s.n)
        u3 = u.reshape(-1, 3)
        sep = sl.stack3(bonds.sep0) + u3[bonds.j] - u3[bonds.i]
        alpha = bonds.r_sum / jnp.linalg.norm(sep, axis=1)
        e = ob.eps_n - bh.eps_n_pl
        u_b = bonds.area * bh.l0 * (0.5 * ob.sigma_n * e + 0.5 * jnp.sum(sl.stack3(ob.sigma_t) ** 2, axis=1) / (const.shear * alpha))
        s2, r = dy.leapfrog_step(model, cmap, rec, 1, s)
        k_sh = 0.5 * jnp.sum(jnp.where(cmap.free, mass * s.qdot * s2.qdot, 0.0))
        return s2, (k_sh + jnp.sum(jnp.where(ob.active, u_b, 0.0)), r["kinetic_energy"] + r["bond_energy"], r["damage"])

    return jax.lax.scan(body, state, None, length=n_steps)[1]


def shadow_energy_run(model, cmap, state, n_steps):
    """Runs n_steps engine steps (dy.leapfrog_step) and returns, per step,
    (shadow energy H with alpha-correct shear energy, recorded K + bond_energy, damage records).
    Only bonds are counted in H; the caller checks that no late contact is live."""
    return tuple(np.asarray(a) for a in _shadow_energy_scan(model, cmap, state, n_steps))


# --------------------------------------------------------------------------------------------
# Balance laws


def test_internal_force_sums_to_zero(block, free_block, rng):
    model, _, cmap = free_block
    st = dy.initial_state(model, cmap)
    n = block.n_spheres
    u = 1e-7 * rng.standard_normal(3 * n)
    v = 1e-2 * rng.standard_normal(3 * n)
    force = jax.jit(lambda u, v: dy.internal_force(model, u, v, model.dt, st.bonds, st.contacts, st.n)[0])
    f = force(jnp.asarray(u), jnp.asarray(v))
    f3 = np.asarray(f).reshape(n, 3)
    scale = np.abs(f3).sum()
    assert scale > 1e-3  # the bonds really are loaded (N)
    assert np.abs(f3.sum(axis=0)).max() <= 1e-13 * scale
    # Reference configuration: bonds are stress-free at creation, so no force at all.
    f0 = force(jnp.zeros(3 * n), jnp.zeros(3 * n))
    assert np.abs(np.asarray(f0)).max() == 0.0


def test_newton_third_law_pairwise(block, driven_block, rng):
    """F_ij = -F_ji: taking every bond with the opposite orientation (j, i) gives the same sphere
    forces (cpm-law 11.21), over a driven run with shear, damage and plastic sliding."""
    n = block.n_spheres
    model, _, _ = driven_block
    b = model.bonds
    swapped = replace(model, bonds=sl.make_slots(block.positions, block.radii, np.asarray(b.j), np.asarray(b.i)))
    cmap = dy.full_map(model)
    q0 = 1e-7 * rng.standard_normal(3 * n)
    # Along the engine's trajectory, both bond sets are evaluated with the same (u, v) and each
    # carries its own history, so only the orientation differs.
    st = dy.initial_state(model, cmap, q0=q0)
    h_s = dy.initial_state(swapped, cmap, q0=q0).bonds
    rec = dy.make_recorder(n, [0], [], field_stride=1, energy=False)

    def body(carry, _):
        s, h, h_s = carry
        lp = model.loads.displacement
        u = jnp.where(model.free, s.q, lp(s.n * model.dt))
        v = jnp.where(model.free, s.qdot, (lp((s.n + 1) * model.dt) - lp(s.n * model.dt)) / model.dt)
        f, h, _, _ = dy.internal_force(model, u, v, model.dt, h, s.contacts, s.n)
        f_s, h_s, _, _ = dy.internal_force(swapped, u, v, model.dt, h_s, s.contacts, s.n)
        s, r = dy.leapfrog_step(model, cmap, rec, 1, s)
        return (s, h, h_s), (f, f_s, r["damage"])

    run = jax.jit(lambda c: jax.lax.scan(body, c, None, length=400))
    _, (f, f_s, dmg) = run((st, st.bonds, h_s))
    f, f_s = np.asarray(f), np.asarray(f_s)
    assert np.asarray(dmg)[:, 1].max() > 0.0  # some bond is damaged: the nonlinear path is exercised
    err = np.abs(f - f_s).max(axis=1) / np.abs(f).max(axis=1)
    assert err.max() <= 1e-12, f"max relative difference {err.max():.2e}"


def test_momentum_conserved_free_specimen(block, free_block, material, rng):
    model, cm, cmap = free_block
    cm = copy.deepcopy(cm)
    n = block.n_spheres
    q0 = 1e-7 * rng.standard_normal(3 * n)
    qdot0 = 1.0 * rng.standard_normal(3 * n) + np.tile([1e-3, -2e-3, 5e-4], n)
    st = dy.initial_state(model, cmap, q0=q0, qdot0=qdot0)
    rec = dy.make_recorder(n, np.arange(n), [], field_stride=100, energy=False)
    st1, r, _ = dy.simulate(model, cmap, st, 500, rec, chunk=500, contact_manager=cm)
    m = block.radii ** 3 * (4 / 3) * np.pi * material.density
    v = r.probe_velocity  # [steps, N, 3] on-step velocities
    p = np.einsum("i,tik->tk", m, v)
    scale = np.einsum("i,tik->t", m, np.abs(v)).min()
    p0 = (m[:, None] * qdot0.reshape(n, 3)).sum(axis=0)
    p_end = (m[:, None] * np.asarray(st1.qdot).reshape(n, 3)).sum(axis=0)
    assert r.damage[:, 1].max() > 0.0  # the run is nonlinear (bonds damaged)
    assert np.abs(p - p0).max() <= 1e-12 * scale
    assert np.abs(p_end - p0).max() <= 1e-12 * scale


# --------------------------------------------------------------------------------------------
# Energy


@pytest.mark.parametrize("field", ["random", "smooth"])
def test_undamped_energy_conserved_block(block, free_block, rng, field):
    """10,000 undamped steps of free vibration, no damage.

    - recorded K + bond_energy: no drift (mean of the last 1000 steps vs the first 1000) > 0.1%;
    - the exact leapfrog invariant H (shadow kinetic energy, alpha-correct shear energy) is
      constant to 1e-5 relative; this is what makes the check sensitive to a force that is not
      conservative or an integrator that is not symplectic.
    """
    model, _, cmap = free_block
    n = block.n_spheres
    q0 = 1e-8 * rng.standard_normal(3 * n) if field == "random" else smooth_field(block, 1e-8)
    h, e_rec, dmg = shadow_energy_run(model, cmap, dy.initial_state(model, cmap, q0=q0), 10_000)
    assert dmg[:, 1].max() == 0.0 and dmg[:, 2].max() == 0.0  # elastic, no late contacts
    mean = e_rec.mean()
    drift = abs(e_rec[-1000:].mean() - e_rec[:1000].mean()) / mean
    assert drift < 1e-3, f"recorded energy drift {drift:.2e}"
    dev = np.abs(h - h.mean()).max() / h.mean()
    assert dev < 1e-5, f"leapfrog invariant varies by {dev:.2e}"


@pytest.mark.slow
def test_undamped_energy_conserved_beam(beam, material, rng):
    model, _, cmap = free_model(beam, material)
    q0 = 1e-8 * rng.standard_normal(3 * beam.n_spheres)
    h, e_rec, dmg = shadow_energy_run(model, cmap, dy.initial_state(model, cmap, q0=q0), 10_000)
    assert dmg[:, 1].max() == 0.0 and dmg[:, 2].max() == 0.0
    drift = abs(e_rec[-1000:].mean() - e_rec[:1000].mean()) / e_rec.mean()
    assert drift < 1e-3
    assert np.abs(h - h.mean()).max() / h.mean() < 1e-5


@pytest.mark.parametrize("field", ["random", "smooth"])
def test_damped_energy_decreases(block, free_block, rng, field):
    """Damping 0.3, free vibration: H never increases (round-off only, 1e-12 of H(0)); the recorded
    K + bond_energy has a non-increasing envelope (maxima over 500-step windows) and loses most of
    its energy."""
    model, _, cmap = free_block
    model = md.model_with_damping(model, 0.3)
    n = block.n_spheres
    q0 = 1e-8 * rng.standard_normal(3 * n) if field == "random" else smooth_field(block, 1e-8)
    h, e_rec, dmg = shadow_energy_run(model, cmap, dy.initial_state(model, cmap, q0=q0), 10_000)
    assert dmg[:, 1].max() == 0.0
    assert np.diff(h).max() <= 1e-12 * h[0], f"H increased by {np.diff(h).max() / h[0]:.2e} of H(0)"
    env = e_rec.reshape(-1, 500).max(axis=1)
    assert np.diff(env).max() <= 1e-12 * e_rec[0]
    assert e_rec[-1] < 0.5 * e_rec[0]


def test_bond_energy_equals_work_on_distant_bond(material):
    """A bond created at d = 1.3 (r1 + r2) sheared quasi-statically: the recorded elastic energy
    must equal the work done on it. With alpha = 1/1.3 the engine reports alpha times the work."""
    r = 3.5e-3
    d0 = 1.3 * 2 * r
    slots = sl.make_slots(np.array([[0, 0, 0], [d0, 0, 0]]), np.array([r, r]), [0], [1])
    const = cpm.mix_materials(material)
    hist = sl.bond_history(slots)
    dt, du, steps = 1e-6, 1e-9, 50  # tangential increment per step (m): the shear strain stays elastic

    def body(carry, w_new):
        hist, w, force, work = carry
        out, hist = cpm.CpmLaw()(const, cpm.LawOptions(), material, slots, hist, sl.split3(w_new[None]),
                                 sl.split3(jnp.asarray([[0.0, du / dt, 0.0]])), dt, 100)
        f_new = -sl.stack3(out.force)[0]  # force on sphere 2
        work = work - 0.5 * (force + f_new) @ (w_new - w)  # work done against it (exact for a linear spring)
        return (hist, w_new, f_new, work), cpm.elastic_energy(const, slots, hist, out)[0]

    path = jnp.outer(jnp.arange(1, steps + 1), jnp.array([0.0, du, 0.0]))
    (_, _, _, work), energy = jax.jit(lambda h: jax.lax.scan(body, (h, jnp.zeros(3), jnp.zeros(3), 0.0), path))(hist)
    assert float(work) > 0
    assert float(energy[-1]) == pytest.approx(float(work), rel=1e-6)


def test_yade_damping_n1():
    """cpm-law 8, N1: a free sphere (m = 2.0106e-5 kg) under F = +-1e-3 N, dt = 1e-6, lambda = 0.3.
    The force direction of each step is read from the sign of YADE's velocity increment (a damped
    increment is (1 -+ lambda) F/m dt, so its sign is the force's); the magnitudes, which carry the
    damping, are what is compared."""
    import gzip
    import json
    from pathlib import Path

    data = json.loads(gzip.open(Path(__file__).parent / "fixtures" / "yade_pairs" / "N1_damping.json.gz").read())
    rows = np.array(data["rows"], float)
    mass, dt, lam, f_abs = data["mass"], 1e-6, 0.3, 1e-3
    k, v_y, x_y = rows[:, 0], rows[:, 1], rows[:, 2]
    assert np.array_equal(k, np.arange(len(k)))
    dv = np.diff(np.concatenate([[0.0], v_y]))
    force = f_abs * np.sign(dv)
    flip = np.flatnonzero(np.diff(force) != 0)
    assert flip.tolist() == [5]  # the force reverses once, from step 6 on
    # Increments before the reversal are 0.7 F/m dt, the first ones after it 1.3 F/m dt.
    assert dv[0] == pytest.approx(0.7 * f_abs / mass * dt, rel=1e-9)
    assert dv[6] == pytest.approx(-1.3 * f_abs / mass * dt, rel=1e-9)

    v = x = 0.0
    naive_v = 0.0
    for n in range(len(k)):
        a = jnp.asarray(force[n] / mass)
        v_new = v + dt * float(dy.local_damping(a, jnp.asarray(v), dt, lam))
        naive_v = v + dt * float(a * (1 - lam * jnp.sign(a * v)))  # without the half-step correction
        x = x + dt * v_new
        assert v_new == pytest.approx(v_y[n], rel=1e-12, abs=1e-12 * np.abs(v_y).max()), f"v at step {n}"
        assert x == pytest.approx(x_y[n], rel=1e-12, abs=1e-12 * np.abs(x_y).max()), f"x at step {n}"
        if n == 9:  # v(n-1/2) > 0 but v + dt a / 2 < 0: factor 0.7, not 1.3
            assert v > 0 and naive_v != pytest.approx(v_y[n], rel=1e-3)
        v = v_new


def test_local_damping_signs():
    a = jnp.array([2.0, 2.0, -2.0, 0.0, 2.0])
    v = jnp.array([1.0, -1.0, -1.0, 5.0, -0.5])  # last: v + dt a / 2 = 0 -> sign 0, undamped
    out = np.asarray(dy.local_damping(a, v, 0.5, 0.3))
    np.testing.assert_allclose(out, [1.4, 2.6, -1.4, 0.0, 2.0], rtol=1e-15)


# --------------------------------------------------------------------------------------------
# Symmetry and boundary conditions


def _driven_block_run(spec, model, cm, driven, sign, n_steps=600):
    n = spec.n_spheres
    cmap = dy.full_map(model)
    probe = sp.nearest_sphere(spec, (sign * 0.0106, 0.0087, 0.0129))
    rec = dy.make_recorder(n, [probe], [driven], field_stride=10)
    _, r, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap), n_steps, rec, chunk=300,
                          contact_manager=copy.deepcopy(cm))
    return probe, r


def test_mirror_symmetry(block, driven_block, material):
    mirrored = sp.Specimen(positions=block.positions * np.array([-1.0, 1.0, 1.0]), radii=block.radii)
    probe, r = _driven_block_run(block, *driven_block, 1.0)
    probe_m, r_m = _driven_block_run(mirrored, *driven_block_model(mirrored, material, (-1.0, 0.0, 1.0)), -1.0)
    assert probe_m == probe
    assert r.damage[:, 1].max() > 0.0  # the driven end is damaged: nonlinear response
    flip = np.array([-1.0, 1.0, 1.0])
    u, u_m = r.probe_displacement[:, 0], r_m.probe_displacement[:, 0]
    assert np.abs(u).max(axis=0).min() > 0  # all three components respond
    np.testing.assert_allclose(u_m, u * flip, rtol=0, atol=1e-12 * np.abs(u).max())
    f3, f3_m = r.fields.reshape(len(r.fields), -1, 3), r_m.fields.reshape(len(r_m.fields), -1, 3)
    np.testing.assert_allclose(f3_m, f3 * flip, rtol=0, atol=1e-12 * np.abs(f3).max())
    np.testing.assert_allclose(r_m.group_force, r.group_force * flip, rtol=0,
                               atol=1e-12 * np.abs(r.group_force).max())
    np.testing.assert_allclose(r_m.kinetic_energy, r.kinetic_energy, rtol=1e-12)


def test_prescribed_dofs_follow_load_exactly(block, material):
    """Fixed, sinusoidal and constant-velocity DOFs sit at u_p(t_n) at every step n (experiments.md)."""
    n = block.n_spheres
    fixed = sp.spheres_near_plane(block, "y", -0.05, 7e-3)
    driven = sp.spheres_near_plane(block, "y", 0.05, 7e-3)
    pulled = sp.spheres_in_box(block, (-0.03, -0.01, -0.03), (0.03, 0.0, 0.03))
    amp, freq, vel = 2e-5, 2.5e3, np.array([0.0, 0.0, 0.05])
    loads = (ld.LoadBuilder(n).fix(fixed).sine(driven, (0.0, 0.0, 1.0), amp, freq)
             .constant_velocity(pulled, vel, axes=(2,)).build())
    model, cm = md.build_model(block, material, loads, BEAM_DT, damping=0.3)
    cmap = dy.full_map(model)
    rec = dy.make_recorder(n, [driven[0], pulled[0]], [], field_stride=1)
    _, r, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap), 400, rec, chunk=200, contact_manager=cm)
    t = r.field_steps * BEAM_DT
    np.testing.assert_array_equal(r.field_steps, np.arange(400))
    expected = np.zeros((len(t), n, 3))
    expected[:, driven, 2] = amp * np.sin(2 * np.pi * freq * t)[:, None]
    expected[:, pulled, 2] = vel[2] * t[:, None]
    fields = r.fields.reshape(len(t), n, 3)
    pres = np.asarray(loads.prescribed).reshape(n, 3)
    np.testing.assert_allclose(fields[:, pres], expected[:, pres], rtol=1e-13, atol=1e-13 * amp)
    np.testing.assert_array_equal(fields[:, fixed], 0.0)
    # Probe records of the driven spheres agree as well; the free DOFs of `pulled` move freely.
    np.testing.assert_allclose(r.probe_displacement[:, 0, 2], expected[:, driven[0], 2], rtol=1e-13, atol=1e-13 * amp)
    np.testing.assert_allclose(r.probe_displacement[:, 1, 2], vel[2] * t, rtol=1e-13, atol=1e-20)
    assert np.abs(fields[:, pulled, :2]).max() > 0


# --------------------------------------------------------------------------------------------
# Late contacts


R = 3.5e-3


def _two_pairs(gap_centres=3.2 * R):
    """Sphere pairs (0, 1) and (2, 3), each bonded; spheres 1 and 2 are gap_centres apart (not bonded)."""
    x = np.array([[0.0, 0, 0], [2 * R, 0, 0], [2 * R + gap_centres, 0, 0], [4 * R + gap_centres, 0, 0]])
    return sp.Specimen(positions=x, radii=np.full(4, R))


def test_late_contact_repulsive_only(material):
    spec = _two_pairs()
    dt = 1e-6
    overlap, freq = 7e-6, 125.0  # m, Hz: spheres 2,3 swing -x by 1.2 R + overlap and back
    amp = 1.2 * R + overlap
    loads = ld.LoadBuilder(4).fix([0, 1]).sine([2, 3], (-1.0, 0.0, 0.0), amp, freq).build()
    model, cm = md.build_model(spec, material, loads, dt, damping=0.0, int_radius=1.5)
    assert [(int(i), int(j)) for i, j in zip(model.bonds.i, model.bonds.j)] == [(0, 1), (2, 3)]
    cmap = dy.full_map(model)
    n_steps = 4000  # half a period: approach, contact around t = 1/(4 f), separation
    rec = dy.make_recorder(4, [2], [[2, 3], [0, 1]], field_stride=10)
    _, r, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap), n_steps, rec, chunk=200, contact_manager=cm)
    assert cm.rebuilds >= 1  # the pair entered the candidate list on the way
    t = r.steps * dt
    d = 3.2 * R - amp * np.sin(2 * np.pi * freq * t)  # centre distance of spheres 1, 2 (m)
    live = r.damage[:, 2]
    fx = r.group_force[:, 0, 0]  # force received by spheres 2, 3 along +x (away from 1)
    touching = d <= 2 * R
    assert touching.sum() > 100
    # No contact and no force while apart.
    assert live[~touching].max() == 0
    assert np.abs(r.group_force[~touching]).max() == 0
    # Created on the first touching step; it stays while approaching.
    first = np.flatnonzero(touching)[0]
    approach = touching & (np.arange(n_steps) <= np.argmin(d))
    assert live[approach].min() == 1
    # Repulsive only, never tension; equal and opposite on the two groups; purely normal.
    assert fx.min() >= 0.0 and fx.max() > 0.0
    np.testing.assert_array_equal(r.group_force[:, 1], -r.group_force[:, 0])
    assert np.abs(r.group_force[:, 0, 1:]).max() <= 1e-12 * fx.max()
    # Non-cohesive law: F = E A (L0 - d) / L0, L0 the distance at creation (cpm-law 2.2, 6).
    l0 = d[first]
    k = np.flatnonzero(approach)
    np.testing.assert_allclose(fx[k], material.young * np.pi * R ** 2 * (l0 - d[k]) / l0, rtol=1e-8,
                               atol=1e-8 * fx.max())
    assert fx.max() == pytest.approx(material.young * np.pi * R ** 2 * (l0 - d.min()) / l0, rel=1e-6)
    # Unloading follows the same line (no damage in compression); the contact is removed on the
    # first step with d > L0 and never pulls (cpm-law 4.13, 6).
    after = np.arange(n_steps) > np.argmin(d)
    held = after & (d <= l0)
    np.testing.assert_allclose(fx[held], material.young * np.pi * R ** 2 * (l0 - d[held]) / l0, rtol=1e-8,
                               atol=1e-8 * fx.max())
    gone = after & (d > l0)
    assert gone.sum() > 100
    assert fx[gone].max() == 0.0
    assert live[after & (d > 2 * R)].max() == 0 and live[-1] == 0


def test_contact_capacity_and_skin_do_not_change_results(beam, material):
    """A compressed cluster (bonds only between touching spheres, int_radius 1) forms a few late
    contacts. A tiny skin with capacity 1 (so candidates are rebuilt and slots regrow) gives the
    same results, bit for bit, as a generous capacity and the default skin."""
    spec = sub_block(beam, 0.02)
    n = spec.n_spheres
    fixed = sp.spheres_near_plane(spec, "y", -0.02, 7e-3)
    driven = sp.spheres_near_plane(spec, "y", 0.02, 7e-3)
    loads = ld.LoadBuilder(n).fix(fixed).constant_velocity(driven, (0.0, -0.08, 0.0)).build()

    def run(**kw):
        model, cm = md.build_model(spec, material, loads, BEAM_DT, damping=0.3, int_radius=1.0, **kw)
        cmap = dy.full_map(model)
        rec = dy.make_recorder(n, [0], [driven], field_stride=10)
        _, r, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap), 400, rec, chunk=20, contact_manager=cm)
        return r, cm

    r_big, cm_big = run()  # default skin (one radius) and capacity (1.5 x candidates + 16)
    r_small, cm_small = run(contact_capacity=1, skin=2e-5)
    assert r_big.damage[-1, 2] >= 3, "the setup should form a few late contacts"
    assert cm_big.rebuilds == 0 and cm_small.rebuilds >= 2
    assert 16 <= cm_small.candidates.capacity < cm_big.candidates.capacity / 10
    for name in ("fields", "group_force", "damage", "kinetic_energy", "bond_energy", "probe_displacement"):
        np.testing.assert_array_equal(getattr(r_small, name), getattr(r_big, name), err_msg=name)


def _fast_approach(material, skin, n_steps=4500, gap=1.2 * R, int_radius=1.5, field_stride=10, chunk=700):
    """Spheres 2, 3 driven towards sphere 1 at 1 m/s (1e-6 m a step, 7e-4 m a chunk) from a gap
    (m). Every run has the same slot shapes and chunks, so they share two compiled programs."""
    spec = _two_pairs(2 * R + gap)
    loads = ld.LoadBuilder(4).fix([0, 1]).constant_velocity([2, 3], (-1.0, 0.0, 0.0)).build()
    model, cm = md.build_model(spec, material, loads, 1e-6, int_radius=int_radius, skin=skin, contact_capacity=16)
    cmap = dy.full_map(model)
    rec = dy.make_recorder(4, [2], [[2, 3]], field_stride=field_stride)
    _, r, _ = dy.simulate(model, cmap, dy.initial_state(model, cmap), n_steps, rec, chunk=chunk, contact_manager=cm)
    return r, cm


def test_small_skin_fast_approach_detects_contact(material):
    """Spheres 2, 3 approach sphere 1 at 1 m/s (1e-6 m a step, 7e-4 m a chunk) with a 1e-4 m skin:
    the contact must still be live on every touching step (from step 4200), as with the default skin.
    Half the skin passes 50 steps after each build, inside the chunk: the chunk is cut and redone."""
    r, cm = _fast_approach(material, 1e-4)
    touching = 3.2 * R - r.steps * 1e-6 <= 2 * R
    assert touching.sum() > 250
    np.testing.assert_array_equal(r.damage[touching, 2], 1.0)
    assert cm.redos >= 1 and cm.rebuilds >= 4500 // 50 - 1
    np.testing.assert_array_equal(r.steps, np.arange(4500))
    np.testing.assert_array_equal(r.field_steps, np.arange(0, 4500, 10))


@pytest.mark.slow
def test_redone_chunks_equal_a_large_skin_run(material):
    """The cut and redone chunks of a small skin give, bit for bit, the run of a skin (2 R) that
    holds the pair from the start and never rebuilds; the pieces after a cut keep the field frames
    on the block grid. The contact forms at step 1200 (int_radius 1.01: spheres 1, 2 are not bonded)."""
    r_big, cm_big = _fast_approach(material, 2 * R, n_steps=1400, gap=1.2e-3, int_radius=1.01)
    r_small, cm_small = _fast_approach(material, 1e-4, n_steps=1400, gap=1.2e-3, int_radius=1.01)
    assert cm_big.rebuilds == 0 and cm_big.redos == 0 and cm_small.redos >= 1
    assert r_big.damage[-1, 2] == 1.0 and r_big.group_force[-1, 0, 0] > 0
    for name in ("steps", "fields", "field_steps", "group_force", "damage", "kinetic_energy", "bond_energy",
                 "probe_displacement"):
        np.testing.assert_array_equal(getattr(r_small, name), getattr(r_big, name), err_msg=name)


@pytest.mark.slow
def test_cut_inside_a_block_splits_it(material):
    """Blocks of 100 steps (one field frame each) and half the skin passed every 50 steps: the cut
    falls inside the first block of a fresh build, so the block is split at the cut, and the
    second part's frame dropped. Bit for bit the large-skin run, frames every 100 steps (~30 s:
    one compile per piece shape)."""
    kw = dict(n_steps=450, gap=0.3e-3, int_radius=1.01, field_stride=100, chunk=300)
    r_big, cm_big = _fast_approach(material, 2 * R, **kw)
    r_small, cm_small = _fast_approach(material, 1e-4, **kw)
    assert cm_big.redos == 0 and cm_small.redos >= 4 and r_big.damage[-1, 2] == 1.0
    np.testing.assert_array_equal(r_small.field_steps, [0, 100, 200, 300, 400])
    for name in ("steps", "fields", "group_force", "damage", "kinetic_energy", "bond_energy", "probe_displacement"):
        np.testing.assert_array_equal(getattr(r_small, name), getattr(r_big, name), err_msg=name)
