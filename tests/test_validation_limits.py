"""Issue 10: values the model cannot represent are refused before any work, in one line.

* every numeric field x the extreme values 0, negative, 1e-300, 1e308, nan, inf through
  ``params check`` (in-process): the field's declared range decides, the refusal is exit 2
  with one line naming the field and stating its range; 1e308, nan, negative values and
  (where inf is not "no limit") inf are refused by every field;
* the faults reproduced on main (values inside the old ranges that crashed ``simulate`` and
  ``tune`` with a traceback) refused by ``simulate`` / ``tune`` before any work, with
  nothing written;
* the cross-field constraints (contact gap below the nominal gap, the model's state count,
  the guideway at least as long as the magnet array, Newmark's stability limit when
  beta < gamma/2, the re-check amplifier above the static point);
* a UTF-8 byte-order mark in a parameter file is accepted.
"""

import dataclasses
import math
import time

import pytest
from conftest import SHORT, cli_main, one_line_error, write

from maglev_ctrl.errors import ParameterError
from maglev_ctrl.physics import parameters as prm
from maglev_ctrl.physics import validation
from maglev_ctrl.physics.parameters import SECTIONS, dumps, load, loads, paper
from maglev_ctrl.physics.validation import range_text

EXTREMES = (0.0, -1.0, 1e-300, 1e308, math.nan, math.inf)


def _numeric_fields():
    for sec, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            if f.metadata.get("choices") or f.type in ("bool", "str"):
                continue
            yield sec, f


NUMERIC = [(f"{sec}.{f.name}", f) for sec, f in _numeric_fields()]


def _toml_number(v) -> str:
    if isinstance(v, int):
        return str(v)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)


def _in_range(md, v) -> bool:
    """What the declared range says of ``v`` (the test's own reading of the metadata)."""
    if isinstance(v, float) and math.isnan(v):
        return False
    if v == math.inf:
        return bool(md.get("allow_inf"))
    if v in (md.get("also") or ()):
        return True
    lo, hi = md["lo"], md["hi"]
    return ((lo is None or (v > lo if md["lo_open"] else v >= lo))
            and (hi is None or (v < hi if md["hi_open"] else v <= hi)))


@pytest.mark.parametrize("value", EXTREMES, ids=["0", "neg", "1e-300", "1e308", "nan", "inf"])
@pytest.mark.parametrize("name, f", NUMERIC, ids=[n for n, _ in NUMERIC])
def test_every_field_at_the_extremes(name, f, value, tmp_path, capsys):
    """``params check`` on each field at each extreme: refused (exit 2, one line naming the
    field and its allowed range) unless the range allows it; 1e308, nan, negative and (for
    fields without "inf: no limit") inf are refused everywhere."""
    sec, key = name.split(".")
    md = f.metadata
    integer = f.type in ("int", int)
    if integer and not math.isfinite(value):
        value = 10 ** 400 if value > 0 else -(10 ** 400)    # TOML has no integer inf/nan
    elif integer and value in (0.0, -1.0):
        value = int(value)
    if md.get("length"):
        text = "[" + ", ".join([_toml_number(value)] * max(md["length"][0], 1)) + "]"
    else:
        text = _toml_number(value)
    p = write(tmp_path / "p.toml", f"[{sec}]\n{key} = {text}\n")
    code = cli_main(["params", "check", p])
    err = capsys.readouterr().err
    must_refuse = ((isinstance(value, float) and math.isnan(value)) or value in (-1.0, 1e308, -(10 ** 400), 10 ** 400)
                   or (value == math.inf and not md.get("allow_inf")))
    wrong_type = integer and isinstance(value, float)     # 1e-300, 1e308 for an integer
    if must_refuse or wrong_type or not _in_range(md, value):
        line = one_line_error(code, err, 2)
        assert name in line, line
        if not wrong_type and not md.get("length"):
            assert range_text(md) in line, line
    else:
        # inside the range: accepted unless a cross-field constraint names the field
        assert code == 0 or name in err, (code, err)


@pytest.mark.parametrize("name, f", NUMERIC, ids=[n for n, _ in NUMERIC])
def test_every_range_is_bounded_and_shown(name, f):
    """Every numeric field has a finite upper bound (inf only where it means "no limit")
    and ``params show`` states each range with the field."""
    md = f.metadata
    assert md["lo"] is not None and md["hi"] is not None, name
    assert math.isfinite(md["hi"]), name
    line = next(ln for ln in dumps(paper()).splitlines()
                if ln.startswith(f"{name.split('.')[1]} = ") and f"[{md['unit']}]" in ln)
    assert f"(allowed {range_text(md)})" in line, line


# ---- the faults reproduced on main --------------------------------------------------------------

