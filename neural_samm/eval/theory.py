"""Diagnostics of SAMM-IRL's theory (Section 4.4, Appendix A.2): bounds vs measured values.

Each bound of the paper has a function that evaluates it and, where it has one, a function
that measures the quantity it bounds, so a run can log both per iteration
(:func:`diagnostics_row`):

========================  ==========================  ==========================
statement                 bound                       measured
========================  ==========================  ==========================
Lemma 1 (Eq. 13, 23-26)   :func:`lemma1_bound`        :func:`believed_gap`
Theorem 3 (Eq. 14 / 28)   :func:`contraction_bound`   :func:`projection_ratio`
Corollary 1 (Eq. 15/29)   :func:`contraction_bound_eps0`  :func:`projection_ratio`
Theorem 4 (Eq. 16, 47-48) :func:`iteration_bound`     (iterations of a run)
========================  ==========================  ==========================

:func:`perturbation_radius` measures the delta of Lemma 1 for a given adversary kernel.
All functions take Python numbers or tensors and return Python floats.

A bound can hold and still say nothing: :func:`largest_feature_gap` is the trivial bound on
a feature-expectation gap (what every policy and adversary meets), and
:func:`vacuity_ratio` / :func:`is_vacuous` compare a bound with its trivial maximum (1 for
Theorem 3's contraction factor: a projection on a line through mu~^(i) is never farther
from mu~_E than mu~^(i)). The rule: a bound is **vacuous** when it is at least
:data:`VACUOUS_RATIO` (0.95) of its trivial maximum, i.e. it rules out less than 5% of what
holds anyway.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..samdp import TabularSAMDP
from ..samdp.operators import check_features
from ._checks import as_vector

__all__ = [
    "VACUOUS_RATIO",
    "IterationBound",
    "believed_gap",
    "contraction_bound",
    "contraction_bound_eps0",
    "diagnostics_row",
    "is_vacuous",
    "iteration_bound",
    "largest_feature_gap",
    "lemma1_bound",
    "perturbation_radius",
    "project_on_line",
    "projection_ratio",
    "vacuity_ratio",
]

#: A bound at least this fraction of its trivial maximum is vacuous (:func:`is_vacuous`).
VACUOUS_RATIO = 0.95


# ---------------------------------------------------------------- argument checks

def _number(x, name: str) -> float:
    if isinstance(x, Tensor):
        if x.numel() != 1:
            raise ValueError(f"{name} must be a scalar, got a tensor of shape {tuple(x.shape)}")
        x = x.item()
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ValueError(f"{name} must be a number, got {x!r}")
    x = float(x)
    if math.isnan(x):
        raise ValueError(f"{name} is nan")
    return x


def _k(k) -> float:
    k = _number(k, "k")
    if not (k > 0 and math.isfinite(k)):
        raise ValueError(f"k (the number of features) must be > 0, got {k}")
    return k


def _gamma(gamma) -> float:
    gamma = _number(gamma, "gamma")
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    return gamma


def _nonneg(x, name: str) -> float:
    x = _number(x, name)
    if x < 0:
        raise ValueError(f"{name} must be >= 0, got {x}")
    return x


def _vec(x, name: str) -> Tensor:
    x = as_vector(x, name, "a feature-expectation vector [k]")
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name} has non-finite entries")
    return x


def _same_shape(**vectors: Tensor) -> None:
    shapes = {name: tuple(v.shape) for name, v in vectors.items()}
    if len(set(shapes.values())) != 1:
        raise ValueError("feature-expectation vectors must all be [k]; got "
                         + ", ".join(f"{n} {s}" for n, s in shapes.items()))


# ---------------------------------------------------------------- Theorem 3 / Corollary 1

def contraction_bound(k, gamma, distance) -> float:
    """Theorem 3's contraction factor k / sqrt(k^2 + (1 - gamma)^2 d^2) (Eq. 14 / 28).

    Args:
        k: the number of features.
        gamma: the discount factor, in [0, 1).
        distance: d = ||mu~_E - mu~^(i)||_2, the current distance (>= 0).

    Returns:
        The bound on ||mu~_E - mu~_proj^(i+1)|| / ||mu~_E - mu~^(i)||, in (0, 1]; it tends to
        1 (no guaranteed progress) as ``distance -> 0``.

    Examples:
        >>> contraction_bound(3, 0.5, 8.0)
        0.6
    """
    k, gamma, d = _k(k), _gamma(gamma), _nonneg(distance, "distance")
    return k / math.sqrt(k * k + (1 - gamma) ** 2 * d * d)


def contraction_bound_eps0(k, gamma, eps0) -> float:
    """Corollary 1's factor k / sqrt(k^2 + (1 - gamma)^2 4 eps0^2) (Eq. 15 / 29).

    This is :func:`contraction_bound` at the worst-case distance d = 2 eps0 of Eq. 38, with
    eps0 = L delta / (1 - gamma) from :func:`lemma1_bound`.
    """
    return contraction_bound(k, gamma, 2.0 * _nonneg(eps0, "eps0"))


def project_on_line(expert_mu, mu_i, mu_next) -> Tensor:
    """``[k]``: the point of the line through mu~^(i), mu~^(i+1) closest to mu~_E (Eq. 30-31).

    mu_proj = theta mu_next + (1 - theta) mu_i with
    theta = (mu_E - mu_i) . (mu_next - mu_i) / ||mu_next - mu_i||^2, not clipped to [0, 1]
    (the paper's line, not the segment). If mu_next == mu_i the line is a point and the
    projection is mu_i.
    """
    e, a, b = _vec(expert_mu, "expert_mu"), _vec(mu_i, "mu_i"), _vec(mu_next, "mu_next")
    _same_shape(expert_mu=e, mu_i=a, mu_next=b)
    step = b - a
    norm2 = float(step @ step)
    if norm2 == 0.0:
        return a.clone()
    theta = float((e - a) @ step) / norm2
    return a + theta * step


def projection_ratio(expert_mu, mu_i, mu_next) -> float:
    """The measured side of Theorem 3: ||mu~_E - mu~_proj^(i+1)|| / ||mu~_E - mu~^(i)||.

    Args:
        expert_mu: ``[k]`` mu~_E, the expert's (believed) feature expectation.
        mu_i: ``[k]`` mu~^(i), the learner's at iteration i.
        mu_next: ``[k]`` mu~^(i+1), the learner's at iteration i + 1.

    Returns:
        The ratio (Eq. 28's left side) with the projection of :func:`project_on_line`; 1.0
        when mu_next == mu_i (no step), ``nan`` when mu_E == mu_i (already matched: 0/0).

    Examples:
        >>> round(projection_ratio([1.0, 1.0], [0.0, 0.0], [2.0, 0.0]), 6)  # 1 / sqrt(2)
        0.707107
    """
    e, a = _vec(expert_mu, "expert_mu"), _vec(mu_i, "mu_i")
    proj = project_on_line(e, a, mu_next)
    denom = float((e - a).norm())
    if denom == 0.0:
        return math.nan
    return float((e - proj).norm()) / denom


# ---------------------------------------------------------------- Lemma 1

def lemma1_bound(lipschitz, delta, gamma) -> float:
    """Lemma 1's eps0 = L delta / (1 - gamma) (Eq. 13, 25): ||mu - mu~||_2 <= eps0.

    Args:
        lipschitz: L, a Lipschitz constant of phi (``FeatureMap.lipschitz_bound()``).
        delta: the perturbation radius (:func:`perturbation_radius`).
        gamma: the discount factor.
    """
    L, delta, gamma = _nonneg(lipschitz, "lipschitz"), _nonneg(delta, "delta"), _gamma(gamma)
    return L * delta / (1.0 - gamma)


def believed_gap(actual_mu, believed_mu) -> float:
    """The measured side of Lemma 1: ||mu_{pi o nu} - mu~_{pi o nu}||_2 (Eq. 10 vs Eq. 11).

    Args:
        actual_mu: ``[k]`` the actual perturbed feature expectation (Eq. 10).
        believed_mu: ``[k]`` the believed one (Eq. 11).
    """
    a, b = _vec(actual_mu, "actual_mu"), _vec(believed_mu, "believed_mu")
    _same_shape(actual_mu=a, believed_mu=b)
    return float((a - b).norm())


def perturbation_radius(samdp: TabularSAMDP, kernel, coords) -> float:
    """Lemma 1's delta for an adversary: max ||coords(o) - coords(s)||_2 over nu(o|s) > 0.

    Args:
        samdp: the problem (normalises ``kernel`` with ``samdp.as_kernel``).
        kernel: the adversary nu (``None``, a ``PerturbationKernel`` or a dense ``[S, S]``).
        coords: ``[S, d]`` the observation coordinates phi is Lipschitz in (for grids
            ``GridWorld.coords()``).

    Returns:
        delta >= 0 (0 for no adversary).
    """
    kernel = samdp.as_kernel(kernel)
    coords = torch.as_tensor(coords, dtype=torch.float64, device=samdp.device)
    if coords.dim() != 2 or coords.shape[0] != samdp.num_states:
        raise ValueError(f"coords must be [S={samdp.num_states}, d], got {tuple(coords.shape)}")
    if not bool(torch.isfinite(coords).all()):
        raise ValueError("coords has non-finite entries")
    index = kernel.index.to(samdp.device)
    dist = (coords[index] - coords.unsqueeze(1)).norm(dim=-1)     # [S, J]
    dist = dist.masked_fill(kernel.weight.to(samdp.device) <= 0, 0.0)
    return float(dist.max())


# ---------------------------------------------------------------- vacuity

def largest_feature_gap(samdp: TabularSAMDP, features, kernel=None) -> float:
    """The trivial bound on a feature-expectation gap: max ||phi(s) - phi(o)||_2 / (1 - gamma).

    Every discounted feature expectation is 1/(1-gamma) times an average of rows of phi, so
    the gap between any two of them is at most the largest distance between two rows over
    (1 - gamma). With ``kernel`` the pairs are (s, o) with nu(o|s) > 0: the bound on Lemma
    1's ||mu - mu~|| (a policy's actual vs believed expectations under that adversary);
    without, all pairs of states: the bound on ||mu_E - mu|| for any two policies (what
    Theorem 4's eps is measured against).

    Args:
        samdp: the problem (its gamma; normalises ``kernel`` with ``samdp.as_kernel``).
        features: ``[S, k]`` the feature table phi.
        kernel: the adversary nu, or ``None`` for all pairs of states.

    Examples:
        >>> from neural_samm.samdp import TabularSAMDP
        >>> P = torch.tensor([[[1.0, 0.0]], [[0.0, 1.0]]])  # [S=2, A=1, S=2]
        >>> m = TabularSAMDP.from_dense(P, torch.tensor([1.0, 0.0]), 0.5, [[0], [1, 0]])
        >>> phi = [[0.0, 0.0], [3.0, 4.0]]
        >>> largest_feature_gap(m, phi)  # 5 / (1 - 0.5)
        10.0
        >>> largest_feature_gap(m, phi, torch.eye(2))  # nu shows the true state: no gap
        0.0
    """
    phi = check_features(samdp, features)
    if kernel is None:
        diameter = float(torch.cdist(phi, phi).max())
    else:
        kernel = samdp.as_kernel(kernel)
        index = kernel.index.to(samdp.device)
        dist = (phi[index] - phi.unsqueeze(1)).norm(dim=-1)     # [S, J]
        diameter = float(dist.masked_fill(kernel.weight.to(samdp.device) <= 0, 0.0).max())
    return diameter / (1.0 - samdp.gamma)


def vacuity_ratio(bound, trivial) -> float:
    """``bound / trivial``: how much of its trivial maximum a bound leaves (>= 1: no better
    than the trivial bound; ``inf`` for a positive bound on a zero maximum).

    Examples:
        >>> vacuity_ratio(17.5, 14.0)
        1.25
    """
    bound, trivial = _nonneg(bound, "bound"), _nonneg(trivial, "trivial")
    if trivial == 0.0:
        return math.inf if bound > 0 else 1.0
    return bound / trivial


def is_vacuous(bound, trivial, threshold: float = VACUOUS_RATIO) -> bool:
    """Whether ``bound`` is at least ``threshold`` (default :data:`VACUOUS_RATIO`) of its
    trivial maximum: it rules out less than ``1 - threshold`` of what holds anyway.

    Examples:
        >>> is_vacuous(0.9998, 1.0), is_vacuous(0.5, 1.0)
        (True, False)
    """
    return vacuity_ratio(bound, trivial) >= threshold


# ---------------------------------------------------------------- Theorem 4

@dataclass(frozen=True)
class IterationBound:
    """Theorem 4's iteration counts (Eq. 16, 46-48).

    Attributes:
        explicit: Eq. 47, 2 k^2 / ((1-gamma)^2 4 eps0^2) * log(k / ((1-gamma)(eps - 2 eps0))).
        big_o: Eq. 16 / 48 with constant 1,
            k^2 / ((1-gamma)^2 (eps - 2 eps0)^2) * log(1 / (eps - 2 eps0)).
        eq46: Eq. 46 solved for T without the small-eps0 approximation of Eq. 47,
            log((1-gamma)(eps - 2 eps0) / k) / log(contraction_bound_eps0); Eq. 47 is its
            first-order form as eps0 -> 0.
        note: why a value is infinite, if one is.

    The log terms are negative when the target is already met at the start (e.g.
    (1-gamma)(eps - 2 eps0) > k: d^(0) < k/(1-gamma) <= eps - 2 eps0); a negative count
    then means T = 0 suffices. The values are returned as computed, not clipped.
    """

    explicit: float
    big_o: float
    eq46: float
    note: str = ""


def iteration_bound(k, gamma, eps, eps0) -> IterationBound:
    """Theorem 4's bound on the iterations to reach ||mu_E - mu_{pi o nu}||_2 <= eps.

    Args:
        k: the number of features.
        gamma: the discount factor.
        eps: the target accuracy in the actual feature-expectation space (> 0).
        eps0: Lemma 1's eps0 = L delta / (1 - gamma) (>= 0).

    Returns:
        :class:`IterationBound`. Edge cases:

        - ``eps <= 2 eps0``: the theorem needs eps > 2 eps0 (the adversarial floor of
          Section 4.4); the target is out of the theorem's reach and every count is ``inf``.
        - ``eps0 == 0`` (no perturbation): the per-step factor of Corollary 1 is 1, so Eq. 47
          (and Eq. 46) divide by zero and are ``inf``; the guarantee then comes from the
          classic Abbeel & Ng (2004) bound, whose form ``big_o`` takes at eps0 = 0
          (k^2 / ((1-gamma)^2 eps^2) log(1/eps)), finite.

    Raises:
        ValueError: k <= 0, gamma outside [0, 1), eps <= 0 or eps0 < 0.

    Examples:
        >>> b = iteration_bound(5, 0.9, 1.0, 0.1)
        >>> round(b.explicit, 1), round(b.big_o, 2)
        (516895.8, 871.65)
    """
    k, gamma = _k(k), _gamma(gamma)
    eps, eps0 = _number(eps, "eps"), _nonneg(eps0, "eps0")
    if not eps > 0:
        raise ValueError(f"eps (the target accuracy) must be > 0, got {eps}")
    slack = eps - 2.0 * eps0
    if slack <= 0:
        return IterationBound(math.inf, math.inf, math.inf,
                              note=f"eps = {eps:g} <= 2 eps0 = {2 * eps0:g}: Theorem 4 needs "
                                   "eps > 2 eps0; the adversarial error floor makes this "
                                   "target unreachable")
    one_minus = 1.0 - gamma
    big_o = k * k / (one_minus ** 2 * slack ** 2) * math.log(1.0 / slack)
    if eps0 == 0.0:
        return IterationBound(math.inf, big_o, math.inf,
                              note="eps0 = 0: Eq. 47 divides by eps0^2 and diverges; without "
                                   "perturbation the classic Abbeel-Ng bound applies (big_o)")
    log_term = math.log(k / (one_minus * slack))
    explicit = 2.0 * k * k / (one_minus ** 2 * 4.0 * eps0 ** 2) * log_term
    factor = contraction_bound_eps0(k, gamma, eps0)
    log_factor = math.log(factor)
    eq46 = math.inf if log_factor == 0.0 else -log_term / log_factor
    return IterationBound(explicit, big_o, eq46)


# ---------------------------------------------------------------- per-iteration logging

def diagnostics_row(k, gamma, expert_mu, mu_i, mu_next, lipschitz, delta, actual_mu,
                    believed_mu) -> dict[str, float | bool]:
    """The theorem diagnostics of one SAMM-IRL iteration, for logging.

    Args:
        k, gamma: number of features and discount factor.
        expert_mu: ``[k]`` mu~_E; ``mu_i``, ``mu_next``: ``[k]`` the learner's believed feature
            expectations at iterations i and i + 1.
        lipschitz, delta: L and the perturbation radius (Lemma 1).
        actual_mu, believed_mu: ``[k]`` a policy's actual and believed expectations (Eq. 10,
            11), for the measured side of Lemma 1.

    Returns:
        A flat dict:

        - ``distance``: ||mu~_E - mu~^(i)||; ``distance_next``: ||mu~_E - mu~^(i+1)||;
        - ``projection_ratio`` (Eq. 28 left side), ``contraction_bound`` (Eq. 28 right side
          at ``distance``), ``contraction_holds`` (ratio <= bound, 1e-12 slack; ``True`` when
          the ratio is ``nan``, i.e. mu~_E == mu~^(i) already);
        - ``eps0`` (Eq. 13), ``contraction_bound_eps0`` (Eq. 29);
        - ``believed_gap`` (||mu - mu~||), ``lemma1_holds`` (gap <= eps0, 1e-9 slack).
    """
    e, a, b = _vec(expert_mu, "expert_mu"), _vec(mu_i, "mu_i"), _vec(mu_next, "mu_next")
    _same_shape(expert_mu=e, mu_i=a, mu_next=b)
    distance = float((e - a).norm())
    ratio = projection_ratio(e, a, b)
    bound = contraction_bound(k, gamma, distance)
    eps0 = lemma1_bound(lipschitz, delta, gamma)
    gap = believed_gap(actual_mu, believed_mu)
    return {
        "distance": distance,
        "distance_next": float((e - b).norm()),
        "projection_ratio": ratio,
        "contraction_bound": bound,
        "contraction_holds": bool(ratio <= bound + 1e-12) if not math.isnan(ratio) else True,
        "eps0": eps0,
        "contraction_bound_eps0": contraction_bound_eps0(k, gamma, eps0),
        "believed_gap": gap,
        "lemma1_holds": bool(gap <= eps0 + 1e-9),
    }
