"""Prescribed motions: fixed supports, sinusoids, constant velocities.

Every prescribed DOF follows u_p(t) = sum_g s_g r_g(t) sin(2 pi f_g t) + c t, exactly at every step
(u = u_p(t_n) at step n, in the full and in the reduced model). r_g is the start of sinusoid g: 1
for a sudden start (the default: the driven face starts with its full velocity), or a
raised-cosine ramp 0.5 (1 - cos(pi t / tau_g)) over its first tau_g = n_g / f_g seconds, which
brings the drive in without a hammer blow (value and velocity continuous at t = 0 and t = tau_g).
Loads are data, not callbacks, so that amplitudes and velocities can be differentiated and vmapped.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..pytree import pytree_dataclass


@pytree_dataclass
class PrescribedMotion:
    """prescribed: bool [3N] (DOF k = 3 sphere + axis); sine_amplitude: [G, 3N] (m);
    sine_frequency: [G] (Hz); velocity: [3N] (m/s); sine_ramp: [G] ramp duration tau_g (s), 0 for
    a sudden start. Free DOFs have zero amplitude and velocity."""

    prescribed: jnp.ndarray
    sine_amplitude: jnp.ndarray
    sine_frequency: jnp.ndarray
    velocity: jnp.ndarray
    sine_ramp: jnp.ndarray

    def displacement(self, t):
        """u_p(t) on all DOFs [3N] (m); zero on free DOFs."""
        phase = jnp.sin(2.0 * jnp.pi * self.sine_frequency * t) * ramp_envelope(t, self.sine_ramp)
        return phase @ self.sine_amplitude + self.velocity * t

    def moving_dofs(self) -> np.ndarray:
        """Indices of the DOFs the motion moves (a sine or a velocity; held DOFs stay at 0), host side."""
        amp = np.asarray(self.sine_amplitude)
        return np.flatnonzero(np.any(amp != 0, axis=0) | (np.asarray(self.velocity) != 0))

    def fastest_period(self) -> float:
        """Shortest sinusoid period (s), inf when there is none (host side)."""
        f = np.asarray(self.sine_frequency)
        return float(1.0 / f.max()) if f.size and f.max() > 0 else float("inf")


def with_rotations(motion: PrescribedMotion) -> PrescribedMotion:
    """The translation-only `motion` [3N] on the 6N DOFs of a model with rotations (translations,
    then r theta; `dem.assembly`): a sphere whose three translations are all prescribed has its
    rotations held too (YADE's blockedDOFs 'xyzXYZ'), every other sphere rotates freely (YADE's
    UniaxialStrainer blocks only the axial DOF of its end spheres). Host side."""
    prescribed = np.asarray(motion.prescribed)
    held = np.repeat(prescribed.reshape(-1, 3).all(axis=1), 3)
    zeros = lambda a: jnp.concatenate([a, jnp.zeros(a.shape[:-1] + (held.size,), a.dtype)], axis=-1)  # noqa: E731
    return PrescribedMotion(prescribed=jnp.asarray(np.concatenate([prescribed, held])),
                            sine_amplitude=zeros(jnp.asarray(motion.sine_amplitude)),
                            sine_frequency=motion.sine_frequency, velocity=zeros(jnp.asarray(motion.velocity)),
                            sine_ramp=motion.sine_ramp)


def ramp_envelope(t, tau):
    """0.5 (1 - cos(pi t / tau)) for 0 <= t < tau, 1 after (and for tau = 0); differentiable in t and tau."""
    ramping = (tau > 0) & (t < tau)
    safe_tau = jnp.where(tau > 0, tau, 1.0)
    return jnp.where(ramping, 0.5 * (1.0 - jnp.cos(jnp.pi * jnp.clip(t, 0.0, None) / safe_tau)), 1.0)


class LoadBuilder:
    """Host-side assembly of a PrescribedMotion for N spheres. Later calls override earlier ones
    on the DOFs they touch, so a group can be fixed first and driven afterwards."""

    def __init__(self, n_spheres: int):
        self.n = int(n_spheres)
        self.prescribed = np.zeros(3 * self.n, bool)
        self.velocity = np.zeros(3 * self.n)
        self.sines: list[tuple[float, np.ndarray, float]] = []

    def _dofs(self, spheres, axes) -> np.ndarray:
        spheres = np.asarray(spheres, dtype=np.int64).ravel()
        if spheres.size == 0:
            raise ValueError("load: empty sphere group")
        if spheres.min() < 0 or spheres.max() >= self.n:
            raise ValueError(f"load: sphere index out of range 0..{self.n - 1}")
        axes = np.asarray(axes, dtype=np.int64).ravel()
        return (3 * spheres[:, None] + axes[None, :]).ravel()

    def _clear(self, dofs):
        self.prescribed[dofs] = True
        self.velocity[dofs] = 0.0
        for _, amp, _ in self.sines:
            amp[dofs] = 0.0

    def fix(self, spheres, axes=(0, 1, 2)) -> "LoadBuilder":
        """Hold the given DOFs at zero displacement."""
        self._clear(self._dofs(spheres, axes))
        return self

    def sine(self, spheres, direction, amplitude: float, frequency: float, axes=(0, 1, 2),
             ramp_periods: float = 0.0) -> "LoadBuilder":
        """u = amplitude r(t) sin(2 pi frequency t) along `direction` (normalised) on the given
        DOFs; r rises as a raised cosine over the first `ramp_periods` periods (0: sudden start)."""
        direction = np.asarray(direction, float)
        if direction.shape != (3,) or not np.linalg.norm(direction) > 0:
            raise ValueError(f"load direction: must be a non-zero 3-vector (got {direction.tolist()})")
        if not (np.isfinite(amplitude) and np.isfinite(frequency) and frequency > 0):
            raise ValueError(f"sine load: amplitude must be finite and frequency > 0 (got {amplitude}, {frequency})")
        if not (np.isfinite(ramp_periods) and ramp_periods >= 0):
            raise ValueError(f"sine load: ramp_periods must be >= 0 (got {ramp_periods})")
        dofs = self._dofs(spheres, axes)
        self._clear(dofs)
        amp = np.zeros(3 * self.n)
        per_sphere = np.tile(amplitude * direction / np.linalg.norm(direction), len(np.ravel(spheres)))
        amp[self._dofs(spheres, (0, 1, 2))] = per_sphere
        mask = np.zeros(3 * self.n, bool)
        mask[dofs] = True
        self.sines.append((float(frequency), np.where(mask, amp, 0.0), float(ramp_periods) / float(frequency)))
        return self

    def constant_velocity(self, spheres, velocity, axes=(0, 1, 2)) -> "LoadBuilder":
        """u = velocity t (m/s, 3-vector) on the given DOFs."""
        velocity = np.asarray(velocity, float)
        if velocity.shape != (3,) or not np.isfinite(velocity).all():
            raise ValueError(f"velocity load: must be a finite 3-vector (got {velocity.tolist()})")
        dofs = self._dofs(spheres, axes)
        self._clear(dofs)
        vel = np.tile(velocity, len(np.ravel(spheres)))
        full = np.zeros(3 * self.n)
        full[self._dofs(spheres, (0, 1, 2))] = vel
        self.velocity[dofs] = full[dofs]
        return self

    def build(self) -> PrescribedMotion:
        if self.sines:
            freq = np.array([f for f, _, _ in self.sines])
            amp = np.stack([a for _, a, _ in self.sines])
            ramp = np.array([r for _, _, r in self.sines])
        else:
            freq, amp, ramp = np.zeros(0), np.zeros((0, 3 * self.n)), np.zeros(0)
        return PrescribedMotion(prescribed=jnp.asarray(self.prescribed), sine_amplitude=jnp.asarray(amp),
                                sine_frequency=jnp.asarray(freq), velocity=jnp.asarray(self.velocity),
                                sine_ramp=jnp.asarray(ramp))
