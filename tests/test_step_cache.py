"""A structure's compiled step is found again from its record (``solvers.step_cache``):

* a process that finds the record runs the step without building it (no collocation, no
  solver check, no generated source) and computes the same numbers, bit for bit, as the
  process that compiled it;
* the record follows the structure (another girder mode, another amplifier: another record;
  another seed or speed: the same), the model's source and the compiler;
* a record whose library is gone, that is unreadable or that does not fit is ignored and the
  step is built and compiled as without it; with compilation off no record is read;
* a linear solver chosen after the record was loaded is compiled, not the record's.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import SHORT
from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import loads
from maglev_ctrl.solvers import codegen, newmark, step_cache
from maglev_ctrl.solvers.newmark import NewmarkIntegrator, newmark_for
from maglev_ctrl.solvers.simulate import simulate

CHANNELS = ("gap", "flux", "body_accel_at_magnet", "midspan_acceleration")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh compile cache, and this process as if it had built no step yet."""
    monkeypatch.setenv("MAGLEV_CTRL_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(codegen, "_loaded", {})
    monkeypatch.setattr(newmark, "_shared", {})
    return tmp_path / "cache"


def _new_process(monkeypatch):
    """Forget the steps this process built (what a newly started worker has)."""
    monkeypatch.setattr(codegen, "_loaded", {})
    monkeypatch.setattr(newmark, "_shared", {})


def _forbid_building(monkeypatch):
    def built(*args, **kwargs):
        raise AssertionError("the step was built although its record is there")

    monkeypatch.setattr(NewmarkIntegrator, "_collocation", built)
    monkeypatch.setattr(NewmarkIntegrator, "elimination_growth", built)
    monkeypatch.setattr(codegen, "compiled_library", built)


def _run(p):
    ds = simulate(Model(p), 350.0, aero=True).dataset
    return {name: ds[name].values for name in CHANNELS}


def test_a_recorded_step_runs_without_being_built_and_computes_the_same(cache, monkeypatch):
    p = loads(SHORT)
    first = _run(p)
    libs = list(cache.glob("newmark_step_*.so"))
    assert len(libs) == 1 and step_cache.record_path(p).is_file()
    built = newmark_for(Model(p))
    assert built._record is None
    _new_process(monkeypatch)
    _forbid_building(monkeypatch)
    nw = newmark_for(Model(p.replace(**{"irregularity.seed": 5})))   # a run input: same step
    assert nw._record is not None and nw.linear_solver == built.linear_solver == "lu"
    assert nw.step_fast.class_name() == "External"
    again = _run(p)
    for name in CHANNELS:
        np.testing.assert_array_equal(again[name], first[name])
    np.testing.assert_array_equal(nw.run_constants(Model(p).run_inputs(350.0).vector()),
                                  built.run_constants(Model(p).run_inputs(350.0).vector()))


def test_the_record_follows_structure_source_and_compiler(cache, monkeypatch):
    p = loads(SHORT)
    key = step_cache.record_path(p)
    assert step_cache.record_path(p.replace(**{"irregularity.seed": 9,
                                                "simulation.speed_kmh": 120.0})) == key
    assert step_cache.record_path(p.replace(**{"guideway.modes_per_span": 4})) != key
    assert step_cache.record_path(p.replace(**{"magnet.voltage_limit_V": 440.0})) != key
    monkeypatch.setattr(step_cache, "source_hash", lambda: "another version of the model")
    assert step_cache.record_path(p) != key
    monkeypatch.undo()
    monkeypatch.setenv("MAGLEV_CTRL_CACHE", str(cache))
    monkeypatch.setattr(codegen, "compiler", lambda: "clang")
    assert step_cache.record_path(p) != key


@pytest.mark.parametrize("damage", ["library gone", "not json", "wrong sizes"])
def test_a_damaged_record_is_ignored(cache, monkeypatch, damage):
    p = loads(SHORT)
    newmark_for(Model(p)).step_fast
    rec = step_cache.record_path(p)
    if damage == "library gone":
        for lib in cache.glob("newmark_step_*.so"):
            lib.unlink()
    elif damage == "not json":
        rec.write_text("{half a record")
    else:                                        # another structure's record under this name
        q = p.replace(**{"guideway.modes_per_span": 4})
        newmark_for(Model(q)).step_fast
        rec.write_text(step_cache.record_path(q).read_text())
    _new_process(monkeypatch)
    nw = newmark_for(Model(p))
    assert nw._record is None
    assert nw.step_fast.class_name() == "External"          # built and compiled again
    assert step_cache.load(p) is not None                     # and recorded again


def test_no_record_without_compilation(cache, monkeypatch):
    p = loads(SHORT)
    newmark_for(Model(p)).step_fast
    assert step_cache.load(p) is not None
    monkeypatch.setenv("MAGLEV_CTRL_COMPILE", "0")
    _new_process(monkeypatch)
    nw = newmark_for(Model(p))
    assert nw._record is None and step_cache.load(p) is None
    assert nw.step_fast.class_name() != "External"


def test_another_linear_solver_is_compiled_not_the_records(cache, monkeypatch):
    p = loads(SHORT)
    recorded = newmark_for(Model(p)).step_fast
    _new_process(monkeypatch)
    nw = newmark_for(Model(p))
    assert nw._record is not None
    nw.linear_solver = "qr"
    step = nw.step_fast
    assert step.class_name() == "External" and step is not recorded
    assert len(list(cache.glob("newmark_step_*.so"))) == 2         # the QR step's own library
    assert step_cache.load(p).linear_solver == "lu"                 # the record is for_model's


def test_a_solver_chosen_by_hand_leaves_no_record(cache):
    p = loads(SHORT)
    nw = newmark_for(Model(p))
    nw.linear_solver = "qr"
    assert nw.step_fast.class_name() == "External"
    assert step_cache.load(p) is None
