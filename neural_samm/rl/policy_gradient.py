"""Best response to a fixed adversary by exact softmax policy gradient.

With the adversary nu fixed, the agent faces a memoryless partially observed problem: it
acts on the shown state. Its best policy is in general stochastic, so deterministic greedy
schemes are not enough. The objective J(pi) = E_{s ~ P0} V_{pi o nu}(s) has the exact
gradient

    dJ / dpi(a | o) = sum_s d(s) nu(o | s) Q_{pi o nu}(s, a)

with d the discounted occupancy. The solver parameterises pi = softmax(theta) and ascends
along the gradient preconditioned by the observation occupancy (a natural-gradient /
mirror-ascent step, theta(o, a) += eta * (Qbar(o, a) - Vbar(o)), which is an ascent
direction), with a backtracking line search on J, from several starts.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from ..samdp import PerturbationKernel, TabularSAMDP, effective_reward
from .linear import LinearModel, observation_gradient
from .result import PolicyResult
from .value_iteration import value_iteration

__all__ = ["ascent_direction", "best_of_starts", "best_response", "initial_logits",
           "softmax_ascent"]

#: (theta) -> (objective J, ascent direction on theta, state values)
Objective = Callable[[Tensor], tuple[float, Tensor, Tensor]]


def ascent_direction(policy: Tensor, grad: Tensor, d_obs: Tensor) -> Tensor:
    """``[S, A]``: the occupancy-preconditioned softmax ascent direction.

    (g(o, a) - sum_b pi(b|o) g(o, b)) / d_obs(o); zero on observations never shown.
    """
    adv = grad - (policy * grad).sum(1, keepdim=True)
    return torch.where(d_obs.unsqueeze(1) > 0, adv / d_obs.clamp_min(1e-300).unsqueeze(1),
                       torch.zeros_like(adv))


def softmax_ascent(objective: Objective, theta: Tensor, *, steps: int, tol: float
                   ) -> tuple[Tensor, float, Tensor, list[float]]:
    """Line-searched ascent of ``objective`` over softmax logits.

    Each step tries theta + eta * direction, halving eta until the objective does not
    decrease, then doubles eta for the next step. Stops after ``steps`` accepted steps, when
    the direction vanishes, or after 20 steps that each gain less than ``tol * (1 + |J|)``.
    """
    J, direction, values = objective(theta)
    history = [J]
    scale = float(direction.abs().max())
    eta = 1.0 / scale if scale > 0 else 1.0
    stalled = 0
    for _ in range(steps):
        scale = float(direction.abs().max())
        if scale < 1e-14:
            break
        eta = min(eta, 1e6 / scale)
        for _ in range(40):
            cand = theta + eta * direction
            Jc, dc, vc = objective(cand)
            if Jc >= J - 1e-13 * (1 + abs(J)):
                break
            eta *= 0.5
        else:
            break
        gain = Jc - J
        theta, J, direction, values = cand, Jc, dc, vc
        history.append(J)
        eta *= 2.0
        stalled = stalled + 1 if gain <= tol * (1 + abs(J)) else 0
        if stalled >= 20:
            break
    return theta, J, values, history


def initial_logits(samdp: TabularSAMDP, reward: Tensor, restarts: int, seed: int, *,
                   init: Tensor | None = None, jitter: float = 0.0) -> list[Tensor]:
    """Starting logits: the clean-MDP greedy policy, near-uniform, then random normal ones.

    The second start is uniform up to logits of scale 0.01: at the exact uniform policy
    every shown state looks alike, every adversary is tied (a kink of the RSO objective)
    and an ascent from there can stall. A warm-start policy ``init`` replaces the last
    start, its logits jittered by ``jitter`` (to break such ties).
    """
    if restarts < 1:
        raise ValueError(f"restarts must be >= 1, got {restarts}")
    S, A = samdp.num_states, samdp.num_actions
    gen = torch.Generator().manual_seed(int(seed))
    starts = [3.0 * value_iteration(samdp, reward).policy]
    if restarts > 1:
        starts.append(0.01 * torch.randn(S, A, generator=gen, dtype=torch.float64))
    while len(starts) < restarts:
        starts.append(torch.randn(S, A, generator=gen, dtype=torch.float64))
    starts = starts[:restarts]
    if init is not None:
        logits = torch.log(torch.as_tensor(init, dtype=torch.float64).cpu().clamp_min(1e-12))
        if jitter:
            noise = torch.Generator().manual_seed(int(seed) + 1)
            logits = logits + jitter * torch.randn(S, A, generator=noise, dtype=torch.float64)
        starts[-1] = logits
    return [s.to(samdp.device) for s in starts]


def best_of_starts(objective: Objective, starts: list[Tensor], *, steps: int, tol: float):
    """Run :func:`softmax_ascent` from every start; returns the best
    ``(theta, J, values, history)`` and the final J of every start."""
    best, finals = None, []
    for theta0 in starts:
        theta, J, v, hist = softmax_ascent(objective, theta0, steps=steps, tol=tol)
        finals.append(J)
        if best is None or J > best[1]:
            best = (theta, J, v, hist)
    return (*best, finals)


def best_response(samdp: TabularSAMDP, reward: Tensor, adversary_kernel=None, *,
                  reward_on: str = "true_state", restarts: int = 4, steps: int = 500,
                  tol: float = 1e-10, seed: int = 0, init: Tensor | None = None
                  ) -> PolicyResult:
    """The best observation policy against a fixed adversary: max_pi E_P0 V_{pi o nu}.

    This is the observer's inner problem of SAMM-IRL with the expert's adversary held
    fixed (paper Figure 3b) and the expert's problem against a fixed (non-adaptive)
    adversary.

    Args:
        samdp: the SA-MDP.
        reward: ``[S]`` state reward.
        adversary_kernel: the fixed nu (``None``: no attack; then value iteration is exact).
        reward_on: ``"true_state"`` or ``"believed"`` (see :mod:`neural_samm.samdp.operators`).
        restarts: number of starts (greedy clean policy, uniform, random ones).
        steps: accepted ascent steps per start.
        tol: relative gain under which a step counts as stalled.
        seed: seed of the random starts.
        init: optional ``[S, A]`` policy to warm-start from (replaces the random starts'
            first slot; used across IRL iterations).

    Returns:
        :class:`PolicyResult` of the best start.
    """
    kernel: PerturbationKernel = samdp.as_kernel(adversary_kernel)
    r = effective_reward(samdp, reward, kernel, reward_on)
    model = LinearModel(samdp)

    def objective(theta: Tensor):
        pi = torch.softmax(theta, 1)
        pi_eff = kernel.believe(pi)
        v, d = model.values_and_occupancy(pi_eff, r)
        grad, d_obs = observation_gradient(kernel, d, model.q_values(v, r))
        return float(samdp.initial @ v), ascent_direction(pi, grad, d_obs), v

    starts = initial_logits(samdp, r, restarts, seed, init=init)
    theta, J, v, hist, finals = best_of_starts(objective, starts, steps=steps, tol=tol)
    return PolicyResult(policy=torch.softmax(theta, 1), value=J, values=v,
                        method="best_response", history=tuple(hist), restarts=tuple(finals))
