"""Shared test configuration and helpers.

* hypothesis runs derandomised in CI (same examples every run, so a red CI is
  reproducible); locally it explores new examples each time;
* ``run_cli`` runs ``python -m maglev_ctrl`` in a subprocess, ``cli_main`` in-process;
  ``one_line_error`` checks the CLI's error contract (exit code, one stderr line, no
  traceback); ``SHORT`` is a two-span parameter file (a full run takes about a second);
* end-to-end tests are marked ``slow``: ``pytest -m "not slow"`` runs the fast set.

Test modules import the helpers with ``from conftest import ...``.
"""

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

@pytest.fixture(scope="module")
def model():
    """The paper preset's model (a module may define its own ``model``)."""
    from maglev_ctrl.physics.model import Model
    from maglev_ctrl.physics.parameters import paper

    return Model(paper())


@pytest.fixture(scope="module")
def plant(model):
    """``model`` linearised at standstill on the rigid approach."""
    from maglev_ctrl.design.linearise import linearize

    return linearize(model, 0.0, "approach")


#: two spans instead of twelve: every run of the paper geometry, ten times faster
SHORT = "[guideway]\nn_spans = 2\n"


def run_cli(*args, cwd: Path | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    """``python -m maglev_ctrl ARGS`` (in ``cwd``), output captured as text."""
    return subprocess.run([sys.executable, "-m", "maglev_ctrl", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def cli_main(argv: list[str]) -> int:
    """The ``maglev-ctrl`` command in this process: its exit code (argparse errors too)."""
    from maglev_ctrl.cli import main

    return main([str(a) for a in argv])


def one_line_error(proc_or_code, err=None, expected: int = 2) -> str:
    """Check the exit code and exactly one stderr line ``maglev-ctrl: error: ...`` (no
    traceback) besides ``maglev-ctrl: warning: ...`` lines (a run's step warning); return
    that line. Takes ``(CompletedProcess, expected code)`` or ``(exit code, stderr,
    expected code)``."""
    if isinstance(proc_or_code, subprocess.CompletedProcess):
        expected = 2 if err is None else err
        code, err = proc_or_code.returncode, proc_or_code.stderr
    else:
        code = proc_or_code
    assert code == expected, (code, err)
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if not ln.startswith("maglev-ctrl: warning: ")]
    assert len(lines) == 1, f"expected one stderr line, got {err!r}"
    assert lines[0].startswith("maglev-ctrl"), lines[0]
    assert "error:" in lines[0], lines[0]
    return lines[0]


def write(path: Path, text: str | bytes) -> Path:
    """Write a (text or bytes) file, creating its folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


def open_nc(path: Path):
    """A NetCDF file as a loaded xarray Dataset (the file is closed again)."""
    import xarray as xr

    with xr.open_dataset(path, engine="scipy") as ds:
        return ds.load()


def full_run_steps(n_spans: int, speed_kmh: float, dt: float) -> int:
    """Steps of a complete run from the paper geometry: rear magnet from its start to the end."""
    from maglev_ctrl.physics.parameters import paper

    p = paper()
    travel = (n_spans * p.guideway.span_length_m + p.simulation.departure_m
              + p.simulation.approach_m + (p.vehicle.n_magnets - 1) * p.vehicle.magnet_spacing_m)
    return math.ceil(travel / (speed_kmh / 3.6 * dt) - 1e-9)


def assert_finite(values) -> None:
    assert np.all(np.isfinite(np.asarray(values, dtype=float)))
