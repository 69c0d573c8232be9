"""SAMM-IRL (the paper's Algorithm 3) and the Max-Margin IRL baseline (Algorithm 1) on a
tabular SA-MDP.

Both run the one outer loop of :mod:`neural_samm.irl.loop` (weight step, stopping rules,
history, selection); this module builds its ``evaluate(w)`` for a tabular SA-MDP, generic
over the features (any ``[S, k]`` table, e.g. from a
:class:`~neural_samm.features.FeatureMap`), the forward solver and the adversary:

1. mu~_E, the expert's believed feature expectations (Eq. 11), is given.
2. pi^(0) is a random (seeded) or the uniform policy (:func:`initial_policy`); mu~^(0) its
   believed feature expectations under the adversary.
3. ``evaluate(w^(i))``: pi^(i) = the forward solver's policy for R = w^(i) . phi (step 8)
   and mu~^(i) its believed feature expectations (step 9), exact or sampled.

Options (each recorded in the result):

- ``inner``: ``best_response`` (the best response to the fixed expert adversary, Figure 3b),
  ``robust`` (RSO against the policy's own optimal adversary, Eq. 8) or ``clean`` (value
  iteration on the clean MDP, Algorithm 1).
- ``adversary_mode``: ``fixed`` (the expert's adversary nu, held fixed) or ``adaptive``
  (the adversary re-derived against each observer policy).
- ``expectations``: ``exact`` (occupancy solves) or ``sampled`` (``episodes`` trajectories
  of ``max_steps`` steps per policy).
- ``reward_on``: where the inner solver collects R = w . phi: ``believed`` (R(nu(s)), the
  paper's Appendix A.4, and what the QP compares) or ``true_state``.

Max-Margin IRL is the same loop with ``inner="clean"`` and clean feature expectations
(:func:`max_margin_irl`).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from ..adversaries import Adversary, OptimalAdversary
from ..data import empirical_feature_expectations, sample_demonstrations
from ..rl import PolicyResult
from ..rng import resolve, round_seed
from ..samdp import PerturbationKernel, TabularSAMDP, check_reward_on, feature_expectations
from ..samdp.threads import small_problem_single_threaded
from .loop import (
    QP_KINDS,
    SELECTIONS,
    IRLIteration,
    IRLResult,
    Iterate,
    check_choice,
    max_margin_loop,
)
from .solvers import INNER_SOLVERS, InnerSolver, make_inner_solver

__all__ = [
    "ADVERSARY_MODES",
    "EXPECTATIONS",
    "INITIAL_POLICIES",
    "initial_policy",
    "max_margin_irl",
    "samm_irl",
]

ADVERSARY_MODES = ("fixed", "adaptive")
EXPECTATIONS = ("exact", "sampled")
INITIAL_POLICIES = ("random", "uniform")


def initial_policy(samdp: TabularSAMDP, initial: str = "random", *, seed: int = 0,
                   generator: torch.Generator | None = None) -> Tensor:
    """``[S, A]`` pi^(0): ``random`` (softmax of seeded normal logits, Algorithm 3 step 3:
    "randomly pick an initial policy"; drawn from ``generator`` when given, else from
    ``seed``) or ``uniform``."""
    check_choice("initial", initial, INITIAL_POLICIES)
    S, A = samdp.num_states, samdp.num_actions
    if initial == "uniform":
        return torch.full((S, A), 1.0 / A, dtype=torch.float64, device=samdp.device)
    gen = resolve(seed, generator)
    policy = torch.softmax(torch.randn(S, A, generator=gen, dtype=torch.float64), 1)
    return policy.to(samdp.device)


def checked_features_and_mu(samdp: TabularSAMDP, features: Tensor, expert_mu: Tensor
                            ) -> tuple[Tensor, Tensor]:
    """``(phi [S, k], mu_E [k])`` as float64 on the problem's device, after the checks every
    IRL method needs: the shapes, finite values, and an expert_mu some policy can have
    (every discounted feature expectation, Eq. 10-11, with a distribution P0 and episodes
    that may end early, lies in [min(min phi, 0), max(max phi, 0)] / (1 - gamma))."""
    phi = torch.as_tensor(features, dtype=torch.float64, device=samdp.device)
    mu_E = torch.as_tensor(expert_mu, dtype=torch.float64, device=samdp.device)
    if phi.dim() != 2 or phi.shape[0] != samdp.num_states or mu_E.shape != phi.shape[1:]:
        raise ValueError(f"features must be [S={samdp.num_states}, k] and expert_mu [k]; got "
                         f"{tuple(phi.shape)} and {tuple(mu_E.shape)}")
    gamma = samdp.gamma
    if not bool(torch.isfinite(phi).all()) or not bool(torch.isfinite(mu_E).all()):
        raise ValueError("features and expert_mu must be finite (NaN or inf found)")
    if not bool(phi.any()):
        raise ValueError("features are zero in every state: every reward w . phi is 0, so "
                         "there is no reward to recover")
    slack = 1e-6 * (1.0 + phi.abs().max()) / (1.0 - gamma)
    low = phi.min(0).values.clamp(max=0.0) / (1.0 - gamma)
    high = phi.max(0).values.clamp(min=0.0) / (1.0 - gamma)
    bad = (mu_E < low - slack) | (mu_E > high + slack)
    if bool(bad.any()):
        j = int(bad.nonzero()[0, 0])
        raise ValueError(f"expert_mu[{j}] = {float(mu_E[j]):.6g} is outside what any policy "
                         f"can reach with these features and gamma ([{float(low[j]):.6g}, "
                         f"{float(high[j]):.6g}]); was it computed with other features, "
                         "another gamma or another scale?")
    return phi, mu_E


@small_problem_single_threaded
def samm_irl(samdp: TabularSAMDP, features: Tensor, expert_mu: Tensor, *,
             adversary_kernel: PerturbationKernel | Tensor | None = None,
             adversary: Adversary | None = None, inner: str = "best_response",
             solver: InnerSolver | None = None, adversary_mode: str = "fixed",
             expectations: str = "exact", episodes: int = 500, max_steps: int = 100,
             qp: str = "max_margin", qp_solver: str = "nnls", select: str = "closest",
             reward_on: str = "believed", iterations: int = 30, tol: float = 1e-6,
             eps: float = 1e-4, seed: int = 0, method: str = "samm", initial: str = "random",
             progress: Callable[[IRLIteration], None] | None = None,
             generator: torch.Generator | None = None) -> IRLResult:
    """State-Adversarial Max-Margin IRL, Algorithm 3.

    Args:
        samdp: the SA-MDP (without its reward).
        features: ``[S, k]`` phi of every state (phi(o) is the row of the shown state o).
        expert_mu: ``[k]`` mu~_E, the expert's believed feature expectations (Eq. 11),
            exact or from demonstrations.
        adversary_kernel: the expert's adversary nu (held fixed); ``None`` for no attack.
        adversary: with ``adversary_mode="adaptive"``, the :class:`Adversary` re-derived
            against each observer policy pi^(i) (its reward R = w^(i) . phi); mu~^(i) is
            measured under it and the next best response meets it.
        inner: ``best_response``, ``robust`` or ``clean`` (see the module docs).
        solver: a custom :data:`InnerSolver` (e.g. from :func:`make_inner_solver` with
            SARSA); default: the exact solver of ``inner``.
        adversary_mode: ``fixed`` or ``adaptive``.
        expectations: ``exact`` or ``sampled`` (``episodes`` x ``max_steps`` per policy).
        qp: ``max_margin`` (the QP of step 7) or ``projection``.
        qp_solver: ``nnls`` (exact least-distance form, fast) or ``clarabel`` (cvxpy).
        select: ``last``, ``closest`` or ``mixture``: which w the result reports.
        reward_on: ``believed`` or ``true_state``, for the inner solver.
        iterations: at most this many QP steps.
        tol: stop when the margin falls below it (mu~_E in the hull: no meaningful w).
        eps: stop when ||mu~_E - mu~^(i)|| <= eps (step 11).
        seed: seeds pi^(0), the inner solver's restarts and the sampled expectations.
        initial: pi^(0): ``random`` (softmax of seeded normal logits, Algorithm 3 step 3)
            or ``uniform``.
        method: the name recorded in the result (``samm`` or ``max_margin``).
        progress: called with every new :class:`IRLIteration` (logging, progress bars).
        generator: draw pi^(0), the restarts and the samples from this generator instead
            of ``seed`` (advancing it; :mod:`neural_samm.rng`).

    Returns:
        :class:`IRLResult`.
    """
    for name, value, allowed in [("inner", inner, INNER_SOLVERS),
                                 ("adversary_mode", adversary_mode, ADVERSARY_MODES),
                                 ("expectations", expectations, EXPECTATIONS),
                                 ("qp", qp, QP_KINDS), ("select", select, SELECTIONS),
                                 ("initial", initial, INITIAL_POLICIES)]:
        check_choice(name, value, allowed)
    if adversary_mode == "adaptive" and adversary is None:
        raise ValueError("adversary_mode='adaptive' needs the adversary to re-derive")
    reward_on = check_reward_on(reward_on)
    phi, mu_E = checked_features_and_mu(samdp, features, expert_mu)
    fixed_kernel = samdp.as_kernel(adversary_kernel)
    solve = solver or make_inner_solver(samdp, inner, reward_on=reward_on, seed=seed,
                                        generator=generator)
    sample_round = [0]
    current_kernel = [fixed_kernel]  # the adversary the next inner solve meets

    def measure(policy: Tensor, kernel: PerturbationKernel) -> tuple[Tensor, Tensor]:
        """(mu~, mu) of ``policy`` under ``kernel``: Eq. 11 and 10, exact or sampled."""
        if expectations == "exact":
            fe = feature_expectations(samdp, policy, phi, kernel)
            return fe.believed, fe.actual
        sample_round[0] += 1
        demos = sample_demonstrations(samdp, policy, kernel, episodes=episodes,
                                      max_steps=max_steps, seed=round_seed(seed, sample_round[0]),
                                      generator=generator)
        actual, believed = empirical_feature_expectations(demos, phi)
        return believed, actual

    def observer_kernel(result: PolicyResult, reward: Tensor) -> PerturbationKernel:
        if adversary_mode == "fixed":
            return fixed_kernel
        if inner == "robust" and result.adversary is not None \
                and isinstance(adversary, OptimalAdversary):
            return result.adversary.sparse  # RSO already solved nu*(pi) for this reward
        return adversary.attack(samdp, policy=result.policy, reward=reward, reward_on=reward_on)

    def evaluate(w: Tensor, history) -> Iterate:
        """Steps 8-9: pi^(i) for R = w . phi, and its mu~^(i) under the observer's kernel."""
        reward = phi @ w
        result = solve(reward, current_kernel[0], history[-1].policy if len(history) > 1
                       else None)
        kernel = observer_kernel(result, reward)
        if adversary_mode == "adaptive":
            current_kernel[0] = kernel  # the next best response meets the re-derived adversary
        believed, actual = measure(result.policy, kernel)
        return Iterate(result.policy, believed, actual, value=float(result.value))

    policy = initial_policy(samdp, initial, seed=seed, generator=generator)
    believed, actual = measure(policy, fixed_kernel)
    return max_margin_loop(
        mu_E, evaluate, initial=Iterate(policy, believed, actual), weight_step=qp,
        qp_solver=qp_solver, select=select, iterations=iterations, tol=tol, eps=eps,
        progress=progress, method=method, features=phi,
        options={"inner": inner, "adversary_mode": adversary_mode,
                 "expectations": expectations, "qp": qp, "reward_on": reward_on,
                 "initial": initial})


@small_problem_single_threaded
def max_margin_irl(samdp: TabularSAMDP, features: Tensor, expert_mu: Tensor, **kwargs
                   ) -> IRLResult:
    """Abbeel & Ng's Max-Margin IRL (Algorithm 1): the baseline that ignores the adversary.

    The same loop as :func:`samm_irl` with a clean inner solver (value iteration) and the
    learner's feature expectations computed without attack. ``expert_mu`` is whatever the
    recorded demonstrations give (recorded through the adversary, so in general mu~_E).
    """
    kwargs = {**kwargs, "adversary_kernel": None, "adversary_mode": "fixed",
              "method": "max_margin"}
    kwargs.setdefault("inner", "clean")
    return samm_irl(samdp, features, expert_mu, **kwargs)
