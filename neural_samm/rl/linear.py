"""Fast linear-algebra kernels shared by the exact solvers (no input validation here).

The public, validated operators live in :mod:`neural_samm.samdp.operators`; the solvers
call these inner loops thousands of times, so they skip the checks and pick a dense direct
solve for small problems (up to :data:`~neural_samm.samdp.operators.DENSE_MAX_STATES`
states), a sparse LU factorisation (:class:`~neural_samm.samdp.operators.SparseSolve`, one per
policy, shared by V and the occupancy) up to :data:`SPARSE_MAX_STATES`, and sweeps above.
On a 32 x 32 grid the sparse solve made one evaluation about 10x cheaper than the sweeps
(the Frank-Wolfe best response there went from 25.7 s to 2.3 s of CPU).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..samdp import PerturbationKernel, TabularSAMDP, expected_next_value
from ..samdp.operators import (
    DENSE_MAX_STATES,
    SPARSE_MAX_STATES,
    SparseSolve,
    Sweeper,
    action_average,
    ordered_pattern,
)


class LinearModel:
    """Evaluation and occupancy of true-state (effective) policies on one SA-MDP.

    Args:
        samdp: the problem.
        dense: force dense (True) or not (False) solves; default by size.
        sparse: when not dense, sparse LU (True) or sweeps (False); default by size
            (:data:`SPARSE_MAX_STATES`).
        tol: sup-norm accuracy of the iterative solves.
    """

    def __init__(self, samdp: TabularSAMDP, *, dense: bool | None = None,
                 sparse: bool | None = None, tol: float = 1e-10):
        self.samdp = samdp
        self.dense = samdp.num_states <= DENSE_MAX_STATES if dense is None else dense
        self.sparse = (not self.dense) and (samdp.num_states <= SPARSE_MAX_STATES
                                            if sparse is None else sparse)
        self.tol = tol
        self.gamma = samdp.gamma
        self.live = (~samdp.terminal).to(torch.float64)
        if self.dense:
            self.P = samdp.dense_transitions() * self.live.view(-1, 1, 1)  # [S, A, S]
            self.eye = torch.eye(samdp.num_states, dtype=torch.float64, device=samdp.device)
        self.flat_next, self.succ_prob = samdp.successors()  # [S, K], [S, A, K]

    def _flat_weights(self, policy_eff: Tensor) -> Tensor:
        return action_average(policy_eff, self.succ_prob)

    def _factor(self, policy_eff: Tensor) -> SparseSolve:
        # the structure's fill-reducing order, computed once per problem (not per model):
        # the solvers here factorise the one structure thousands of times
        return SparseSolve(self._flat_weights(policy_eff), self.flat_next, self.gamma,
                           pattern=ordered_pattern(self.flat_next))

    def values(self, policy_eff: Tensor, reward_eff: Tensor, v0: Tensor | None = None) -> Tensor:
        """``[S]`` V solving V = R + gamma P_pi V."""
        if self.dense:
            P_pi = action_average(policy_eff, self.P)
            return torch.linalg.solve(self.eye - self.gamma * P_pi, reward_eff)
        if self.sparse:
            return self._factor(policy_eff).values(reward_eff)
        sweeper = Sweeper(self._flat_weights(policy_eff), self.flat_next, self.gamma)
        v = reward_eff if v0 is None else v0
        for _ in range(100_000):
            v_new = sweeper.backup(v, reward_eff)
            delta = float((v_new - v).abs().max())
            v = v_new
            if delta * self.gamma <= self.tol * (1 - self.gamma):
                return v.clone()
        raise RuntimeError("policy evaluation did not converge")

    def values_and_occupancy(self, policy_eff: Tensor, reward_eff: Tensor
                             ) -> tuple[Tensor, Tensor]:
        """``([S], [S])``: V and the discounted occupancy, sharing one LU factorisation."""
        if self.sparse:
            lu = self._factor(policy_eff)
            return lu.values(reward_eff), lu.occupancy(self.samdp.initial)
        if not self.dense:
            return self.values(policy_eff, reward_eff), self.occupancy(policy_eff)
        P_pi = action_average(policy_eff, self.P)
        lu, pivots = torch.linalg.lu_factor(self.eye - self.gamma * P_pi)
        v = torch.linalg.lu_solve(lu, pivots, reward_eff.unsqueeze(1))[:, 0]
        d = torch.linalg.lu_solve(lu, pivots, self.samdp.initial.unsqueeze(1), adjoint=True)
        return v, d[:, 0]

    def solver(self, policy_eff: Tensor) -> SparseSolve | DenseSolve:
        """(I - gamma P_pi) factorised once, for solves with any right-hand sides ``[S]`` or
        ``[S, m]`` (``values(b)``: (I - gamma P_pi) x = b; ``occupancy(b)``: the transposed
        system): the factorisation :meth:`values_and_occupancy` uses, kept for further
        solves (the face Hessian of :func:`~neural_samm.rl.frank_wolfe.frank_wolfe_newton`).
        Not available on the sweep path (above :data:`SPARSE_MAX_STATES` states)."""
        if self.sparse:
            return self._factor(policy_eff)
        if not self.dense:
            raise NotImplementedError("no factorisation on the sweep path "
                                      f"(more than {SPARSE_MAX_STATES} states)")
        P_pi = action_average(policy_eff, self.P)
        return DenseSolve(self.eye - self.gamma * P_pi)

    def q_values(self, v: Tensor, reward_eff: Tensor) -> Tensor:
        """``[S, A]`` Q(s, a) = R(s) + gamma sum_s' P(s'|s,a) V(s')."""
        return reward_eff.unsqueeze(1) + self.gamma * expected_next_value(self.samdp, v)

    def occupancy(self, policy_eff: Tensor, d0: Tensor | None = None) -> Tensor:
        """``[S]`` discounted occupancy from P0."""
        p0 = self.samdp.initial
        if self.dense:
            P_pi = action_average(policy_eff, self.P)
            return torch.linalg.solve(self.eye - self.gamma * P_pi.T, p0)
        if self.sparse:
            return self._factor(policy_eff).occupancy(p0)
        sweeper = Sweeper(self._flat_weights(policy_eff), self.flat_next, self.gamma)
        d = p0 if d0 is None else d0
        for _ in range(100_000):
            d_new = sweeper.push(d, p0)
            delta = float((d_new - d).abs().sum())
            d = d_new
            if delta * self.gamma <= self.tol * (1 - self.gamma):
                return d.clone()
        raise RuntimeError("occupancy did not converge")


class DenseSolve:
    """A dense LU factorisation of ``M [S, S]`` with :class:`SparseSolve`'s interface:
    ``values(b)`` solves M x = b, ``occupancy(b)`` solves M^T x = b, for ``b [S]`` or
    ``[S, m]`` (the same factorisation and solves as
    :meth:`LinearModel.values_and_occupancy`'s dense path)."""

    def __init__(self, M: Tensor):
        self.lu, self.pivots = torch.linalg.lu_factor(M)

    def _solve(self, b: Tensor, adjoint: bool) -> Tensor:
        col = b.dim() == 1
        x = torch.linalg.lu_solve(self.lu, self.pivots, b.unsqueeze(1) if col else b,
                                  adjoint=adjoint)
        return x[:, 0] if col else x

    def values(self, b: Tensor) -> Tensor:
        return self._solve(b, False)

    def occupancy(self, b: Tensor) -> Tensor:
        return self._solve(b, True)


def observation_gradient(kernel: PerturbationKernel, d: Tensor, q: Tensor) -> tuple[Tensor, Tensor]:
    """Exact policy gradient over observations and the observation occupancy.

    dJ/dpi(a | o) = sum_s d(s) nu(o | s) Q(s, a)   and   d_obs(o) = sum_s d(s) nu(o | s).

    Returns ``([S, A], [S])``.
    """
    S, A = q.shape
    dw = d.unsqueeze(1) * kernel.weight  # [S, J]
    flat = kernel.index.reshape(-1)
    grad = torch.zeros(S, A, dtype=q.dtype, device=q.device).index_add_(
        0, flat, (dw.unsqueeze(-1) * q.unsqueeze(1)).reshape(-1, A))
    d_obs = torch.zeros(S, dtype=q.dtype, device=q.device).index_add_(0, flat, dw.reshape(-1))
    return grad, d_obs


def ascent_direction(policy: Tensor, grad: Tensor, d_obs: Tensor) -> Tensor:
    """``[..., S, A]``: the occupancy-preconditioned softmax ascent direction.

    (g(o, a) - sum_b pi(b|o) g(o, b)) / d_obs(o); zero on observations never shown. Leading
    dimensions (a batch of starts) broadcast.
    """
    adv = grad - (policy * grad).sum(-1, keepdim=True)
    d = d_obs.unsqueeze(-1)
    return torch.where(d > 0, adv / d.clamp_min(1e-300), 0.0)


class ObservationObjective:
    """J(pi) = E_P0 V_{pi o nu} of softmax logits against a fixed adversary, with its
    ascent direction, for a batch of starts at once.

    Called with ``theta [R, S, A]``, returns ``(J [R], direction [R, S, A], V [R, S])``.
    On problems of up to :data:`DENSE_MAX_STATES` states every start is evaluated by one
    fused sequence of batched dense operations (the kernel nu and the transitions as dense
    matrices, one LU factorisation shared by V and the occupancy): on small problems the
    cost of a call is the Python overhead of each torch operation, so fewer, batched
    operations are what makes the inner solve fast (issue 15). Larger problems loop over
    the starts with :class:`LinearModel`'s iterative solves.

    Args:
        samdp: the problem.
        kernel: the fixed adversary nu.
        reward_eff: ``[S]`` the reward earned in each true state.
        dense: force the fused dense path (True) or the per-start loop (False); default by
            size.
    """

    def __init__(self, samdp: TabularSAMDP, kernel: PerturbationKernel, reward_eff: Tensor,
                 *, dense: bool | None = None):
        self.samdp, self.kernel, self.r = samdp, kernel, reward_eff
        self.model = LinearModel(samdp, dense=dense)
        if self.model.dense:
            S, A = samdp.num_states, samdp.num_actions
            self.N = kernel.dense().to(torch.float64)  # [S, S] nu(o | s)
            self.NT = self.N.T.contiguous()
            self.P_next = self.model.P.reshape(S * A, S)  # Q's successor term
            self.r_col = reward_eff.reshape(S, 1)
            self.p0_col = samdp.initial.reshape(S, 1)
            self._expanded: dict[int, tuple[Tensor, Tensor, Tensor]] = {}

    def __call__(self, theta: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        if not self.model.dense:
            return self._loop(theta)
        R, S, A = theta.shape
        g = self.samdp.gamma
        N, NT, P_next = self._batched(R)
        pi = torch.softmax(theta, 2)
        pi_eff = torch.bmm(N, pi)  # [R, S, A]
        # P_pi[r, s, t] = sum_a pi_eff[r, s, a] P[s, a, t], as a batch over s
        P_pi = torch.bmm(pi_eff.transpose(0, 1), self.model.P).transpose(0, 1)
        lu, pivots = torch.linalg.lu_factor(self.model.eye - g * P_pi)
        v = torch.linalg.lu_solve(lu, pivots, self.r_col.expand(R, S, 1))
        d = torch.linalg.lu_solve(lu, pivots, self.p0_col.expand(R, S, 1), adjoint=True)
        q = self.r_col + g * torch.bmm(P_next, v).view(R, S, A)
        grad = torch.bmm(NT, d * q)
        d_obs = torch.bmm(NT, d)[..., 0]
        v = v[..., 0]
        return v @ self.samdp.initial, ascent_direction(pi, grad, d_obs), v

    def _batched(self, R: int) -> tuple[Tensor, Tensor, Tensor]:
        """nu ``[R, S, S]``, nu^T ``[R, S, S]`` and the successor term ``[R, S * A, S]``
        expanded over the R starts (views, kept per R): the products above are ``bmm`` calls
        on them rather than ``torch.matmul``'s broadcasting of the ``[S, S]`` matrices,
        which gives the same bits (``tests/test_rl.py``) through less dispatch (the three
        products 1.3-3x faster on the paper grid). A plain ``mm`` of the stacked starts
        would be faster still but rounds differently on most shapes."""
        if R not in self._expanded:
            S = self.N.shape[0]
            self._expanded[R] = (self.N.expand(R, S, S), self.NT.expand(R, S, S),
                                 self.P_next.expand(R, *self.P_next.shape))
        return self._expanded[R]

    def gradient(self, pi: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(J, dJ/dpi [S, A], d_obs [S], V [S])`` of one observation policy ``pi [S, A]``
        by :class:`LinearModel`'s solves (:func:`observation_gradient`); the per-start step
        of the loop path and of :func:`~neural_samm.rl.frank_wolfe.frank_wolfe`."""
        v, d = self.model.values_and_occupancy(self.kernel.believe(pi), self.r)
        grad, d_obs = observation_gradient(self.kernel, d, self.model.q_values(v, self.r))
        return self.samdp.initial @ v, grad, d_obs, v

    def _loop(self, theta: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        Js, dirs, vs = [], [], []
        for th in theta:
            pi = torch.softmax(th, 1)
            J, grad, d_obs, v = self.gradient(pi)
            Js.append(J)
            dirs.append(ascent_direction(pi, grad, d_obs))
            vs.append(v)
        return torch.stack(Js), torch.stack(dirs), torch.stack(vs)
