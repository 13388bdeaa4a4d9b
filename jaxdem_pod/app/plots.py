"""Figures of the paper's kind, as PNG files (matplotlib, Agg backend, no display needed).

Every function takes arrays in SI units and an output path, writes one PNG and returns its
path. Axes show time in ms and stress in MPa, which is how the paper's figures read.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

DPI = 120
AXIS_NAMES = "xyz"


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_pod_values(values, path, n: int = 100, normalisation: str = "raw",
                    reference: Mapping[str, Sequence[float]] | None = None,
                    title: str = "POD values", units: str = "m$^2$") -> Path:
    """First ``n`` POD values on a log scale (paper Fig. 2).

    Args:
        values: POD values in decreasing order, [k].
        normalisation: "raw" plots them as given (in ``units``); "sum" divides them by the
            sum of all k values.
        reference: optional ``{label: values}`` overlaid as markers exactly as given, so
            already on the same normalisation (e.g. the paper's raw POD values of modes 1-6).
    """
    values = np.asarray(values, dtype=float)
    if normalisation == "sum":
        shown, ylabel = values / values.sum(), r"POD value / $\sum$ POD values [-]"
    elif normalisation == "raw":
        shown, ylabel = values, f"POD value [{units}]"
    else:
        raise ValueError(f"normalisation must be 'raw' or 'sum', got {normalisation!r}")
    shown = shown[:n]
    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    ax.semilogy(np.arange(1, shown.size + 1), shown, "o-", ms=3, lw=1, label="this work")
    for label, ref in (reference or {}).items():
        ref = np.asarray(ref, dtype=float)
        ax.semilogy(np.arange(1, ref.size + 1), ref, "x", ms=7, label=label)
    ax.set_xlabel("mode number [-]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return _save(fig, path)


def plot_mode_shapes(positions, modes, path, n: int = 6, view_axes: tuple[int, int] = (1, 2),
                     pod_values=None, title: str = "POD mode shapes") -> Path:
    """First ``n`` mode shapes, spheres coloured by |phi| (paper Fig. 3).

    Args:
        positions: sphere centres, m, [N, 3].
        modes: basis [3N, m] (DOF 3 i + c is component c of sphere i) or [N, 3, m].
        view_axes: the two coordinate axes of the drawing plane (default y-z); spheres are
            drawn far to near along the third axis, so the near side is what shows.
        pod_values: optional POD values, shown in the panel titles.
    """
    positions = np.asarray(positions, dtype=float)
    phi = np.asarray(modes, dtype=float)
    if phi.ndim == 2:
        phi = phi.reshape(positions.shape[0], 3, -1)
    n = min(n, phi.shape[2])
    h, v = view_axes
    depth_axis = ({0, 1, 2} - {h, v}).pop()
    order = np.argsort(positions[:, depth_axis])
    x, y = positions[order, h], positions[order, v]
    extent = np.ptp(x) / max(np.ptp(y), 1e-300)
    # Slender specimens (the beam is 9:1 in y-z) read best stacked in one column.
    ncols = 1 if extent > 2.5 else min(n, 3)
    nrows = -(-n // ncols)
    panel_w = 9.0 if ncols == 1 else 3.6
    panel_h = max(1.2, min(3.6, panel_w / extent)) + 0.5
    fig, axes = plt.subplots(nrows, ncols, figsize=(panel_w * ncols + 1.0, panel_h * nrows),
                             layout="constrained", squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k >= n:
            ax.set_visible(False)
            continue
        amplitude = np.linalg.norm(phi[:, :, k], axis=1)[order]
        sc = ax.scatter(x, y, c=amplitude, s=6, cmap="viridis", linewidths=0)
        fig.colorbar(sc, ax=ax, label=r"$|\phi|$ [-]")
        ax.set_aspect("equal")
        ax.set_xlabel(f"{AXIS_NAMES[h]} [m]")
        ax.set_ylabel(f"{AXIS_NAMES[v]} [m]")
        label = f"mode {k + 1}"
        if pod_values is not None:
            label += f", POD value {np.asarray(pod_values)[k]:.4g}"
        ax.set_title(label)
    fig.suptitle(title)
    return _save(fig, path)


_PROBE_PANELS = (
    ("acceleration", "acceleration {c} [m/s$^2$]"),
    ("velocity", "velocity {c} [m/s]"),
    ("displacement", "displacement {c} [m]"),
    ("kinetic_energy", "kinetic energy [J]"),
)


def plot_probe_histories(time, series: Mapping[str, Mapping[str, Sequence[float]]], path,
                         component_label: str = "z", title: str = "probe histories") -> Path:
    """Probe acceleration, velocity, displacement and total kinetic energy (paper Fig. 4).

    Args:
        time: s, [n].
        series: ``{label: {"acceleration": [n], "velocity": [n], "displacement": [n],
            "kinetic_energy": [n]}}`` in SI units; a missing key leaves that curve out. A series
            may carry its own ``"time"`` (s), e.g. a reduced run on a coarser time grid.
        component_label: which component the probe quantities are, for the axis labels.
    """
    t_ms = np.asarray(time, dtype=float) * 1e3
    fig, axes = plt.subplots(4, 1, figsize=(7.5, 9.0), sharex=True, layout="constrained")
    for ax, (key, ylabel) in zip(axes, _PROBE_PANELS):
        for label, data in series.items():
            if key in data:
                t = np.asarray(data["time"], dtype=float) * 1e3 if "time" in data else t_ms
                ax.plot(t, np.asarray(data[key], dtype=float), lw=0.8, label=label)
        ax.set_ylabel(ylabel.format(c=component_label))
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize="small")
    axes[-1].set_xlabel("time [ms]")
    fig.suptitle(title)
    return _save(fig, path)


def plot_stress_strain(curves: Mapping[str, tuple[Sequence[float], Sequence[float]]], path,
                       title: str) -> Path:
    """Stress-strain curves (paper Figs. 12-14).

    Args:
        curves: ``{label: (strain [-], stress [Pa])}``; stress is drawn in MPa.
    """
    fig, ax = plt.subplots(figsize=(6.4, 4.6), layout="constrained")
    for label, (strain, stress) in curves.items():
        ax.plot(np.asarray(strain, dtype=float) * 1e3, np.asarray(stress, dtype=float) / 1e6,
                lw=1.2, label=label)
    ax.set_xlabel(r"strain [$10^{-3}$]")
    ax.set_ylabel("stress [MPa]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend()
    return _save(fig, path)


def plot_time_series(time, series: Mapping[str, Sequence[float]], path, ylabel: str,
                     title: str, logy: bool = False) -> Path:
    """Several histories over one time axis (e.g. |u_y| of P, probe Q, kinetic energy; paper
    Figs. 6-10).

    Args:
        time: s, [n]; drawn in ms.
        series: ``{label: values [n]}``, or ``{label: (time [n_i] s, values [n_i])}`` for a
            history on its own time axis (e.g. a run whose reduced stretches take larger steps).
        ylabel: y-axis label including its units, e.g. "|u_y| [m]".
    """
    fig, ax = plt.subplots(figsize=(7.5, 4.2), layout="constrained")
    for label, values in series.items():
        t, y = values if isinstance(values, tuple) else (time, values)
        ax.plot(np.asarray(t, dtype=float) * 1e3, np.asarray(y, dtype=float), lw=0.9, label=label)
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel("time [ms]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return _save(fig, path)


def plot_table_bars(labels: Sequence, ours, paper, path, ylabel: str,
                    title: str = "this work vs paper", xlabel: str = "") -> Path:
    """Grouped bars of our values against the paper's (e.g. RMSE % for 5..100 modes, Table 2).

    Args:
        labels: one per group (e.g. number of modes).
        ours, paper: values per label; NaN leaves a bar out. ``paper`` may be None.
    """
    ours = np.asarray(ours, dtype=float)
    x = np.arange(len(labels))
    width = 0.4 if paper is not None else 0.6
    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    if paper is None:
        ax.bar(x, ours, width, label="this work")
    else:
        ax.bar(x - width / 2, ours, width, label="this work")
        ax.bar(x + width / 2, np.asarray(paper, dtype=float), width, label="paper")
    ax.set_xticks(x, [str(label) for label in labels])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend()
    return _save(fig, path)


def plot_plan_view(positions, groups: Mapping[str, tuple[Sequence[int], str, float]], marker: tuple[int, str],
                   path, title: str) -> Path:
    """A specimen seen from +z, in mm: every sphere in grey, the ``groups``
    ``{label: (sphere indices, colour, marker size)}`` over them, and one sphere starred
    (``marker`` = (index, label)), e.g. the plate's supports, loaded spheres and probe (Fig. 6)."""
    x = np.asarray(positions, dtype=float)
    fig, ax = plt.subplots(figsize=(7.0, 4.4), layout="constrained")
    ax.scatter(x[:, 0] * 1e3, x[:, 1] * 1e3, s=6, c="0.8", label="free")
    for label, (members, colour, size) in groups.items():
        ax.scatter(x[members, 0] * 1e3, x[members, 1] * 1e3, s=size, c=colour, label=label)
    q = x[marker[0]]
    ax.scatter([q[0] * 1e3], [q[1] * 1e3], s=80, marker="*", c="k", label=marker[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    return _save(fig, path)


def plot_history_panels(panels: Mapping[str, Mapping[str, tuple[Sequence[float], Sequence[float]]]], path,
                        ylabel: str, title: str, reference: str | None = None, logy: bool = False) -> Path:
    """One panel per entry of ``panels`` ``{panel title: {label: (time [n] s, values [n])}}``,
    stacked over a shared time axis in ms (paper Figs. 9 and 10); the ``reference`` curve is
    solid, the others dashed."""
    fig, axes = plt.subplots(len(panels), 1, figsize=(7.0, 2.0 * len(panels) + 0.6), sharex=True,
                             layout="constrained", squeeze=False)
    for ax, (name, series) in zip(axes[:, 0], panels.items()):
        for label, (t, y) in series.items():
            ax.plot(np.asarray(t) * 1e3, y, lw=1.0, label=label, ls="-" if label == reference else "--")
        ax.set_ylabel(ylabel)
        ax.set_title(name, fontsize=9)
        if logy:
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[-1, 0].set_xlabel("time [ms]")
    fig.suptitle(title)
    return _save(fig, path)
