"""A-posteriori error estimate of a reduced (Galerkin POD) run from its stored field frames alone.

No full-order run is needed. At the field frames j of the reduced run (displacements u_j [3N], m,
at times t_j, s), three displacement errors (m) are estimated and combined in quadrature:

Spatial (what the basis cannot carry):
1. Bond state: the CPM histories (incremental shear, damage kappa) are replayed at frame
   resolution along the reduced trajectory, one full-order force evaluation per frame, the shear
   increment of frame j being the change of the displacement since frame j-1 (prescribed DOFs one
   reduced step ahead, as the integrator's force sees them). This gives the full-order internal
   force f_j = f(u_j, history_j) [3N] (N) and each sphere's mean bond damage omega_j [N].
2. Residual: an undamped Galerkin run accelerates with M Phi qddot = P f_j, P = M Phi M_q^-1 Phi^T
   (M_q = Phi^T M Phi), so the full-order equation of motion M a = f is violated by the force the
   basis cannot carry, r_j = (I - P) f_j on the free DOFs (N); Phi^T r_j = 0, and r_j = 0 for a basis
   spanning every free DOF. No acceleration has to be differentiated.
3. Response: e_s,j = alpha D_j^-1 r_j (m), D the 3x3 sphere blocks of the tangent stiffness at rest
   (block Jacobi, from Jacobian-vector products on a colouring of the bond graph, once), each
   sphere's block softened by max(1 - omega, DAMAGE_FLOOR) (secant stiffness of damaged bonds);
   alpha = |K^-1 r| / |D^-1 r| on the frame of the largest residual (one Krylov solve of at most
   CG_ITERATIONS JVPs, K the tangent at rest), the global compliance the local D misses.

Temporal (what the larger step k dt does): `dephasing` -- the free-vibration part of each reduced
mode (|modal acceleration| / omega_i^2) runs at the leapfrog frequency of k dt instead of that of
dt and dephases, e_t,j = sqrt(sum_i (A_i(t_j) |Phi psi_i| min(eps_i t_j, sqrt 2))^2); 0 for k = 1.

Per frame: est_j = 100 sqrt((C_s |e_s,j|)^2 + (C_t e_t,j)^2) / |u_j| (percent; |.| the Euclidean
norm over all DOFs; frames with u_j = 0 skipped); for the run: percent = sqrt(mean_j est_j^2), the
average of the paper's Eq. 24 RMSE that it estimates. (C_s, C_t) = CALIBRATION.

Cost: one full-order force evaluation per evaluated frame, plus (once per run) up to CG_ITERATIONS
(alpha), m (reduced modes, k > 1 only) and 3 x (colours) (D, once per model) linearised evaluations.
`frame_stride` thins the frames (the error in between is interpolated) to stay under a fraction
of the run (`frame_stride_for_budget`).
Units: SI (m, s, kg, N); results in percent.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from ..dem import dynamics as dy
from . import rom

__all__ = ["CALIBRATION", "error_estimate", "frame_stride_for_budget", "frame_terms", "block_jacobi", "reduced_modes",
           "dephasing", "leapfrog_frequency"]

# Calibration (C_s, C_t), dimensionless, fitted once by least squares of log(estimate / true Eq. 24 RMSE)
# (Nelder-Mead on log C) over 62 reduced runs of the 489-sphere test block (tests/conftest.py:
# face y = -0.05 m fixed, face y = +0.05 m driven along z by A sin(2 pi f t), f = 2.5 kHz and
# 12 kHz (its first bending mode), A = 2e-6 .. 2e-4 m, sudden and ramped starts, eps_crack_onset
# 1e-4 (damaging) and 1e-2 (elastic), snapshot damping 0.3 and 0, snapshots at the run's and at
# another frequency, 1000 .. 4000 steps; 3 .. 80 modes; k = 1 and the stable step multiple).
# True RMSE 0.29 % .. 154 %: Spearman 0.93, 59 of 62 within a factor 3 (worst: 3-mode resonant
# damaging runs, 150 % estimated as 46 %; a ramped 10-mode run, 0.97 % as 3.3 %). On the app's
# beam (1988 spheres) it reads 100 .. 140 % runs as 18 .. 51 %: low by 2.2 .. 8 (commit message).
# Checked on the shipped experiments (benchmarks/error_estimate.py on the results of
# beam_vibration, beam_vibration_elastic, plate_density_sweep_elastic, 32 reduced cases) it does NOT
# hold: 3 of 32 within a factor 3, Spearman -0.46 (the elastic plate's 0.65 % runs read 34-47 %,
# the resonant damaging beam's 100-144 % runs read 12-33 %); only the beam's k = 2 runs are close
# (0.9-1.7x). Experimental until recalibrated on those setups (NOTES.md, issue 16).
# The fit had a third term for the driven face's lead of k - 1 base steps at k > 1 (coefficient
# 1.0); the integrator now keeps that lead at one base step (`dy.prescribed_motion`), so the term
# and the error it modelled are gone. Scripts, logs: /work/scratch/est/ (cases2.py, eval3.py, fit2.py).
# The block-Jacobi stiffness of a sphere whose bonds have mean damage omega is scaled by
# max(1 - omega, DAMAGE_FLOOR) (secant softening; a fully broken sphere counts 20 times softer).
DAMAGE_FLOOR = 0.05
# Conjugate-gradient iterations (at most) of the global-compliance factor (`_compliance_factor`).
CG_ITERATIONS = 100
# Dynamic compliance (K - w^2 M)^-1 at the load frequency instead of K^-1: off; on the calibration set
# it blew up for runs driven at an eigenfrequency (factor 30 over), see the commit message.
DYNAMIC = False
CALIBRATION = (1.44, 0.120)  # (C_s, C_t)


def _greedy_colouring(n: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Colour [n] of each sphere such that no two spheres joined by a slot share a colour (host side)."""
    neighbours = [[] for _ in range(n)]
    for a, b in zip(i.tolist(), j.tolist()):
        if a != b:
            neighbours[a].append(b)
            neighbours[b].append(a)
    colour = -np.ones(n, np.int64)
    for s in np.argsort([-len(x) for x in neighbours], kind="stable"):
        used = {colour[t] for t in neighbours[s]}
        c = 0
        while c in used:
            c += 1
        colour[s] = c
    return colour


