"""Issue 10 acceptance: the ``maglev-ctrl`` command line fuzzed in-process.

Every command with random and extreme values of every flag, and parameter files with
random and extreme values of every field. The contract checked on each example:

* the command returns one of the toolkit's exit codes (0, 2-7) or reaches its work; it
  never raises anything but the toolkit's own errors (an unexpected exception fails the
  test with its traceback);
* a non-zero exit prints exactly one line ``maglev-ctrl: error: ...`` (besides
  ``maglev-ctrl: warning: ...`` lines) and no traceback;
* nothing is written outside the output folder (and the ``--write-params`` file) the
  command was given: the working folder is a fresh one, compared before and after.

Three layers keep this fast while still passing through every check a command makes:

1. **flags** (hypothesis): each command with one flag set to a hostile or random value.
   ``simulate``, ``verify moving-force``, ``sweep`` and ``linearize`` run for real (the
   two-span guideway; the run commands under ``--max-memory 1kB``, so a value they accept
   stops at the resource check, which is itself under test). The commands whose work takes
   minutes (``tune``, ``study paper``, ``margins``, ``design``) run every check before
   their work, and the work itself is replaced by a sentinel: reaching it counts as
   "accepted".
2. **fields** (hypothesis): a parameter file with one to three random fields set to random
   or extreme values (any type), through ``params check`` and ``params show``.
3. **fields, run** (hypothesis, slow): random values *inside* the declared ranges, through
   a real ``simulate`` of the two-span guideway: a value the validation accepts must run,
   or stop with a toolkit error (contact, non-convergence, numerical error), never crash.
"""

import dataclasses
import math
from pathlib import Path

import pytest
from conftest import SHORT, cli_main
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import maglev_ctrl
from maglev_ctrl.physics.parameters import SECTIONS

TOOLKIT_CODES = {0, 2, 3, 4, 5, 6, 7}

HOSTILE = ["0", "-1", "-0", "1", "2", "1e-300", "1e-9", "1e308", "-1e308", "1e999", "nan",
           "inf", "-inf", "", " ", "abc", "0x10", "1_000", "1,2", "3:1:1", "100:700:0",
           "0:700:100", ":", "::", "1:2:3:4", "tcp://", "tcp://127.0.0.1:1", "inproc://x",
           "/proc/x", "out/../..", "a\x00b", "é", "99999999999999999999999", "--out"]

NUMBER = st.one_of(st.sampled_from(HOSTILE),
                   st.floats(allow_nan=True, allow_infinity=True).map(repr),
                   st.integers(-10 ** 12, 10 ** 12).map(str))

CHOICE_WORDS = ["newmark", "idas", "approach", "midspan", "zn-pi", "zn-pid", "kp", "ki",
                "on", "off", "both", "paper", "comfort", "gap", "NEWMARK", "x"]
TEXT = st.one_of(st.sampled_from(HOSTILE + CHOICE_WORDS), st.text(max_size=12))
PATH = st.sampled_from(["out", "out/sub", "out/x.toml", "/proc/x", "", " ", "a\x00b",
                        "nonexistent/params.toml", "out/../..", "/"])

