"""The paper study's model variants and their steps compiled ahead in a forked child
(``maglev_ctrl.studies.prebuild``):

* the variants are the structures the study runs: its own, one more girder mode, the check
  amplifier (none when it is no tighter), the sensitivity's four tables; each a different
  Newmark step (structural key);
* the child compiles each step into the compile cache (a fresh one here), where this process
  then finds it without running the compiler; the cached step is the one this process
  would compile (the same key);
* a structure compiled leaves a marker, and a study whose structures all have one starts no
  child; a marker changes with the structure and with its coefficient table's contents;
* with compilation off no child is started.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import SHORT
from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import loads
from maglev_ctrl.solvers import codegen
from maglev_ctrl.physics.structure import structural_key
from maglev_ctrl.solvers.newmark import newmark_for
from maglev_ctrl.studies.paper_sensitivity import VARIANTS
from maglev_ctrl.studies.prebuild import (
    actuator_variant,
    _marker,
    compile_ahead,
    modal_variant,
    study_variants,
)


def test_the_variants_are_the_study_structures(tmp_path):
    p = loads(SHORT)
    assert modal_variant(p).guideway.modes_per_span == p.guideway.modes_per_span + 1
    assert math.isinf(p.magnet.voltage_limit_V)
    assert actuator_variant(p).magnet.voltage_limit_V == p.verdict.check_voltage_limit_V
    assert actuator_variant(actuator_variant(p)) is None          # no tighter: no check
    found = study_variants(p, tmp_path)
    assert len(found) == 3 + len(VARIANTS)
    assert len({structural_key(v) for v in found}) == len(found)
    for key, (folder, _) in VARIANTS.items():        # the tables, where the sensitivity reads
        tables = list((tmp_path / "sensitivity" / folder).glob("aero_table_*.csv"))
        assert len(tables) == (key != "x2")               # x2: the same table, scaled


#: compile_ahead in a fresh interpreter: a test process may hold threads (a Dask test's
#: offload thread) that make forking unsafe, and then no child starts (as in a study)
AHEAD = """
import sys
sys.path.insert(0, {tests!r})
from conftest import SHORT
from maglev_ctrl.physics.parameters import loads
from maglev_ctrl.studies.prebuild import compile_ahead, modal_variant
p = loads(SHORT)
running = compile_ahead([p, modal_variant(p)])
assert running is not None, "no child"
running.child.join(timeout=300)
print(running.child.exitcode)
running.cancel()
"""


def test_compile_ahead_fills_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("MAGLEV_CTRL_CACHE", str(tmp_path / "cache"))
    p = loads(SHORT)
    variants = [p, modal_variant(p)]
    script = AHEAD.format(tests=str(Path(__file__).parent))
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["0"]                      # the child's exit code
    libs = sorted((tmp_path / "cache").glob("newmark_step_*.so"))
    assert len(libs) == 2

    def no_compiler(*args, **kwargs):
        raise AssertionError(f"the compiler ran: {args}")

    monkeypatch.setattr(codegen, "_loaded", {})                   # nothing loaded here yet
    monkeypatch.setattr(codegen.subprocess, "run", no_compiler)
    for v in variants:
        step = codegen.compiled(newmark_for(Model(v)).step_core)
        assert step.name() == "newmark_step" and step.class_name() == "External"
    assert all(_marker(v).exists() for v in variants)
    assert compile_ahead(variants) is None                    # all compiled: no child


def test_the_marker_follows_the_structure_and_the_table(tmp_path, monkeypatch):
    monkeypatch.setenv("MAGLEV_CTRL_CACHE", str(tmp_path / "cache"))
    p = loads(SHORT)
    assert _marker(p) == _marker(p.replace(**{"irregularity.seed": 7}))   # a run input
    assert _marker(p) != _marker(modal_variant(p))
    table = tmp_path / "table.csv"
    table.write_text("alpha_deg,C_y,C_M\n-10,0.1,0.01\n10,0.2,0.02\n")
    with_table = p.replace(**{"aero.table": str(table)})
    before = _marker(with_table)
    assert before != _marker(p)
    table.write_text("alpha_deg,C_y,C_M\n-10,0.1,0.01\n10,0.3,0.02\n")
    assert _marker(with_table) != before                      # same path, other contents


def test_no_child_without_compilation(tmp_path, monkeypatch):
    monkeypatch.setenv("MAGLEV_CTRL_COMPILE", "0")
    assert compile_ahead([loads(SHORT)]) is None


if __name__ == "__main__":
    raise SystemExit(pytest.main([__file__, "-q"]))
