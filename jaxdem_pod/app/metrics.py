"""Error and comparison measures between full-order, reduced-order and reference results."""
from __future__ import annotations

import dataclasses

import numpy as np


def rmse_percent(u_full, u_rom) -> float:
    """Relative RMSE of a reduced solution, paper Eq. 24, in percent.

    RMSE = 100 sqrt( (1/p) sum_t |u_full(t) - u_rom(t)|^2 / |u_full(t)|^2 ), with |.| the
    Euclidean norm of the whole displacement vector at step t, summed over the p steps at
    which u_full(t) is not zero (the undeformed initial state has no relative error).

    Args:
        u_full, u_rom: displacements, m, [steps, D] or [steps, N, 3] (same shape).
    """
    full, rom = _rows(u_full), _rows(u_rom)
    if full.shape != rom.shape:
        raise ValueError(f"shapes differ: {np.shape(u_full)} vs {np.shape(u_rom)}")
    norm_full = np.linalg.norm(full, axis=1)
    keep = norm_full != 0
    if not keep.any():
        raise ValueError("u_full is zero at every step; Eq. 24 is undefined")
    ratio = np.linalg.norm(full[keep] - rom[keep], axis=1) / norm_full[keep]
    return float(100.0 * np.sqrt(np.mean(ratio**2)))


def rmse_lower_bound_percent(u_full, free, modes) -> dict[int, float]:
    """The smallest Eq. 24 RMSE (percent) that any reduced solution of the form u_f = Phi q with
    m modes (Phi: [free DOFs, m], any basis, any q(t)) can reach against u_full, for each m.

    Eq. 24 is the mean of |e_t|^2 / |u_full(t)|^2, so with frames scaled to unit norm it is the
    mean squared distance to the span of Phi. Prescribed DOFs are exact in a reduced run and
    add no error. The optimal m-dimensional span is then the POD of the unit-norm free-DOF
    frames and the bound is sqrt(sum_{i>m} s_i^2 / p) of their singular values s_i (Eckart-Young).
    It is attained only if the reduced dynamics reproduces the orthogonal projection of the truth
    at every frame; a basis with a reference displacement u_ref (mean removal) is an affine
    subspace and obeys the bound for m + 1.

    Args:
        u_full: displacements of the reference run, m, [steps, D] or [steps, N, 3].
        free: [D] or [N, 3] bool mask of the free DOFs.
        modes: the mode counts m.
    """
    full = _rows(u_full)
    free = np.asarray(free, dtype=bool).reshape(-1)
    if free.size != full.shape[1]:
        raise ValueError(f"free: {free.size} DOFs, u_full has {full.shape[1]}")
    norm_full = np.linalg.norm(full, axis=1)
    keep = norm_full != 0
    if not keep.any():
        raise ValueError("u_full is zero at every step; Eq. 24 is undefined")
    unit = full[keep][:, free] / norm_full[keep, None]
    s2 = np.linalg.svd(unit, compute_uv=False) ** 2
    tail = np.concatenate([np.cumsum(s2[::-1])[::-1], [0.0]])
    p = unit.shape[0]
    return {int(m): float(100.0 * np.sqrt(max(tail[min(int(m), s2.size)], 0.0) / p)) for m in modes}


def _rows(u) -> np.ndarray:
    u = np.asarray(u, dtype=float)
    return u.reshape(u.shape[0], -1)


def shared_frames(reference, prediction) -> tuple[np.ndarray, np.ndarray]:
    """The fields ([frames, D]) of two runs at the steps both stored; each run is anything with
    ``field_steps`` and ``fields`` (a results case, a recording). With rotations a
    recording's fields are [u; r theta] (6N) and a results case's the displacements (3N): then the
    displacements are compared."""
    _, ia, ib = np.intersect1d(reference.field_steps, prediction.field_steps, return_indices=True)
    ref, pred = _rows(reference.fields)[ia], _rows(prediction.fields)[ib]
    d = min(ref.shape[1], pred.shape[1])
    if max(ref.shape[1], pred.shape[1]) == 2 * d:
        ref, pred = ref[:, :d], pred[:, :d]
    return ref, pred


def rmse_on_shared_steps(reference, prediction) -> tuple[float, int]:
    """Eq. 24 RMSE (percent) of ``prediction`` against ``reference`` over the field steps both
    stored, and how many there were."""
    ref, pred = shared_frames(reference, prediction)
    return rmse_percent(ref, pred), int(ref.shape[0])


def basis_rmse_floor(u_full, basis, free) -> float:
    """:func:`rmse_lower_bound_percent` for the size of ``basis`` (a ``reduced.pod.Basis``): its
    modes, plus one when it has a reference displacement (an affine subspace)."""
    span = basis.n_modes + bool(np.any(basis.mean))
    return rmse_lower_bound_percent(u_full, free, [span])[span]


