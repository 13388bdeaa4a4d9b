"""The a-posteriori error estimate against the true Eq. 24 RMSE over the reduced cases of results
files (issue 16), and what it cost: the estimate as the app stored it (`error_estimate_percent`,
`error_estimate_time_s`; `reduced.estimate` from the run's own full-order force at its field
frames, so it cannot be recomputed from a results file).

    .venv/bin/python benchmarks/error_estimate.py RESULTS.h5 [RESULTS.h5 ...]

Prints a table with one row per reduced case (name, k, true RMSE %, estimate %, their ratio,
the estimate's time / the run's wall_time_s, both compiled, and (estimate + setup) / (wall_time_s +
compile_time_s), both with what they compile: the setup, `error_estimate_setup_time_s`, is what the
estimates of one model share, the block-Jacobi stiffness and the one compilation of the
linearised force, paid by the first plain case of each model), then the two measures of the issue:
how many cases lie within a factor 3, and the Spearman rank correlation of estimate and truth, and
the medians of the costs. Files written before the setup was kept apart have it inside
`error_estimate_time_s`. The run's wall time includes the frames' full-order forces, which only
the estimate needs (`benchmarks/README.md` has their share). Hyper-reduced cases take the plain
case's estimate and their deviation from it (`app.estimates.hyper_estimated_error`).
"""
from __future__ import annotations

import sys
from pathlib import Path

import h5py
import numpy as np
import scipy.stats


def cases(path):
    """[(experiment:case, group attrs)] of the reduced cases with a true RMSE and an estimate."""
    out = []
    with h5py.File(path, "r") as f:
        stem = Path(path).stem

        def visit(name, g):
            if isinstance(g, h5py.Group) and g.attrs.get("kind") in ("reduced", "hyper_reduced") \
                    and "rmse_percent" in g.attrs and "error_estimate_percent" in g.attrs:
                out.append((f"{stem}:{name}", dict(g.attrs)))
        f.visititems(visit)
    return out


def main(paths):
    rows, attrs = [], []
    for path in paths:
        for name, a in cases(path):
            attrs.append(a)
            wall, comp, est_t = a["wall_time_s"], a["compile_time_s"], a["error_estimate_time_s"]
            setup = float(a.get("error_estimate_setup_time_s", 0.0))
            rows.append((name, a["kind"], int(a["k"]), a["rmse_percent"], a["error_estimate_percent"],
                         est_t, setup, est_t / max(wall, 1e-9), (est_t + setup) / max(wall + comp, 1e-9)))
    print("| case | k | true RMSE % | estimate % | estimate / true | estimate s | setup s | / run wall "
          "| (estimate + setup) / (run wall + compile) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, _, k, true, est, est_t, setup, c1, c2 in rows:
        print(f"| {name} | {k} | {true:.3g} | {est:.3g} | {est / true:.2f} | {est_t:.3g} | {setup:.3g} | {c1:.3f} "
              f"| {c2:.3f} |")
    true = np.array([r[3] for r in rows])
    est = np.array([r[4] for r in rows])
    within = np.sum((est / true <= 3) & (est / true >= 1 / 3))
    rho = scipy.stats.spearmanr(true, est).statistic if len(rows) > 2 else float("nan")
    print(f"\n{within} of {len(rows)} within a factor 3; Spearman rank correlation {rho:.3f}")
    plain = [r for r in rows if r[1] == "reduced"]
    if plain:
        c1, c2 = np.array([r[7] for r in plain]), np.array([r[8] for r in plain])
        print(f"plain reduced cases ({len(plain)}): estimate time / run wall median {np.median(c1):.3f} "
              f"(max {c1.max():.3f}), (estimate + setup) / (run wall + compile) median {np.median(c2):.3f} "
              f"(max {c2.max():.3f})")
        for path in paths:  # the setup is shared by a model's cases: the experiment's totals
            stem = Path(path).stem + ":"
            mine = [(a, r) for a, r in zip(attrs, rows) if r[0].startswith(stem) and r[1] == "reduced"]
            if mine:
                est_total = sum(r[5] + r[6] for _, r in mine)
                run_total = sum(a["wall_time_s"] + a["compile_time_s"] for a, _ in mine)
                print(f"{Path(path).stem}: {len(mine)} plain cases, estimates + setup {est_total:.3g} s against their "
                      f"runs' wall + compile {run_total:.3g} s ({est_total / run_total:.3f})")
    return rows


if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1].startswith("--"):
        raise SystemExit(__doc__)
    main(sys.argv[1:])
