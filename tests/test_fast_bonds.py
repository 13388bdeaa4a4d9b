"""The permanent-bond fast path (`cpm.permanent_bond_law` via `dynamics.run_blocks(bond_path=...)`)
against the general law on every slot, over a driven, damped run of the 489-sphere block in which
bonds are damaged and slide plastically."""
import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import cpm, dynamics as dy, loads as ld, model as md, specimen as sp

from conftest import BEAM_DT


@pytest.fixture(scope="module")
def driven(block, material):
    n = block.n_spheres
    fixed = sp.spheres_near_plane(block, "y", -0.05, 7e-3)
    drv = sp.spheres_near_plane(block, "y", 0.05, 7e-3)
    loads = ld.LoadBuilder(n).fix(fixed).sine(drv, (1.0, 0.0, 1.0), 3e-5, 2.5e3).build()
    model, _ = md.build_model(block, material, loads, BEAM_DT, damping=0.3)
    return model, drv


def test_fast_path_matches_general_law(driven):
    model, drv = driven
    cmap = dy.full_map(model)
    st = dy.initial_state(model, cmap)
    rec = dy.make_recorder(model.n_spheres, [0], [drv], field_stride=10, energy=True)
    path = dy.bond_fast_path(model, st)
    assert path is not None and not path.cap and not path.xi
    ref = dy.run_blocks(model, cmap, rec, 1, 40, 10, st)
    fast = dy.run_blocks(model, cmap, rec, 1, 40, 10, st, path)
    assert np.asarray(ref[2]["damage"])[:, 1].max() > 0.0  # damage: the nonlinear branch is exercised
    for out in (fast,):
        for name, a in ref[2].items():
            a, b = np.asarray(a), np.asarray(out[2][name])
            assert np.abs(a - b).max() <= 1e-10 * np.abs(a).max() + 1e-300, name
        for f in ("n_prev", "eps_t", "eps_t_pl", "kappa", "eps_n_pl", "active", "cohesive", "l0", "w0"):
            a, b = np.asarray(getattr(ref[0].bonds, f)), np.asarray(getattr(out[0].bonds, f))
            assert a.shape == b.shape
            assert np.abs(a.astype(float) - b.astype(float)).max() <= 1e-10 * max(np.abs(a).max(), 1e-30), f
        assert np.abs(np.asarray(ref[0].q) - np.asarray(out[0].q)).max() <= 1e-10 * np.abs(np.asarray(ref[0].q)).max()


def test_fast_path_refused_when_bonds_can_break(driven):
    model, _ = driven
    cmap = dy.full_map(model)
    st = dy.initial_state(model, cmap)
    from jaxdem_pod.pytree import replace
    assert dy.bond_fast_path(replace(model, law=cpm.LawOptions(omega_threshold=0.9)), st) is None
    assert dy.bond_fast_path(replace(model, material=replace(model.material, dam_law=0)), st) is None
    broken = replace(st.bonds, active=st.bonds.active.at[0].set(False))
    assert dy.bond_fast_path(model, replace(st, bonds=broken)) is None
