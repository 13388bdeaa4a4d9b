"""YADE's concrete particle model (CPM), the reduced ("public") law of YADE 2023.02a, with or without
the spheres' rotations (docs/rotations.md; the CPM has no moment law).

One law, `CpmLaw`, serves every slot (`dem.slots`), bonded or not, so removal and re-creation
(non-cohesive contacts, damLaw 0) follow one code path; its `permanent` variant is the same
arithmetic without the creation and removal masks, for bonds that can never break (chosen once on
the host by `select_law`).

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
from . import slots as sl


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


@dataclasses.dataclass(frozen=True)
class CpmLaw:
    """YADE's Ig2 + Ip2 + Law2 for a set of slots (cpm-law sections 3, 4, 6), as a static value.

    permanent: the slots are bonds that can never be removed (see `select_law`), so creation,
    removal and every mask on them are constant and skipped; `active`, `cohesive`, `l0`, `w0` of
    the history pass through unchanged. cap, xi, prestress: whether the compressive cap, the shear
    contribution to the equivalent strain and the isotropic prestress can be nonzero (branches that
    are constant for the run are dropped; True keeps them).
    """

    permanent: bool = False
    cap: bool = True
    xi: bool = True
    prestress: bool = True

    def __call__(self, const: ContactConstants, opts: LawOptions, material: CpmMaterial, slots: sl.Slots,
                 hist: sl.SlotHistory, w: sl.Vec3, dv: sl.Vec3, dt, step, detection_factor=1.0,
                 spin: sl.SlotSpin | None = None) -> tuple[sl.SlotOutputs, sl.SlotHistory]:
        """One step for every slot. w: u_j - u_i, change of the separation since the reference
        configuration (m); dv: v_j - v_i at the half step before this one (m/s); dt (s); step: the
        iteration number (contacts made before `cohesive_threshold_iter` are cohesive, as in
        YADE); a pair without a live contact becomes one when d <= detection_factor (r_i + r_j).
        spin: the spheres' rotations (None: translations only); with it the shear strain is also
        twisted and gets the spin terms, and the outputs carry the torques over the radii
        (`slot_force`; docs/rotations.md 2)."""
        sep = tuple(slots.sep0[c] + w[c] for c in range(3))
        d = jnp.sqrt(sl.dot3(sep, sep))
        inv_d = 1.0 / d
        n = tuple(sep[c] * inv_d for c in range(3))
        if self.permanent:
            # w0 = 0 for bonds made at step 0 and never broken: s_ref = sep0, dw = w.
            h, s_ref, dw, created = hist, slots.sep0, w, None
        else:
            created = ~hist.active & (d <= detection_factor * slots.r_sum)
            fresh = lambda new, old: jnp.where(created, new, old)  # noqa: E731
            fresh3 = lambda new, old: tuple(fresh(a, b) for a, b in zip(new, old))  # noqa: E731
            zero, zero3 = jnp.zeros_like(d), sl.zeros3(d.shape[0])
            h = sl.SlotHistory(active=hist.active | created,
                            cohesive=fresh(step < opts.cohesive_threshold_iter, hist.cohesive),
                            l0=fresh(d, hist.l0), w0=fresh3(w, hist.w0), n_prev=fresh3(n, hist.n_prev),
                            eps_t=fresh3(zero3, hist.eps_t), eps_t_pl=fresh3(zero3, hist.eps_t_pl),
                            kappa=fresh(zero, hist.kappa), eps_n_pl=fresh(zero, hist.eps_n_pl))
            s_ref = tuple(slots.sep0[c] + h.w0[c] for c in range(3))
            dw = tuple(w[c] - h.w0[c] for c in range(3))
        l0 = h.l0
        eps_n = (2.0 * sl.dot3(s_ref, dw) + sl.dot3(dw, dw)) / ((d + l0) * l0)

        # Shear: small-angle rotation of the stored vector, then the alpha-scaled increment (cpm-law 3.3, 3.4, 4.2).
        a = sl.cross3(h.n_prev, n)
        alpha = slots.r_sum * inv_d
        rel = tuple(alpha * dv[c] for c in range(3))
        rn = sl.dot3(n, rel)
        if spin is None:
            ct = sl.cross3(h.eps_t, a)
            rotated = tuple(h.eps_t[c] - ct[c] for c in range(3))
        else:
            # XLA:CPU computes each component of eps_t in a fusion of its own, recomputing there all
            # it needs, so the spin terms are written so that a component needs few others.
            # Ig2_Sphere_Sphere_ScGeom's surface velocities -(r_i w_i + r_j w_j) x n (not scaled by
            # alpha) are normal to n: they leave rn = alpha dv.n unchanged.
            sxn = sl.cross3(tuple(spin.spin_i[c] + spin.spin_j[c] for c in range(3)), n)
            rel = tuple(rel[c] - sxn[c] for c in range(3))
            # ScGeom::rotate: e' = e - e x a, then the first-order twist by the mean spin about the OLD
            # normal, e' - e' x b with b = phi n_prev; with (e x a) x b = a (e.b) - e (a.b) and
            # a.b = 0 that is e - e x (a + b) + a (e.b) (docs/rotations.md 2.2).
            phi = 0.5 * dt * (spin.inv_r_i * sl.dot3(h.n_prev, spin.spin_i)
                              + spin.inv_r_j * sl.dot3(h.n_prev, spin.spin_j))
            eb = phi * sl.dot3(h.eps_t, h.n_prev)
            cab = sl.cross3(h.eps_t, tuple(a[c] + phi * h.n_prev[c] for c in range(3)))
            rotated = tuple(h.eps_t[c] - cab[c] + a[c] * eb for c in range(3))
        dt_over_l0 = dt / l0
        eps_t = tuple(rotated[c] + dt_over_l0 * (rel[c] - rn * n[c]) for c in range(3))

        E, G = const.young, const.shear
        if self.prestress:
            eps_n = eps_n + const.prestress / E
        eps_n_pl = h.eps_n_pl
        e = eps_n - eps_n_pl
        e_pos = jnp.maximum(e, 0.0)
        eps_eq = e_pos
        if self.xi:
            # With xi = 0 only tensile strain drives damage; the exact branch keeps it bitwise.
            xi = const.xi
            s = tuple(xi * c for c in eps_t)
            eps_eq = jnp.where(xi == 0, e_pos, sl.safe_sqrt(((e_pos * e_pos + s[0] * s[0]) + s[1] * s[1]) + s[2] * s[2]))
        kappa = jnp.maximum(h.kappa, eps_eq)
        omega = damage(kappa, const, material.dam_law, material.never_damage)
        if not self.permanent:
            omega = jnp.where(h.cohesive, omega, 1.0)
        sigma_n = jnp.where(e > 0, (1.0 - omega) * E * e, E * e)

        if self.cap:
            # Compressive cap (cpm-law 4.8, quirk 11.27): off unless eps_soft < 0.
            sigma_soft = E * (opts.eps_soft + opts.rel_kn_soft * (e - opts.eps_soft))
            capped = (opts.eps_soft < 0) & (e < opts.eps_soft) & (sigma_soft > sigma_n)
            eps_n_pl = jnp.where(capped, eps_n_pl + (sigma_n - sigma_soft) / E, eps_n_pl)
            sigma_n = jnp.where(capped, sigma_soft, sigma_n)

        if not self.permanent:
            # Removal needs neither eps_t nor the return, so it comes first, and the return reads the
            # kept (stored) eps_t: XLA:CPU recomputed the unmasked one inside each fusion that read it
            # (|trial|, the return, the masks). Same values on every kept slot; a slot removed in this
            # step reports sigma_t from eps_t = 0 (its force and torque are zero either way).
            removed = h.active & (eps_n > 0) & (~h.cohesive | (omega > opts.omega_threshold))
            active = h.active & ~removed
            eps_t = tuple(jnp.where(active, c, 0.0) for c in eps_t)
        # Mohr-Coulomb return with damaged cohesion; the plastic increment uses the scaled stress (11.12).
        trial = tuple(G * (eps_t[c] - h.eps_t_pl[c]) for c in range(3))
        y = jnp.maximum(0.0, const.cohesion * (1.0 - omega) - sigma_n * const.tan_phi)
        s_norm = sl.safe_sqrt(sl.dot3(trial, trial))
        yielding = s_norm > y
        k = jnp.where(yielding, y / jnp.where(yielding, s_norm, 1.0), 1.0)
        sigma_t = tuple(k * trial[c] for c in range(3))
        kk = (1.0 - k) / G
        eps_t_pl = tuple(jnp.where(yielding, h.eps_t_pl[c] + sigma_t[c] * kk, h.eps_t_pl[c]) for c in range(3))
        if self.prestress:
            sigma_n = sigma_n - const.prestress

        new = sl.SlotHistory(active=h.active, cohesive=h.cohesive, l0=l0, w0=h.w0, n_prev=n, eps_t=eps_t,
                          eps_t_pl=eps_t_pl, kappa=kappa, eps_n_pl=eps_n_pl)
        if self.permanent:
            force, torque = slot_force(slots, n, sigma_n, sigma_t, d, spin)
            none = jnp.zeros_like(h.active)
            return sl.SlotOutputs(force=force, eps_n=eps_n, sigma_n=sigma_n, sigma_t=sigma_t, omega=omega,
                               active=h.active, removed=none, created=none, torque=torque), new
        keep = lambda a, empty: jnp.where(active, a, empty)  # noqa: E731
        keep3 = lambda a, empty: tuple(keep(c, empty) for c in a)  # noqa: E731
        new = sl.SlotHistory(active=active, cohesive=keep(new.cohesive, False), l0=keep(l0, 1.0), w0=keep3(new.w0, 0.0),
                          n_prev=keep3(n, 0.0), eps_t=eps_t, eps_t_pl=keep3(eps_t_pl, 0.0),
                          kappa=keep(kappa, 0.0), eps_n_pl=keep(eps_n_pl, 0.0))
        # The force and torque from the kept normal (and sigma_t from the kept eps_t): XLA:CPU then reads
        # stored values instead of recomputing the shear strain inside each column of the scatter's
        # operand (without this the general law cost 1.7x more with rotations, 1.1x without).
        force, torque = slot_force(slots, new.n_prev, sigma_n, sigma_t, d, spin)
        out = sl.SlotOutputs(force=keep3(force, 0.0), eps_n=eps_n, sigma_n=sigma_n, sigma_t=sigma_t, omega=omega,
                          active=active, removed=removed, created=created,
                          torque=None if torque is None else tuple(keep3(t, 0.0) for t in torque))
        return out, new


def slot_force(slots: sl.Slots, n: sl.Vec3, sigma_n, sigma_t: sl.Vec3, d, spin: sl.SlotSpin | None):
    """(force on sphere i (N), and with `spin` the generalised torques (T_i / r_i, T_j / r_j) (N), or
    None) of slots with unit normal n, stresses sigma_n, sigma_t (Pa) and centre distance d (m).

    The force A (sigma_n n + sigma_t) acts at the middle of the overlap (or gap), arms r - pen / 2
    along n: T = (r - pen / 2) n x A sigma_t on both spheres, the same sign (the normal force has no
    torque; docs/rotations.md 2.5). Divided by r here, as the rotations r theta need it, so the
    arm is 1 - (pen / 2) / r.
    """
    force = tuple(slots.area * (sigma_n * n[c] + sigma_t[c]) for c in range(3))
    if spin is None:
        return force, None
    moment = sl.cross3(n, tuple(slots.area * c for c in sigma_t))
    half_pen = 0.5 * (slots.r_sum - d)
    return force, tuple(tuple((1.0 - half_pen * inv_r) * c for c in moment) for inv_r in (spin.inv_r_i, spin.inv_r_j))


def _concrete(x):
    try:
        return np.asarray(x)
    except (TypeError, jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        return None


def select_law(material: CpmMaterial, opts: LawOptions, const: ContactConstants, *, permanent: bool = True) -> CpmLaw:
    """Host side: the law for bonds made at step 0 with this material and these options.

    Permanent when allowed (`permanent`) and the bonds can never be removed: dam_law 1 or
    never_damage (then omega < 1) with omega_threshold >= 1, so a cohesive bond is never removed
    and never re-created. Branch flags are False only where the concrete values make the branch
    constant (traced values keep every branch).
    """
    thr, soft, xi, pre = (_concrete(a) for a in (opts.omega_threshold, opts.eps_soft, const.xi, const.prestress))
    can_break = not (material.dam_law == 1 or material.never_damage) or thr is None or float(thr) < 1.0
    return CpmLaw(permanent=permanent and not can_break, cap=soft is None or bool(np.any(soft < 0)),
                  xi=xi is None or bool(np.any(xi != 0)), prestress=pre is None or bool(np.any(pre != 0)))


def elastic_energy(const: ContactConstants, slots: sl.Slots, hist: sl.SlotHistory, out: sl.SlotOutputs):
    """Recoverable energy stored in each slot, J [S]: A L0 (sigmaN e / 2 + |sigmaT|^2 / (2 G alpha)).

    The shear strain grows by alpha du / L0 with alpha = (r_i + r_j) / d (cpm-law 3.4), so a shear
    displacement du stores |sigmaT|^2 / (2 G alpha) per unit volume, not / (2 G). With damage this is
    the secant (unloading) energy; plastic work is not included.
    """
    l0 = hist.l0
    e = out.eps_n - hist.eps_n_pl
    sig = out.sigma_n + const.prestress
    d = l0 * (1.0 + out.eps_n - const.prestress / const.young)
    shear = sl.dot3(out.sigma_t, out.sigma_t)
    u = slots.area * l0 * (0.5 * sig * e + 0.5 * shear * d / (slots.r_sum * const.shear))
    return jnp.where(out.active, u, 0.0)
