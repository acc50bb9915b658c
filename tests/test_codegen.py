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


def test_concurrent_builders_compile_once(monkeypatch, tmp_path):
    """Two processes that need the same library at once (a study's compile-ahead child and a
    sweep worker): the second waits for the first's build instead of running gcc again, and
    both load the same file."""
    import casadi as ca
    import multiprocessing as mp
    import time

    monkeypatch.setenv("MAGLEV_CTRL_CACHE", str(tmp_path / "cache"))
    codegen._loaded.clear()
    x = ca.SX.sym("x", 3)
    fun = ca.Function("lock_probe", [x], [ca.sin(x) * x[0] + 2.5])
    log = tmp_path / "builds.txt"
    real = codegen._build

    def slow_build(*args):
        with open(log, "a") as f:
            f.write(f"{mp.current_process().pid}\n")
        time.sleep(1.0)                       # the other process arrives meanwhile
        real(*args)

    monkeypatch.setattr(codegen, "_build", slow_build)

    def child(q):
        q.put(str(codegen.compiled(fun)(np.arange(3.0))))

    ctx = mp.get_context("fork")
    q = ctx.Queue()
    procs = [ctx.Process(target=child, args=(q,)) for _ in range(2)]
    for p in procs:
        p.start()
    values = [q.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    assert len(log.read_text().split()) == 1, "gcc ran more than once"
    assert len(list((tmp_path / "cache").glob("lock_probe_*.so"))) == 1
    assert values[0] == values[1] == str(fun(np.arange(3.0)))
