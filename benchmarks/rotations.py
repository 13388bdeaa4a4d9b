"""Cost per bond-step of the full-order step with rotations (`[model] rotations = true`) against
the translation-only step, on the beam of Application 3 (experiments/uniaxial_compression.toml).

    .venv/bin/python benchmarks/rotations.py [--steps 1000] [--reps 5] [--laws permanent,general]

Every case runs the same compiled chunk (`dynamics.run_chunk`, the app's recorder: probe, the
driven face's reaction, fields every 10 steps, bond energy) from rest, on the permanent-bond law
the config selects and on the general law (creation and removal masks kept). All cases are
compiled first and then timed in turn, round after round (`full_order.interleaved`), so that load
from elsewhere falls on all alike. Prints best-of-reps wall and cpu ns per bond-step and the
ratio with / without rotations measured in the same run.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.app import config as C
from jaxdem_pod.app.build import build_setup
from jaxdem_pod.dem import dynamics as dy, model as md

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from full_order import compiled_chunk, interleaved  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--laws", default="permanent,general")
    a = p.parse_args(argv)
    cases = []
    for law in a.laws.split(","):
        for rotations in (False, True):
            cfg = C.load_config(ROOT / "experiments" / "uniaxial_compression.toml",
                                [f"model.rotations={str(rotations).lower()}"])
            setup = build_setup(cfg)
            model = setup.model if law == "permanent" else md.with_general_law(setup.model)
            call, comp, _ = compiled_chunk(model, dy.full_map(model), setup.recorder(), a.steps)
            cases.append((law, rotations, call, comp))
    per = 1e9 / (a.steps * setup.model.bonds.size)
    rows = [(law, rotations, wall * per, cpu * per, comp) for (law, rotations, _, comp), (wall, cpu)
            in zip(cases, interleaved([c[2] for c in cases], a.reps))]
    print(f"beam, {setup.model.bonds.size} bonds, {a.steps} steps, best of {a.reps}")
    print("| bond law | rotations | wall ns/bond-step | cpu ns/bond-step | compile s | wall ratio | cpu ratio |")
    print("|---|---|---|---|---|---|---|")
    for law, rotations, wall, cpu, comp in rows:
        base = next(r for r in rows if r[0] == law and not r[1])
        print(f"| {law} | {'yes' if rotations else 'no'} | {wall:.0f} | {cpu:.0f} | {comp:.1f} | "
              f"{wall / base[2]:.2f} | {cpu / base[3]:.2f} |")
    return rows


if __name__ == "__main__":
    main()
