"""Building a record or a frozen dataclass from a dict of its fields, unknown keys named;
reading a JSON object from a command line."""

from __future__ import annotations

import argparse
import dataclasses
import json
from typing import Any


def from_fields(cls: type, values: dict[str, Any], what: str) -> Any:
    """``cls(**values)`` after refusing keys that are not fields of ``cls``.

    Args:
        cls: a dataclass or a NamedTuple class.
        values: the fields by name.
        what: the setting's name for the error message.

    Raises:
        ValueError: unknown keys, listed with the valid ones.
    """
    valid = (
        [f.name for f in dataclasses.fields(cls)]
        if dataclasses.is_dataclass(cls)
        else list(cls._fields)
    )
    unknown = sorted(set(values) - set(valid))
    if unknown:
        raise ValueError(f"{what}: unknown key(s) {unknown}; valid keys: {valid}")
    return cls(**values)


def json_object(text: str) -> dict[str, Any]:
    """An argparse type: a JSON object (``--env-kwargs``)."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"not JSON ({err}): {text!r}") from err
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object {{...}}, got {text!r}")
    return value
