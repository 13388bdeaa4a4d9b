"""YADE's concrete particle model (CPM), the reduced ("public") law of YADE 2023.02a, translations only.

Every contact, bonded or not, lives in a fixed-capacity array of *slots*. A slot has a fixed pair
of spheres (i, j), constants, and a history; it is `active` while YADE would hold a live
interaction for that pair. Bonds are the slots active and cohesive at step 0; late contacts are
slots made from neighbour-list candidates, inactive until the spheres touch. One law, `cpm_law`,
serves both, so removal and re-creation (non-cohesive contacts, damLaw 0) follow one code path.

Notation (cpm-law.md): epsN normal strain, epsT shear strain vector, kappa the damage history,
omega the damage, sigmaN / sigmaT the normal / shear stress (Pa), A the cross-section (m^2).
Force on sphere i of slot (i, j) is A (sigmaN n + sigmaT), on sphere j its opposite (cpm-law 4.14),
with n the unit normal from i to j.

Precision: epsN = (d - L0) / L0 is evaluated as (d^2 - L0^2) / ((d + L0) L0) with
d^2 - L0^2 = 2 s0.w + |w|^2, where s0 is the separation vector at creation and w its change since.
This avoids the cancellation of two nearly equal lengths (cpm-law 11.13).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..pytree import pytree_dataclass, static_field


@pytree_dataclass
class CpmMaterial:
    """Particle material (YADE `CpmMat`). Units: density kg/m^3, young and sigma_t Pa, friction_angle rad.

    `poisson` is the shear-to-normal stiffness ratio G/E (K_T/K_N in the paper), not a Poisson ratio.
    `sigma_t` is the shear cohesion of a virgin bond; the tensile strength is young * eps_crack_onset.
    """

    density: float = 4800.0
    young: float = 24e9
    poisson: float = 0.2
    sigma_t: float = 3.5e6
    friction_angle: float = float(np.arctan(0.8))
    eps_crack_onset: float = 1e-4
    rel_ductility: float = 30.0
    equiv_strain_shear_contrib: float = 0.0
    iso_prestress: float = 0.0
    dam_law: int = static_field(default=1)
    never_damage: bool = static_field(default=False)


@pytree_dataclass
class LawOptions:
    """Options of YADE's `Law2_ScGeom_CpmPhys_Cpm` functor (shared by all contacts).

    eps_soft < 0 turns on the compressive cap (cpm-law 4.8); omega_threshold is the damage above
    which a cohesive bond in tension is removed.
    """

    eps_soft: float = 1.0
    rel_kn_soft: float = 0.3
    omega_threshold: float = 1.0
    cohesive_threshold_iter: int = static_field(default=10)


@pytree_dataclass
class ContactConstants:
    """Per-contact constants after material mixing (cpm-law 2.1); scalars or [S] arrays broadcast."""

    young: jax.Array
    shear: jax.Array
    tan_phi: jax.Array
    cohesion: jax.Array
    eps0: jax.Array
    eps_f: jax.Array
    xi: jax.Array
    prestress: jax.Array


def mix_materials(m1: CpmMaterial, m2: CpmMaterial | None = None) -> ContactConstants:
    """YADE's Ip2 mixing rule: means of moduli, poisson, cohesion, eps0, ductility, xi, prestress and of
    the friction *angles* (then tan). With one material this reduces to the material's own values."""
    m2 = m1 if m2 is None else m2
    mean = lambda a, b: 0.5 * (a + b)  # noqa: E731
    young = mean(m1.young, m2.young)
    eps0 = mean(m1.eps_crack_onset, m2.eps_crack_onset)
    return ContactConstants(
        young=young,
        shear=mean(m1.poisson, m2.poisson) * young,
        tan_phi=jnp.tan(mean(m1.friction_angle, m2.friction_angle)),
        cohesion=mean(m1.sigma_t, m2.sigma_t),
        eps0=eps0,
        eps_f=eps0 * mean(m1.rel_ductility, m2.rel_ductility),
        xi=mean(m1.equiv_strain_shear_contrib, m2.equiv_strain_shear_contrib),
        prestress=mean(m1.iso_prestress, m2.iso_prestress),
    )