def projection_rmse_percent(u_full, basis, free) -> float:
    """Eq. 24 RMSE (percent) of the per-frame orthogonal projection of ``u_full`` onto ``basis``
    (a ``reduced.pod.Basis``: modes [3N, m], reference displacement ``mean`` [3N], m): at each
    frame the free DOFs become mean + P (u - mean) with P the orthogonal projector onto the span
    of the modes' free rows, the prescribed DOFs stay exact. No run in that basis, whatever its
    coefficients q(t), can have a smaller error at any frame, so this is a floor for them.

    Args:
        u_full: displacements of the reference run, m, [frames, D] or [frames, N, 3].
        basis: the basis the reduced run used.
        free: [D] or [N, 3] bool mask of the free DOFs.
    """
    full = _rows(u_full)
    free = np.asarray(free, dtype=bool).reshape(-1)
    modes = np.asarray(basis.modes, dtype=float)
    if free.size != full.shape[1] or modes.shape[0] != full.shape[1]:
        raise ValueError(f"DOFs differ: u_full {full.shape[1]}, free {free.size}, basis {modes.shape[0]}")
    q, _ = np.linalg.qr(modes[free])
    mean = np.asarray(basis.mean, dtype=float).reshape(-1)[free]
    centred = full[:, free] - mean
    projected = full.copy()
    projected[:, free] = mean + (centred @ q) @ q.T
    return rmse_percent(full, projected)


def global_error_percent(u_full, u_rom) -> float:
    """Relative error of a whole run, percent: 100 sqrt(sum_t |u_full(t) - u_rom(t)|^2 /
    sum_t |u_full(t)|^2) over all frames (unlike Eq. 24, frames weigh by the truth's size, so
    small early frames do not dominate).

    Args:
        u_full, u_rom: displacements, m, [frames, D] or [frames, N, 3] (same shape).
    """
    full, rom = _rows(u_full), _rows(u_rom)
    if full.shape != rom.shape:
        raise ValueError(f"shapes differ: {np.shape(u_full)} vs {np.shape(u_rom)}")
    total = np.sum(full ** 2)
    if total == 0:
        raise ValueError("u_full is zero at every frame; the global error is undefined")
    return float(100.0 * np.sqrt(np.sum((full - rom) ** 2) / total))


REDUCED_ERRORS = ("rmse_percent", "rmse_lower_bound_percent", "rmse_projection_percent", "rmse_global_percent")


def reduced_run_errors(reference, prediction, basis, free) -> dict[str, float | int]:
    """The errors of a reduced run against its full-order truth, over the field frames both
    stored (``reference``, ``prediction``: anything with ``field_steps`` and ``fields``), as the
    case attributes of the results file: ``rmse_percent`` (Eq. 24), ``rmse_frames``,
    ``rmse_lower_bound_percent`` (best basis of that size, :func:`basis_rmse_floor`),
    ``rmse_projection_percent`` (the truth projected onto ``basis``, :func:`projection_rmse_percent`)
    and ``rmse_global_percent`` (:func:`global_error_percent`); all in percent.

    With rotations the prediction's fields and the basis have 6N rows ([u; r theta]) and the
    reference, a results case, keeps the displacements (3N): the errors are those of the
    displacements, and the floors those of the basis' displacement rows (u = Phi_u q in any run in
    the basis, so the projection onto span(Phi_u) still bounds it)."""
    ref, pred = shared_frames(reference, prediction)
    d = ref.shape[1]
    if np.asarray(basis.modes).shape[0] > d:
        free = np.asarray(free).reshape(-1)[:d]
        basis = dataclasses.replace(basis, modes=np.asarray(basis.modes)[:d],
                                    mean=np.asarray(basis.mean).reshape(-1)[:d])
    return {"rmse_percent": rmse_percent(ref, pred), "rmse_frames": int(ref.shape[0]),
            "rmse_lower_bound_percent": basis_rmse_floor(ref, basis, free),
            "rmse_projection_percent": projection_rmse_percent(ref, basis, free),
            "rmse_global_percent": global_error_percent(ref, pred)}


def speed_ups(full, case) -> tuple[float | None, float | None]:
    """(online, end to end) speed-up of a reduced case over a full-order case, from their own
    timings: full wall / case wall, and full (wall + compile) / case (wall + compile +
    offline_time_s), offline being what the case alone needed before its run (snapshot run, SVD,
    stable step, training; see docs/results-schema.md). None where a time is missing or zero."""
    if full is None or case is None or not case.wall_time_s:
        return None, None
    cost = case.wall_time_s + (case.compile_time_s or 0.0) + case.attrs.get("offline_time_s", 0.0)
    return full.wall_time_s / case.wall_time_s, (full.wall_time_s + (full.compile_time_s or 0.0)) / cost


