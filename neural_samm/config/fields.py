"""The value types config keys are declared with.

Numbers are strict (a boolean is not an integer, ``"3"`` is not a number, ``2.5`` is not
an integer; an integer is a valid float and becomes one) and finite. Lists are tuples
once validated, and a list key says what it holds when given something else
(``env.danger: expected a list of cells [[row, col], ...], got str 'none'``).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Annotated, Any

from pydantic import AfterValidator, BeforeValidator, Field, Strict
from pydantic_core import PydanticCustomError

from .errors import describe

__all__ = ["MAX_DEMO_STEPS", "MAX_EPISODES", "MAX_ITERATIONS", "MAX_LAYERS", "MAX_PARAMETERS",
           "MAX_PRETRAIN_EPISODES", "MAX_SEED", "MAX_SIDE", "MAX_STEPS", "MAX_TABLE_ENTRIES",
           "MAX_WIDTH", "Bool", "Cell", "Float", "Int", "NonEmptyStr", "NonNegInt", "PosInt",
           "distinct", "listed", "parameter_count"]

#: Upper bounds of the sizes a config may ask for (a typo such as ``iterations: 1e24`` or
#: ``rows: 1000000000`` is refused instead of hanging or allocating exabytes), chosen from
#: what a 2-core, 24 GiB machine does in about a day: the exact operators are measured up to
#: 1000 x 1000 grids (docs/results.md), a pretraining step of the default encoder takes
#: ~0.2 s, a sampled demonstration step ~70 bytes.
MAX_SIDE = 2_000
#: IRL iterations, inner restarts, and optimiser steps (mce, pretraining, joint updates).
MAX_ITERATIONS = 100_000
MAX_EPISODES = 10_000_000
MAX_STEPS = 1_000_000
#: Sampled demonstration steps in all (episodes x max_steps; ~7 GB at the peak).
MAX_DEMO_STEPS = 100_000_000
#: Exploration episodes of a learned encoder's pretraining (30 steps each).
MAX_PRETRAIN_EPISODES = 100_000
#: Widths of a network layer (hidden layers, the number of learned features) and layers.
MAX_WIDTH = 4_096
MAX_LAYERS = 16
#: Parameters of a network (200 MB in float32).
MAX_PARAMETERS = 50_000_000
#: Entries of one table over all states or samples (observations, features, pretraining
#: data): 2^30, 4 GiB in float32.
MAX_TABLE_ENTRIES = 2**30
MAX_SEED = 2**63 - 1


def parameter_count(widths: tuple[int, ...]) -> int:
    """Weights and biases of the fully connected layers ``widths[0] -> widths[1] -> ...``."""
    return sum(a * b + b for a, b in itertools.pairwise(widths))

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
