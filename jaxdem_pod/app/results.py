"""One case of a results file in memory (:class:`CaseResult`) and in HDF5: datasets with units,
nested trees of arrays, attributes, and the case groups that `io.ResultsWriter` stores. The
layout is documented in ``docs/results-schema.md``."""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import h5py
import numpy as np

# Units of the datasets every case may have; extra arrays take theirs from CaseResult.units.
UNITS = {
    "time": "s",
    "probe/displacement": "m",
    "probe/velocity": "m/s",
    "probe/acceleration": "m/s^2",
    "kinetic_energy": "J",
    "fields": "m",
    "field_steps": "step",
    "stress": "Pa",
    "strain": "1",
    "modes": "1",
    "pod_values": "m^2",
    "dt": "s",
    "error_estimate": "%",
}
UNSPECIFIED_UNITS = "unspecified"

# CaseResult field -> dataset path inside the case group.
DATASETS = {
    "time": "time",
    "probe_displacement": "probe/displacement",
    "probe_velocity": "probe/velocity",
    "probe_acceleration": "probe/acceleration",
    "kinetic_energy": "kinetic_energy",
    "fields": "fields",
    "field_steps": "field_steps",
    "stress": "stress",
    "strain": "strain",
    "modes": "modes",
    "pod_values": "pod_values",
    "error_estimate": "error_estimate",
}
TIMING_ATTRS = ("wall_time_s", "compile_time_s")

# Below this many elements compression costs more than it saves.
COMPRESS_MIN_SIZE = 4096


@dataclasses.dataclass(frozen=True, kw_only=True)
class CaseResult:
    """Everything one case (one simulation) stores.

    Attributes:
        time: step times t_n = n dt, s, [n].
        probe_displacement, probe_velocity, probe_acceleration: the probe sphere's
            displacement (m), velocity (m/s) and acceleration (m/s^2), [n, 3].
        kinetic_energy: 0.5 sum m |v|^2 over all spheres, J, [n].
        fields: displacement of every sphere at the stored frames, m, [frames, N, 3].
        field_steps: step index of each frame, [frames].
        stress, strain: uniaxial cases only; Pa and 1, [n].
        modes: reduced cases only; POD basis, [3N, m], DOF 3 i + c is component c of sphere i.
        pod_values: POD values of the snapshot set, [k] (units m^2 unless ``units`` says else).
        dt: time step, s.
        error_estimate: reduced cases only; the a-posteriori estimate of each field frame's
            relative error, percent, [frames] (`reduced.estimate`, no full-order run needed).
        extra: further named arrays, stored under ``extra/`` (nested dicts: nested groups).
        units: units by dataset path in the case group: ``"extra/<name>"`` (``"extra/a/b"``
            when nested) for the extra arrays, which are "unspecified" otherwise, or overrides
            of the standard units (e.g. ``{"pod_values": "1"}`` for normalised values).
        attrs: free-form scalar/string attributes (e.g. ``rmse_percent``, ``n_modes``, ``kind``).
        wall_time_s: run time without compilation, s.
        compile_time_s: JIT compilation time, s.
    """

    time: Any
    probe_displacement: Any
    probe_velocity: Any
    probe_acceleration: Any
    kinetic_energy: Any
    fields: Any
    field_steps: Any
    stress: Any = None
    strain: Any = None
    modes: Any = None
    pod_values: Any = None
    dt: float | None = None
    error_estimate: Any = None
    extra: dict = dataclasses.field(default_factory=dict)
    units: dict = dataclasses.field(default_factory=dict)
    attrs: dict = dataclasses.field(default_factory=dict)
    wall_time_s: float
    compile_time_s: float

    def __post_init__(self):
        for name in DATASETS:
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, np.asarray(value))
        if self.dt is not None:
            object.__setattr__(self, "dt", float(self.dt))
        object.__setattr__(self, "wall_time_s", float(self.wall_time_s))
        object.__setattr__(self, "compile_time_s", float(self.compile_time_s))
        check_shapes(self)


def check_shapes(r: CaseResult) -> None:
    """Raise ValueError when the arrays of ``r`` do not have the schema's shapes."""
    n = r.time.shape[0] if r.time.ndim == 1 else None
    if n is None:
        raise ValueError(f"time must be 1-D, got shape {r.time.shape}")
    expected = {
        "probe_displacement": (n, 3),
        "probe_velocity": (n, 3),
        "probe_acceleration": (n, 3),
        "kinetic_energy": (n,),
    }
    for name, shape in expected.items():
        if getattr(r, name).shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {getattr(r, name).shape}")
    if r.fields.ndim != 3 or r.fields.shape[2] != 3:
        raise ValueError(f"fields must have shape [frames, N, 3], got {r.fields.shape}")
    if r.field_steps.shape != (r.fields.shape[0],):
        raise ValueError(
            f"field_steps must have shape ({r.fields.shape[0]},), got {r.field_steps.shape}"
        )
    if (r.stress is None) != (r.strain is None):
        raise ValueError("stress and strain come together")
    if r.stress is not None and (r.stress.ndim != 1 or r.stress.shape != r.strain.shape):
        raise ValueError(f"stress and strain must be 1-D of equal length, got "
                         f"{r.stress.shape} and {r.strain.shape}")
    if r.modes is not None and r.modes.ndim != 2:
        raise ValueError(f"modes must have shape [3N, m], got {r.modes.shape}")
    if r.pod_values is not None and r.pod_values.ndim != 1:
        raise ValueError(f"pod_values must be 1-D, got {r.pod_values.shape}")
    if r.error_estimate is not None and r.error_estimate.shape != (r.fields.shape[0],):
        raise ValueError(f"error_estimate must have shape ({r.fields.shape[0]},), got {r.error_estimate.shape}")


