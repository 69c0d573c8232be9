"""Named kinds: one registry per family of interchangeable pieces (adversaries, ...).

A kind is declared once, by registering its class under its config name; everything that
offers a choice of kinds (the config schema, the jobs, the benchmarks, the docs) reads the
registry instead of keeping its own list. The registry lives at the bottom layer so the
config schema (layer 0) can validate a kind and its keys while the classes themselves live
in their packages (:mod:`neural_samm.adversaries` registers the adversaries when it is
imported; ``import neural_samm`` imports it).

Examples:
    >>> from neural_samm.registry import Registry
    >>> shapes = Registry("shape")
    >>> @shapes.register("square")
    ... class Square:
    ...     pass
    >>> shapes.names(), shapes["square"] is Square
    (('square',), True)
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Iterator
from typing import Generic, TypeVar

__all__ = ["ADVERSARIES", "Registry", "UnknownKindError"]

T = TypeVar("T")


class UnknownKindError(KeyError, ValueError):
    """A name that is not registered; the message lists the registered names."""

    def __str__(self) -> str:  # KeyError would print the repr of the message
        return str(self.args[0])


class Registry(Generic[T]):
    """Kinds by name, in registration order.

    Args:
        what: what a kind is, for messages (``"adversary kind"``).
        named: entries carry their own ``name`` attribute, which must equal the name they
            are registered under.
    """

    def __init__(self, what: str, *, named: bool = False):
        self.what = what
        self.named = named
        self._kinds: dict[str, T] = {}

    def register(self, name: str, obj: T | None = None, *, replace: bool = False
                 ) -> T | Callable[[T], T]:
        """Register ``obj`` under ``name`` (or, without ``obj``, return a decorator).

        Raises:
            ValueError: ``name`` is not a non-empty identifier-like string, or is taken
                (unless ``replace``).
        """
        if not isinstance(name, str) or not name or not name.replace("_", "a").isalnum():
            raise ValueError(f"a {self.what} name must be a non-empty string of letters, "
                             f"digits and underscores; got {name!r}")

        def add(item: T) -> T:
            if self.named and getattr(item, "name", None) != name:
                raise ValueError(f"{self.what} {name!r}: the class's name attribute is "
                                 f"{getattr(item, 'name', None)!r}; they must agree")
            if name in self._kinds and not replace and self._kinds[name] is not item:
                raise ValueError(f"{self.what} {name!r} is already registered "
                                 f"({self._kinds[name]!r})")
            self._kinds[name] = item
            return item

        return add if obj is None else add(obj)

    def unregister(self, name: str) -> T:
        """Remove and return a kind (tests register toy kinds and remove them again)."""
        return self._kinds.pop(self._check(name))

    def names(self) -> tuple[str, ...]:
        """The registered names, in registration order."""
        return tuple(self._kinds)

    def suggest(self, name: object) -> str:
        """``"; did you mean 'x'?"`` for a close registered name, else ``""``."""
        if not isinstance(name, str):
            return ""
        close = difflib.get_close_matches(name, list(self._kinds), n=1)
        return f"; did you mean {close[0]!r}?" if close else ""

    def _check(self, name: object) -> str:
        if not isinstance(name, str) or name not in self._kinds:
            raise UnknownKindError(f"{self.what} must be one of {', '.join(self._kinds)}; "
                                   f"got {name!r}{self.suggest(name)}")
        return name

    def __getitem__(self, name: str) -> T:
        return self._kinds[self._check(name)]

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name in self._kinds

    def __iter__(self) -> Iterator[str]:
        return iter(tuple(self._kinds))

    def __len__(self) -> int:
        return len(self._kinds)

    def items(self) -> tuple[tuple[str, T], ...]:
        return tuple(self._kinds.items())

    def __repr__(self) -> str:
        return f"Registry({self.what!r}: {', '.join(self._kinds)})"


#: Adversary kinds (``adversary.kind``): :class:`neural_samm.adversaries.Adversary`
#: subclasses, registered by :mod:`neural_samm.adversaries.registry`.
ADVERSARIES: Registry = Registry("adversary kind", named=True)
