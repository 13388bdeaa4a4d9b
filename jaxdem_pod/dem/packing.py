"""Random dense packings of equal spheres in a box or a cylinder.

The method follows YADE's `randomDensePack` with a periodic cell:

1. A periodic cubic cell of `cell_spheres` spheres at random centres is compressed to
   `target_fraction` by growing the radii in stages, each relaxed with jax-md's FIRE on a harmonic
   soft-sphere repulsion until no pair overlaps by more than `overlap_tol` radii.
2. The cell is replicated over the region's bounding box (seeded random offset) and the spheres
   whose centres lie at least `wall_gap` radii inside the region are kept.
3. Cropping to whole spheres alone would lose a shell one radius thick: a quarter of the spheres of
   a beam six radii across, leaving it near 0.46. Instead the kept spheres are relaxed against soft
   walls that move in from `wall_gap` radii to one radius, pushing the shell into the denser wall
   layer a real container has. Where that jams, the most wedged spheres are dropped and the rest
   relaxed again, so the result is overlap-free and every sphere is wholly inside the region.

All lengths are in metres; internally everything runs in units of the sphere radius, so the
tolerances do not depend on the size of the specimen. The result depends only on the arguments and
the seed (bit for bit on one machine).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import minimize, space
from scipy.spatial import cKDTree

from .regions import SPHERE_VOLUME, Box, Cylinder, Region, depth

# --- relaxation -------------------------------------------------------------------------------------
# Unit radius throughout: contact distance sigma ~ 2, energy 1/2 (overlap / sigma)^2 per pair and
# per wall.

SKIN = 0.5  # pair-list margin (radii); the list is rebuilt once a sphere has moved SKIN / 2
CHECK_EVERY = 20  # FIRE steps between convergence and pair-list checks inside the compiled loop
# Contact stiffness is 1/sigma^2 = 1/4, so jax-md's default dt_max = 0.4 is a thirtieth of a contact
# period. 1.0 halves the FIRE steps and stays stable because the staged compression keeps overlaps
# small; 2.0, or 1.0 straight from random centres, flings spheres through each other.
DT_MAX = 1.0
CELL_STAGES = 8  # compression stages of the periodic cell
WALL_STAGES = 6  # stages of the walls moving in
WEDGED_SHARE = 0.5  # after a stuck relaxation, spheres violating this share of the worst violation go


def _pair_list(x: np.ndarray, cutoff: float, box_side: float | None) -> np.ndarray:
    """Sorted index pairs [P, 2] closer than `cutoff`, periodic in a cube of `box_side` if given."""
    if box_side is None:
        tree = cKDTree(x)
    else:
        # mod() in floating point can return box_side itself, which cKDTree rejects.
        tree = cKDTree(np.where(x >= box_side, 0.0, x), boxsize=box_side)
    pairs = tree.query_pairs(cutoff, output_type="ndarray").reshape(-1, 2)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def _padded(pairs: np.ndarray, capacity: int) -> tuple[np.ndarray, np.ndarray]:
    """Pairs padded with (0, 0) to `capacity` rows, and the mask of the real ones."""
    out = np.zeros((capacity, 2), dtype=np.int32)
    out[: len(pairs)] = pairs
    mask = np.zeros(capacity, dtype=bool)
    mask[: len(pairs)] = True
    return out, mask


def _pair_overlaps(x, pairs, mask, displacement, sigma):
    """Overlap [P] of each listed pair at contact distance sigma; 0 apart or for padding."""
    dr = jax.vmap(displacement)(x[pairs[:, 0]], x[pairs[:, 1]])
    # Padding pairs would have zero separation and a NaN gradient; put them beyond contact.
    dr = jnp.where(mask[:, None], dr, 2.0 * sigma)
    return jnp.maximum(sigma - jnp.linalg.norm(dr, axis=1), 0.0)


def _wall_penetration(x, wall_offset, walls):
    """Penetration [N, k] of the centres past the walls moved `wall_offset` into the region (radii).

    `walls` is None for the periodic cell, else ("box", lo, hi) or ("cylinder", axis, centre,
    radius, half_length), all in radius units.
    """
    if walls is None:
        return jnp.zeros((x.shape[0], 1))
    if walls[0] == "box":
        _, lo, hi = walls
        return jnp.maximum(jnp.concatenate([lo + wall_offset - x, x - (hi - wall_offset)], axis=1), 0.0)
    _, axis, centre, radius, half_length = walls
    rel = x - centre
    across = jnp.delete(rel, axis, axis=1, assume_unique_indices=True)
    # A centre on the axis itself must not give a NaN gradient.
    radial = jnp.sqrt(jnp.sum(across**2, axis=1) + 1e-30)
    pen = jnp.stack([radial - (radius - wall_offset), jnp.abs(rel[:, axis]) - (half_length - wall_offset)], axis=1)
    return jnp.maximum(pen, 0.0)


def _make_relax(displacement, shift, walls):
    """FIRE initialiser and compiled loop that relaxes until converged, a sphere has moved SKIN/2, or max_steps."""

    def energy(x, pairs, mask, sigma, wall_offset):
        ov = _pair_overlaps(x, pairs, mask, displacement, sigma)
        pen = _wall_penetration(x, wall_offset, walls)
        return 0.5 * (jnp.sum((ov / sigma) ** 2) + jnp.sum((pen / sigma) ** 2))

    init_fire, step_fire = minimize.fire_descent(energy, shift, dt_start=0.1, dt_max=DT_MAX)
    init_fire = jax.jit(init_fire)

    def worst(x, pairs, mask, sigma, wall_offset):
        ov = _pair_overlaps(x, pairs, mask, displacement, sigma)
        return jnp.maximum(jnp.max(ov, initial=0.0), jnp.max(_wall_penetration(x, wall_offset, walls)))

    @jax.jit
    def relax(state, reference, pairs, mask, sigma, wall_offset, tol, max_steps):
        kw = dict(pairs=pairs, mask=mask, sigma=sigma, wall_offset=wall_offset)

        def moved(x):
            return jnp.max(jnp.linalg.norm(jax.vmap(displacement)(x, reference), axis=1))

        def cond(carry):
            state, steps = carry
            return (steps < max_steps) & (worst(state.position, **kw) > tol) & (moved(state.position) < SKIN / 2)

        def body(carry):
            state, steps = carry
            state = jax.lax.fori_loop(0, CHECK_EVERY, lambda _, s: step_fire(s, **kw), state)
            return state, steps + CHECK_EVERY

        state, steps = jax.lax.while_loop(cond, body, (state, jnp.int32(0)))
        # A sphere that left the skin may overlap one missing from the list: not converged yet.
        fresh = moved(state.position) < SKIN / 2
        return state, steps, jnp.where(fresh, worst(state.position, **kw), jnp.inf)

    return init_fire, relax


def _relax_stages(x, stages, *, displacement, shift, walls, box_side, tol, max_steps):
    """Relax unit-radius spheres x [N, 3] through `stages` of (sigma, wall_offset), FIRE state carried over.

    Returns the positions and the worst overlap or wall penetration left (radii) after the last
    stage, which is <= tol unless a stage ran out of `max_steps`.
    """
    init_fire, relax = _make_relax(displacement, shift, walls)
    cutoff = max(sigma for sigma, _ in stages) + SKIN
    capacity, state, worst = 0, None, math.inf
    for sigma, wall_offset in stages:
        steps_left = max_steps
        while True:
            x_now = x if state is None else np.asarray(state.position)
            pairs = _pair_list(x_now, cutoff, box_side)
            if len(pairs) > capacity:
                # Margin, so that a slightly longer list does not recompile the loop.
                capacity, state = int(1.25 * len(pairs)) + 64, None
            padded, mask = _padded(pairs, capacity)
            args = dict(pairs=jnp.asarray(padded), mask=jnp.asarray(mask), sigma=float(sigma),
                        wall_offset=float(wall_offset))
            if state is None:
                state = init_fire(jnp.asarray(x_now), **args)
            state, steps, worst = relax(state, jnp.asarray(x_now), tol=tol, max_steps=steps_left, **args)
            steps_left, worst = steps_left - int(steps), float(worst)
            if worst <= tol or steps_left <= 0:
                break
    return np.asarray(state.position), float(worst)


def _periodic_cell(n: int, target_fraction: float, rng: np.random.Generator, tol: float, max_steps: int):
    """Periodic cube of n unit spheres at `target_fraction`: (centres [n, 3], side, worst overlap left)."""
    side = (n * SPHERE_VOLUME / target_fraction) ** (1 / 3)
    x = rng.uniform(0.0, side, size=(n, 3))
    displacement, shift = space.periodic(side)
    fractions = np.linspace(0.3, target_fraction, CELL_STAGES + 1)[1:]
    # The last stage inflates the spheres by tol, so that the tol of overlap relaxation may leave
    # becomes a gap at radius 1.
    sigmas = [2.0 * (f / target_fraction) ** (1 / 3) for f in fractions[:-1]] + [2.0 * (1 + tol)]
    x, worst = _relax_stages(x, [(s, 0.0) for s in sigmas], displacement=displacement, shift=shift, walls=None,
                             box_side=side, tol=tol, max_steps=max_steps)
    return x, side, worst


def _walls(region: Region, radius: float, origin: np.ndarray):
    """The region in radius units relative to `origin`, in the form `_wall_penetration` takes."""
    if isinstance(region, Box):
        return ("box", jnp.asarray((np.array(region.lo) - origin) / radius),
                jnp.asarray((np.array(region.hi) - origin) / radius))
    return ("cylinder", region.axis_index, jnp.asarray((np.array(region.center) - origin) / radius),
            region.radius / radius, region.length / 2 / radius)


def _tile(cell: np.ndarray, side: float, hi: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Copies of the periodic cell's centres [n, 3], shifted by `offset`, that fall in the box 0..hi."""
    first = np.floor(-offset / side).astype(int)
    last = np.ceil((hi - offset) / side).astype(int)
    shifts = np.stack(np.meshgrid(*[np.arange(a, b) for a, b in zip(first, last)], indexing="ij"), -1).reshape(-1, 3)
    x = (offset + shifts[:, None, :] * side + cell[None, :, :]).reshape(-1, 3)
    return x[np.all((x >= 0) & (x <= hi), axis=1)]