REPRODUCED = [
    ("n_spans-1000", "[guideway]\nn_spans = 1000\n", [], "memory"),
    ("speed_kmh-1e-6", "[simulation]\nspeed_kmh = 1e-6\n", [], "simulation.speed_kmh"),
    ("span-1e308", "[guideway]\nspan_length_m = 1e308\n", [], "guideway.span_length_m"),
    ("span-1e-300", "[guideway]\nspan_length_m = 1e-300\n", [], "guideway.span_length_m"),
    ("car-1e308", "[vehicle]\nlength_m = 1e308\n", [], "vehicle.length_m"),
    ("approach-1e308", "[simulation]\napproach_m = 1e308\n", [], "simulation.approach_m"),
    ("departure-1e308", "[simulation]\ndeparture_m = 1e308\n", [], "simulation.departure_m"),
    ("taper-1e308", "[irregularity]\ntaper_m = 1e308\n", [], "irregularity.taper_m"),
    ("gravity-1e308", "[vehicle]\ngravity_m_s2 = 1e308\n", [], "vehicle.gravity_m_s2"),
    ("i0-1e308", "[magnet]\nnominal_current_A = 1e308\n", [], "magnet.nominal_current_A"),
    ("h0-1e-300", "[magnet]\nnominal_gap_m = 1e-300\n", [], "magnet.nominal_gap_m"),
    ("contact-1e308", "[magnet]\ncontact_gap_m = 1e308\n", [], "magnet.contact_gap_m"),
    ("contact-above-h0", "[magnet]\ncontact_gap_m = 0.05\n", [], "magnet.contact_gap_m"),
    ("flag-speed-0.01", "", ["--speed", "0.01"], "--speed"),
    ("flag-speed-1e-9", "", ["--speed", "1e-9"], "--speed"),
    ("flag-dt-1e-12", "", ["--dt", "1e-12"], "--dt"),
    ("flag-dt-1e-7", "", ["--dt", "1e-7"], "--dt"),
]


@pytest.mark.parametrize("toml, flags, named", [r[1:] for r in REPRODUCED],
                         ids=[r[0] for r in REPRODUCED])
def test_reproduced_faults_are_refused_before_work(toml, flags, named, tmp_path, capsys):
    """Each value that crashed ``simulate`` on main (MemoryError, OverflowError, ValueError,
    std::bad_alloc, a rank-deficient rootfinder, a contact at 1 ms) is refused in one line
    naming it, within seconds, and nothing is written."""
    p = write(tmp_path / "p.toml", toml or SHORT)
    out = tmp_path / "out"
    t0 = time.perf_counter()
    code = cli_main(["simulate", "--params", p, *flags, "--out", out])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert named in line, line
    assert time.perf_counter() - t0 < 20           # no model built, nothing integrated
    assert not out.exists()
    assert sorted(x.name for x in tmp_path.iterdir()) == ["p.toml"]


def test_reproduced_contact_gap_is_refused_by_params_check(tmp_path, capsys):
    """``contact_gap_m = 0.05`` > h0 passed ``params check`` (and reported contact at 1 ms
    with a 29.4 mm gap); now both fields are named."""
    p = write(tmp_path / "p.toml", "[magnet]\ncontact_gap_m = 0.05\n")
    line = one_line_error(cli_main(["params", "check", p]), capsys.readouterr().err, 2)
    assert "magnet.contact_gap_m = 0.05" in line and "magnet.nominal_gap_m = 0.03" in line


@pytest.mark.parametrize("value", ["0", "nan", "-5", "1e308"])
def test_tune_check_speed_is_checked_before_work(value, tmp_path, capsys):
    """``tune --check-speed 0`` / ``nan`` failed after 8 s of tuning; now at once, naming
    the flag and the range of simulation.speed_kmh."""
    t0 = time.perf_counter()
    code = cli_main(["tune", "--check-speed", value, "--out", tmp_path / "t"])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert "--check-speed" in line and ">= 1 and <= 2000" in line, line
    assert time.perf_counter() - t0 < 5
    assert not (tmp_path / "t").exists()


@pytest.mark.parametrize("force", ["1e308", "-1e308", "nan", "inf"])
def test_moving_force_is_range_checked(force, tmp_path, capsys):
    """``verify moving-force --force 1e308`` exited 0 with a 300-digit deflection."""
    code = cli_main(["verify", "moving-force", "--speed", "200", f"--force={force}", "--out",
                     tmp_path / "mf"])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert "--force" in line and "1e+09" in line, line
    assert not (tmp_path / "mf").exists()


