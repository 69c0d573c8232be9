"""Maximum causal entropy IRL (Ziebart et al. 2010) and its SA-MDP counterpart.

``mce_irl`` ascends the dual of the maximum causal entropy problem: with R_w = phi w and
pi_w the soft-optimal policy for R_w (:func:`~neural_samm.rl.soft.soft_value_iteration`),
the gradient of the demonstrations' causal log-likelihood in w is

    g(w) = mu_E - mu_{pi_w}            (discounted feature expectations, Eq. 10)

and it is concave in w; the loop stops when ||g|| <= tol (the feature gap).

``sa_mce_irl`` is the MaxEnt sibling of SAMM-IRL: the soft expert of the SA-MDP (the soft
policy fed shown states, see :mod:`neural_samm.rl.soft`) and the demonstrations are compared
through *believed* feature expectations (Eq. 11), g(w) = mu~_E - mu~_{pi_w o nu}, the
quantity SAMM-IRL matches. With the identity kernel the two coincide. Under an adversary
this is moment matching on what the expert was shown, not the exact likelihood gradient of
the attacked demonstrations (which has no closed form); docs/equations.md says so.

The learner's expectations (``expectations``, as SAMM-IRL's): ``exact``, mu_{pi_w} (Eq. 10)
or mu~_{pi_w o nu} (Eq. 11) from the discounted occupancy of pi_w; or ``sampled``, their
Monte Carlo estimates from ``episodes`` trajectories of at most ``max_steps`` steps of pi_w
(Algorithm 3, step 9: "generate trajectories using pi^(i) under state perturbations nu and
calculate mu~^(i)"): for ``sa_mce`` the policy acts on shown states o_t ~ nu(. | s_t) and
the believed features are those of the shown states; for ``mce`` there is no adversary
(:func:`~neural_samm.data.sample_demonstrations`,
:func:`~neural_samm.data.empirical_feature_expectations`). Every evaluation of g draws
fresh trajectories from one generator (``seed`` or ``generator``, :mod:`neural_samm.rng`),
so the gradient is unbiased (up to the truncation at ``max_steps``, at most
gamma^max_steps / (1 - gamma) per feature) with a standard deviation of order
1 / sqrt(episodes); the gap then never falls below that noise, the stopping rule rarely
fires and the run takes its ``iterations`` steps.

Steps on w (torch optimisers driven by g; nothing is differentiated through the solver):
L-BFGS (``optimizer="lbfgs"``, the default for ``mce`` with exact expectations) minimises
the negative dual, E_P0[V_w] - w . mu_E, whose gradient is -g(w) (the soft value's
derivative in w is the policy's discounted feature expectation), with a strong-Wolfe line
search for ``mce_irl``; ``sa_mce_irl`` has no such objective (its g is moment matching), so
L-BFGS takes fixed steps ``lr`` there. Adam (``lr``, multiplied by 0.9 whenever the gap
grows, so the fixed-step oscillation near the optimum dies out, and under sampling the
step shrinks as the noise takes over) is the first-order alternative and the default for
``sa_mce`` and for sampled expectations. L-BFGS with sampled expectations is refused: its
curvature pairs are differences of noisy gradients and its line search compares noisy
values.

Each soft solve starts from the previous one (its values and its Newton factorisation,
:class:`~neural_samm.rl.soft.PolicySystem`); with exact expectations on more than
:data:`~neural_samm.samdp.operators.DENSE_MAX_STATES` states and no adversary the occupancy
is refined from that factorisation too (:meth:`~neural_samm.rl.soft.PolicySystem.occupancy`).
:class:`MCELearner` is that per-iteration work on its own (``benchmarks/peers_maxent.py``
times it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..data import empirical_feature_expectations, sample_demonstrations
from ..rl.soft import SoftResult, soft_value_iteration
from ..rng import resolve
from ..samdp import PerturbationKernel, TabularSAMDP, feature_expectations
from ..samdp.operators import DENSE_MAX_STATES
from ..samdp.threads import small_problem_single_threaded
from .loop import check_choice
from .samm import EXPECTATIONS, checked_features_and_mu

__all__ = ["MCE_OPTIMIZERS", "LearnerStep", "MCELearner", "MCEResult", "mce_irl",
           "sa_mce_irl"]

MCE_OPTIMIZERS = ("adam", "lbfgs")
#: accuracy of each soft solve: the line search compares dual values whose differences near
#: the optimum are ~ gap^2, far below the solvers' default 1e-10
_SOLVE_TOL = 1e-13


@dataclass(frozen=True)
class MCEResult:
    """The recovered reward weights and the soft policy they induce.

    Attributes:
        w: ``[k]`` weights (R = phi w).
        policy: ``[S, A]`` the soft policy of w (on observations under an adversary).
        gaps: ||mu_E - mu_{pi_w}|| after each step (the stopping quantity; sampled
            expectations: its estimate).
        converged: ``gaps[-1] <= tol``.
        method: ``mce`` or ``sa_mce``.
        ws, mus: ``[n + 1, k]`` w and the learner's compared feature expectations (actual
            for ``mce``, believed for ``sa_mce``) before the first step (w = 0) and after
            each step; ``actual_mus`` its actual ones (Eq. 10).
        expectations: ``exact`` or ``sampled``.
        evaluations: soft solves (and learner measurements) of the run, line searches
            included.
    """

    w: Tensor
    policy: Tensor
    gaps: tuple[float, ...]
    converged: bool
    method: str
    ws: Tensor | None = None
    mus: Tensor | None = None
    actual_mus: Tensor | None = None
    expectations: str = "exact"
    evaluations: int = 0

    @property
    def iterations(self) -> int:
        return len(self.gaps)

    def as_irl_result(self, expert_mu: Tensor, options: dict | None = None):
        """The run as the :class:`~neural_samm.irl.loop.IRLResult` the jobs read: one
        :class:`~neural_samm.irl.loop.IRLIteration` per step (the w = 0 start first), with
        ``distance`` the feature gap and ``select="last"`` (MaxEnt's answer is the final w
        of its concave dual, not an iterate chosen afterwards); only the last iterate holds
        its policy. ``margin`` and ``inner_value`` are nan (no QP, no inner objective)."""
        from .loop import IRLIteration, IRLResult

        n = self.ws.shape[0]
        history = []
        for i in range(n):
            mu = self.mus[i]
            history.append(IRLIteration(
                index=i, w=None if i == 0 else self.ws[i], margin=math.nan,
                believed_mu=mu, actual_mu=self.actual_mus[i],
                distance=float((expert_mu.to(mu) - mu).norm()),
                policy=self.policy if i == n - 1 else None, inner_value=math.nan))
        mixture = torch.zeros(n, dtype=torch.float64)
        mixture[-1] = 1.0
        return IRLResult(method=self.method, options=dict(options or {}),
                         expert_mu=expert_mu, history=tuple(history),
                         converged=self.converged,
                         stop_reason="tol" if self.converged else "iterations",
                         mixture=mixture, select="last")


@dataclass(frozen=True)
class LearnerStep:
    """What one learner evaluation gives: the soft solve and the policy's expectations.

    Attributes:
        soft: the soft solve of R = phi w (its ``policy``, ``values``, ``system``).
        believed_mu, actual_mu: ``[k]`` mu~ (Eq. 11) and mu (Eq. 10) of the policy (equal
            without an adversary), exact or sampled.
    """

    soft: SoftResult
    believed_mu: Tensor
    actual_mu: Tensor


def _check_count(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    return value


class MCELearner:
    """The learner of one (SA-)MCE IRL run: for weights w, the soft policy of R = phi w and
    its feature expectations, what one iteration of :func:`mce_irl` / :func:`sa_mce_irl`
    computes (module docs). Each call starts its soft solve from the previous call's values
    and factorisation; sampled expectations draw from one generator across calls.

    Args:
        samdp: the problem.
        features: ``[S, k]`` float64 phi.
        adversary_kernel: the kernel the soft policy is fed shown states from (``sa_mce``),
            or ``None`` (``mce``: no adversary).
        temperature, reward_on: of :func:`~neural_samm.rl.soft.soft_value_iteration`.
        expectations: ``exact`` or ``sampled``.
        episodes, max_steps: the sampled trajectories per evaluation.
        seed, generator: where the samples come from (:mod:`neural_samm.rng`).
    """

    def __init__(self, samdp: TabularSAMDP, features: Tensor,
                 adversary_kernel: PerturbationKernel | Tensor | None = None, *,
                 temperature: float = 1.0, reward_on: str = "believed",
                 expectations: str = "exact", episodes: int = 500, max_steps: int = 100,
                 seed: int | None = 0, generator: torch.Generator | None = None):
        check_choice("expectations", expectations, EXPECTATIONS)
        self.episodes = _check_count("episodes", episodes)
        self.max_steps = _check_count("max_steps", max_steps)
        self.samdp, self.phi, self.kernel = samdp, features, adversary_kernel
        self.temperature, self.reward_on, self.expectations = temperature, reward_on, \
            expectations
        self.generator = (resolve(seed, generator, device=samdp.device)
                          if expectations == "sampled" else None)
        self.evaluations = 0
        self._last: SoftResult | None = None

    def __call__(self, w: Tensor) -> LearnerStep:
        last = self._last
        soft = soft_value_iteration(self.samdp, self.phi @ w, self.kernel,
                                    temperature=self.temperature, reward_on=self.reward_on,
                                    tol=_SOLVE_TOL, value_under_attack=False,
                                    init=None if last is None else last.values,
                                    system=None if last is None else last.system)
        self._last = soft  # the next, nearby w's solve starts here
        self.evaluations += 1
        believed, actual = self._measure(soft)
        return LearnerStep(soft=soft, believed_mu=believed, actual_mu=actual)

    def _measure(self, soft: SoftResult) -> tuple[Tensor, Tensor]:
        """(mu~, mu) of the soft policy: Eq. 11 and Eq. 10, exact or sampled."""
        samdp, phi, policy = self.samdp, self.phi, soft.policy
        if self.expectations == "sampled":
            demos = sample_demonstrations(samdp, policy, self.kernel, episodes=self.episodes,
                                          max_steps=self.max_steps, generator=self.generator)
            actual, believed = empirical_feature_expectations(demos, phi)
            return believed, actual
        if self.kernel is None and soft.system is not None \
                and samdp.num_states > DENSE_MAX_STATES:
            d = soft.system.occupancy(samdp, policy, tol=_SOLVE_TOL)
            if d is not None:
                mu = d @ phi
                return mu, mu
        fe = feature_expectations(samdp, policy, phi, self.kernel)
        return fe.believed, fe.actual


def _run(method: str, samdp: TabularSAMDP, features: Tensor, expert_mu: Tensor,
         kernel: PerturbationKernel | Tensor | None, *, temperature: float, reward_on: str,
         lr: float, iterations: int, tol: float, optimizer: str | None, expectations: str,
         episodes: int, max_steps: int, seed: int | None,
         generator: torch.Generator | None) -> MCEResult:
    check_choice("expectations", expectations, EXPECTATIONS)
    sampled = expectations == "sampled"
    believed = method == "sa_mce"
    if optimizer is None:
        optimizer = "lbfgs" if method == "mce" and not sampled else "adam"
    if optimizer not in MCE_OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {', '.join(MCE_OPTIMIZERS)}; got "
                         f"{optimizer!r}")
    if optimizer == "lbfgs" and sampled:
        raise ValueError("optimizer='lbfgs' needs exact expectations (its curvature pairs "
                         "and line search need the exact gradient); use optimizer='adam' "
                         "with expectations='sampled'")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations must be an int >= 1, got {iterations!r}")
    for name, value in (("lr", lr), ("tol", tol)):
        if isinstance(value, bool) or not (math.isfinite(float(value)) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    phi, mu_E = checked_features_and_mu(samdp, features, expert_mu)
    learner = MCELearner(samdp, phi, kernel if believed else None, temperature=temperature,
                         reward_on=reward_on, expectations=expectations, episodes=episodes,
                         max_steps=max_steps, seed=seed, generator=generator)
    w = torch.zeros(phi.shape[1], dtype=torch.float64, requires_grad=True)
    # mce has the dual's value, P0 . V_w - w . mu_E (its gradient is -g(w)), for a line search
    search = "strong_wolfe" if not believed else None
    opt = (torch.optim.Adam([w], lr=lr) if optimizer == "adam"
           else torch.optim.LBFGS([w], lr=lr if believed else 1.0, max_iter=1,
                                  history_size=20, line_search_fn=search,
                                  tolerance_grad=0.0, tolerance_change=0.0))  # ours: tol
    gaps: list[float] = []
    ws: list[Tensor] = []
    mus: list[Tensor] = []
    actual: list[Tensor] = []
    state: dict[str, Tensor] = {}

    def gradient() -> Tensor:
        step = learner(w.detach())
        gap = mu_E - (step.believed_mu if believed else step.actual_mu)
        state["policy"], state["gap"], state["w"] = step.soft.policy, gap, w.detach().clone()
        state["actual"] = step.actual_mu
        state["dual"] = samdp.initial @ step.soft.values - w.detach() @ mu_E
        return gap

    def current() -> Tensor:
        """The gap at the current w: the last evaluation's when it was of this w (Adam and
        L-BFGS without a line search call the closure at the point they step from, which
        the previous iteration evaluated already), else a new evaluation."""
        if "w" in state and torch.equal(state["w"], w.detach()):
            return state["gap"]
        return gradient()

    def closure() -> Tensor:
        opt.zero_grad()
        w.grad = -current()  # ascend the concave dual: minimise its negative
        return state["dual"]

    def record() -> None:
        ws.append(state["w"])
        mus.append(mu_E - state["gap"])
        actual.append(state["actual"])

    gradient()  # the start, w = 0
    record()
    for _ in range(iterations):
        opt.step(closure)
        gaps.append(float(current().norm()))  # the gap of the iterate the step reached
        record()
        if gaps[-1] <= tol:
            break
        if len(gaps) > 1 and gaps[-1] > gaps[-2]:  # overshooting near the optimum
            for group in opt.param_groups:
                group["lr"] *= 0.9
    return MCEResult(w=w.detach().clone(), policy=state["policy"], gaps=tuple(gaps),
                     converged=gaps[-1] <= tol, method=method, ws=torch.stack(ws),
                     mus=torch.stack(mus), actual_mus=torch.stack(actual),
                     expectations=expectations, evaluations=learner.evaluations)


@small_problem_single_threaded
def mce_irl(samdp: TabularSAMDP, features: Tensor, expert_mu: Tensor, *,
            temperature: float = 1.0, lr: float = 0.1, iterations: int = 500,
            tol: float = 1e-6, optimizer: str | None = None, expectations: str = "exact",
            episodes: int = 500, max_steps: int = 100, seed: int | None = 0,
            generator: torch.Generator | None = None) -> MCEResult:
    """MCE IRL on *actual* feature expectations ``expert_mu`` (Eq. 10; module docs).

    Args:
        samdp: the problem.
        features: ``[S, k]`` phi.
        expert_mu: ``[k]`` mu_E (Eq. 10), exact or from demonstrations.
        temperature: the soft policy's temperature T > 0.
        lr: Adam's step (L-BFGS: its line search starts at 1).
        iterations: at most this many optimiser steps.
        tol: stop when the feature gap ||mu_E - mu_{pi_w}|| <= tol.
        optimizer: ``lbfgs`` or ``adam``; default ``lbfgs`` with exact expectations,
            ``adam`` with sampled ones (``lbfgs`` with sampled is refused).
        expectations: ``exact`` (occupancy) or ``sampled`` (``episodes`` trajectories of
            at most ``max_steps`` steps of pi_w per evaluation; Algorithm 3, step 9).
        seed, generator: where the samples come from (``generator`` wins;
            :mod:`neural_samm.rng`); unused with exact expectations.
    """
    return _run("mce", samdp, features, expert_mu, None, temperature=temperature,
                reward_on="true_state", lr=lr, iterations=iterations, tol=tol,
                optimizer=optimizer, expectations=expectations, episodes=episodes,
                max_steps=max_steps, seed=seed, generator=generator)


@small_problem_single_threaded
def sa_mce_irl(samdp: TabularSAMDP, features: Tensor, expert_mu: Tensor,
               adversary_kernel: PerturbationKernel | Tensor | None = None, *,
               temperature: float = 1.0, reward_on: str = "believed", lr: float = 0.1,
               iterations: int = 500, tol: float = 1e-6, optimizer: str | None = None,
               expectations: str = "exact", episodes: int = 500, max_steps: int = 100,
               seed: int | None = 0, generator: torch.Generator | None = None
               ) -> MCEResult:
    """MCE IRL on *believed* feature expectations ``expert_mu`` (mu~_E, Eq. 11) with the
    soft policy fed states shown by ``adversary_kernel`` (module docs). Arguments as
    :func:`mce_irl`; ``optimizer`` defaults to ``adam``; sampled expectations roll the
    policy out on shown states o_t ~ nu(. | s_t) and average phi(o_t) (Eq. 11)."""
    return _run("sa_mce", samdp, features, expert_mu, adversary_kernel,
                temperature=temperature, reward_on=reward_on, lr=lr, iterations=iterations,
                tol=tol, optimizer=optimizer, expectations=expectations, episodes=episodes,
                max_steps=max_steps, seed=seed, generator=generator)
