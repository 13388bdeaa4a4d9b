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

import datetime
import os
import socket
import tempfile
from pathlib import Path
from typing import Mapping

import h5py
import jax

from .. import __version__
from .results import (UNSPECIFIED_UNITS, CaseResult, attrs_dict, case_names, is_case, py, read_case_group, read_tree,
                      set_attrs, write_case_group, write_tree)

CHECKPOINTS = "checkpoints"
# Groups are written here first and then moved into place, so that a kill mid-write never
# leaves a half-written case or checkpoint under its real name.
_INCOMING = "_incoming"

_RESERVED = (CHECKPOINTS, _INCOMING)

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


def _now() -> str:
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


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
            set_attrs(self.file, {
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
                    stored = attrs_dict(f)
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
        return name in self.file and is_case(self.file[name])

    def case_names(self) -> list[str]:
        """Names of the stored cases."""
        return case_names(self.file, _RESERVED)

    def write_case(self, name: str, result: CaseResult) -> None:
        """Store ``result`` as case ``name`` (replacing a stored one) and flush to disk.

        ``name`` may contain '/' (``kfold/fold0/rho4000``): nested groups. A case may not sit
        inside another case, nor replace a group that holds cases.
        """
        self._check_case_name(name)
        write_case_group(self._incoming(), result)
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
        return read_case_group(self.file[name])

    def write_group(self, name: str, arrays: Mapping, attrs: Mapping, units: Mapping) -> None:
        """Store a group of results that is not a case (e.g. a calibration's fitted values and
        loss history): ``arrays`` a nested dict of arrays with ``units`` by "a/b" path,
        ``attrs`` its attributes; replaces a stored one and flushes, as :meth:`write_case`."""
        if name.split("/")[0] in _RESERVED:
            raise ValueError(f"group names may not start with {name.split('/')[0]!r}")
        group = self._incoming()
        write_tree(group, arrays, units)
        set_attrs(group, attrs)
        self._move_into_place(name)

    def read_group(self, name: str) -> tuple[dict, dict] | None:
        """(arrays, attributes) of a group stored by :meth:`write_group`; None if absent."""
        if name not in self.file:
            return None
        arrays, _ = read_tree(self.file[name])
        return arrays, attrs_dict(self.file[name])

    def set_attr(self, key: str, value, case: str | None = None) -> None:
        """Set a root attribute, or one of case ``case``, and flush."""
        target = self.file if case is None else self.file[case]
        set_attrs(target, {key: value})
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
    write_tree(group, arrays, {})
    set_attrs(group, attrs)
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
    arrays, _ = read_tree(f[key])
    return arrays, attrs_dict(f[key])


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
            "attrs": attrs_dict(f),
            "cases": {name: read_case_group(f[name]) for name in case_names(f, _RESERVED)},
        }


def describe(path, config_lines: int = 8) -> str:
    """Human-readable listing of a results file (``jaxdem-pod info FILE.h5``)."""
    lines = [f"file: {path}"]
    with h5py.File(path, "r") as f:
        attrs = attrs_dict(f)
        config = str(attrs.pop("config", "")).splitlines()
        for key in sorted(attrs):
            lines.append(f"{key}: {attrs[key]}")
        lines.append(f"config ({len(config)} lines, first {min(config_lines, len(config))}):")
        lines.extend(f"  | {line}" for line in config[:config_lines])
        names = case_names(f, _RESERVED)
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
        units = py(ds.attrs.get("units", UNSPECIFIED_UNITS))
        lines.append(f"    {key:<{width}}  {str(ds.shape):<16} {ds.dtype}  [{units}]")
    attrs = attrs_dict(group)
    lines.append("    attrs: " + ", ".join(f"{k}={_short(v)}" for k, v in sorted(attrs.items())))
    return lines


def _short(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
