"""The one outer loop of max-margin IRL: steps 7-12 of Algorithms 1 and 3.

Every IRL method of the library that separates the expert from its learners by a margin
runs this loop; what differs between them is only ``evaluate(w)`` (how the learner's
policy for R = w . phi is found and measured) and the weight step:

1. mu~_E, the expert's (believed) feature expectations (Eq. 11), and the initial learner
   pi^(0) with its mu~^(0) are given;
2. repeat: w^(i) from the **weight step** (step 7: the max-margin QP, or the projection
   variant of Eq. 30-31); stop when its margin falls below ``tol`` (mu~_E in the hull of
   the learners' mus: no meaningful w); ``evaluate(w^(i))`` gives pi^(i) and its mu~^(i)
   (steps 8-9); stop when ||mu~_E - mu~^(i)|| <= ``eps`` (step 11), or when the new
   iterate repeats the one before it (``stop_on_repeat``: a fixed point, below);
3. the result keeps the whole history and reports the w of a **selection rule**: ``last``,
   ``closest`` (the iterate whose mu~ came closest to mu~_E) or ``mixture`` (a mixture of
   the *weights*, sum_i lambda_i w^(i) with lambda = argmin ||mu~_E - sum_i lambda_i mu~_i||
   over the simplex; Abbeel & Ng mix the *policies* with these lambda, and the optimal
   policy of the mixed reward is in general not that mixed policy).

**A repeated iterate** (a stopping rule added to Algorithm 3's steps 10-11, which stop on the
margin and on the feature distance only). Abbeel & Ng (2004, Sec. 3) assume the inner step
returns an optimal policy for R = w . phi; with a local inner solver (the best response is
a non-concave problem) the loop can reach a point where the weight step's w^(i) is the
w^(i-1) it just answered and the iterate comes back the same (pi^(i) = pi^(i-1),
mu~^(i) = mu~^(i-1)): the projection variant's theta is clipped to 0 (mu_bar does not move),
or mu~^(i-1) was no active point of the max-margin QP's hull, so a copy of it adds nothing.
The next weight step then sees the inputs of the last one (the same mu_bar, or the same
hull) and returns the same w, and an ``evaluate`` that is a deterministic function of
(w, the previous iterate) returns the same iterate again: every later iteration would be a
copy, the margin frozen above ``tol`` and the distance above ``eps``. The loop stops there
with ``stop_reason`` ``"iterate repeated"`` (``converged`` false); ``last`` and ``closest``
select what the full run would have selected (a copy is never strictly closer), ``mixture``
the same mixed point (its lambda may split differently over copies). That holds for an
``evaluate`` without state; the exact inner solver above 400 states keeps one (its
warm-start schedule, :mod:`neural_samm.irl.solvers`: a call after a miss runs the clean
greedy start alone, which may answer the same w with another local maximum), so there the
rule stops at the first repeat although the full run might have moved on. The rule needs the
repeat to be observed (w and the margin to :data:`REPEAT_TOL`, mu~ and a tabular policy
to :data:`REPEAT_TOL` relative), so a random ``evaluate`` (sampled expectations, DQN
rollouts) does not trigger it in practice; it is off when ``measure`` re-reads the mus (an
encoder trained inside the loop changes the weight step's inputs) and for a custom
:class:`WeightStep` object (its state may move on). On the tune layouts
of ``benchmarks/pipeline_scaling.py`` (32 x 32, critic adversary) 2 of 3 runs repeated from
iteration 8-15 on: ``docs/results.md``.

Builders of ``evaluate``: :func:`neural_samm.irl.samm_irl` / :func:`~neural_samm.irl.max_margin_irl`
(exact or sampled occupancy on a tabular SA-MDP), :func:`~neural_samm.irl.neural.neural_samm_irl`
(a learned encoder's table, optionally trained inside the loop: its representation changes,
so it passes ``measure`` to re-read every mu~ in the current one) and
:func:`~neural_samm.irl.deep.deep_samm_irl` (a DQN inner solver and rollout estimates).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import torch
from torch import Tensor

from .max_margin import max_margin_step, mixture_weights, projection_step

__all__ = [
    "QP_KINDS",
    "REPEAT_TOL",
    "SELECTIONS",
    "Evaluate",
    "IRLIteration",
    "IRLResult",
    "Iterate",
    "MaxMarginWeights",
    "ProjectionWeights",
    "WeightStep",
    "check_choice",
    "make_weight_step",
    "max_margin_loop",
]

QP_KINDS = ("max_margin", "projection")
SELECTIONS = ("last", "closest", "mixture")
#: ``stop_on_repeat``: how close two consecutive iterates must be to count as repeated (w
#: and margin absolutely, mu~ and a tabular policy relative to their sup norm; observed
#: repeats differ by at most 2e-16, real steps of w by at least 5e-3 on the tune layouts)
REPEAT_TOL = 1e-12


@dataclass(frozen=True)
class Iterate:
    """What ``evaluate(w)`` returns: the learner's policy for R = w . phi and its measure.

    Attributes:
        policy: ``[S, A]`` (tabular) or a policy module (deep).
        believed_mu: ``[k]`` mu~ (Eq. 11).
        actual_mu: ``[k]`` mu (Eq. 10), or ``None`` where it is not measured.
        value: the inner solver's objective for R = w . phi (nan if unknown).
        model: the learner's trained model (a DQN's Q-network), if any.
        info: method-specific numbers and tables (e.g. ``frames_per_second``; the joint
            encoder path keeps each policy's shown-state occupancy ``shown``).
    """

    policy: Any
    believed_mu: Tensor
    actual_mu: Tensor | None = None
    value: float = math.nan
    model: Any = None
    info: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class IRLIteration:
    """One pass of the loop.

    Attributes:
        index: i (0 for the initial policy).
        w: ``[k]`` w^(i) (``None`` for i = 0).
        margin: the QP's margin t^(i) (projection: ||mu~_E - mu_bar||; nan for i = 0).
        believed_mu: ``[k]`` mu~^(i) (Eq. 11).
        actual_mu: ``[k]`` mu^(i) (Eq. 10) when measured (exact or empirical), else None.
        distance: ||mu~_E - mu~^(i)||_2.
        policy: pi^(i) (``[S, A]``, or a policy module).
        inner_value: the forward solver's objective for R = w^(i) . phi (nan for i = 0).
        model: the learner's trained model, if any (a DQN's Q-network).
        info: method-specific numbers (:attr:`Iterate.info`).
    """

    index: int
    w: Tensor | None
    margin: float
    believed_mu: Tensor
    actual_mu: Tensor | None
    distance: float
    policy: Any
    inner_value: float
    model: Any = None
    info: Mapping[str, Any] = field(default_factory=dict, repr=False)


#: ``(w [k], history so far) -> Iterate``: the inner solve and measurement of one iteration
Evaluate = Callable[[Tensor, Sequence[IRLIteration]], Iterate]


@dataclass(frozen=True)
class IRLResult:
    """The whole history of a run and the reward it selects.

    ``w`` and ``policy`` follow ``select``: ``last`` (the last w with a positive margin),
    ``closest`` (the w whose policy's mu~ came closest to mu~_E) or ``mixture`` (the
    lambda-weighted mixture of the w's, with Abbeel & Ng's lambda, which mix policies:
    the mixed reward's optimal policy is not the mixed policy; ``policy`` is the lambda-mixture
    of the per-state action distributions, and the mixed policy itself draws pi^(i) with
    probability lambda_i once per episode; tabular policies only).

    Attributes:
        method: the method's name (``samm``, ``max_margin``, ``neural_samm``, ``deep_samm``).
        options: the settings the builder ran with (inner solver, qp, reward_on, ...).
        expert_mu: ``[k]`` mu~_E (in the final representation).
        history: every :class:`IRLIteration`, pi^(0) first.
        converged, stop_reason: why the loop stopped.
        mixture: ``[n]`` lambda over the history.
        select: the selection rule.
        features: ``[S, k]`` the feature table the weights belong to (encoder paths).
        joint_objective: the joint encoder objective after each joint update (empty unless
            the encoder was trained inside the loop).
    """

    method: str
    options: Mapping[str, Any]
    expert_mu: Tensor
    history: tuple[IRLIteration, ...]
    converged: bool
    stop_reason: str
    mixture: Tensor = field(repr=False)
    select: str = "closest"
    features: Tensor | None = field(default=None, repr=False)
    joint_objective: tuple[float, ...] = ()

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
    def policy(self) -> Any:
        return self._pick(self.select)[1]

    @property
    def selected(self) -> int:
        """The index of the iterate the selection rule reports (``closest`` for mixture)."""
        return self._pick(self.select)[2].index

    @property
    def model(self) -> Any:
        """The selected iterate's trained model (a DQN's Q-network), if any."""
        return self._pick(self.select)[2].model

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

    @property
    def recovered_reward(self) -> Tensor:
        """``[S]`` phi w on the run's feature table (encoder paths)."""
        if self.features is None:
            raise ValueError("this result holds no feature table; compute phi @ result.w")
        return self.features @ self.w

    def _pick(self, select: str) -> tuple[Tensor, Any, IRLIteration]:
        check_choice("select", select, SELECTIONS)
        if len(self.history) < 2:
            raise ValueError("no QP step was taken: the initial policy already matches")
        if select == "last":
            it = self.history[-1]
            return it.w, it.policy, it
        if select == "closest":
            it = self.closest
            return it.w, it.policy, it
        if not all(isinstance(it.policy, Tensor) for it in self.history):
            raise ValueError("select='mixture' mixes tabular [S, A] policies only; use "
                             "'closest' or 'last'")
        lam = self.mixture
        ws = torch.stack([it.w for it in self.history[1:]])
        lam_w = lam[1:] / lam[1:].sum() if float(lam[1:].sum()) > 0 else torch.full_like(
            lam[1:], 1.0 / len(ws))
        policies = torch.stack([it.policy for it in self.history])
        mixed = torch.einsum("n,nsa->sa", lam, policies)
        return lam_w @ ws, mixed, self.closest


