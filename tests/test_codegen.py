"""Compiled CasADi Functions compute exactly what the virtual machine computes."""

import numpy as np

from maglev_ctrl.solvers import codegen, newmark
from maglev_ctrl.solvers.simulate import simulate
from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import paper


def test_compiled_step_equals_virtual_machine(monkeypatch, tmp_path):
    """A run with the gcc-compiled step equals the CasADi VM run to round-off."""
    monkeypatch.setenv("MAGLEV_CTRL_CACHE", str(tmp_path))
    codegen._loaded.clear()              # steps built by earlier tests in this process
    newmark._shared.clear()
    pr = paper().replace(**{"guideway.n_spans": 2, "controller.gap_gain": 1.5e4 + 1.0})
    fast = simulate(Model(pr), 350.0, aero=True).dataset
    assert list(tmp_path.glob("newmark_step_*.so")), "nothing was compiled"
    monkeypatch.setenv("MAGLEV_CTRL_COMPILE", "0")
    codegen._loaded.clear()
    newmark._shared.clear()
    slow = simulate(Model(pr), 350.0, aero=True).dataset
    for name in ("gap", "flux", "body_accel_at_magnet", "midspan_acceleration"):
        np.testing.assert_allclose(fast[name].values, slow[name].values, rtol=1e-11, atol=1e-14)
    assert fast.time.size == slow.time.size
