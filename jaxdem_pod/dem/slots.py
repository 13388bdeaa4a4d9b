"""Contact slots: the fixed-capacity arrays in which every contact of a run lives, and their state.

A slot has a fixed pair of spheres (i, j), constants (`Slots`), and a history (`SlotHistory`); it
is `active` while YADE would hold a live interaction for that pair. Bonds are the slots active and
cohesive at step 0; late contacts are slots made from neighbour-list candidates, inactive until the
spheres touch. Vectors are stored as (x, y, z) tuples of [S] arrays (structure of arrays), so that
XLA:CPU fuses the law over all slots into one vectorised loop. Units: m, m^2.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..pytree import pytree_dataclass, static_field


Vec3 = tuple  # (x, y, z) components, each an array of the same shape


def split3(a) -> Vec3:
    """[S, 3] -> (x, y, z) of [S]."""
    return tuple(a[..., c] for c in range(3))


def stack3(v: Vec3):
    """(x, y, z) of [S] -> [S, 3]."""
    return jnp.stack(v, axis=-1)


def dot3(a: Vec3, b: Vec3):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross3(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def safe_sqrt(n2):
    """sqrt(n2) with a zero (and a finite gradient) at n2 = 0."""
    pos = n2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, n2, 1.0)), 0.0)


@pytree_dataclass
class Slots:
    """Topology of a set of contact slots (fixed for a run).

    i, j: sphere indices [S] (i < j); sep0: x0_j - x0_i, (x, y, z) of [S] (m), the separation in the
    reference configuration; r_sum: r_i + r_j [S] (m); area: pi min(r_i, r_j)^2 [S] (m^2). Padding
    slots have r_sum = 0 so they can never become active; `live` (static) is False when every slot
    is padding, and the law is then skipped for them.
    """

    i: jax.Array
    j: jax.Array
    sep0: Vec3
    r_sum: jax.Array
    area: jax.Array
    live: bool = static_field(default=True)

    @property
    def size(self) -> int:
        return int(self.i.shape[0])


def make_slots(positions, radii, i, j) -> Slots:
    """Slots for pairs (i, j) of a reference configuration (numpy, host side)."""
    positions = np.asarray(positions, np.float64)
    radii = np.asarray(radii, np.float64)
    i = np.asarray(i, np.int32)
    j = np.asarray(j, np.int32)
    r_sum = radii[i] + radii[j]
    area = np.pi * np.minimum(radii[i], radii[j]) ** 2
    return Slots(i=jnp.asarray(i), j=jnp.asarray(j), sep0=split3(jnp.asarray(positions[j] - positions[i])),
                 r_sum=jnp.asarray(r_sum), area=jnp.asarray(area), live=bool(np.any(r_sum != 0)))


def subset_slots(slots: Slots, keep, renumber, area_scale=None) -> Slots:
    """The slots `keep` (indices) of `slots` with their spheres renumbered by `renumber` [N] (old
    index -> new) and cross-sections times `area_scale` (host side; hyper-reduced sub-models)."""
    keep = np.asarray(keep, np.int64)
    renumber = np.asarray(renumber)
    area = np.asarray(slots.area)[keep] * (1.0 if area_scale is None else np.asarray(area_scale, np.float64))
    r_sum = np.asarray(slots.r_sum)[keep]
    return Slots(i=jnp.asarray(renumber[np.asarray(slots.i)[keep]], jnp.int32),
                 j=jnp.asarray(renumber[np.asarray(slots.j)[keep]], jnp.int32),
                 sep0=tuple(jnp.asarray(np.asarray(c)[keep]) for c in slots.sep0), r_sum=jnp.asarray(r_sum),
                 area=jnp.asarray(area), live=bool(np.any(r_sum != 0)))


def pad_slots(slots: Slots, capacity: int) -> Slots:
    """Pad to `capacity` with inert slots (r_sum 0, far apart so no NaN enters any branch)."""
    n = slots.size
    if capacity < n:
        raise ValueError(f"capacity {capacity} < number of slots {n}")
    k = capacity - n
    pad = lambda a, v: jnp.concatenate([a, jnp.full((k,) + a.shape[1:], v, a.dtype)])  # noqa: E731
    sep = tuple(pad(c, 1.0 if axis == 0 else 0.0) for axis, c in enumerate(slots.sep0))
    return Slots(i=pad(slots.i, 0), j=pad(slots.j, 0), sep0=sep, r_sum=pad(slots.r_sum, 0.0),
                 area=pad(slots.area, 0.0), live=slots.live)


@pytree_dataclass
class SlotHistory:
    """State a slot carries between steps (cpm-law section 5).

    active, cohesive: bool [S]; l0: distance at creation [S] (m); w0: change of separation at
    creation relative to sep0 (m); n_prev: previous unit normal; eps_t, eps_t_pl: total and plastic
    shear strain; kappa: damage history [S]; eps_n_pl: plastic normal strain of the compressive cap
    [S]. Vectors are (x, y, z) of [S].
    """

    active: jax.Array
    cohesive: jax.Array
    l0: jax.Array
    w0: Vec3
    n_prev: Vec3
    eps_t: Vec3
    eps_t_pl: Vec3
    kappa: jax.Array
    eps_n_pl: jax.Array


@pytree_dataclass
class SlotOutputs:
    """What one law evaluation reports per slot (cpm-law 4, 'stored outputs')."""

    force: Vec3  # force on sphere i, N
    eps_n: jax.Array
    sigma_n: jax.Array
    sigma_t: Vec3
    omega: jax.Array
    active: jax.Array
    removed: jax.Array
    created: jax.Array
    torque: tuple | None = None  # with rotations: (T_i / r_i, T_j / r_j), torques over the radii (N), each a Vec3


@pytree_dataclass
class SlotSpin:
    """What a slot's law needs of the spheres' rotations (docs/rotations.md 2.2-2.5).

    spin_i, spin_j: r omega of sphere i and of sphere j (m/s), (x, y, z) of [S], from the angular
    velocities of the half step before this one; inv_r_i, inv_r_j: 1 / r [S] (1/m). The law forms
    the spin term of the shear increment, r_i omega_i + r_j omega_j, the twist about the old normal
    from omega = (r omega) / r, and the torques' arms over r.
    """

    spin_i: Vec3
    spin_j: Vec3
    inv_r_i: jax.Array
    inv_r_j: jax.Array


def zeros3(s: int) -> Vec3:
    return (jnp.zeros(s), jnp.zeros(s), jnp.zeros(s))


def bond_history(slots: Slots) -> SlotHistory:
    """History of bonds made at step 0 from the reference configuration: active, cohesive, L0 = |sep0|."""
    s = slots.size
    l0 = jnp.linalg.norm(stack3(slots.sep0), axis=1)
    return SlotHistory(active=jnp.ones(s, bool), cohesive=jnp.ones(s, bool), l0=l0, w0=zeros3(s),
                       n_prev=tuple(c / l0 for c in slots.sep0), eps_t=zeros3(s), eps_t_pl=zeros3(s),
                       kappa=jnp.zeros(s), eps_n_pl=jnp.zeros(s))


def empty_history(slots: Slots) -> SlotHistory:
    """History of slots that hold no live contact yet."""
    s = slots.size
    return SlotHistory(active=jnp.zeros(s, bool), cohesive=jnp.zeros(s, bool), l0=jnp.ones(s), w0=zeros3(s),
                       n_prev=zeros3(s), eps_t=zeros3(s), eps_t_pl=zeros3(s), kappa=jnp.zeros(s),
                       eps_n_pl=jnp.zeros(s))
