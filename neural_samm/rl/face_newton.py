"""Newton steps on a face of the product of simplices, for the best response's slow tail
(:func:`~neural_samm.rl.frank_wolfe.frank_wolfe_newton`): the exact Hessian of J along the
face, the trust-region step, and the projection back onto the simplices.

J(pi) = E_P0 V_{pi o nu} (paper Figure 3b, Eq. 4-5) over observation policies pi, one
simplex per observation.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..samdp import PerturbationKernel, TabularSAMDP, expected_next_value

__all__ = ["face_hessian", "project_rows", "trust_region_step"]


def face_hessian(samdp: TabularSAMDP, kernel: PerturbationKernel, v: Tensor, d: Tensor,
                 solve, rows: Tensor, acts: Tensor, refs: Tensor) -> Tensor:
    """``[m, m]`` the exact Hessian of J along the face directions
    E_k = e(rows_k, acts_k) - e(rows_k, refs_k) (mass moved within one observation's row).

    J(pi) = p0^T M^{-1} r with M = I - gamma P_{pi o nu} affine in pi (Eq. 4), so with
    B_k = gamma P_{E_k o nu} (minus the derivative of M along E_k), V = M^{-1} r and the
    occupancy d = M^{-T} p0:

        d^2 J / dx_j dx_k = d^T (B_j M^{-1} B_k + B_k M^{-1} B_j) V
                          = (B_j^T d) . (M^{-1} B_k V) + (B_k^T d) . (M^{-1} B_j V),

    m solves with the factorisation ``solve`` of M that the iterate already has (no new
    factorisation). ``v``, ``d``: V and the occupancy at the iterate.
    """
    gamma = samdp.gamma
    succ, P = samdp.successors()  # [S, K], [S, A, K]
    S, m = samdp.num_states, rows.shape[0]
    hit = torch.zeros(S, m, dtype=v.dtype, device=v.device)
    hit[rows, torch.arange(m, device=v.device)] = 1.0
    # nu(o_k | s): how often true state s shows direction k's observation
    nu = (kernel.weight.to(v.dtype).unsqueeze(-1) * hit[kernel.index]).sum(1)  # [S, m]
    next_v = expected_next_value(samdp, v)  # [S, A]
    Bv = gamma * nu * (next_v[:, acts] - next_v[:, refs])  # [S, m]: B_k V
    flow = (gamma * d.unsqueeze(1) * nu).unsqueeze(2) * (P[:, acts] - P[:, refs])  # [S, m, K]
    BTd = torch.zeros(S, m, dtype=v.dtype, device=v.device).index_add_(
        0, succ.reshape(-1), flow.transpose(1, 2).reshape(-1, m))  # [S, m]: B_k^T d
    H = BTd.T @ solve.values(Bv)
    return H + H.T


def trust_region_step(H: Tensor, u: Tensor, radius: float) -> Tensor:
    """The trust-region step: argmax of the model u . s + s^T H s / 2 over ||s|| <= radius
    (More & Sorensen, SIAM J. Sci. Stat. Comput. 4(3), 1983; Nocedal & Wright, *Numerical
    Optimization*, 2nd ed., Thm. 4.1).

    In the eigenbasis of ``H`` (eigenpairs lambda_i, q_i; w = Q^T u) the step is
    s = sum_i q_i w_i / (mu - lambda_i): Newton's step (mu = 0) when H is negative definite
    and that step lies inside the radius, otherwise the mu > max(lambda_max, 0) (found by
    bisection, to 1e-10 relative) that puts it on the boundary, so a direction of
    non-negative curvature (which a policy switch often is: J is then convex along it and
    its maximum over the segment at the end) is followed as far as the radius allows. In
    the hard case (w orthogonal to the top eigenvectors) the step stays inside."""
    lam, Q = torch.linalg.eigh(H)
    w = Q.T @ u
    scale = max(float(lam.abs().max()), 1e-300)

    def norm(mu: float) -> float:
        return float((w / (mu - lam)).norm())

    low = max(float(lam.max()), 0.0)
    if low == 0.0 and float(lam.max()) < -1e-12 * scale and norm(0.0) <= radius:
        return Q @ (w / -lam)  # Newton's step
    low = low + 1e-12 * scale
    if norm(low) <= radius:
        return Q @ (w / (low - lam))  # the hard case
    hi = low + float(w.norm()) / radius  # norm(hi) <= radius
    lo = low
    while hi - lo > 1e-10 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if norm(mid) > radius else (lo, mid)
    return Q @ (w / (hi - lam))


def project_rows(y: Tensor) -> Tensor:
    """The Euclidean projection of each row of ``y [n, A]`` onto the probability simplex
    (the sort-based algorithm of Held, Wolfe & Crowder, Math. Program. 6, 1974; Duchi et
    al., ICML 2008)."""
    A = y.shape[1]
    u = torch.sort(y, dim=1, descending=True).values
    excess = u.cumsum(1) - 1.0
    k = torch.arange(1, A + 1, dtype=y.dtype, device=y.device)
    last = (u - excess / k > 0).to(torch.int64).cumsum(1).argmax(1, keepdim=True)
    theta = excess.gather(1, last) / (last + 1).to(y.dtype)
    return (y - theta).clamp_min(0.0)
