"""A map of where POD works (issue 16): Eq. 24 RMSE, projection error and lower bound of the
paper's basis across drive amplitude, start, drive frequency, damage onset and modes.

    .venv/bin/python benchmarks/rom_accuracy.py [--points beam,plate] [--only NAME,...] [--out DIR]

Each point is one run of a shipped experiment through the CLI (`jaxdem-pod run CONFIG --set ...`,
hyper-reduction off) from a base config, changing one thing at a time:

- beam: the elastic beam (experiments/beam_vibration_elastic.toml: 0.2 m, first bending pair
  6.07 kHz, no damage, ramp of one period) with rom.modes = [5, 10, 20, 50, 100]; drive amplitude
  1e-6 / 8e-6 / 8e-5 m; sudden start; drive frequency 0.2 / 0.6 / 1.2 of f1; damage onset
  eps_crack_onset 1e-4 / 1e-3; and the paper's literal beam (experiments/beam_vibration.toml: 0.4 m,
  driven at 0.93 f1 = 2.69 kHz, damaging, sudden start) with and without the ramp and damage;
- plate: experiments/plate_density_sweep_elastic.toml (first frequency f1 = 10.3 kHz at 4200
  kg/m^3, driven at 0.15 f1) and its damaging, sudden-start variants (five predicted densities, 23
  modes); drive amplitude 1e-6 / 8e-5 m; drive frequency 0.2 / 0.6 / 1.2 of f1; damage onset 1e-4;
  10 and 50 pooled modes.

Prints one markdown row per (point, case) with rmse_percent, rmse_projection_percent,
rmse_lower_bound_percent, rmse_global_percent and k, writes them to DIR/rom_accuracy.json and the
figures DIR/rom_accuracy.png (RMSE and its two floors against modes, one panel per beam point) and
DIR/rom_accuracy_plate.png (the five predictions of each plate point).
A beam point takes ~3 min and a plate point ~10 min on 2 CPU cores.
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import h5py
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from jaxdem_pod.app import cli  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
F1_ELASTIC = 6.07e3  # Hz, first bending pair of the 0.2 m beam (6.071 / 6.083 kHz, assembled stiffness)
# Hz, the elastic plate's first frequency at the middle predicted density 4200 kg/m^3 (eigsh of the
# rest stiffness of the free DOFs on Jacobian-vector products; 11.04 kHz at 3680 to 9.43 kHz at 5050,
# so the shipped 1.5 kHz drive is 0.14-0.16 f1).
F1_PLATE = 10.34e3
MODES = "[5,10,20,50,100]"
ATTRS = ("rmse_percent", "rmse_projection_percent", "rmse_lower_bound_percent", "rmse_global_percent", "k")

BEAM = "beam_vibration_elastic"
POINTS = {
    "beam": [
        ("elastic (A 8e-5, ramp 1, f/f1 0.41)", BEAM, []),
        ("A 8e-6", BEAM, ["load.amplitude=8e-6"]),
        ("A 1e-6", BEAM, ["load.amplitude=1e-6"]),
        ("sudden start", BEAM, ["load.ramp_periods=0"]),
        ("f/f1 0.2", BEAM, [f"load.frequency={0.2 * F1_ELASTIC:.1f}"]),
        ("f/f1 0.6", BEAM, [f"load.frequency={0.6 * F1_ELASTIC:.1f}"]),
        ("f/f1 1.2", BEAM, [f"load.frequency={1.2 * F1_ELASTIC:.1f}"]),
        ("eps_crack_onset 1e-3", BEAM, ["material.eps_crack_onset=1e-3"]),
        ("eps_crack_onset 1e-4 (damage)", BEAM, ["material.eps_crack_onset=1e-4"]),
        ("paper's literal beam (0.4 m, f/f1 0.93, damage, sudden)", "beam_vibration", []),
        ("0.4 m beam, ramp 1, no damage", "beam_vibration", ["load.ramp_periods=1", "material.eps_crack_onset=1e-2"]),
    ],
    "plate": [
        ("plate, elastic (ramp 1, no damage)", "plate_density_sweep_elastic", []),
        ("plate, sudden start", "plate_density_sweep_elastic", ["load.ramp_periods=0"]),
        ("plate, paper's literal (damage, sudden)", "plate_density_sweep", []),
        ("plate, A 1e-6", "plate_density_sweep_elastic", ["load.amplitude=1e-6"]),
        ("plate, A 8e-5", "plate_density_sweep_elastic", ["load.amplitude=8e-5"]),
        ("plate, f/f1 0.2", "plate_density_sweep_elastic", [f"load.frequency={0.2 * F1_PLATE:.1f}"]),
        ("plate, f/f1 0.6", "plate_density_sweep_elastic", [f"load.frequency={0.6 * F1_PLATE:.1f}"]),
        ("plate, f/f1 1.2", "plate_density_sweep_elastic", [f"load.frequency={1.2 * F1_PLATE:.1f}"]),
        ("plate, eps_crack_onset 1e-4 (damage)", "plate_density_sweep_elastic", ["material.eps_crack_onset=1e-4"]),
        ("plate, 10 modes", "plate_density_sweep_elastic", ["sweep.modes=10"]),
        ("plate, 50 modes", "plate_density_sweep_elastic", ["sweep.modes=50"]),
    ],
}


def run_point(config: str, overrides: list[str], out: Path) -> dict[str, dict]:
    """Run one config with overrides (hyper-reduction off) and return {case: attrs} of its reduced cases."""
    args = ["run", str(ROOT / "experiments" / f"{config}.toml"), "--out", str(out)]
    for s in overrides + ([f"rom.modes={MODES}"] if config.startswith("beam") else []):
        args += ["--set", s]
    # Only the plain reduced cases (and the full-order runs they need): no hyper-reduction.
    if config.startswith("beam"):
        args += ["--only", "full_undamped," + ",".join(f"rom_m{m}" for m in (5, 10, 20, 50, 100))]
    else:
        args += ["--only", ",".join(f"rom/rho{d}" for d in (3680, 3910, 4200, 4670, 5050))]
    if cli.main(args) != 0:
        raise RuntimeError(f"run failed: {' '.join(args)}")
    return reduced_attrs(next(out.glob("*.h5")))


def reduced_attrs(path: Path) -> dict[str, dict]:
    """{case: ATTRS} of the plain reduced cases (kind = reduced) of a results file."""
    rows = {}
    with h5py.File(path, "r") as f:
        def visit(name, g):
            if isinstance(g, h5py.Group) and g.attrs.get("kind") == "reduced":
                rows[name] = {a: float(g.attrs[a]) for a in ATTRS if a in g.attrs}
        f.visititems(visit)
    return rows


def figure(results: dict, path: Path) -> None:
    beam = {k: v for k, v in results.items() if any(c.startswith("rom_m") for c in v)}
    if not beam:
        return
    n = len(beam)
    cols = min(4, n)
    fig, axes = plt.subplots(-(-n // cols), cols, figsize=(4 * cols, 3.2 * -(-n // cols)), squeeze=False)
    for ax, (label, cases) in zip(axes.flat, beam.items()):
        ms = sorted(int(c.removeprefix("rom_m")) for c in cases)
        for attr, style, name in (("rmse_percent", "o-", "reduced run"), ("rmse_projection_percent", "s--",
                                   "projection on its basis"), ("rmse_lower_bound_percent", "^:", "best-basis bound")):
            ax.loglog(ms, [cases[f"rom_m{m}"].get(attr, float("nan")) for m in ms], style, label=name)
        ax.axhline(0.334, color="grey", lw=0.8)
        ax.set_title(label, fontsize=8)
        ax.set_xlabel("modes")
        ax.set_ylabel("%")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("Beam: Eq. 24 RMSE against modes (grey line: the paper's 0.334 % at 10 modes)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plate_figure(results: dict, path: Path) -> None:
    """Per plate point, the five rom/<rho> predictions' RMSE, projection error and bound (markers
    at each density), with the paper's Table 3 range shaded."""
    plate = {k: {c: a for c, a in v.items() if c.startswith("rom/")} for k, v in results.items()
             if any(c.startswith("rom/") for c in v)}
    if not plate:
        return
    fig, ax = plt.subplots(figsize=(10, 4.2))
    for x, (label, cases) in enumerate(plate.items()):
        for k, (attr, marker, name) in enumerate((("rmse_percent", "o", "reduced run"),
                                                  ("rmse_projection_percent", "s", "projection on its basis"),
                                                  ("rmse_lower_bound_percent", "^", "best-basis bound"))):
            ax.semilogy([x + 0.15 * (k - 1)] * len(cases), [a.get(attr, float("nan")) for a in cases.values()],
                        marker, ls="", ms=4, color=f"C{k}", label=name if x == 0 else None)
    ax.axhspan(0.7048, 0.9117, color="grey", alpha=0.25, label="paper's Table 3 (0.70-0.91 %)")
    ax.set_xticks(range(len(plate)), list(plate), rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("% (five unseen densities)")
    ax.legend(fontsize=7)
    ax.set_title("Plate: Eq. 24 RMSE of rom/<rho> per point of the map (23 pooled modes unless named)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--points", default="beam,plate")
    p.add_argument("--only", default="", help="comma-separated point labels (prefixes) to run")
    p.add_argument("--out", default="benchmarks/rom_accuracy_out")
    p.add_argument("--add", action="append", default=[], metavar="LABEL=RESULTS.h5",
                   help="take a point from a results file of an earlier run of its config (repeatable)")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    store = out / "rom_accuracy.json"
    results = json.loads(store.read_text()) if store.exists() else {}
    for item in a.add:
        label, path = item.split("=", 1)
        results[label] = reduced_attrs(Path(path))
    store.write_text(json.dumps(results, indent=1))
    wanted = [s for s in a.only.split(",") if s]
    for group in a.points.split(","):
        for label, config, overrides in POINTS[group]:
            if (wanted and not any(label.startswith(w) for w in wanted)) or label in results:
                continue
            with tempfile.TemporaryDirectory() as tmp:
                results[label] = run_point(config, overrides, Path(tmp))
            store.write_text(json.dumps(results, indent=1))
    print("| point | case | k | RMSE % | projection % | lower bound % | global % |")
    print("|---|---|---|---|---|---|---|")
    for label, cases in results.items():
        for case, v in cases.items():
            print(f"| {label} | {case} | {v.get('k', float('nan')):.0f} | {v.get('rmse_percent', float('nan')):.3g} | "
                  f"{v.get('rmse_projection_percent', float('nan')):.3g} | "
                  f"{v.get('rmse_lower_bound_percent', float('nan')):.3g} | {v.get('rmse_global_percent', float('nan')):.3g} |")
    figure(results, out / "rom_accuracy.png")
    plate_figure(results, out / "rom_accuracy_plate.png")
    return results


if __name__ == "__main__":
    main()
