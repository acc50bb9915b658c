"""Issue 10: output folders and files are checked before any work, and every parameter file
the toolkit writes loads back.

* ``--out`` that cannot be created or written (``''``, ``/proc/x``, a read-only folder, a
  file, a path below a file) is refused by every command that writes, in one line naming
  ``--out``, before any computation and without leaving anything behind;
* ``tune --write-params FILE`` is checked before the tuning;
* parameter files written by the toolkit resolve their ``aero.table`` from themselves (a
  sweep's ``params.toml``, ``tune --write-params``, ``parameters.save``), and the sweep's
  parameter hash uses the table's content, not its path spelling: ``--out qs`` then
  ``--out $PWD/qs`` resumes.
"""

import os
import time
from pathlib import Path

import pytest
from conftest import SHORT, cli_main, one_line_error, write

from maglev_ctrl import files
from maglev_ctrl.errors import ParameterError
from maglev_ctrl.physics import parameters as prm
from maglev_ctrl.physics.parameters import load, paper

TABLE = "alpha_deg,C_y,C_M\n-5,-0.1,0.01\n0,0.0,0.0\n5,0.1,-0.01\n"


def _read_only(tmp_path: Path) -> Path:
    """A folder no file can be created in: mode 0555 for an ordinary user; as root (which
    ignores the mode) sysfs, which refuses new files to root too."""
    if os.geteuid() != 0:
        d = tmp_path / "ro"
        d.mkdir()
        d.chmod(0o555)
        return d
    return Path("/sys")


BAD_OUTS = ["empty", "proc", "read-only", "below-read-only", "a-file", "below-a-file"]


def _bad_out(kind: str, tmp_path: Path) -> str:
    if kind == "empty":
        return ""
    if kind == "proc":
        return "/proc/x"
    if kind == "read-only":
        return str(_read_only(tmp_path))
    if kind == "below-read-only":
        return str(_read_only(tmp_path) / "sub" / "out")
    f = write(tmp_path / "taken", "x")
    return str(f) if kind == "a-file" else str(f / "out")


COMMANDS = {
    "simulate": ["simulate", "--speed", "300"],
    "moving-force": ["verify", "moving-force", "--speed", "200", "--force", "1e5"],
    "linearize": ["linearize"],
    "tune": ["tune"],
    "study": ["study", "paper", "--quick"],
    "sweep": ["sweep", "--speeds", "300"],
    "margins": ["margins", "--speeds", "0:100:50"],
}


@pytest.mark.parametrize("kind", BAD_OUTS)
@pytest.mark.parametrize("command", COMMANDS)
def test_unwritable_out_is_refused_before_work(command, kind, tmp_path, capsys):
    """``sweep --out /proc/x`` (FileNotFoundError), a read-only folder (OSError), and
    simulate / tune only after the computation: now every writing command refuses at once
    with one line naming --out, and nothing is left behind."""
    before = set(tmp_path.rglob("*"))
    out = _bad_out(kind, tmp_path)
    listing = sorted(os.listdir(out)) if kind == "read-only" else None
    created = set(tmp_path.rglob("*"))
    t0 = time.perf_counter()
    code = cli_main([*COMMANDS[command], "--out", out])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert "--out" in line, line
    assert time.perf_counter() - t0 < 10          # before the model, the tuning, the runs
    assert set(tmp_path.rglob("*")) == created | before
    if listing is not None:
        assert sorted(os.listdir(out)) == listing
    assert not Path("/proc/x").exists()


@pytest.mark.parametrize("kind", ["proc", "read-only", "empty", "folder"])
def test_write_params_is_checked_before_the_tuning(kind, tmp_path, capsys):
    """``tune --write-params FILE`` was written (or failed) only after the tuning."""
    target = {"proc": "/proc/x/p.toml", "read-only": str(_read_only(tmp_path) / "p.toml"),
              "empty": "", "folder": str(tmp_path)}[kind]
    t0 = time.perf_counter()
    code = cli_main(["tune", "--write-params", target, "--out", tmp_path / "t"])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert "--write-params" in line, line
    assert time.perf_counter() - t0 < 10
    assert not (tmp_path / "t").exists()


def test_check_output_folder_probes_without_creating(tmp_path):
    """A new nested folder under a writable one passes and is not created; the probe file
    is removed; the error names the argument."""
    out = tmp_path / "a" / "b" / "c"
    assert files.check_output_folder(str(out), "out") == out
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "x").mkdir()
    files.check_output_folder(str(tmp_path / "x"))
    assert list((tmp_path / "x").iterdir()) == []
    with pytest.raises(ParameterError) as e:
        files.check_output_folder("/proc/x", "out")
    assert e.value.argument == "out" and "cannot be written" in str(e.value)
    with pytest.raises(ParameterError, match="give a file name"):
        files.check_output_file("", "--write-params")
    assert files.check_output_file(str(tmp_path / "new" / "p.toml"), "f") == tmp_path / "new" / "p.toml"


