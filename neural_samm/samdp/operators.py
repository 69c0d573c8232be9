"""Exact operators of a tabular SA-MDP: evaluation under attack, occupancy, feature expectations.

A policy here is an *observation* policy ``pi [S, A]``: ``pi[o, a]`` is the probability of
action ``a`` when the agent is shown state ``o``. Under an adversary kernel nu, the agent in
true state s acts with the effective policy (pi o nu)(a | s) = sum_o nu(o | s) pi(a | o)
(paper Eq. 4-5). The world moves on the true state.

Rewards are state rewards ``R [S]``. ``reward_on`` says which state earns it:

- ``"true_state"``: R(s_t), the reward of Eq. 4 (what the environment pays). The old
  spelling ``"true"`` is accepted for one release with a ``FutureWarning``
  (:func:`check_reward_on`); it was renamed because YAML reads an unquoted ``true`` as a
  boolean.
- ``"believed"``: R(nu(s_t)), the reward on the shown state, as in the paper's Appendix A.4
  and in the believed feature expectations of Eq. 11 (for a stochastic kernel, its mean
  sum_o nu(o | s) R(o)).

Every operator has an iterative form (gathers over the padded tables; scales to millions
of states) and the dense direct solves are kept as test oracles for small S. As gamma -> 1
the sweeps stop working: they need about log(tol) / log(gamma) backups (3 x 10^5 at gamma
0.9999) and their stopping bound tol * (1 - gamma) falls below the rounding of values of
order 1 / (1 - gamma). From :data:`HIGH_GAMMA` on the operators therefore solve the linear
systems (I - gamma P_{pi o nu}) V = R_eff (Eq. 4) and (I - gamma P_{pi o nu})^T d = P0
directly, to rounding accuracy: densely (:func:`use_dense`, ``torch.linalg.solve``) up to
:data:`HIGH_GAMMA_DENSE_MAX_STATES` states, and above that by a sparse LU factorisation
(:func:`use_sparse`, :class:`SparseSolve`: SuperLU through ``scipy.sparse.linalg.splu``; a
row of the matrix has as many nonzeros as its state has successors, so a slippery grid's
matrix has at most five per row). One factorisation serves V and the occupancy. Measured on
one core (slippery n x n grids, gamma 0.9999, a uniform adversary over B(s)): 10^4 states
factorise in about 0.05 s, 10^5 states in about 0.8 s (policy evaluation 0.04 s and 0.6 s in
all), and V agrees with a dense solve, and with one more step of iterative refinement, to
~3e-14 relative; the Krylov solvers were slower on grids (BiCGSTAB to a relative residual of
1e-12: 0.3 s and 35 s; GMRES(50) did not converge in 10^5 iterations at 10^4 states). The
solvers that optimise over policies (value iteration, the optimal adversary, soft value
iteration) become policy iteration / Newton steps over these solves at such discounts (see
their modules). At lower discounts the sweeps stay the operators' default, but value
iteration and :func:`feature_expectations` factorise mid-sized problems whose LU factors
stay sparse (:func:`factorised`: more than :data:`DENSE_MAX_STATES` and at most
:data:`SPARSE_MAX_STATES` states), as the best response's model does. The direct solves run
on the CPU: tensors on another device are copied there and back.
"""

from __future__ import annotations

import warnings
import weakref
from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
import torch
from torch import Tensor

from . import fused
from .kernel import PROB_ATOL, RENORMALISE_ABOVE, PerturbationKernel
from .tabular import TabularSAMDP
from .threads import small_problem_single_threaded

#: discount from which the operators solve directly instead of sweeping (module docs)
HIGH_GAMMA = 0.999
#: backups before each improvement of a policy iteration with sparse evaluations (large
#: problems at a high discount: the agent's value iteration, Eq. 2, and the optimal
#: adversary, Eq. 6): a multi-step lookahead. Evaluations taken by value iteration with
#: 0 / 30 / 100 / 300 of them at gamma 0.9999 (slip 0 | slip 0.1): 100 x 100 grid
#: 198 / 8 / 3 / 2 | 17 / 8 / 4 / 3; 316 x 316 - / 22 / 8 / 4 | - / 14 / 7 / 5 (at 10^5
#: states 100 backups cost about one evaluation, 0.7 s)
IMPROVEMENT_BACKUPS = 100
#: largest problem solved densely at a high discount (dense [S, A, S] tables: 134 MB at 2048
#: states and 4 actions); larger ones are solved by a sparse LU factorisation
HIGH_GAMMA_DENSE_MAX_STATES = 2048


