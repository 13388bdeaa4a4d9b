"""The tangent stiffness K (N/m) of the free DOFs at zero displacement, slot by slot: what the error
estimate (`reduced.estimate`) needs of K, without one linearised evaluation of the whole force per
column.

The CPM law acts slot by slot on each slot's relative motion (`dem.assembly`), so one
Jacobian-vector product of the law with the same unit input on every slot gives that column of
every slot's tangent at once (`_slot_jacobians`): 3 products, 9 with rotations. K's quadratic form
on any columns W (`stiffness_form`) and its diagonal blocks (`block_jacobi`) are summed from those
tangents; K W itself is never formed. The linearisation is that of `rom.stiffness_operator` (an
increment applied as one step of model.dt would apply it; prescribed DOFs held), to round-off.
Units: SI.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..dem import assembly as asm
from ..dem import dynamics as dy
from ..dem import slots as sl

__all__ = ["block_jacobi", "rest_histories", "stiffness_form"]


def rest_histories(model: dy.Model):
    """The (bond, contact) histories of the specimen as built (no shear, no damage)."""
    state = dy.initial_state(model, dy.full_map(model))
    return state.bonds, state.contacts


@jax.jit
def _slot_jacobians(model, histories):
    """(J_b [S_b, O, P], J_c [S_c, O, P]) (N/m): each slot's outputs (`assembly.slot_rows`) per unit of
    its inputs p, at zero displacement with the given (bond, contact) histories: the relative
    displacement w = u_j - u_i (x, y, z), and with rotations r theta of sphere i, then of sphere j.
    Increments are applied as one step of model.dt would apply them (w + d with dv + d / dt, a
    spin r omega + d / dt), the linearisation of `rom.stiffness_operator`. The law is slot by slot,
    so one Jacobian-vector product with the same unit input on every slot gives column p of every
    slot's Jacobian: P products (3, or 9 with rotations) instead of one per column of K."""
    cmap = dy.full_map(model)
    state = dataclasses.replace(dy.initial_state(model, cmap), bonds=histories[0], contacts=histories[1])
    u, v, _ = dy.force_inputs(model, cmap, state)
    motions = asm.gather_motion(model, u, v)
    dt = model.dt

    def outputs(mb, mc):
        _, _, outs = asm.slot_law(model, mb, mc, dt, state.bonds, state.contacts, state.n)
        return tuple(asm.slot_rows(o, model.rotations) for o in outs)

    def unit(motion, p):
        """The tangent of a motion for a unit of input p on every slot."""
        w, _, spin = motion
        z = jnp.zeros_like(w[0])

        def axis(k, scale=1.0):  # (x, y, z) with scale on axis k, zero for k = None
            return tuple(jnp.full_like(z, scale) if c == k else z for c in range(3))
        dw = p if p < 3 else None
        tangent_spin = None if spin is None else sl.SlotSpin(
            spin_i=axis(p - 3 if 3 <= p < 6 else None, 1.0 / dt), spin_j=axis(p - 6 if p >= 6 else None, 1.0 / dt),
            inv_r_i=z, inv_r_j=z)
        return axis(dw), axis(dw, 1.0 / dt), tangent_spin

    # One linearisation, its P unit inputs batched: one program the size of a single product.
    _, linear = jax.linearize(outputs, *motions)
    units = [tuple(None if m is None else unit(m, p) for m in motions) for p in range(9 if model.rotations else 3)]
    columns = jax.vmap(linear)(*jax.tree.map(lambda *x: jnp.stack(x), *units))  # each [P, S, O]
    return tuple(jnp.transpose(c, (1, 2, 0)) for c in columns)


def _output_signs(rotations: bool) -> np.ndarray:
    """[P]: the sign that maps a slot's outputs onto its inputs' DOFs. Its force F is +F on sphere i
    and -F on j, minus the tangent of its input w = u_j - u_i; T_i / r_i and T_j / r_j act on the
    rotations r theta_i, r theta_j that are its spin inputs. So the slot's share of f is C^T y with
    C = diag(signs) B (B its inputs' incidence) and K = -df/du = sum_e B_e^T (-diag(signs) J_e) B_e."""
    return np.array([-1.0] * 3 + ([1.0] * 6 if rotations else []))


