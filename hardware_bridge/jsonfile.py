"""Strict reading of the JSON contracts (profiles, motor configs).

Python's `json` accepts `NaN` and `Infinity` silently; a torque of NaN must never reach the motor,
so non-finite numbers are found and reported with their field path. Schema violations are reduced
to the single most relevant error, with its field path, on one line.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import jsonschema
import jsonschema.exceptions

from hardware_bridge.errors import BadInputError


def field_path(parts) -> str:
    """`['params', 'D2']` → `params.D2`; list indices as `[i]`."""
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out or "(top level)"


def read_json(path: str | Path) -> Any:
    """Parse a JSON file; raise `BadInputError` for a missing file, bad JSON or non-finite numbers."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BadInputError("file", "no such file", str(path)) from None
    except IsADirectoryError:
        raise BadInputError("file", "is a directory, not a JSON file", str(path)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BadInputError("file", f"cannot read: {exc}", str(path)) from None
    try:
        doc = json.loads(text, parse_constant=lambda name: float(name.replace("Infinity", "inf")))
    except json.JSONDecodeError as exc:
        raise BadInputError(
            "file", f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}", str(path)
        ) from None
    bad = find_non_finite(doc)
    if bad is not None:
        field, value = bad
        raise BadInputError(
            field, f"non-finite number {value!r} (NaN/Infinity are not allowed)", str(path)
        )
    return doc


def find_non_finite(doc: Any, parts=()) -> tuple[str, float] | None:
    """First non-finite float in a parsed JSON document, as (field path, value)."""
    if isinstance(doc, float) and not math.isfinite(doc):
        return field_path(parts), doc
    if isinstance(doc, dict):
        for key, value in doc.items():
            found = find_non_finite(value, (*parts, key))
            if found:
                return found
    if isinstance(doc, list):
        for i, value in enumerate(doc):
            found = find_non_finite(value, (*parts, i))
            if found:
                return found
    return None


def validate_against(schema: dict, doc: Any) -> None:
    """Validate `doc` against `schema`; raise the most relevant error as a `BadInputError`."""
    validator = jsonschema.Draft202012Validator(schema)
    error = jsonschema.exceptions.best_match(validator.iter_errors(doc))
    if error is None:
        return
    parts = list(error.absolute_path)
    if error.validator == "required":
        # jsonschema reports a missing key at its parent; name the key itself.
        missing = error.message.split("'")[1] if "'" in error.message else "?"
        raise BadInputError(field_path([*parts, missing]), "required field is missing")
    if error.validator == "additionalProperties":
        # "Additional properties are not allowed ('D9' was unexpected)": name the field itself.
        names = error.message.split("'")[1::2]
        if names:
            raise BadInputError(
                field_path([*parts, names[0]]),
                "unexpected field (not allowed here; check the spelling and the family)",
            )
        raise BadInputError(field_path(parts), _short(error.message))
    raise BadInputError(field_path(parts), _short(error.message))


def _short(message: str, limit: int = 200) -> str:
    message = " ".join(message.split())
    return message if len(message) <= limit else message[: limit - 3] + "..."