@pytree_dataclass
class Slots:
    """Topology of a set of contact slots (fixed for a run).

    i, j: sphere indices [S] (i < j); sep0: x0_j - x0_i [S, 3] (m), the separation in the reference
    configuration; r_sum: r_i + r_j [S] (m); area: pi min(r_i, r_j)^2 [S] (m^2). Padding slots have
    r_sum = 0 so they can never become active.
    """

    i: jax.Array
    j: jax.Array
    sep0: jax.Array
    r_sum: jax.Array
    area: jax.Array

    @property
    def size(self) -> int:
        return int(self.i.shape[0])


@pytree_dataclass
class SlotHistory:
    """State a slot carries between steps (cpm-law section 5).

    active, cohesive: bool [S]; l0: distance at creation [S] (m); w0: change of separation at
    creation relative to sep0 [S, 3] (m); n_prev: previous unit normal [S, 3]; eps_t, eps_t_pl:
    total and plastic shear strain [S, 3]; kappa: damage history [S]; eps_n_pl: plastic normal
    strain of the compressive cap [S].
    """

    active: jax.Array
    cohesive: jax.Array
    l0: jax.Array
    w0: jax.Array
    n_prev: jax.Array
    eps_t: jax.Array
    eps_t_pl: jax.Array
    kappa: jax.Array
    eps_n_pl: jax.Array


@pytree_dataclass
class SlotOutputs:
    """What one law evaluation reports per slot (cpm-law 4, 'stored outputs')."""

    force: jax.Array  # force on sphere i, N [S, 3]
    eps_n: jax.Array
    sigma_n: jax.Array
    sigma_t: jax.Array  # [S, 3]
    omega: jax.Array
    active: jax.Array
    removed: jax.Array
    created: jax.Array


def make_slots(positions, radii, i, j) -> Slots:
    """Slots for pairs (i, j) of a reference configuration (numpy, host side)."""
    positions = np.asarray(positions, np.float64)
    radii = np.asarray(radii, np.float64)
    i = np.asarray(i, np.int32)
    j = np.asarray(j, np.int32)
    return Slots(
        i=jnp.asarray(i),
        j=jnp.asarray(j),
        sep0=jnp.asarray(positions[j] - positions[i]),
        r_sum=jnp.asarray(radii[i] + radii[j]),
        area=jnp.asarray(np.pi * np.minimum(radii[i], radii[j]) ** 2),
    )


def pad_slots(slots: Slots, capacity: int) -> Slots:
    """Pad to `capacity` with inert slots (r_sum 0, far apart so no NaN enters any branch)."""
    n = slots.size
    if capacity < n:
        raise ValueError(f"capacity {capacity} < number of slots {n}")
    k = capacity - n
    pad = lambda a, v: jnp.concatenate([a, jnp.full((k,) + a.shape[1:], v, a.dtype)])  # noqa: E731
    sep = jnp.concatenate([slots.sep0, jnp.tile(jnp.array([[1.0, 0.0, 0.0]]), (k, 1))])
    return Slots(i=pad(slots.i, 0), j=pad(slots.j, 0), sep0=sep, r_sum=pad(slots.r_sum, 0.0),
                 area=pad(slots.area, 0.0))


def bond_history(slots: Slots) -> SlotHistory:
    """History of bonds made at step 0 from the reference configuration: active, cohesive, L0 = |sep0|."""
    s = slots.size
    l0 = jnp.linalg.norm(slots.sep0, axis=1)
    return SlotHistory(
        active=jnp.ones(s, bool), cohesive=jnp.ones(s, bool), l0=l0, w0=jnp.zeros((s, 3)),
        n_prev=slots.sep0 / l0[:, None], eps_t=jnp.zeros((s, 3)), eps_t_pl=jnp.zeros((s, 3)),
        kappa=jnp.zeros(s), eps_n_pl=jnp.zeros(s),
    )


def empty_history(slots: Slots) -> SlotHistory:
    """History of slots that hold no live contact yet."""
    s = slots.size
    z3 = jnp.zeros((s, 3))
    return SlotHistory(active=jnp.zeros(s, bool), cohesive=jnp.zeros(s, bool), l0=jnp.ones(s), w0=z3,
                       n_prev=z3, eps_t=z3, eps_t_pl=z3, kappa=jnp.zeros(s), eps_n_pl=jnp.zeros(s))


