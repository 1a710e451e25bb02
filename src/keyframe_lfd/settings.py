"""Settings given as text, ``"KEY=VALUE,KEY=VALUE"``, read as a frozen dataclass's fields.

One reader for every command-line option that changes a configuration's fields
(``--conditions``, ``experiment metaworld --metaworld``): each value is converted to the type of
its field's default (``bool``: ``true`` / ``false``; ``int``; ``float``; anything else kept as
text), and an unknown key or a value of the wrong type raises ``ValueError`` naming it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

__all__ = ["parse_fields"]


def parse_fields(text: str, cls: type, what: str) -> dict[str, Any]:
    """``"robot=compliant,teacher_scale=2"`` -> ``{"robot": "compliant", "teacher_scale": 2.0}``
    for the dataclass ``cls``; ``what`` begins every error message (e.g. ``"conditions"``).

    Only the text is checked here; the values themselves are the dataclass's to check.
    """
    types = {f.name: type(f.default) for f in dataclasses.fields(cls)}
    out: dict[str, Any] = {}
    for item in text.split(","):
        key, sep, value = (part.strip() for part in item.partition("="))
        if not sep:
            raise ValueError(f"{what}: expected KEY=VALUE items, got {item!r}")
        if key not in types:
            raise ValueError(f"{what}: unknown {key!r}; expected some of {list(types)}")
        kind = types[key]
        if kind is bool:
            if value not in ("true", "false"):
                raise ValueError(f"{what}: {key} must be true or false, got {value!r}")
            out[key] = value == "true"
        elif kind in (int, float):
            try:
                out[key] = kind(value)
            except ValueError:
                noun = "an integer" if kind is int else "a number"
                raise ValueError(f"{what}: {key} must be {noun}, got {value!r}") from None
        else:
            out[key] = value
    return out
