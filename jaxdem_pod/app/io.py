"""Results files: one HDF5 file per run, written crash-safely, plus atomic writes for the rest.

A run writes ``DIR/<experiment>.h5`` through :class:`ResultsWriter`. While it runs, the data
live in ``DIR/<experiment>.h5.partial``; the final name appears only when the run ends
normally (``os.replace``, atomic on POSIX), so a file under the final name is always complete.
A run that raises ends as ``DIR/<experiment>.incomplete.h5`` (``complete=False`` and the error
in the root attribute ``error``); one killed outright leaves only the ``.partial`` file. Both
can be continued with ``ResultsWriter(..., resume=True)``. The layout is documented in
``docs/results-schema.md``.
"""
from __future__ import annotations

import dataclasses
import datetime
import os
import socket
import tempfile
from pathlib import Path
from typing import Any, Mapping

import h5py
import jax
import numpy as np

from .. import __version__

CHECKPOINTS = "checkpoints"
# Groups are written here first and then moved into place, so that a kill mid-write never
# leaves a half-written case or checkpoint under its real name.
_INCOMING = "_incoming"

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
}
UNSPECIFIED_UNITS = "unspecified"

# CaseResult field -> dataset path inside the case group.
_DATASETS = {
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
}
_TIMING_ATTRS = ("wall_time_s", "compile_time_s")
_RESERVED = (CHECKPOINTS, _INCOMING)

# Below this many elements compression costs more than it saves.
_COMPRESS_MIN_SIZE = 4096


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
    extra: dict = dataclasses.field(default_factory=dict)
    units: dict = dataclasses.field(default_factory=dict)
    attrs: dict = dataclasses.field(default_factory=dict)
    wall_time_s: float
    compile_time_s: float

    def __post_init__(self):
        for name in _DATASETS:
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, np.asarray(value))
        if self.dt is not None:
            object.__setattr__(self, "dt", float(self.dt))
        object.__setattr__(self, "wall_time_s", float(self.wall_time_s))
        object.__setattr__(self, "compile_time_s", float(self.compile_time_s))
        _check_shapes(self)


def _check_shapes(r: CaseResult) -> None:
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


# --------------------------------------------------------------------------- atomic files

def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
    return path


def atomic_write_text(path, text: str, encoding: str = "utf-8") -> Path:
    """Text version of :func:`atomic_write_bytes`."""
    return atomic_write_bytes(path, text.encode(encoding))


def _fsync(path: Path) -> None:
    # h5py's flush hands data to the OS only; sync before the rename makes it durable.
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- low-level HDF5

def _now() -> str:
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


def _write_dataset(group: h5py.Group, name: str, value, units: str) -> None:
    value = np.asarray(value)
    if value.dtype.kind in "US":
        raise TypeError(f"dataset {name!r}: strings belong in attrs, not datasets")
    compress = value.ndim > 0 and value.size >= _COMPRESS_MIN_SIZE
    ds = group.create_dataset(name, data=value, compression="gzip" if compress else None)
    ds.attrs["units"] = units


def _write_tree(group: h5py.Group, tree: Mapping, units: Mapping, prefix: str = "") -> None:
    """Write a nested dict of arrays as nested groups; units are looked up by "a/b" path."""
    for key, value in tree.items():
        if "/" in key:
            raise ValueError(f"array name {key!r} may not contain '/'; nest dicts instead")
        path = f"{prefix}{key}"
        if isinstance(value, Mapping):
            _write_tree(group.create_group(key), value, units, f"{path}/")
        else:
            _write_dataset(group, key, value, units.get(path, UNSPECIFIED_UNITS))


def _read_tree(group: h5py.Group, prefix: str = "") -> tuple[dict, dict]:
    """Inverse of :func:`_write_tree`: (nested dict of arrays, {"a/b": units})."""
    arrays, units = {}, {}
    for key, item in group.items():
        path = f"{prefix}{key}"
        if isinstance(item, h5py.Group):
            arrays[key], sub_units = _read_tree(item, f"{path}/")
            units.update(sub_units)
        else:
            arrays[key] = np.asarray(item[()])
            units[path] = _py(item.attrs.get("units", UNSPECIFIED_UNITS))
    return arrays, units