@pytest.mark.parametrize("args, flag", [
    (["linearize", "--speed", "-1"], "--speed"),
    (["linearize", "--speed", "1e308"], "--speed"),
    (["tune", "--speed", "nan"], "--speed"),
    (["margins", "--speeds", "0:10:5", "--aero-scale", "1e308"], "--aero-scale"),
    (["study", "paper", "--dt", "1e-9"], "--dt"),
    (["sweep", "--speeds", "0.5"], "--speeds"),
    (["sweep", "--speeds", "1:2:1e-320"], "--speeds"),
    (["simulate", "--dt", "nan"], "--dt"),
])
def test_flags_are_checked_through_the_ranges(args, flag, tmp_path, capsys):
    """Speeds, steps and scales given as flags go through the same ranges, before any work,
    and the line names the flag."""
    t0 = time.perf_counter()
    code = cli_main([*args, "--out", tmp_path / "o"])
    line = one_line_error(code, capsys.readouterr().err, 2)
    assert flag in line, line
    assert time.perf_counter() - t0 < 5
    assert not (tmp_path / "o").exists()


# ---- cross-field constraints --------------------------------------------------------------------

@pytest.mark.parametrize("changes, text", [
    ({"magnet.contact_gap_m": 0.03}, "magnet.contact_gap_m = 0.03 m must be < magnet.nominal_gap_m"),
    ({"magnet.nominal_gap_m": 0.0005}, "magnet.nominal_gap_m = 0.0005 is out of range"),
    ({"guideway.n_spans": 1, "guideway.span_length_m": 10.0},
     "shorter than the magnet array ((K-1) d = 21.875 m)"),
    ({"guideway.span_length_m": 1.0, "guideway.modes_per_span": 20, "guideway.n_spans": 30},
     "model states: allowed <= 300"),
    ({"simulation.newmark_beta": 0.05, "guideway.modes_per_span": 20},
     "beyond Newmark's stability limit"),
    ({"verdict.check_voltage_limit_V": 20.0}, "verdict.check_voltage_limit_V = 20 V must be > V0"),
], ids=["contact-gap", "h0-min", "short-guideway", "states", "newmark-beta", "recheck-amplifier"])
def test_cross_field_constraints(changes, text):
    """Constraints between fields that make a run meaningless or unbuildable: one line."""
    with pytest.raises(ParameterError) as e:
        paper().replace(**changes)
    assert text in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_newmark_stability_limit_is_the_undamped_bound():
    """beta < gamma/2 is accepted when omega_max dt <= 1/sqrt(gamma/2 - beta) and refused
    beyond; beta >= gamma/2 (average acceleration) at any dt."""
    p = paper().replace(**{"simulation.newmark_beta": 0.05})
    g = p.guideway
    w = (g.modes_per_span * math.pi / g.span_length_m) ** 2 * math.sqrt(
        g.flexural_rigidity_Nm2 / g.mass_per_length_kg_m)
    dt_max = 1 / math.sqrt(0.25 - 0.05) / w
    assert p.replace(**{"simulation.dt_s": dt_max * 0.99}).simulation.dt_s < dt_max
    with pytest.raises(ParameterError, match="stability limit"):
        p.replace(**{"simulation.dt_s": dt_max * 1.01})
    assert paper().replace(**{"simulation.dt_s": 0.1}).simulation.dt_s == 0.1


def test_state_count_limit_allows_the_tested_models():
    """The limit leaves room for every model the toolkit ships or tests (20 modes on the
    paper's spans)."""
    n2, n1 = validation.state_count(paper().replace(**{"guideway.modes_per_span": 20}))
    assert n2 + n1 < validation.MAX_STATES


# ---- files ------------------------------------------------------------------------------------

def test_byte_order_mark_is_accepted(tmp_path, capsys):
    """A UTF-8 BOM (Windows editors) gave "Invalid statement (line 1, col 1)"; now the file
    loads as without it."""
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf[guideway]\nn_spans = 2\n")
    assert load(p) == loads("[guideway]\nn_spans = 2\n")
    assert loads("\ufeff[guideway]\nn_spans = 2\n").guideway.n_spans == 2
    assert cli_main(["params", "check", p]) == 0
    assert "valid" in capsys.readouterr().out


def test_check_value_names_the_argument():
    """``check_value`` checks a value meant for a field against its range."""
    assert prm.check_value("simulation.speed_kmh", 300.0) == 300.0
    with pytest.raises(ParameterError) as e:
        prm.check_value("simulation.speed_kmh", 0.5, argument="speed_kmh")
    assert e.value.argument == "speed_kmh" and ">= 1 and <= 2000" in str(e.value)
    with pytest.raises(ParameterError, match="unknown parameter"):
        prm.check_value("simulation.nope", 1.0)
