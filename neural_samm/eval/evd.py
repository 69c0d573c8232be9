"""Policy-level reward error: the expected value difference (EVD), in a layout and across.

Correlation with the true reward (Table 1b) asks whether the recovered reward *looks*
right; EVD asks whether it *acts* right (Levine et al. 2011; Wulfmeier et al. 2015): the
true value lost by optimising the recovered reward instead of the true one,

    evd = (V_true(pi*) - V_true(pi_w)) / |V_true(pi*)|,

with pi* optimal for the true reward and pi_w optimal for the recovered reward, V_true
the true reward's E_P0 value. ``evd`` is measured under the run's adversary (both policies
are best responses to its fixed kernel, :func:`neural_samm.rl.best_response`, and are valued
under it); ``evd_clean`` on the clean MDP (value iteration, exact). Many rewards explain one
layout's behaviour, so a low in-layout EVD says little; :func:`transfer_metrics` evaluates
the recovered weights through the features of *another* layout of the same family, where
only a reward that generalises keeps a low EVD and a high correlation.

With an adversary, best responses come from a local (restarted) policy-gradient solver, so
``V_true(pi*)`` is a lower bound on the optimum and ``evd`` can come out slightly negative;
it is reported as measured, not clipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..rl import best_response, evaluate, value_iteration
from ..rng import child_seed
from ..samdp import PerturbationKernel, TabularSAMDP
from .correlation import reward_correlation

__all__ = ["EVD", "Transfer", "expected_value_difference", "transfer_metrics"]


@dataclass(frozen=True)
class EVD:
    """Expected value difference of a recovered reward (see the module docs).

    Attributes:
        evd: under the adversary's kernel (``nan`` without one: then it equals ``evd_clean``
            and is reported as such).
        evd_clean: on the clean MDP.
        optimal_value, recovered_value: V_true(pi*) and V_true(pi_w) under the kernel.
        optimal_value_clean, recovered_value_clean: the same, clean.
    """

    evd: float
    evd_clean: float
    optimal_value: float
    recovered_value: float
    optimal_value_clean: float
    recovered_value_clean: float

    def as_dict(self) -> dict[str, float]:
        return {"evd": self.evd, "evd_clean": self.evd_clean}


def _normalised(optimal: float, achieved: float) -> float:
    scale = abs(optimal)
    if scale < 1e-12:
        return math.nan if abs(optimal - achieved) > 1e-12 else 0.0
    return (optimal - achieved) / scale


def expected_value_difference(samdp: TabularSAMDP, true_reward: Tensor,
                              recovered_reward: Tensor,
                              adversary_kernel: PerturbationKernel | Tensor | None = None, *,
                              reward_on: str = "believed", seed: int = 0, restarts: int = 2,
                              steps: int = 100, generator: torch.Generator | None = None
                              ) -> EVD:
    """``evd`` and ``evd_clean`` of ``recovered_reward [S]`` against ``true_reward [S]``.

    Args:
        samdp: the SA-MDP.
        true_reward, recovered_reward: ``[S]`` state rewards.
        adversary_kernel: the run's adversary (``None``: clean only; ``evd`` = ``evd_clean``).
        reward_on: where both policies collect their reward (``believed`` | ``true_state``).
        seed, restarts, steps: of the best-response solver under the adversary (both
            best responses start from the same seeded starts).
        generator: draw that seed from this generator instead (:mod:`neural_samm.rng`).
    """
    true_reward = torch.as_tensor(true_reward, dtype=torch.float64)
    recovered_reward = torch.as_tensor(recovered_reward, dtype=torch.float64)
    opt_c = value_iteration(samdp, true_reward).policy
    rec_c = value_iteration(samdp, recovered_reward).policy
    v_opt_c = evaluate(samdp, opt_c, true_reward).value
    v_rec_c = evaluate(samdp, rec_c, true_reward).value
    if adversary_kernel is None:
        v_opt, v_rec = v_opt_c, v_rec_c
    else:
        kernel = samdp.as_kernel(adversary_kernel)
        if generator is not None:
            seed = child_seed(generator)
        kw = dict(reward_on=reward_on, seed=seed, restarts=restarts, steps=steps)
        opt = best_response(samdp, true_reward, kernel, **kw).policy
        rec = best_response(samdp, recovered_reward, kernel, **kw).policy
        v_opt = evaluate(samdp, opt, true_reward, kernel, reward_on=reward_on).value
        v_rec = evaluate(samdp, rec, true_reward, kernel, reward_on=reward_on).value
    return EVD(evd=_normalised(v_opt, v_rec), evd_clean=_normalised(v_opt_c, v_rec_c),
               optimal_value=v_opt, recovered_value=v_rec, optimal_value_clean=v_opt_c,
               recovered_value_clean=v_rec_c)


@dataclass(frozen=True)
class Transfer:
    """The recovered weights on another layout: ``transfer_scc`` / ``transfer_pcc`` of
    phi' w against the true reward there, and ``transfer_evd`` (re-optimised there, under
    that layout's kernel of the run's adversary)."""

    transfer_scc: float
    transfer_pcc: float
    transfer_evd: float
    transfer_evd_clean: float

    def as_dict(self) -> dict[str, float]:
        return {"transfer_scc": self.transfer_scc, "transfer_pcc": self.transfer_pcc,
                "transfer_evd": self.transfer_evd,
                "transfer_evd_clean": self.transfer_evd_clean}


def transfer_metrics(samdp: TabularSAMDP, true_reward: Tensor, features: Tensor, w: Tensor,
                     adversary_kernel: PerturbationKernel | Tensor | None = None, *,
                     reward_on: str = "believed", seed: int = 0,
                     generator: torch.Generator | None = None) -> Transfer:
    """The weights ``w [k]`` recovered on one layout, read through ``features [S', k]`` of
    another layout ``samdp`` (its own feature map applied to its observations) and scored
    against that layout's ``true_reward [S']`` (``seed`` / ``generator``: as in
    :func:`expected_value_difference`)."""
    phi = torch.as_tensor(features, dtype=torch.float64)
    w = torch.as_tensor(w, dtype=torch.float64)
    if phi.dim() != 2 or phi.shape != (samdp.num_states, w.numel()):
        raise ValueError(f"features must be [S'={samdp.num_states}, k={w.numel()}] on the "
                         f"other layout; got {tuple(phi.shape)}")
    recovered = phi @ w
    corr = reward_correlation(true_reward, recovered)
    e = expected_value_difference(samdp, true_reward, recovered, adversary_kernel,
                                  reward_on=reward_on, seed=seed, generator=generator)
    return Transfer(transfer_scc=corr.scc, transfer_pcc=corr.pcc, transfer_evd=e.evd,
                    transfer_evd_clean=e.evd_clean)
