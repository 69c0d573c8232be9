"""Soft-optimal control (maximum causal entropy, Ziebart et al. 2010) on SA-MDPs.

Without an adversary, :func:`soft_value_iteration` solves the soft Bellman equations in the
project's state-reward convention:

    Q(s, a) = R(s) + gamma * sum_s' P(s' | s, a) V(s')
    V(s)    = T * log sum_a exp(Q(s, a) / T),        pi(a | s) = exp((Q(s, a) - V(s)) / T)

(terminal states have V = R(s), as in the exact solvers). As T -> 0 it becomes value
iteration (Eq. 2). V is the optimum of E[sum_t gamma^t (R(s_t) + T H(pi(. | s_t)))].

With an adversary nu (a fixed :class:`~neural_samm.samdp.PerturbationKernel`), the *soft
expert of an SA-MDP* is defined as the MaxEnt analogue of the paper's expert, whose policy
is fixed and fed the shown state nu(s): it plans softly on the true states with the reward
it collects under nu (``reward_on``: ``believed`` gives R_nu(s) = sum_o nu(o | s) R(o),
``true_state`` gives R(s); :func:`~neural_samm.samdp.effective_reward`), and acts on what it
is shown, a ~ pi(. | o), o ~ nu(. | s). ``values_under_attack`` is the (entropy-free) value
of that behaviour, V_{pi o nu} of Eq. 4. This is not the soft-optimal *observation* policy
against nu (a partially observed problem without a closed form); ``docs/equations.md``
states the definition. The sweeps reuse the exact solvers' sparse tables, so the cost per
sweep is that of a policy-evaluation backup (10^6 states scale the same way).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..samdp import PerturbationKernel, TabularSAMDP, expected_next_value, policy_evaluation
from ..samdp.operators import _tolerance_reached, check_reward_on, effective_reward

__all__ = ["SoftResult", "soft_value_iteration"]


@dataclass(frozen=True)
class SoftResult:
    """A soft-optimal policy.

    Attributes:
        policy: ``[S, A]`` pi(a | o), a row per *observation* (with no adversary, per state).
        values: ``[S]`` soft values V of the planning MDP.
        q: ``[S, A]`` soft action values.
        values_under_attack: ``[S]`` V_{pi o nu} (Eq. 4) of the policy fed shown states, on
            the reward it collects (``None`` without an adversary).
        iterations: soft backups used.
    """

    policy: Tensor
    values: Tensor
    q: Tensor
    values_under_attack: Tensor | None
    iterations: int


def soft_value_iteration(samdp: TabularSAMDP, reward: Tensor,
                         adversary_kernel: PerturbationKernel | Tensor | None = None, *,
                         temperature: float = 1.0, reward_on: str = "believed",
                         tol: float = 1e-10, max_iter: int = 100_000) -> SoftResult:
    """Soft value iteration (module docs).

    Args:
        samdp: the problem.
        reward: ``[S]`` state reward R.
        adversary_kernel: ``None`` (no attack), a kernel, or a dense ``[S, S]`` nu.
        temperature: T > 0 (the entropy weight).
        reward_on: where the expert collects its reward under the adversary.
        tol: sup-norm accuracy of V (the soft backup is a gamma-contraction).
        max_iter: backups before giving up (``RuntimeError``).
    """
    T = float(temperature)
    if isinstance(temperature, bool) or not (math.isfinite(T) and T > 0):
        raise ValueError(f"temperature must be a finite number > 0, got {temperature!r}")
    reward_on = check_reward_on(reward_on)
    attacked = adversary_kernel is not None
    kernel = samdp.as_kernel(adversary_kernel)
    r = effective_reward(samdp, reward, kernel, reward_on)
    gamma = samdp.gamma
    terminal = samdp.terminal
    v = r.clone()
    for it in range(1, max_iter + 1):
        q = r.unsqueeze(1) + gamma * expected_next_value(samdp, v)
        v_new = T * torch.logsumexp(q / T, dim=1)
        v_new = torch.where(terminal, r, v_new)
        delta = float((v_new - v).abs().max())
        v = v_new
        if _tolerance_reached(delta, gamma, tol):
            break
    else:
        raise RuntimeError(f"soft_value_iteration did not reach tol={tol} in {max_iter} "
                           "backups")
    q = r.unsqueeze(1) + gamma * expected_next_value(samdp, v)
    policy = torch.softmax(q / T, dim=1)
    under = None
    if attacked:
        under = policy_evaluation(samdp, policy, reward, kernel, reward_on=reward_on).v
    return SoftResult(policy=policy, values=v, q=q, values_under_attack=under, iterations=it)
