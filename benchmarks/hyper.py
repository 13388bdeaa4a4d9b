"""Hyper-reduction (ECSW) benchmark on Application 1 (cantilevered beam, 10 modes).

Runs the beam experiment's full_undamped, rom_m10 and hrom_m10 cases for a few tolerances and
prints: RMSE (Eq. 24) of hrom vs the full undamped run and vs the plain reduced run, sampled bonds,
per-step cost hrom vs rom, end-to-end wall time vs full order, and the bound of the hrom's energy
(kinetic + weighted bond energy) against the plain reduced run's kinetic energy.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/hyper.py [--tol 1e-2 1e-3 1e-4] [--out DIR]

(one BLAS thread: the NNLS fit is many small matrix-vector products, which thread contention on a
shared machine slows by orders of magnitude.)
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import jaxdem_pod  # noqa: E402,F401
from jaxdem_pod.app import config as C  # noqa: E402
from jaxdem_pod.app import io  # noqa: E402
from jaxdem_pod.app.experiments import run_experiment  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--tol", type=float, nargs="+", default=[1e-2, 1e-3, 1e-4])
    ap.add_argument("--modes", type=int, default=10)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="hyper_bench_"))
    base = (ROOT / "experiments/beam_vibration.toml").read_text()
    rows = []
    for tol in args.tol:
        cfg = C.parse_config(base, ROOT / "experiments", overrides=[f"rom.modes=[{args.modes}]",
                                                                   f"hyper_reduction.tolerance={tol!r}",
                                                                   f"hyper_reduction.modes={args.modes}"],
                             default_name=f"beam_hyper_{tol:g}")
        t0 = time.perf_counter()
        path = run_experiment(cfg, out / f"tol_{tol:g}", only=["full_undamped", f"rom_m{args.modes}",
                                                              f"hrom_m{args.modes}"], progress=False)
        wall = time.perf_counter() - t0
        res = io.read_results(path)["cases"]
        rows.append((tol, res, wall))
        print(f"tol {tol:g}: done in {wall:.1f} s -> {path}", flush=True)

    print()
    hdr = ("tol", "bonds kept", "of", "spheres", "RMSE vs full %", "RMSE vs rom %", "rom RMSE vs full %",
           "k", "hrom step ms", "rom step ms", "step ratio", "full wall s", "hrom wall s", "speed-up",
           "hrom max(KE+BE) J", "rom max KE J", "train s", "fit s")
    print(" | ".join(hdr))
    for tol, res, _ in rows:
        h, r, f = res[f"hrom_m{args.modes}"], res[f"rom_m{args.modes}"], res["full_undamped"]
        a = h.attrs
        etot = h.kinetic_energy + h.extra["bond_energy"]
        vals = (f"{tol:g}", a["n_sampled_bonds"], a["n_bonds"], a["n_sub_spheres"], f"{a['rmse_percent']:.4g}",
                f"{a['rmse_vs_rom_percent']:.4g}", f"{r.attrs['rmse_percent']:.4g}", a["k"],
                f"{1e3 * a['step_cost_s']:.4g}", f"{1e3 * a['rom_step_cost_s']:.4g}",
                f"{a['rom_step_cost_s'] / a['step_cost_s']:.3g}", f"{f.wall_time_s:.3g}",
                f"{h.wall_time_s:.3g}", f"{f.wall_time_s / h.wall_time_s:.3g}",
                f"{etot.max():.4g}", f"{np.max(r.kinetic_energy):.4g}",
                f"{a['training_time_s']:.3g}", f"{a['fit_time_s']:.3g}")
        print(" | ".join(str(v) for v in vals))


if __name__ == "__main__":
    main()