def _py(value):
    """HDF5 attribute -> plain Python value (numpy scalars unwrapped, bytes decoded)."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _attrs_dict(obj) -> dict:
    return {key: _py(value) for key, value in obj.attrs.items()}


def _set_attrs(obj, attrs: Mapping) -> None:
    for key, value in attrs.items():
        if value is None:
            raise TypeError(f"attribute {key!r} is None; HDF5 has no null, leave it out")
        obj.attrs[key] = value


def _is_case(item) -> bool:
    return isinstance(item, h5py.Group) and isinstance(item.get("time"), h5py.Dataset)


def _case_names(f: h5py.File) -> list[str]:
    """Names of all case groups, found by their ``time`` dataset (checkpoints excluded)."""
    names = []

    def walk(group: h5py.Group, prefix: str) -> None:
        for key, item in group.items():
            if not isinstance(item, h5py.Group) or (not prefix and key in _RESERVED):
                continue
            if _is_case(item):
                names.append(prefix + key)
            else:
                walk(item, f"{prefix}{key}/")

    walk(f, "")
    return names


def _write_case_group(group: h5py.Group, result: CaseResult) -> None:
    units = {**UNITS, **result.units}
    for field, path in _DATASETS.items():
        value = getattr(result, field)
        if value is not None:
            _write_dataset(group, path, value, units[path])
    if result.dt is not None:
        _write_dataset(group, "dt", result.dt, units["dt"])
    if result.extra:
        _write_tree(group.create_group("extra"), result.extra, units, "extra/")
    _set_attrs(group, result.attrs)
    group.attrs["wall_time_s"] = result.wall_time_s
    group.attrs["compile_time_s"] = result.compile_time_s


def _read_case_group(group: h5py.Group) -> CaseResult:
    kwargs, units = {}, {}
    for field, path in _DATASETS.items():
        if path in group:
            kwargs[field] = group[path][()]
            stored = _py(group[path].attrs.get("units", UNITS[path]))
            if stored != UNITS[path]:
                units[path] = stored
    if "dt" in group:
        kwargs["dt"] = float(group["dt"][()])
    extra, extra_units = _read_tree(group["extra"], "extra/") if "extra" in group else ({}, {})
    attrs = _attrs_dict(group)
    timing = {key: attrs.pop(key) for key in _TIMING_ATTRS}
    units.update({k: v for k, v in extra_units.items() if v != UNSPECIFIED_UNITS})
    return CaseResult(**kwargs, **timing, extra=extra, units=units, attrs=attrs)


# --------------------------------------------------------------------------- writer

def partial_path(final: Path) -> Path:
    """Where a run writes until it ends: ``<final>.partial``."""
    return final.with_name(final.name + ".partial")


def incomplete_path(final: Path) -> Path:
    """Where a run that failed leaves its data: ``<stem>.incomplete.h5``."""
    return final.with_name(final.stem + ".incomplete.h5")


class ResultsWriter:
    """Crash-safe writer of one run's results file (see the module docstring).

    Args:
        path: final file name, conventionally ``DIR/<experiment>.h5``.
        config_text: the run's configuration as TOML text (root attribute ``config``).
        experiment: experiment name (root attribute ``experiment``).
        resume: continue an earlier run of the same config instead of starting afresh. The
            data are taken from, in this order, ``<final>.partial``, ``<stem>.incomplete.h5``
            or the finished ``<final>`` itself (so a resume never recomputes a stored case);
            with none of them it starts afresh. A stored config or experiment that differs
            from the given one raises ValueError and leaves all files as they were.

    The file opens on construction; use it as a context manager, or call :meth:`finish` /
    :meth:`abort` yourself. Without ``resume`` an existing ``<final>`` is left in place until
    this run finishes and replaces it.
    """

    def __init__(self, path, config_text: str, experiment: str, *, resume: bool = False):
        self.path = Path(path)
        self.partial = partial_path(self.path)
        self.incomplete = incomplete_path(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        source = self._resume_source(config_text, experiment) if resume else None
        if source is None:
            self.file = h5py.File(self.partial, "w")
            _set_attrs(self.file, {
                "config": config_text,
                "package_version": __version__,
                "jax_version": jax.__version__,
                "start_time": _now(),
                "host": socket.gethostname(),
                "experiment": experiment,
            })
        else:
            if source != self.partial:
                os.replace(source, self.partial)
            self.file = h5py.File(self.partial, "a")
            if _INCOMING in self.file:  # left by a kill mid-write
                del self.file[_INCOMING]
            self.file.attrs.pop("error", None)
            self.file.attrs["resume_time"] = _now()
        self.file.attrs["complete"] = False
        self.file.flush()

    def _resume_source(self, config_text: str, experiment: str) -> Path | None:
        for candidate in (self.partial, self.incomplete, self.path):
            if candidate.exists():
                with h5py.File(candidate, "r") as f:
                    stored = _attrs_dict(f)
                if stored.get("config") != config_text:
                    raise ValueError(f"cannot resume {candidate}: its config differs from this run's")
                if stored.get("experiment") != experiment:
                    raise ValueError(f"cannot resume {candidate}: it holds experiment "
                                     f"{stored.get('experiment')!r}, not {experiment!r}")
                return candidate
        return None

    # -- cases

    def has_case(self, name: str) -> bool:
        """Whether case ``name`` is stored (and so need not be run again)."""
        return name in self.file and _is_case(self.file[name])

    def case_names(self) -> list[str]:
        """Names of the stored cases."""
        return _case_names(self.file)

    def write_case(self, name: str, result: CaseResult) -> None:
        """Store ``result`` as case ``name`` (replacing a stored one) and flush to disk.

        ``name`` may contain '/' (``kfold/fold0/rho4000``): nested groups. A case may not sit
        inside another case, nor replace a group that holds cases.
        """
        self._check_case_name(name)
        _write_case_group(self._incoming(), result)
        self._move_into_place(name)

    def _incoming(self) -> h5py.Group:
        if _INCOMING in self.file:
            del self.file[_INCOMING]
        return self.file.create_group(_INCOMING)

    def _move_into_place(self, name: str) -> None:
        """Replace group ``name`` by the staged one and flush."""
        if name in self.file:
            del self.file[name]
        parent = name.rpartition("/")[0]
        if parent:
            self.file.require_group(parent)
        self.file.move(_INCOMING, name)
        self.file.flush()

    def _check_case_name(self, name: str) -> None:
        parts = name.split("/")
        if not name or "" in parts:
            raise ValueError(f"bad case name {name!r}")
        if parts[0] in _RESERVED:
            raise ValueError(f"case names may not start with {parts[0]!r}")
        for i in range(1, len(parts)):
            parent = "/".join(parts[:i])
            if parent in self.file and self.has_case(parent):
                raise ValueError(f"case {name!r} would sit inside case {parent!r}")
        if name in self.file and not self.has_case(name):
            raise ValueError(f"{name!r} is a group of cases, not a case")

    def read_case(self, name: str) -> CaseResult:
        """Read a stored case back (e.g. on resume, to reuse a finished case's output)."""
        if not self.has_case(name):
            raise KeyError(f"no case {name!r} in {self.partial}")
        return _read_case_group(self.file[name])

    def set_attr(self, key: str, value, case: str | None = None) -> None:
        """Set a root attribute, or one of case ``case``, and flush."""
        target = self.file if case is None else self.file[case]
        _set_attrs(target, {key: value})
        self.file.flush()

    # -- ending

    def finish(self) -> Path:
        """Mark the run complete and move it to the final name; returns that path."""
        self.file.attrs["complete"] = True
        self.file.close()
        _fsync(self.partial)
        os.replace(self.partial, self.path)
        # A leftover failed attempt would contradict the finished file.
        if self.incomplete.exists():
            os.unlink(self.incomplete)
        return self.path

    def abort(self, message: str = "aborted") -> Path:
        """Keep the data as ``<stem>.incomplete.h5`` with ``complete=False`` and ``error``."""
        self.file.attrs["complete"] = False
        self.file.attrs["error"] = message
        self.file.close()
        _fsync(self.partial)
        os.replace(self.partial, self.incomplete)
        return self.incomplete

    @property
    def closed(self) -> bool:
        return not self.file.id.valid

    def __enter__(self) -> "ResultsWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self.closed:
            return False
        if exc_type is None:
            self.finish()
        else:
            self.abort(f"{exc_type.__name__}: {exc}")
        return False


# --------------------------------------------------------------------------- checkpoints

def save_checkpoint(writer: ResultsWriter, name: str, arrays: Mapping, attrs: Mapping) -> None:
    """Store resume state under ``checkpoints/<name>``, replacing the previous one, and flush.

    ``arrays`` is a nested dict of arrays (nested dicts give nested groups); ``attrs`` holds
    scalars and strings (e.g. the step reached).
    """
    group = writer._incoming()
    _write_tree(group, arrays, {})
    _set_attrs(group, attrs)
    writer._move_into_place(f"{CHECKPOINTS}/{name}")


def load_checkpoint(source, name: str) -> tuple[dict, dict] | None:
    """(arrays, attrs) of checkpoint ``name`` from a writer or a file path; None if absent."""
    if isinstance(source, ResultsWriter):
        return _load_checkpoint(source.file, name)
    if not Path(source).exists():
        return None
    with h5py.File(source, "r") as f:
        return _load_checkpoint(f, name)


def _load_checkpoint(f: h5py.File, name: str) -> tuple[dict, dict] | None:
    key = f"{CHECKPOINTS}/{name}"
    if key not in f:
        return None
    arrays, _ = _read_tree(f[key])
    return arrays, _attrs_dict(f[key])


def delete_checkpoint(writer: ResultsWriter, name: str) -> None:
    """Drop checkpoint ``name`` (e.g. once its case is written); no-op if absent."""
    key = f"{CHECKPOINTS}/{name}"
    if key in writer.file:
        del writer.file[key]
        writer.file.flush()


# --------------------------------------------------------------------------- reading

def read_results(path) -> dict:
    """Whole results file: ``{"attrs": root attributes, "cases": {name: CaseResult}}``."""
    with h5py.File(path, "r") as f:
        return {
            "attrs": _attrs_dict(f),
            "cases": {name: _read_case_group(f[name]) for name in _case_names(f)},
        }


def describe(path, config_lines: int = 8) -> str:
    """Human-readable listing of a results file (``jaxdem-pod info FILE.h5``)."""
    lines = [f"file: {path}"]
    with h5py.File(path, "r") as f:
        attrs = _attrs_dict(f)
        config = str(attrs.pop("config", "")).splitlines()
        for key in sorted(attrs):
            lines.append(f"{key}: {attrs[key]}")
        lines.append(f"config ({len(config)} lines, first {min(config_lines, len(config))}):")
        lines.extend(f"  | {line}" for line in config[:config_lines])
        names = _case_names(f)
        lines.append(f"cases: {len(names)}")
        for name in names:
            lines.extend(_describe_case(name, f[name]))
        if "calibration" in f and "calibration" not in names:
            # `jaxdem-pod calibrate` results: fitted values, loss history, summary attributes.
            lines.append("calibration:")
            lines.extend(_describe_case("calibration", f["calibration"])[1:])
        if CHECKPOINTS in f:
            lines.append(f"checkpoints: {', '.join(f[CHECKPOINTS].keys())}")
    return "\n".join(lines)


def _describe_case(name: str, group: h5py.Group) -> list[str]:
    lines = [f"  {name}"]
    datasets = []
    group.visititems(lambda key, item: datasets.append((key, item))
                     if isinstance(item, h5py.Dataset) else None)
    width = max(len(key) for key, _ in datasets)
    for key, ds in datasets:
        units = _py(ds.attrs.get("units", UNSPECIFIED_UNITS))
        lines.append(f"    {key:<{width}}  {str(ds.shape):<16} {ds.dtype}  [{units}]")
    attrs = _attrs_dict(group)
    lines.append("    attrs: " + ", ".join(f"{k}={_short(v)}" for k, v in sorted(attrs.items())))
    return lines


def _short(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
