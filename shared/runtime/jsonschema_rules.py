"""The rules Foxglove and Lichtblick apply to a ``jsonschema`` channel schema, in Python.

Foxglove (and Lichtblick, its open-source continuation) turn a JSON Schema into message
definitions before they show a JSON topic (``parseJsonSchema`` in their ``mcap-support``
package). A schema it cannot turn into definitions drops the whole topic with an error such
as "Unsupported type undefined for schema". :func:`foxglove_schema_problems` applies the same
rules, so a test or ``hexfault mcap info --verify`` can tell before a user opens the file:

- the root, and every nested object, has ``"type": "object"`` and a ``properties`` map;
- every property has ``oneOf`` made only of numeric ``const`` alternatives, or exactly one
  ``type`` out of ``boolean``, ``string``, ``number``, ``integer``, ``object``, ``array``
  (no type list, no ``null``, no ``const`` without ``type``);
- a ``string`` has no ``contentEncoding`` other than ``base64``;
- an ``array`` has ``items`` with one ``type`` out of ``boolean``, ``string`` (without
  ``contentEncoding``), ``number``, ``integer``, ``object``.
"""

from __future__ import annotations

import json
from typing import Any

_SCALARS = ("boolean", "string", "number", "integer")


def foxglove_schema_problems(schema: Any, name: str = "schema") -> list[str]:
    """Every reason Foxglove's JSON-Schema parser would reject ``schema`` (empty: accepted).

    ``schema`` is the decoded JSON Schema (a dict) or its bytes/str.
    """
    if isinstance(schema, (bytes, bytearray, str)):
        try:
            schema = json.loads(schema)
        except ValueError as exc:
            return [f"{name}: not JSON: {exc}"]
    problems: list[str] = []
    _object(schema, name, problems)
    return problems


def _object(schema: Any, path: str, problems: list[str]) -> None:
    if not isinstance(schema, dict) or schema.get("type") != "object":
        got = schema.get("type") if isinstance(schema, dict) else type(schema).__name__
        problems.append(f'{path}: expected "type": "object", got {json.dumps(got)}')
        return
    props = schema.get("properties")
    if not isinstance(props, dict):
        problems.append(f"{path}: an object needs a properties map")
        return
    for field, sub in props.items():
        here = f"{path}.{field}"
        if not isinstance(sub, dict):
            problems.append(f"{here}: property schema is not an object")
            continue
        if "oneOf" in sub:
            alts = sub["oneOf"]
            if not (isinstance(alts, list) and all(
                    isinstance(a, dict) and isinstance(a.get("const"), (int, float))
                    and not isinstance(a.get("const"), bool) for a in alts)):
                problems.append(f"{here}: oneOf alternatives must have number values")
            continue
        kind = sub.get("type")
        if kind == "string":
            if sub.get("contentEncoding") not in (None, "base64"):
                problems.append(f"{here}: unsupported contentEncoding "
                                f"{json.dumps(sub['contentEncoding'])}")
        elif kind in ("boolean", "number", "integer"):
            pass
        elif kind == "object":
            _object(sub, here, problems)
        elif kind == "array":
            items = sub.get("items")
            item_kind = items.get("type") if isinstance(items, dict) else None
            if item_kind == "object":
                _object(items, here, problems)
            elif item_kind not in _SCALARS:
                problems.append(f"{here}: unsupported type {_js(item_kind)} for array item")
            elif item_kind == "string" and items.get("contentEncoding") is not None:
                problems.append(f"{here}: unsupported contentEncoding for array item")
        else:
            problems.append(f"{here}: unsupported type {_js(kind)}")


def _js(value: Any) -> str:
    """``JSON.stringify`` of a value as Foxglove's message prints it (absent: ``undefined``)."""
    return "undefined" if value is None else json.dumps(value)
