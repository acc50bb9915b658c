"""Issue 10: resource guards (maglev_ctrl.solvers.budget) before any work.

* the estimate's pieces agree with the model: steps with ``Route.n_steps``, the state count
  with ``Model.layout``, the output with the size of the ``timeseries.nc`` written;
* the memory estimate is above the measured peak (and not far above) on a real run;
* work over the limits is refused with a ResourceError (exit 2, one line giving the estimate
  and the limit), configurable by ``--max-memory`` / ``--max-output``, the environment and
  library keywords; large work is warned about with its estimate; nothing is written.
"""

import json
import os
import re
import subprocess
import sys
import time

import pytest
from conftest import SHORT, cli_main, full_run_steps, one_line_error, write

from maglev_ctrl.errors import ParameterError, ResourceError
from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import paper
from maglev_ctrl.physics.validation import state_count, window_spans
from maglev_ctrl.solvers import budget
from maglev_ctrl.solvers.route import Route

VARIANTS = [
    {},
    {"guideway.n_spans": 2, "simulation.departure_m": 60.0},
    {"guideway.span_length_m": 5.0, "guideway.n_spans": 10, "simulation.approach_m": 3.0},
    {"vehicle.n_magnets": 16, "vehicle.length_m": 50.0, "controller.kd": 1.0},
    {"controller.loop_delay_s": 0.0, "vehicle.magnet_spacing_m": 25.0 / 7,
     "guideway.span_length_m": 25.0 / 7 * 7 / 2, "guideway.n_spans": 8},
]


@pytest.mark.parametrize("changes", VARIANTS, ids=range(len(VARIANTS)))
def test_steps_and_states_agree_with_the_model(changes):
    """route_steps = Route.n_steps at several speeds and steps; window and state count =
    the Model's layout (the estimate needs no model build)."""
    p = paper().replace(**changes)
    m = Model(p)
    for v, dt in ((300.0, 1e-3), (7.0, 4e-4), (1999.0, 0.1)):
        assert budget.route_steps(p, v, dt) == Route(m, v / 3.6, dt).n_steps
    assert window_spans(p) == m.layout.n_window
    assert state_count(p) == (m.layout.n_second, m.layout.n_first)


def test_steps_of_the_paper_geometry():
    assert budget.route_steps(paper(), 400.0, 1e-3) == full_run_steps(12, 400.0, 1e-3)


def test_output_estimate_is_the_file_written(tmp_path):
    """The output estimate is the size of timeseries.nc plus summary.json (within the 64 kB
    allowed for the header and the summary, never below)."""
    p = write(tmp_path / "p.toml", SHORT)
    assert cli_main(["simulate", "--speed", "400", "--no-aero", "--params", p, "--out",
                     tmp_path / "o"]) == 0
    written = sum(f.stat().st_size for f in (tmp_path / "o").iterdir())
    est = budget.estimate_run(paper().replace(**{"guideway.n_spans": 2}), 400.0)
    assert written <= est.output <= written + 65536


MEASURE = r"""
import json, tracemalloc
from maglev_ctrl.physics.parameters import paper
from maglev_ctrl.physics.model import Model
from maglev_ctrl.solvers.simulate import simulate
m = Model(paper())
simulate(m, 700.0, aero=False)                   # compile, tabulate: the warmed-up process
tracemalloc.start()                              # numpy's arrays are traced
run = simulate(m, 20.0)
print(json.dumps(dict(steps=run.summary.steps, peak=tracemalloc.get_traced_memory()[1])))
"""


