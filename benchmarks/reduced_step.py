"""Cost of one reduced step against one full-order step, at the same time step (k = 1), on the beam.

    .venv/bin/python benchmarks/reduced_step.py [--modes 5,10,20,50,100] [--steps 400] [--reps 5]

Both run the same compiled chunk (`dynamics.run_chunk`, the beam's recorder: probe P, the driven
face's reaction, fields every 10 steps, no energy) from rest; the reduced ones in an orthonormal
basis of m random modes on the free DOFs (the cost does not depend on which modes). All chunks are
compiled first, then timed in turn, reps times round (so a load that changes over the run hits
every case alike); prints best-of-reps wall and cpu time per step and the ratio reduced / full
measured in the same run, and which assembly each reduced map uses (`rom.ReducedMap`).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.dem import dynamics as dy
from jaxdem_pod.reduced import rom

sys.path.insert(0, str(Path(__file__).resolve().parent))
from check_beam_vs_yade import beam_setup  # noqa: E402


def random_basis(free, m: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((int(free.sum()), m)))
    basis = np.zeros((free.size, m))
    basis[free] = q
    return basis


def compiled_chunk(model, cmap, rec, steps: int):
    state = dy.initial_state(model, cmap)
    fn = dy.run_chunk_jit.lower(model, cmap, rec, 1, steps // 10, 10, state).compile()
    jax.block_until_ready(fn(model, cmap, rec, state))
    return lambda: jax.block_until_ready(fn(model, cmap, rec, state))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--modes", default="5,10,20,50,100")
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--reps", type=int, default=5)
    a = p.parse_args(argv)
    _, model, _, probe, driven = beam_setup(damping=0.0)
    rec = dy.make_recorder(model.n_spheres, [probe], [driven], field_stride=10, energy=False)
    free = np.asarray(model.free)
    cases = {"full": (compiled_chunk(model, dy.full_map(model), rec, a.steps), "")}
    for m in (int(x) for x in a.modes.split(",")):
        rmap = rom.reduced_map(model, random_basis(free, m))
        path = "assembly" if getattr(rmap, "bonds", None) is None else "slot tables"
        cases[f"reduced m={m}"] = (compiled_chunk(model, rmap, rec, a.steps), path)
    best = {name: [np.inf, np.inf] for name in cases}
    for _ in range(a.reps):
        for name, (run, _) in cases.items():
            t0, c0 = time.perf_counter(), time.process_time()
            run()
            best[name] = [min(best[name][0], time.perf_counter() - t0), min(best[name][1], time.process_time() - c0)]
    wall_f, cpu_f = best["full"]
    print("| step | path | wall us/step | cpu us/step | wall / full | cpu / full |")
    print("|---|---|---|---|---|---|")
    for name, (wall, cpu) in best.items():
        print(f"| {name} | {cases[name][1]} | {1e6 * wall / a.steps:.0f} | {1e6 * cpu / a.steps:.0f} | "
              f"{wall / wall_f:.2f} | {cpu / cpu_f:.2f} |")
    return best


if __name__ == "__main__":
    main()
