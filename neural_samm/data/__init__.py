"""Demonstrations: episodes with true state, observed (perturbed) state, action and reward."""

from .demonstrations import (
    DEMONSTRATION_FIELDS,
    Demonstrations,
    discounted_feature_sums,
    discounted_return,
    empirical_feature_expectations,
    load_demonstrations,
    sample_demonstrations,
    save_demonstrations,
)
from .rollouts import demonstrations_from_rollout, record_demonstrations, rollout_keys

__all__ = [
    "DEMONSTRATION_FIELDS",
    "Demonstrations",
    "demonstrations_from_rollout",
    "discounted_feature_sums",
    "discounted_return",
    "empirical_feature_expectations",
    "load_demonstrations",
    "record_demonstrations",
    "rollout_keys",
    "sample_demonstrations",
    "save_demonstrations",
]
