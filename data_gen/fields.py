"""Options written as comma-separated fields on the command line ('iterations=8,tolerance=1e-6')."""

from __future__ import annotations

import dataclasses
from typing import Any


def parse_fields(text: str, cls: type, what: str, floats: tuple[str, ...]) -> dict[str, Any]:
    """The keyword arguments of dataclass `cls` that `text` sets ('' or 'default': none): fields named in
    `floats` as floats, the others as ints. ValueError naming `what` for an unknown field or a bad number."""
    fields: dict[str, Any] = {}
    names = [f.name for f in dataclasses.fields(cls)]
    for part in ([] if text in ("", "default") else text.split(",")):
        name, sep, value = part.strip().partition("=")
        if not sep or name not in names:
            raise ValueError(f"{what} {text!r}: expected name=value fields, names {', '.join(names)}")
        try:
            fields[name] = float(value) if name in floats else int(value)
        except ValueError:
            raise ValueError(f"{what} {text!r}: {name} must be a number, got {value!r}") from None
    return fields
