"""The permanent-bond law (`cpm.CpmLaw(permanent=True)`, what `build_model` picks when bonds cannot
break) against the general law on the same bonds, over a driven, damped run of the 489-sphere
block in which bonds are damaged and slide plastically; and when the permanent law is refused."""
import dataclasses

import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import cpm, dynamics as dy, loads as ld, model as md, specimen as sp
from jaxdem_pod.dem import slots as sl

from conftest import BEAM_DT


@pytest.fixture(scope="module")
def driven(block, material):
    n = block.n_spheres
    fixed = sp.spheres_near_plane(block, "y", -0.05, 7e-3)
    drv = sp.spheres_near_plane(block, "y", 0.05, 7e-3)
    loads = ld.LoadBuilder(n).fix(fixed).sine(drv, (1.0, 0.0, 1.0), 3e-5, 2.5e3).build()
    model, _ = md.build_model(block, material, loads, BEAM_DT, damping=0.3)
    return model, drv


def test_permanent_law_matches_general_law(driven):
    model, drv = driven
    assert model.bond_law == cpm.CpmLaw(permanent=True, cap=False, xi=False, prestress=False)
    general = md.with_general_law(model)
    assert not general.bond_law.permanent
    cmap = dy.full_map(model)
    st = dy.initial_state(model, cmap)
    rec = dy.make_recorder(model.n_spheres, [0], [drv], field_stride=10, energy=True)
    ref = dy.run_chunk_jit(general, cmap, rec, 1, 40, 10, st)
    fast = dy.run_chunk_jit(model, cmap, rec, 1, 40, 10, st)
    assert np.asarray(ref[2]["damage"])[:, 1].max() > 0.0  # damage: the nonlinear branch is exercised
    for name, a in ref[2].items():
        a, b = np.asarray(a), np.asarray(fast[2][name])
        assert np.abs(a - b).max() <= 1e-10 * np.abs(a).max() + 1e-300, name
    for f in dataclasses.fields(sl.SlotHistory):
        a, b = (np.asarray(sl.stack3(v) if isinstance(v, tuple) else v, float)
                for v in (getattr(ref[0].bonds, f.name), getattr(fast[0].bonds, f.name)))
        assert a.shape == b.shape
        assert np.abs(a - b).max() <= 1e-10 * max(np.abs(a).max(), 1e-30), f.name
    assert np.abs(np.asarray(ref[0].q) - np.asarray(fast[0].q)).max() <= 1e-10 * np.abs(np.asarray(ref[0].q)).max()


def test_permanent_law_refused_when_bonds_can_break(material):
    const = cpm.mix_materials(material)
    assert cpm.select_law(material, cpm.LawOptions(), const).permanent
    assert not cpm.select_law(material, cpm.LawOptions(omega_threshold=0.9), const).permanent
    assert not cpm.select_law(dataclasses.replace(material, dam_law=0), cpm.LawOptions(), const).permanent
    assert cpm.select_law(dataclasses.replace(material, dam_law=0, never_damage=True), cpm.LawOptions(), const).permanent
    assert not cpm.select_law(material, cpm.LawOptions(), const, permanent=False).permanent
    # Branch flags follow the concrete values.
    assert cpm.select_law(material, cpm.LawOptions(eps_soft=-2e-4), const).cap
    xi = cpm.mix_materials(dataclasses.replace(material, equiv_strain_shear_contrib=0.5))
    assert cpm.select_law(material, cpm.LawOptions(), xi).xi