#: command -> (argv before the fuzzed flag, {flag: strategy}, library names stubbed)
COMMANDS = {
    "simulate": (["simulate", "--params", "{P}", "--no-progress", "--max-memory", "1kB",
                  "--out", "out"],
                 {"--speed": NUMBER, "--dt": NUMBER, "--integrator": TEXT, "--out": PATH,
                  "--max-output": TEXT, "--params": PATH}, ()),
    "verify": (["verify", "moving-force", "--params", "{P}", "--speed", "300", "--force",
                "1000", "--max-memory", "1kB", "--out", "out"],
               {"--speed": NUMBER, "--force": NUMBER, "--dt": NUMBER, "--out": PATH}, ()),
    "linearize": (["linearize", "--params", "{P}", "--out", "out"],
                  {"--speed": NUMBER, "--at": TEXT, "--out": PATH}, ()),
    "sweep": (["sweep", "--params", "{P}", "--speeds", "300", "--no-progress",
               "--max-memory", "1kB", "--workers", "1", "--out", "out"],
              {"--speeds": TEXT, "--aero": TEXT, "--seeds": NUMBER, "--workers": NUMBER,
               "--scheduler": TEXT, "--out": PATH, "--max-memory": TEXT}, ()),
    "tune": (["tune", "--params", "{P}", "--no-progress", "--out", "out"],
             {"--rule": TEXT, "--speed": NUMBER, "--at": TEXT, "--channel": NUMBER,
              "--sweep": TEXT, "--check-speed": NUMBER, "--positions": NUMBER, "--out": PATH,
              "--write-params": PATH}, ("tune",)),
    "study": (["study", "paper", "--params", "{P}", "--quick", "--no-progress", "--out", "out"],
              {"--dt": NUMBER, "--workers": NUMBER, "--scheduler": TEXT, "--out": PATH,
               "--max-memory": TEXT, "--max-output": TEXT, "--seeds": NUMBER,
               "--gains": PATH, "--design": TEXT}, ("paper_study",)),
    "margins": (["margins", "--params", "{P}", "--speeds", "0", "--no-verify", "--no-progress",
                 "--out", "out"],
                {"--speeds": TEXT, "--gains": PATH, "--aero-scale": NUMBER, "--at": TEXT,
                 "--out": PATH}, ("stability_study",)),
    "design": (["design", "--params", "{P}", "--no-check", "--no-progress", "--out", "out"],
               {"--speeds": TEXT, "--positions": NUMBER, "--objective": TEXT, "--out": PATH,
                "--write-params": PATH}, ("robust_design",)),
    "params show": (["params", "show"], {"--params": PATH, "--preset": TEXT}, ()),
}


class Reached(Exception):
    """Raised by a stubbed library function: the command accepted its input."""


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def _allowed(argv: list[str], name: str) -> str | None:
    """The value of the last ``name`` flag in ``argv`` (the one argparse keeps)."""
    value = None
    for i, a in enumerate(argv[:-1]):
        if a == name:
            value = argv[i + 1]
    return value


def _check(argv: list[str], cwd: Path, capsys, before: set[str]) -> None:
    """Run ``argv`` in-process and check the contract of the module docstring."""
    try:
        code = cli_main(argv)
    except Reached:
        code = None
    out, err = capsys.readouterr()
    assert "Traceback" not in err + out, (argv, err)
    if code is not None:
        assert code in TOOLKIT_CODES, (argv, code, err)
    if code not in (None, 0, 5):
        lines = [ln for ln in err.splitlines() if not ln.startswith("maglev-ctrl: warning: ")
                 and ln.strip()]
        assert len(lines) == 1, (argv, err)
        assert lines[0].startswith("maglev-ctrl") and "error:" in lines[0], (argv, lines[0])
    written = _files(cwd) - before
    outs = [o for o in (_allowed(argv, "--out"), _allowed(argv, "--write-params")) if o]
    for f in written:      # inside an output, or a folder created to hold one
        inside = any(Path(f) == Path(o) or Path(o) in Path(f).parents
                     or Path(f) in Path(o).parents for o in outs)
        assert inside, (argv, f, outs)


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    """A fresh working folder holding the two-span parameter file ``p.toml``."""
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    (cwd / "p.toml").write_text(SHORT)
    monkeypatch.chdir(cwd)
    return cwd


def _stub(monkeypatch, names) -> None:
    def reached(*args, **kwargs):
        raise Reached

    for name in names:
        monkeypatch.setattr(maglev_ctrl, name, reached)


