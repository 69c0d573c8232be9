"""The max-margin step of apprenticeship learning (Abbeel & Ng 2004), as used by SAMM-IRL.

Notation: ``k`` features, ``n`` learner policies seen so far, ``mu_E`` the expert's feature
expectation ``[k]`` and ``mu_j`` (rows of ``learner_mus``, ``[n, k]``) those of the learner's
policies ``pi^(0), ..., pi^(n-1)``. In SAMM-IRL (Algorithm 3) all of them are the *believed*
perturbed feature expectations ``mu~`` of Eq. 11; in plain max-margin IRL (Algorithm 1) they are
ordinary feature expectations. Nothing here depends on which.

Three pieces, and where they sit:

1. :func:`max_margin_step`: step 7 of Algorithm 1 and of Algorithm 3,

   ``w^(i) = argmax_{||w||_2 <= 1} min_j w . (mu_E - mu_j)``, i.e. ``max t`` subject to
   ``w . (mu_E - mu_j) >= t`` for all ``j`` and ``||w||_2 <= 1``.

   The optimal ``t`` is the margin that step 11 (``until ... <= eps``) is usually tested on, and
   it equals the Euclidean distance from ``mu_E`` to the convex hull of the ``mu_j``. When
   ``mu_E`` lies in that hull the margin is 0 and ``w`` is meaningless, so the step reports
   ``converged=True`` and ``w=None`` instead of handing a junk reward to step 8.
2. :func:`projection_step`: Abbeel & Ng's projection variant of step 7, which the paper's
   contraction proof uses (Appendix A.2.2, Eq. 30-31): ``mu_bar`` is moved towards the newest
   ``mu`` along the segment, and the next reward is ``w = mu_E - mu_bar`` (unnormalised).
3. :func:`mixture_weights`: the output of the procedure when a single policy is not enough
   (Abbeel & Ng, Sec. 3): ``lambda = argmin ||mu_E - sum_i lambda_i mu_i||_2`` over the simplex;
   the mixed policy draws ``pi^(i)`` with probability ``lambda_i`` once per episode, and its
   feature expectation is the point of the hull closest to ``mu_E``.

Solvers for step 7 (``solver=``):

* ``"clarabel"`` (the reference): cvxpy with the CLARABEL interior-point solver.
* ``"nnls"``: the least-distance form ``min ||x||_2 s.t. G x >= 1`` (rows of ``G`` are
  ``mu_E - mu_j``; ``x = w / t``), solved exactly by Lawson & Hanson's trick with one
  non-negative least-squares call. It is an active-set method, so the answer is exact up to
  rounding, and it is much faster than building a cvxpy problem.

Everything takes and returns torch ``float64`` tensors (other real dtypes are converted);
tensors are converted to numpy only at the scipy/cvxpy boundary, and outputs live on the device
of ``expert_mu``. Nothing here is differentiable: inputs are detached.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.optimize
import torch
from torch import Tensor

__all__ = ["MarginStep", "max_margin_step", "mixture_weights", "projection_step"]

SolverName = Literal["clarabel", "nnls"]
_SOLVERS: tuple[str, ...] = ("clarabel", "nnls")

# Clarabel on the cone form of step 7 leaves w off by up to ~1e-4 even at tight tolerances: the
# objective is flat in w to first order near the optimum, so w's error is about sqrt(gap / t).
# The cone form is therefore only used for t and the convergence decision (default settings),
# and w comes from a second, strictly convex QP solved with these settings (w to ~1e-8 on
# generic inputs; ~sqrt(1e-10) where a constraint is tight with a zero multiplier). Tighter
# than 1e-10 Clarabel sometimes fails outright.
_REFINE_SETTINGS: dict[str, float] = {
    "tol_gap_abs": 1e-10,
    "tol_gap_rel": 1e-10,
    "tol_feas": 1e-10,
}


@dataclass(frozen=True)
class MarginStep:
    """Result of one max-margin step (step 7 of Algorithms 1 and 3).

    Attributes:
        w: Reward weights ``[k]`` with ``||w||_2 = 1``, or ``None`` when ``converged`` (a ``w``
            whose margin is below tolerance separates nothing and must not be optimised).
        margin: The optimal ``t = min_j w . (mu_E - mu_j)`` (>= 0); equals the distance from
            ``mu_E`` to the convex hull of the ``mu_j``.
        converged: ``True`` when ``margin < tol``, i.e. ``mu_E`` is (numerically) in the convex
            hull of the ``mu_j``.
        mixture: ``lambda`` ``[n]`` on the simplex: the (normalised) multipliers of the margin
            constraints. ``sum_j lambda_j mu_j`` is the point of the hull closest to ``mu_E``
            (Abbeel & Ng's mixed policy); ``lambda_j > 0`` only where the constraint is tight
            (up to solver tolerance).
        solver: ``"clarabel"``, ``"nnls"``, or ``"closed_form"`` (``n == 1``, no solver run).
    """

    w: Tensor | None
    margin: float
    converged: bool
    mixture: Tensor
    solver: str


# --------------------------------------------------------------------------------------------
# Input checking and conversion


def _to_float64(x: object, name: str) -> Tensor:
    if isinstance(x, Tensor):
        if x.is_complex() or x.dtype == torch.bool:
            raise ValueError(f"{name} must be a real-valued tensor; got dtype {x.dtype}")
        return x.detach().to(torch.float64)
    if isinstance(x, (list, tuple)) and x and all(isinstance(e, Tensor) for e in x):
        return torch.stack([_to_float64(e, name) for e in x])
    try:
        return torch.as_tensor(np.asarray(x, dtype=np.float64))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real tensor; got {type(x).__name__}") from exc


def _check_finite(t: Tensor, name: str) -> None:
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")


def _vector(x: object, name: str) -> Tensor:
    t = _to_float64(x, name)
    if t.ndim != 1 or t.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty 1-D tensor of shape [k]; "
                         f"got shape {tuple(t.shape)}")
    _check_finite(t, name)
    return t


def _expert_and_learners(expert_mu: object, learner_mus: object) -> tuple[Tensor, Tensor]:
    mu_e = _vector(expert_mu, "expert_mu")
    k = mu_e.shape[0]
    if isinstance(learner_mus, (list, tuple)) and len(learner_mus) == 0:
        raise ValueError("learner_mus is empty (n == 0): at least one learner feature "
                         "expectation mu_j is needed")
    mus = _to_float64(learner_mus, "learner_mus")
    if mus.ndim != 2:
        raise ValueError(f"learner_mus must be a 2-D tensor of shape [n, {k}]; "
                         f"got shape {tuple(mus.shape)}")
    if mus.shape[0] == 0:
        raise ValueError("learner_mus is empty (n == 0): at least one learner feature "
                         "expectation mu_j is needed")
    if mus.shape[1] != k:
        raise ValueError(f"learner_mus has shape {tuple(mus.shape)} but expert_mu has shape "
                         f"{tuple(mu_e.shape)}; expected learner_mus of shape [n, {k}]")
    _check_finite(mus, "learner_mus")
    return mu_e, mus


def _numpy(t: Tensor) -> np.ndarray:
    return t.cpu().numpy()


def _tensor(a: np.ndarray, device: torch.device) -> Tensor:
    return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64)).to(device)


def _gaps(mu_e: Tensor, mus: Tensor) -> tuple[np.ndarray, float]:
    """Rows ``G_j = mu_E - mu_j`` ``[n, k]`` and their largest norm (the scale)."""
    g = _numpy(mu_e)[None, :] - _numpy(mus)
    return g, float(np.linalg.norm(g, axis=1).max())


def _one_hot(n: int, j: int) -> np.ndarray:
    e = np.zeros(n)
    e[j] = 1.0
    return e


# --------------------------------------------------------------------------------------------
# Lawson-Hanson least-distance programming via one NNLS


def _ldp_mixture(g: np.ndarray) -> np.ndarray:
    """Simplex weights ``lambda`` ``[n]`` minimising ``||G^T lambda||_2`` for ``G`` ``[n, k]``.

    Lawson & Hanson (1974, ch. 23): the least-distance problem ``min ||x|| s.t. G x >= 1`` is
    solved by the NNLS ``min_{u >= 0} ||E u - f||`` with ``E = [G^T; 1^T]`` ``[k+1, n]`` and
    ``f = e_{k+1}``; its residual ``r = E u - f`` gives ``x = -r[:k] / r[k]``. At the NNLS
    optimum ``||E u||^2 = f . E u`` so ``||r||^2 = 1 - sum(u) = -r[k]``, hence
    ``x = G^T u / (1 - sum u)`` and ``lambda = u / sum(u)`` is the point of the simplex with the
    smallest ``||G^T lambda||`` (which is parallel to ``x`` and has norm ``t = 1/||x||``).
    If ``0`` is in the hull of the rows (the LDP is infeasible) the NNLS reaches ``r = 0``:
    ``sum(u) = 1`` and ``G^T u = 0``, so ``lambda = u`` is again an exact minimiser.
    ``sum(u) > 0`` always, because ``E^T f = 1 > 0``.
    """
    n, k = g.shape
    e_mat = np.vstack([g.T, np.ones((1, n))])
    f = np.zeros(k + 1)
    f[k] = 1.0
    u, _ = scipy.optimize.nnls(e_mat, f, maxiter=max(100, 10 * (n + k)))
    u = np.maximum(u, 0.0)
    return u / u.sum()


# --------------------------------------------------------------------------------------------
# Step 7 of Algorithms 1 and 3


def max_margin_step(
    expert_mu: Tensor,
    learner_mus: Tensor,
    *,
    solver: SolverName = "clarabel",
    tol: float = 1e-6,
) -> MarginStep:
    """Max-margin reward weights: step 7 of Algorithm 1 (and of Algorithm 3, on believed mus).

    Solves ``max_{t, w} t`` subject to ``w . (mu_E - mu_j) >= t`` for ``j = 0..n-1`` and
    ``||w||_2 <= 1``. The optimal ``t`` equals the distance from ``mu_E`` to the convex hull of
    the ``mu_j``, and the normalised multipliers of the margin constraints are the mixture
    weights of the closest hull point (see :func:`mixture_weights`).

    Args:
        expert_mu: ``mu_E`` (or ``mu~_E``, Eq. 11), shape ``[k]``.
        learner_mus: ``mu^(0..n-1)`` (or ``mu~``), shape ``[n, k]``, ``n >= 1``.
        solver: ``"clarabel"`` (cvxpy + CLARABEL, the reference) or ``"nnls"`` (Lawson-Hanson
            least-distance form, one ``scipy.optimize.nnls`` call). Ignored when ``n == 1``,
            where the closed form ``w = d / ||d||``, ``t = ||d||`` (``d = mu_E - mu_0``) is used.
        tol: The margin below which ``mu_E`` counts as inside the hull (``converged=True``,
            ``w=None``). Absolute, in the units of the feature expectations.

    Returns:
        A :class:`MarginStep`: ``w`` ``[k]`` (unit norm) or ``None``, ``margin``, ``converged``,
        ``mixture`` ``[n]`` and the ``solver`` that produced it.

    Raises:
        ValueError: empty ``learner_mus``, mismatched shapes, non-finite values, an unknown
            ``solver`` or a negative/non-finite ``tol``.
        RuntimeError: the solver failed.

    The ``"clarabel"`` path runs two cvxpy problems: first the cone program exactly as written
    above, with Clarabel's default settings (it decides convergence, to ~1e-8 relative to the
    scale below, and gives an estimate ``t1``), then, when ``t1 >= tol``, the equivalent
    strictly convex QP ``min ||x||^2/2 s.t. G x >= t1`` (its solution is ``x = w t1 / t``, with
    ``||x|| ~ 1``), whose solution is well conditioned; ``w = x/||x||``, ``t = t1/||x||`` and the
    mixture comes from its multipliers. On the cone form alone ``w`` is only accurate to about
    ``sqrt(solver gap)``. Inputs are scaled by ``max_j ||mu_E - mu_j||`` before either solver runs.
    """
    if solver not in _SOLVERS:
        raise ValueError(f"solver must be one of {_SOLVERS}; got {solver!r}")
    try:
        tol_f = float(tol)
    except (TypeError, ValueError):
        tol_f = math.nan
    if not (math.isfinite(tol_f) and tol_f >= 0):
        raise ValueError(f"tol must be a finite number >= 0; got {tol!r}")
    tol = tol_f
    mu_e, mus = _expert_and_learners(expert_mu, learner_mus)
    device = mu_e.device
    n = mus.shape[0]
    g, scale = _gaps(mu_e, mus)

    def converged_step(margin: float, mixture: np.ndarray, name: str) -> MarginStep:
        return MarginStep(w=None, margin=max(margin, 0.0), converged=True,
                          mixture=_tensor(mixture, device), solver=name)

    if n == 1:
        dist = float(np.linalg.norm(g[0]))
        if dist < tol or dist == 0.0:
            return converged_step(dist, np.ones(1), "closed_form")
        return MarginStep(w=_tensor(g[0] / dist, device), margin=dist, converged=False,
                          mixture=_tensor(np.ones(1), device), solver="closed_form")
    if scale == 0.0:  # every mu_j equals mu_E
        return converged_step(0.0, _one_hot(n, 0), solver)

    gs = g / scale
    if solver == "nnls":
        lam = _ldp_mixture(gs)
        p = gs.T @ lam  # (mu_E - sum_j lam_j mu_j) / scale, the closest-point gap
        t_scaled = float(np.linalg.norm(p))
        # t = 1/||x|| = ||G^T u|| / sum(u): the second form has no cancellation when t is small.
        margin = t_scaled * scale
        if margin < tol or t_scaled == 0.0:
            return converged_step(margin, lam, "nnls")
        # w = x/||x|| with x = -r[:k]/r[k] = G^T u / (1 - sum u), i.e. the direction of p.
        return MarginStep(w=_tensor(p / t_scaled, device), margin=margin, converged=False,
                          mixture=_tensor(lam, device), solver="nnls")

    w_s, t_scaled, lam, done = _step_clarabel(gs, tol / scale)
    margin = t_scaled * scale
    if done or margin < tol:
        return converged_step(margin, lam, "clarabel")
    return MarginStep(w=_tensor(w_s, device), margin=margin, converged=False,
                      mixture=_tensor(lam, device), solver="clarabel")


def _normalised_duals(dual: object, what: str) -> np.ndarray:
    d = np.maximum(np.asarray(dual, dtype=np.float64).reshape(-1), 0.0)
    total = float(d.sum())
    if not (math.isfinite(total) and total > 0.0):
        raise RuntimeError(f"CLARABEL returned unusable multipliers for the {what}")
    return d / total


def _step_clarabel(g: np.ndarray, tol: float) -> tuple[np.ndarray, float, np.ndarray, bool]:
    """Scaled problem ``G`` ``[n, k]`` -> ``(w [k], t, lambda [n], converged)``."""
    try:
        import cvxpy as cp  # heavy import, and an optional dependency: only this path needs it
    except ImportError:
        raise ImportError("qp_solver='clarabel' needs cvxpy, an optional dependency: "
                          "pip install 'neural-samm[cvxpy]' (the default qp_solver='nnls' "
                          "does not)") from None

    ok = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
    k = g.shape[1]
    # Phase 1: the program of step 7 as written.
    w = cp.Variable(k)
    t = cp.Variable()
    margin_cons = g @ w >= t
    cone = cp.Problem(cp.Maximize(t), [margin_cons, cp.norm(w, 2) <= 1])
    try:
        cone.solve(solver=cp.CLARABEL)
    except cp.SolverError as exc:
        raise RuntimeError(f"CLARABEL failed on the max-margin program: {exc}") from exc
    if cone.status not in ok or t.value is None:
        raise RuntimeError(f"CLARABEL failed on the max-margin program: status {cone.status}")
    t1 = float(t.value)
    lam1 = _normalised_duals(margin_cons.dual_value, "margin constraints")
    if t1 < tol or t1 <= 0.0:
        return np.zeros(k), max(t1, 0.0), lam1, True
    # Phase 2: min ||x||^2/2 s.t. G x >= t1; its solution is x* = (t1/t*) w*, ||x*|| ~ 1.
    x = cp.Variable(k)
    ldp_cons = g @ x >= t1
    qp = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(x)), [ldp_cons])
    try:
        qp.solve(solver=cp.CLARABEL, **_REFINE_SETTINGS)
        status = qp.status
    except cp.SolverError:
        status = "solver_error"
    if status not in ok or x.value is None:
        warnings.warn(f"CLARABEL's refinement QP ended with status {status}; returning the "
                      "cone program's (less accurate) w", RuntimeWarning, stacklevel=3)
        w1 = np.asarray(w.value, dtype=np.float64)
        return w1 / np.linalg.norm(w1), t1, lam1, False
    xv = np.asarray(x.value, dtype=np.float64)
    nx = float(np.linalg.norm(xv))
    lam = _normalised_duals(ldp_cons.dual_value, "least-distance constraints")
    return xv / nx, t1 / nx, lam, False


# --------------------------------------------------------------------------------------------
# Projection variant (Appendix A.2.2, Eq. 30-31)


def projection_step(
    expert_mu: Tensor,
    mu_bar_prev: Tensor,
    mu_new: Tensor,
) -> tuple[Tensor, Tensor, float]:
    """Abbeel & Ng's projection variant of step 7 (the paper's Eq. 30-31, Appendix A.2.2).

    ``theta = (mu_E - mu_bar) . (mu_new - mu_bar) / ||mu_new - mu_bar||^2`` (Eq. 31), clipped to
    ``[0, 1]``, ``mu_bar_new = theta mu_new + (1 - theta) mu_bar`` (Eq. 30) and the next reward
    weights are ``w = mu_E - mu_bar_new``. Unclipped, ``mu_bar_new`` is the projection of
    ``mu_E`` onto the *line* through the two points; clipped, it is the closest point of the
    *segment*, so ``mu_bar`` stays in the convex hull of the learner's mus even when those are
    estimated and ``theta`` would otherwise leave ``[0, 1]``. Start the recursion with
    ``mu_bar = mu^(0)`` (so ``w^(1) = mu_E - mu^(0)``).

    Args:
        expert_mu: ``mu_E`` (or ``mu~_E``), shape ``[k]``.
        mu_bar_prev: ``mu_bar^(i-1)``, shape ``[k]``.
        mu_new: ``mu^(i)``, the feature expectation of the newest policy, shape ``[k]``.

    Returns:
        ``(w [k], mu_bar_new [k], theta)``; ``w`` is not normalised (its norm
        ``||mu_E - mu_bar_new||`` is the quantity the convergence test tracks). When
        ``mu_new == mu_bar_prev`` there is no direction to move in: ``theta = 0``.

    Raises:
        ValueError: shapes differ, or an input is not a finite 1-D tensor.
    """
    mu_e = _vector(expert_mu, "expert_mu")
    device = mu_e.device
    a = _vector(mu_bar_prev, "mu_bar_prev").to(device)
    b = _vector(mu_new, "mu_new").to(device)
    for name, v in (("mu_bar_prev", a), ("mu_new", b)):
        if v.shape != mu_e.shape:
            raise ValueError(f"{name} has shape {tuple(v.shape)} but expert_mu has shape "
                             f"{tuple(mu_e.shape)}")
    step = b - a
    denom = float(step @ step)
    theta = 0.0 if denom == 0.0 else float((mu_e - a) @ step) / denom
    theta = min(max(theta, 0.0), 1.0)
    mu_bar_new = a + theta * step
    return mu_e - mu_bar_new, mu_bar_new, theta


# --------------------------------------------------------------------------------------------
# Final mixed policy


def mixture_weights(expert_mu: Tensor, learner_mus: Tensor) -> Tensor:
    """Mixture ``lambda = argmin_{lambda in simplex} ||mu_E - sum_i lambda_i mu_i||_2``.

    Abbeel & Ng's final policy (used after Algorithm 1 / 3 stop): draw ``pi^(i)`` with
    probability ``lambda_i`` once per episode; its feature expectation ``sum_i lambda_i mu_i`` is
    the point of the convex hull of the ``mu_i`` closest to ``mu_E``. Solved exactly (up to
    rounding) by the same Lawson-Hanson NNLS as ``max_margin_step(..., solver="nnls")``, both
    when ``mu_E`` is outside the hull and when it is inside (distance 0). If ``mu_E`` equals some
    ``mu_j`` exactly, the first such ``j`` gets weight 1. ``lambda`` need not be unique when the
    closest point is a combination of affinely dependent mus; the closest point itself is.

    Args:
        expert_mu: ``mu_E``, shape ``[k]``.
        learner_mus: ``mu_i``, shape ``[n, k]``, ``n >= 1``.

    Returns:
        ``lambda``, shape ``[n]``, float64, non-negative, summing to 1.

    Raises:
        ValueError: empty ``learner_mus``, mismatched shapes or non-finite values.
    """
    mu_e, mus = _expert_and_learners(expert_mu, learner_mus)
    n = mus.shape[0]
    g, scale = _gaps(mu_e, mus)
    exact = np.flatnonzero(~g.any(axis=1))
    if n == 1 or exact.size:
        lam = _one_hot(n, int(exact[0]) if exact.size else 0)
    else:
        lam = _ldp_mixture(g / scale)
    return _tensor(lam, mu_e.device)
