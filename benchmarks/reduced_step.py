"""Cost of one reduced step against one full-order step, at the same time step (k = 1), on the beam.

    .venv/bin/python benchmarks/reduced_step.py [--modes 5,10,20,50,100] [--steps 400] [--reps 5]

Both run the same compiled chunk (`dynamics.run_chunk`, the beam's recorder: probe P, the driven
face's reaction, fields every 10 steps, no energy) from rest; the reduced ones in an orthonormal
basis of m random modes on the free DOFs (the cost does not depend on which modes). Prints best-of-reps
wall and cpu time per step and the ratio reduced / full measured in the same run.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import dynamics as dy
from jaxdem_pod.reduced import rom

sys.path.insert(0, str(Path(__file__).resolve().parent))
from check_beam_vs_yade import beam_setup  # noqa: E402
from full_order import timed_chunk  # noqa: E402


def random_basis(free, m: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((int(free.sum()), m)))
    basis = np.zeros((free.size, m))
    basis[free] = q
    return basis


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--modes", default="5,10,20,50,100")
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--reps", type=int, default=5)
    a = p.parse_args(argv)
    _, model, _, probe, driven = beam_setup(damping=0.0)
    rec = dy.make_recorder(model.n_spheres, [probe], [driven], field_stride=10, energy=False)
    free = np.asarray(model.free)
    rows = []
    wall_f, cpu_f, _, _ = timed_chunk(model, dy.full_map(model), rec, a.steps, a.reps)
    rows.append(("full", wall_f, cpu_f))
    for m in (int(x) for x in a.modes.split(",")):
        rmap = rom.reduced_map(model, random_basis(free, m))
        wall, cpu, _, _ = timed_chunk(model, rmap, rec, a.steps, a.reps)
        rows.append((f"reduced m={m}", wall, cpu))
    print("| step | wall us/step | cpu us/step | wall / full | cpu / full |")
    print("|---|---|---|---|---|")
    for name, wall, cpu in rows:
        print(f"| {name} | {1e6 * wall / a.steps:.0f} | {1e6 * cpu / a.steps:.0f} | {wall / wall_f:.2f} | "
              f"{cpu / cpu_f:.2f} |")
    return rows


if __name__ == "__main__":
    main()
