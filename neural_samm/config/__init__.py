"""Typed experiment configs: one declared schema (pydantic v2), YAML loading, field-level errors.

An experiment is described by one YAML file; every section and every key is optional and
the defaults are the paper's 5x5 grid-world set-up (``configs/paper_gridworld.yaml`` is
that default written out). Every key, its type, default, allowed values and meaning is in
``docs/config.md``, generated from these models (:mod:`neural_samm.config.reference`).

- :class:`ExperimentConfig` and its sections :class:`EnvConfig`, :class:`FeaturesConfig`,
  :class:`AdversaryConfig`, :class:`ExpertConfig`, :class:`DemosConfig`, :class:`IRLConfig`,
  :class:`ReproduceConfig`, :class:`AblateConfig`, :data:`DQNSectionConfig`: frozen,
  hashable pydantic models that validate themselves on construction (lists become tuples,
  integers given for float keys floats); :meth:`~ConfigModel.replace` is the validated copy.
- :class:`DQNConfig`: the DQN hyper-parameters (presets ``grid`` / ``cartpole``).
- :func:`load_config` (a YAML file), :func:`parse_config` (a mapping), both taking overrides
  such as ``["irl.iterations=5", "adversary.kind=rs", "dqn.lr=3e-4", "seed=3"]``; override
  values are read as YAML and applied to the raw mapping before validation.
- :func:`config_to_dict` (plain YAML-able types; ``parse_config(config_to_dict(c)) == c``)
  and :func:`dump_config` (atomic YAML write).
- :class:`ConfigError` (a ``ValueError``) listing every problem found, each naming the full
  key path, the bad value and what is allowed.

Examples:
    >>> cfg = parse_config({"irl": {"iterations": 5}}, ["adversary.kind=critic"])
    >>> cfg.irl.iterations, cfg.adversary.kind
    (5, 'critic')
    >>> parse_config({"irl": {"inner": "robustt"}})
    Traceback (most recent call last):
    ...
    neural_samm.config.errors.ConfigError: <dict>: irl.inner: 'robustt' is not one of best_response, robust; did you mean 'robust'?
"""  # noqa: E501

from .adversary import AdversaryConfig
from .base import ConfigModel
from .dqn import (
    DQN_GRID_OBS,
    DQN_PRESETS,
    LOSS_FUNCTIONS,
    TARGET_UPDATES,
    DQNConfig,
    DQNSectionConfig,
)
from .env import ENV_KINDS, INITIAL_SUM_TOL, OBJECTWORLD_MIN_SIDE, REWARD_ON, EnvConfig
from .errors import ConfigError
from .experiment import PAPER_TRUE_WEIGHTS, SECTIONS, ExperimentConfig
from .features import (
    FEATURE_DIMS,
    FEATURE_KINDS,
    LEARNED_ENCODER_OBS,
    OBSERVATION_KINDS,
    PAPER_GRID_NUM_FEATURES,
    PRETRAIN_OBJECTIVES,
    TRUE_FEATURE_KINDS,
    FeaturesConfig,
    feature_dim,
)
from .irl import (
    EXPERT_SOLVERS,
    IRL_ADVERSARY_MODES,
    IRL_INNER,
    IRL_METHODS,
    IRL_QP,
    IRL_SELECT,
    DemosConfig,
    ExpertConfig,
    IRLConfig,
)
from .jobs import DEFAULT_FEATURE_SETS, AblateConfig, FeatureSet, ReproduceConfig
from .yaml_io import config_to_dict, dump_config, load_config, parse_config

__all__ = [
    "DEFAULT_FEATURE_SETS",
    "DQN_GRID_OBS",
    "DQN_PRESETS",
    "ENV_KINDS",
    "EXPERT_SOLVERS",
    "FEATURE_DIMS",
    "FEATURE_KINDS",
    "INITIAL_SUM_TOL",
    "IRL_ADVERSARY_MODES",
    "IRL_INNER",
    "IRL_METHODS",
    "IRL_QP",
    "IRL_SELECT",
    "LEARNED_ENCODER_OBS",
    "LOSS_FUNCTIONS",
    "OBJECTWORLD_MIN_SIDE",
    "OBSERVATION_KINDS",
    "PAPER_GRID_NUM_FEATURES",
    "PAPER_TRUE_WEIGHTS",
    "PRETRAIN_OBJECTIVES",
    "REWARD_ON",
    "SECTIONS",
    "TARGET_UPDATES",
    "TRUE_FEATURE_KINDS",
    "AblateConfig",
    "AdversaryConfig",
    "ConfigError",
    "ConfigModel",
    "DQNConfig",
    "DQNSectionConfig",
    "DemosConfig",
    "EnvConfig",
    "ExperimentConfig",
    "ExpertConfig",
    "FeatureSet",
    "FeaturesConfig",
    "IRLConfig",
    "ReproduceConfig",
    "config_to_dict",
    "dump_config",
    "feature_dim",
    "load_config",
    "parse_config",
]