def relative_l2(a, b) -> float:
    """|a - b| / |b| over all entries (b is the reference)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    norm_b = np.linalg.norm(b)
    if norm_b == 0:
        raise ValueError("reference b is zero")
    return float(np.linalg.norm(a - b) / norm_b)


def band_power(signal, dt: float, f_min: float, f_max: float = np.inf) -> float:
    """Power of a 1-D signal at frequencies strictly above ``f_min`` and up to ``f_max``.

    The sum of |FFT|^2 over the one-sided spectrum (numpy's rfft, no window, mean kept),
    scaled by Parseval so that the whole spectrum gives sum_n x_n^2: bins other than DC and
    Nyquist count twice, all are divided by the length. Units: signal units squared.

    Args:
        signal: samples x_n, [n].
        dt: sample spacing, s.
        f_min: lower edge of the band (excluded), Hz.
        f_max: upper edge of the band (included), Hz; default: the whole spectrum above f_min.
    """
    x = np.asarray(signal, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"signal must be 1-D, got shape {x.shape}")
    spectrum = np.abs(np.fft.rfft(x)) ** 2
    freq = np.fft.rfftfreq(x.size, dt)
    weight = np.full(freq.size, 2.0)
    weight[0] = 1.0
    if x.size % 2 == 0:
        weight[-1] = 1.0
    band = (freq > f_min) & (freq <= f_max)
    return float(np.sum(weight[band] * spectrum[band]) / x.size)


def high_frequency_ratio(sig_a, sig_b, dt: float, f_min: float) -> float:
    """band_power(sig_a) / band_power(sig_b) above ``f_min`` Hz: how much of b's high-frequency
    content a keeps (e.g. a reduced or damped run against the undamped full-order one)."""
    power_b = band_power(sig_b, dt, f_min)
    if power_b == 0:
        raise ValueError(f"sig_b has no power above {f_min} Hz")
    return band_power(sig_a, dt, f_min) / power_b


def high_frequency_split(sig_a, sig_b, dt: float, f_min: float, f_split: float) -> dict:
    """Where the high-frequency ratio of a (a reduced run) against b (the full undamped run) comes
    from, with the band above ``f_min`` split at ``f_split`` (Hz; the reduced model's highest
    frequency, above which its basis carries no linear vibration):

    - ``hf_power_floor``: b's power in (f_min, f_split] over its power above f_min: the ratio of a
      run that follows b in that band and has nothing above it, so the least a faithful run reads;
    - ``hf_band_ratio``: a's power in (f_min, f_split] over b's there (1: the resolved modes kept);
    - ``hf_noise_ratio``: a's power above f_split over b's there (the noise the basis removes).
    """
    out = {}
    above_a, above_b = band_power(sig_a, dt, f_split), band_power(sig_b, dt, f_split)
    band_a, band_b = band_power(sig_a, dt, f_min, f_split), band_power(sig_b, dt, f_min, f_split)
    if band_b + above_b == 0:
        raise ValueError(f"sig_b has no power above {f_min} Hz")
    out["hf_power_floor"] = band_b / (band_b + above_b)
    out["hf_band_ratio"] = band_a / band_b if band_b > 0 else float("nan")
    out["hf_noise_ratio"] = above_a / above_b if above_b > 0 else float("nan")
    return out


def peak_stress(stress, strain) -> tuple[float, float]:
    """(stress of largest magnitude, with its sign, Pa; the strain there)."""
    stress, strain = np.asarray(stress, dtype=float), np.asarray(strain, dtype=float)
    if stress.shape != strain.shape or stress.ndim != 1 or stress.size == 0:
        raise ValueError(f"need equal-length 1-D arrays, got {stress.shape} and {strain.shape}")
    i = int(np.argmax(np.abs(stress)))
    return float(stress[i]), float(strain[i])


def curve_l2_error(strain_a, stress_a, strain_b, stress_b) -> float:
    """Relative L2 error of stress-strain curve a against reference curve b.

    Curve a is interpolated linearly onto b's strain points; only b's points inside a's
    strain range count, so a curve that stops early is compared where it exists. Strains
    must be monotonic (tension or compression, either direction).
    """
    xa, ya = _monotonic_increasing(strain_a, stress_a)
    xb, yb = (np.asarray(v, dtype=float) for v in (strain_b, stress_b))
    inside = (xb >= xa[0]) & (xb <= xa[-1])
    if not inside.any():
        raise ValueError("the strain ranges of the two curves do not overlap")
    return relative_l2(np.interp(xb[inside], xa, ya), yb[inside])


def _monotonic_increasing(x, y) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    step = np.diff(x)
    if np.all(step <= 0):
        return x[::-1], y[::-1]
    if not np.all(step >= 0):
        raise ValueError("strain must be monotonic")
    return x, y
