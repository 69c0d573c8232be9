"""SAMM-IRL (the paper's Algorithm 3) and the Max-Margin IRL baseline (Algorithm 1).

The loop, generic over the features (any ``[S, k]`` table, e.g. from a
:class:`~neural_samm.features.FeatureMap`), the forward solver and the adversary:

1. mu~_E, the expert's believed feature expectations (Eq. 11), is given.
2. pi^(0) is a random (seeded) or the uniform policy; mu~^(0) its believed feature
   expectations under the adversary.
3. Repeat: w^(i) from the max-margin QP (step 7) or the projection variant; stop when the
   margin falls below ``tol``; pi^(i) = the forward solver's policy for R = w^(i) . phi
   (step 8); mu~^(i) its believed feature expectations (step 9); stop when
   ||mu~_E - mu~^(i)|| <= ``eps`` (step 11).

Options (each recorded in the result):

- ``inner``: ``best_response`` (the best response to the fixed expert adversary, Figure 3b),
  ``robust`` (RSO against the policy's own optimal adversary, Eq. 8) or ``clean`` (value
  iteration on the clean MDP, Algorithm 1).
- ``adversary_mode``: ``fixed`` (the expert's adversary nu, held fixed) or ``adaptive``
  (the adversary re-derived against each observer policy).
- ``expectations``: ``exact`` (occupancy solves) or ``sampled`` (``episodes`` trajectories
  of ``max_steps`` steps per policy).
- ``reward_on``: where the inner solver collects R = w . phi: ``believed`` (R(nu(s)), the
  paper's Appendix A.4, and what the QP compares) or ``true``.

Max-Margin IRL is the same loop with ``inner="clean"`` and clean feature expectations
(:func:`max_margin_irl`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor

from ..adversaries import Adversary
from ..data import empirical_feature_expectations, sample_demonstrations
from ..rl import PolicyResult
from ..samdp import PerturbationKernel, TabularSAMDP, feature_expectations
from .max_margin import max_margin_step, mixture_weights, projection_step
from .solvers import INNER_SOLVERS, InnerSolver, make_inner_solver

__all__ = [
    "ADVERSARY_MODES",
    "EXPECTATIONS",
    "INNER_SOLVERS",
    "QP_KINDS",
    "SELECTIONS",
    "IRLIteration",
    "IRLResult",
    "InnerSolver",
    "make_inner_solver",
    "max_margin_irl",
    "samm_irl",
]

ADVERSARY_MODES = ("fixed", "adaptive")
EXPECTATIONS = ("exact", "sampled")
QP_KINDS = ("max_margin", "projection")
SELECTIONS = ("last", "closest", "mixture")


@dataclass(frozen=True)
class IRLIteration:
    """One pass of the loop.

    Attributes:
        index: i (0 for the initial policy).
        w: ``[k]`` w^(i) (``None`` for i = 0).
        margin: the QP's margin t^(i) (projection: ||mu~_E - mu_bar||; nan for i = 0).
        believed_mu: ``[k]`` mu~^(i) (Eq. 11).
        actual_mu: ``[k]`` mu^(i) (Eq. 10) when the expectations are exact, else the
            empirical one.
        distance: ||mu~_E - mu~^(i)||_2.
        policy: ``[S, A]`` pi^(i).
        inner_value: the forward solver's objective for R = w^(i) . phi (nan for i = 0).
    """

    index: int
    w: Tensor | None
    margin: float
    believed_mu: Tensor
    actual_mu: Tensor
    distance: float
    policy: Tensor
    inner_value: float


@dataclass(frozen=True)
class IRLResult:
    """The whole history of a run and the reward it selects.

    ``w`` and ``policy`` follow ``select``: ``last`` (the last w with a positive margin),
    ``closest`` (the w whose policy's mu~ came closest to mu~_E) or ``mixture`` (the
    lambda-weighted w of Abbeel & Ng's mixed policy; ``policy`` is then the lambda-mixture
    of the per-state action distributions, and the mixed policy itself draws pi^(i) with
    probability lambda_i once per episode).
    """

    method: str
    inner: str
    adversary_mode: str
    expectations: str
    qp: str
    select: str
    reward_on: str
    expert_mu: Tensor
    history: tuple[IRLIteration, ...]
    converged: bool
    stop_reason: str
    mixture: Tensor = field(repr=False)

    @property
    def iterations(self) -> int:
        """Number of QP steps taken (policies beyond pi^(0))."""
        return len(self.history) - 1

    def weights(self, select: str | None = None) -> Tensor:
        """``[k]`` the recovered w under a selection rule (default: the run's)."""
        return self._pick(select or self.select)[0]

    @property
    def w(self) -> Tensor:
        return self.weights()

    @property
    def policy(self) -> Tensor:
        return self._pick(self.select)[1]

    @property
    def closest(self) -> IRLIteration:
        """The iterate (i >= 1) whose mu~ is closest to the expert's."""
        return min(self.history[1:], key=lambda it: it.distance)

    @property
    def final_distance(self) -> float:
        """||mu~_E - mu~|| of the selected policy (for ``mixture``, of the mixed mu~)."""
        if self.select == "mixture":
            mus = torch.stack([it.believed_mu for it in self.history])
            return float((self.expert_mu - self.mixture @ mus).norm())
        return self._pick(self.select)[2].distance

    def _pick(self, select: str) -> tuple[Tensor, Tensor, IRLIteration]:
        if select not in SELECTIONS:
            raise ValueError(f"select must be one of {', '.join(SELECTIONS)}; got {select!r}")
        if len(self.history) < 2:
            raise ValueError("no QP step was taken: the initial policy already matches")
        if select == "last":
            it = self.history[-1]
            return it.w, it.policy, it
        if select == "closest":
            it = self.closest
            return it.w, it.policy, it
        lam = self.mixture
        ws = torch.stack([it.w for it in self.history[1:]])
        lam_w = lam[1:] / lam[1:].sum() if float(lam[1:].sum()) > 0 else torch.full_like(
            lam[1:], 1.0 / len(ws))
        policies = torch.stack([it.policy for it in self.history])
        mixed = torch.einsum("n,nsa->sa", lam, policies)
        return lam_w @ ws, mixed, self.closest


def _check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(allowed)}; got {value!r}")


