"""Memory and time of the beam's probe-loss gradient, with and without per-chunk checkpointing.

    .venv/bin/python benchmarks/gradients.py [--steps 6000] [--chunks 200 100 50] [--run]

For the beam of experiments/calibrate_beam.toml (1987 spheres, 11173 bonds), the gradient of the
relative L2 probe loss w.r.t. density and young over --steps steps is lowered and compiled for
each chunk length (checkpoint on) and once without checkpointing; XLA's memory analysis gives the
temporary buffer size the compiled program needs (bytes, what grows with the number of stored
residuals). --run also executes each compiled gradient once (after a warm-up forward run) and
reports its wall time and the process's peak RSS afterwards (cumulative, so only the first run's
value is free of the others). Prints one line per variant; imports nothing from tests.
"""
from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import jax
import jax.numpy as jnp

import jaxdem_pod  # noqa: F401  (float64)
from jaxdem_pod.app import build, config as cf
from jaxdem_pod.studies import grad as gr

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--chunks", type=int, nargs="+", default=[200, 100, 50])
    ap.add_argument("--run", action="store_true", help="also run each gradient once (slow on CPU)")
    ap.add_argument("--no-plain", action="store_true", help="skip the variant without checkpointing")
    args = ap.parse_args()

    config = cf.load_config(ROOT / "experiments" / "calibrate_beam.toml")
    setup = build.build_setup(config)
    model, probe = setup.model, setup.probe
    recorder = gr.probe_recorder(model, [probe])
    params = {"density": jnp.float64(4370.0), "young": jnp.float64(2.61e10)}
    # The target only matters for --run (compilation and its memory analysis see its shape only).
    observed = (jax.jit(lambda p: gr.probe_history(p, model, recorder, args.steps, chunk=args.chunks[0]))(
        {k: 1.01 * v for k, v in params.items()})[:, 0, 2] if args.run else jnp.ones(args.steps))
    print(f"beam: {model.n_spheres} spheres, {model.bonds.size} bonds, {args.steps} steps", flush=True)

    variants = [(c, True) for c in args.chunks] + ([] if args.no_plain else [(args.chunks[0], False)])
    for chunk, ckpt in variants:
        def loss(p, observed, chunk=chunk, ckpt=ckpt):
            h = gr.probe_history(p, model, recorder, args.steps, chunk=chunk, checkpoint=ckpt)
            return gr.relative_l2(h[:, 0, 2], observed)

        t0 = time.perf_counter()
        compiled = jax.jit(jax.value_and_grad(loss)).lower(params, observed).compile()
        t_compile = time.perf_counter() - t0
        mem = compiled.memory_analysis()
        line = (f"chunk {chunk:4d} checkpoint {str(ckpt):5s}: temp {mem.temp_size_in_bytes / 2**20:10.1f} MiB, "
                f"args {mem.argument_size_in_bytes / 2**20:.1f} MiB, compile {t_compile:.1f} s")
        if args.run:
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(params, observed))
            rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10
            line += f", run {time.perf_counter() - t0:.1f} s, peak RSS so far {rss:.0f} MiB"
        print(line, flush=True)


if __name__ == "__main__":
    main()