def use_dense(samdp: TabularSAMDP) -> bool:
    """Whether the operators solve ``samdp`` by dense direct solves instead of sweeping
    (a discount of :data:`HIGH_GAMMA` or more, at most :data:`HIGH_GAMMA_DENSE_MAX_STATES`
    states; module docs)."""
    return samdp.gamma >= HIGH_GAMMA and samdp.num_states <= HIGH_GAMMA_DENSE_MAX_STATES


def use_sparse(samdp: TabularSAMDP) -> bool:
    """Whether the operators solve ``samdp`` by sparse LU instead of sweeping (a discount of
    :data:`HIGH_GAMMA` or more, more than :data:`HIGH_GAMMA_DENSE_MAX_STATES` states; module
    docs)."""
    return samdp.gamma >= HIGH_GAMMA and samdp.num_states > HIGH_GAMMA_DENSE_MAX_STATES

__all__ = [
    "DENSE_MAX_STATES",
    "FILL_PER_STATE_MAX",
    "HIGH_GAMMA",
    "HIGH_GAMMA_DENSE_MAX_STATES",
    "IMPROVEMENT_BACKUPS",
    "REWARD_ON",
    "REWARD_ON_RENAMED",
    "SPARSE_MAX_STATES",
    "SUCCESSOR_MATRIX_MAX_ENTRIES",
    "FeatureExpectations",
    "PolicyValues",
    "SparsePattern",
    "SparseSolve",
    "action_average",
    "check_reward_on",
    "effective_reward",
    "expected_next_value",
    "factorised",
    "feature_expectations",
    "occupancy",
    "occupancy_dense",
    "occupancy_sparse",
    "ordered_pattern",
    "policy_evaluation",
    "policy_evaluation_dense",
    "policy_evaluation_sparse",
    "sparse_solve",
    "use_dense",
    "use_sparse",
]

REWARD_ON = ("believed", "true_state")
#: old spellings of ``reward_on`` values, accepted with a FutureWarning for one release
REWARD_ON_RENAMED = {"true": "true_state"}
#: problems with at most this many states use dense direct solves where ``dense=None``
DENSE_MAX_STATES = 400
#: largest problem the exact solvers factorise by sparse LU at any discount (above
#: DENSE_MAX_STATES; :func:`factorised`); above it they sweep, whose memory stays linear in
#: S (a factorisation's fill grows faster on dynamics that jump far)
SPARSE_MAX_STATES = 200_000
#: below HIGH_GAMMA, a structure whose LU factors hold more than this many entries (L and
#: U) per state is swept rather than factorised: grids fill 29 (2,500 states) to 56
#: (10^5), and factorising wins; 8 random successors a state fill 200 (500 states) to 770
#: (2,000) and the sweeps win (measured for soft value iteration, ``rl/soft.py``)
FILL_PER_STATE_MAX = 100
#: id of a successor table -> (a weak reference to it, its ordered SparsePattern)
_PATTERNS: dict[int, tuple[weakref.ref, SparsePattern]] = {}


def factorised(samdp: TabularSAMDP) -> bool:
    """Whether value iteration (sparse policy iteration) and :func:`feature_expectations`
    solve ``samdp`` by sparse LU instead of sweeping below :data:`HIGH_GAMMA`: more than
    :data:`DENSE_MAX_STATES` and at most :data:`SPARSE_MAX_STATES` states, and a
    transition structure whose factorisation holds at most :data:`FILL_PER_STATE_MAX`
    entries per state (:attr:`SparsePattern.fill` of :func:`ordered_pattern`, whose probe
    factorisation costs 9 ms on a 32 x 32 grid, 0.19 s on 100 x 100, 1.5 s on 2,000 states
    with 4 random successors, whose 720 entries a state then send it to the sweeps). On
    24 x 24 and 32 x 32 grids at gamma 0.9 (the pipeline-scaling tune layouts) value
    iteration took 18-22 ms instead of 34-37 ms (the same greedy policy on five rewards,
    values closer to V* by up to 1e-10) and an occupancy 3-4 ms instead of 25-27 ms."""
    if not DENSE_MAX_STATES < samdp.num_states <= SPARSE_MAX_STATES:
        return False
    return ordered_pattern(samdp.successors()[0]).fill <= FILL_PER_STATE_MAX