def samm_irl(samdp: TabularSAMDP, features: Tensor, expert_mu: Tensor, *,
             adversary_kernel: PerturbationKernel | Tensor | None = None,
             adversary: Adversary | None = None, inner: str = "best_response",
             solver: InnerSolver | None = None, adversary_mode: str = "fixed",
             expectations: str = "exact", episodes: int = 500, max_steps: int = 100,
             qp: str = "max_margin", qp_solver: str = "nnls", select: str = "closest",
             reward_on: str = "believed", iterations: int = 30, tol: float = 1e-6,
             eps: float = 1e-4, seed: int = 0, method: str = "samm", initial: str = "random",
             progress: Callable[[IRLIteration], None] | None = None) -> IRLResult:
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
        reward_on: ``believed`` or ``true``, for the inner solver.
        iterations: at most this many QP steps.
        tol: stop when the margin falls below it (mu~_E in the hull: no meaningful w).
        eps: stop when ||mu~_E - mu~^(i)|| <= eps (step 11).
        seed: seeds pi^(0), the inner solver's restarts and the sampled expectations.
        initial: pi^(0): ``random`` (softmax of seeded normal logits, Algorithm 3 step 3)
            or ``uniform``.
        method: the name recorded in the result (``samm`` or ``max_margin``).
        progress: called with every new :class:`IRLIteration` (logging, progress bars).

    Returns:
        :class:`IRLResult`.
    """
    for name, value, allowed in [("inner", inner, INNER_SOLVERS),
                                 ("adversary_mode", adversary_mode, ADVERSARY_MODES),
                                 ("expectations", expectations, EXPECTATIONS),
                                 ("qp", qp, QP_KINDS), ("select", select, SELECTIONS),
                                 ("initial", initial, ("random", "uniform"))]:
        _check_choice(name, value, allowed)
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    if adversary_mode == "adaptive" and adversary is None:
        raise ValueError("adversary_mode='adaptive' needs the adversary to re-derive")
    phi = torch.as_tensor(features, dtype=torch.float64, device=samdp.device)
    mu_E = torch.as_tensor(expert_mu, dtype=torch.float64, device=samdp.device)
    if phi.dim() != 2 or phi.shape[0] != samdp.num_states or mu_E.shape != phi.shape[1:]:
        raise ValueError(f"features must be [S={samdp.num_states}, k] and expert_mu [k]; got "
                         f"{tuple(phi.shape)} and {tuple(mu_E.shape)}")
    fixed_kernel = samdp.as_kernel(adversary_kernel)
    solve = solver or make_inner_solver(samdp, inner, reward_on=reward_on, seed=seed)
    sample_round = [0]

    def expectations_of(policy: Tensor, kernel: PerturbationKernel) -> tuple[Tensor, Tensor]:
        if expectations == "exact":
            fe = feature_expectations(samdp, policy, phi, kernel)
            return fe.believed, fe.actual
        sample_round[0] += 1
        demos = sample_demonstrations(samdp, policy, kernel, episodes=episodes,
                                      max_steps=max_steps, seed=seed * 100_003 + sample_round[0])
        actual, believed = empirical_feature_expectations(demos, phi)
        return believed, actual

    def observer_kernel(result: PolicyResult, reward: Tensor) -> PerturbationKernel:
        if adversary_mode == "fixed":
            return fixed_kernel
        if inner == "robust" and result.adversary is not None and adversary.name == "optimal":
            return result.adversary.sparse
        return adversary.attack(samdp, policy=result.policy, reward=reward, reward_on=reward_on)

    S, A = samdp.num_states, samdp.num_actions
    if initial == "uniform":
        policy = torch.full((S, A), 1.0 / A, dtype=torch.float64, device=samdp.device)
    else:  # Algorithm 3, step 3: "randomly pick an initial policy"
        gen = torch.Generator().manual_seed(int(seed))
        policy = torch.softmax(torch.randn(S, A, generator=gen, dtype=torch.float64), 1)
        policy = policy.to(samdp.device)
    believed, actual = expectations_of(policy, fixed_kernel)
    history = [IRLIteration(0, None, float("nan"), believed, actual,
                            float((mu_E - believed).norm()), policy, float("nan"))]
    if progress:
        progress(history[0])
    mu_bar = believed
    current_kernel = fixed_kernel
    converged, stop_reason = False, "iterations"
    for i in range(1, iterations + 1):
        if qp == "max_margin":
            step = max_margin_step(mu_E, torch.stack([h.believed_mu for h in history]),
                                   solver=qp_solver, tol=tol)
            if step.converged:
                converged, stop_reason = True, "margin below tol"
                break
            w, margin = step.w, step.margin
        else:
            if i > 1:
                _, mu_bar, _ = projection_step(mu_E, mu_bar, history[-1].believed_mu)
            w = mu_E - mu_bar
            margin = float(w.norm())
            if margin < tol:
                converged, stop_reason = True, "margin below tol"
                break
            w = w / margin
        reward = phi @ w
        result = solve(reward, current_kernel, history[-1].policy if i > 1 else None)
        kernel = observer_kernel(result, reward)
        if adversary_mode == "adaptive":
            current_kernel = kernel  # the next best response meets the re-derived adversary
        believed, actual = expectations_of(result.policy, kernel)
        it = IRLIteration(i, w, float(margin), believed, actual,
                          float((mu_E - believed).norm()), result.policy, float(result.value))
        history.append(it)
        if progress:
            progress(it)
        if it.distance <= eps:
            converged, stop_reason = True, "feature expectations matched"
            break
    mus = torch.stack([h.believed_mu for h in history])
    lam = mixture_weights(mu_E, mus)
    if len(history) < 2:
        raise RuntimeError("SAMM-IRL stopped before its first QP step: mu~_E equals mu~^(0)")
    return IRLResult(method=method, inner=inner, adversary_mode=adversary_mode,
                     expectations=expectations, qp=qp, select=select, reward_on=reward_on,
                     expert_mu=mu_E, history=tuple(history), converged=converged,
                     stop_reason=stop_reason, mixture=lam)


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