def _most_wedged(x: np.ndarray, x_depth: np.ndarray, min_distance: float, min_depth: float) -> np.ndarray:
    """Mask of the spheres whose violation is at least WEDGED_SHARE of the worst one's.

    A sphere's violation is its total overlap past `min_distance` plus its depth short of
    `min_depth`. A shell that will not relax is stuck at a few hot spots while most contacts are
    only a little over the tolerance, so dropping just the worst spheres frees it.
    """
    pairs = cKDTree(x).query_pairs(min_distance, output_type="ndarray").reshape(-1, 2)
    excess = min_distance - np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    score = np.maximum(min_depth - x_depth, 0.0) + np.bincount(pairs.ravel(), np.repeat(excess, 2), len(x))
    return (score > 0) & (score >= WEDGED_SHARE * score.max(initial=0.0))


def _violators(x: np.ndarray, x_depth: np.ndarray, min_distance: float, min_depth: float) -> np.ndarray:
    """Mask of spheres to drop so that none is shallower than `min_depth` and no centres are closer than `min_distance`.

    Of each close pair the sphere in more close pairs goes, so that one sphere wedged among several
    goes rather than all its neighbours.
    """
    drop = x_depth < min_depth
    pairs = cKDTree(x).query_pairs(min_distance, output_type="ndarray").reshape(-1, 2)
    pairs = pairs[~drop[pairs].any(axis=1)]
    dist = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    count = np.bincount(pairs.ravel(), minlength=len(x))
    for i, j in pairs[np.lexsort((pairs[:, 1], pairs[:, 0], dist))]:
        if not (drop[i] or drop[j]):
            drop[j if count[j] >= count[i] else i] = True
    return drop


