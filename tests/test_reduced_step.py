"""The reduced step's two assemblies (issue 17): per-slot basis differences B_s = Phi_j - Phi_i and the
full-order gathers and scatter around Phi^T products give the Galerkin force Phi^T f(u_ref + Phi q)
of the full-order force, and the same run, to round-off."""
import dataclasses

import jax
import numpy as np
import pytest

from jaxdem_pod.dem import cpm, dynamics as dy, loads as ld, model as md
from jaxdem_pod.reduced import rom

from conftest import BEAM_DT, block_faces


@pytest.fixture(scope="module")
def driven_block(block):
    fixed, driven, probe = block_faces(block)
    loads = ld.LoadBuilder(block.n_spheres).fix(fixed).sine(driven, (0.3, 0, 1), 2e-6, 2.5e3).build()
    model, _ = md.build_model(block, cpm.CpmMaterial(never_damage=True), loads, BEAM_DT)
    free = np.asarray(model.free)
    rng = np.random.default_rng(3)
    basis = np.zeros((free.size, 8))
    basis[free] = np.linalg.qr(rng.standard_normal((int(free.sum()), 8)))[0]
    u_ref = np.where(free, 1e-7 * rng.standard_normal(free.size), 0.0)
    tables = rom.reduced_map(model, basis, u_ref)
    assert tables.bonds is not None and tables.bonds.edge.size > 0  # slots touch both loaded faces
    return model, tables, dataclasses.replace(tables, bonds=None, contacts=None), driven, probe


@pytest.mark.slow
def test_both_assemblies_give_the_galerkin_force(driven_block):
    model, tables, assembly, _, _ = driven_block
    rng = np.random.default_rng(4)
    state = dy.State(q=1e-6 * rng.standard_normal(8), qdot=1e-3 * rng.standard_normal(8),
                     bonds=dy.initial_state(model, tables).bonds, contacts=dy.initial_state(model, tables).contacts,
                     n=np.int64(37))
    u, v, _ = dy.force_inputs(model, tables, state)
    f, _, _, _ = dy.internal_force(model, u, v, model.dt, state.bonds, state.contacts, state.n)
    ref = np.asarray(tables.basis).T @ np.asarray(f)
    for cmap in (tables, assembly):
        fq = jax.jit(dy.step_force, static_argnums=3)(model, cmap, state, 1)[0]
        np.testing.assert_allclose(np.asarray(fq), ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_both_assemblies_run_alike(driven_block):
    model, tables, assembly, driven, probe = driven_block
    rec = dy.make_recorder(model.n_spheres, [probe], [driven], field_stride=50)
    runs = [dy.simulate(model, cmap, dy.initial_state(model, cmap), 200, rec, chunk=200)[1] for cmap in (tables, assembly)]
    for name in ("fields", "group_force", "probe_displacement", "kinetic_energy"):
        a, b = (np.asarray(getattr(r, name)) for r in runs)
        assert np.abs(a - b).max() <= 1e-10 * np.abs(b).max(), name
