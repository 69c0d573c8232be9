"""Best response to a fixed adversary by exact softmax policy gradient.

With the adversary nu fixed, the agent faces a memoryless partially observed problem: it
acts on the shown state. Its best policy is in general stochastic, so deterministic greedy
schemes are not enough. The objective J(pi) = E_{s ~ P0} V_{pi o nu}(s) has the exact
gradient

    dJ / dpi(a | o) = sum_s d(s) nu(o | s) Q_{pi o nu}(s, a)

with d the discounted occupancy. The solver parameterises pi = softmax(theta) and ascends
along the gradient preconditioned by the observation occupancy (a natural-gradient /
mirror-ascent step, theta(o, a) += eta * (Qbar(o, a) - Vbar(o)), which is an ascent
direction), with a backtracking line search on J, from several starts. Problems above
:data:`~neural_samm.samdp.operators.DENSE_MAX_STATES` states are solved by Frank-Wolfe with
Newton steps on the face instead (:func:`~neural_samm.rl.frank_wolfe.frank_wolfe_newton`;
``method="auto"``).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from ..rng import resolve
from ..samdp import PerturbationKernel, TabularSAMDP, effective_reward
from ..samdp.operators import DENSE_MAX_STATES
from ..samdp.threads import small_problem_single_threaded
from .frank_wolfe import frank_wolfe, frank_wolfe_newton
from .linear import ObservationObjective, ascent_direction
from .result import PolicyResult
from .value_iteration import value_iteration

__all__ = ["BEST_RESPONSE_METHODS", "ascent_direction", "best_of_starts", "best_response",
           "initial_logits", "per_start", "softmax_ascent"]

#: ``best_response(method=...)``: ``auto`` is ``ascent`` up to DENSE_MAX_STATES states (the
#: fused dense objective) and ``frank_wolfe_newton`` above (``frank_wolfe``: plain
#: Frank-Wolfe, the default above DENSE_MAX_STATES before; kept for comparison)
BEST_RESPONSE_METHODS = ("auto", "ascent", "frank_wolfe", "frank_wolfe_newton")

#: the Frank-Wolfe methods: their solver and the ``PolicyResult.method`` they report
_FRANK_WOLFE = {"frank_wolfe": (frank_wolfe, "best_response_frank_wolfe"),
                "frank_wolfe_newton": (frank_wolfe_newton, "best_response_frank_wolfe_newton")}

#: (theta [R, S, A]) -> (objective J [R], ascent direction [R, S, A], state values [R, S])
Objective = Callable[[Tensor], tuple[Tensor, Tensor, Tensor]]


def per_start(objective: Callable[[Tensor], tuple[float, Tensor, Tensor]]) -> Objective:
    """An :data:`Objective` over a batch of starts from one that takes a single ``[S, A]``
    logit table (called once per start)."""
    def batched(theta: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        outs = [objective(th) for th in theta]
        J = torch.tensor([o[0] for o in outs], dtype=torch.float64, device=theta.device)
        return J, torch.stack([o[1] for o in outs]), torch.stack([o[2] for o in outs])
    return batched


def _scales(direction: Tensor) -> list[float]:
    """The sup norm of each start's direction ``[R, S, A]``."""
    return direction.abs().amax(dim=(1, 2)).tolist()


