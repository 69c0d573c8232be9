"""Config errors in the project's style, made from pydantic's.

Every problem is one line that starts with the full key path (``env.danger[1]``,
``ablate.feature_sets[2].dim``), then the bad value and what is allowed, with a
did-you-mean hint for unknown keys and bad choices::

    exp.yaml: 2 config errors:
      - env.rowz: unknown key; allowed: kind, rows, cols, ...; did you mean 'rows'?
      - irl.inner: 'robustt' is not one of best_response, robust; did you mean 'robust'?

pydantic finds the problems (all of them, field by field); :func:`explain` words each one
from its error type, its input and the schema at its key path (:mod:`.schema`). A
validator that finds several problems of its own collects them in :class:`Issues` and
raises them together as one pydantic error that :func:`explain` unfolds again. Values are
shown through :func:`shown`, which bounds the size of what it prints.
"""

from __future__ import annotations

import difflib
import reprlib
from collections.abc import Sequence
from typing import Any

from pydantic import BaseModel, ValidationError
from pydantic_core import PydanticCustomError

from . import schema as _schema

__all__ = ["ConfigError", "Issues", "describe", "explain", "key_path", "lines", "nested",
           "shown", "suggest"]

Loc = tuple[Any, ...]

#: the pydantic error type of :class:`Issues`
_ISSUES = "config_issues"
#: longest value text in a message (longer ones are cut, with "...")
MAX_SHOWN = 80
#: most problems ``str(ConfigError)`` prints (``errors`` keeps every one)
MAX_LINES = 40

_repr = reprlib.Repr()
_repr.maxlevel, _repr.maxlist, _repr.maxtuple, _repr.maxdict = 3, 8, 8, 6
_repr.maxstring, _repr.maxother, _repr.maxlong = 60, 60, 40


class ConfigError(ValueError):
    """An invalid experiment config.

    ``errors`` holds one line per problem, each starting with the full key path
    (``"irl.inner: 'robustt' is not one of best_response, robust"``); ``source`` names where
    the config came from (a file name, ``"<dict>"`` or the class constructed in Python).
    """

    def __init__(self, errors: str | Sequence[str], source: str | None = None) -> None:
        errs = (errors,) if isinstance(errors, str) else tuple(errors)
        super().__init__(errs, source)
        self.errors: tuple[str, ...] = errs
        self.source = source

    def __str__(self) -> str:
        prefix = f"{self.source}: " if self.source else ""
        if len(self.errors) == 1:
            return prefix + self.errors[0]
        items = "".join(f"\n  - {e}" for e in self.errors[:MAX_LINES])
        if len(self.errors) > MAX_LINES:
            items += f"\n  ... and {len(self.errors) - MAX_LINES} more"
        return f"{prefix}{len(self.errors)} config errors:{items}"


# --------------------------------------------------------------------------- wording


def shown(value: Any) -> str:
    """``repr(value)``, bounded: nested and long values are abbreviated with ``...``
    (a billion-laughs list is not expanded to print it)."""
    text = _repr.repr(value)
    return text if len(text) <= MAX_SHOWN else text[: MAX_SHOWN - 3] + "..."


def describe(value: Any) -> str:
    """``"null"``, or the type and (bounded) repr: ``"list [1, 2]"``."""
    return "null" if value is None else f"{type(value).__name__} {shown(value)}"


