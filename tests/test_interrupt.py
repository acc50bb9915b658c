"""Ctrl-C (SIGINT) and SIGTERM during a run stop it cleanly, and long runs show progress.

* a real process on a terminal (a pty for stderr): once its progress bar is up, SIGINT
  exits 130 with the one line ``maglev-ctrl: interrupted (SIGINT)``, no traceback, and the
  partial ``summary.json`` (``completed`` false, ``stopped`` "interrupted") and
  ``timeseries.nc`` are written, for Newmark and for IDAS (not an IDAS failure);
* in-process: a signal sent from inside the step loop makes :func:`simulate` raise
  RunInterrupted carrying the run up to the chunk it was in (deterministic);
* the progress bar: ``progress=True`` draws one on stderr, ``False`` nothing.
"""

import contextlib
import fcntl
import json
import os
import pty
import re
import select
import signal
import struct
import subprocess
import sys
import termios
import time

import numpy as np
import pytest
from conftest import SHORT, open_nc, write

from maglev_ctrl.cli import build_parser
from maglev_ctrl.errors import RunInterrupted
from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import paper
from maglev_ctrl.solvers import simulate as sim


def _interrupt_on_a_terminal(args, cwd, timeout: float = 90.0):
    """Run ``maglev-ctrl ARGS`` with stderr on a pty, SIGINT once the progress bar shows:
    ``(exit code, stdout, stderr lines as the terminal shows them, seconds to the bar)``."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # 100 columns
    proc = subprocess.Popen([sys.executable, "-m", "maglev_ctrl", *map(str, args)], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=slave, text=True)
    os.close(slave)
    raw, t0, sent = b"", time.monotonic(), None
    try:
        while True:
            ready, _, _ = select.select([master], [], [], 0.2)
            if ready:
                try:
                    chunk = os.read(master, 65536)
                except OSError:          # the child closed the terminal
                    break
                if not chunk:
                    break
                raw += chunk
            if sent is None and (b"%|" in raw or time.monotonic() - t0 > timeout):
                sent = time.monotonic() - t0
                proc.send_signal(signal.SIGINT)
            if proc.poll() is not None and not ready:
                break
        out = proc.stdout.read()
        code = proc.wait(timeout=60)
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
    text = re.sub(r"\x1b\[[0-9;]*[A-Za-z]", "", raw.decode(errors="replace"))
    lines = [ln.split("\r")[-1].strip() for ln in text.replace("\r\n", "\n").split("\n")]
    return code, out, [ln for ln in lines if ln], sent


# the Newmark run steps 873k times (3-5 s): clearly longer than the delay after which a run's
# bar shows (simulate.PROGRESS_DELAY_S, 2 s). At 2 km/h (436k steps, 2.0-2.5 s) it could end
# before its bar showed, once the step no longer had to be built first (solvers.step_cache).
@pytest.mark.parametrize("integrator, speed, dt", [
    ("newmark", 1, 4e-4), pytest.param("idas", 100, 1e-3, marks=pytest.mark.slow)])
def test_sigint_on_a_terminal_exits_130_and_keeps_the_partial_run(tmp_path, integrator,
                                                                  speed, dt):
    write(tmp_path / "p.toml", SHORT)
    code, out, lines, sent = _interrupt_on_a_terminal(
        ["simulate", "--params", "p.toml", "--speed", speed, "--dt", dt, "--integrator",
         integrator, "--out", "o"], tmp_path)
    # what the command printed, should it end before its bar shows
    assert sent is not None and sent < 90, f"no progress bar appeared (exit {code}): {lines[-6:]}"
    assert code == 130, (code, lines)
    assert lines[-1] == "maglev-ctrl: interrupted (SIGINT)", lines
    assert not any("Traceback" in ln or "error" in ln or "IDA_" in ln for ln in lines), lines
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["completed"] is False and summary["stopped"] == "interrupted"
    assert summary["status"] == "RunInterrupted" and "interrupted (SIGINT)" in summary["message"]
    assert summary["a_mid_max_departure"] is None and "a_mid_max_departure" in summary["not_reached"]
    ds = open_nc(tmp_path / "o" / "timeseries.nc")
    assert 0 < summary["steps"] == ds.sizes["time"] - 1
    assert np.all(np.isfinite(ds.gap.values)) and float(ds.time[-1]) < 97 / (speed / 3.6)
    assert "(stopped: interrupted)" in out


# ---- in-process: the signal arrives from inside the step loop --------------------------------

@pytest.fixture
def signal_after_first_chunk(monkeypatch):
    """simulate's progress callback sends ``signum`` to this process after the first chunk;
    returns the list of chunk sizes seen, and the signal to send (set by the test)."""
    seen, what = [], {"signum": signal.SIGINT}

    @contextlib.contextmanager
    def bar(progress, total, integrator):
        def advance(steps):
            seen.append(steps)
            if len(seen) == 1:
                os.kill(os.getpid(), what["signum"])
        yield advance

    monkeypatch.setattr(sim, "_progress_bar", bar)
    return seen, what


@pytest.mark.parametrize("integrator", ["newmark", "idas"])
def test_a_signal_during_stepping_raises_run_interrupted_with_the_partial_run(
        signal_after_first_chunk, integrator, request):
    """Newmark finishes the chunk it is in (the signal is deferred), IDAS stops at once:
    either way RunInterrupted carries the run up to the first chunk, finite, marked as
    interrupted; the SIGINT handler is the default one again afterwards."""
    seen, _ = signal_after_first_chunk
    # what this test needs of the process: Python's default SIGINT handler, SIGINT not
    # blocked. pytest started in the background by a non-interactive shell (`cmd &`,
    # nohup) inherits SIGINT ignored, and a run then rightly leaves it ignored (the test
    # failed so, twice): give this test the handler an interactive Python has
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    request.addfinalizer(lambda: signal.signal(signal.SIGINT, previous))
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, []), "SIGINT blocked"
    model = Model(paper().replace(**{"guideway.n_spans": 2}))
    with pytest.raises(RunInterrupted) as info:
        sim.simulate(model, 300.0, integrator=integrator, reference_tol=1e-6)
    exc = info.value
    assert isinstance(exc, KeyboardInterrupt) and exc.signum == signal.SIGINT
    run = exc.result
    assert run is not None and run.error is exc
    s = run.summary
    assert s.steps == seen[0] == exc.step and len(seen) == 1
    assert (s.completed, s.stopped, s.status) == (False, "interrupted", "RunInterrupted")
    assert run.dataset.sizes["time"] == s.steps + 1
    assert np.all(np.isfinite(run.dataset.gap.values))
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


class _Terminated(KeyboardInterrupt):
    """What the CLI's handler raises on SIGTERM (a KeyboardInterrupt with ``signum``)."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def test_sigterm_through_a_raising_handler_is_an_interrupt_too(signal_after_first_chunk,
                                                               monkeypatch):
    _, what = signal_after_first_chunk
    what["signum"] = signal.SIGTERM

    def handler(signum, frame):
        raise _Terminated(signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        with pytest.raises(RunInterrupted) as info:
            sim.simulate(Model(paper().replace(**{"guideway.n_spans": 2})), 300.0)
        assert info.value.signum == signal.SIGTERM
        assert "SIGTERM" in info.value.result.summary.message
        assert signal.getsignal(signal.SIGTERM) is handler
    finally:
        signal.signal(signal.SIGTERM, previous)


# ---- progress ----------------------------------------------------------------------------------

def test_progress_true_draws_a_bar_on_stderr_and_false_nothing(capsys):
    model = Model(paper().replace(**{"guideway.n_spans": 2}))
    run = sim.simulate(model, 300.0, dt=2.5e-4, progress=True)
    err = capsys.readouterr().err
    assert f"/{run.summary.steps}" in err and "step" in err and "%|" in err
    sim.simulate(model, 300.0, dt=2.5e-4, progress=False)
    assert capsys.readouterr().err == ""


def test_no_progress_flag():
    args = build_parser().parse_args(["simulate", "--no-progress"])
    assert args.progress is False
    assert build_parser().parse_args(["simulate"]).progress is None
