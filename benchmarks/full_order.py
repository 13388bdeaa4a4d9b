"""Full-order step cost: ns per bond-step, steps/s, compile time and peak memory, for the beam and for
boxes of generated spheres, with the permanent-bond law ("fast", what `build_model` picks when the
bonds cannot break) and the general law on every slot ("general", what it picks otherwise), and a
bare linear-spring kernel
with the same data layout ("floor").

    .venv/bin/python benchmarks/full_order.py [--sizes beam,20000,200000] [--engine fast,general]
                                              [--packing fcc|random] [--json out.json] [--budget S]

Boxes are jittered FCC lattices at packing fraction 0.6 by default (seconds to build even at 2M
spheres); `--packing random` uses `dem.packing.random_dense_packing` instead (minutes at 200k).
Every box is fixed on its y = min face and driven on its y = max face by a sine, undamped, with the
beam's material and time step. Timings are best-of-3 of one compiled chunk; "cpu" is process CPU
time (all threads), which is less sensitive than wall time to other load on the machine.
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

import jaxdem_pod  # noqa: F401  (float64)
import jax
from jaxdem_pod.dem import cpm, dynamics as dy, loads as ld, model as md, specimen as sp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from check_beam_vs_yade import DT, beam_setup  # noqa: E402

RADIUS = 3.5e-3  # m, the beam's spheres


def fcc_box(n_target: int, radius: float = RADIUS, fraction: float = 0.6, jitter: float = 0.02, seed: int = 0):
    """About n_target spheres on an FCC lattice scaled to packing fraction `fraction`, each centre
    moved by a uniform random vector of up to `jitter` radii (so no pair sits exactly on the bond
    threshold). Returns positions [N, 3] (m), radii [N] (m)."""
    a = (16.0 * np.pi / 3.0 / fraction) ** (1.0 / 3.0) * radius  # cubic cell side: 4 spheres per a^3
    m = max(1, int(round((n_target / 4.0) ** (1.0 / 3.0))))
    nx, ny, nz = m, 2 * m, max(1, m // 2)  # elongated along y, the loading axis
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 1, 3)
    x = ((g + basis[None]) * a).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    x = x + rng.uniform(-jitter, jitter, x.shape) * radius
    x -= x.mean(axis=0)
    return x, np.full(x.shape[0], radius)


def random_box(n_target: int, radius: float = RADIUS, seed: int = 0):
    from jaxdem_pod.dem import packing, regions
    side = (n_target * 4.0 / 3.0 * np.pi * radius ** 3 / 0.6 / 2.0) ** (1.0 / 3.0)
    arr = packing.random_dense_packing(regions.Box((0, 0, 0), (side, 2 * side, side)), radius, seed)
    return arr[:, :3] - arr[:, :3].mean(axis=0), arr[:, 3]


def box_setup(n_target: int, packing: str = "fcc"):
    x, r = (fcc_box if packing == "fcc" else random_box)(n_target)
    spec = sp.Specimen(positions=x, radii=r)
    y = x[:, 1]
    fixed = np.flatnonzero(y <= y.min() + 2 * RADIUS)
    driven = np.flatnonzero(y >= y.max() - 2 * RADIUS)
    loads = ld.LoadBuilder(spec.n_spheres).fix(fixed).sine(driven, (0.0, 0.0, 1.0), 8e-5, 2500.0).build()
    material = cpm.CpmMaterial()
    model, cm = md.build_model(spec, material, loads, DT, damping=0.0)
    probe = int(np.argmin(np.linalg.norm(x, axis=1)))
    return spec, model, cm, probe, driven


def _device_bytes() -> int:
    return int(sum(a.nbytes for a in jax.live_arrays()))


def compiled_chunk(model, cmap, rec, steps: int):
    """(call, compile s, device bytes): one compiled chunk of `steps` steps (blocks of 10) of
    dynamics.run_chunk from rest, run once; call() runs it again and waits for it."""
    state = dy.initial_state(model, cmap)
    block = 10 if steps % 10 == 0 else 1
    t0 = time.perf_counter()
    fn = dy.run_chunk_jit.lower(model, cmap, rec, 1, steps // block, block, state).compile()
    compile_s = time.perf_counter() - t0
    call = lambda: jax.block_until_ready(fn(model, cmap, rec, state))  # noqa: E731
    out = call()
    dev_peak = _device_bytes()
    del out
    return call, compile_s, dev_peak


def interleaved(calls, reps: int = 3):
    """[(best wall s, best cpu s)] of each call, the calls run in turn within each of `reps`
    rounds, so that load from elsewhere on the machine falls on all of them alike."""
    best = [[np.inf, np.inf] for _ in calls]
    for _ in range(reps):
        for b, call in zip(best, calls):
            t0, c0 = time.perf_counter(), time.process_time()
            call()
            b[0], b[1] = min(b[0], time.perf_counter() - t0), min(b[1], time.process_time() - c0)
    return [tuple(b) for b in best]


def timed_chunk(model, cmap, rec, steps: int, reps: int = 3):
    """(best wall s, best cpu s, compile s, device bytes) of one compiled chunk of `steps` steps
    (blocks of 10) of dynamics.run_chunk from rest."""
    call, compile_s, dev_peak = compiled_chunk(model, cmap, rec, steps)
    (best_w, best_c), = interleaved([call], reps)
    return best_w, best_c, compile_s, dev_peak


def measure(model, probe, driven, engine: str, steps: int, energy: bool = False, reps: int = 3):
    """Compile and time one chunk of `steps` steps (blocks of 10) of run_chunk."""
    if engine == "fast" and not model.bond_law.permanent:
        raise RuntimeError("the permanent-bond law does not apply to this model")
    if engine == "general":
        model = md.with_general_law(model)
    cmap = dy.full_map(model)
    rec = dy.make_recorder(model.n_spheres, [probe], [driven], field_stride=10, energy=energy)
    best_w, best_c, compile_s, dev_peak = timed_chunk(model, cmap, rec, steps, reps)
    nb = model.bonds.size
    return {
        "engine": engine, "spheres": model.n_spheres, "bonds": nb, "steps": steps,
        "ns_per_bond_step": best_w / steps / nb * 1e9, "cpu_ns_per_bond_step": best_c / steps / nb * 1e9,
        "steps_per_s": steps / best_w, "compile_s": compile_s,
        "device_bytes": dev_peak, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def sphere_table(i, j, n: int):
    """[K, N] bond index and sign (+1 on the i side, -1 on the j side, 0 for padding) of every
    sphere's bonds, K the largest degree (host side)."""
    i, j = np.asarray(i), np.asarray(j)
    s = i.shape[0]
    idx = np.concatenate([i, j])
    slot, sign = np.tile(np.arange(s), 2), np.repeat([1.0, -1.0], s)
    order = np.argsort(idx, kind="stable")
    idx_s = idx[order]
    rank = np.arange(2 * s) - np.searchsorted(idx_s, idx_s, side="left")
    table, sgn = np.zeros((rank.max() + 1, n), np.int32), np.zeros((rank.max() + 1, n))
    table[rank, idx_s], sgn[rank, idx_s] = slot[order], sign[order]
    return table, sgn


