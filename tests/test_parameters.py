"""Tests of ``maglev_ctrl.parameters``: the paper preset, TOML round trip and input validation.

The contract under test (see the module docstrings of ``parameters.py`` and ``errors.py``):

* ``paper()`` holds Tables 1-3 of the paper (with the unit errata) and the derived static
  quantities f0, G0, kappa0, gamma0 and the magnet offsets d_k follow from them;
* ``loads(dumps(p)) == p``;
* every bad input a user can give (bad value, unknown key or section, wrong type, bad TOML,
  unreadable file) raises ``ParameterError`` -- never another exception type -- with a
  single-line message naming the field, the value and, for range errors, the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from maglev_ctrl.errors import MaglevError, ParameterError
from maglev_ctrl.physics.parameters import (SECTIONS, Parameters, dumps, from_dict, load, loads,
                                    paper)

G = 9.81
FAKE_BASE_DIR = Path("/nonexistent/base")  # load() always passes the file's folder as base_dir


def _one_line(exc: pytest.ExceptionInfo) -> str:
    """The message of a caught error, checked to be a single line (CLI prints it as one)."""
    msg = str(exc.value)
    assert "\n" not in msg, f"multi-line message: {msg!r}"
    assert msg.strip(), "empty message"
    return msg


# ---- 1. paper preset and derived quantities ---------------------------------------------------

def test_paper_preset_table_values():
    """The preset carries Tables 1-3 with the errata applied (SI units, i0/R0 unswapped)."""
    p = paper()
    assert isinstance(p, Parameters)
    assert p == Parameters()
    assert (p.guideway.n_spans, p.guideway.span_length_m) == (12, 25.0)
    assert p.guideway.flexural_rigidity_Nm2 == 2.5e10      # printed 2.5e7 kN m^2
    assert p.guideway.mass_per_length_kg_m == 3760.0       # printed 3.76 t/m
    assert p.guideway.damping_Ns_m2 == 15.4e3
    assert (p.vehicle.length_m, p.vehicle.n_magnets) == (25.0, 8)
    assert p.vehicle.body_mass_per_length_kg_m == 600.0
    assert p.vehicle.frame_mass_per_length_kg_m == 1200.0
    assert p.vehicle.magnet_mass_kg == 200.0
    assert p.vehicle.gravity_m_s2 == G
    assert p.magnet.nominal_current_A == 25.0              # printed with unit Ohm
    assert p.magnet.coil_resistance_ohm == 1.0             # printed with unit A
    assert p.magnet.nominal_gap_m == 0.030
    assert p.simulation.dt_s == 1e-3


def test_paper_static_force_per_length_f0():
    """f0 = (m_v + m_b + K m_w / l) g: the weight per metre the magnets must carry (eq 3)."""
    f0 = paper().weight_per_length_N_m
    assert f0 == pytest.approx((600 + 1200 + 8 * 200 / 25) * G, rel=1e-12)
    assert f0 == pytest.approx(18.28584e3, rel=1e-9)


def test_paper_magnet_force_G0_kappa0_gamma0():
    """G0 = f0 l / K (one magnet's static force), kappa0 = G0 (h0/i0)^2, gamma0 = i0/h0."""
    p = paper()
    f0 = (600 + 1200 + 8 * 200 / 25) * G
    assert p.magnet_force0_N == pytest.approx(f0 * 25 / 8, rel=1e-12)
    assert p.magnet_force0_N == pytest.approx(57.1e3, rel=2e-3)
    assert p.kappa0 == pytest.approx(f0 * 25 / 8 * (0.03 / 25) ** 2, rel=1e-12)
    assert p.kappa0 == pytest.approx(0.0821, rel=5e-3)
    assert p.gamma0 == pytest.approx(25 / 0.03, rel=1e-12)
    # the static magnet law G = kappa0 (i/h)^2 is balanced at (i0, h0)
    assert p.kappa0 * p.gamma0 ** 2 == pytest.approx(p.magnet_force0_N, rel=1e-12)


def test_paper_magnet_offsets_symmetric_front_first():
    """d_k: K offsets ahead of the frame midpoint, front first, symmetric, spacing d = l/K."""
    p = paper()
    d = p.magnet_offsets_m
    assert len(d) == 8
    assert d[0] == pytest.approx(3.5 * 3.125) and d[0] > 0           # front magnet first
    assert all(a > b for a, b in zip(d, d[1:]))                     # strictly decreasing
    for a, b in zip(d, d[1:]):
        assert a - b == pytest.approx(3.125, rel=1e-12)
    for k in range(8):
        assert d[k] == pytest.approx(-d[7 - k], abs=1e-12)          # symmetric about midpoint
    assert sum(d) == pytest.approx(0.0, abs=1e-12)
    assert d[0] - d[-1] <= p.vehicle.length_m                       # magnets fit on the car


def test_paper_first_girder_frequency():
    """First bending frequency of a simple span f1 = (pi/(2 L^2)) sqrt(EI/m) = 6.48 Hz."""
    g = paper().guideway
    f1 = math.pi / (2 * g.span_length_m ** 2) * math.sqrt(
        g.flexural_rigidity_Nm2 / g.mass_per_length_kg_m)
    assert f1 == pytest.approx(6.48, rel=5e-3)


def test_empty_toml_is_the_paper_preset():
    """Missing sections and keys take the paper preset's values."""
    assert loads("") == paper()
    assert from_dict({}) == paper()
    assert loads("[vehicle]\n[aero]\n") == paper()
    assert loads("[aero]\nscale = 2.0\n") == paper().replace(**{"aero.scale": 2.0})


# ---- 2. round trip ----------------------------------------------------------------------------

MODIFIED = {"aero.scale": 2.0, "guideway.n_spans": 3}


@pytest.mark.parametrize("changes", [{}, MODIFIED], ids=["paper", "modified"])
def test_dumps_loads_round_trip(changes):
    """dumps writes every field so that loads gives back an equal Parameters."""
    p = paper().replace(**changes)
    text = dumps(p)
    assert loads(text) == p
    for sec_name, cls in SECTIONS.items():
        assert f"[{sec_name}]" in text
        for f in dataclasses.fields(cls):
            assert re.search(rf"^{f.name} = ", text, re.M), f"{sec_name}.{f.name} not dumped"


def test_round_trip_modified_values_survive():
    """The modified values really are in the dump (not silently the defaults)."""
    q = loads(dumps(paper().replace(**MODIFIED)))
    assert q.aero.scale == 2.0 and q.guideway.n_spans == 3
    assert q != paper()


@pytest.mark.parametrize("table", [
    "tables/aero.csv",
    'C:\\aero "v2".csv',          # backslashes and quotes must be escaped
], ids=["plain", "backslash-quote"])
def test_round_trip_aero_table_strings(table):
    """The one free-text field (aero.table) survives dumps/loads, quotes and backslashes too."""
    p = paper().replace(**{"aero.table": table})
    assert loads(dumps(p)) == p


@pytest.mark.parametrize("table", ["a\nb.csv", "a\tb\x01.csv"], ids=["newline", "control"])
def test_aero_table_with_control_characters_is_rejected(table):
    """A table path with control characters is refused on construction, in one line."""
    with pytest.raises(ParameterError, match="aero.table") as exc:
        paper().replace(**{"aero.table": table})
    assert "\n" not in str(exc.value)


# ---- 3. bad input: specific single-line messages ----------------------------------------------

@pytest.mark.parametrize("toml, field, shown, allowed", [
    ("[magnet]\nnominal_gap_m = 0.0", "magnet.nominal_gap_m", "0.0", ">= 0.001 and <= 1"),
    ("[magnet]\nnominal_gap_m = -0.01", "magnet.nominal_gap_m", "-0.01", ">= 0.001 and <= 1"),
    ("[vehicle]\nn_magnets = 0", "vehicle.n_magnets", "0", ">= 1 and <= 64"),
    ("[vehicle]\nbody_mass_per_length_kg_m = -1", "vehicle.body_mass_per_length_kg_m", "-1",
     ">= 10 and <= 100000"),
    ("[vehicle]\nmagnet_mass_kg = -5", "vehicle.magnet_mass_kg", "-5",
     ">= 0 and <= 100000"),
], ids=["h0=0", "h0<0", "K=0", "m_v<0", "m_w<0"])
def test_out_of_range_message(toml, field, shown, allowed):
    """h0 <= 0, K < 1, negative masses: one line with the field, the value and the range."""
    with pytest.raises(ParameterError, match=re.escape(f"{field} = {shown} is out of range")) as e:
        loads(toml)
    msg = _one_line(e)
    assert f"allowed {allowed} (" in msg
    assert msg.startswith(field)


def test_out_of_range_via_replace():
    """Parameters.replace validates the same way as the TOML loader (h0 = 0 is no gap)."""
    with pytest.raises(ParameterError, match=r"magnet\.nominal_gap_m = 0\.0 is out of range"):
        paper().replace(**{"magnet.nominal_gap_m": 0.0})
    with pytest.raises(ParameterError, match=r"vehicle\.n_magnets = 0 is out of range"):
        paper().replace(**{"vehicle.n_magnets": 0})


def test_range_boundaries_open_and_closed():
    """Open bounds exclude the end point, closed bounds include it (h0 <= 1 m, m_w >= 0)."""
    assert loads("[magnet]\nnominal_gap_m = 1.0").magnet.nominal_gap_m == 1.0
    with pytest.raises(ParameterError, match=r"magnet\.nominal_gap_m = 1\.0001"):
        loads("[magnet]\nnominal_gap_m = 1.0001")
    assert loads("[vehicle]\nmagnet_mass_kg = 0.0").vehicle.magnet_mass_kg == 0.0
    assert loads("[vehicle]\nn_magnets = 1").magnet_offsets_m == (0.0,)


def test_unknown_key():
    """A misspelt key is rejected by name, with the allowed keys listed."""
    with pytest.raises(ParameterError, match=r"unknown key 'vehicle\.foo'") as e:
        loads("[vehicle]\nfoo = 1")
    assert "n_magnets" in _one_line(e)


def test_unknown_section():
    """A misspelt section is rejected by name, with the allowed sections listed."""
    with pytest.raises(ParameterError, match=r"unknown section 'vehicel'") as e:
        loads("[vehicel]\nn_magnets = 8")
    msg = _one_line(e)
    assert all(name in msg for name in SECTIONS)


def test_section_that_is_not_a_table():
    """A section given as a plain value (vehicle = 1) is rejected by name."""
    with pytest.raises(ParameterError, match=r"'vehicle' must be a table") as e:
        loads("vehicle = 1")
    _one_line(e)


@pytest.mark.parametrize("toml, field, shown, expected", [
    ('[magnet]\nnominal_gap_m = "0.03"', "magnet.nominal_gap_m", "'0.03'", "float"),
    ("[vehicle]\nn_magnets = 8.0", "vehicle.n_magnets", "8.0", "int"),
    ("[aero]\nenabled = 1", "aero.enabled", "1", "bool"),
    ("[magnet]\nnominal_gap_m = true", "magnet.nominal_gap_m", "True", "float"),
    ("[aero]\ntable = 3", "aero.table", "3", "str"),
    ("[vehicle]\nlength_m = [25.0]", "vehicle.length_m", "[25.0]", "float"),
], ids=["str-for-float", "float-for-int", "int-for-bool", "bool-for-float", "int-for-str",
        "list-for-float"])
def test_wrong_type_message(toml, field, shown, expected):
    """A value of the wrong TOML type is named with its value and the expected type."""
    with pytest.raises(ParameterError,
                       match=re.escape(f"{field} = {shown} has the wrong type: expected "
                                       f"{expected}")) as e:
        loads(toml)
    _one_line(e)


def test_int_accepted_for_float_field():
    """TOML integers are fine where a float is expected (l = 25 for 25.0 m)."""
    assert loads("[vehicle]\nlength_m = 25").vehicle.length_m == 25


def test_bad_choice_message():
    """A string field with a fixed set of values lists the allowed choices."""
    with pytest.raises(ParameterError, match=r"guideway\.model = 'elastic' is not allowed") as e:
        loads('[guideway]\nmodel = "elastic"')
    assert "'modal', 'rigid'" in _one_line(e)


@pytest.mark.parametrize("literal", ["nan", "inf", "-inf", "+inf", "-nan"])
def test_non_finite_message(literal):
    """nan and inf are valid TOML floats but not valid parameters."""
    shown = repr(float(literal))
    with pytest.raises(ParameterError,
                       match=re.escape(f"magnet.nominal_gap_m = {shown} must be a finite number")
                       ) as e:
        loads(f"[magnet]\nnominal_gap_m = {literal}")
    _one_line(e)


@pytest.mark.parametrize("toml", ["[vehicle\nn_magnets = 8", "n_magnets = = 8",
                                  "[vehicle]\nn_magnets = 8\nn_magnets = 9", "x = 'unterminated",
                                  "a = 1\x00"],
                         ids=["header", "double-equals", "duplicate-key", "string", "nul"])
def test_invalid_toml_syntax(toml):
    """TOML syntax errors are ParameterErrors naming the source."""
    with pytest.raises(ParameterError, match=r"^<string>: not valid TOML: ") as e:
        loads(toml)
    _one_line(e)
    with pytest.raises(ParameterError, match=r"^my\.toml: ") as e:
        loads(toml, source="my.toml")


def test_load_file_and_relative_table(tmp_path):
    """load reads a file; a relative aero.table is taken relative to the file's folder."""
    f = tmp_path / "run.toml"
    f.write_text('[aero]\ntable = "coeffs.csv"\nscale = 0.5\n', encoding="utf-8")
    p = load(f)
    assert p.aero.scale == 0.5
    assert p.aero.table == str((tmp_path / "coeffs.csv").resolve())
    assert loads('[aero]\ntable = "coeffs.csv"').aero.table == "coeffs.csv"


def test_load_syntax_error_names_the_file(tmp_path):
    """A syntax error in a file names that file."""
    f = tmp_path / "bad.toml"
    f.write_text("[vehicle\n", encoding="utf-8")
    with pytest.raises(ParameterError, match=re.escape(f"{f}: not valid TOML")) as e:
        load(f)
    _one_line(e)


def test_load_missing_file(tmp_path):
    """A path that does not exist: ParameterError naming the path and the reason."""
    f = tmp_path / "nope.toml"
    with pytest.raises(ParameterError, match=re.escape(f"cannot read parameter file '{f}'")) as e:
        load(f)
    assert "No such file" in _one_line(e)


def test_load_directory(tmp_path):
    """A directory is not a parameter file."""
    with pytest.raises(ParameterError,
                       match=re.escape(f"cannot read parameter file '{tmp_path}'")) as e:
        load(tmp_path)
    assert "directory" in _one_line(e).lower()


def test_load_invalid_utf8(tmp_path):
    """A file that is not UTF-8 is a ParameterError, not a UnicodeDecodeError."""
    f = tmp_path / "latin1.toml"
    f.write_bytes(b"[aero]\ntable = \"caf\xe9.csv\"\n\xff\xfe\n")
    with pytest.raises(ParameterError, match=re.escape(f"cannot read parameter file '{f}'")) as e:
        load(f)
    assert "utf-8" in _one_line(e).lower()


def test_load_path_with_nul_byte():
    """A path with a NUL byte cannot be opened: ParameterError, not a bare ValueError."""
    with pytest.raises(ParameterError, match=r"cannot read parameter file") as e:
        load("params\x00.toml")
    _one_line(e)


def test_load_aero_table_with_nul_byte(tmp_path):
    """A NUL in aero.table (valid TOML: "\\u0000") must not escape as a bare ValueError."""
    f = tmp_path / "nul.toml"
    f.write_text('[aero]\ntable = "a\\u0000b.csv"\n', encoding="utf-8")
    try:
        load(f)
    except ParameterError as exc:
        assert "\n" not in str(exc)


@pytest.mark.parametrize("toml", ['[vehicle]\n"foo\\nbar" = 1', '["fo\\no"]\nx = 1'],
                         ids=["key", "section"])
def test_unknown_name_with_newline_is_one_line(toml):
    """Unknown names are echoed in the message; a newline in them must not split it."""
    with pytest.raises(ParameterError, match=r"unknown") as e:
        loads(toml)
    _one_line(e)


@pytest.mark.parametrize("field", ["vehicle.length_m", "guideway.n_spans"])
def test_huge_integer(field):
    """TOML integers have no size limit in tomllib; 10**400 is out of range, not a crash."""
    sec, key = field.split(".")
    with pytest.raises(ParameterError, match=re.escape(field)) as e:
        loads(f"[{sec}]\n{key} = {'9' * 400}")
    _one_line(e)


@pytest.mark.parametrize("changes, text", [
    ({"vehicle.magnet_spacing_m": 4.0}, "(K-1) d must be <= vehicle.length_m"),
    ({"irregularity.wavelength_min_m": 80.0}, "must be < irregularity.wavelength_max_m"),
    ({"simulation.paper_literal": True}, "needs controller.gap_gain = 0"),
], ids=["magnets-overhang", "wavelengths", "paper-literal-gains"])
def test_cross_field_constraints(changes, text):
    """Constraints between fields: magnets fit on the car, lambda_min < lambda_max, and
    the paper's literal law has no gap feedback."""
    with pytest.raises(ParameterError, match=re.escape(text)) as e:
        paper().replace(**changes)
    _one_line(e)
    ok = paper().replace(**{"simulation.paper_literal": True, "controller.gap_gain": 0.0,
                            "controller.gap_rate_gain": 0.0})
    assert ok.simulation.paper_literal


def test_parameter_error_is_a_maglev_value_error():
    """ParameterError is both the toolkit's base error (CLI exit 2) and a ValueError."""
    with pytest.raises(ParameterError) as e:
        loads("[vehicle]\nn_magnets = 0")
    assert isinstance(e.value, MaglevError) and isinstance(e.value, ValueError)
    assert e.value.exit_code == 2


# ---- 5. replace -------------------------------------------------------------------------------

@pytest.mark.parametrize("key", ["aero.nope", "nope.scale", "vehicle.", ".scale",
                                 "aero.scale.x"])
def test_replace_unknown_dotted_key(key):
    """replace rejects a dotted key that is not section.field."""
    with pytest.raises(ParameterError, match=re.escape(f"unknown parameter '{key}'")) as e:
        paper().replace(**{key: 1.0})
    _one_line(e)


def test_replace_unknown_section_keyword():
    """replace(nope=...) names the unknown section instead of raising a TypeError."""
    with pytest.raises(ParameterError, match="nope") as e:
        paper().replace(nope=1)
    _one_line(e)


def test_replace_is_a_copy():
    """replace returns a new validated object and leaves the original alone (frozen)."""
    p = paper()
    q = p.replace(**{"aero.scale": 2.0})
    assert q.aero.scale == 2.0 and p.aero.scale == 1.0
    assert q.vehicle is p.vehicle
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.aero.scale = 3.0  # type: ignore[misc]


# ---- 4. fuzzing the loader --------------------------------------------------------------------

REAL_KEYS = {name: [f.name for f in dataclasses.fields(cls)] for name, cls in SECTIONS.items()}
ALL_REAL_KEYS = sorted({k for keys in REAL_KEYS.values() for k in keys})

scalars = st.one_of(
    st.integers(),
    st.integers(min_value=-(10 ** 400), max_value=10 ** 400),   # TOML ints are unbounded
    st.integers(min_value=0, max_value=100),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=1e-4, max_value=1.0),                   # often inside the ranges
    st.booleans(),
    st.text(),
    st.sampled_from(["modal", "rigid", "car_body", "frame", ""]),
)
values = st.recursive(
    scalars,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(), inner, max_size=3),
    max_leaves=6,
)


