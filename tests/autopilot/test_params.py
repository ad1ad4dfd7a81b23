"""Parameters (autopilot.params): definitions are validated, every refused set keeps the old
value, and .parm text round-trips bit for bit with bad lines reported by line number."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.errors import ConfigError
from autopilot.params import ParamDef, ParamError, Params, UnknownParamError

PROPERTY = settings(max_examples=150, deadline=None, derandomize=True)


def defs() -> list[ParamDef]:
    return [
        ParamDef("YAW_KP", 0.1, 0.0, 10.0, description="yaw proportional gain", unit="N m/rad"),
        ParamDef("DEPTH_MAX", 100.0, 0.0, 300.0, unit="m"),
        ParamDef("THR_COUNT", 6, 1, 16, integer=True),
        ParamDef("TRIM_NEG", -1.25, -5.0, 5.0),
    ]


@pytest.fixture
def params() -> Params:
    return Params(defs())


# --- definitions --------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["A", "YAW_KP", "X1_2", "ABCDEFGHIJKLMNOP"])
def test_valid_names(name):
    assert ParamDef(name, 0.0, 0.0, 1.0).name == name


@pytest.mark.parametrize("name", ["", "1ABC", "_ABC", "yaw_kp", "YAW-KP", "YAW KP", "ABCDEFGHIJKLMNOPQ", "ÄBC", 7])
def test_invalid_names_are_refused(name):
    with pytest.raises(ParamError):
        ParamDef(name, 0.0, 0.0, 1.0)


@pytest.mark.parametrize(
    ("default", "low", "high", "integer"),
    [
        (0.0, 1.0, 0.0, False),  # min above max
        (2.0, 0.0, 1.0, False),  # default outside
        (-0.5, 0.0, 1.0, False),
        (math.nan, 0.0, 1.0, False),
        (0.0, -math.inf, 1.0, False),
        (0.0, 0.0, math.inf, False),
        (1.5, 0.0, 3.0, True),  # fractional default of an integer parameter
        ("zero", 0.0, 1.0, False),
    ],
)
def test_invalid_definitions_are_refused(default, low, high, integer):
    with pytest.raises(ParamError):
        ParamDef("P", default, low, high, integer=integer)


def test_definition_is_frozen_and_stores_floats():
    d = ParamDef("N", 3, 1, 5, integer=True)
    assert (d.default, d.min, d.max) == (3.0, 1.0, 5.0)
    assert all(type(x) is float for x in (d.default, d.min, d.max))
    with pytest.raises(AttributeError):
        d.default = 4.0  # type: ignore[misc]


def test_param_error_is_a_config_error_and_a_value_error():
    assert issubclass(ParamError, ConfigError) and issubclass(ParamError, ValueError)
    with pytest.raises(ParamError, match="defined twice") as info:
        Params([ParamDef("A", 0, 0, 1), ParamDef("A", 1, 0, 1)])
    assert info.value.key == "A"


# --- lookup -------------------------------------------------------------------------------


def test_lookup_in_definition_order(params):
    assert params.names == ("YAW_KP", "DEPTH_MAX", "THR_COUNT", "TRIM_NEG")
    assert params.count == len(params) == 4
    assert [params.index(n) for n in params.names] == [0, 1, 2, 3]
    assert params.items() == [("YAW_KP", 0.1), ("DEPTH_MAX", 100.0), ("THR_COUNT", 6.0), ("TRIM_NEG", -1.25)]
    assert params.by_index(2) == ("THR_COUNT", 6.0)
    assert params["TRIM_NEG"] == -1.25
    assert params.definition("DEPTH_MAX").unit == "m"
    assert "YAW_KP" in params and "NOPE" not in params and 3 not in params
    assert params.get("DEPTH_MAX") == 100.0 and params.get("NOPE") is None and params.get("NOPE", 2.0) == 2.0
    assert params.revision == 0


def test_unknown_names_and_indexes(params):
    for call in (lambda: params["NOPE"], lambda: params.index("NOPE"), lambda: params.definition("NOPE")):
        with pytest.raises(UnknownParamError) as info:
            call()
        assert isinstance(info.value, ParamError) and isinstance(info.value, KeyError)
        assert str(info.value) == "NOPE: no such parameter"
    for i in (-1, 4, 1.0, True):
        with pytest.raises(ParamError):
            params.by_index(i)


# --- set ----------------------------------------------------------------------------------


def test_set_coerces_returns_and_counts_changes(params):
    assert params.set("DEPTH_MAX", 150) == 150.0
    assert type(params["DEPTH_MAX"]) is float and params.revision == 1
    assert params.set("DEPTH_MAX", 150.0) == 150.0
    assert params.revision == 1  # same value: no change
    assert params.set("THR_COUNT", 8.0) == 8.0 and params.set("YAW_KP", "2.5") == 2.5
    assert params.revision == 3
    assert params.set("TRIM_NEG", -5.0) == -5.0 and params.set("TRIM_NEG", 5.0) == 5.0  # bounds are inside


@pytest.mark.parametrize(
    ("name", "value", "match"),
    [
        ("NOPE", 1.0, "no such parameter"),
        ("DEPTH_MAX", math.nan, "finite"),
        ("DEPTH_MAX", math.inf, "finite"),
        ("DEPTH_MAX", -math.inf, "finite"),
        ("DEPTH_MAX", 300.0000001, "above max 300"),
        ("DEPTH_MAX", -1e-300, "below min 0"),
        ("THR_COUNT", 2.5, "not an integer"),
        ("THR_COUNT", 17, "above max 16"),
        ("YAW_KP", "fast", "number"),
        ("YAW_KP", None, "number"),
    ],
)
def test_refused_sets_keep_the_old_value(params, name, value, match):
    before = params.items()
    with pytest.raises(ParamError, match=match):
        params.set(name, value)
    assert params.items() == before and params.revision == 0


def test_reset_restores_defaults(params):
    params.set("YAW_KP", 3.0)
    params.set("THR_COUNT", 2)
    revision = params.revision
    params.reset()
    assert params.items() == Params(defs()).items()
    assert params.revision == revision + 1
    params.reset()
    assert params.revision == revision + 1  # nothing changed the second time


@PROPERTY
@given(st.floats(min_value=-5.0, max_value=5.0))
def test_any_in_range_value_is_stored_exactly(value):
    params = Params(defs())
    assert params.set("TRIM_NEG", value) == value
    assert params["TRIM_NEG"] == value


@PROPERTY
@given(st.one_of(st.floats(max_value=-5.0, exclude_max=True), st.floats(min_value=5.0, exclude_min=True), st.just(math.nan)))
def test_any_out_of_range_value_is_refused(value):
    params = Params(defs())
    with pytest.raises(ParamError):
        params.set("TRIM_NEG", value)
    assert params["TRIM_NEG"] == -1.25 and params.revision == 0


# --- .parm text ---------------------------------------------------------------------------


def test_text_round_trip_is_bit_exact(params):
    params.set("YAW_KP", 0.1 + 0.2)  # 0.30000000000000004: only repr keeps it
    params.set("DEPTH_MAX", 1e-7)
    params.set("THR_COUNT", 12)
    text = params.to_text()
    lines = text.splitlines()
    assert lines[0].startswith("# ")
    assert lines[1:] == ["YAW_KP,0.30000000000000004", "DEPTH_MAX,1e-07", "THR_COUNT,12", "TRIM_NEG,-1.25"]
    fresh = Params(defs())
    assert fresh.load_text(text, source="saved.parm") == []
    assert fresh.items() == params.items()
    assert Params(defs()).to_text(header=None).splitlines()[0] == "YAW_KP,0.1"


def test_load_text_separators_comments_and_blank_lines(params):
    text = "# saved by hand\n\nYAW_KP,2.5\n  DEPTH_MAX 250  \nTHR_COUNT\t4\n\t\n# TRIM_NEG,3\nTRIM_NEG , 0.5\n"
    assert params.load_text(text) == []
    assert params.items() == [("YAW_KP", 2.5), ("DEPTH_MAX", 250.0), ("THR_COUNT", 4.0), ("TRIM_NEG", 0.5)]


def test_load_text_reports_bad_lines_and_applies_the_good_ones(params):
    lines = [
        "# header",
        "YAW_KP,1.5",  # 2: good
        "NOPE,1",  # 3: unknown
        "DEPTH_MAX,301",  # 4: above max
        "THR_COUNT,2.5",  # 5: not an integer
        "TRIM_NEG,nan",  # 6: not finite
        "DEPTH_MAX,abc",  # 7: not a number
        "JUSTANAME",  # 8: no value
        "A,1,2",  # 9: too many fields
        "THR_COUNT,3",  # 10: good
    ]
    problems = params.load_text("\n".join(lines), source="vehicle.parm")
    assert len(problems) == 7
    for problem, (line, words) in zip(
        problems,
        [(3, "unknown parameter 'NOPE'"), (4, "above max"), (5, "not an integer"), (6, "finite"),
         (7, "number"), (8, "expected NAME,VALUE"), (9, "expected NAME,VALUE")],
        strict=True,
    ):
        assert problem.startswith(f"vehicle.parm:{line}: ") and words in problem
    assert params.items() == [("YAW_KP", 1.5), ("DEPTH_MAX", 100.0), ("THR_COUNT", 3.0), ("TRIM_NEG", -1.25)]
    assert params.load_text("NOPE,1")[0].startswith("<text>:1: ")
