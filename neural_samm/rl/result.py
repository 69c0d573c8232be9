"""Result type of the forward solvers."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from ..adversaries import OptimalAdversaryResult

__all__ = ["PolicyResult"]


@dataclass(frozen=True)
class PolicyResult:
    """A policy found by a forward solver, with its objective.

    Attributes:
        policy: ``[S, A]`` observation policy pi(a | s_hat).
        value: the objective the solver maximised, E_{s ~ P0} V(s) (Eq. 8 for RSO, the
            value under the fixed adversary for a best response, the clean value for value
            iteration).
        values: ``[S]`` the state values behind ``value``.
        method: which solver produced it (``value_iteration``, ``best_response``,
            ``rso_danskin``, ``rso_alternating``).
        history: the objective after each accepted step (or round) of the best restart.
        restarts: the final objective of every restart.
        adversary: for RSO, the optimal adversary nu*(pi) at the returned policy.
        bound: an upper bound on the best ``value`` any policy reaches, where the solver has
            one (a best response: the clean optimum of the reward each true state earns
            under the fixed adversary, since pi o nu is a Markov policy of the true state),
            else ``None``; ``bound - value`` bounds the optimality gap.
    """

    policy: Tensor
    value: float
    values: Tensor
    method: str
    history: tuple[float, ...] = ()
    restarts: tuple[float, ...] = ()
    adversary: OptimalAdversaryResult | None = None
    bound: float | None = None