def ordered_pattern(succ: Tensor) -> SparsePattern:
    """``SparsePattern(succ, ordered=True)``, built once per successor table (cached while
    the table lives): its order and fill depend on the structure only, so every solver on
    one problem (each best response's model, :func:`factorised`) shares one probe
    factorisation instead of computing its own."""
    key = id(succ)
    known = _PATTERNS.get(key)
    if known is None or known[0]() is not succ:
        known = (weakref.ref(succ, lambda _ref: _PATTERNS.pop(key, None)),
                 SparsePattern(succ, ordered=True))
        _PATTERNS[key] = known
    return known[1]


@dataclass(frozen=True)
class PolicyValues:
    """Values of a policy under a fixed adversary kernel.

    Attributes:
        v: ``[S]`` state values V_{pi o nu}(s) (Eq. 4).
        q: ``[S, A]`` action values Q_{pi o nu}(s, a) (Eq. 5).
        value: E_{s ~ P0}[V(s)], the RSO objective of Eq. 8 for this (pi, nu).
        iterations: backups used by the iterative solve (0 for a direct solve, dense or
            sparse).
    """

    v: Tensor
    q: Tensor
    value: float
    iterations: int = 0


@dataclass(frozen=True)
class FeatureExpectations:
    """Discounted feature expectations from P0.

    Attributes:
        actual: ``[k]`` mu, features of the true states visited (Eq. 10).
        believed: ``[k]`` mu~, features of the states shown (Eq. 11).
        occupancy: ``[S]`` discounted state occupancy d(s) = sum_t gamma^t Pr(s_t = s).
    """

    actual: Tensor
    believed: Tensor
    occupancy: Tensor


def check_reward_on(reward_on: str) -> str:
    """``reward_on`` checked and normalised: ``"believed"`` or ``"true_state"``.

    The old spelling ``"true"`` gives ``"true_state"`` and a ``FutureWarning``;
    anything else raises ``ValueError`` naming the allowed values.
    """
    if reward_on in REWARD_ON_RENAMED:
        new = REWARD_ON_RENAMED[reward_on]
        warnings.warn(f"reward_on={reward_on!r} is renamed {new!r}; the old spelling will be "
                      "refused in the next release", FutureWarning, stacklevel=3)
        return new
    if reward_on not in REWARD_ON:
        raise ValueError(f"reward_on must be one of {', '.join(REWARD_ON)}; got {reward_on!r}")
    return reward_on


def _check_policy(samdp: TabularSAMDP, policy: Tensor) -> Tensor:
    S, A = samdp.num_states, samdp.num_actions
    policy = torch.as_tensor(policy, dtype=torch.float64, device=samdp.device)
    if policy.shape != (S, A):
        raise ValueError(f"policy must be [S, A]=[{S}, {A}], got {tuple(policy.shape)}")
    if not bool(torch.isfinite(policy).all()):
        raise ValueError("policy has non-finite entries (NaN or inf)")
    if (policy < -1e-12).any() or ((policy.sum(1) - 1).abs() > PROB_ATOL).any():
        raise ValueError("policy rows must be probability distributions over actions")
    sums = policy.sum(1, keepdim=True)
    off = (sums - 1).abs() > RENORMALISE_ABOVE  # rows built in float32: made exact here
    return torch.where(off, policy / sums, policy) if bool(off.any()) else policy


def check_features(samdp: TabularSAMDP, features) -> Tensor:
    """``features`` as a float64 ``[S, k]`` table on the problem's device; refuses another
    shape and non-finite entries."""
    features = torch.as_tensor(features, dtype=torch.float64, device=samdp.device)
    if features.dim() != 2 or features.shape[0] != samdp.num_states:
        raise ValueError(f"features must be [S={samdp.num_states}, k], "
                         f"got {tuple(features.shape)}")
    if not bool(torch.isfinite(features).all()):
        raise ValueError("features have non-finite entries (NaN or inf)")
    return features


def _check_reward(samdp: TabularSAMDP, reward: Tensor) -> Tensor:
    reward = torch.as_tensor(reward, dtype=torch.float64, device=samdp.device)
    if reward.shape != (samdp.num_states,):
        raise ValueError(f"reward must be a state reward [S]=[{samdp.num_states}], "
                         f"got {tuple(reward.shape)}")
    if not torch.isfinite(reward).all():
        raise ValueError("reward has non-finite entries")
    largest = float(reward.abs().max())  # values are bounded by max |R| / (1 - gamma)
    if largest > torch.finfo(torch.float64).max * (1.0 - float(samdp.gamma)):
        raise ValueError(f"reward reaches {largest:.3g}: at gamma {samdp.gamma} its values "
                         f"(up to max |R| / (1 - gamma)) overflow float64; rescale it")
    return reward


