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

__all__ = [
    "DEMONSTRATION_FIELDS",
    "Demonstrations",
    "discounted_feature_sums",
    "discounted_return",
    "empirical_feature_expectations",
    "load_demonstrations",
    "sample_demonstrations",
    "save_demonstrations",
]
