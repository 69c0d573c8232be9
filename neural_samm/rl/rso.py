"""Resilient State Optimality (RSO) policy optimisation, Eq. 8.

RSO asks for the policy that maximises the expected value over P0 against its own optimal
adversary:

    J(pi) = E_{s ~ P0} V_{pi o nu*(pi)}(s),   pi*_RSO = argmax_pi J(pi)     (Eq. 8)

Two solvers:

- ``"danskin"`` (default): J is a minimum over the finitely many deterministic adversaries
  of functions smooth in pi, so at pi its gradient is the best-response gradient at the
  active adversary nu*(pi) (Danskin's theorem). The ascent re-solves nu* (Eq. 6) at every
  candidate step and accepts only steps that do not lower J.
- ``"alternating"``: the paper's Algorithm 2: best response to nu*(pi_i), recompute
  nu*(pi_{i+1}), repeat. It may oscillate (it did on the 5 x 5 grid), so the best iterate
  is returned, not the last.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..adversaries import solve_optimal_adversary
from ..samdp import TabularSAMDP, effective_reward
from ..samdp.operators import _check_reward
from ..samdp.threads import small_problem_single_threaded
from .linear import LinearModel, observation_gradient
from .policy_gradient import (
    ascent_direction,
    best_of_starts,
    best_response,
    initial_logits,
    per_start,
)
from .result import PolicyResult

__all__ = ["RSO_METHODS", "rso_optimize"]

RSO_METHODS = ("danskin", "alternating")


@small_problem_single_threaded
def rso_optimize(samdp: TabularSAMDP, reward: Tensor, *, method: str = "danskin",
                 reward_on: str = "true_state", restarts: int = 4, steps: int = 500,
                 rounds: int = 20, tol: float = 1e-10, seed: int = 0,
                 init: Tensor | None = None,
                 generator: torch.Generator | None = None) -> PolicyResult:
    """Maximise E_P0 V_{pi o nu*(pi)} (Eq. 8).

    Args:
        samdp: the SA-MDP.
        reward: ``[S]`` state reward.
        method: ``"danskin"`` (gradient ascent at the active optimal adversary) or
            ``"alternating"`` (Algorithm 2).
        reward_on: ``"true_state"`` or ``"believed"``.
        restarts, steps, tol, seed, generator: as in :func:`~neural_samm.rl.best_response`.
        rounds: best-response rounds of the alternating method.
        init: optional ``[S, A]`` warm-start policy.

    Returns:
        :class:`PolicyResult` whose ``adversary`` is nu*(pi) at the returned policy and whose
        ``value`` is J(pi).
    """
    if method not in RSO_METHODS:
        raise ValueError(f"method must be one of {', '.join(RSO_METHODS)}; got {method!r}")
    if method == "alternating":
        return _alternating(samdp, reward, reward_on=reward_on, restarts=restarts, steps=steps,
                            rounds=rounds, tol=tol, seed=seed, init=init, generator=generator)
    model = LinearModel(samdp)
    reward = _check_reward(samdp, reward)  # once: the objective's calls skip the checks

    def objective(theta: Tensor):
        pi = torch.softmax(theta, 1)
        adv = solve_optimal_adversary(samdp, pi, reward, reward_on=reward_on, check=False)
        kernel = adv.sparse
        r = effective_reward(samdp, reward, kernel, reward_on)
        d = model.occupancy(kernel.believe(pi))
        grad, d_obs = observation_gradient(kernel, d, model.q_values(adv.values, r))
        return adv.value, ascent_direction(pi, grad, d_obs), adv.values

    # a small jitter of the warm start breaks exact ties between adversaries (kinks of J)
    starts = initial_logits(samdp, reward, restarts, seed, init=init, jitter=0.01,
                            generator=generator)
    theta, _, _, hist, finals = best_of_starts(per_start(objective), starts, steps=steps,
                                               tol=tol)
    policy = torch.softmax(theta, 1)
    adv = solve_optimal_adversary(samdp, policy, reward, reward_on=reward_on)
    return PolicyResult(policy=policy, value=adv.value, values=adv.values,
                        method="rso_danskin", history=tuple(hist), restarts=tuple(finals),
                        adversary=adv)


def _alternating(samdp, reward, *, reward_on, restarts, steps, rounds, tol, seed, init,
                 generator) -> PolicyResult:
    """Algorithm 2: alternate best responses and optimal adversaries; keep the best."""
    S, A = samdp.num_states, samdp.num_actions
    policy = (torch.full((S, A), 1.0 / A, dtype=torch.float64, device=samdp.device)
              if init is None else torch.as_tensor(init, dtype=torch.float64))
    adv = solve_optimal_adversary(samdp, policy, reward, reward_on=reward_on)
    best = (policy, adv)
    history = [adv.value]
    for i in range(rounds):
        br = best_response(samdp, reward, adv.sparse, reward_on=reward_on, restarts=restarts,
                           steps=steps, tol=tol, seed=seed + i, init=policy,
                           generator=generator)
        policy = br.policy
        new_adv = solve_optimal_adversary(samdp, policy, reward, reward_on=reward_on)
        history.append(new_adv.value)
        if new_adv.value > best[1].value:
            best = (policy, new_adv)
        if torch.equal(new_adv.shown, adv.shown):
            break  # nu*(pi_{i+1}) == nu*(pi_i): a fixed point of Algorithm 2
        adv = new_adv
    policy, adv = best
    return PolicyResult(policy=policy, value=adv.value, values=adv.values,
                        method="rso_alternating", history=tuple(history),
                        restarts=(adv.value,), adversary=adv)