def block_jacobi(model: dy.Model) -> jax.Array:
    """Inverses [N, 3, 3] (m/N) of the 3x3 sphere blocks of the tangent stiffness K (N/m) of the free
    DOFs at rest. Prescribed DOFs get a zero inverse (no error there).

    K is the tangent of `rom.stiffness_operator` (the increment applied as one step would be), probed
    with 3 x (colours) Jacobian-vector products: a unit displacement of axis c of every sphere of one
    colour, no two of which share a bond, gives column c of each of their diagonal blocks."""
    n = model.n_spheres
    ii = np.concatenate([np.asarray(model.bonds.i), np.asarray(model.contacts.i)]) if model.contacts.live \
        else np.asarray(model.bonds.i)
    jj = np.concatenate([np.asarray(model.bonds.j), np.asarray(model.contacts.j)]) if model.contacts.live \
        else np.asarray(model.bonds.j)
    colour = _greedy_colouring(n, ii, jj)
    n_col = int(colour.max()) + 1
    probes = np.zeros((n_col * 3, n, 3))
    for c in range(n_col):
        for ax in range(3):
            probes[3 * c + ax, colour == c, ax] = 1.0
    blocks = _stiffness_columns(model, jnp.asarray(probes.reshape(n_col * 3, 3 * n)))
    # blocks[p] = K probe_p reshaped [N, 3]; sphere s of colour c: column ax of its block is row s of probe (c, ax).
    kb = np.asarray(blocks).reshape(n_col, 3, n, 3)[colour, :, np.arange(n), :]  # [N, ax(col), 3(row)]
    kb = np.transpose(kb, (0, 2, 1))
    free = np.asarray(model.free).reshape(n, 3)
    kb = np.where(free[:, :, None] & free[:, None, :], kb, 0.0) + np.where(~free, 1.0, 0.0)[:, :, None] * np.eye(3)
    inv = np.linalg.inv(0.5 * (kb + np.transpose(kb, (0, 2, 1))))
    return jnp.asarray(np.where(free[:, :, None] & free[:, None, :], inv, 0.0))


