"""Reading the declared schema: a model's JSON schema, walked by a key path.

The error messages (:mod:`.errors`) and the generated reference (:mod:`.reference`) both
describe a key from the same place: the JSON schema pydantic derives from the models
(types, ``enum`` choices, ``minimum`` / ``exclusiveMaximum`` bounds, ``prefixItems`` of
fixed-length lists).
"""

from __future__ import annotations

import functools
from typing import Any

from pydantic import BaseModel

__all__ = ["at", "choices", "of", "range_text", "resolve"]


@functools.cache
def of(model: type[BaseModel]) -> dict[str, Any]:
    """The validation JSON schema of ``model`` (cached per class)."""
    return model.model_json_schema()


def resolve(root: dict[str, Any], node: dict[str, Any]) -> dict[str, Any]:
    """``node`` with ``$ref`` followed and a nullable ``anyOf`` reduced to its non-null arm."""
    for _ in range(32):  # bounded: a schema has no reference cycles at one place
        if "$ref" in node:
            name = node["$ref"].rsplit("/", 1)[-1]
            node = {**root.get("$defs", {}).get(name, {}),
                    **{k: v for k, v in node.items() if k != "$ref"}}
        elif "anyOf" in node:
            arms = [a for a in node["anyOf"] if a.get("type") != "null"]
            if len(arms) != 1:
                return node
            node = {**arms[0], **{k: v for k, v in node.items() if k != "anyOf"}}
        else:
            return node
    return node


def at(root: dict[str, Any], loc: tuple[str | int, ...]) -> dict[str, Any]:
    """The schema of the value at ``loc`` (``("env", "danger", 1)``); ``{}`` if unknown."""
    node = resolve(root, root)
    for part in loc:
        if isinstance(part, str):
            node = node.get("properties", {}).get(part)
        else:
            prefix = node.get("prefixItems")
            node = prefix[part] if prefix and part < len(prefix) else node.get("items")
        if not isinstance(node, dict):
            return {}
        node = resolve(root, node)
    return node


def choices(node: dict[str, Any]) -> tuple[Any, ...] | None:
    """The allowed values of a choice (``Literal``) key, or ``None``."""
    if "enum" in node:
        return tuple(node["enum"])
    if "const" in node:
        return (node["const"],)
    return None


def _num(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def range_text(node: dict[str, Any]) -> str | None:
    """``"in [0, 1)"``, ``"> 0"``, ``"an integer >= 2"``: a number's bounds; ``None`` if it
    has none."""
    low = next(((node[k], k == "exclusiveMinimum") for k in ("minimum", "exclusiveMinimum")
                if k in node), None)
    high = next(((node[k], k == "exclusiveMaximum") for k in ("maximum", "exclusiveMaximum")
                 if k in node), None)
    integer = node.get("type") == "integer"
    if low is not None and high is not None:
        left, right = "([" [not low[1]], ")]" [not high[1]]
        text = f"in {left}{_num(low[0])}, {_num(high[0])}{right}"
    elif low is not None:
        text = f"{'>' if low[1] else '>='} {_num(low[0])}"
    elif high is not None:
        text = f"{'<' if high[1] else '<='} {_num(high[0])}"
    else:
        return None
    return f"an integer {text}" if integer else text