def softmax_ascent(objective: Objective, theta: Tensor, *, steps: int, tol: float
                   ) -> tuple[Tensor, list[float], Tensor, list[list[float]]]:
    """Line-searched ascent of ``objective`` over softmax logits, from R starts at once.

    Each start, on its own: tries theta + eta * direction, halving eta until the objective
    does not decrease, then doubles eta for the next step; stops after ``steps`` accepted
    steps, when the direction vanishes, after 40 halvings without an acceptable step, or
    after 20 steps that each gain less than ``tol * (1 + |J|)``. The starts run in lockstep:
    each round evaluates the pending candidate of every unfinished start in one call of
    ``objective``, so each start follows the path it would follow alone while small
    problems pay the per-call overhead once per round instead of once per start.

    Args:
        objective: see :data:`Objective`.
        theta: ``[R, S, A]`` starting logits.
        steps: accepted steps per start at most.
        tol: relative gain under which a step counts as stalled.

    Returns:
        ``(theta [R, S, A], final J per start, values [R, S], J history per start)``.
    """
    J_t, direction, values = objective(theta)
    theta = theta.clone()
    J = J_t.tolist()
    R = len(J)
    history = [[j] for j in J]
    eta = [1.0 / s if s > 0 else 1.0 for s in _scales(direction)]
    stalled, taken, failed = [0] * R, [0] * R, [0] * R
    active = [steps > 0] * R

    def begin_step(i: int, scale: float) -> None:
        if scale < 1e-14:
            active[i] = False
        else:
            eta[i] = min(eta[i], 1e6 / scale)
            failed[i] = 0

    for i, scale in enumerate(_scales(direction)):
        if active[i]:
            begin_step(i, scale)
    while any(active):
        idx = [i for i in range(R) if active[i]]
        every = len(idx) == R
        step = torch.tensor([[[eta[i]]] for i in idx], dtype=theta.dtype, device=theta.device)
        rows = _rows(idx)
        cand = theta[rows] + step * direction[rows]
        Jc, dc, vc = objective(cand)
        kept = []  # (row of cand, start) of the accepted candidates
        for k, (i, jc, scale) in enumerate(zip(idx, Jc.tolist(), _scales(dc), strict=True)):
            if jc < J[i] - 1e-13 * (1 + abs(J[i])):
                eta[i] *= 0.5
                failed[i] += 1
                active[i] = failed[i] < 40
                continue
            kept.append((k, i))
            gain = jc - J[i]
            J[i] = jc
            history[i].append(jc)
            eta[i] *= 2.0
            taken[i] += 1
            stalled[i] = stalled[i] + 1 if gain <= tol * (1 + abs(jc)) else 0
            if stalled[i] >= 20 or taken[i] >= steps:
                active[i] = False
            else:
                begin_step(i, scale)
        if every and len(kept) == R:
            theta, direction, values = cand, dc, vc
        else:
            for k, i in kept:  # row by row: R is a handful of starts
                theta[i], direction[i], values[i] = cand[k], dc[k], vc[k]
    return theta, J, values, history


def _rows(idx: list[int]) -> slice | list[int]:
    """The rows ``idx`` (ascending) as a slice when they are consecutive (a view: no copy)."""
    return slice(idx[0], idx[-1] + 1) if idx[-1] - idx[0] + 1 == len(idx) else idx


def initial_logits(samdp: TabularSAMDP, reward: Tensor, restarts: int, seed: int = 0, *,
                   init: Tensor | None = None, jitter: float = 0.0,
                   generator: torch.Generator | None = None,
                   clean_policy: Tensor | None = None) -> list[Tensor]:
    """Starting logits: the clean-MDP greedy policy, near-uniform, then random normal ones.

    The second start is uniform up to logits of scale 0.01: at the exact uniform policy
    every shown state looks alike, every adversary is tied (a kink of the RSO objective)
    and an ascent from there can stall. A warm-start policy ``init`` replaces the last
    start, its logits jittered by ``jitter`` (to break such ties). The random logits come
    from ``generator`` when given, else from ``seed`` (the jitter from ``seed + 1``;
    :mod:`neural_samm.rng`). ``clean_policy``: the clean greedy policy when the caller
    has it (else it is solved here).
    """
    if restarts < 1:
        raise ValueError(f"restarts must be >= 1, got {restarts}")
    S, A = samdp.num_states, samdp.num_actions
    gen = resolve(seed, generator)
    if clean_policy is None:
        clean_policy = value_iteration(samdp, reward).policy
    starts = [3.0 * clean_policy]
    if restarts > 1:
        starts.append(0.01 * torch.randn(S, A, generator=gen, dtype=torch.float64))
    while len(starts) < restarts:
        starts.append(torch.randn(S, A, generator=gen, dtype=torch.float64))
    starts = starts[:restarts]
    if init is not None:
        logits = torch.log(torch.as_tensor(init, dtype=torch.float64).cpu().clamp_min(1e-12))
        if jitter:
            noise = gen if generator is not None else resolve(int(seed) + 1)
            logits = logits + jitter * torch.randn(S, A, generator=noise, dtype=torch.float64)
        starts[-1] = logits
    return [s.to(samdp.device) for s in starts]