def write_dataset(group: h5py.Group, name: str, value, units: str) -> None:
    value = np.asarray(value)
    if value.dtype.kind in "US":
        raise TypeError(f"dataset {name!r}: strings belong in attrs, not datasets")
    compress = value.ndim > 0 and value.size >= COMPRESS_MIN_SIZE
    ds = group.create_dataset(name, data=value, compression="gzip" if compress else None)
    ds.attrs["units"] = units


def write_tree(group: h5py.Group, tree: Mapping, units: Mapping, prefix: str = "") -> None:
    """Write a nested dict of arrays as nested groups; units are looked up by "a/b" path."""
    for key, value in tree.items():
        if "/" in key:
            raise ValueError(f"array name {key!r} may not contain '/'; nest dicts instead")
        path = f"{prefix}{key}"
        if isinstance(value, Mapping):
            write_tree(group.create_group(key), value, units, f"{path}/")
        else:
            write_dataset(group, key, value, units.get(path, UNSPECIFIED_UNITS))


def read_tree(group: h5py.Group, prefix: str = "") -> tuple[dict, dict]:
    """Inverse of :func:`write_tree`: (nested dict of arrays, {"a/b": units})."""
    arrays, units = {}, {}
    for key, item in group.items():
        path = f"{prefix}{key}"
        if isinstance(item, h5py.Group):
            arrays[key], sub_units = read_tree(item, f"{path}/")
            units.update(sub_units)
        else:
            arrays[key] = np.asarray(item[()])
            units[path] = py(item.attrs.get("units", UNSPECIFIED_UNITS))
    return arrays, units


def py(value):
    """HDF5 attribute -> plain Python value (numpy scalars unwrapped, bytes decoded)."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def attrs_dict(obj) -> dict:
    return {key: py(value) for key, value in obj.attrs.items()}


def set_attrs(obj, attrs: Mapping) -> None:
    for key, value in attrs.items():
        if value is None:
            raise TypeError(f"attribute {key!r} is None; HDF5 has no null, leave it out")
        obj.attrs[key] = value


def is_case(item) -> bool:
    return isinstance(item, h5py.Group) and isinstance(item.get("time"), h5py.Dataset)


def case_names(f: h5py.File, reserved: tuple[str, ...] = ()) -> list[str]:
    """Names of all case groups, found by their ``time`` dataset; top-level groups named in
    ``reserved`` (the checkpoints) are not searched."""
    names = []

    def walk(group: h5py.Group, prefix: str) -> None:
        for key, item in group.items():
            if not isinstance(item, h5py.Group) or (not prefix and key in reserved):
                continue
            if is_case(item):
                names.append(prefix + key)
            else:
                walk(item, f"{prefix}{key}/")

    walk(f, "")
    return names


def write_case_group(group: h5py.Group, result: CaseResult) -> None:
    units = {**UNITS, **result.units}
    for field, path in DATASETS.items():
        value = getattr(result, field)
        if value is not None:
            write_dataset(group, path, value, units[path])
    if result.dt is not None:
        write_dataset(group, "dt", result.dt, units["dt"])
    if result.extra:
        write_tree(group.create_group("extra"), result.extra, units, "extra/")
    set_attrs(group, result.attrs)
    group.attrs["wall_time_s"] = result.wall_time_s
    group.attrs["compile_time_s"] = result.compile_time_s


def read_case_group(group: h5py.Group) -> CaseResult:
    kwargs, units = {}, {}
    for field, path in DATASETS.items():
        if path in group:
            kwargs[field] = group[path][()]
            stored = py(group[path].attrs.get("units", UNITS[path]))
            if stored != UNITS[path]:
                units[path] = stored
    if "dt" in group:
        kwargs["dt"] = float(group["dt"][()])
    extra, extra_units = read_tree(group["extra"], "extra/") if "extra" in group else ({}, {})
    attrs = attrs_dict(group)
    timing = {key: attrs.pop(key) for key in TIMING_ATTRS}
    units.update({k: v for k, v in extra_units.items() if v != UNSPECIFIED_UNITS})
    return CaseResult(**kwargs, **timing, extra=extra, units=units, attrs=attrs)


