"""Demonstrations: episodes with true state, observed (perturbed) state, action and reward.

- :mod:`.demonstrations`: the type :class:`Demonstrations` (fields, checks, views, ``.to``);
- :mod:`.files`: its file (tensors only, read with ``weights_only=True``);
- :mod:`.sampling`: the tabular sampler :func:`sample_demonstrations`;
- :mod:`.estimators`: the Eq. 10/11 estimates (:func:`empirical_feature_expectations`, ...);
- :mod:`.rollouts`: the same type from TorchRL rollouts.
"""

from .demonstrations import DEMONSTRATION_FIELDS, Demonstrations
from .estimators import discounted_feature_sums, discounted_return, empirical_feature_expectations
from .files import load_demonstrations, save_demonstrations
from .rollouts import demonstrations_from_rollout, record_demonstrations, rollout_keys
from .sampling import sample_demonstrations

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
