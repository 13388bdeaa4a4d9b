"""Reduced runs vs full order, end to end, for Applications 1 and 3 (Application 2: benchmarks/sweep.py).

    .venv/bin/python benchmarks/applications.py [--json out.json] [--hyper]

Runs the shipped experiment configs through the Python API (`app.experiments.run_experiment`)
with their defaults, into a temporary directory, and prints per case the run time without
compilation, the compilation time, and the full-order run's run time divided by the case's (same
horizon, same process, same machine state). Cases: beam (Application 1) full_undamped and rom_m10,
plus hrom_m10 with --hyper (a [hyper_reduction] section with tolerance 1e-2, 10 modes: its offline
training is not in the ratio); uniaxial tension and compression (Application 3) full, the
10-update cycles and the indicator-driven run. The accuracy of each case is in its own report
(`jaxdem-pod run ...`); this script only times.
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.app import config as C
from jaxdem_pod.app import io, report
from jaxdem_pod.app.experiments import run_experiment

EXP = Path(__file__).resolve().parents[1] / "experiments"

CASES = {
    "beam_vibration": ("full_undamped", ["rom_m10"]),
    "uniaxial_tension": ("full", ["adaptive_T330", "adaptive_indicator"]),
    "uniaxial_compression": ("full", ["adaptive_T350", "adaptive_indicator"]),
}


def time_cases(stem: str, full: str, others: list[str], out: Path, overrides=()) -> list[dict]:
    cfg = C.load_config(EXP / f"{stem}.toml", list(overrides))
    path = run_experiment(cfg, out / stem, only=(full, *others), progress=False)
    cases = io.read_results(path)["cases"]
    ref = cases[full].wall_time_s
    rows = []
    for name in (full, *others):
        r = cases[name]
        rows.append({"experiment": stem, "case": name, "run_s": r.wall_time_s, "compile_s": r.compile_time_s,
                     "speedup_vs_full": ref / r.wall_time_s if r.wall_time_s > 0 else float("nan"),
                     "full_order_steps": r.attrs.get("full_order_steps")})
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", default=None)
    p.add_argument("--hyper", action="store_true", help="also the hyper-reduced beam case hrom_m10")
    a = p.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for stem, (full, others) in CASES.items():
            overrides = []
            if stem == "beam_vibration" and a.hyper:
                others = [*others, "hrom_m10"]
                overrides = ["hyper_reduction.tolerance=0.01", "hyper_reduction.modes=10"]
            rows += time_cases(stem, full, others, Path(tmp), overrides)
    print(report.markdown_table(["experiment", "case", "run s", "compile s", "full / case", "full-order steps"],
                                [[r["experiment"], r["case"], r["run_s"], r["compile_s"], r["speedup_vs_full"],
                                  r["full_order_steps"]] for r in rows]))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
