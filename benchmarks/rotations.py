"""Cost per bond-step of the full-order step with rotations (`[model] rotations = true`) against
the translation-only step, on the beam of Application 3 (experiments/uniaxial_compression.toml).

    .venv/bin/python benchmarks/rotations.py [--steps 1000] [--reps 5] [--laws permanent,general]

Every case runs the same compiled chunk (`dynamics.run_chunk`, the app's recorder: probe, the
driven face's reaction, fields every 10 steps, bond energy) from rest, on the permanent-bond law
the config selects and on the general law (creation and removal masks kept). With rotations the
app's recorder also records the work of the loads (`make_recorder(..., work=True)`, the energy
balance that warns of YADE's energy creation, docs/rotations.md 9.6), which translation-only runs
do not: the rotating cases run once with the same recorder as the translation-only ones (the
engine's cost, "rotations") and once with the app's ("+ energy balance"). All cases are compiled
first and then timed in turn, round after round (`full_order.interleaved`), so that load from
elsewhere falls on all alike. Prints best-of-reps wall and cpu ns per bond-step and the ratio to
the translation-only case of the same law measured in the same run.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.app import config as C
from jaxdem_pod.app.build import build_setup
from jaxdem_pod.dem import dynamics as dy, model as md
from jaxdem_pod.pytree import replace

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
        for rotations, work in ((False, False), (True, False), (True, True)):
            cfg = C.load_config(ROOT / "experiments" / "uniaxial_compression.toml",
                                [f"model.rotations={str(rotations).lower()}"])
            setup = build_setup(cfg)
            model = setup.model if law == "permanent" else md.with_general_law(setup.model)
            call, comp, _ = compiled_chunk(model, dy.full_map(model), replace(setup.recorder(), work=work), a.steps)
            label = "+ energy balance" if work else ("yes" if rotations else "no")
            cases.append((law, label, call, comp))
    per = 1e9 / (a.steps * setup.model.bonds.size)
    rows = [(law, label, wall * per, cpu * per, comp) for (law, label, _, comp), (wall, cpu)
            in zip(cases, interleaved([c[2] for c in cases], a.reps))]
    print(f"beam, {setup.model.bonds.size} bonds, {a.steps} steps, best of {a.reps}")
    print("| bond law | rotations | wall ns/bond-step | cpu ns/bond-step | compile s | wall ratio | cpu ratio |")
    print("|---|---|---|---|---|---|---|")
    for law, label, wall, cpu, comp in rows:
        base = next(r for r in rows if r[0] == law and r[1] == "no")
        print(f"| {law} | {label} | {wall:.0f} | {cpu:.0f} | {comp:.1f} | "
              f"{wall / base[2]:.2f} | {cpu / base[3]:.2f} |")
    return rows


if __name__ == "__main__":
    main()
