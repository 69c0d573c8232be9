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

Steps on w (torch optimisers driven by the exact gradient above; nothing is differentiated
through the solver): L-BFGS (``optimizer="lbfgs"``, the default) minimises the negative
dual, E_P0[V_w] - w . mu_E, whose gradient is -g(w) (the soft value's derivative in w is
the policy's discounted feature expectation), with a strong-Wolfe line search for
``mce_irl``; ``sa_mce_irl`` has no such objective (its g is moment matching), so L-BFGS
takes fixed steps ``lr`` there. Adam (``lr``, multiplied by 0.9 whenever the gap grows, so
the fixed-step oscillation near the optimum dies out) is the first-order alternative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..rl.soft import soft_value_iteration
from ..samdp import PerturbationKernel, TabularSAMDP, feature_expectations
from ..samdp.threads import small_problem_single_threaded
from .samm import checked_features_and_mu

__all__ = ["MCE_OPTIMIZERS", "MCEResult", "mce_irl", "sa_mce_irl"]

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
        gaps: ||mu_E - mu_{pi_w}|| after each step (the stopping quantity).
        converged: ``gaps[-1] <= tol``.
        method: ``mce`` or ``sa_mce``.
        ws, mus: ``[n + 1, k]`` w and the learner's compared feature expectations (actual
            for ``mce``, believed for ``sa_mce``) before the first step (w = 0) and after
            each step; ``actual_mus`` its actual ones (Eq. 10).
    """

    w: Tensor
    policy: Tensor
    gaps: tuple[float, ...]
    converged: bool
    method: str
    ws: Tensor | None = None
    mus: Tensor | None = None
    actual_mus: Tensor | None = None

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


def _run(method: str, samdp: TabularSAMDP, features: Tensor, expert_mu: Tensor,
         kernel: PerturbationKernel | Tensor | None, *, temperature: float, reward_on: str,
         lr: float, iterations: int, tol: float, optimizer: str) -> MCEResult:
    if optimizer not in MCE_OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {', '.join(MCE_OPTIMIZERS)}; got "
                         f"{optimizer!r}")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations must be an int >= 1, got {iterations!r}")
    for name, value in (("lr", lr), ("tol", tol)):
        if isinstance(value, bool) or not (math.isfinite(float(value)) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    phi, mu_E = checked_features_and_mu(samdp, features, expert_mu)
    believed = method == "sa_mce"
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
        soft = soft_value_iteration(samdp, phi @ w.detach(), kernel if believed else None,
                                    temperature=temperature, reward_on=reward_on,
                                    tol=_SOLVE_TOL, init=state.get("values"),
                                    value_under_attack=False)
        state["values"] = soft.values  # the next, nearby w's solve starts here
        fe = feature_expectations(samdp, soft.policy, phi, kernel if believed else None)
        gap = mu_E - (fe.believed if believed else fe.actual)
        state["policy"], state["gap"], state["w"] = soft.policy, gap, w.detach().clone()
        state["actual"] = fe.actual
        state["dual"] = samdp.initial @ soft.values - w.detach() @ mu_E
        return gap

    def closure() -> Tensor:
        opt.zero_grad()
        w.grad = -gradient()  # ascend the concave dual: minimise its negative
        return state["dual"]

    def record() -> None:
        ws.append(state["w"])
        mus.append(mu_E - state["gap"])
        actual.append(state["actual"])

    gradient()  # the start, w = 0
    record()
    for _ in range(iterations):
        opt.step(closure)
        record()
        gaps.append(float(state["gap"].norm()))
        if gaps[-1] <= tol:
            break
        if len(gaps) > 1 and gaps[-1] > gaps[-2]:  # overshooting near the optimum
            for group in opt.param_groups:
                group["lr"] *= 0.9
    gap = gradient()  # the final w's own policy and gap
    gaps[-1] = float(gap.norm())
    ws.pop(), mus.pop(), actual.pop()
    record()
    return MCEResult(w=w.detach().clone(), policy=state["policy"], gaps=tuple(gaps),
                     converged=gaps[-1] <= tol, method=method, ws=torch.stack(ws),
                     mus=torch.stack(mus), actual_mus=torch.stack(actual))


@small_problem_single_threaded
def mce_irl(samdp: TabularSAMDP, features: Tensor, expert_mu: Tensor, *,
            temperature: float = 1.0, lr: float = 0.1, iterations: int = 500,
            tol: float = 1e-6, optimizer: str = "lbfgs") -> MCEResult:
    """MCE IRL on *actual* feature expectations ``expert_mu`` (Eq. 10; module docs)."""
    return _run("mce", samdp, features, expert_mu, None, temperature=temperature,
                reward_on="true_state", lr=lr, iterations=iterations, tol=tol,
                optimizer=optimizer)


@small_problem_single_threaded
def sa_mce_irl(samdp: TabularSAMDP, features: Tensor, expert_mu: Tensor,
               adversary_kernel: PerturbationKernel | Tensor | None = None, *,
               temperature: float = 1.0, reward_on: str = "believed", lr: float = 0.1,
               iterations: int = 500, tol: float = 1e-6, optimizer: str = "adam"
               ) -> MCEResult:
    """MCE IRL on *believed* feature expectations ``expert_mu`` (mu~_E, Eq. 11) with the
    soft policy fed states shown by ``adversary_kernel`` (module docs)."""
    return _run("sa_mce", samdp, features, expert_mu, adversary_kernel,
                temperature=temperature, reward_on=reward_on, lr=lr, iterations=iterations,
                tol=tol, optimizer=optimizer)
