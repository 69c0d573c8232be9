"""``adversary``: the state-perturbation adversary nu, a kind of the adversary registry.

The kinds and their keys are declared once, on the adversary classes
(:data:`neural_samm.registry.ADVERSARIES`; each class's ``Params`` is a pydantic model of
its keys). This section reads the registry and never imports the classes: ``kind`` must be
a registered name and the other keys are validated by that kind's ``Params``. A ``Params``
field whose ``json_schema_extra`` is ``{"env": "continuous"}`` is read only on environments
with continuous observations; the experiment refuses it elsewhere unless it is left at its
default (:func:`env_only`).
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    model_serializer,
    model_validator,
)
from pydantic.json_schema import SkipJsonSchema, WithJsonSchema
from pydantic_core import PydanticCustomError

from ..registry import ADVERSARIES
from .base import ConfigModel
from .errors import Issues, nested, shown

__all__ = ["AdversaryConfig", "AdversaryKind", "adversary_keys", "env_only",
           "params_model"]

#: the kind of a section that names none
DEFAULT_KIND = "uniform"


class _NoParams(BaseModel):
    """The keys of a registered kind that declares no ``Params``: none."""

    model_config = ConfigDict(extra="forbid", frozen=True)


def params_model(kind: str) -> type[BaseModel]:
    """The ``Params`` model of a registered adversary kind."""
    return getattr(ADVERSARIES[kind], "Params", _NoParams)


def adversary_keys(kind: str | None = None) -> tuple[str, ...]:
    """The keys of ``adversary`` for ``kind``: ``kind`` and its ``Params``; for ``None``,
    those of every registered kind."""
    kinds = ADVERSARIES.names() if kind is None else (kind,)
    keys = {k: None for name in kinds for k in params_model(name).model_fields}
    return ("kind", *keys)


def env_only(model: type[BaseModel], which: str) -> tuple[str, ...]:
    """The fields of a ``Params`` model marked ``json_schema_extra={"env": which}``:
    ``continuous`` (read on continuous observations only) or ``discrete`` (read on tabular
    SA-MDPs and grid environments only)."""
    return tuple(name for name, f in model.model_fields.items()
                 if isinstance(f.json_schema_extra, dict)
                 and f.json_schema_extra.get("env") == which)



def _not_registered(kind: Any) -> str:
    return (f"{shown(kind)} is not one of {', '.join(ADVERSARIES.names())}"
            f"{ADVERSARIES.suggest(kind)}")


def _registered(kind: Any) -> Any:
    if kind not in ADVERSARIES:
        raise PydanticCustomError("config_choice", "{message}",
                                  {"message": _not_registered(kind)})
    return kind


#: a registered adversary kind (``reproduce.adversaries`` and friends)
AdversaryKind = Annotated[str, BeforeValidator(_registered),
                          WithJsonSchema({"type": "string", "reads": "adversary kind"})]


class AdversaryConfig(ConfigModel):
    """``adversary``: the state-perturbation adversary nu (Appendix B.2 of the paper).

    Written flat: ``{kind: critic, eps: 0.05, pgd_steps: 1}``.

    In Python, :attr:`kind` and :attr:`params` (the kind's validated ``Params`` instance);
    :meth:`options` are the keyword arguments of ``make_adversary(kind, **options)``.
    """

    section: ClassVar[str] = "adversary"

    kind: str = Field(DEFAULT_KIND, description="a kind of the adversary registry "
                                                "(neural_samm.registry.ADVERSARIES)")
    params: SkipJsonSchema[BaseModel] = Field(
        default_factory=lambda: params_model(DEFAULT_KIND)(),
        description="the kind's keys, validated by its Params model")

    @model_validator(mode="wrap")
    @classmethod
    def _flat(cls, data: Any, handler: Any) -> AdversaryConfig:
        if isinstance(data, dict) and not isinstance(data.get("params"), BaseModel):
            keys = dict(data)
            kind = keys.pop("kind", DEFAULT_KIND)
            if kind not in ADVERSARIES:
                issues = Issues(in_field=False)
                issues.add(("kind",), _not_registered(kind))
                issues.raise_any()
            data = {"kind": kind, "params": nested(params_model(kind), keys, also=("kind",))}
        config = handler(data)
        expected = params_model(config.kind)
        if not isinstance(config.params, expected):
            raise PydanticCustomError("config_params", "params: expected {model} for kind "
                                      "{kind}, got {got}",
                                      {"model": expected.__name__, "kind": repr(config.kind),
                                       "got": type(config.params).__name__})
        return config

    @model_serializer(mode="wrap")
    def _write_flat(self, handler: Any, info: Any) -> dict[str, Any]:
        return {"kind": self.kind, **self.params.model_dump(mode=info.mode)}

    def options(self) -> dict[str, Any]:
        """The kind's keys, for ``make_adversary(kind, **options)``."""
        return self.params.model_dump()

    def options_for(self, kind: str) -> dict[str, Any]:
        """The keys to build adversary ``kind`` with in a run of this config: this
        section's for its own kind; for another kind (a sweep, an evaluation under every
        attack), this section's values of the keys that kind also takes (a key means the
        same thing in every kind: ``eps`` is the ball's radius), its defaults for the rest."""
        if kind == self.kind:
            return self.options()
        takes = params_model(kind).model_fields
        return {k: v for k, v in self.options().items() if k in takes}

    def replace(self, **changes: Any) -> AdversaryConfig:
        """A validated copy; a new ``kind`` starts from that kind's defaults."""
        kind = changes.pop("kind", self.kind)
        keys = self.options() if kind == self.kind else {}
        return AdversaryConfig(kind=kind, **{**keys, **changes})
