"""Vmapped batch vs a Python loop of single runs, on the plate of Application 2.

    python benchmarks/sweep.py [--steps 600] [--modes 23]

(1) the five damped training runs (sweep.train_densities) as one `studies.sweep.run_batch` call vs
five `dynamics.simulate` calls; (2) the five undamped reduced predictions (sweep.predict_densities,
one pooled basis from the training fields) likewise. Wall times exclude compilation (reported
separately). Prints a table. On a shared CPU machine the numbers are noisy.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import jaxdem_pod  # noqa: F401  (float64)
import numpy as np

from jaxdem_pod.app import config as C
from jaxdem_pod.app import report
from jaxdem_pod.app.build import build_setup
from jaxdem_pod.dem import dynamics as dy, model as md
from jaxdem_pod.reduced import pod, rom
from jaxdem_pod.studies import sweep

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--modes", type=int, default=23)
    ap.add_argument("--stride", type=int, default=6)
    args = ap.parse_args()
    cfg = C.load_config(REPO / "experiments" / "plate_density_sweep.toml")
    setup = build_setup(cfg, damping=0.0)
    rec = dy.make_recorder(setup.specimen.n_spheres, [setup.probe], [setup.driven], field_stride=args.stride,
                           energy=False)
    chunk = cfg.time.chunk

    def compare(models, cmaps, k=1):
        states = [dy.initial_state(m, c) for m, c in zip(models, cmaps)]
        n = args.steps // k
        _, recs, tb = sweep.run_batch(models, cmaps, states, n, rec, k=k, chunk=chunk)
        loop_wall = loop_comp = 0.0
        for m, c, s in zip(models, cmaps, states):
            _, _, t = dy.simulate(m, c, s, n, rec, k=k, chunk=chunk)
            loop_wall += t["wall_time_s"]
            loop_comp += t["compile_time_s"]
        return recs, [tb["wall_time_s"], loop_wall, loop_wall / tb["wall_time_s"], tb["compile_time_s"], loop_comp]

    damped = sweep.material_batch(md.model_with_damping(setup.model, cfg.damping.snapshot),
                                  density=cfg.sweep.train_densities)
    t0 = time.perf_counter()
    recs, train_row = compare(damped, [dy.full_map(m) for m in damped])
    basis = pod.pod_basis(np.concatenate([r.fields for r in recs]), np.asarray(setup.model.free), n_modes=args.modes)
    preds = sweep.material_batch(setup.model, density=cfg.sweep.predict_densities)
    rmaps = [rom.reduced_map(m, basis) for m in preds]
    k = min(rom.step_multiple(setup.model.dt, rom.critical_time_step(rom.reduced_omega_max(m, r)),
                              safety=cfg.rom.safety, load_period=setup.model.loads.fastest_period(),
                              min_steps_per_period=cfg.rom.min_steps_per_period, divides=args.stride)
            for m, r in zip(preds, rmaps))
    _, pred_row = compare(preds, rmaps, k=k)
    rows = [["5 damped training runs (full)", args.steps, *train_row],
            [f"5 reduced predictions ({args.modes} modes, k = {k})", args.steps // k, *pred_row]]
    print(report.markdown_table(["runs", "steps each", "vmapped batch wall s", "loop wall s", "loop / batch",
                                 "batch compile s", "loop compile s"], rows))
    print(f"total benchmark time {time.perf_counter() - t0:.1f} s, {setup.specimen.n_spheres} spheres")


if __name__ == "__main__":
    main()