def damage(kappa, const: ContactConstants, dam_law: int, never_damage: bool):
    """Damage omega = g(kappa) (cpm-law 2.2): exponential (dam_law 1) or linear (dam_law 0) softening."""
    if never_damage:
        return jnp.zeros_like(kappa)
    eps0, eps_f = const.eps0, const.eps_f
    # kappa is clamped so that neither branch divides by zero (keeps reverse-mode gradients finite).
    k = jnp.maximum(kappa, eps0)
    if dam_law == 1:
        g = 1.0 - (eps0 / k) * jnp.exp(-(k - eps0) / eps_f)
    elif dam_law == 0:
        g = (1.0 - eps0 / k) / (1.0 - eps0 / eps_f)
    else:
        raise ValueError(f"dam_law: must be 0 or 1 (got {dam_law})")
    return jnp.where(kappa < eps0, 0.0, g)


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


def _safe_norm(a):
    n2 = _dot(a, a)
    pos = n2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, n2, 1.0)), 0.0)


def cpm_law(const: ContactConstants, opts: LawOptions, material: CpmMaterial, slots: Slots,
            hist: SlotHistory, w, dv, dt, detection_factor, step) -> tuple[SlotOutputs, SlotHistory]:
    """One step of YADE's Ig2 + Ip2 + Law2 for every slot (cpm-law sections 3, 4, 6).

    w: u_j - u_i, change of the separation since the reference configuration [S, 3] (m);
    dv: v_j - v_i at the half step before this one [S, 3] (m/s); dt (s); detection_factor: a pair
    without a live contact becomes one when d <= detection_factor (r_i + r_j); step: iteration
    number (contacts made before `cohesive_threshold_iter` are cohesive, as in YADE).
    """
    sep = slots.sep0 + w
    d = jnp.sqrt(_dot(sep, sep))
    n = sep / d[:, None]

    created = ~hist.active & (d <= detection_factor * slots.r_sum)
    active = hist.active | created
    fresh = lambda new, old: jnp.where(created.reshape(created.shape + (1,) * (old.ndim - 1)), new, old)  # noqa: E731
    zero3 = jnp.zeros_like(hist.eps_t)
    cohesive = fresh(step < opts.cohesive_threshold_iter, hist.cohesive)
    l0 = fresh(d, hist.l0)
    w0 = fresh(w, hist.w0)
    n_prev = fresh(n, hist.n_prev)
    eps_t = fresh(zero3, hist.eps_t)
    eps_t_pl = fresh(zero3, hist.eps_t_pl)
    kappa = fresh(jnp.zeros_like(d), hist.kappa)
    eps_n_pl = fresh(jnp.zeros_like(d), hist.eps_n_pl)

    # Normal strain, free of cancellation (see module docstring).
    s_ref = slots.sep0 + w0
    dw = w - w0
    eps_n = (2.0 * _dot(s_ref, dw) + _dot(dw, dw)) / ((d + l0) * l0)

    # Shear: small-angle rotation of the stored vector, then the alpha-scaled increment (cpm-law 3.3, 3.4, 4.2).
    t = jnp.cross(n_prev, n)
    eps_t = eps_t - jnp.cross(eps_t, t)
    alpha = slots.r_sum / d
    rel = alpha[:, None] * dv
    rel_t = rel - _dot(n, rel)[:, None] * n
    eps_t = eps_t + (dt / l0)[:, None] * rel_t

    E, G = const.young, const.shear
    eps_n = eps_n + const.prestress / E
    e = eps_n - eps_n_pl
    e_pos = jnp.maximum(e, 0.0)
    # With xi = 0 (the default) only tensile strain drives damage; the exact branch keeps it bitwise.
    eps_eq = jnp.where(const.xi == 0, e_pos,
                       _safe_norm(jnp.concatenate([e_pos[:, None], jnp.expand_dims(jnp.asarray(const.xi), -1) * eps_t], axis=1)))
    kappa = jnp.maximum(kappa, eps_eq)
    omega = jnp.where(cohesive, damage(kappa, const, material.dam_law, material.never_damage), 1.0)
    sigma_n = jnp.where(e > 0, (1.0 - omega) * E * e, E * e)

    # Compressive cap (cpm-law 4.8, quirk 11.27): off unless eps_soft < 0.
    sigma_soft = E * (opts.eps_soft + opts.rel_kn_soft * (e - opts.eps_soft))
    capped = (opts.eps_soft < 0) & (e < opts.eps_soft) & (sigma_soft > sigma_n)
    eps_n_pl = jnp.where(capped, eps_n_pl + (sigma_n - sigma_soft) / E, eps_n_pl)
    sigma_n = jnp.where(capped, sigma_soft, sigma_n)

    # Mohr-Coulomb return with damaged cohesion; the plastic increment uses the scaled stress (11.12).
    trial = G * (eps_t - eps_t_pl)
    y = jnp.maximum(0.0, const.cohesion * (1.0 - omega) - sigma_n * const.tan_phi)
    s_norm = _safe_norm(trial)
    yielding = s_norm > y
    k = jnp.where(yielding, y / jnp.where(yielding, s_norm, 1.0), 1.0)
    sigma_t = k[:, None] * trial
    eps_t_pl = jnp.where(yielding[:, None], eps_t_pl + sigma_t * ((1.0 - k) / G)[:, None], eps_t_pl)
    sigma_n = sigma_n - const.prestress

    removed = active & (eps_n > 0) & (~cohesive | (omega > opts.omega_threshold))
    active = active & ~removed
    force = jnp.where(active[:, None], slots.area[:, None] * (sigma_n[:, None] * n + sigma_t), 0.0)

    keep = lambda a, empty: jnp.where(active.reshape(active.shape + (1,) * (a.ndim - 1)), a, empty)  # noqa: E731
    new_hist = SlotHistory(
        active=active, cohesive=keep(cohesive, False), l0=keep(l0, 1.0), w0=keep(w0, 0.0),
        n_prev=keep(n, 0.0), eps_t=keep(eps_t, 0.0), eps_t_pl=keep(eps_t_pl, 0.0),
        kappa=keep(kappa, 0.0), eps_n_pl=keep(eps_n_pl, 0.0),
    )
    out = SlotOutputs(force=force, eps_n=eps_n, sigma_n=sigma_n, sigma_t=sigma_t, omega=omega,
                      active=active, removed=removed, created=created)
    return out, new_hist