@pytest.mark.slow
@pytest.mark.parametrize("command", list(COMMANDS))
def test_flags_fuzzed(command, fresh, monkeypatch, capsys):
    """Each command with one flag at a time set to a hostile or random value."""
    base, flags, stubbed = COMMANDS[command]
    _stub(monkeypatch, stubbed)
    base = [a.replace("{P}", "p.toml") for a in base]

    @settings(max_examples=25, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(flag=st.sampled_from(sorted(flags)), data=st.data())
    def case(flag, data):
        value = data.draw(flags[flag], label=flag)
        argv = base + [flag, value]
        before = _files(fresh)
        _check(argv, fresh, capsys, before)

    case()


def _fields():
    for sec, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            yield sec, f


FIELDS = list(_fields())

TOML_VALUE = st.one_of(
    st.sampled_from(["0", "-1", "1e-300", "1e308", "-1e308", "nan", "inf", "-inf", "true",
                     "\"\"", "\"x\"", "[]", "[1.0]", "[nan, 1]", "{}", "1979-05-27",
                     "99999999999999999999999", "0.5", "2", "[1e308, 1e308]", "\"../x.csv\""]),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.integers(-10 ** 20, 10 ** 20).map(str))


def _toml(changes) -> str:
    by_sec: dict[str, list[str]] = {}
    for (sec, f), value in changes:
        by_sec.setdefault(sec, []).append(f"{f.name} = {value}")
    return "".join(f"[{sec}]\n" + "\n".join(lines) + "\n" for sec, lines in by_sec.items())


@settings(max_examples=150, deadline=None, database=None,
          suppress_health_check=list(HealthCheck))
@given(changes=st.lists(st.tuples(st.sampled_from(FIELDS), TOML_VALUE), min_size=1,
                        max_size=3, unique_by=lambda c: (c[0][0], c[0][1].name)))
def test_fields_fuzzed_through_params(changes, tmp_path_factory, capsys):
    """Random and extreme values of any field, any type: ``params check`` and ``params
    show`` accept the file or refuse it in one line (exit 2)."""
    cwd = tmp_path_factory.mktemp("fields")
    p = cwd / "p.toml"
    p.write_text(_toml(changes))
    before = _files(cwd)
    for argv in (["params", "check", str(p)], ["params", "show", "--params", str(p)]):
        code = cli_main(argv)
        out, err = capsys.readouterr()
        assert "Traceback" not in err + out
        assert code in (0, 2), (argv, code, err)
        if code:
            lines = err.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("maglev-ctrl: error:"), err
    assert _files(cwd) == before


def _in_range_value(f, draw):
    """A random value inside ``f``'s declared range (log-uniform over wide ranges)."""
    md = f.metadata
    if md.get("choices"):
        return repr(draw(st.sampled_from(list(md["choices"])))).replace("'", '"')
    if f.type in ("bool", bool):
        return draw(st.sampled_from(["true", "false"]))
    if f.type in ("str", str):
        return None
    lo, hi = md.get("lo"), md.get("hi")
    lo = 0.0 if lo is None else float(lo)
    hi = (lo + 1.0) * 1e3 if hi is None else float(hi)
    integer = f.type in ("int", int)
    if integer:
        lo_i, hi_i = math.ceil(lo + (1 if md.get("lo_open") else 0)), math.floor(hi)
        return str(draw(st.integers(lo_i, max(lo_i, min(hi_i, lo_i + 30)))))
    if lo > 0 and hi / lo > 100:
        x = math.exp(draw(st.floats(math.log(lo), math.log(hi))))
    else:
        x = draw(st.floats(lo, hi))
    x = min(max(x, lo), hi)
    if (md.get("lo_open") and x <= lo) or (md.get("hi_open") and x >= hi):
        x = (lo + hi) / 2
    text = repr(float(x))
    length = md.get("length")
    return "[" + ", ".join([text] * max(length[0], 1)) + "]" if length else text


RUN_FIELDS = [(sec, f) for sec, f in FIELDS
              if sec != "verdict" and f.name not in ("n_spans", "speed_kmh", "dt_s")
              and (f.type not in ("str", str) or f.metadata.get("choices"))]


@pytest.mark.slow
@settings(max_examples=16, deadline=None, database=None,
          suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_in_range_fields_run_or_fail_cleanly(data, tmp_path_factory, capsys):
    """Values the validation accepts: a real run of the two-span guideway at 500 km/h, 2 ms
    steps, completes or stops with a toolkit error in one line, never a traceback."""
    picked = data.draw(st.lists(st.sampled_from(RUN_FIELDS), min_size=1, max_size=2,
                                unique_by=lambda c: (c[0], c[1].name)), label="fields")
    changes = [((sec, f), _in_range_value(f, data.draw)) for sec, f in picked]
    cwd = tmp_path_factory.mktemp("run")
    p = cwd / "p.toml"
    p.write_text(_toml_with_short(changes))
    before = _files(cwd)
    argv = ["simulate", "--params", str(p), "--speed", "500", "--dt", "0.002",
            "--no-progress", "--max-memory", "2GB", "--out", str(cwd / "out")]
    code = cli_main(argv)
    out, err = capsys.readouterr()
    assert "Traceback" not in err + out, (p.read_text(), err)
    assert code in TOOLKIT_CODES, (p.read_text(), code, err)
    if code:
        lines = [ln for ln in err.splitlines() if not ln.startswith("maglev-ctrl: warning: ")]
        assert len(lines) == 1 and lines[0].startswith("maglev-ctrl: error:"), err
    assert {f for f in _files(cwd) - before if not f.startswith("out")} == set()


def _toml_with_short(changes) -> str:
    """The two-span guideway plus ``changes`` (a guideway change joins its section)."""
    lines = {"guideway": ["n_spans = 2"]}
    for (sec, f), value in changes:
        lines.setdefault(sec, []).append(f"{f.name} = {value}")
    return "".join(f"[{sec}]\n" + "\n".join(v) + "\n" for sec, v in lines.items())


HOSTILE_PATHS = ["a\x00b", "", " ", "/proc/x"]


@pytest.mark.parametrize("value", HOSTILE_PATHS, ids=["nul", "empty", "blank", "proc"])
@pytest.mark.parametrize("command", [c for c in COMMANDS if "--out" in COMMANDS[c][1]]
                         + ["tune --write-params", "design --write-params", "params --params"])
def test_hostile_paths_are_refused_in_one_line(command, value, fresh, monkeypatch, capsys):
    """The paths the fuzz draws at random, for every command that takes one, every time:
    refused before any work in one line (exit 2), nothing written."""
    name, _, flag = command.partition(" ")
    base, _, stubbed = COMMANDS["params show" if name == "params" else name]
    _stub(monkeypatch, stubbed)
    argv = [a.replace("{P}", "p.toml") for a in base] + [flag or "--out", value]
    before = _files(fresh)
    try:
        code = cli_main(argv)
    except Reached:
        pytest.fail(f"{argv} reached the work")
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if not ln.startswith("maglev-ctrl: warning: ")]
    assert code == 2 and len(lines) == 1 and "error:" in lines[0], (argv, code, err)
    assert _files(fresh) == before, argv


HUGE = "99999999999999999999999"


@pytest.mark.parametrize("command, flag", [("sweep", "--seeds"), ("sweep", "--workers"),
                                           ("study", "--seeds"), ("study", "--workers"),
                                           ("tune", "--positions"), ("design", "--positions")])
def test_huge_counts_are_refused_in_one_line(command, flag, fresh, monkeypatch, capsys):
    """A count of 1e23 (the fuzz once found ``sweep --seeds 1e23`` listing every run of
    the resource estimate: 21 GB): refused by its range in one line, nothing written."""
    base, _, stubbed = COMMANDS[command]
    _stub(monkeypatch, stubbed)
    argv = [a.replace("{P}", "p.toml") for a in base] + [flag, HUGE]
    before = _files(fresh)
    assert cli_main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and flag in err, err
    assert _files(fresh) == before


def test_sweep_estimate_counts_runs_without_listing_them():
    """The sweep's memory estimate for 1e23 runs per speed is the worker count's largest
    runs, computed without a list of the runs."""
    from maglev_ctrl.physics.parameters import loads
    from maglev_ctrl.solvers.budget import estimate_run, estimate_sweep

    params = loads(SHORT)
    one = estimate_run(params, 300.0).memory
    est = estimate_sweep(params, [300.0], runs_per_speed=10 ** 23, workers=4)
    many = estimate_sweep(params, [300.0], runs_per_speed=4, workers=4)
    assert est.memory == many.memory > 4 * one
