"""Batched (vmapped, sharded) sweeps, the k-fold API, and a smoke run of the plate experiment.

The small specimen is the plate packing's sub-block |x| <= 0.03 m (a few hundred spheres): face
x = -0.03 fixed, face x = +0.03 driven along z (1e-5 m at 1.5 kHz, experiments.md Application 2's
load), plate time step 6.524e-7 s.
"""
import dataclasses
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import dynamics as dy, loads as ld, model as md, specimen as sp
from jaxdem_pod.reduced import pod, rom
from jaxdem_pod.studies import sweep

from conftest import sub_block

PLATE_DT = 6.524e-7  # s
REPO = Path(__file__).resolve().parents[1]
DENSITIES = (3600.0, 4400.0, 5200.0)


def small_plate(material, damping=0.3):
    spec = sub_block(sp.load_packing("plate"), 0.03, axis=0)
    fixed = sp.spheres_near_plane(spec, "x", -0.03, 7e-3)
    driven = sp.spheres_near_plane(spec, "x", 0.03, 7e-3)
    loads = ld.LoadBuilder(spec.n_spheres).fix(fixed).sine(driven, (0.0, 0.0, 1.0), 1e-5, 1.5e3).build()
    model, cm = md.build_model(spec, material, loads, PLATE_DT, damping=damping)
    probe = sp.nearest_sphere(spec, spec.positions.mean(axis=0))
    return spec, model, cm, dy.make_recorder(spec.n_spheres, [probe], [driven], field_stride=5, energy=False)


@pytest.fixture(scope="module")
def plate_block(material):
    return small_plate(material)


def assert_recordings_close(a: dy.Recording, b: dy.Recording, rtol=1e-10):
    np.testing.assert_array_equal(a.steps, b.steps)
    np.testing.assert_array_equal(a.field_steps, b.field_steps)
    for name in ("probe_displacement", "probe_velocity", "kinetic_energy", "group_force", "fields"):
        x, y = getattr(a, name), getattr(b, name)
        np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol * np.abs(y).max(), err_msg=name)


def test_material_batch_changes_only_the_field(plate_block):
    _, model, _, _ = plate_block
    models = sweep.material_batch(model, density=DENSITIES, young=[2.4e10, 2.5e10, 2.6e10])
    assert [float(m.material.density) for m in models] == list(DENSITIES)
    assert models[1].bonds is model.bonds
    stacked, axes = sweep.stack_members(models)
    assert axes.material.density == 0 and axes.material.young == 0 and axes.material.poisson is None
    assert axes.bonds.i is None and stacked.material.density.shape == (3,)
    with pytest.raises(ValueError, match="not a traced CpmMaterial field"):
        sweep.material_batch(model, dam_law=[0, 1])


def test_vmapped_batch_equals_single_runs(plate_block):
    """Full order and reduced (one basis, density-dependent reduced masses): the batch equals the
    same members run one by one through dynamics.simulate, to round-off."""
    _, model, cm, rec = plate_block
    models = sweep.material_batch(model, density=DENSITIES)
    cmaps = [dy.full_map(m) for m in models]
    states = [dy.initial_state(m, c) for m, c in zip(models, cmaps)]
    steps = 107  # not a multiple of the chunk or the stride: exercises the partial chunks
    _, recs, timings = sweep.run_batch(models, cmaps, states, steps, rec, chunk=40, candidates=cm.candidates)
    assert timings["compile_time_s"] > 0
    for m, c, s, r in zip(models, cmaps, states, recs):
        _, single, _ = dy.simulate(m, c, s, steps, rec, chunk=40)
        assert_recordings_close(r, single)

    basis = pod.pod_basis(np.concatenate([r.fields for r in recs]), np.asarray(model.free), n_modes=6)
    undamped = [md.model_with_damping(m, 0.0) for m in models]
    rmaps = [rom.reduced_map(m, basis) for m in undamped]
    rstates = [dy.initial_state(m, c) for m, c in zip(undamped, rmaps)]
    _, rrecs, _ = sweep.run_batch(undamped, rmaps, rstates, 50, rec, k=2, chunk=20)
    for m, c, s, r in zip(undamped, rmaps, rstates, rrecs):
        _, single, _ = dy.simulate(m, c, s, 50, rec, k=2, chunk=20)
        assert_recordings_close(r, single)
        assert r.steps[1] == 2


