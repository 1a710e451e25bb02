"""keyframe_lfd.settings: KEY=VALUE text read as a dataclass's fields."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from keyframe_lfd.settings import parse_fields


@dataclass(frozen=True)
class _Fields:
    name: str = "a"
    on: bool = False
    count: int = 1
    scale: float = 1.0


def test_each_value_takes_its_fields_type():
    got = parse_fields(" name = b,on=true, count=3,scale=2", _Fields, "fields")
    assert got == {"name": "b", "on": True, "count": 3, "scale": 2.0}
    assert [type(got[k]) for k in ("name", "on", "count", "scale")] == [str, bool, int, float]
    assert _Fields(**got) == _Fields("b", True, 3, 2.0)


@pytest.mark.parametrize(
    "text, message",
    [
        ("name", "fields: expected KEY=VALUE items, got 'name'"),
        ("size=2", r"fields: unknown 'size'; expected some of \['name', 'on', 'count', 'scale'\]"),
        ("on=yes", "fields: on must be true or false, got 'yes'"),
        ("count=2.5", "fields: count must be an integer, got '2.5'"),
        ("scale=big", "fields: scale must be a number, got 'big'"),
    ],
)
def test_bad_text_names_what_is_wrong(text, message):
    with pytest.raises(ValueError, match=message):
        parse_fields(text, _Fields, "fields")
