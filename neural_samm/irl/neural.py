"""Neural SAMM-IRL: Algorithm 3 over a learned encoder phi_theta, optionally trained jointly.

Believed feature expectations over embeddings are linear in the feature table:

    mu~_pi(theta) = sum_s d_pi(s) sum_o nu(o | s) phi_theta(obs(o)) = b_pi . phi_theta(obs)

with b_pi(o) = sum_s d_pi(s) nu(o | s), the discounted frequency with which o is *shown*.
So the loop (the one outer loop of :mod:`neural_samm.irl.loop`) keeps, for the expert and
every learner policy, its shown-state occupancy b (exact, or the discounted counts of the
demonstrations), and with joint training re-reads every mu~ in the current encoder before
each weight step (the loop's ``measure``).

Joint training (``joint=True``): a first pass of ``iterations`` QP steps in which, after
each QP step and with w fixed, the encoder takes a few Adam steps on

    maximise   min_j w . (mu~_E(theta) - mu~_j(theta))  -  2 H L(theta) delta

the max-margin separation of the expert from the learners minus the perturbation
degradation bound (the robust separability condition: a margin survives an adversary of
radius delta only if it exceeds 2 H L delta, H = 1 / (1 - gamma) the effective horizon and
L the encoder's certified Lipschitz bound, Lemma 1). The w of each joint iterate belongs
to the encoder of its time, so a second pass refits SAMM-IRL on the final, frozen encoder;
its result is the one reported. ``docs/neural.md`` explains the objective.

Options (defaults keep the plain objective): ``joint_anchor`` a > 0 subtracts
``a * mean_s ||phi_theta(s) - phi_0(s)||^2`` (a trust region around the encoder's table at
the start of the loop); ``joint_params="head"`` trains only the last Linear layer. Measured
on the paper grid and an objectworld (docs/neural.md) neither makes joint training beat the
frozen encoder.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import torch
from torch import Tensor

from ..features import FeatureMap
from ..samdp import PerturbationKernel, TabularSAMDP, occupancy
from .loop import IRLIteration, IRLResult, Iterate, max_margin_loop
from .samm import initial_policy, samm_irl
from .solvers import InnerSolver, make_inner_solver

__all__ = ["neural_samm_irl", "shown_occupancy"]


def shown_occupancy(samdp: TabularSAMDP, policy: Tensor,
                    kernel: PerturbationKernel) -> Tensor:
    """``[S]`` b(o) = sum_s d(s) nu(o | s): discounted frequency of each shown state."""
    d = occupancy(samdp, policy, kernel)
    return torch.zeros_like(d).index_add_(0, kernel.index.reshape(-1),
                                          (d.unsqueeze(1) * kernel.weight).reshape(-1))


def neural_samm_irl(samdp: TabularSAMDP, encoder: FeatureMap, observations: Tensor,
                    expert_shown: Tensor, *, adversary_kernel=None, inner: str = "best_response",
                    solver: InnerSolver | None = None, qp: str = "projection",
                    select: str = "closest", reward_on: str = "believed",
                    iterations: int = 30, tol: float = 1e-6, joint: bool = False,
                    joint_steps: int = 20, joint_lr: float = 1e-2, delta: float = 1.0,
                    joint_anchor: float = 0.0, joint_params: str = "all",
                    seed: int = 0, progress: Callable[[IRLIteration], None] | None = None
                    ) -> IRLResult:
    """Neural SAMM-IRL (Algorithm 3 over phi_theta; see the module docs).

    Args:
        samdp: the SA-MDP.
        encoder: a learned :class:`FeatureMap` (trained in place when ``joint``).
        observations: ``[S, *obs]`` the observation of every state (``grid.observe``).
        expert_shown: ``[S]`` the expert's shown-state occupancy b_E (exact:
            :func:`shown_occupancy`; from demonstrations: discounted counts of the observed
            states divided by the number of episodes).
        adversary_kernel: the expert's fixed adversary nu.
        inner, solver, qp, select, reward_on, iterations, tol, seed: as in
            :func:`~neural_samm.irl.samm_irl`.
        joint: train the encoder after each QP step.
        joint_steps, joint_lr: Adam steps and learning rate of each joint update.
        joint_anchor: weight of the drift penalty from the initial feature table (0: none).
        joint_params: ``all`` parameters or only the ``head`` (last Linear).
        delta: the adversary's perturbation radius in observation units (Lemma 1).
        progress: called with each new iterate (of the reported run).

    Returns:
        :class:`~neural_samm.irl.IRLResult` (method ``neural_samm``) on the final encoder's
        table: ``features [S, k]``, ``recovered_reward`` = features @ w, and
        ``joint_objective`` (the joint pass's objective per update; empty without it).
    """
    kernel = samdp.as_kernel(adversary_kernel)
    solve = solver or make_inner_solver(samdp, inner, reward_on=reward_on, seed=seed)
    b_E = torch.as_tensor(expert_shown, dtype=torch.float64)
    if b_E.shape != (samdp.num_states,):
        raise ValueError(f"expert_shown must be [S]={samdp.num_states}, got {tuple(b_E.shape)}")

    def table() -> Tensor:
        with torch.no_grad():
            return encoder(observations).to(torch.float64)

    joint_log: tuple[float, ...] = ()
    if joint:
        joint_log = _joint_pass(samdp, encoder, observations, b_E, kernel, solve, table,
                                qp=qp, iterations=iterations, tol=tol, seed=seed,
                                steps=joint_steps, lr=joint_lr, delta=delta,
                                anchor=joint_anchor, params=joint_params)
    # the w of each joint iterate belongs to the encoder of its time: refit on the final one
    phi = table()
    result = samm_irl(samdp, phi, b_E @ phi, adversary_kernel=kernel, inner=inner,
                      solver=solve, qp=qp, select=select, reward_on=reward_on,
                      iterations=iterations, tol=tol, seed=seed, method="neural_samm",
                      progress=progress)
    return dataclasses.replace(result, features=phi, joint_objective=joint_log)


def _joint_pass(samdp, encoder, observations, b_E, kernel, solve, table, *, qp, iterations,
                tol, seed, steps, lr, delta, anchor, params) -> tuple[float, ...]:
    """The joint pass: the loop with a joint encoder update before each inner solve.

    Every mu~ is b . phi_theta (b: a policy's shown-state occupancy), so ``measure`` re-reads
    the expert's and every learner's mu~ in the current encoder before each weight step.
    Returns the joint objective after each update.
    """
    horizon = 1.0 / (1.0 - samdp.gamma)
    phi0 = table().float()
    log: list[float] = []

    def shown_of(history) -> Tensor:
        return torch.stack([h.info["shown"] for h in history])

    def measure(history) -> tuple[Tensor, Tensor]:
        phi = table()
        return b_E @ phi, shown_of(history) @ phi

    def evaluate(w: Tensor, history) -> Iterate:
        log.append(_joint_update(encoder, observations, b_E, shown_of(history), w,
                                 horizon=horizon, delta=delta, steps=steps, lr=lr,
                                 anchor=anchor, anchor_table=phi0, params=params))
        phi = table()
        result = solve(phi @ w, kernel, history[-1].policy)
        shown = shown_occupancy(samdp, result.policy, kernel)
        return Iterate(result.policy, shown @ phi, value=float(result.value),
                       info={"shown": shown})

    policy = initial_policy(samdp, "random", seed=seed)
    shown = shown_occupancy(samdp, policy, kernel)
    max_margin_loop(b_E @ table(), evaluate, initial=Iterate(policy, shown @ table(),
                                                             info={"shown": shown}),
                    weight_step=qp, iterations=iterations, tol=tol, eps=None,
                    measure=measure, method="neural_samm_joint")
    return tuple(log)


def _joint_update(encoder: FeatureMap, observations: Tensor, b_E: Tensor, shown: Tensor,
                  w: Tensor, *, horizon: float, delta: float, steps: int, lr: float,
                  anchor: float = 0.0, anchor_table: Tensor | None = None,
                  params: str = "all") -> float:
    """Adam steps on min_j w.(mu~_E - mu~_j) - 2 H L delta; returns the final objective."""
    params = _joint_parameters(encoder, params)
    if not params:
        raise ValueError("joint training needs an encoder with trainable parameters")
    opt = torch.optim.Adam(params, lr=lr)
    gaps = (b_E.unsqueeze(0) - shown).float()  # [n, S]
    wf = w.float()
    def robust_margin() -> Tensor:
        phi = encoder(observations)
        margin = (gaps @ phi @ wf).min()
        out = margin - 2.0 * horizon * _differentiable_lipschitz(encoder) * delta
        if anchor > 0:
            out = out - anchor * (phi - anchor_table).pow(2).sum(-1).mean()
        return out

    encoder.train()
    for _ in range(steps):
        objective = robust_margin()
        opt.zero_grad()
        (-objective).backward()
        opt.step()
    encoder.eval()
    with torch.no_grad():
        return float(robust_margin())


def _joint_parameters(encoder: FeatureMap, which: str) -> list[Tensor]:
    if which == "head":
        last = [m for m in encoder.modules() if isinstance(m, torch.nn.Linear)][-1:]
        params = [p for m in last for p in m.parameters() if p.requires_grad]
    elif which == "all":
        params = [p for p in encoder.parameters() if p.requires_grad]
    else:
        raise ValueError(f"joint_params must be all or head, got {which!r}")
    return params


def _differentiable_lipschitz(encoder: FeatureMap) -> Tensor:
    """A differentiable certified Lipschitz bound of an MLP encoder.

    The product of the exact spectral norms of its Linear layers times 1/4 (the sigmoid
    head; ReLU is 1-Lipschitz) times the largest fixed input scale. Encoders with other
    layers (convolutions) contribute no penalty here: their bound is not differentiable in
    closed form.
    """
    if any(isinstance(m, torch.nn.modules.conv._ConvNd) for m in encoder.modules()):
        return torch.tensor(0.0)
    bound = torch.tensor(0.25)
    scale = getattr(encoder, "input_scale", None)
    if isinstance(scale, Tensor):  # a fixed input scaling s: ||W_1 diag(s)|| <= ||W_1|| max|s|
        bound = bound * scale.abs().max()
    for m in encoder.modules():
        if isinstance(m, torch.nn.Linear):
            bound = bound * torch.linalg.matrix_norm(m.weight, ord=2)
    return bound
