"""The one strict TOML reader (tractionlab.core.toml) that every file format uses."""

from __future__ import annotations

import enum
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tractionlab.core import toml
from tractionlab.core.toml import Table
from tractionlab.core.validation import ValidationError


class Colour(enum.StrEnum):
    RED = "red"
    GREEN = "green"


def test_each_key_is_read_with_its_check_and_unknown_keys_are_listed():
    tab = Table({"a": 1.5, "b": 3, "c": "x"}, "top.part")
    assert tab.get("a", toml.number(0.0, 2.0)) == 1.5
    assert tab.get("b", toml.whole(1, 5)) == 3
    assert tab.get("missing", toml.number(), 7.0) == 7.0
    with pytest.raises(ValidationError) as info:
        tab.done()
    err = info.value
    assert err.field == "top.part.c" and err.value == "x"
    assert "one of the keys ['a', 'b', 'missing']" in str(err)


def test_a_required_key_and_a_required_table():
    tab = Table({"x": {}}, "")
    with pytest.raises(ValidationError, match=r"^y: expected a value \(the key is required\)"):
        tab.get("y", toml.number())
    with pytest.raises(ValidationError, match=r"^z: expected a table"):
        tab.required_table("z")
    with pytest.raises(ValidationError, match=r"^x.w: expected a value"):
        tab.required_table("x").get("w", toml.number())
    with pytest.raises(ValidationError, match=r"^part: expected a TOML table"):
        Table([1, 2], "part")


@pytest.mark.parametrize(
    ("check", "value", "expected"),
    [
        (toml.number(0.0, 1.0, "s", low_open=True), 0.0, "a number in (0, 1] s"),
        (toml.number(0.0, 1.0, high_open=True), 1.0, "a number in [0, 1)"),
        (toml.number(), math.nan, "a finite real number"),
        (toml.number(), True, "a finite real number"),
        (toml.whole(1, 3), 4, "a whole number in [1, 3]"),
        (toml.whole(1), 2.0, "a whole number"),
        (toml.choice(Colour), "blue", 'one of "red", "green"'),
        (toml.choice(Colour), ["red"], 'one of "red", "green"'),
        (toml.pair(0.0, 1.0), [0.5], "a sequence of 2 finite numbers"),
        (toml.pairs(min_len=2), [[1.0, 2.0]], "a list of 2 to 10000 pairs"),
        (toml.text(), "  ", "a non-empty text"),
    ],
)
def test_checks_refuse_with_what_they_expected(check, value, expected):
    with pytest.raises(ValidationError) as info:
        check("f", value)
    assert info.value.field == "f" and expected in info.value.expected


def test_an_element_out_of_range_is_named_with_its_index():
    with pytest.raises(ValidationError) as info:
        toml.pair(0.0, 1.0)("gains.L", [0.5, 2.0])
    assert info.value.field == "gains.L[1]"
    with pytest.raises(ValidationError) as info:
        toml.pairs(0.0, 1.0)("w", [[0.0, 0.0], [0.0, 5.0]])
    assert info.value.field == "w[1][1]"


def test_choice_returns_the_member_and_the_member_still_equals_its_string():
    value = toml.choice(Colour)("c", "green")
    assert value is Colour.GREEN and value == "green"


def test_angles_are_checked_in_degrees_and_returned_in_radians():
    tab = Table({"amplitude_deg": 15.0}, "reference")
    assert tab.angle("amplitude_deg", toml.number(0.0, 90.0)) == math.radians(15.0)
    assert tab.angle("other_deg", toml.number(), 30.0) == math.radians(30.0)
    with pytest.raises(ValidationError) as info:
        Table({"a_deg": 95.0}, "t").angle("a_deg", toml.number(0.0, 90.0, "deg"))
    assert info.value.field == "t.a_deg" and info.value.value == 95.0


def test_a_renamed_key_is_read_under_its_old_name_and_both_are_refused():
    old = Table({"decay": 2.0}, "gains", renamed={"decay": "rate"})
    assert old.get("rate", toml.number()) == 2.0
    old.done()  # the old name is known
    with pytest.raises(ValidationError) as info:
        Table({"decay": 2.0, "rate": 0.5}, "gains", renamed={"decay": "rate"})
    assert info.value.field == "gains.decay"
    assert "old name of rate" in str(info.value) and "keep rate" in str(info.value)
    # An error on the old key names the key the user wrote.
    with pytest.raises(ValidationError) as info:
        Table({"decay": -1.0}, "gains", renamed={"decay": "rate"}).get("rate", toml.number(0.0))
    assert info.value.field == "gains.decay"


def test_integers_beyond_64_bits_and_beyond_a_float_are_refused_by_name():
    with pytest.raises(ValidationError) as info:
        toml.check_integers({"robot": {"leg": {"mass": 10**30}}})
    assert info.value.field == "robot.leg.mass" and "64-bit" in str(info.value)
    with pytest.raises(ValidationError) as info:
        toml.check_integers({"studies": {"learning_gains": [[1, 2], [3, -(2**63) - 1]]}})
    assert info.value.field == "studies.learning_gains[1][1]"
    toml.check_integers({"seed": 2**63 - 1, "b": -(2**63), "t": True, "x": [1.5, "s"]})
    # A check meeting a number too large for a float (an API caller's dict) refuses it.
    with pytest.raises(ValidationError) as info:
        Table({"x": 10**400}, "t").get("x", toml.number())
    assert info.value.field == "t.x" and "range of a float" in str(info.value)
    assert len(str(info.value)) < 300


@given(st.dictionaries(st.text(min_size=1, max_size=5), st.integers() | st.floats() | st.text(max_size=3), max_size=6))
def test_done_refuses_exactly_the_keys_nobody_asked_for(data):
    tab = Table(dict(data), "t")
    asked = sorted(data)[: len(data) // 2]
    for key in asked:
        tab.raw(key)
    rest = sorted(set(data) - set(asked))
    if rest:
        with pytest.raises(ValidationError) as info:
            tab.done()
        assert info.value.field == f"t.{rest[0]}"
    else:
        tab.done()
