"""``reproduce`` and ``ablate``: the grids of the paper reproduction and the feature ablation."""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

from pydantic import ConfigDict, Field, field_validator, model_serializer, model_validator
from pydantic_core import PydanticCustomError

from .adversary import AdversaryKind
from .base import ConfigModel
from .errors import describe, nested
from .features import LEARNED_KEYS, FeaturesConfig
from .fields import MAX_EPISODES, MAX_ITERATIONS, MAX_STEPS, NonEmptyStr, PosInt, distinct, listed
from .irl import IRLMethod

__all__ = ["DEFAULT_FEATURE_SETS", "REPRODUCE_VARIANTS", "AblateConfig", "FeatureSet",
           "ReproduceConfig"]

AdversaryKinds = Annotated[tuple[AdversaryKind, ...],
                           listed("a list of adversary kinds",
                                  empty="must be a non-empty list of adversary kinds"), distinct]
IRLMethods = Annotated[tuple[IRLMethod, ...],
                       listed("a list of IRL methods",
                              empty="must be a non-empty list of IRL methods"), distinct]

#: SAMM-IRL variants of the reproduction (``reproduce.variants``): name -> the ``irl`` keys
#: the variant sets (every other ``irl`` key as configured). ``as_written`` is the paper's
#: Algorithm 3 as written: the max-margin QP of step 7 and the last w.
ReproduceVariant = Literal["as_written"]
REPRODUCE_VARIANTS: dict[str, dict[str, str]] = {
    "as_written": {"qp": "max_margin", "select": "last"},
}


class ReproduceConfig(ConfigModel):
    """``reproduce``: the grid of the paper reproduction (Table 1b and friends).

    Every ``adversaries`` x ``methods`` x ``seeds`` cell is run twice: with the ``demos``
    setting of the config (the default: exact expectations) and with sampled
    demonstrations of ``sampled_episodes`` trajectories of ``sampled_max_steps`` steps
    (the paper's Table 3 sizes). Each of ``variants`` adds SAMM-IRL with some ``irl`` keys
    changed as its own method (key ``samm_<variant>`` in ``summary.json`` and ``cells.json``,
    its own column of Table 1b).
    """

    section: ClassVar[str] = "reproduce"

    adversaries: AdversaryKinds = Field(("uniform", "rs", "critic", "optimal"),
                                        description="the experts' adversaries")
    methods: IRLMethods = Field(("samm", "max_margin"), description="the IRL methods compared")
    variants: Annotated[tuple[ReproduceVariant, ...],
                        listed("a list of SAMM-IRL variants"), distinct] = Field(
        ("as_written",),
        description="SAMM-IRL variants run beside methods, each its own method in the "
                    "tables and metrics (key samm_ and its name: samm_as_written, label "
                    "'samm (Alg. 3 as written)'): as_written is the paper's "
                    "Algorithm 3 as written (irl.qp=max_margin, irl.select=last, every other "
                    "irl key as configured); [] runs none")
    seeds: PosInt = Field(3, le=MAX_ITERATIONS, description="seeds seed..seed+seeds-1")
    sampled_episodes: PosInt = Field(500, le=MAX_EPISODES,
                                     description="demonstrations of the sampled setting "
                                                      "(Table 3)")
    sampled_max_steps: PosInt = Field(100, le=MAX_STEPS,
                                      description="steps per sampled demonstration")
    table2_adversary: AdversaryKind = Field("uniform", description="the adversary of Table 2")


def _learned_name(f: FeaturesConfig) -> str:
    parts = [f"learned_{f.encoder}_{f.observation}"]
    if f.dim != 8:
        parts.append(f"d{f.dim}")
    if f.pretrain != "none":
        parts.append(f.pretrain)
    if f.spectral_norm:
        parts.append("sn")
    if f.joint:
        parts.append("joint")
    return "_".join(parts)