@jax.jit
def _replay(model, fields, steps):
    """Internal forces [F, 3N] (N) and mean bond damage per sphere [F, N] at the frames (fields
    [F, 3N] m at base steps `steps` [F]) with the bond histories replayed from rest along the
    frames; prescribed DOFs of the shear increment one base step ahead, as the integrator's
    force sees them at any step multiple (`dy.prescribed_motion`)."""
    cmap = dy.full_map(model)
    state0 = dy.initial_state(model, cmap)
    free = model.free

    def shear_path(u, n):
        return jnp.where(free, u, model.loads.displacement((n + 1) * model.dt))

    def body(carry, x):
        bonds, contacts, s_prev, n_prev = carry
        u, n = x
        s = shear_path(u, n)
        span = jnp.maximum(n - n_prev, 1) * model.dt
        f, bonds, contacts, _ = dy.internal_force(model, u, (s - s_prev) / span, span, bonds, contacts, n)
        return (bonds, contacts, s, n), (f, dy.sphere_damage(model, bonds))

    # Before the first frame: at rest at step 0 (no prescribed increment yet: s = u_p(0) = 0).
    s0 = jnp.zeros_like(fields[0])
    carry = (state0.bonds, state0.contacts, s0, jnp.asarray(0, steps.dtype))
    _, (forces, damage) = jax.lax.scan(body, carry, (fields, steps))
    return forces, damage


def _residual(model, rmap, f):
    """(I - M Phi M_q^-1 Phi^T) f on the free DOFs (N), and Phi^T f (the reduced force), of a
    full-order force f [3N] (N)."""
    f = jnp.where(model.free, f, 0.0)
    fq = rmap.basis.T @ f
    return jnp.where(model.free, f - model.dof_masses() * (rmap.basis @ (rmap.mass_inv @ fq)), 0.0), fq


def _rest_stiffness(model):
    """The tangent stiffness operator u -> K u (N) of the free DOFs at rest (`rom.stiffness_operator`)."""
    cmap = dy.full_map(model)
    state = dy.initial_state(model, cmap)
    u, v, _ = dy.force_inputs(model, cmap, state)
    return rom.stiffness_operator(model, state, u, v, model.dt)


@jax.jit
def _residual_terms(model, rmap, forces, damage, jacobi_inv, psi):
    """Per frame: [|r_j| N, |D^-1 r_j| m, |f_j| N] of r_j = (I - M Phi M_q^-1 Phi^T) f_j on the free
    DOFs, and the modal accelerations psi^T Phi^T f_j [F, m] (m/s^2 per unit modal mass)."""
    def one(x):
        f, omega = x
        f = jnp.where(model.free, f, 0.0)
        r, fq = _residual(model, rmap, f)
        soft = 1.0 / jnp.maximum(1.0 - omega, DAMAGE_FLOOR)  # damaged spheres are softer
        e = (soft[:, None] * jnp.einsum("sab,sb->sa", jacobi_inv, r.reshape(-1, 3))).reshape(-1)
        return jnp.stack([jnp.linalg.norm(r), jnp.linalg.norm(e), jnp.linalg.norm(f)]), psi.T @ fq

    return jax.lax.map(one, (forces, damage))


@functools.partial(jax.jit, static_argnames=("iterations", "dynamic"))
def _compliance_factor(model, rmap, force, jacobi_inv, iterations, dynamic):
    """alpha = |(K - w^2 M)^-1 r| / |D^-1 r| (dimensionless) for the residual r = (I - P) f of one
    frame's force f [3N] (N): how much the global (dynamic) compliance of the free DOFs at the
    fastest load frequency w (rad/s; 0 without sine loads or with dynamic=False) exceeds the
    block-Jacobi one. BiCGSTAB preconditioned by D^-1, `iterations` at most, on the tangent at rest."""
    kop = _rest_stiffness(model)
    free, m = model.free, model.dof_masses()
    freq = model.loads.sine_frequency
    w = 2 * jnp.pi * (jnp.max(freq, initial=0.0) if dynamic else 0.0)
    r, _ = _residual(model, rmap, force)

    def precond(x):
        return jnp.einsum("sab,sb->sa", jacobi_inv, x.reshape(-1, 3)).reshape(-1)

    def op(x):
        return kop(x) - jnp.where(free, w * w * m * x, 0.0)

    e, _ = jax.scipy.sparse.linalg.bicgstab(op, r, M=precond, tol=1e-3, maxiter=iterations)
    return jnp.linalg.norm(e) / jnp.maximum(jnp.linalg.norm(precond(r)), 1e-300)