def slot_elastic_energy(const: ContactConstants, slots: Slots, hist: SlotHistory, out: SlotOutputs):
    """Recoverable energy stored in each slot, J [S]: A L0 (sigmaN e / 2 + |sigmaT|^2 / (2 G alpha)).

    The shear strain grows by alpha du / L0 with alpha = (r_i + r_j) / d (cpm-law 3.4), so a shear
    displacement du stores |sigmaT|^2 / (2 G alpha) per unit volume, not / (2 G). With damage this is
    the secant (unloading) energy; plastic work is not included.
    """
    return jnp.where(out.active, _elastic_energy(const, slots.area, hist.l0, slots.r_sum, hist.eps_n_pl, out), 0.0)


def _elastic_energy(const, area, l0, r_sum, eps_n_pl, out):
    e = out.eps_n - eps_n_pl
    sig = out.sigma_n + const.prestress
    d = l0 * (1.0 + out.eps_n - const.prestress / const.young)
    shear = _dot3(out.sigma_t, out.sigma_t) if isinstance(out.sigma_t, tuple) else _dot(out.sigma_t, out.sigma_t)
    return area * l0 * (0.5 * sig * e + 0.5 * shear * d / (r_sum * const.shear))


# ------------------------------------------------------------------------------------------------
# Permanent bonds: the fast path of the law for bonds that can never be removed.
#
# With dam_law 1 (or never_damage) omega < 1 always, so a cohesive bond with omega_threshold >= 1
# is never removed, and a bond that is never removed is never re-created: `created`, `removed`
# and every where-mask on them are constant. `cpm_law` then reduces, operation for operation, to
# `permanent_bond_law` below, which keeps only the live arithmetic and stores vectors as [3, S]
# (structure of arrays) so that XLA:CPU fuses the whole law into one vectorised loop over S.
# Up to one reciprocal replacing divisions by d, the floating-point operations are those of
# `cpm_law`; tests/test_fast_bonds.py checks the two against each other.


@pytree_dataclass
class BondState:
    """History of permanent bonds in structure-of-arrays layout: vectors are (x, y, z) tuples of [S]."""

    n_prev: jax.Array
    eps_t: jax.Array
    eps_t_pl: jax.Array
    kappa: jax.Array
    eps_n_pl: jax.Array