def _confine(x, region, radius, origin, wall_gap, tol, max_steps, max_rounds=20):
    """Spheres [M, 4] (m) wholly inside the region from the tiled unit spheres x [N, 3] (radius units from `origin`)."""
    x = x[depth(x * radius + origin, region) >= wall_gap * radius]
    walls = _walls(region, radius, origin)
    displacement, shift = space.free()
    # Walls end at 1 + 2 tol, so that the tol of penetration relaxation may leave is still inside.
    stages = [(2.0 * (1 + tol), w) for w in np.linspace(wall_gap, 1.0 + 2 * tol, WALL_STAGES + 1)[1:]]
    for _ in range(max_rounds):
        if len(x) == 0:
            break
        x, worst = _relax_stages(x, stages, displacement=displacement, shift=shift, walls=walls, box_side=None,
                                 tol=tol, max_steps=max_steps)
        if worst <= tol:
            break
        x = x[~_most_wedged(x, depth(x * radius + origin, region) / radius, 2.0 + tol, 1.0 + tol)]
        stages = stages[-1:]
    centres = x * radius + origin
    # The exact whole-sphere test in metres, against rounding and in case the rounds ran out.
    centres = centres[~_violators(centres, depth(centres, region), 2 * radius, radius)]
    return np.column_stack([centres, np.full(len(centres), radius)])


