"""The a-posteriori error estimate against the true Eq. 24 RMSE over the reduced cases of results
files (issue 16): the estimate is recomputed from each case's stored fields alone (`reduced.estimate`,
as the app stores it in `error_estimate_percent`), so results written before the estimate existed
can be checked too.

    .venv/bin/python benchmarks/error_estimate.py [--calibration=C] [--full-frames] RESULTS.h5 [RESULTS.h5 ...]

Prints one row per reduced case as it goes (name, k, true RMSE %, estimate %, frame stride, cost
of the estimate / the run's wall time), then a table with the ratio and the two measures of the
issue: how many cases lie within a factor 3, and the Spearman rank correlation of estimate and
truth. The frame stride is the app's budget (`estimate.frame_stride_for_budget`; --full-frames:
every field frame); 0 marks a hyper-reduced case, estimated from the plain case of its basis
(`app.estimates.hyper_estimated_error`).
"""
from __future__ import annotations

import sys
import time
from types import SimpleNamespace

import h5py
import numpy as np
import scipy.stats

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.app import estimates
from jaxdem_pod.app.build import build_setup
from jaxdem_pod.app.config import parse_config
from jaxdem_pod.reduced import estimate, rom


def cases(path):
    """(config, [(name, group attrs, fields, field_steps, steps, modes)]) of the reduced cases."""
    out = []
    with h5py.File(path, "r") as f:
        cfg = parse_config(f.attrs["config"])

        def visit(name, g):
            if isinstance(g, h5py.Group) and g.attrs.get("kind") in ("reduced", "hyper_reduced") \
                    and "rmse_percent" in g.attrs and "modes" in g:
                n_steps = g["time"].shape[0]
                out.append((name, dict(g.attrs), g["fields"][()], g["field_steps"][()], np.arange(n_steps),
                            g["modes"][()]))
        f.visititems(visit)
    return cfg, out


def main(paths, calibration=None, full_frames=False):
    rows = []
    for path in paths:
        cfg, found = cases(path)
        models = {}
        plain = {}
        # Plain reduced cases first: a hyper-reduced case's estimate builds on the plain case of its basis.
        for name, attrs, fields, field_steps, steps, modes in sorted(found, key=lambda c: c[1]["kind"] != "reduced"):
            density = attrs.get("density")
            k = int(attrs["k"])
            rec = SimpleNamespace(fields=fields.reshape(fields.shape[0], -1), field_steps=field_steps, steps=steps * k)
            partner = plain.get(name.replace("hrom", "rom", 1))
            t0 = time.perf_counter()
            if attrs["kind"] == "hyper_reduced" and partner is not None:
                _, est = estimates.hyper_estimated_error(partner, rec)
                pct, stride = est["error_estimate_percent"], 0
            else:
                if density not in models:
                    setup = build_setup(cfg, density=density, damping=0.0)
                    models[density] = (setup.model, estimate.block_jacobi(setup.model))
                model, jac = models[density]
                rmap = rom.reduced_map(model, modes)
                t0 = time.perf_counter()
                stride = 1 if full_frames else estimate.frame_stride_for_budget(fields.shape[0], steps.size,
                                                                                n_modes=modes.shape[1])
                per_frame, pct = estimate.error_estimate(model, rmap, rec, k=k, frame_stride=stride, jacobi_inv=jac,
                                                         calibration=calibration)
                plain[name] = SimpleNamespace(fields=rec.fields, field_steps=field_steps, error_estimate=per_frame,
                                              attrs={"error_estimate_percent": pct})
            cost = time.perf_counter() - t0
            rows.append((f"{cfg.name}:{name}", k, attrs["rmse_percent"], pct, stride,
                         cost / max(attrs["wall_time_s"], 1e-9)))
            print(*rows[-1], flush=True)
    print("| case | k | true RMSE % | estimate % | estimate / true | frame stride | estimate time / run wall |")
    print("|---|---|---|---|---|---|---|")
    for name, k, true, est, stride, cost in rows:
        print(f"| {name} | {k} | {true:.3g} | {est:.3g} | {est / true:.2f} | {stride} | {cost:.2f} |")
    true = np.array([r[2] for r in rows])
    est = np.array([r[3] for r in rows])
    within = np.sum((est / true <= 3) & (est / true >= 1 / 3))
    rho = scipy.stats.spearmanr(true, est).statistic if len(rows) > 2 else float("nan")
    print(f"\n{within} of {len(rows)} within a factor 3; Spearman rank correlation {rho:.3f}")
    return rows


if __name__ == "__main__":
    args = sys.argv[1:]
    cal, full = None, False
    while args and args[0].startswith("--"):
        opt = args.pop(0)
        if opt.startswith("--calibration="):
            cal = float(opt.split("=", 1)[1])
        elif opt == "--full-frames":
            full = True
        else:
            raise SystemExit(f"unknown option {opt}")
    main(args, cal, full)