def best_of_starts(objective: Objective, starts: list[Tensor], *, steps: int, tol: float):
    """Run :func:`softmax_ascent` from every start (in lockstep); returns the best
    ``(theta, J, values, history)`` (the first start on ties) and the final J of every
    start."""
    theta, finals, values, histories = softmax_ascent(objective, torch.stack(starts),
                                                      steps=steps, tol=tol)
    b = max(range(len(finals)), key=lambda i: (finals[i], -i))
    return theta[b], finals[b], values[b], histories[b], finals


@small_problem_single_threaded
def best_response(samdp: TabularSAMDP, reward: Tensor, adversary_kernel=None, *,
                  reward_on: str = "true_state", restarts: int = 4, steps: int = 500,
                  tol: float = 1e-10, seed: int = 0, init: Tensor | None = None,
                  generator: torch.Generator | None = None, method: str = "auto"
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
        init: optional ``[S, A]`` policy to warm-start from (it replaces the last start of
            :func:`initial_logits`: with ``restarts=2``, the IRL default, the near-uniform
            one; used across IRL iterations).
        generator: draw the random starts from this generator instead of ``seed``
            (:mod:`neural_samm.rng`).
        method: ``ascent`` (the softmax ascent above), ``frank_wolfe``
            (:func:`~neural_samm.rl.frank_wolfe.frank_wolfe`, for large problems: ``steps``
            iterations at most, from the deterministic starts only: the clean greedy policy,
            then the uniform one, the warm start ``init`` replacing the last; it draws no
            random numbers), ``frank_wolfe_newton``
            (:func:`~neural_samm.rl.frank_wolfe.frank_wolfe_newton`: the same starts and
            iterations, with Newton steps on the face at the end) or ``auto``
            (:data:`BEST_RESPONSE_METHODS`).

    Returns:
        :class:`PolicyResult` of the best start, with ``bound`` the clean optimum of the
        effective reward (an upper bound on the value).
    """
    if method not in BEST_RESPONSE_METHODS:
        raise ValueError(f"method must be one of {', '.join(BEST_RESPONSE_METHODS)}; "
                         f"got {method!r}")
    if method == "auto":
        method = "ascent" if samdp.num_states <= DENSE_MAX_STATES else "frank_wolfe_newton"
    kernel: PerturbationKernel = samdp.as_kernel(adversary_kernel)
    r = effective_reward(samdp, reward, kernel, reward_on)
    clean = value_iteration(samdp, r)
    if method in _FRANK_WOLFE:
        return _frank_wolfe_starts(samdp, kernel, r, clean, restarts=restarts, steps=steps,
                                   tol=tol, init=init, method=method)
    objective = ObservationObjective(samdp, kernel, r)
    starts = initial_logits(samdp, r, restarts, seed, init=init, generator=generator,
                            clean_policy=clean.policy)
    theta, J, v, hist, finals = best_of_starts(objective, starts, steps=steps, tol=tol)
    return PolicyResult(policy=torch.softmax(theta, 1), value=J, values=v,
                        method="best_response", history=tuple(hist), restarts=tuple(finals),
                        bound=clean.value)


def _frank_wolfe_starts(samdp: TabularSAMDP, kernel: PerturbationKernel, r: Tensor,
                        clean: PolicyResult, *, restarts: int, steps: int, tol: float,
                        init: Tensor | None, method: str = "frank_wolfe") -> PolicyResult:
    """:func:`best_response` by a Frank-Wolfe ``method`` (``frank_wolfe`` or
    ``frank_wolfe_newton``) from its deterministic starts."""
    if restarts < 1:
        raise ValueError(f"restarts must be >= 1, got {restarts}")
    S, A = samdp.num_states, samdp.num_actions
    uniform = torch.full((S, A), 1.0 / A, dtype=torch.float64, device=samdp.device)
    starts = [clean.policy, uniform][:restarts]
    if init is not None:
        starts[-1] = torch.as_tensor(init, dtype=torch.float64, device=samdp.device)
    objective = ObservationObjective(samdp, kernel, r)
    solver, name = _FRANK_WOLFE[method]
    runs = [solver(samdp, kernel, r, s, steps=steps, tol=tol, objective=objective)
            for s in starts]
    b = max(range(len(runs)), key=lambda i: (runs[i][1], -i))
    policy, J, v, hist, _ = runs[b]
    return PolicyResult(policy=policy, value=J, values=v, method=name,
                        history=tuple(hist), restarts=tuple(run[1] for run in runs),
                        bound=clean.value)