def check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    """Raise ``ValueError`` unless ``value`` is one of ``allowed`` (naming ``name``)."""
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(allowed)}; got {value!r}")


# ------------------------------------------------------------------------ weight steps
class WeightStep(Protocol):
    """Step 7: ``(mu~_E [k], the learners' mus [n, k]) -> (w [k] or None, margin)``; ``None``
    when the margin is below tolerance (the loop stops). One instance serves one run."""

    def __call__(self, expert_mu: Tensor, mus: Tensor) -> tuple[Tensor | None, float]: ...


class MaxMarginWeights:
    """The max-margin QP of step 7 (:func:`~neural_samm.irl.max_margin.max_margin_step`):
    w = argmax_{||w|| <= 1} min_j w . (mu~_E - mu~_j)."""

    def __init__(self, *, solver: str = "nnls", tol: float = 1e-6):
        self.solver, self.tol = solver, tol

    def __call__(self, expert_mu: Tensor, mus: Tensor) -> tuple[Tensor | None, float]:
        step = max_margin_step(expert_mu, mus, solver=self.solver, tol=self.tol)
        return (None, step.margin) if step.converged else (step.w, step.margin)


class ProjectionWeights:
    """The projection variant (Eq. 30-31): mu_bar moves towards the newest mu~ along the
    segment, w = (mu~_E - mu_bar) / ||.||, margin ||mu~_E - mu_bar||. Starts at
    mu_bar = mu~^(0)."""

    def __init__(self, *, tol: float = 1e-6):
        self.tol = tol
        self.mu_bar: Tensor | None = None

    def __call__(self, expert_mu: Tensor, mus: Tensor) -> tuple[Tensor | None, float]:
        if self.mu_bar is None or len(mus) == 1:
            self.mu_bar = mus[0]
        else:
            _, self.mu_bar, _ = projection_step(expert_mu, self.mu_bar, mus[-1])
        w = expert_mu - self.mu_bar
        margin = float(w.norm())
        return (None, margin) if margin < self.tol else (w / margin, margin)