def reduced_modes(model: dy.Model, rmap) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(omega [m] rad/s, psi [m, m], |Phi psi_i| [m]): eigenpairs of (Phi^T K Phi, M_q) at rest,
    psi M_q-orthonormal (1/sqrt(kg)), and the Euclidean norm of each mode's displacement field.
    Phi^T K Phi from `rom.reduced_stiffness` (m Jacobian-vector products)."""
    kr = np.asarray(rom.reduced_stiffness(model, rmap))
    lower_inv = np.linalg.inv(np.linalg.cholesky(np.asarray(rmap.mass)))
    w2, y = np.linalg.eigh(lower_inv @ kr @ lower_inv.T)
    psi = lower_inv.T @ y
    return np.sqrt(np.maximum(w2, 0.0)), psi, np.linalg.norm(np.asarray(rmap.basis) @ psi, axis=0)


@jax.jit
def _stiffness_columns(model, columns):
    """K c (N) for each row c [3N] of columns, K the tangent at rest, 32 at a time (bounded memory)."""
    return jax.lax.map(_rest_stiffness(model), columns, batch_size=32)


def leapfrog_frequency(omega, h):
    """Frequency (rad/s) at which leapfrog with step h (s) carries an oscillator of omega (rad/s):
    (2/h) asin(omega h / 2), capped at its stability limit pi / h."""
    return 2.0 / h * np.arcsin(np.minimum(0.5 * np.asarray(omega) * h, 1.0))


def dephasing(omega, shape_norm, modal_acc, times, k: int, dt: float) -> np.ndarray:
    """Displacement error (m) per frame [F] from the time step: a mode oscillating freely at omega_i
    runs at leapfrog_frequency(omega_i, k dt) in the reduced run and at that of dt in the full
    one, so its free-vibration amplitude A_i dephases by eps_i t, the error growing as
    A_i min(eps_i t, sqrt 2) (sqrt 2: the RMS of a fully dephased oscillation). A_i(t) is sqrt 2
    times the running RMS of |modal acceleration| / omega_i^2 (the inertial, i.e. free, part of
    the modal coordinate; the quasi-static part does not dephase). Modes combine in quadrature."""
    omega = np.asarray(omega)
    eps = np.abs(leapfrog_frequency(omega, k * dt) - leapfrog_frequency(omega, dt))
    free_amp = np.abs(np.asarray(modal_acc)) / np.maximum(omega, 1e-300)[None, :] ** 2
    run = np.sqrt(2.0 * np.cumsum(free_amp ** 2, axis=0) / np.arange(1, free_amp.shape[0] + 1)[:, None])
    growth = np.minimum(eps[None, :] * np.asarray(times)[:, None], np.sqrt(2.0))
    return np.sqrt(np.sum((growth * run * np.asarray(shape_norm)[None, :]) ** 2, axis=1))


def frame_terms(model: dy.Model, rmap, fields, field_steps, k: int, jacobi_inv=None, modes=None, soften=True,
                cg_iterations: int = CG_ITERATIONS, dynamic: bool = DYNAMIC):
    """(spatial [F] m, temporal [F] m, residual norms [F, 3]) of the frames (fields [F, 3N] m at base
    steps field_steps [F], reduced step k base steps): alpha |D_j^-1 r_j| (alpha from
    `_compliance_factor` on the frame of the largest residual, 1 with cg_iterations = 0) and
    `dephasing`; modes: an earlier `reduced_modes(model, rmap)`."""
    fields = jnp.asarray(fields).reshape(len(field_steps), -1)
    forces, damage = _replay(model, fields, jnp.asarray(field_steps, jnp.int64))
    if not soften:
        damage = jnp.zeros_like(damage)
    jacobi_inv = block_jacobi(model) if jacobi_inv is None else jacobi_inv
    if modes is None:  # k = 1: nothing dephases, the modes are not needed
        m = rmap.basis.shape[1]
        modes = reduced_modes(model, rmap) if k > 1 else (np.zeros(0), np.zeros((m, 0)), np.zeros(0))
    omega, psi, shape_norm = modes
    norms, acc = _residual_terms(model, rmap, forces, damage, jacobi_inv, jnp.asarray(psi))
    norms = np.array(norms)
    if cg_iterations > 0:  # global compliance, measured on the frame of the largest residual
        j = int(np.argmax(norms[:, 1]))
        alpha = _compliance_factor(model, rmap, forces[j], jacobi_inv, int(cg_iterations), bool(dynamic))
        norms[:, 1] *= float(alpha)
    temporal = dephasing(omega, shape_norm, np.asarray(acc), np.asarray(field_steps) * model.dt, k, model.dt)
    return norms[:, 1], temporal, norms


def frame_stride_for_budget(n_frames: int, n_run_steps: int, budget: float = 0.1,
                            force_cost_ratio: float = 1.0) -> int:
    """Smallest frame stride s with (n_frames / s) frame evaluations under `budget` x the run's
    n_run_steps steps; force_cost_ratio: cost of one full-order force evaluation in units of one
    step of the run (1 for Galerkin runs, > 1 for hyper-reduced ones)."""
    allowed = max(1.0, budget * n_run_steps / max(force_cost_ratio, 1e-12))
    return max(1, int(math.ceil(n_frames / allowed)))


def error_estimate(model: dy.Model, rmap, recording, *, k: int | None = None, frame_stride: int = 1,
                   jacobi_inv=None, modes=None, cg_iterations: int = CG_ITERATIONS,
                   calibration: tuple[float, float] | None = None) -> tuple[np.ndarray, float]:
    """Estimated Eq. 24 error of a reduced run from its recording alone.

    Args:
        model: the full-order model the reduced run used (loads, bonds, material, dt).
        rmap: the run's `rom.ReducedMap` (basis Phi [3N, m], mass_inv); for a hyper-reduced run the
            ReducedMap of its basis (`rom.reduced_map(model, basis)`).
        recording: the run's `dy.Recording`; fields [F, 3N] (m) and field_steps [F] (base steps) are used.
        k: the run's step multiple (default from recording.steps).
        frame_stride: evaluate every frame_stride-th frame (the first and the last always), the error (m)
            of the others interpolated linearly in time, then divided by their own |u|; see `frame_stride_for_budget`.
        jacobi_inv: `block_jacobi(model)` to reuse between runs of one model.
        modes: `reduced_modes(model, rmap)` if already computed.
        calibration: (C_s, C_t) (default CALIBRATION).

    Returns:
        (per_frame [F] percent, percent): the estimated relative error of each field frame and the
        run's estimated Eq. 24 RMSE (percent), sqrt of the mean square over frames with u != 0.
    """
    fields = np.asarray(recording.fields)
    steps = np.asarray(recording.field_steps, np.int64)
    n_frames = fields.shape[0]
    if k is None:
        k = int(recording.steps[1] - recording.steps[0]) if len(recording.steps) > 1 else 1
    c_s, c_t = CALIBRATION if calibration is None else calibration
    pick = np.unique(np.concatenate([np.arange(0, n_frames, max(1, int(frame_stride))), [n_frames - 1]]))
    spatial, temporal, _ = frame_terms(model, rmap, fields[pick], steps[pick], k, jacobi_inv, modes,
                                       cg_iterations=cg_iterations)
    err2 = (c_s * spatial) ** 2 + (c_t * temporal) ** 2  # m^2, at the evaluated frames
    if pick.size < n_frames:  # the error is smooth in time, |u| is not (zero crossings): interpolate the error
        err2 = np.interp(steps, steps[pick], err2)
    unorm = np.linalg.norm(fields.reshape(n_frames, -1), axis=1)
    per_frame = 100.0 * np.sqrt(err2) / np.where(unorm > 0, unorm, 1.0) * (unorm > 0)
    keep = unorm > 0
    percent = float(np.sqrt(np.mean(per_frame[keep] ** 2))) if keep.any() else 0.0
    return per_frame, percent