def effective_reward(samdp: TabularSAMDP, reward: Tensor, kernel: PerturbationKernel,
                     reward_on: str) -> Tensor:
    """``[S]``: the reward earned in true state s under ``reward_on`` (see module docs)."""
    reward_on = check_reward_on(reward_on)
    reward = _check_reward(samdp, reward)
    return kernel.believe(reward) if reward_on == "believed" else reward


#: the largest successor table ``[S, A, K]`` whose backups go through one cached sparse
#: matrix (:func:`expected_next_value`; about 200 MB at this size); larger problems (the
#: 10^6- and 10^7-state benchmarks) keep the batched product and its memory
SUCCESSOR_MATRIX_MAX_ENTRIES = 1 << 24


def expected_next_value(samdp: TabularSAMDP, v: Tensor) -> Tensor:
    """``[S, A]``: sum_{s'} P(s' | s, a) V(s'), zero from terminal states.

    Above :data:`DENSE_MAX_STATES` states and up to :data:`SUCCESSOR_MATRIX_MAX_ENTRIES`
    table entries, for a float64 ``v [S]`` on the CPU outside autograd, one product with
    :meth:`~neural_samm.samdp.TabularSAMDP.successor_matrix` (scipy's CSR kernel): on a
    100 x 100 grid 0.28-0.34 ms where torch's batched product of K-vectors took 1.75-1.9 ms
    (the sweeps of value iteration and every Q of the inner solvers call this). Otherwise,
    and on other devices, that batched product."""
    succ, P = samdp.successors()
    if (DENSE_MAX_STATES < samdp.num_states and P.numel() <= SUCCESSOR_MATRIX_MAX_ENTRIES
            and v.dim() == 1 and v.device.type == "cpu" and v.dtype == torch.float64
            and not v.requires_grad):
        out = samdp.successor_matrix() @ v.numpy()
        return torch.from_numpy(out).view(samdp.num_states, samdp.num_actions)
    return torch.bmm(P, v[succ].unsqueeze(2)).squeeze(2)


def action_average(policy: Tensor, table: Tensor) -> Tensor:
    """``[S, X]``: sum_a policy[s, a] table[s, a, x], for ``policy [S, A]`` and ``table
    [S, A, X]`` (the dense P_pi of a true-state policy from ``[S, A, S]`` transitions, or its
    successor weights from the ``[S, A, K]`` table of :meth:`TabularSAMDP.successors`).

    One batched product over s: the same bits as ``torch.einsum("sa,sax->sx", ...)``, which
    reaches the same product through more dispatch (1.2-2.4x the time on 25-81 states,
    where the exact solvers call this thousands of times)."""
    return torch.bmm(policy.unsqueeze(1), table).squeeze(1)


def _flat_dynamics(samdp: TabularSAMDP, policy_eff: Tensor) -> tuple[Tensor, Tensor]:
    """Successor weights under a true-state policy: ``(w [S, K], succ [S, K])`` with
    w[s, k] = sum_a pi(a|s) P(succ[s, k] | s, a) (zero from terminal states)."""
    succ, P = samdp.successors()
    return action_average(policy_eff, P), succ


#: rows per chunk of an iterative sweep: temporaries stay small and cache-friendly (and
#: below glibc's mmap threshold, so a sweep does not fault in fresh pages)
CHUNK_ELEMENTS = 1 << 20