def make_weight_step(qp: str | WeightStep, *, solver: str = "nnls",
                     tol: float = 1e-6) -> WeightStep:
    """A fresh weight step: ``max_margin`` (QP, ``solver`` nnls | clarabel), ``projection``,
    or a :class:`WeightStep` object used as given."""
    if not isinstance(qp, str):
        return qp
    check_choice("qp", qp, QP_KINDS)
    return MaxMarginWeights(solver=solver, tol=tol) if qp == "max_margin" else \
        ProjectionWeights(tol=tol)


# ------------------------------------------------------------------------ the loop
def max_margin_loop(expert_mu: Tensor, evaluate: Evaluate, *, initial: Iterate,
                    weight_step: str | WeightStep = "max_margin", qp_solver: str = "nnls",
                    select: str = "closest", iterations: int = 30, tol: float = 1e-6,
                    eps: float | None = 1e-4,
                    measure: Callable[[Sequence[IRLIteration]], tuple[Tensor, Tensor]]
                    | None = None,
                    progress: Callable[[IRLIteration], None] | None = None,
                    method: str = "samm", options: Mapping[str, Any] | None = None,
                    features: Tensor | None = None,
                    joint_objective: Callable[[], tuple[float, ...]] | None = None,
                    stop_on_repeat: bool = True) -> IRLResult:
    """Steps 7-12 of Algorithms 1 and 3 (see the module docs).

    Args:
        expert_mu: ``[k]`` mu~_E.
        evaluate: ``(w, history) -> Iterate``: the learner for R = w . phi and its mu~.
        initial: pi^(0) and its mu~^(0) (Algorithm 3, step 3).
        weight_step: ``max_margin``, ``projection`` or a :class:`WeightStep`.
        qp_solver: ``nnls`` or ``clarabel`` (the QP).
        select: ``last``, ``closest`` or ``mixture``.
        iterations: at most this many weight steps (>= 1).
        tol: the margin below which the loop stops.
        eps: stop when ||mu~_E - mu~^(i)|| <= eps (step 11); ``None``: never.
        measure: ``history -> (mu~_E, mus [n, k])`` in the current representation, read
            before each weight step (an encoder trained inside the loop); default: the
            fixed ``expert_mu`` and the history's ``believed_mu``.
        progress: called with every new :class:`IRLIteration`.
        method, options: recorded in the result.
        features: the feature table the weights belong to, recorded in the result.
        joint_objective: called at the end for :attr:`IRLResult.joint_objective`.
        stop_on_repeat: stop when the new iterate repeats the one before (a fixed point of
            the loop, see the module docs; ignored with ``measure`` or a
            :class:`WeightStep` object); ``False``: run on to ``iterations`` (the loop
            before this rule).

    Raises:
        ValueError: bad ``select``, ``qp`` or ``iterations``.
        RuntimeError: the loop stopped before its first weight step.
    """
    check_choice("select", select, SELECTIONS)
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations must be >= 1 (an integer), got {iterations!r}")
    step = make_weight_step(weight_step, solver=qp_solver, tol=tol)
    mu_E = expert_mu
    history = [_record(0, None, math.nan, initial, mu_E)]
    if progress:
        progress(history[0])
    converged, stop_reason = False, "iterations"
    for i in range(1, iterations + 1):
        if measure is not None:
            mu_E, mus = measure(history)
        else:
            mus = torch.stack([h.believed_mu for h in history])
        w, margin = step(mu_E, mus)
        if w is None:
            converged, stop_reason = True, "margin below tol"
            break
        it = _record(i, w, margin, evaluate(w, history), mu_E)
        history.append(it)
        if progress:
            progress(it)
        if eps is not None and it.distance <= eps:
            converged, stop_reason = True, "feature expectations matched"
            break
        if stop_on_repeat and measure is None and isinstance(weight_step, str) and \
                _repeats(it, history[-2]):
            stop_reason = "iterate repeated"
            break
    if measure is not None:
        mu_E, mus = measure(history)
    else:
        mus = torch.stack([h.believed_mu for h in history])
    if len(history) < 2:
        raise RuntimeError(f"{method} stopped before its first weight step: mu~_E equals "
                           "mu~^(0) within tol")
    return IRLResult(method=method, options=dict(options or {}), expert_mu=mu_E,
                     history=tuple(history), converged=converged, stop_reason=stop_reason,
                     mixture=mixture_weights(mu_E, mus), select=select, features=features,
                     joint_objective=joint_objective() if joint_objective else ())