@pytest.mark.slow
def test_memory_estimate_is_above_the_measured_peak():
    """A 62 000-step run on the preset: the estimate of its arrays (without the process
    itself and the one-time allowance) is at least the measured peak of the memory numpy
    allocates during the run (tracemalloc: deterministic), and within 1.6 x of it. (The
    calibration against resident memory, 1.01-1.24 x on nine runs, is in
    docs/architecture.md, "Limits".)"""
    proc = subprocess.run([sys.executable, "-c", MEASURE], capture_output=True, text=True,
                          timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    est = budget.estimate_run(paper(), 20.0)
    assert est.steps == got["steps"]
    arrays = (est.memory - budget.PROCESS_BYTES - budget.RUN_OVERHEAD_BYTES
              - budget.BUILD_BYTES_PER_STATE2 * 50 ** 2)
    assert got["peak"] <= arrays <= 1.6 * got["peak"], (got, arrays)


def test_memory_grows_with_the_square_of_the_spans():
    """Route length and every span's record both grow with n_spans: 4 x the memory for
    2 x the spans (once the record dominates)."""
    def arrays(n):
        return budget.estimate_run(paper().replace(**{"guideway.n_spans": n})).memory \
            - budget.PROCESS_BYTES - budget.RUN_OVERHEAD_BYTES
    assert 3.5 < arrays(400) / arrays(200) < 4.1


# ---- refusals ---------------------------------------------------------------------------------

def test_n_spans_1000_is_refused_with_the_estimate(tmp_path, capsys):
    """n_spans = 1000 (inside its range) asked numpy for a 20 GiB array: now one line with
    the estimate and the limit, before any work, nothing written."""
    p = write(tmp_path / "p.toml", "[guideway]\nn_spans = 1000\n")
    t0 = time.perf_counter()
    code = cli_main(["simulate", "--params", p, "--out", tmp_path / "o"])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert "GB of memory" in line and "the limit is 8 GB" in line and "--max-memory" in line
    assert time.perf_counter() - t0 < 10
    assert not (tmp_path / "o").exists()


def test_speed_1_is_warned_with_the_estimate():
    """``--speed 1`` ran 92 s, took 4.3 GB and wrote 829 MB without a word: its estimate is
    above the warning fraction (measured: 4.3 GB peak, 829 174 896 bytes written)."""
    est = budget.estimate_run(paper(), 1.0)
    assert est.large()
    assert 4.3e9 <= est.memory <= 1.5 * 4.3e9
    assert 829174896 <= est.output <= 829174896 + 65536
    assert not budget.estimate_run(paper(), 300.0).large()


def test_limits_from_flags(tmp_path, capsys):
    """--max-memory refuses what it would allow by default, naming the flag's limit."""
    code = cli_main(["simulate", "--speed", "1", "--max-memory", "1GB", "--out", tmp_path / "o"])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert re.search(r"would need about [\d.]+ GB of memory \(1,248,750 steps\): the limit is "
                     r"1 GB \(--max-memory", line), line
    code = cli_main(["simulate", "--speed", "50", "--max-output", "1MB", "--out", tmp_path / "o"])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert "would write about 17 MB" in line and "the limit is 1 MB (--max-output)" in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("flag, value", [("--max-memory", "lots"), ("--max-memory", "0"),
                                         ("--max-output", "-1GB"), ("--max-output", "nan")])
def test_bad_limit_flags(flag, value, tmp_path, capsys):
    code = cli_main(["simulate", flag, value, "--out", tmp_path / "o"])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert flag in line, line


def test_large_run_is_warned_and_completes(tmp_path, capsys):
    """A run above a quarter of the limit: one warning line with the estimate, then the
    run (exit 0)."""
    p = write(tmp_path / "p.toml", SHORT)
    code = cli_main(["simulate", "--speed", "400", "--params", p, "--max-memory", "1GB",
                     "--out", tmp_path / "o"])
    err = capsys.readouterr().err
    assert code == 0, err
    lines = [ln for ln in err.strip().splitlines() if "steps, about" in ln]
    assert len(lines) == 1 and lines[0].startswith("maglev-ctrl: warning: a run at 400 km/h")
    assert "Traceback" not in err and "--max-memory" in lines[0]


def test_library_keywords_and_environment(monkeypatch):
    """check_run takes max_memory / max_output; use_limits and the environment set them for
    everything inside (worker processes inherit the environment); restored afterwards."""
    p = paper().replace(**{"guideway.n_spans": 2})
    with pytest.raises(ResourceError) as e:
        budget.check_run(p, 300.0, max_memory="100MB")
    assert isinstance(e.value, ParameterError) and e.value.exit_code == 2
    assert e.value.argument == "max_memory"
    assert budget.check_run(p, 300.0).steps > 0
    before = os.environ.get(budget.ENV_MEMORY)
    with budget.use_limits(max_memory="100MB") as (mem, out):
        assert mem == 1e8 and out == budget.DEFAULT_MAX_OUTPUT
        with pytest.raises(ResourceError):
            budget.check_run(p, 300.0)
    assert os.environ.get(budget.ENV_MEMORY) == before
    monkeypatch.setenv(budget.ENV_OUTPUT, "1kB")
    with pytest.raises(ResourceError, match="would write"):
        budget.check_run(p, 300.0, output=True)
    monkeypatch.setenv(budget.ENV_OUTPUT, "plenty")
    with pytest.raises(ParameterError, match=budget.ENV_OUTPUT):
        budget.limits()


@pytest.mark.parametrize("text, value", [("8GB", 8e9), ("500 MB", 5e8), ("2GiB", 2 ** 31),
                                         ("2e9", 2e9), (1024, 1024.0), ("1.5kb", 1500.0)])
def test_parse_size(text, value):
    assert budget.parse_size(text) == value


def test_simulate_checks_before_any_work():
    """The library's simulate checks speed, step and memory first (no equilibrium, no
    integration): one line naming the argument."""
    m = Model(paper().replace(**{"guideway.n_spans": 2}))
    from maglev_ctrl.solvers.simulate import simulate

    for kwargs, arg in (({"speed_kmh": 0.01}, "speed_kmh"), ({"speed_kmh": float("nan")},
                                                             "speed_kmh"),
                        ({"dt": 1e-12}, "dt"), ({"dt": 1.0}, "dt")):
        with pytest.raises(ParameterError) as e:
            simulate(m, **kwargs)
        assert e.value.argument == arg and "\n" not in str(e.value)
    with budget.use_limits(max_memory="200MB"):
        t0 = time.perf_counter()
        with pytest.raises(ResourceError):
            simulate(m, 300.0)
        assert time.perf_counter() - t0 < 1


def test_sweep_refused_before_anything_is_written(tmp_path):
    """run_sweep counts the runs its workers hold at once; over the limit it writes nothing."""
    from maglev_ctrl.studies.sweep import run_sweep

    p = paper().replace(**{"guideway.n_spans": 2})
    est = budget.estimate_sweep(p, [1.0, 2.0, 3.0], runs_per_speed=2, workers=2)
    one = budget.estimate_run(p, 1.0).memory
    assert est.memory == pytest.approx(2 * one + budget.PROCESS_BYTES)
    with (budget.use_limits(max_memory=est.memory * 0.9),
          pytest.raises(ResourceError, match="sweep of 6 runs on 2 workers")):
        run_sweep(p, [1.0, 2.0, 3.0], aero="both", out=tmp_path / "sw", workers=2,
                  progress=False)
    assert not (tmp_path / "sw").exists()


def test_sweep_and_study_commands_refuse_before_work(tmp_path, capsys):
    """``sweep`` and ``study paper`` check the whole plan before the first run (the study
    before its 20 s of tuning)."""
    t0 = time.perf_counter()
    code = cli_main(["sweep", "--speeds", "1:100:1", "--seeds", "100", "--out", tmp_path / "s"])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert "the sweep of 20,000 runs" in line and "memory" in line
    code = cli_main(["study", "paper", "--max-memory", "500MB", "--out", tmp_path / "p"])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert "the paper study (full grid" in line and "the limit is 500 MB" in line
    code = cli_main(["verify", "moving-force", "--speed", "1", "--dt", "1e-6", "--force", "1e5",
                     "--out", tmp_path / "m"])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert "moving-force check" in line
    assert time.perf_counter() - t0 < 10
    assert sorted(tmp_path.iterdir()) == []