def suggest(value: Any, choices: Sequence[Any]) -> str:
    """``"; did you mean 'x'?"`` for a close choice, else ``""``."""
    if not isinstance(value, str):
        return ""
    close = difflib.get_close_matches(value, [str(c) for c in choices], n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


def key_path(loc: Loc) -> str:
    """``("env", "danger", 1)`` -> ``"env.danger[1]"``; a key that is not a plain name (an
    empty string, spaces, dots, a number) is quoted: ``env.'my key'``."""
    out = ""
    for part in loc:
        if isinstance(part, int) and not isinstance(part, bool):
            out += f"[{part}]"
            continue
        name = str(part)
        if not (isinstance(part, str) and name.isidentifier()):
            name = repr(part)
        out += f".{name}" if out else name
    return out or "<top level>"


def lines(issues: Sequence[tuple[Loc, str]], prefix: Loc = ()) -> list[str]:
    """``(loc, message)`` pairs as error lines, each path under ``prefix``."""
    return [f"{key_path(prefix + loc)}: {message}" for loc, message in issues]


# --------------------------------------------------------------------------- a validator's own


class Issues:
    """The problems one validator finds, raised together (:meth:`raise_any`).

    Locations are relative to the model the validator belongs to (``("danger", 1)``, or
    ``("features", "joint")`` from a validator of the whole experiment); ``in_field`` says
    the validator is a field validator, whose error pydantic files under the field.
    """

    def __init__(self, *, in_field: bool) -> None:
        self.in_field = in_field
        self.items: list[tuple[Loc, str]] = []

    def add(self, loc: Loc, message: str) -> None:
        self.items.append((tuple(loc), message))

    def __bool__(self) -> bool:
        return bool(self.items)

    def raise_any(self) -> None:
        if self.items:
            raise PydanticCustomError(_ISSUES, "{count} config problems",
                                      {"count": len(self.items), "issues": tuple(self.items),
                                       "up": int(self.in_field)})


def nested(model: type[BaseModel], data: Any, *, also: Sequence[str] = ()) -> Any:
    """Validate ``data`` as ``model`` from inside another validator; its problems are
    reported at their paths below the current key (``also``: further keys the enclosing
    mapping allows, listed for an unknown key)."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        issues = Issues(in_field=False)
        issues.items = explain(exc, model, also=also)
        issues.raise_any()


# --------------------------------------------------------------------------- pydantic's errors

#: pydantic error type -> what was expected (and what a boolean given for it is not)
_EXPECTED: dict[str, tuple[str, str]] = {
    **dict.fromkeys(("int_type", "int_parsing", "int_from_float", "int_parsing_size"),
                    ("an integer", "integers")),
    **dict.fromkeys(("float_type", "float_parsing"), ("a number", "numbers")),
    **dict.fromkeys(("bool_type", "bool_parsing"), ("a boolean (true or false)", "")),
    "string_type": ("a string", ""),
    **dict.fromkeys(("dict_type", "model_type", "model_attributes_type", "mapping_type"),
                    ("a mapping", "")),
    **dict.fromkeys(("list_type", "tuple_type", "iterable_type", "sequence_str"),
                    ("a list", "")),
}
_RANGE = ("greater_than", "greater_than_equal", "less_than", "less_than_equal", "finite_number")

def explain(exc: ValidationError, model: type[BaseModel], *,
            also: Sequence[str] = ()) -> list[tuple[Loc, str]]:
    """Every error of ``exc`` (from validating ``model``) as ``(loc, message)``."""
    root = _schema.of(model)
    out: list[tuple[Loc, str]] = []
    for err in exc.errors(include_url=False):
        loc = tuple(err["loc"])
        if err["type"] == _ISSUES:
            ctx = err["ctx"]
            base = loc[: len(loc) - ctx["up"]]
            out += [(base + sub, message) for sub, message in ctx["issues"]]
        elif err["type"] == "extra_forbidden":
            loc = (*loc[:-1], str(loc[-1]))
            keys = list(_schema.at(root, loc[:-1]).get("properties", {}))
            if not loc[:-1]:
                keys = [*also, *keys]
            out.append((loc, f"unknown key; allowed: {', '.join(keys)}"
                             f"{suggest(loc[-1], keys)}"))
        else:
            out.append((loc, _message(err, _schema.at(root, loc))))
    return out


def _message(err: dict[str, Any], node: dict[str, Any]) -> str:
    kind, value, ctx = err["type"], err.get("input"), err.get("ctx") or {}
    got = describe(value)
    if kind.startswith("config_"):  # raised by this package's own types, already worded
        return err["msg"]
    if kind in _EXPECTED:
        what, not_bool = _EXPECTED[kind]
        hint = f" (booleans are not {not_bool})" if not_bool and isinstance(value, bool) else ""
        return f"expected {what}, got {got}{hint}"
    if kind == "literal_error":
        allowed = _schema.choices(node) or ()
        return (f"{shown(value)} is not one of {', '.join(map(str, allowed))}"
                f"{suggest(value, allowed)}")
    if kind in _RANGE:
        number = float(value) if node.get("type") == "number" and _is_real(value) else value
        return f"{shown(number)} is out of range; must be " \
               f"{_schema.range_text(node) or 'a finite number'}"
    if kind == "too_short":
        return f"must have at least {ctx.get('min_length')} entries, got {ctx.get('actual_length')}"
    if kind == "too_long":
        return f"must have at most {ctx.get('max_length')} entries, got {ctx.get('actual_length')}"
    if kind == "missing":
        return "required"
    if kind in ("value_error", "assertion_error") and "error" in ctx:
        return str(ctx["error"])
    text = err["msg"].replace("Input should be", "expected").replace("Value error, ", "")
    return f"{text}; got {got}"


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)

