"""Compare two results files case by case: every dataset and attribute, timings aside.

    .venv/bin/python benchmarks/compare_results.py A.h5 B.h5 [--rtol 1e-10] [--quiet]

For each dataset present in both files: the largest relative difference
max|a - b| / max(max|a|, tiny), reported as "equal" when it is at most --rtol. Attributes are
compared the same way (strings exactly). Timings (``*_time_s``, ``*time_s``), provenance
(``start_time``, ``host``, ``package_version``, ``jax_version``) and the checkpoints are not
compared. The root ``config`` attribute (the resolved TOML) is compared key by key: keys only in
one file are listed (a new config key is not a change of results), differing values fail.
Datasets, attributes or cases present in only one file are listed. Exit status 0 when every
common dataset and attribute is equal within --rtol, 1 otherwise.
"""
from __future__ import annotations

import argparse
import sys
import tomllib

import h5py
import numpy as np

IGNORED_ATTRS = {"start_time", "host", "package_version", "jax_version", "complete", "error"}
SKIP_GROUPS = {"checkpoints", "_incoming"}


def _timing(name: str) -> bool:
    """Wall-clock measurements: attributes such as wall_time_s, step_cost_s, *_mean_iteration_s
    and datasets such as calibration/iteration_time."""
    base = name.rsplit("/", 1)[-1]
    return (base.endswith("_s") and any(w in base for w in ("time", "cost", "iteration"))) or base.endswith("iteration_time")


def _walk(group, prefix=""):
    """{path: dataset or group} below `group`, checkpoints left out."""
    out = {}
    for key, item in group.items():
        if not prefix and key in SKIP_GROUPS:
            continue
        path = f"{prefix}/{key}" if prefix else key
        out[path] = item
        if isinstance(item, h5py.Group):
            out.update(_walk(item, path))
    return out


def _rel(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return np.inf
    if a.dtype.kind in "SUO" or b.dtype.kind in "SUO":
        return 0.0 if np.array_equal(a, b) else np.inf
    if a.dtype == bool or b.dtype == bool:
        return 0.0 if np.array_equal(a, b) else np.inf
    a, b = a.astype(float), b.astype(float)
    if a.size == 0:
        return 0.0
    same_nan = np.isnan(a) & np.isnan(b)
    if np.any(np.isnan(a) != np.isnan(b)):
        return np.inf
    a, b = np.where(same_nan, 0.0, a), np.where(same_nan, 0.0, b)
    scale = max(float(np.max(np.abs(a))), float(np.max(np.abs(b))), 1e-300)
    return float(np.max(np.abs(a - b))) / scale


def _flat(doc, prefix=""):
    out = {}
    if isinstance(doc, dict):
        for k, v in doc.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else k))
    elif isinstance(doc, list) and doc and all(isinstance(x, dict) for x in doc):
        for i, v in enumerate(doc):
            out.update(_flat(v, f"{prefix}.{i}"))
    else:
        out[prefix] = doc
    return out


def compare_config(a: str, b: str) -> tuple[list[str], list[str]]:
    """(failures, notes) of two resolved TOML texts."""
    fa, fb = _flat(tomllib.loads(a)), _flat(tomllib.loads(b))
    fails = [f"config {k}: {fa[k]!r} != {fb[k]!r}" for k in sorted(set(fa) & set(fb)) if fa[k] != fb[k]]
    notes = [f"config {k}: only in A" for k in sorted(set(fa) - set(fb))]
    notes += [f"config {k}: only in B" for k in sorted(set(fb) - set(fa))]
    return fails, notes


def compare(path_a: str, path_b: str, rtol: float = 1e-10) -> tuple[list[str], list[str], dict]:
    """(failures, notes, stats) of two results files."""
    fails: list[str] = []
    notes: list[str] = []
    stats = {"datasets": 0, "attributes": 0, "max_rel": 0.0}
    with h5py.File(path_a, "r") as fa, h5py.File(path_b, "r") as fb:
        ca, cb = fa.attrs.get("config"), fb.attrs.get("config")
        if ca is not None and cb is not None:
            f, n = compare_config(str(ca), str(cb))
            fails += f
            notes += n
        ia, ib = _walk(fa), _walk(fb)
        ia[""], ib[""] = fa, fb
        for path in sorted(set(ia) | set(ib)):
            where = path or "/"
            if path not in ib:
                notes.append(f"{where}: only in A")
                continue
            if path not in ia:
                notes.append(f"{where}: only in B")
                continue
            xa, xb = ia[path], ib[path]
            if isinstance(xa, h5py.Dataset) and isinstance(xb, h5py.Dataset) and not _timing(path):
                d = _rel(xa[()], xb[()])
                stats["datasets"] += 1
                stats["max_rel"] = max(stats["max_rel"], d)
                if d > rtol:
                    fails.append(f"{where}: max relative difference {d:.3e}")
            elif isinstance(xa, h5py.Dataset) != isinstance(xb, h5py.Dataset):
                fails.append(f"{where}: a dataset in one file, a group in the other")
            for key in sorted(set(xa.attrs) | set(xb.attrs)):
                if key in IGNORED_ATTRS or key == "config" or _timing(key):
                    continue
                if key not in xb.attrs or key not in xa.attrs:
                    notes.append(f"{where} @{key}: only in {'A' if key in xa.attrs else 'B'}")
                    continue
                d = _rel(xa.attrs[key], xb.attrs[key])
                stats["attributes"] += 1
                if d > rtol:
                    fails.append(f"{where} @{key}: {xa.attrs[key]!r} vs {xb.attrs[key]!r} (relative {d:.3e})")
                else:
                    stats["max_rel"] = max(stats["max_rel"], d)
    return fails, notes, stats


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a")
    p.add_argument("b")
    p.add_argument("--rtol", type=float, default=1e-10)
    p.add_argument("--quiet", action="store_true", help="print the summary line only")
    args = p.parse_args(argv)
    fails, notes, stats = compare(args.a, args.b, args.rtol)
    if not args.quiet:
        for line in notes:
            print(f"  note: {line}")
        for line in fails:
            print(f"  DIFFERS: {line}")
    verdict = "EQUAL" if not fails else f"{len(fails)} DIFFERENCES"
    print(f"{args.a} vs {args.b}: {verdict} ({stats['datasets']} datasets, {stats['attributes']} attributes "
          f"compared, largest relative difference {stats['max_rel']:.3e}, rtol {args.rtol:g}; {len(notes)} notes)")
    return 0 if not fails else 1


if __name__ == "__main__":
    sys.exit(main())