def test_batch_of_reduced_maps_without_slot_tables(plate_block):
    """Reduced maps too large for per-slot tables (bonds = contacts = None, as the plate's 23-mode
    maps) with density-dependent masses batch like any other, and the frames' full-order forces
    (`Recorder.frame_forces`) come out of the batch as out of single runs."""
    _, model, _, rec = plate_block
    free = np.asarray(model.free)
    basis = np.eye(free.size)[:, np.flatnonzero(free)[:4]]
    undamped = [md.model_with_damping(m, 0.0) for m in sweep.material_batch(model, density=DENSITIES)]
    rmaps = [dataclasses.replace(rom.reduced_map(m, basis), bonds=None, contacts=None) for m in undamped]
    rec = dataclasses.replace(rec, field_stride=5, frame_forces=True)
    rstates = [dy.initial_state(m, c) for m, c in zip(undamped, rmaps)]
    _, rrecs, _ = sweep.run_batch(undamped, rmaps, rstates, 20, rec, chunk=20)
    _, single, _ = dy.simulate(undamped[-1], rmaps[-1], rstates[-1], 20, rec, chunk=20)
    assert_recordings_close(rrecs[-1], single)
    assert np.abs(single.frame_forces).max() > 0
    np.testing.assert_allclose(rrecs[-1].frame_forces, single.frame_forces, rtol=0,
                               atol=1e-9 * np.abs(single.frame_forces).max())


def test_blow_up_and_late_contact_guards(plate_block):
    _, model, cm, rec = plate_block
    models = sweep.material_batch(model, density=DENSITIES[:2])
    cmaps = [dy.full_map(m) for m in models]
    states = [dy.initial_state(m, c) for m, c in zip(models, cmaps)]
    with pytest.raises(dy.SimulationBlowUp, match="sweep member 0"):
        sweep.run_batch(models, cmaps, states, 20, rec, ke_limits=[1e-30, None])
    tiny = type(cm.candidates)(pairs=cm.candidates.pairs, capacity=cm.candidates.capacity, skin=1e-9,
                               u_at_build=cm.candidates.u_at_build)
    with pytest.raises(sweep.LateContactError, match="half the contact skin"):
        sweep.run_batch(models, cmaps, states, 20, rec, candidates=tiny)


SHARDED = textwrap.dedent("""
    import os, sys
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    sys.path.insert(0, {tests!r})
    import numpy as np, jax
    import jaxdem_pod
    from jaxdem_pod.dem import cpm, dynamics as dy
    from jaxdem_pod.studies import sweep
    from test_sweep import small_plate, DENSITIES
    assert len(jax.devices()) == 2, jax.devices()
    _, model, cm, rec = small_plate(cpm.CpmMaterial())
    models = sweep.material_batch(model, density=DENSITIES)   # 3 members on 2 devices: padded to 4
    cmaps = [dy.full_map(m) for m in models]
    states = [dy.initial_state(m, c) for m, c in zip(models, cmaps)]
    _, a, _ = sweep.run_batch(models, cmaps, states, 60, rec, chunk=30)
    fin, b, _ = sweep.run_batch(models, cmaps, states, 60, rec, chunk=30, devices=jax.devices())
    assert len(b) == 3 and len(fin) == 3
    for x, y in zip(a, b):
        for name in ("fields", "probe_displacement", "kinetic_energy"):
            np.testing.assert_allclose(getattr(x, name), getattr(y, name), rtol=1e-12,
                                       atol=1e-12 * np.abs(getattr(x, name)).max())
    print("SHARDED_OK")
""")


def test_sharded_equals_unsharded():
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    code = SHARDED.format(tests=str(Path(__file__).parent))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO,
                         timeout=600)
    assert "SHARDED_OK" in out.stdout, out.stdout + out.stderr


def test_kfold_splits():
    vals = [3600.0, 4000.0, 4400.0, 4800.0, 5200.0]
    loo = sweep.kfold_splits(vals)
    assert len(loo) == 5
    assert loo[1].test_values == (4000.0,) and loo[1].train_values == (3600.0, 4400.0, 4800.0, 5200.0)
    three = sweep.kfold_splits(vals, 3)
    assert [f.test for f in three] == [(0, 1), (2, 3), (4,)]
    assert sorted(i for f in three for i in f.test) == list(range(5))
    for f in three:
        assert set(f.test).isdisjoint(f.train) and len(f.test) + len(f.train) == 5
    with pytest.raises(ValueError, match="n_folds"):
        sweep.kfold_splits(vals, 1)
    with pytest.raises(ValueError, match="n_folds"):
        sweep.kfold_splits(vals, 6)