def _mostly(common, *rare, times: int = 10):
    """``common`` about ``times`` times as often as each of ``rare``."""
    return st.sampled_from([common] * times + list(rare)).flatmap(lambda strategy: strategy)


def _keys_of(section: str):
    """Mostly the section's own field names, sometimes another section's, sometimes junk."""
    own = st.sampled_from(REAL_KEYS.get(section, ALL_REAL_KEYS))
    return _mostly(own, st.sampled_from(ALL_REAL_KEYS), st.text())


def _section_item(section: str):
    """(name, content): content is usually a table of that section's keys, else any value."""
    table = st.dictionaries(_keys_of(section), values, max_size=4)
    return st.tuples(st.just(section), _mostly(table, values, times=5))


real_section = st.sampled_from(sorted(SECTIONS))
# real names far more often than junk ones, so that many documents get past the name checks
section_items = _mostly(real_section.flatmap(_section_item), st.text().flatmap(_section_item))
documents = st.lists(section_items, max_size=4).map(dict)


def _toml_str(s: str) -> str:
    """A TOML basic string, every control character escaped."""
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_value(v) -> str:
    """Inline TOML for the scalar / list / dict values drawn above."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{_toml_str(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"


def _toml_document(doc: dict) -> str:
    """Tables as [headers], anything else as a top-level key (exercises both paths)."""
    plain = [f"{_toml_str(k)} = {_toml_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    tables = []
    for k, v in doc.items():
        if isinstance(v, dict):
            tables.append(f"[{_toml_str(k)}]")
            tables.extend(f"{_toml_str(kk)} = {_toml_value(vv)}" for kk, vv in v.items())
    return "\n".join(plain + tables) + "\n"


def _loads_or_parameter_error(fn, *args, **kwargs):
    """Call the loader: it must return Parameters or raise ParameterError, nothing else."""
    try:
        result = fn(*args, **kwargs)
    except ParameterError:
        return None
    assert isinstance(result, Parameters)
    return result


# Minimal inputs that were seen to break the contract are pinned with @example.
@settings(max_examples=300, deadline=None)
@example(text="")
@example(text="[vehicle]\nlength_m = " + "9" * 400)          # OverflowError in math.isfinite
@example(text='[aero]\ntable = "\\u0000"')                    # ValueError from Path.resolve
@given(text=st.text())
def test_fuzz_loads_arbitrary_text(text):
    """Arbitrary text: loads returns Parameters or raises ParameterError."""
    _loads_or_parameter_error(loads, text)
    _loads_or_parameter_error(loads, text, base_dir=FAKE_BASE_DIR)


@settings(max_examples=300, deadline=None)
@example(doc={"vehicle": {"length_m": 10 ** 400}})
@example(doc={"guideway": {"n_spans": -(10 ** 400)}})
@example(doc={"aero": {"table": "\x00"}})
@given(doc=documents)
def test_fuzz_structured_toml_and_from_dict(doc):
    """Random sections/keys/values, as TOML text and as a dict: Parameters or ParameterError."""
    _loads_or_parameter_error(loads, _toml_document(doc), base_dir=FAKE_BASE_DIR)
    _loads_or_parameter_error(from_dict, doc, base_dir=FAKE_BASE_DIR)
    _loads_or_parameter_error(from_dict, doc)


@settings(max_examples=300, deadline=None)
@example(doc={"\n": {}})
@example(doc={"vehicle": {"\n": 1}})
@given(doc=documents)
def test_fuzz_error_messages_are_one_line(doc):
    """Every ParameterError the loader raises is one line (the CLI prints it as one)."""
    try:
        loads(_toml_document(doc))
    except ParameterError as exc:
        assert "\n" not in str(exc), f"multi-line message: {str(exc)!r}"


@settings(max_examples=300, deadline=None)
@given(doc=st.lists(real_section.flatmap(
    lambda sec: st.tuples(st.just(sec), st.dictionaries(st.sampled_from(REAL_KEYS[sec]), scalars,
                                                        max_size=3))), max_size=3).map(dict))
def test_fuzz_mostly_valid_documents_round_trip(doc):
    """Whatever the loader accepts, dumps writes back and loads reads back unchanged."""
    p = _loads_or_parameter_error(from_dict, doc)
    if p is not None:
        assert loads(dumps(p)) == p
