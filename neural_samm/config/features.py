"""``features``: the learner's reward feature map phi(s), and the true reward's features."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING, Annotated, ClassVar, Literal, get_args

from pydantic import Field, ValidationInfo, field_validator, model_validator
from pydantic_core import PydanticCustomError

from .base import ConfigModel
from .errors import Issues, describe, shown, suggest
from .fields import (
    MAX_ITERATIONS,
    MAX_LAYERS,
    MAX_PARAMETERS,
    MAX_PRETRAIN_EPISODES,
    MAX_SIDE,
    MAX_WIDTH,
    Bool,
    Float,
    NonNegInt,
    PosInt,
    listed,
    parameter_count,
)

if TYPE_CHECKING:
    from .env import EnvConfig

__all__ = ["FEATURE_DIMS", "FEATURE_KINDS", "LEARNED_ENCODER_OBS", "LEARNED_KEYS",
           "OBSERVATION_KINDS", "PAPER_GRID_NUM_FEATURES", "PRETRAIN_OBJECTIVES",
           "TRUE_FEATURE_KINDS", "FeaturesConfig", "feature_dim"]

#: Reward feature maps (``features.kind``); handcrafted kinds also take a subset in brackets.
FEATURE_KINDS: tuple[str, ...] = ("paper_grid", "one_hot", "rbf", "learned")
#: Handcrafted feature kinds a true reward can be defined on (``features.true_kind``).
TrueFeatureKind = Literal["auto", "paper_grid", "one_hot", "rbf"]
TRUE_FEATURE_KINDS: tuple[str, ...] = get_args(TrueFeatureKind)
#: Learned encoders and the observation modes each reads (first: the default).
LEARNED_ENCODER_OBS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {"mlp": ("coords", "one_hot"), "cnn": ("image",), "local": ("image",),
     "coord": ("image",)})
Encoder = Literal["mlp", "cnn", "local", "coord"]
#: Observation modes of a grid state.
ObservationKind = Literal["coords", "one_hot", "image"]
OBSERVATION_KINDS: tuple[str, ...] = get_args(ObservationKind)
#: Self-supervised pretraining objectives (``features.pretrain``).
PretrainObjective = Literal["none", "autoencoder", "dynamics", "neighbourhood", "presence",
                            "rewards", "reward_rule"]
PRETRAIN_OBJECTIVES: tuple[str, ...] = get_args(PretrainObjective)
#: Objectives that can train across the pretrain layouts of a family
#: (``pretrain_on: family``); the reward objectives (those layouts' known rewards) train only
#: there: ``rewards`` with a readout per layout, ``reward_rule`` with one readout shared by all.
ACROSS_OBJECTIVES: tuple[str, ...] = ("presence", "rewards", "reward_rule")
REWARD_OBJECTIVES: tuple[str, ...] = ("rewards", "reward_rule")
#: Objectives whose targets are the image window of radius ``pretrain_radius`` around the agent.
NEIGHBOURHOOD_OBJECTIVES: tuple[str, ...] = ("neighbourhood", "presence")
PretrainOn = Literal["auto", "layout", "family"]
#: Encoders that read layouts of any size (they can be trained across a family).
SIZE_AGNOSTIC_ENCODERS: tuple[str, ...] = ("coord",)
#: The keys only a learned encoder reads (they must stay at their defaults otherwise).
LEARNED_KEYS = ("encoder", "obs", "dim", "hidden", "spectral_norm", "pretrain",
                "pretrain_on", "pretrain_weights", "pretrain_steps", "pretrain_episodes",
                "pretrain_radius", "joint", "joint_steps", "joint_lr")

#: Number of features of the paper's grid feature map (goal reached, horizontal and vertical
#: direction to the goal, danger zone, boundary proximity).
PAPER_GRID_NUM_FEATURES = 5

#: Feature kind -> number of features on an environment (``None`` when the kind's size
#: depends on an environment that is not known, i.e. given as ``None``). A kind missing here
#: has no length check on ``true_weights``.
FEATURE_DIMS: Mapping[str, Callable[[EnvConfig | None], int | None]] = MappingProxyType(
    {
        "paper_grid": lambda env: PAPER_GRID_NUM_FEATURES,
        "one_hot": lambda env: None if env is None or env.is_family else env.rows * env.cols,
        "rbf": lambda env: 9,  # the default 3 x 3 lattice of centres
    }
)


def feature_dim(kind: str, env: EnvConfig | None) -> int | None:
    """Number of reward features of feature map ``kind`` on ``env``; ``None`` if not known."""
    fn = FEATURE_DIMS.get(kind)
    return None if fn is None else fn(env)


class FeaturesConfig(ConfigModel):
    """``features``: the learner's reward feature map phi(s) (``paper_grid``: the paper's 5).

    ``kind`` is a handcrafted map, optionally a subset (``paper_grid[-danger]`` drops a
    feature, ``paper_grid[goal,danger]`` keeps those), or ``learned``: an encoder over
    observations, frozen at its seeded random initialisation, pretrained on this layout's
    uniform-random exploration episodes of 30 steps or across the ``layouts.pretrain``
    layouts of its family, and optionally trained jointly inside SAMM-IRL
    (``docs/neural.md``). The encoder's seed is the run's seed. The keys and their ranges
    are in ``docs/config.md``.

    ``{kind: learned}`` alone is the setting chosen on the tune layouts of the layout
    families (``docs/neural.md``): a ``coord`` encoder of 3 features trained for 400 steps
    across the family's pretrain layouts so that one linear readout, shared by every layout,
    gives their known rewards (``pretrain: reward_rule``); on the tune layouts it was best
    with ``irl.method: sa_mce``.
    """

    section: ClassVar[str] = "features"

    kind: str = Field("paper_grid", description="the learner's features: paper_grid | one_hot "
                      "| rbf (optionally a subset [names] or [-names]) | learned (an encoder)")
    true_kind: TrueFeatureKind = Field(
        "auto", description="the handcrafted features of the true reward phi_true . "
                            "true_weights; auto: kind itself for a plain handcrafted kind, "
                            "else paper_grid (must be auto on an objectworld)")
    encoder: Encoder = Field("coord", description="learned only: mlp (reads coords or one_hot), "
                                                  "cnn, local or coord (read the image; coord "
                                                  "reads any layout size)")
    obs: Literal[("auto", *OBSERVATION_KINDS)] = Field(
        "auto", description="learned only: the observation the encoder reads (auto: the "
                            "encoder's first)")
    dim: PosInt = Field(3, le=MAX_WIDTH, description="learned only: number of features")
    hidden: Annotated[tuple[Annotated[PosInt, Field(le=MAX_WIDTH)], ...],
                      listed("a non-empty list of layer widths", min_length=1),
                      Field(max_length=MAX_LAYERS)] = Field(
        (64, 64), description=f"learned only: MLP layer widths (at most {MAX_LAYERS} layers; "
                              f"with the output layer at most {MAX_PARAMETERS:,} parameters)")
    spectral_norm: Bool = Field(False, description="learned only: spectral-normalised layers "
                                                   "(a certified Lipschitz bound)")
    pretrain: PretrainObjective = Field(
        "reward_rule", description="learned only: pretraining objective (none: frozen at its "
                                   "random initialisation; rewards: the pretrain layouts' known "
                                   "rewards in the features' span, across layouts only; "
                                   "reward_rule: the same with one readout shared by every "
                                   "layout)")
    pretrain_on: PretrainOn = Field(
        "auto", description="learned only: pretrain on this layout's exploration data or "
                            "across the layouts.pretrain layouts of its family (auto: family for "
                            "rewards, layout otherwise)")
    pretrain_weights: Annotated[tuple[Float, ...], listed("a list of numbers")] | None = Field(
        None, description="learned only, pretrain rewards: the pretrain layouts' reward weights "
                          "on the true features (null: true_weights); another rule measures "
                          "the encoder off its training family")
    pretrain_steps: PosInt = Field(400, le=MAX_ITERATIONS,
                                   description="learned only: Adam steps of pretraining")
    pretrain_episodes: PosInt = Field(200, le=MAX_PRETRAIN_EPISODES,
                                      description="learned only: exploration episodes of "
                                                  "pretraining data")
    pretrain_radius: NonNegInt = Field(
        3, le=MAX_SIDE, description="learned only: image window (cells) of neighbourhood / "
                                    "presence")
    joint: Bool = Field(False, description="learned only: train the encoder inside the IRL "
                                           "run: with SAMM-IRL by the joint objective (needs "
                                           "irl.adversary_mode fixed), with mce / sa_mce by "
                                           "the visitation gradient (Deep MaxEnt IRL)")
    joint_steps: PosInt = Field(20, le=MAX_ITERATIONS,
                                description="learned only: Adam steps after each QP step "
                                            "(SAMM-IRL)")
    joint_lr: Float = Field(0.01, gt=0, description="learned only: learning rate of joint "
                                                    "training")

    @field_validator("kind", mode="before")
    @classmethod
    def _known_kind(cls, kind: object) -> str:
        if not isinstance(kind, str) or not kind.strip():
            raise PydanticCustomError("config_string", "expected a non-empty string, got "
                                      "{got}", {"got": describe(kind)})
        base, _, rest = kind.partition("[")
        base = base.strip()
        if base not in FEATURE_KINDS:
            raise PydanticCustomError(
                "config_choice", "{value} is not one of {allowed}{hint}",
                {"value": shown(base), "allowed": ", ".join(FEATURE_KINDS),
                 "hint": suggest(base, FEATURE_KINDS)})
        if rest and (base == "learned" or not rest.rstrip().endswith("]")):
            raise PydanticCustomError(
                "config_subset", "{kind}: a subset [names] or [-names] applies to handcrafted "
                "kinds only and must end with ']'", {"kind": shown(kind)})
        return kind.strip()

    @field_validator("hidden")
    @classmethod
    def _parameters(cls, hidden: tuple[int, ...], info: ValidationInfo) -> tuple[int, ...]:
        count = parameter_count((*hidden, info.data.get("dim", 1)))
        if count > MAX_PARAMETERS:
            raise PydanticCustomError(
                "config_size", "{widths} and features.dim ask for {count} parameters; at most "
                "{most}", {"widths": str(list(hidden)), "count": f"{count:,}",
                           "most": f"{MAX_PARAMETERS:,}"})
        return hidden

    @field_validator("obs")
    @classmethod
    def _encoder_reads(cls, obs: str, info: ValidationInfo) -> str:
        encoder = info.data.get("encoder")
        if encoder is not None and obs != "auto" and obs not in LEARNED_ENCODER_OBS[encoder]:
            raise PydanticCustomError(
                "config_obs", "encoder {encoder} reads {reads}; got {obs}",
                {"encoder": repr(encoder), "reads": " or ".join(LEARNED_ENCODER_OBS[encoder]),
                 "obs": repr(obs)})
        return obs

    @model_validator(mode="after")
    def _learned_only(self) -> FeaturesConfig:
        issues = Issues(in_field=False)
        if self.encoder in ("local", "coord") and self.spectral_norm:
            issues.add(("spectral_norm",), f"encoder {self.encoder!r} has no spectral-norm "
                                           "option")
        elif self.kind == "learned" and self.pretrained_on == "family" and \
                self.pretrain not in ACROSS_OBJECTIVES:
            issues.add(("pretrain_on",), f"only {' and '.join(ACROSS_OBJECTIVES)} train across "
                                         f"layouts; features.pretrain is {self.pretrain!r}")
        elif self.kind == "learned" and self.pretrain in REWARD_OBJECTIVES and \
                self.pretrained_on != "family":
            issues.add(("pretrain_on",), f"the {self.pretrain} objective trains across the "
                                         "family's pretrain layouts only (pretrain_on: family "
                                         "or auto)")
        elif self.kind == "learned" and self.pretrained_on == "family" and \
                self.encoder not in SIZE_AGNOSTIC_ENCODERS:
            issues.add(("encoder",), f"training across layouts needs an encoder that reads any "
                                     f"layout size ({', '.join(SIZE_AGNOSTIC_ENCODERS)}); got "
                                     f"{self.encoder!r}")
        elif self.pretrain == "none" and self.pretrain_on != "auto":
            issues.add(("pretrain_on",), "only used with a pretrain objective")
        elif self.pretrain_weights is not None and self.pretrain not in REWARD_OBJECTIVES:
            issues.add(("pretrain_weights",), "only used with pretrain rewards or reward_rule")
        elif self.kind != "learned":
            defaults = type(self).model_fields
            for key in LEARNED_KEYS:
                if getattr(self, key) != defaults[key].default:
                    issues.add((key,), f"only used with kind learned; features.kind is "
                                       f"{self.kind!r}")
        issues.raise_any()
        return self

    @property
    def learned(self) -> bool:
        return self.kind == "learned"

    @property
    def pretrained_on(self) -> str:
        """``layout``, ``family`` or ``none``: where the encoder is pretrained (``pretrain_on``
        with ``auto`` resolved)."""
        if self.pretrain == "none":
            return "none"
        if self.pretrain_on != "auto":
            return self.pretrain_on
        return "family" if self.pretrain in REWARD_OBJECTIVES else "layout"

    @property
    def observation(self) -> str:
        """The observation mode the encoder reads (``obs`` with ``auto`` resolved)."""
        return LEARNED_ENCODER_OBS[self.encoder][0] if self.obs == "auto" else self.obs

    def base_kind(self) -> str:
        """``kind`` without its subset brackets."""
        return self.kind.partition("[")[0].strip()

    def resolved_true_kind(self, env: EnvConfig | None = None) -> str:
        """The handcrafted kind of the true reward (``true_kind`` with ``auto`` resolved;
        ``objectworld`` on an objectworld env)."""
        if env is not None and env.world == "objectworld":
            return "objectworld"
        if self.true_kind != "auto":
            return self.true_kind
        return self.kind if self.kind in TRUE_FEATURE_KINDS else "paper_grid"
