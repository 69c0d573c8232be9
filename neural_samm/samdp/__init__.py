"""The problem: tabular SA-MDPs, their exact operators, grid worlds and object worlds."""

from .grid import ACTION_NAMES, MOVES, OBSERVATION_MODES, GridWorld, paper_grid, random_grid
from .kernel import PerturbationKernel
from .objectworld import OBJECT_REWARD_TERMS, ObjectWorld, random_objectworld
from .operators import (
    REWARD_ON,
    FeatureExpectations,
    PolicyValues,
    effective_reward,
    expected_next_value,
    feature_expectations,
    occupancy,
    occupancy_dense,
    policy_evaluation,
    policy_evaluation_dense,
)
from .tabular import TabularSAMDP

__all__ = [
    "ACTION_NAMES",
    "MOVES",
    "OBJECT_REWARD_TERMS",
    "OBSERVATION_MODES",
    "REWARD_ON",
    "FeatureExpectations",
    "GridWorld",
    "ObjectWorld",
    "PerturbationKernel",
    "PolicyValues",
    "TabularSAMDP",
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
]
