"""One command for the performance table: the full-order step cost (benchmarks/full_order.py),
the beam's probe error against YADE (benchmarks/check_beam_vs_yade.py) and, with --apps, the
reduced runs vs full order of Applications 1 and 3 (benchmarks/applications.py), written to one
JSON file.

    .venv/bin/python benchmarks/run_all.py [--out benchmarks/results.json] [--sizes ...] [--quick] [--apps]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import applications  # noqa: E402
import check_beam_vs_yade  # noqa: E402
import full_order  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(Path(__file__).resolve().parent / "results.json"))
    p.add_argument("--sizes", default="beam,20000,200000")
    p.add_argument("--engine", default="fast,general,floor")
    p.add_argument("--quick", action="store_true", help="beam only, no YADE check")
    p.add_argument("--apps", action="store_true", help="also time the reduced runs of Applications 1 and 3")
    a = p.parse_args(argv)
    sizes = "beam" if a.quick else a.sizes
    print(full_order.HEADER, flush=True)
    rows = full_order.run(sizes.split(","), a.engine.split(","), log=lambda s: print(s, flush=True))
    result = {"full_order": rows}
    if not a.quick:
        err, timing, model = check_beam_vs_yade.probe_error()
        result["beam_vs_yade"] = {"probe_z_rel_l2": err, **timing, "bonds": model.bonds.size}
        print(f"beam probe z relative L2 error vs YADE: {err:.4e}", flush=True)
    if a.apps:
        result["applications"] = applications.main(["--hyper"])
    Path(a.out).write_text(json.dumps(result, indent=1))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
