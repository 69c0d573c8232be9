"""neural-samm: inverse reinforcement learning under state-adversarial perturbations.

Packages, from the bottom layer up (imports only go downwards):

- :mod:`neural_samm.samdp`: the problem (tabular SA-MDPs, grid worlds, exact operators).
- :mod:`neural_samm.features`, :mod:`neural_samm.adversaries`, :mod:`neural_samm.data`.
- :mod:`neural_samm.rl`, :mod:`neural_samm.irl`, :mod:`neural_samm.eval`,
  :mod:`neural_samm.dashboards`.
- :mod:`neural_samm.jobs`: runnable jobs (config in, run directory out).

See ``docs/equations.md`` for where each equation of the paper lives.
"""

__version__ = "0.1.0"

from . import adversaries as _adversaries  # noqa: F401  (fills the adversary registry)
from . import rl as _rl  # noqa: F401  (registers the learned adversary, which lives in rl)
from .samdp.registration import register_envs as _register_envs

_register_envs()  # gymnasium.make("neural_samm/Grid-v0", ...)