def test_plate_experiment_smoke(tmp_path):
    """--steps 60 with 10 snapshots per density and 4 modes: every case is written with its shapes.
    With [hyper_reduction] at tolerance 0 every bond is kept with unit weight, so each hrom/<rho>
    equals its rom/<rho> prediction (same basis, same step)."""
    from jaxdem_pod.app import config as C, plate
    from jaxdem_pod.app.experiments import run_experiment

    text = (REPO / "experiments" / "plate_density_sweep.toml").read_text()
    cfg = C.parse_config(text, base_dir=REPO / "experiments",
                         overrides=["time.steps=60", "time.chunk=30", "sweep.snapshots_per_density=10", "sweep.modes=4",
                                    "hyper_reduction.tolerance=0.0", "hyper_reduction.modes=4"])
    path = run_experiment(cfg, tmp_path, progress=False, vtk=True)
    names = plate.case_names(cfg)
    for rho in ("3600", "4000", "4400", "4800", "5200"):
        assert f"train/rho{rho}" in names and f"kfold/rho{rho}" in names and f"kfold_truth/rho{rho}" in names
    for rho in ("3680", "3910", "4200", "4670", "5050"):
        assert f"full/rho{rho}" in names and f"rom/rho{rho}" in names and f"own_basis/rho{rho}" in names
    with h5py.File(path) as f:
        n = f["cases/train/rho3600/fields"].shape[1] if "cases" in f else None
        root = f["cases"] if "cases" in f else f
        for name in names:
            g = root[name]
            assert g["time"].shape == g["kinetic_energy"].shape
            assert g["fields"].shape[1:] == (n or g["fields"].shape[1], 3)
        assert root["train/rho3600/fields"].shape[0] == 10
        assert root["full/rho3680/fields"].shape[0] == 10
        assert root["rom/rho3680/modes"].shape[1] == 4
        assert root["full/rho3680/time"].shape == (60,)
        for name in names:
            if name.split("/")[0] in ("rom", "own_basis", "kfold"):
                a = root[name].attrs
                # Floors: no 4-mode basis beats the bound, no run in this basis beats its projection.
                assert 0 <= a["rmse_lower_bound_percent"] <= a["rmse_projection_percent"] <= a["rmse_percent"]
                assert a["rmse_global_percent"] > 0 and a["rmse_frames"] == 10
            if name.split("/")[0] in ("full", "train", "kfold_truth"):   # full order: damage at the frames
                d = root[name]["extra/damage_fields"]
                assert d.shape == (10, root[name]["fields"].shape[1]) and d.attrs["units"] == "1"
                assert 0 <= d[:].min() <= d[:].max() <= 1
        assert np.isfinite(root["rom/rho3680"].attrs["rmse_vs_own_basis_percent"])
        for rho in ("3680", "3910", "4200", "4670", "5050"):
            h, r = root[f"hrom/rho{rho}"], root[f"rom/rho{rho}"]
            assert h.attrs["n_sampled_bonds"] == h.attrs["n_bonds"] and h.attrs["k"] == r.attrs["k"]
            assert h.attrs["rmse_vs_rom_percent"] < 1e-8 and np.isfinite(h.attrs["rmse_percent"])
            for key in ("rmse_percent", "rmse_lower_bound_percent", "rmse_projection_percent", "rmse_global_percent"):
                assert h.attrs[key] == pytest.approx(r.attrs[key], rel=1e-7), key   # same basis, same run
            np.testing.assert_allclose(h["probe/displacement"][:], r["probe/displacement"][:], rtol=1e-9, atol=1e-20)
            for g in (h, r):   # the a-posteriori estimate, one value per field frame
                assert g["error_estimate"].shape == (10,) and g.attrs["error_estimate_percent"] > 0
    assert "Hyper-reduced predictions" in (tmp_path / f"{cfg.name}.md").read_text()
    # --vtk: every case as a ParaView series, one file per stored frame
    for name in names:
        stem = name.replace("/", "_")
        pvd = tmp_path / "vtk" / f"{cfg.name}_{stem}" / f"{stem}.pvd"
        assert pvd.read_text().count("<DataSet ") == 10, name

