"""Regions a packing fills (boxes and cylinders, m), their depth function and packing fraction,
and the CSV format of packings (x, y, z, r in m)."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

AXES = ("x", "y", "z")
SPHERE_VOLUME = 4.0 / 3.0 * math.pi  # of a unit sphere


@dataclasses.dataclass(frozen=True)
class Box:
    """Axis-aligned box from corner `lo` to corner `hi` (m)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def __post_init__(self):
        lo, hi = _vector3(self.lo, "lo"), _vector3(self.hi, "hi")
        if not np.all(hi > lo):
            raise ValueError(f"hi: must exceed lo on every axis of a Box (got lo={lo.tolist()}, hi={hi.tolist()})")
        object.__setattr__(self, "lo", tuple(lo.tolist()))
        object.__setattr__(self, "hi", tuple(hi.tolist()))

    @property
    def volume(self) -> float:
        """Volume (m^3)."""
        return float(np.prod(np.subtract(self.hi, self.lo)))

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding box corners (m)."""
        return np.array(self.lo), np.array(self.hi)

    @property
    def thickness(self) -> float:
        """Smallest extent (m): a sphere of diameter above this cannot fit."""
        return float(np.min(np.subtract(self.hi, self.lo)))


@dataclasses.dataclass(frozen=True)
class Cylinder:
    """Circular cylinder along `axis` ('x', 'y' or 'z') of `radius` and `length` (m), centred on `center`."""

    axis: str
    center: tuple[float, float, float]
    radius: float
    length: float

    def __post_init__(self):
        if self.axis not in AXES:
            raise ValueError(f"axis: a Cylinder's axis must be one of {AXES} (got {self.axis!r})")
        center = _vector3(self.center, "center")
        for name in ("radius", "length"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: a Cylinder's {name} must be finite and > 0 (got {getattr(self, name)!r})")
            object.__setattr__(self, name, value)
        object.__setattr__(self, "center", tuple(center.tolist()))

    @property
    def axis_index(self) -> int:
        return AXES.index(self.axis)

    @property
    def volume(self) -> float:
        """Volume (m^3)."""
        return math.pi * self.radius**2 * self.length

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding box corners (m)."""
        half = np.full(3, self.radius)
        half[self.axis_index] = self.length / 2
        return np.array(self.center) - half, np.array(self.center) + half

    @property
    def thickness(self) -> float:
        """Smallest extent (m): a sphere of diameter above this cannot fit."""
        return min(2 * self.radius, self.length)


Region = Box | Cylinder


def _vector3(value, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: must be three finite numbers, m (got {value!r})")
    return v


def depth(centres: np.ndarray, region: Region) -> np.ndarray:
    """Distance (m) from each centre [N, 3] to the region's surface; negative outside.

    A sphere of radius r lies wholly inside the region exactly when its depth is >= r.
    """
    x = np.asarray(centres, dtype=np.float64)
    if isinstance(region, Box):
        return np.minimum(x - np.array(region.lo), np.array(region.hi) - x).min(axis=1)
    rel = x - np.array(region.center)
    a = region.axis_index
    radial = np.sqrt(np.sum(np.delete(rel, a, axis=1) ** 2, axis=1))
    return np.minimum(region.radius - radial, region.length / 2 - np.abs(rel[:, a]))


def packing_fraction(spheres: np.ndarray, region: Region) -> float:
    """Total sphere volume divided by the region's volume (spheres [N, 4] of x, y, z, r in m)."""
    r = np.asarray(spheres, dtype=np.float64)[:, 3]
    return float(SPHERE_VOLUME * np.sum(r**3) / region.volume)


def write_packing_csv(path, spheres: np.ndarray) -> None:
    """Write spheres [N, 4] (x, y, z, r in m) as CSV with header `x,y,z,r`, the packaged packings' format."""
    s = np.asarray(spheres, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != 4:
        raise ValueError(f"spheres: must have shape [N, 4] (got {s.shape})")
    # repr-precision floats so that reading the file back gives the same packing bit for bit.
    with Path(path).open("w") as f:
        f.write("x,y,z,r\n")
        for row in s:
            f.write(",".join(repr(float(v)) for v in row) + "\n")