def random_dense_packing(region: Region, radius: float, seed: int = 0, *, cell_spheres: int = 2000,
                         target_fraction: float = 0.62, wall_gap: float = 0.2, overlap_tol: float = 1e-3,
                         max_steps: int = 5000) -> np.ndarray:
    """Random dense packing of equal spheres, each wholly inside `region`, with no overlaps.

    Typical packing fractions (r = 3.5 mm): 0.57-0.59 in the 0.4 m x 22.41 mm beam cylinder,
    0.59 in a cube of 2000 spheres, 0.60-0.61 in larger ones.

    Args:
      region: `Box` or `Cylinder`, m.
      radius: sphere radius, m.
      seed: seeds the cell's random centres and the tiling offset.
      cell_spheres: spheres in the periodic cell that is tiled over the region.
      target_fraction: packing fraction of the periodic cell; it must stay below 0.64, where equal
        spheres jam and FIRE can no longer remove the overlaps.
      wall_gap: depth, in radii, of the shallowest tiled sphere kept; the walls then push those
        between `wall_gap` and one radius deep inwards. Smaller is denser and jams more often.
      overlap_tol: largest overlap or wall penetration, in radii, relaxation may leave; spheres are
        relaxed inflated by it, so none overlap at `radius`.
      max_steps: FIRE steps allowed per compression stage.

    Returns:
      float64 array [N, 4] of centre x, y, z (m) and radius r (m, all equal to `radius`).
    """
    radius = float(radius)
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"radius: must be finite and > 0 (got {radius!r})")
    if not isinstance(region, (Box, Cylinder)):
        raise ValueError(f"region: must be a Box or a Cylinder (got {type(region).__name__})")
    if region.thickness < 2 * radius:
        raise ValueError(f"region: its smallest extent {region.thickness!r} m is less than one sphere diameter "
                         f"{2 * radius!r} m")
    # Fewer spheres make a cell narrower than two pair-list cutoffs, where spheres meet their own images.
    if not (isinstance(cell_spheres, (int, np.integer)) and cell_spheres >= 50):
        raise ValueError(f"cell_spheres: must be an integer >= 50 (got {cell_spheres!r})")
    if not (0.3 < target_fraction < 0.64):
        raise ValueError(f"target_fraction: must be in (0.3, 0.64), below random close packing (got {target_fraction!r})")
    if not (0 <= wall_gap <= 1):
        raise ValueError(f"wall_gap: must be in [0, 1] radii (got {wall_gap!r})")
    if not (0 < overlap_tol < 0.1):
        raise ValueError(f"overlap_tol: must be in (0, 0.1) radii (got {overlap_tol!r})")
    if not (isinstance(max_steps, (int, np.integer)) and max_steps > 0):
        raise ValueError(f"max_steps: must be a positive integer (got {max_steps!r})")

    rng = np.random.default_rng(seed)
    cell, side, worst = _periodic_cell(int(cell_spheres), float(target_fraction), rng, overlap_tol, int(max_steps))
    if worst > overlap_tol:
        raise ValueError(f"target_fraction: {target_fraction} is too close to jamming; the periodic cell kept an "
                         f"overlap of {worst:.3g} radii after {max_steps} FIRE steps")
    lo, hi = region.bounds
    # Radius units from the bounding box corner, so that the tolerances are absolute.
    x = _tile(cell, side, (hi - lo) / radius, rng.uniform(0.0, side, size=3))
    return _confine(x, region, radius, lo, wall_gap, overlap_tol, int(max_steps))
