"""POD cost: the SVD paths of `reduced.pod.pod_basis` on snapshot matrices of the plate's size
(5385 free DOFs x 5000 snapshots, the pooled basis of Application 2) and of a 20k-sphere specimen
with 10,000 snapshots (60,000 x 10,000, 4.8 GB in float64).

    python benchmarks/pod.py [--large]

The matrices are synthetic (random modes, singular values decaying like 0.97^i, float64); the
timing does not depend on the content. Prints a table: method, shape, wall s, peak RSS GB.
"""
from __future__ import annotations

import argparse
import resource
import time

import jaxdem_pod  # noqa: F401  (float64)
import numpy as np

from jaxdem_pod.app import report
from jaxdem_pod.reduced import pod


def synthetic(n: int, f: int, rank: int = 400, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    left = rng.standard_normal((n, rank)) / np.sqrt(n)
    right = rng.standard_normal((rank, f)) * (0.97 ** np.arange(rank))[:, None]
    return (left @ right).T  # fields [F, n]


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--large", action="store_true", help="also the 60,000 x 10,000 matrix (needs ~12 GB)")
    args = ap.parse_args()
    rows = []
    cases = [((5385, 5000), m, n) for m, n in (("svd", None), ("snapshots", None), ("auto", 23))]
    if args.large:
        cases.append(((60000, 10000), "auto", 100))
    for (n, f), method, n_modes in cases:
        fields = synthetic(n, f)
        free = np.ones(n, bool)
        t0 = time.perf_counter()
        basis = pod.pod_basis(fields, free, n_modes=n_modes, method=method)
        wall = time.perf_counter() - t0
        rows.append([method if n_modes is None else f"{method} (n_modes {n_modes})", f"{n} x {f}", wall,
                     basis.values.size, peak_rss_gb()])
        del fields
    print(report.markdown_table(["method", "DOFs x snapshots", "wall s", "values computed", "peak RSS GB (process)"],
                                rows))


if __name__ == "__main__":
    main()
