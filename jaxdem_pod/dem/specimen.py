"""Sphere packings, sphere groups and masses.

A `Specimen` is the reference configuration of a DEM model: sphere centres x0 (m) and radii r (m).
Everything here runs once, on the host, before any simulation; it validates its input so that a
bad packing is reported by name instead of surfacing as NaN forces thousands of steps later.
"""
from __future__ import annotations

import dataclasses
import importlib.resources
from pathlib import Path

import numpy as np

# jaxdem_pod/data/<name>.csv: "beam" the YADE packing of the 0.4 m x 22.41 mm (radius) cylinder, 1987
# spheres; "plate" the plate's, 1827 spheres; "beam_200mm" the 0.2 m x 31.53 mm cylinder,
# random_dense_packing(Cylinder("y", (0, 0, 0), 0.03153, 0.2), 3.5e-3, seed=0), 2044 spheres; r = 3.5 mm.
PACKAGED_PACKINGS = ("beam", "plate", "beam_200mm")


@dataclasses.dataclass(frozen=True)
class Specimen:
    """Reference configuration: `positions` [N, 3] (m) and `radii` [N] (m), float64."""

    positions: np.ndarray
    radii: np.ndarray

    def __post_init__(self):
        x = np.asarray(self.positions, dtype=np.float64)
        r = np.asarray(self.radii, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"positions: must have shape [N, 3] (got {x.shape})")
        if r.shape != (x.shape[0],):
            raise ValueError(f"radii: must have shape [{x.shape[0]}] (got {r.shape})")
        if x.shape[0] == 0:
            raise ValueError("specimen: no spheres")
        bad = np.flatnonzero(~np.isfinite(x).all(axis=1))
        if bad.size:
            raise ValueError(f"positions: sphere {bad[0]} has a non-finite coordinate {x[bad[0]].tolist()}")
        bad = np.flatnonzero(~(np.isfinite(r) & (r > 0)))
        if bad.size:
            raise ValueError(f"radii: sphere {bad[0]} has radius {r[bad[0]]!r}; radii must be finite and > 0")
        object.__setattr__(self, "positions", x)
        object.__setattr__(self, "radii", r)

    @property
    def n_spheres(self) -> int:
        return int(self.positions.shape[0])

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box of the spheres (radii included), m."""
        r = self.radii[:, None]
        return (self.positions - r).min(axis=0), (self.positions + r).max(axis=0)


def packaged_packing_path(name: str) -> Path:
    """Path of a packing shipped with the package (one of PACKAGED_PACKINGS)."""
    if name not in PACKAGED_PACKINGS:
        raise ValueError(f"packing: unknown packaged packing {name!r}; allowed: {', '.join(PACKAGED_PACKINGS)}")
    return Path(str(importlib.resources.files("jaxdem_pod") / "data" / f"{name}.csv"))


def load_packing(source: str | Path) -> Specimen:
    """Load a packing CSV with header `x,y,z,r` (metres), or a packaged packing by name.

    Raises ValueError (FileNotFoundError for a missing file) naming the file, line and problem.
    """
    path = packaged_packing_path(str(source)) if str(source) in PACKAGED_PACKINGS else Path(source)
    if not path.is_file():
        raise FileNotFoundError(f"packing: file not found: {path}")
    lines = path.read_text().splitlines()
    if not lines or [c.strip() for c in lines[0].split(",")] != ["x", "y", "z", "r"]:
        raise ValueError(f"packing {path}: first line must be the header 'x,y,z,r'")
    rows = []
    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split(",")
        if len(fields) != 4:
            raise ValueError(f"packing {path}, line {lineno}: expected 4 comma-separated numbers, got {len(fields)}")
        try:
            rows.append([float(f) for f in fields])
        except ValueError:
            raise ValueError(f"packing {path}, line {lineno}: not a number in {line.strip()!r}") from None
    if not rows:
        raise ValueError(f"packing {path}: no spheres")
    data = np.array(rows, dtype=np.float64)
    try:
        return Specimen(positions=data[:, :3], radii=data[:, 3])
    except ValueError as err:
        raise ValueError(f"packing {path}: {err}") from None


def check_no_coincident(specimen: Specimen, min_ratio: float = 0.5) -> None:
    """Reject pairs whose centres are closer than `min_ratio` (r1 + r2).

    Such pairs are either duplicated rows or overlaps no dense packing produces; a bond made there
    would start far in compression and blow the run up.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(specimen.positions)
    pairs = tree.query_pairs(r=min_ratio * 2.0 * float(specimen.radii.max()), output_type="ndarray")
    if pairs.size:
        d = np.linalg.norm(specimen.positions[pairs[:, 1]] - specimen.positions[pairs[:, 0]], axis=1)
        bad = d < min_ratio * (specimen.radii[pairs[:, 0]] + specimen.radii[pairs[:, 1]])
        if bad.any():
            i, j = pairs[np.flatnonzero(bad)[0]]
            raise ValueError(
                f"specimen: spheres {i} and {j} are coincident or overlap by more than "
                f"{1 - min_ratio:.0%} of their radii sum (centre distance {d[bad][0]:.3e} m)"
            )


