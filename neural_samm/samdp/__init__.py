"""The problem: tabular SA-MDPs, their exact operators, grid worlds and object worlds, and
gymnasium / TorchRL environments over grid worlds."""

from .._lazy import lazy_exports
from .grid import ACTION_NAMES, MOVES, OBSERVATION_MODES, GridWorld, paper_grid, random_grid
from .kernel import PerturbationKernel
from .objectworld import OBJECT_REWARD_TERMS, ObjectWorld, random_objectworld
from .operators import (
    REWARD_ON,
    REWARD_ON_RENAMED,
    FeatureExpectations,
    PolicyValues,
    check_reward_on,
    effective_reward,
    expected_next_value,
    feature_expectations,
    occupancy,
    occupancy_dense,
    policy_evaluation,
    policy_evaluation_dense,
)
from .registration import ENV_ID, register_envs
from .tabular import TabularSAMDP

#: environment classes, imported on first use (they import TorchRL / gymnasium)
_LAZY = {"GridEnv": ".torch_env", "GridGymEnv": ".gym_env"}


__getattr__ = lazy_exports(__name__, _LAZY, globals())


__all__ = [
    "ACTION_NAMES",
    "ENV_ID",
    "MOVES",
    "OBJECT_REWARD_TERMS",
    "OBSERVATION_MODES",
    "REWARD_ON",
    "REWARD_ON_RENAMED",
    "FeatureExpectations",
    "GridEnv",
    "GridGymEnv",
    "GridWorld",
    "ObjectWorld",
    "PerturbationKernel",
    "PolicyValues",
    "TabularSAMDP",
    "check_reward_on",
    "effective_reward",
    "expected_next_value",
    "feature_expectations",
    "occupancy",
    "occupancy_dense",
    "paper_grid",
    "policy_evaluation",
    "policy_evaluation_dense",
    "random_grid",
    "random_objectworld",
    "register_envs",
]