def measure_floor(model, steps: int, reps: int = 3):
    """Bare-kernel floor: the step structure of the engine (gathers of u and v at i and j, a
    per-bond force, assembly, a leapfrog update) with a linear spring f = k (w + c dv) instead of
    the CPM law, in its fastest layout here: per-component gathers and assembly by gathers through
    a per-sphere bond table (the engine's row gathers and scatter-add cost the spring 20 ns per
    bond-step on the beam instead of 15; for the CPM law they are the faster choice)."""
    import jax.numpy as jnp
    n, nb = model.n_spheres, model.bonds.size
    t, sg = (jnp.asarray(a) for a in sphere_table(model.bonds.i, model.bonds.j, n))
    inv_m = 1.0 / np.asarray(model.dof_masses()).reshape(n, 3)
    i, j = model.bonds.i, model.bonds.j

    @jax.jit
    def run(u, v, inv_m):
        def body(c, _):
            u, v = c
            w = [u[:, a][j] - u[:, a][i] for a in range(3)]
            dv = [v[:, a][j] - v[:, a][i] for a in range(3)]
            force = [1e7 * (w[a] + 1e-7 * dv[a]) for a in range(3)]
            f = []
            for a in range(3):
                acc = jnp.zeros(n)
                for k in range(t.shape[0]):
                    acc = acc + sg[k] * force[a][t[k]]
                f.append(acc)
            v = v + DT * jnp.stack(f, axis=1) * inv_m
            return (u + DT * v, v), None

        return jax.lax.scan(body, (u, v), None, length=steps)[0]

    rng = np.random.default_rng(0)
    u = jnp.asarray(1e-7 * rng.standard_normal((n, 3)))
    v = jnp.zeros((n, 3))
    jax.block_until_ready(run(u, v, inv_m))
    best_w = best_c = np.inf
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(run(u, v, inv_m))
        best_w = min(best_w, time.perf_counter() - t0)
        best_c = min(best_c, time.process_time() - c0)
    return {"engine": "floor", "spheres": n, "bonds": nb, "steps": steps,
            "ns_per_bond_step": best_w / steps / nb * 1e9, "cpu_ns_per_bond_step": best_c / steps / nb * 1e9,
            "steps_per_s": steps / best_w, "compile_s": float("nan"), "device_bytes": _device_bytes(),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def steps_for(n_bonds: int, budget_s: float, ns_guess: float = 100.0) -> int:
    """Chunk length that runs in about budget_s at ns_guess ns per bond-step (multiple of 10)."""
    return int(max(10, min(1000, budget_s / (ns_guess * 1e-9 * n_bonds)) // 10 * 10))


def run(sizes, engines, packing="fcc", budget_s=3.0, ns_guess=100.0, log=print):
    rows = []
    for size in sizes:
        t0 = time.perf_counter()
        if size == "beam":
            _, model, _, probe, driven = beam_setup()
        else:
            _, model, _, probe, driven = box_setup(int(size), packing)
        build_s = time.perf_counter() - t0
        steps = steps_for(model.bonds.size, budget_s, ns_guess)
        for engine in engines:
            if engine == "floor":
                row = measure_floor(model, steps)
            else:
                row = measure(model, probe, driven, engine, steps)
            row.update(case=str(size), build_s=build_s, backend=jax.default_backend(),
                       device=str(jax.devices()[0]), jax=jax.__version__)
            rows.append(row)
            log(format_row(row))
    return rows


HEADER = (f"{'case':>8s} {'engine':>7s} {'spheres':>8s} {'bonds':>9s} {'steps':>5s} {'ns/bond-step':>12s} "
          f"{'cpu ns/b-s':>10s} {'steps/s':>9s} {'compile s':>9s} {'build s':>7s} {'device MB':>9s} {'peak RSS MB':>11s}")


def format_row(r):
    return (f"{r['case']:>8s} {r['engine']:>7s} {r['spheres']:8d} {r['bonds']:9d} {r['steps']:5d} "
            f"{r['ns_per_bond_step']:12.1f} {r['cpu_ns_per_bond_step']:10.1f} {r['steps_per_s']:9.1f} "
            f"{r['compile_s']:9.1f} {r['build_s']:7.1f} {r['device_bytes'] / 2**20:9.1f} {r['peak_rss_mb']:11.0f}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="beam,20000,200000")
    p.add_argument("--engine", default="fast,general,floor", help="fast, general and/or floor")
    p.add_argument("--packing", choices=("fcc", "random"), default="fcc")
    p.add_argument("--budget", type=float, default=3.0, help="seconds per timed chunk (approximate)")
    p.add_argument("--ns-guess", type=float, default=100.0, help="expected ns/bond-step, to size the chunks")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    print(HEADER, flush=True)
    rows = run(a.sizes.split(","), a.engine.split(","), a.packing, a.budget, a.ns_guess,
               log=lambda s: print(s, flush=True))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