def _close(a: Tensor, b: Tensor, scale: float) -> bool:
    return a.shape == b.shape and float((a - b).abs().max()) <= REPEAT_TOL * scale


def _repeats(new: IRLIteration, old: IRLIteration) -> bool:
    """Whether ``new`` repeats ``old`` (module docs): the same w and margin, mu~ and (tabular)
    policy, to :data:`REPEAT_TOL`. Policies that are not tensors (a DQN's) cannot be compared:
    never a repeat."""
    if old.w is None or not isinstance(new.policy, Tensor) or \
            not isinstance(old.policy, Tensor):
        return False
    mu_scale = max(1.0, float(old.believed_mu.abs().max()))
    return (_close(new.w, old.w, 1.0) and abs(new.margin - old.margin) <= REPEAT_TOL
            and _close(new.believed_mu, old.believed_mu, mu_scale)
            and _close(new.policy, old.policy, 1.0))


def _record(index: int, w: Tensor | None, margin: float, it: Iterate,
            expert_mu: Tensor) -> IRLIteration:
    return IRLIteration(index=index, w=w, margin=float(margin), believed_mu=it.believed_mu,
                        actual_mu=it.actual_mu,
                        distance=float((expert_mu - it.believed_mu).norm()), policy=it.policy,
                        inner_value=float(it.value), model=it.model, info=dict(it.info))