_AXES = {"x": 0, "y": 1, "z": 2}


def axis_index(axis: str | int) -> int:
    if isinstance(axis, (int, np.integer)) and 0 <= axis < 3:
        return int(axis)
    if axis in _AXES:
        return _AXES[axis]
    raise ValueError(f"axis: must be one of x, y, z (got {axis!r})")


def spheres_near_plane(specimen: Specimen, axis: str | int, value: float, within: float,
                       ranges: dict[str, tuple[float, float]] | None = None) -> np.ndarray:
    """Indices of spheres whose centre lies within `within` (m) of the plane x[axis] = value,
    optionally restricted to coordinate ranges {axis: (lo, hi)} (m). Raises on an empty group."""
    if not within > 0:
        raise ValueError(f"within: must be > 0 (got {within!r})")
    a = axis_index(axis)
    mask = np.abs(specimen.positions[:, a] - value) <= within
    for ax, (lo, hi) in (ranges or {}).items():
        c = specimen.positions[:, axis_index(ax)]
        mask &= (c >= lo) & (c <= hi)
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        raise ValueError(f"group: no sphere centre within {within} m of the plane {'xyz'[a]} = {value}"
                         + (f" in ranges {ranges}" if ranges else ""))
    return idx


def spheres_in_box(specimen: Specimen, lo, hi) -> np.ndarray:
    """Indices of spheres whose centre lies inside the box [lo, hi] (m). Raises on an empty group."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    mask = np.all((specimen.positions >= lo) & (specimen.positions <= hi), axis=1)
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        raise ValueError(f"group: no sphere centre inside the box {lo.tolist()} .. {hi.tolist()}")
    return idx


def nearest_sphere(specimen: Specimen, point) -> int:
    """Index of the sphere whose centre is nearest `point` (m).

    The point must lie inside the specimen's bounding box: a probe outside it is a typo, not a
    request for the nearest surface sphere.
    """
    p = np.asarray(point, dtype=np.float64)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise ValueError(f"probe point: must be 3 finite numbers (got {point!r})")
    lo, hi = specimen.bounds
    if np.any(p < lo) or np.any(p > hi):
        raise ValueError(f"probe point {p.tolist()} lies outside the specimen's bounding box "
                         f"{lo.tolist()} .. {hi.tolist()}")
    return int(np.argmin(np.sum((specimen.positions - p) ** 2, axis=1)))


def sphere_masses(radii, density) -> np.ndarray:
    """Masses m = rho (4/3) pi r^3 (kg) for density rho (kg/m^3)."""
    density = float(density)
    if not (np.isfinite(density) and density > 0):
        raise ValueError(f"density: must be a finite number > 0 (got {density!r})")
    return density * (4.0 / 3.0) * np.pi * np.asarray(radii, dtype=np.float64) ** 3
