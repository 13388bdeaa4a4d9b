"""Full-order beam (Application 1, undamped) against YADE 2023.02a: relative L2 error of the probe's
z displacement over 6000 steps. Expected ~1.6e-3 (tests/yade/README.md).

    .venv/bin/python benchmarks/check_beam_vs_yade.py [--steps N] [--energy]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import cpm, dynamics as dy, loads as ld, model as md, specimen as sp

ROOT = Path(__file__).resolve().parents[1]
DT = 7.545e-7


def beam_setup(damping: float = 0.0):
    spec = sp.load_packing("beam")
    fixed = sp.spheres_near_plane(spec, "y", -0.2, 7e-3)
    driven = sp.spheres_near_plane(spec, "y", 0.2, 7e-3)
    loads = ld.LoadBuilder(spec.n_spheres).fix(fixed).sine(driven, (0.0, 0.0, 1.0), 8e-5, 2500.0).build()
    material = cpm.CpmMaterial(density=4800.0, young=24e9, poisson=0.2, sigma_t=3.5e6,
                               friction_angle=float(np.arctan(0.8)), eps_crack_onset=1e-4, rel_ductility=30.0)
    model, cm = md.build_model(spec, material, loads, DT, damping=damping)
    probe = sp.nearest_sphere(spec, (0.0106, 0.0087, 0.0129))
    return spec, model, cm, probe, driven


def probe_error(steps: int = 6000, energy: bool = False, chunk: int = 200):
    spec, model, cm, probe, driven = beam_setup()
    cmap = dy.full_map(model)
    rec = dy.make_recorder(spec.n_spheres, [probe], [driven], field_stride=10, energy=energy)
    state = dy.initial_state(model, cmap)
    _, r, timing = dy.simulate(model, cmap, state, steps, rec, chunk=chunk, contact_manager=cm)
    ref = np.load(ROOT / "tests" / "fixtures" / "yade_beam_undamped.npz")["probe_displacement"]
    ours = r.probe_displacement[1:, 0, 2]
    theirs = ref[: steps - 1, 2]
    err = float(np.linalg.norm(ours - theirs) / np.linalg.norm(theirs))
    return err, timing, model


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--energy", action="store_true")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    err, timing, model = probe_error(a.steps, a.energy)
    nb = model.bonds.size
    ns = timing["wall_time_s"] / a.steps / nb * 1e9
    print(f"probe z relative L2 error vs YADE: {err:.4e}  ({a.steps} steps, {nb} bonds, "
          f"run {timing['wall_time_s']:.2f} s = {ns:.1f} ns/bond-step, compile {timing['compile_time_s']:.2f} s, "
          f"total {time.perf_counter() - t0:.1f} s)")
    return 0 if err < 2.5e-3 else 1


if __name__ == "__main__":
    sys.exit(main())
