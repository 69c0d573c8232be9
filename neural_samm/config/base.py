"""The base of every config model: frozen, no unknown keys, errors as :class:`ConfigError`."""

from __future__ import annotations

from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, ValidationError

from .errors import ConfigError, explain, lines, suggest

__all__ = ["ConfigModel"]


class ConfigModel(BaseModel):
    """A frozen, hashable config model that refuses unknown keys.

    Constructed in Python (``EnvConfig(rows=1)``) it raises :class:`ConfigError` with the
    lines of :mod:`.errors`, paths starting at :attr:`section`; validated from a mapping by
    the enclosing model, its problems are reported by that model. :meth:`replace` is the
    validated copy (``model_copy(update=...)`` does not validate).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    #: the key path of this model in an experiment config (``"env"``), for its messages
    section: ClassVar[str] = ""

    def __init__(self, /, **data: Any) -> None:
        try:
            super().__init__(**data)
        except ValidationError as exc:
            cls = type(self)
            prefix = (cls.section,) if cls.section else ()
            source = None if cls.section == cls.__name__ else cls.__name__
            raise ConfigError(lines(explain(exc, cls), prefix), source) from None

    # This __init__ validates exactly as BaseModel's (it only re-words the error), so mark
    # it the way pydantic marks RootModel's: nested models are then validated inside the
    # enclosing model, not through this __init__, and report their errors at their paths.
    __init__.__pydantic_base_init__ = True  # type: ignore[attr-defined]

    def replace(self, **changes: Any):
        """A copy with ``changes`` applied, validated again (raises :class:`ConfigError`)."""
        cls = type(self)
        unknown = [k for k in changes if k not in cls.model_fields]
        if unknown:
            keys = list(cls.model_fields)
            raise ConfigError([f"{cls.section or cls.__name__}.{k}: no field of that name; "
                               f"allowed: {', '.join(keys)}{suggest(k, keys)}" for k in unknown],
                              cls.__name__)
        return cls(**{**{k: getattr(self, k) for k in cls.model_fields}, **changes})