def _slot_stiffnesses(model, histories):
    """[(slots, k_e [S, P, P] on the host)]: each slot's stiffness in its inputs, -diag(signs) J_e
    (`_output_signs`), N/m; the bonds, and the contacts while any contact slot is live."""
    jacobians = _slot_jacobians(model, histories)
    signs = _output_signs(model.rotations)[None, :, None]
    parts = [(model.bonds, jacobians[0])] + ([(model.contacts, jacobians[1])] if model.contacts.live else [])
    return [(slots, -signs * np.asarray(jac)) for slots, jac in parts]


def stiffness_form(model, w, histories) -> np.ndarray:
    """W^T K W [C, C] (N/m times the square of w's unit) for w [nd, C], K the tangent stiffness
    of the free DOFs at zero displacement with the given (bond, contact) histories (damage kappa,
    shear; `rest_histories`: the bonds as built; a damaged run's: its secant stiffness), the
    linearisation of `rom.stiffness_operator` (prescribed DOFs held). Summed slot by slot from the
    slots' stiffnesses: sum_e (B_e W)^T k_e (B_e W), B_e W the columns' slot inputs
    (`_slot_stiffnesses`); K W itself is never formed."""
    n = model.n_spheres
    w = np.where(np.asarray(model.free)[:, None], np.asarray(w, float), 0.0)
    c = w.shape[1]
    wu = w[: 3 * n].reshape(n, 3, c)
    wr = w[3 * n:].reshape(n, 3, c) if model.rotations else None
    form = np.zeros((c, c))
    for slots, k in _slot_stiffnesses(model, histories):
        i, j = np.asarray(slots.i), np.asarray(slots.j)
        d = wu[j] - wu[i]
        if wr is not None:
            d = np.concatenate([d, wr[i], wr[j]], axis=1)
        form += d.reshape(-1, c).T @ np.matmul(k, d).reshape(-1, c)
    return form


def block_jacobi(model: dy.Model) -> jax.Array:
    """Inverses [B, 3, 3] (m/N) of the 3x3 blocks of the tangent stiffness K (N/m) of the free DOFs
    at rest: B = N blocks of sphere translations, and with rotations N more of the spheres'
    generalised rotations r theta (DOF 3N + k). Prescribed DOFs get a zero inverse (no error there).

    K is the tangent of `rom.stiffness_operator` (the increment applied as one step would be), its
    diagonal blocks summed from the slots' own stiffnesses (`_slot_stiffnesses`): each
    slot adds its stiffness in w = u_j - u_i to the translation blocks of both its spheres and its
    stiffness in r theta_i (r theta_j) to the rotation block of sphere i (j)."""
    n = model.n_spheres
    kb = np.zeros(((2 if model.rotations else 1) * n, 3, 3))
    for slots, k in _slot_stiffnesses(model, rest_histories(model)):
        i, j = np.asarray(slots.i), np.asarray(slots.j)
        np.add.at(kb, i, k[:, :3, :3])  # w = u_j - u_i: the same block at both ends
        np.add.at(kb, j, k[:, :3, :3])
        if model.rotations:
            np.add.at(kb, n + i, k[:, 3:6, 3:6])
            np.add.at(kb, n + j, k[:, 6:9, 6:9])
    free = np.asarray(model.free).reshape(-1, 3)
    kb = np.where(free[:, :, None] & free[:, None, :], kb, 0.0) + np.where(~free, 1.0, 0.0)[:, :, None] * np.eye(3)
    sym = 0.5 * (kb + np.transpose(kb, (0, 2, 1)))
    # A rotation block can be singular (a sphere with one bond has no stiffness about its axis: CPM
    # has no moment law), so rotating models take the pseudo-inverse.
    inv = np.linalg.pinv(sym, hermitian=True) if model.rotations else np.linalg.inv(sym)
    return jnp.asarray(np.where(free[:, :, None] & free[:, None, :], inv, 0.0))