# ---- relocatable parameter files ---------------------------------------------------------------

def test_save_writes_the_table_relative_to_the_file(tmp_path, monkeypatch):
    """``save``: a table inside the file's folder is written relative to it (the folder can be
    moved), one outside it absolute; both load back from anywhere."""
    monkeypatch.chdir(tmp_path)
    write(tmp_path / "run" / "t.csv", TABLE)
    write(tmp_path / "elsewhere" / "u.csv", TABLE)
    inside = paper().replace(**{"aero.table": "run/t.csv"})            # relative to the cwd
    prm.save(inside, "run/p.toml")
    assert 'table = "t.csv"' in (tmp_path / "run" / "p.toml").read_text()
    outside = paper().replace(**{"aero.table": "elsewhere/u.csv"})
    prm.save(outside, "run/q.toml")
    assert f'table = "{tmp_path / "elsewhere" / "u.csv"}"' in (tmp_path / "run" / "q.toml").read_text()
    (tmp_path / "run").rename(tmp_path / "moved")
    monkeypatch.chdir("/")
    assert Path(load(tmp_path / "moved" / "p.toml").aero.table) == (tmp_path / "moved" / "t.csv").resolve()
    assert cli_main(["params", "check", tmp_path / "moved" / "p.toml"]) == 0
    assert cli_main(["params", "check", tmp_path / "moved" / "q.toml"]) == 0


def _sweep(params, out):
    from maglev_ctrl.studies.sweep import run_sweep

    return run_sweep(params, [700.0], aero="off", out=out, workers=1, progress=False)


def test_sweep_params_file_loads_back_and_resumes_however_spelt(tmp_path, monkeypatch, capsys):
    """The paper study's ``sensitivity/mirrored/params.toml`` named its table relative to the
    working directory while the loader resolves it from the file (``params check`` exit 2),
    and the path was part of the parameter hash, so ``--out qs`` then ``--out $PWD/qs``
    refused to resume. Now the file loads back and the second spelling reuses the run."""
    import json

    monkeypatch.chdir(tmp_path)
    write(tmp_path / "qs" / "mirrored.csv", TABLE)
    rel = prm.loads(SHORT).replace(**{"aero.table": "qs/mirrored.csv"})   # as the study did
    _sweep(rel, "qs/sensitivity/mirrored")
    monkeypatch.chdir("/")
    assert cli_main(["params", "check", tmp_path / "qs/sensitivity/mirrored/params.toml"]) == 0
    capsys.readouterr()
    absolute = rel.replace(**{"aero.table": str(tmp_path / "qs" / "mirrored.csv")})
    _sweep(absolute, str(tmp_path / "qs/sensitivity/mirrored"))
    s = json.loads((tmp_path / "qs/sensitivity/mirrored/summary.json").read_text())
    assert (s["n_computed"], s["n_reused"]) == (0, 1)


def test_params_hash_uses_the_table_content(tmp_path):
    """Same content under another path or spelling: same hash; other content: another."""
    from maglev_ctrl.studies.sweep import params_hash

    a = write(tmp_path / "a" / "t.csv", TABLE)
    b = write(tmp_path / "b" / "t.csv", TABLE)
    c = write(tmp_path / "c" / "t.csv", TABLE.replace("0.1,-0.01", "0.2,-0.01"))
    h = [params_hash(paper().replace(**{"aero.table": str(x)}))
         for x in (a, b, tmp_path / "a" / ".." / "a" / "t.csv", c)]
    assert h[0] == h[1] == h[2] != h[3]
    assert params_hash(paper()) != h[0]


def test_study_sensitivity_folder_can_be_moved(tmp_path, monkeypatch, capsys):
    """The paper study's mirrored-table variant keeps its table with its sweep, so
    ``sensitivity/mirrored/params.toml`` names it relative to itself: after the whole
    study folder is moved, the file still loads and names the moved table."""
    from maglev_ctrl.studies.paper_sensitivity import sensitivity as _sensitivity

    monkeypatch.chdir(tmp_path)
    params = prm.loads(SHORT)
    _sensitivity(params, [700.0], Path("qs"), 1, False, params.simulation.dt_s)
    (tmp_path / "qs").rename(tmp_path / "moved")
    monkeypatch.chdir("/")
    moved = tmp_path / "moved" / "sensitivity" / "mirrored"
    assert cli_main(["params", "check", moved / "params.toml"]) == 0
    assert Path(load(moved / "params.toml").aero.table) == (moved / "aero_table_mirrored.csv").resolve()