class Sweeper:
    """Chunked sweeps over successor weights ``w [S, K]`` and indices ``succ [S, K]``.

    ``backup(v, r)`` returns r + gamma * sum_k w[s, k] v[succ[s, k]] (policy evaluation);
    ``push(d, p0)`` returns p0 + gamma * (scatter of d[s] w[s, k] onto succ[s, k])
    (occupancy). Both write into preallocated buffers, alternating two of them; on large
    problems ``backup`` is one compiled loop instead (:mod:`neural_samm.samdp.fused`).
    """

    def __init__(self, w: Tensor, succ: Tensor, gamma: float):
        S, K = w.shape
        self.w, self.succ, self.gamma = w, succ, gamma
        self.fused = fused.fused_enabled(S, w.device)
        step = max(1, CHUNK_ELEMENTS // max(K, 1))
        self.chunks = [(lo, min(S, lo + step)) for lo in range(0, S, step)]
        self._bufs = [torch.empty(S, dtype=w.dtype, device=w.device) for _ in range(2)]
        self._flip = 0

    def _out(self) -> Tensor:
        self._flip ^= 1
        return self._bufs[self._flip]

    def backup(self, v: Tensor, r: Tensor) -> Tensor:
        if self.fused:
            return fused.backup(self.w, self.succ, v, r, self.gamma)
        out = self._out()
        for lo, hi in self.chunks:
            out[lo:hi] = (self.w[lo:hi] * v[self.succ[lo:hi]]).sum(1)
        return out.mul_(self.gamma).add_(r)

    def push(self, d: Tensor, p0: Tensor) -> Tensor:
        out = self._out().zero_()
        for lo, hi in self.chunks:
            out.index_add_(0, self.succ[lo:hi].reshape(-1),
                           (self.w[lo:hi] * d[lo:hi].unsqueeze(1)).reshape(-1))
        return out.mul_(self.gamma).add_(p0)


#: keyword arguments of ``scipy.sparse.linalg.splu`` for I - gamma P (:class:`SparseSolve`):
#: symmetric minimum-degree ordering, no pivoting off the diagonal, panels of two columns
#: (SuperLU's default is 10; chosen on tune matrices, the factorisation of the best response
#: on 24 x 24 and 32 x 32 tune layouts, a 316 x 316 grid and 3000 states with 4 random
#: successors: 2 was faster than the default on all four, by 6-27%; 1 was faster on the
#: grids up to 32 x 32 but 32% slower on the random MDP)
SPLU_OPTIONS = {"permc_spec": "MMD_AT_PLUS_A", "diag_pivot_thresh": 0.0, "panel_size": 2,
                "options": {"SymmetricMode": True}}
#: the same for a matrix already in its fill-reducing order (:attr:`SparsePattern.order`)
SPLU_ORDERED_OPTIONS = {**SPLU_OPTIONS, "permc_spec": "NATURAL"}


class SparsePattern:
    """Where the entries of I - gamma P go in a CSC matrix, for successor indices
    ``succ [S, K]`` (P[s, succ[s, k]] += w[s, k]; duplicate successors and the diagonal
    summed): computed once per successor table, so that a solver factorising I - gamma P_pi
    for many policies (the best response's line search, policy iteration) only fills in
    the values (:meth:`system`), which is about half the cost of building the matrix anew
    through scipy's COO/CSR conversions on a 32 x 32 grid.

    With ``ordered=True`` the pattern also fixes the factorisation's fill-reducing order
    once: :attr:`order` is the minimum-degree order SuperLU computes for it
    (:data:`SPLU_OPTIONS`; it depends on the structure only, which every policy shares) and
    :meth:`system` returns the matrix with rows and columns in that order, factorised
    without reordering (:data:`SPLU_ORDERED_OPTIONS`). SuperLU otherwise recomputes the
    same order at every factorisation, about half of its cost on a 32 x 32 grid (5.2 ->
    2.5 ms a factorisation, the same fill; solves agree to 4e-16 relative, not bit for
    bit). For solvers that factorise one structure many times; a single solve pays one
    factorisation more for it.
    """

    def __init__(self, succ: Tensor, *, ordered: bool = False):
        S, K = succ.shape
        diag = np.arange(S, dtype=np.int64)
        rows = np.concatenate([np.repeat(diag, K), diag])
        cols = np.concatenate([succ.cpu().numpy().reshape(-1).astype(np.int64), diag])
        self._ones = np.ones(S)
        self.shape = (S, K)
        self.order: np.ndarray | None = None
        #: entries of the LU factors (L and U) per state, from the probe (``ordered`` only)
        self.fill: float | None = None
        self._layout(rows, cols)
        if ordered:
            # any values on the structure do (a discount of 0.5 / K keeps the diagonal nonzero)
            probe = self.system(torch.ones(S, K, dtype=torch.float64), 0.5 / K)
            lu = scipy.sparse.linalg.splu(probe, **SPLU_OPTIONS)
            order = np.argsort(lu.perm_c)
            self.fill = (lu.L.nnz + lu.U.nnz) / S
            position = np.argsort(order)  # state i sits at row and column position[i]
            self._layout(position[rows], position[cols])
            self.order = order

    def _layout(self, rows: np.ndarray, cols: np.ndarray) -> None:
        S = self.shape[0]
        keys, self._where = np.unique(cols * S + rows, return_inverse=True)  # column-major
        self._indices = (keys % S).astype(np.int32)
        self._indptr = np.searchsorted(keys // S, np.arange(S + 1)).astype(np.int32)

    def system(self, w: Tensor, gamma: float) -> scipy.sparse.csc_matrix:
        """I - gamma P for successor weights ``w [S, K]``, in CSC form (rows and columns in
        :attr:`order` when there is one)."""
        if tuple(w.shape) != self.shape:
            raise ValueError(f"weights must be {list(self.shape)}, got {list(w.shape)}")
        values = np.concatenate([-gamma * w.detach().cpu().numpy().reshape(-1), self._ones])
        data = np.bincount(self._where, weights=values, minlength=self._indices.size)
        S = self.shape[0]
        return scipy.sparse.csc_matrix((data, self._indices, self._indptr), shape=(S, S))


class SparseSolve:
    """(I - gamma P) factorised once by sparse LU, for successor weights ``w [S, K]`` and
    indices ``succ [S, K]`` (P[s, succ[s, k]] += w[s, k]; as :class:`Sweeper`).

    ``values(r)`` solves (I - gamma P) V = r (Eq. 4 for P = P_{pi o nu}, r = R_eff);
    ``occupancy(p0)`` solves (I - gamma P)^T d = p0, the discounted occupancy; both reuse
    the one factorisation (SuperLU, ``scipy.sparse.linalg.splu``). For gamma < 1 the matrix
    is strictly diagonally dominant by rows, so Gaussian elimination needs no pivoting (its
    growth factor is at most 2, Higham, *Accuracy and Stability of Numerical Algorithms*,
    Thm. 9.9): the factorisation keeps the diagonal (:data:`SPLU_OPTIONS`) and orders by
    minimum degree on P + P^T, which filled 27-46% less than SuperLU's default (COLAMD) and
    factorised 22-37% faster on a 316 x 316 grid and a random MDP (computed once per
    structure with an ordered ``pattern``, :class:`SparsePattern`). Its cost depends on the
    fill of the transition graph: a grid's stays near-linear (10^5 states: 5.6 x 10^6 factor
    entries); dynamics that jump to random states fill in nearly densely (3000 states with 4
    random successors each: 1.6 x 10^6 entries, 0.8 s, where BiCGSTAB took 7 ms). Runs on
    the CPU; results come back as float64 tensors on ``w``'s device.
    """

    def __init__(self, w: Tensor, succ: Tensor, gamma: float, *,
                 pattern: SparsePattern | None = None):
        self.device = w.device
        pattern = pattern if pattern is not None else SparsePattern(succ)
        self.order = pattern.order
        self.lu = scipy.sparse.linalg.splu(
            pattern.system(w, gamma),
            **(SPLU_OPTIONS if self.order is None else SPLU_ORDERED_OPTIONS))

    def _solve(self, b: Tensor, trans: str) -> Tensor:
        b = b.detach().cpu().numpy().astype(np.float64)
        if self.order is None:
            x = self.lu.solve(b, trans=trans)
        else:  # the system was permuted symmetrically: solve in its order, then undo it
            x = np.empty_like(b)
            x[self.order] = self.lu.solve(b[self.order], trans=trans)
        return torch.from_numpy(x).to(self.device)

    def values(self, r: Tensor) -> Tensor:
        """``[S]`` V with V = r + gamma P V."""
        return self._solve(r, "N")

    def occupancy(self, p0: Tensor) -> Tensor:
        """``[S]`` d with d = p0 + gamma P^T d."""
        return self._solve(p0, "T")


def sparse_solve(samdp: TabularSAMDP, policy_eff: Tensor) -> SparseSolve:
    """:class:`SparseSolve` of (I - gamma P_pi) for a true-state policy ``[S, A]`` (for an
    observation policy under nu, its effective policy pi o nu, Eq. 4-5); rows of terminal
    states are those of the identity."""
    return SparseSolve(*_flat_dynamics(samdp, policy_eff), samdp.gamma)


def _tolerance_reached(delta: float, gamma: float, tol: float) -> bool:
    # ||V_n - V*|| <= gamma / (1 - gamma) * ||V_n - V_{n-1}|| for a gamma-contraction
    return delta * gamma <= tol * (1.0 - gamma) or gamma == 0.0


@small_problem_single_threaded
def policy_evaluation(samdp: TabularSAMDP, policy: Tensor, reward: Tensor,
                      adversary_kernel=None, *, reward_on: str = "true_state", tol: float = 1e-10,
                      max_iter: int = 100_000) -> PolicyValues:
    """V and Q of an observation policy under a fixed adversary (Eq. 4-5), iteratively.

    Repeats V <- R_eff + gamma * sum_a (pi o nu)(a|s) sum_m p[s,a,m] V[next[s,a,m]] until the
    sup-norm error bound falls below ``tol``. Cost per backup ``O(S * A * M)``. At a
    discount of :data:`HIGH_GAMMA` or more it is a direct solve instead (module docs):
    :func:`policy_evaluation_dense` on up to :data:`HIGH_GAMMA_DENSE_MAX_STATES` states,
    :func:`policy_evaluation_sparse` on more (``tol`` and ``max_iter`` then do not apply).

    Args:
        samdp: the problem.
        policy: ``[S, A]`` observation policy.
        reward: ``[S]`` state reward.
        adversary_kernel: ``None`` (no attack), a :class:`PerturbationKernel`, or ``[S, S]``.
        reward_on: ``"true_state"`` or ``"believed"``.
        tol: sup-norm accuracy of V.
        max_iter: backups before giving up (raises ``RuntimeError``).

    Returns:
        :class:`PolicyValues`.
    """
    if use_dense(samdp):
        return policy_evaluation_dense(samdp, policy, reward, adversary_kernel,
                                       reward_on=reward_on)
    if use_sparse(samdp):
        return policy_evaluation_sparse(samdp, policy, reward, adversary_kernel,
                                        reward_on=reward_on)
    kernel = samdp.as_kernel(adversary_kernel)
    policy = _check_policy(samdp, policy)
    r = effective_reward(samdp, reward, kernel, reward_on)
    gamma = samdp.gamma
    sweeper = Sweeper(*_flat_dynamics(samdp, kernel.believe(policy)), gamma)
    v = r
    for it in range(1, max_iter + 1):
        v_new = sweeper.backup(v, r)
        delta = float((v_new - v).abs().max())
        v = v_new
        if _tolerance_reached(delta, gamma, tol):
            break
    else:
        raise RuntimeError(f"policy_evaluation did not reach tol={tol} in {max_iter} backups")
    v = v.clone()
    q = r.unsqueeze(1) + gamma * expected_next_value(samdp, v)
    return PolicyValues(v=v, q=q, value=float(samdp.initial @ v), iterations=it)


def policy_evaluation_dense(samdp: TabularSAMDP, policy: Tensor, reward: Tensor,
                            adversary_kernel=None, *, reward_on: str = "true_state"
                            ) -> PolicyValues:
    """Direct solve V = (I - gamma P_{pi o nu})^{-1} R_eff (Eq. 4); small S, test oracle."""
    kernel = samdp.as_kernel(adversary_kernel)
    policy = _check_policy(samdp, policy)
    r = effective_reward(samdp, reward, kernel, reward_on)
    P = samdp.dense_transitions() * (~samdp.terminal).view(-1, 1, 1)
    P_pi = action_average(kernel.believe(policy), P)
    S = samdp.num_states
    eye = torch.eye(S, dtype=torch.float64, device=samdp.device)
    v = torch.linalg.solve(eye - samdp.gamma * P_pi, r)
    q = r.unsqueeze(1) + samdp.gamma * torch.einsum("sat,t->sa", P, v)
    return PolicyValues(v=v, q=q, value=float(samdp.initial @ v))


def policy_evaluation_sparse(samdp: TabularSAMDP, policy: Tensor, reward: Tensor,
                             adversary_kernel=None, *, reward_on: str = "true_state"
                             ) -> PolicyValues:
    """Direct solve V = (I - gamma P_{pi o nu})^{-1} R_eff (Eq. 4) by sparse LU
    (:class:`SparseSolve`), and Q from V (Eq. 5); the high-discount path for large S."""
    kernel = samdp.as_kernel(adversary_kernel)
    policy = _check_policy(samdp, policy)
    r = effective_reward(samdp, reward, kernel, reward_on)
    v = sparse_solve(samdp, kernel.believe(policy)).values(r)
    q = r.unsqueeze(1) + samdp.gamma * expected_next_value(samdp, v)
    return PolicyValues(v=v, q=q, value=float(samdp.initial @ v))


@small_problem_single_threaded
def occupancy(samdp: TabularSAMDP, policy: Tensor, adversary_kernel=None, *,
              tol: float = 1e-10, max_iter: int = 100_000) -> Tensor:
    """``[S]`` discounted occupancy d = sum_t gamma^t Pr(s_t = s) from P0 under pi o nu.

    Iterates d <- P0 + gamma * P_{pi o nu}^T d with a scatter-add (no dense matrix).
    Without terminal states, ``d.sum() == 1 / (1 - gamma)``. At a discount of
    :data:`HIGH_GAMMA` or more it is a direct solve (:func:`occupancy_dense` up to
    :data:`HIGH_GAMMA_DENSE_MAX_STATES` states, :func:`occupancy_sparse` beyond; module docs).
    """
    if use_dense(samdp):
        return occupancy_dense(samdp, policy, adversary_kernel)
    if use_sparse(samdp):
        return occupancy_sparse(samdp, policy, adversary_kernel)
    kernel = samdp.as_kernel(adversary_kernel)
    policy = _check_policy(samdp, policy)
    gamma = samdp.gamma
    sweeper = Sweeper(*_flat_dynamics(samdp, kernel.believe(policy)), gamma)
    p0 = samdp.initial
    d = p0
    for _ in range(max_iter):
        d_new = sweeper.push(d, p0)
        delta = float((d_new - d).abs().sum())
        d = d_new
        if _tolerance_reached(delta, gamma, tol):
            return d.clone()
    raise RuntimeError(f"occupancy did not reach tol={tol} in {max_iter} iterations")


def occupancy_dense(samdp: TabularSAMDP, policy: Tensor, adversary_kernel=None) -> Tensor:
    """Direct solve (I - gamma P_{pi o nu}^T) d = P0; small S, test oracle."""
    kernel = samdp.as_kernel(adversary_kernel)
    policy = _check_policy(samdp, policy)
    P = samdp.dense_transitions() * (~samdp.terminal).view(-1, 1, 1)
    P_pi = action_average(kernel.believe(policy), P)
    eye = torch.eye(samdp.num_states, dtype=torch.float64, device=samdp.device)
    return torch.linalg.solve(eye - samdp.gamma * P_pi.T, samdp.initial)


def occupancy_sparse(samdp: TabularSAMDP, policy: Tensor, adversary_kernel=None) -> Tensor:
    """Direct solve (I - gamma P_{pi o nu})^T d = P0 by sparse LU (:class:`SparseSolve`); the
    high-discount path for large S."""
    kernel = samdp.as_kernel(adversary_kernel)
    policy = _check_policy(samdp, policy)
    return sparse_solve(samdp, kernel.believe(policy)).occupancy(samdp.initial)


@small_problem_single_threaded
def feature_expectations(samdp: TabularSAMDP, policy: Tensor, features: Tensor,
                         adversary_kernel=None, *, tol: float = 1e-10,
                         dense: bool | None = None) -> FeatureExpectations:
    """Actual (Eq. 10) and believed (Eq. 11) perturbed feature expectations, exactly.

    mu = sum_s d(s) phi(s) and mu~ = sum_s d(s) sum_o nu(o | s) phi(o), with d the discounted
    occupancy of pi o nu from P0.

    Args:
        samdp: the problem.
        policy: ``[S, A]`` observation policy.
        features: ``[S, k]`` phi of every state (the observation of state s is phi[s]).
        adversary_kernel: the adversary nu (``None`` for no attack).
        dense: dense direct solve (True) or not (False); default: dense up to
            ``DENSE_MAX_STATES`` states. Not dense: a sparse LU solve
            (:func:`occupancy_sparse`) at the sizes of :func:`factorised`, above them
            :func:`occupancy` (iteration, or at a discount of :data:`HIGH_GAMMA` or more a
            direct solve).
    """
    kernel = samdp.as_kernel(adversary_kernel)
    features = check_features(samdp, features)
    if dense is None:
        dense = samdp.num_states <= DENSE_MAX_STATES
    if dense:
        d = occupancy_dense(samdp, policy, kernel)
    elif factorised(samdp):
        d = occupancy_sparse(samdp, policy, kernel)
    else:
        d = occupancy(samdp, policy, kernel, tol=tol)
    return FeatureExpectations(actual=d @ features, believed=d @ kernel.believe(features),
                               occupancy=d)