@pytree_dataclass
class PermanentBonds:
    """Per-chunk constants of the permanent-bond kernel.

    sep0 (x, y, z) of [S] (m), l0 [S] (m), r_sum [S] (m), area [S] (m^2), i, j [S]. The static flags
    drop branches that are constant for the run.
    """

    i: jax.Array
    j: jax.Array
    sep0: jax.Array
    l0: jax.Array
    r_sum: jax.Array
    area: jax.Array
    cap: bool = static_field(default=True)
    xi: bool = static_field(default=True)
    prestress: bool = static_field(default=True)
    contacts: bool = static_field(default=True)


@dataclasses.dataclass(frozen=True)
class BondFastPath:
    """Static description of a run's permanent bonds (hashable: a jit static argument).

    cap, xi, prestress: whether the compressive cap, the shear contribution to the equivalent
    strain and the isotropic prestress can be nonzero; contacts: whether any late-contact slot is
    real (all padding: the contact law is skipped).
    """

    cap: bool
    xi: bool
    prestress: bool
    contacts: bool = True


def _concrete(x):
    try:
        return np.asarray(x)
    except (TypeError, jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        return None


def bond_fast_path(material: CpmMaterial, opts: LawOptions, const: ContactConstants, slots: Slots,
                   hist: SlotHistory) -> BondFastPath | None:
    """Host side: the fast-path description when the bonds are permanent, else None.

    Permanent: dam_law 1 or never_damage (omega < 1), omega_threshold >= 1, and a history in
    which every bond is live and cohesive with w0 = 0 (bonds made at step 0, never broken).
    Any traced (non-concrete) input gives None, i.e. the general law.
    """
    thr, active, cohesive, w0 = (_concrete(a) for a in (opts.omega_threshold, hist.active, hist.cohesive, hist.w0))
    if thr is None or active is None or cohesive is None or w0 is None or slots.size == 0:
        return None
    if not ((material.dam_law == 1 or material.never_damage) and float(thr) >= 1.0):
        return None
    if not (active.all() and cohesive.all() and not w0.any()):
        return None
    soft, xi, pre = (_concrete(a) for a in (opts.eps_soft, const.xi, const.prestress))
    return BondFastPath(cap=soft is None or bool(np.any(soft < 0)),
                        xi=xi is None or bool(np.any(xi != 0)), prestress=pre is None or bool(np.any(pre != 0)))


def permanent_bonds(slots: Slots, hist: SlotHistory, spec: BondFastPath) -> PermanentBonds:
    """Kernel constants from bond slots and their permanent history; jit-safe."""
    return PermanentBonds(i=slots.i, j=slots.j, sep0=_split(slots.sep0), l0=hist.l0, r_sum=slots.r_sum,
                          area=slots.area, cap=spec.cap, xi=spec.xi, prestress=spec.prestress,
                          contacts=spec.contacts)


def _split(a):
    return tuple(a[:, c] for c in range(3))


def to_bond_state(hist: SlotHistory) -> BondState:
    return BondState(n_prev=_split(hist.n_prev), eps_t=_split(hist.eps_t), eps_t_pl=_split(hist.eps_t_pl),
                     kappa=hist.kappa, eps_n_pl=hist.eps_n_pl)


def from_bond_state(hist: SlotHistory, b: BondState) -> SlotHistory:
    """The SlotHistory of permanent bonds after a run: `hist` (active, cohesive, l0, w0 unchanged)
    with the evolved fields of `b`."""
    return SlotHistory(active=hist.active, cohesive=hist.cohesive, l0=hist.l0, w0=hist.w0,
                       n_prev=jnp.stack(b.n_prev, axis=1), eps_t=jnp.stack(b.eps_t, axis=1),
                       eps_t_pl=jnp.stack(b.eps_t_pl, axis=1), kappa=b.kappa,
                       eps_n_pl=b.eps_n_pl)


@pytree_dataclass
class BondOutputs:
    """Per-bond results of `permanent_bond_law`: force on sphere i (x, y, z) of [S] (N) and what
    the recorders use."""

    force: jax.Array
    eps_n: jax.Array
    sigma_n: jax.Array
    sigma_t: tuple  # (x, y, z) of [S]
    omega: jax.Array


def _cross(a, b):
    # Same operation order as jnp.cross, so results match cpm_law bitwise.
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def permanent_bond_law(const: ContactConstants, opts: LawOptions, material: CpmMaterial, pb: PermanentBonds,
                       hist: BondState, w, dv, dt_over_l0) -> tuple[BondOutputs, BondState]:
    """`cpm_law` for permanent bonds (see above). w, dv: (x, y, z) of [S] (m, m/s); dt_over_l0 =
    dt / l0 [S]. Divisions by d go through one reciprocal (results differ from `cpm_law` by ulps)."""
    sep = tuple(pb.sep0[c] + w[c] for c in range(3))
    d = jnp.sqrt(_dot3(sep, sep))
    inv_d = 1.0 / d
    n = tuple(sep[c] * inv_d for c in range(3))
    l0 = pb.l0
    # s_ref = sep0 and dw = w because w0 = 0 for permanent bonds.
    eps_n = (2.0 * _dot3(pb.sep0, w) + _dot3(w, w)) / ((d + l0) * l0)

    n_prev = hist.n_prev
    t = _cross(n_prev, n)
    eps_t0 = hist.eps_t
    ct = _cross(eps_t0, t)
    eps_t = tuple(eps_t0[c] - ct[c] for c in range(3))
    alpha = pb.r_sum * inv_d
    rel = tuple(alpha * dv[c] for c in range(3))
    rn = _dot3(n, rel)
    rel_t = tuple(rel[c] - rn * n[c] for c in range(3))
    eps_t = tuple(eps_t[c] + dt_over_l0 * rel_t[c] for c in range(3))

    E, G = const.young, const.shear
    if pb.prestress:
        eps_n = eps_n + const.prestress / E
    eps_n_pl = hist.eps_n_pl
    e = eps_n - eps_n_pl
    e_pos = jnp.maximum(e, 0.0)
    if pb.xi:
        xi = const.xi
        eps_eq = jnp.where(xi == 0, e_pos,
                           _safe_norm(jnp.stack([e_pos, xi * eps_t[0], xi * eps_t[1], xi * eps_t[2]], axis=-1)))
    else:
        eps_eq = e_pos
    kappa = jnp.maximum(hist.kappa, eps_eq)
    omega = damage(kappa, const, material.dam_law, material.never_damage)
    sigma_n = jnp.where(e > 0, (1.0 - omega) * E * e, E * e)

    if pb.cap:
        sigma_soft = E * (opts.eps_soft + opts.rel_kn_soft * (e - opts.eps_soft))
        capped = (opts.eps_soft < 0) & (e < opts.eps_soft) & (sigma_soft > sigma_n)
        eps_n_pl = jnp.where(capped, eps_n_pl + (sigma_n - sigma_soft) / E, eps_n_pl)
        sigma_n = jnp.where(capped, sigma_soft, sigma_n)

    pl0 = hist.eps_t_pl
    trial = tuple(G * (eps_t[c] - pl0[c]) for c in range(3))
    y = jnp.maximum(0.0, const.cohesion * (1.0 - omega) - sigma_n * const.tan_phi)
    s2 = _dot3(trial, trial)
    pos = s2 > 0
    s_norm = jnp.where(pos, jnp.sqrt(jnp.where(pos, s2, 1.0)), 0.0)
    yielding = s_norm > y
    k = jnp.where(yielding, y / jnp.where(yielding, s_norm, 1.0), 1.0)
    sigma_t = tuple(k * trial[c] for c in range(3))
    kk = (1.0 - k) / G
    eps_t_pl = tuple(jnp.where(yielding, pl0[c] + sigma_t[c] * kk, pl0[c]) for c in range(3))
    if pb.prestress:
        sigma_n = sigma_n - const.prestress

    force = tuple(pb.area * (sigma_n * n[c] + sigma_t[c]) for c in range(3))
    new = BondState(n_prev=n, eps_t=eps_t, eps_t_pl=eps_t_pl, kappa=kappa, eps_n_pl=eps_n_pl)
    out = BondOutputs(force=force, eps_n=eps_n, sigma_n=sigma_n, sigma_t=sigma_t, omega=omega)
    return out, new


def permanent_bond_energy(const: ContactConstants, pb: PermanentBonds, hist: BondState, out: BondOutputs):
    """`slot_elastic_energy` of permanent bonds, J [S]."""
    return _elastic_energy(const, pb.area, pb.l0, pb.r_sum, hist.eps_n_pl, out)