class FeatureSet(ConfigModel):
    """One named learner feature map of an ablation (an ``ablate.feature_sets`` entry).

    Written as a kind string (``"paper_grid[-danger]"``) or a flat mapping of ``features``
    keys with an optional ``name`` (default: the kind, or ``learned_<encoder>_<obs>`` plus
    ``_d<dim>``, ``_<pretrain>``, ``_sn``, ``_joint``).
    """

    section: ClassVar[str] = "feature_set"
    model_config = ConfigDict(json_schema_extra={"reads": "feature set (a kind or a mapping)"})

    name: NonEmptyStr
    features: FeaturesConfig

    @model_validator(mode="before")
    @classmethod
    def _from_flat(cls, data: Any) -> Any:
        if isinstance(data, str):
            data = {"kind": data}
        if not isinstance(data, dict):
            if isinstance(data, FeatureSet):
                return data
            raise PydanticCustomError(
                "config_shape", "expected a feature kind such as 'paper_grid[-danger]' or a "
                "mapping of features keys (plus an optional name), got {got}",
                {"got": describe(data)})
        if "features" in data:  # {name, features} from Python
            return data
        keys = dict(data)
        name = keys.pop("name", None)
        features = nested(FeaturesConfig, keys, also=("name",))
        if name is None:
            name = features.kind if not features.learned else _learned_name(features)
        return {"name": name, "features": features}

    @model_serializer(mode="wrap")
    def _write_flat(self, handler: Any, info: Any) -> dict[str, Any]:
        """A handcrafted set as its kind (and any non-default key); a learned set with every
        learned key written out, so the file keeps its meaning if the defaults change."""
        keys = self.features.model_dump(mode=info.mode)
        defaults = FeaturesConfig().model_dump(mode=info.mode)
        learned = set(LEARNED_KEYS) if self.features.learned else set()
        return {"name": self.name,
                **{k: v for k, v in keys.items()
                   if k == "kind" or k in learned or v != defaults[k]}}


#: The default ablation: each paper feature left out, all five, one-hot, the default learned
#: features, and an MLP on coords with and without autoencoder pretraining, with and without
#: spectral norm.
DEFAULT_FEATURE_SETS: tuple[str | dict[str, Any], ...] = (
    "paper_grid",
    *(f"paper_grid[-{n}]" for n in ("goal", "horizontal", "vertical", "danger", "boundary")),
    "one_hot",
    {"kind": "learned"},
    {"kind": "learned", "encoder": "mlp", "dim": 8, "pretrain": "none"},
    {"kind": "learned", "encoder": "mlp", "dim": 8, "pretrain": "autoencoder",
     "pretrain_steps": 300},
    {"kind": "learned", "encoder": "mlp", "dim": 8, "pretrain": "none", "spectral_norm": True},
    {"kind": "learned", "encoder": "mlp", "dim": 8, "pretrain": "autoencoder",
     "pretrain_steps": 300, "spectral_norm": True},
)


class AblateConfig(ConfigModel):
    """``ablate``: the feature-ablation grid (``neural-samm ablate``).

    Every ``feature_sets`` x ``adversaries`` x ``seeds`` x ``methods`` cell runs the
    config's pipeline with the learner's ``features`` section replaced by the feature set
    (the true reward stays on the config's own ``features.true_kind``).
    """

    section: ClassVar[str] = "ablate"

    feature_sets: Annotated[tuple[FeatureSet, ...],
                            listed("a list of feature sets",
                                   empty="must be a non-empty list of feature sets")] = Field(
        default_factory=lambda: tuple(FeatureSet.model_validate(x)
                                      for x in DEFAULT_FEATURE_SETS),
        description="feature kinds ('paper_grid[-danger]') or mappings of features keys "
                    "with an optional name; names must be unique")
    adversaries: AdversaryKinds = Field(("uniform", "rs", "critic"),
                                        description="the experts' adversaries")
    methods: IRLMethods = Field(("samm", "max_margin"), description="the IRL methods compared")
    seeds: PosInt = Field(3, le=MAX_ITERATIONS, description="seeds seed..seed+seeds-1")

    @field_validator("feature_sets")
    @classmethod
    def _unique_names(cls, sets: tuple[FeatureSet, ...]) -> tuple[FeatureSet, ...]:
        names = [fs.name for fs in sets]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise PydanticCustomError("config_names", "names must be unique; repeated: "
                                      "{repeated} (give each entry a name)",
                                      {"repeated": ", ".join(repeated)})
        return sets
