"""The value types config keys are declared with.

Numbers are strict (a boolean is not an integer, ``"3"`` is not a number, ``2.5`` is not
an integer; an integer is a valid float and becomes one) and finite. Lists are tuples
once validated, and a list key says what it holds when given something else
(``env.danger: expected a list of cells [[row, col], ...], got str 'none'``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any

from pydantic import AfterValidator, BeforeValidator, Field, Strict
from pydantic_core import PydanticCustomError

from .errors import describe

__all__ = ["MAX_EPISODES", "MAX_ITERATIONS", "MAX_SEED", "MAX_SIDE", "MAX_STEPS", "Bool", "Cell",
           "Float", "Int", "NonEmptyStr", "NonNegInt", "PosInt", "distinct", "listed"]

#: Upper bounds of the sizes a config may ask for (a typo such as ``iterations: 1e24`` or
#: ``rows: 1000000000`` is refused instead of hanging or allocating exabytes; the exact
#: operators are measured up to 1000 x 1000 grids, docs/results.md).
MAX_SIDE = 2_000
MAX_ITERATIONS = 100_000
MAX_EPISODES = 10_000_000
MAX_STEPS = 1_000_000
MAX_SEED = 2**63 - 1

Int = Annotated[int, Strict()]
NonNegInt = Annotated[int, Strict(), Field(ge=0)]
PosInt = Annotated[int, Strict(), Field(ge=1)]
Float = Annotated[float, Strict(), Field(allow_inf_nan=False)]
Bool = Annotated[bool, Strict()]


def _non_empty(value: Any) -> Any:
    if not isinstance(value, str) or not value.strip():
        raise PydanticCustomError("config_string", "expected a non-empty string, got {got}",
                                  {"got": describe(value)})
    return value


NonEmptyStr = Annotated[str, BeforeValidator(_non_empty)]


def listed(what: str, *, length: int | None = None, min_length: int = 0,
           empty: str | None = None) -> BeforeValidator:
    """A list key holding ``what`` (``"a cell [row, col]"``): anything that is not a list
    (or tuple, or array-like with ``tolist``) of ``length`` / at least ``min_length``
    entries gets ``expected <what>, got ...``; ``empty`` words the error of an empty one."""

    def check(value: Any) -> Any:
        if hasattr(value, "tolist") and not isinstance(value, (list, tuple, str, bytes)):
            value = value.tolist()  # numpy arrays, torch tensors
        bad = isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (list, tuple))
        if not bad and (len(value) < min_length or (length is not None and len(value) != length)):
            bad = True
        if bad:
            raise PydanticCustomError("config_shape", "expected {what}, got {got}",
                                      {"what": what, "got": describe(value)})
        if empty is not None and not value:
            raise PydanticCustomError("config_empty", empty)
        return value

    return BeforeValidator(check)


def _distinct(value: tuple) -> tuple:
    if len(set(value)) != len(value):
        raise PydanticCustomError("config_distinct", "lists an entry twice: {entries}",
                                  {"entries": str(list(value))})
    return value


#: a list whose entries must differ
distinct = AfterValidator(_distinct)

Cell = Annotated[tuple[Int, Int], listed("a cell [row, col]", length=2)]
