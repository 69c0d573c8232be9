"""Forward solvers: exact tabular RL in SA-MDPs.

- :func:`evaluate`: V, Q and E_P0 V of a policy under an adversary kernel (Eq. 4-5).
- :func:`optimal_adversary`: nu*(pi) by value iteration on Eq. 6 (Theorem 1).
- :func:`value_iteration`: the clean MDP's optimal policy (Eq. 2).
- :func:`best_response`: the best policy against a fixed adversary (Figure 3b).
- :func:`rso_optimize`: RSO policy optimisation (Eq. 8; Danskin ascent or Algorithm 2).
- :func:`sarsa`: the paper-faithful SARSA (Eq. 65) and modified SARSA (Eq. 66).
- :func:`soft_value_iteration`: soft-optimal (maximum causal entropy) control, and the soft
  expert of an SA-MDP (:mod:`.soft`).

Importing it registers the adversary kind ``learned`` (:class:`LearnedAdversary`, the
optimal adversary of a policy learned by DQN, :mod:`.learned_adversary`).

The deep loop (DQN in TorchRL with an observation adversary in it, checkpoints, evaluation)
is the subpackage :mod:`neural_samm.rl.deep`; importing this package imports neither it nor
TorchRL.
"""

from torch import Tensor

from ..adversaries import ADVERSARIES, OptimalAdversaryResult, solve_optimal_adversary
from ..samdp import PolicyValues, TabularSAMDP, policy_evaluation
from ..samdp.threads import small_problem_single_threaded
from .learned_adversary import LearnedAdversary
from .policy_gradient import best_response
from .result import PolicyResult
from .rso import RSO_METHODS, rso_optimize
from .sarsa import SARSA_DEFAULTS, SarsaResult, sarsa
from .soft import SoftResult, soft_value_iteration
from .value_iteration import value_iteration

ADVERSARIES.register(LearnedAdversary.name, LearnedAdversary)

__all__ = [
    "RSO_METHODS",
    "SARSA_DEFAULTS",
    "LearnedAdversary",
    "OptimalAdversaryResult",
    "PolicyResult",
    "PolicyValues",
    "SarsaResult",
    "SoftResult",
    "best_response",
    "evaluate",
    "optimal_adversary",
    "rso_optimize",
    "sarsa",
    "soft_value_iteration",
    "value_iteration",
]


@small_problem_single_threaded
def evaluate(samdp: TabularSAMDP, policy: Tensor, reward: Tensor, adversary_kernel=None, *,
             reward_on: str = "true_state") -> PolicyValues:
    """V, Q and the objective E_P0 V of an observation policy under a fixed adversary.

    ``adversary_kernel`` is ``None`` (no attack), a dense ``[S, S]`` kernel or a
    :class:`~neural_samm.samdp.PerturbationKernel`. See
    :func:`neural_samm.samdp.policy_evaluation`.
    """
    return policy_evaluation(samdp, policy, reward, adversary_kernel, reward_on=reward_on)


def optimal_adversary(samdp: TabularSAMDP, policy: Tensor, reward: Tensor, *,
                      reward_on: str = "true_state", tol: float = 1e-10) -> OptimalAdversaryResult:
    """The optimal adversary nu*(pi) for a fixed policy (Theorem 1, Eq. 6).

    Returns ``.kernel [S, S]`` (dense; ``.sparse`` for large problems), ``.values [S]``,
    ``.shown [S]`` and ``.value`` = E_P0 V_{pi o nu*}.
    """
    return solve_optimal_adversary(samdp, policy, reward, reward_on=reward_on, tol=tol)
