"""The whole experiment: the top-level keys, one model per section, and the rules that
join sections (the true reward's length, adversary keys per environment, joint training,
the resolved DQN hyper-parameters)."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Annotated, Any, ClassVar

from pydantic import Field, ValidationInfo, field_validator, model_validator

from .adversary import AdversaryConfig, env_only
from .base import ConfigModel
from .dqn import DQNConfig, DQNSectionConfig
from .env import CONTINUOUS_ENV_KINDS, EnvConfig
from .errors import Issues, nested
from .features import FeaturesConfig, feature_dim
from .fields import MAX_SEED, Float, NonEmptyStr, NonNegInt, listed
from .irl import DemosConfig, ExpertConfig, IRLConfig
from .jobs import AblateConfig, ReproduceConfig
from .layouts import LayoutsConfig

__all__ = ["PAPER_TRUE_WEIGHTS", "SECTIONS", "ExperimentConfig"]

#: The paper's true reward weights w* (Table 4), in ``paper_grid`` feature order.
PAPER_TRUE_WEIGHTS: tuple[float, ...] = (0.68, 0.34, 0.34, -0.51, -0.17)


class ExperimentConfig(ConfigModel):
    """A whole experiment: the top-level keys plus one model per section.

    Every key is optional; the defaults are the paper's 5x5 grid-world set-up (Section 6
    and Appendix B of ``samm_irl.txt``), written out in ``configs/paper_gridworld.yaml``.
    Every key, its type, default and allowed values: ``docs/config.md``.
    """

    name: NonEmptyStr = Field("experiment", description="the run's name (default: the "
                                                        "config file's stem)")
    seed: NonNegInt = Field(0, le=MAX_SEED,
                            description="seed of the run (every generator is made from it)")
    device: str = Field("cpu", description="where the run's tensors live: auto | cpu | cuda "
                                           "| cuda:N (auto: the first CUDA device if there "
                                           "is one, else cpu; neural_samm.devices)")
    env: EnvConfig = Field(default_factory=EnvConfig, description="the world")
    layouts: LayoutsConfig = Field(default_factory=LayoutsConfig,
                                   description="a family of layouts and its tune / report "
                                               "split")
    features: FeaturesConfig = Field(default_factory=FeaturesConfig,
                                     description="the learner's reward features phi")
    true_weights: Annotated[tuple[Float, ...],
                            listed("a list of numbers", empty="must not be empty")] = Field(
        PAPER_TRUE_WEIGHTS, validate_default=True,
        description="the expert's reward weights w*, one per feature of features.true_kind "
                    "(not used on an objectworld)")
    adversary: AdversaryConfig = Field(default_factory=AdversaryConfig, validate_default=True,
                                       description="the state-perturbation adversary nu")
    expert: ExpertConfig = Field(default_factory=ExpertConfig,
                                 description="how the expert's policy is computed")
    demos: DemosConfig = Field(default_factory=DemosConfig,
                               description="how the expert's feature expectations are obtained")
    irl: IRLConfig = Field(default_factory=IRLConfig, validate_default=True,
                           description="the IRL loop")
    reproduce: ReproduceConfig = Field(default_factory=ReproduceConfig,
                                       description="the paper reproduction's grid")
    ablate: AblateConfig = Field(default_factory=AblateConfig,
                                 description="the feature ablation's grid")
    dqn: DQNSectionConfig = Field(default_factory=DQNSectionConfig, validate_default=True,
                                  description="a deep expert (train-expert)")

    section: ClassVar[str] = ""

    @model_validator(mode="before")
    @classmethod
    def _null_sections(cls, data: Any) -> Any:
        """A ``null`` section means its defaults."""
        if isinstance(data, dict):
            return {k: v for k, v in data.items() if not (v is None and k in SECTIONS)}
        return data

    @field_validator("device", mode="before")
    @classmethod
    def _a_device_spec(cls, value: Any) -> str:
        from ..devices import check_spec

        return check_spec(value)

    @field_validator("layouts")
    @classmethod
    def _a_family_that_generates(cls, layouts: LayoutsConfig,
                                 info: ValidationInfo) -> LayoutsConfig:
        env = info.data.get("env")
        if env is None or env.world == "cartpole":
            return layouts
        from ..samdp.families import GridFamily, ObjectWorldFamily

        issues = Issues(in_field=True)
        family = ObjectWorldFamily if env.world == "objectworld" else GridFamily
        extra = {"n_colours": env.n_colours} if env.world == "objectworld" else {}
        try:
            family(**layouts.family_spec(env.world), **extra)
        except ValueError as exc:
            issues.add(("layouts",), str(exc))
        if not env.is_family:
            defaults = LayoutsConfig.model_fields
            for key in ("use", "index"):
                if getattr(layouts, key) != defaults[key].default:
                    issues.add(("layouts", key), f"only used with a family env (env.kind "
                                                 f"grid_family | objectworld_family); env.kind "
                                                 f"is {env.kind!r}")
        issues.raise_any()
        return layouts

    @field_validator("true_weights")
    @classmethod
    def _one_weight_per_true_feature(cls, weights: tuple[float, ...],
                                     info: ValidationInfo) -> tuple[float, ...]:
        env, features = info.data.get("env"), info.data.get("features")
        if features is None:
            return weights
        issues = Issues(in_field=True)
        true_kind = features.resolved_true_kind(env)
        if env is not None and env.is_family and true_kind == "one_hot":
            issues.add(("features", "true_kind"), "a family's layouts differ in size: its true "
                                                  "reward cannot be one weight per cell")
        if true_kind == "objectworld":
            if weights != PAPER_TRUE_WEIGHTS:
                issues.add(("true_weights",), "not used on an objectworld (its true reward is "
                                              "the object rule of neural_samm.samdp.ObjectWorld); "
                                              "leave it out")
            if features.true_kind != "auto":
                issues.add(("features", "true_kind"), f"must be auto on an objectworld, got "
                                                      f"{features.true_kind!r}")
        else:
            dim = feature_dim(true_kind, env)
            if dim is not None and len(weights) != dim:
                how = f" (rows*cols = {env.rows}*{env.cols})" if true_kind == "one_hot" else ""
                which = (f"features.kind {true_kind!r} has" if features.kind == true_kind else
                         f"the true reward's features (features.true_kind) {true_kind!r} have")
                issues.add(("true_weights",), f"has {len(weights)} weights but {which} {dim} "
                                              f"features{how}; must have length {dim}")
        issues.raise_any()
        return weights

    @field_validator("adversary")
    @classmethod
    def _keys_of_the_env(cls, adversary: AdversaryConfig,
                         info: ValidationInfo) -> AdversaryConfig:
        env = info.data.get("env")
        if env is None:
            return adversary
        issues = Issues(in_field=True)
        fields = type(adversary.params).model_fields
        continuous = env.kind in CONTINUOUS_ENV_KINDS
        unused = env_only(type(adversary.params), "discrete" if continuous else "continuous")
        where = ("tabular SA-MDPs and grid environments" if continuous else
                 f"continuous observations (env.kind {' | '.join(CONTINUOUS_ENV_KINDS)})")
        for key in unused:
            if getattr(adversary.params, key) != fields[key].default:
                issues.add(("adversary", key),
                           f"only used with {where}; env.kind is {env.kind!r}: leave it out "
                           f"or at its default {fields[key].default!r}")
        issues.raise_any()
        return adversary

    @field_validator("irl")
    @classmethod
    def _joint_needs_a_fixed_adversary(cls, irl: IRLConfig, info: ValidationInfo) -> IRLConfig:
        features = info.data.get("features")
        issues = Issues(in_field=True)
        if features is not None and features.joint and irl.adversary_mode != "fixed":
            issues.add(("features", "joint"), "joint encoder training runs with "
                                              "irl.adversary_mode fixed only; got "
                                              f"{irl.adversary_mode!r}")
        issues.raise_any()
        return irl

    @field_validator("dqn")
    @classmethod
    def _resolved_dqn(cls, dqn: Any, info: ValidationInfo) -> Any:
        env = info.data.get("env")
        if env is not None:  # the preset's values with those set: a valid DQNConfig
            nested(DQNConfig, dqn.dqn_fields(env, seed=info.data.get("seed", 0)))
        adversary = info.data.get("adversary")
        if dqn.select_clean_too and adversary is not None and adversary.kind == "none":
            issues = Issues(in_field=True)
            issues.add(("dqn", "select_clean_too"), "compares the return under the training "
                       "adversary with the clean one; adversary.kind is 'none' (training is "
                       "clean): leave it out or set an adversary")
            issues.raise_any()
        if dqn.attack_fraction not in (None, 1.0) and adversary is not None \
                and adversary.kind == "none":
            issues = Issues(in_field=True)
            issues.add(("dqn", "attack_fraction"), "is the share of observations the training "
                       "adversary attacks; adversary.kind is 'none' (training is clean): leave "
                       "it out or set an adversary")
            issues.raise_any()
        return dqn


#: Section name -> its model, in file order.
SECTIONS: Mapping[str, type[ConfigModel]] = MappingProxyType(
    {name: f.annotation for name, f in ExperimentConfig.model_fields.items()
     if isinstance(f.annotation, type) and issubclass(f.annotation, ConfigModel)})
