"""Time `random_dense_packing` for ~2k, ~20k and ~200k spheres of r = 3.5 mm and report the packing fraction.

    python benchmarks/packing.py [--max-spheres 200000] [--json PATH]

Each case is generated once; its time includes jax compilation (a few seconds), which is part of
what a user waits for. min_gap_over_2r and min_depth_over_r in the JSON are the checks that the
spheres do not overlap (>= 1) and lie wholly inside the region (>= 1).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time

import jax
import numpy as np
from scipy.spatial import cKDTree

from jaxdem_pod.dem.packing import random_dense_packing
from jaxdem_pod.dem.regions import Box, Cylinder, depth, packing_fraction

RADIUS = 3.5e-3  # m, the packaged beam's spheres


def cube_for(n_spheres: int, fraction: float = 0.6) -> Box:
    """Cube that holds about n_spheres of RADIUS at `fraction`."""
    side = (n_spheres * 4 / 3 * math.pi * RADIUS**3 / fraction) ** (1 / 3)
    return Box(lo=(0.0, 0.0, 0.0), hi=(side, side, side))


CASES = [
    ("beam cylinder", 2_000, Cylinder(axis="y", center=(0.0, 0.0, 0.0), radius=0.02241, length=0.4)),
    ("cube", 2_000, cube_for(2_000)),
    ("cylinder R 50 mm", 20_000, Cylinder(axis="z", center=(0.0, 0.0, 0.0), radius=0.05, length=0.76)),
    ("cube", 20_000, cube_for(20_000)),
    ("cube", 200_000, cube_for(200_000)),
]


def run_case(name: str, region, seed: int) -> dict:
    start = time.perf_counter()
    spheres = random_dense_packing(region, RADIUS, seed=seed)
    seconds = time.perf_counter() - start
    nearest, _ = cKDTree(spheres[:, :3]).query(spheres[:, :3], k=2)
    return {
        "region": name,
        "spheres": int(len(spheres)),
        "fraction": packing_fraction(spheres, region),
        "seconds": seconds,
        "min_gap_over_2r": float(nearest[:, 1].min() / (2 * RADIUS)),
        "min_depth_over_r": float(depth(spheres[:, :3], region).min() / RADIUS),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-spheres", type=int, default=200_000, help="skip cases larger than this")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write the results to this JSON file")
    args = parser.parse_args()

    rows = []
    print(f"{'spheres':>8} {'region':<18} {'fraction':>8} {'seconds':>8}")
    for name, size, region in CASES:
        if size > args.max_spheres:
            continue
        row = run_case(name, region, args.seed)
        rows.append(row)
        print(f"{row['spheres']:>8} {row['region']:<18} {row['fraction']:>8.4f} {row['seconds']:>8.1f}", flush=True)

    if args.json:
        meta = {"radius_m": RADIUS, "seed": args.seed, "cpus": os.cpu_count(), "load_average": os.getloadavg(),
                "machine": platform.processor() or platform.machine(), "jax": jax.__version__, "numpy": np.__version__}
        with open(args.json, "w") as f:
            json.dump({"meta": meta, "results": rows}, f, indent=2)


if __name__ == "__main__":
    main()
