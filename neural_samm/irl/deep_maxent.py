"""Deep MaxEnt IRL (Wulfmeier et al. 2015) on an SA-MDP: the reward network trained through
the visitation gradient.

The reward of an observation o is r_theta(o) = phi_theta(obs(o)) . w, an encoder
(:class:`~neural_samm.features.FeatureMap`) and a linear head trained together. The
gradient of the MaxEnt objective in the reward *table* is the difference of visitation
frequencies, expert minus learner; Wulfmeier et al. back-propagate it through the network:

    dL/dtheta = (b_E - b_pi) . dr_theta/dtheta,     dL/dw = (b_E - b_pi) . phi_theta = g(w)

With ``believed=True`` (``irl.method: sa_mce``) b is the discounted frequency of each
*shown* state (b(o) = sum_s d(s) nu(o | s), :func:`~neural_samm.irl.neural.shown_occupancy`)
and pi the soft policy fed the adversary's shown states, so with a frozen encoder the w step
is exactly :func:`~neural_samm.irl.maxent.sa_mce_irl`'s (Eq. 11's moment matching); with
``believed=False`` (``mce``) the learner's b is its clean discounted state visitation (the
demonstrations' shown states read as the states visited, as MCE IRL reads mu~_E).

Why a loop of its own beside :func:`~neural_samm.irl.maxent.sa_mce_irl`'s: the expert's
feature expectations b_E . phi_theta move with theta, so this loop compares visitation
tables and re-reads both sides in the current encoder at every step; the fixed-feature loop
compares two fixed vectors. Adam on both (``lr`` for w, ``encoder_lr`` for theta); the step
on w decays by 0.9 when the feature gap grows, as in the fixed-feature loop.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ..features import FeatureMap
from ..rl.soft import soft_value_iteration
from ..samdp import PerturbationKernel, TabularSAMDP, feature_expectations, occupancy
from .maxent import MCEResult
from .neural import shown_occupancy

__all__ = ["deep_mce_irl"]


def deep_mce_irl(samdp: TabularSAMDP, encoder: FeatureMap, observations: Tensor,
                 expert_visits: Tensor, adversary_kernel: PerturbationKernel | Tensor | None
                 = None, *, believed: bool = True, temperature: float = 1.0,
                 reward_on: str = "believed", lr: float = 0.1, encoder_lr: float = 0.01,
                 iterations: int = 300, tol: float = 1e-6) -> tuple[MCEResult, Tensor]:
    """Train ``encoder`` (in place) and a head w by the visitation gradient (module docs).

    Args:
        samdp: the SA-MDP.
        encoder: the feature map phi_theta (its parameters are trained).
        observations: ``[S, ...]`` the observation of every state, as the encoder reads it.
        expert_visits: ``[S]`` b_E, the expert's discounted shown-state frequencies.
        adversary_kernel: the expert's adversary nu (``believed=True``).
        believed: SA-MCE (shown states, the adversary) or MCE (clean).
        temperature, reward_on: of the soft policy.
        lr, encoder_lr: Adam step sizes of w and of the encoder.
        iterations: steps at most.
        tol: stop when the feature gap ||(b_E - b_pi) . phi_theta|| falls to it.

    Returns:
        ``(MCEResult, [S, k] the trained encoder's feature table)``; the result's ``mus``
        are the learner's expectations in the encoder of their step.
    """
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations must be an int >= 1, got {iterations!r}")
    for name, value in (("lr", lr), ("encoder_lr", encoder_lr), ("tol", tol)):
        if isinstance(value, bool) or not (math.isfinite(float(value)) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    S = samdp.num_states
    b_E = torch.as_tensor(expert_visits, dtype=torch.float64)
    if b_E.shape != (S,) or not bool(torch.isfinite(b_E).all()) or bool((b_E < 0).any()):
        raise ValueError(f"expert_visits must be [S]=[{S}] finite, non-negative frequencies")
    kernel = samdp.as_kernel(adversary_kernel) if believed else None
    params = [p for p in encoder.parameters() if p.requires_grad]
    w = torch.zeros(encoder.dim, dtype=torch.float64, requires_grad=True)
    opt_w = torch.optim.Adam([w], lr=lr)
    opt_enc = torch.optim.Adam(params, lr=encoder_lr) if params else None
    gaps: list[float] = []  # after each step
    seen: list[float] = []  # at every evaluated w, the start included
    ws, mus, actual = [], [], []
    values = None
    for step in range(iterations + 1):
        # the encoder keeps its mode (a spectral-normalised map must not renormalise here)
        phi = encoder(observations).to(torch.float64)  # [S, k], with the encoder's graph
        soft = soft_value_iteration(samdp, phi.detach() @ w.detach(), kernel,
                                    temperature=temperature, reward_on=reward_on, tol=1e-13,
                                    init=values, value_under_attack=False)
        values = soft.values
        b_pi = (shown_occupancy(samdp, soft.policy, kernel) if believed
                else occupancy(samdp, soft.policy))
        g = b_E - b_pi  # the visitation gradient of the MaxEnt objective in r
        table = phi.detach()
        gap = float((g @ table).norm())
        ws.append(w.detach().clone())
        mus.append(b_pi @ table)
        actual.append(feature_expectations(samdp, soft.policy, table, kernel).actual)
        seen.append(gap)
        if step > 0:
            gaps.append(gap)
            if gap <= tol or step == iterations:
                break
        # overshooting near the optimum (the rule of the fixed-feature loop: the gap of the
        # step just taken grew)
        if step >= 2 and seen[-1] > seen[-2]:
            for group in opt_w.param_groups:
                group["lr"] *= 0.9
        loss = -(g * (phi @ w)).sum()  # ascend: dL/dr = -(b_E - b_pi)
        opt_w.zero_grad()
        if opt_enc is not None:
            opt_enc.zero_grad()
        loss.backward()
        opt_w.step()
        if opt_enc is not None:
            opt_enc.step()
    result = MCEResult(w=w.detach().clone(), policy=soft.policy, gaps=tuple(gaps),
                       converged=bool(gaps) and gaps[-1] <= tol,
                       method="sa_mce" if believed else "mce", ws=torch.stack(ws),
                       mus=torch.stack(mus), actual_mus=torch.stack(actual))
    return result, table
