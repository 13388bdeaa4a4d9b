"""The case lifecycle of the experiment runner (`app.experiments.Context`): stored cases are read,
missing ones computed when wanted or needed by another case and written when wanted; with --vtk
every written case becomes a ParaView series. No simulation runs here."""
from pathlib import Path

import numpy as np
import pytest

from jaxdem_pod.app import io
from jaxdem_pod.app.config import load_config
from jaxdem_pod.app.experiments import Context

ROOT = Path(__file__).resolve().parents[1]
CASES = ["a", "b", "g/x", "g/y"]
N_BEAM = 1987


def _result(value: float, frames: int = 2) -> io.CaseResult:
    n = 3
    return io.CaseResult(time=np.arange(n) * 1e-6, probe_displacement=np.full((n, 3), value),
                         probe_velocity=np.zeros((n, 3)), probe_acceleration=np.zeros((n, 3)),
                         kinetic_energy=np.zeros(n), fields=np.full((frames, N_BEAM, 3), value),
                         field_steps=np.arange(frames), attrs={"value": value}, wall_time_s=1.0, compile_time_s=0.0)


def _context(out, only=None, resume=False, vtk=False) -> Context:
    return Context(load_config(ROOT / "experiments" / "beam_vibration.toml"), out, only, CASES, vtk=vtk,
                   resume=resume, progress=False)


def _never():
    pytest.fail("computed a case that is stored or not asked for")


def test_a_wanted_case_is_computed_written_and_then_read(tmp_path):
    ctx = _context(tmp_path)
    calls = []
    res = ctx.case("a", lambda: calls.append(1) or _result(1.0))
    assert calls == [1] and ctx.done("a") and res.attrs["value"] == 1.0
    again = ctx.case("a", _never)
    assert again.attrs["value"] == 1.0 and np.array_equal(again.fields, res.fields)
    ctx.finish()


def test_unwanted_cases_run_only_when_needed_and_are_not_written(tmp_path):
    ctx = _context(tmp_path, only=("b",))
    assert ctx.case("a", _never) is None
    res = ctx.case("a", lambda: _result(2.0), needed=True)
    assert res.attrs["value"] == 2.0 and not ctx.done("a")
    assert ctx.pending("b") and not ctx.pending("a")
    ctx.finish()


def test_a_batch_writes_only_its_wanted_cases_and_is_read_once_all_are_stored(tmp_path):
    ctx = _context(tmp_path, only=("g/x",))
    assert ctx.cases(["a", "b"], _never) == {}
    out = ctx.cases(["g/x", "g/y"], lambda: [_result(3.0), _result(4.0)])
    assert [r.attrs["value"] for r in out.values()] == [3.0, 4.0]
    assert ctx.done("g/x") and not ctx.done("g/y")
    ctx.finish()
    ctx = _context(tmp_path, resume=True)   # all cases wanted: the batch reruns, only g/y is new
    out = ctx.cases(["g/x", "g/y"], lambda: [_result(5.0), _result(6.0)])
    assert ctx.read("g/x").attrs["value"] == 3.0 and ctx.read("g/y").attrs["value"] == 6.0
    assert [r.attrs["value"] for r in ctx.cases(["g/x", "g/y"], _never).values()] == [3.0, 6.0]
    ctx.finish()


def test_vtk_series_of_every_written_case(tmp_path):
    ctx = _context(tmp_path, vtk=True)
    ctx.case("g/x", lambda: _result(1e-3, frames=3))
    ctx.case("b", lambda: _result(0.0), needed=True)
    ctx.finish()
    pvd = tmp_path / "vtk" / "beam_vibration_g_x" / "g_x.pvd"
    assert pvd.read_text().count("<DataSet ") == 3
    assert len(list((tmp_path / "vtk").iterdir())) == 2
