"""The tabular state-adversarial MDP (SA-MDP) of the paper, Section 4.

A :class:`TabularSAMDP` is an MDP (S, A, P, P0, gamma) with a perturbation set B(s) for each
state. Transitions are padded index tables rather than a dense ``[S, A, S]`` tensor:
``next_state[s, a, m]`` is the m-th possible successor of (s, a) and ``prob[s, a, m]`` its
probability (padding has probability 0). Perturbation sets are ``perturb_set[s, j]`` with a
boolean ``perturb_mask[s, j]``. Every operator is a gather/scatter over these tables, so one
Bellman backup costs ``O(S * A * M)`` and a 1000 x 1000 grid fits in memory.

Rewards are state rewards ``R [S]`` (R = w . phi), received in the state the agent is in
(or, with ``reward_on="believed"``, in the state it is shown; see :mod:`.operators`).
A state flagged ``terminal`` ends the episode after its reward is received.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse
import torch
from torch import Tensor

from .kernel import PROB_ATOL, RENORMALISE_ABOVE, PerturbationKernel

__all__ = ["TabularSAMDP"]



def _as_float64(x, name: str) -> Tensor:
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(x)
    if not isinstance(x, Tensor):
        try:
            x = torch.as_tensor(x)
        except (TypeError, ValueError, RuntimeError) as e:
            raise TypeError(f"{name} must be a torch tensor or numpy array: {e}") from e
    return x.to(torch.float64)


def _state(x, s: int) -> int:
    """A state index of ``perturb_sets[s]``: an integer (a float such as 0.7 is refused,
    not truncated)."""
    if isinstance(x, Tensor) and x.numel() == 1 and not x.is_floating_point() \
            and x.dtype != torch.bool:
        return int(x)
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)):
        raise ValueError(f"perturb_sets[{s}] holds {x!r}; states are integer indices")
    return int(x)


@dataclass(frozen=True, eq=False)
class TabularSAMDP:
    """A finite SA-MDP with padded transition and perturbation tables.

    Args:
        next_state: ``[S, A, M]`` long, successor states.
        prob: ``[S, A, M]`` float64, their probabilities (each ``[s, a]`` row sums to 1).
        initial: ``[S]`` float64, the initial-state distribution P0.
        gamma: discount factor in [0, 1).
        perturb_set: ``[S, J]`` long, the states the adversary may show at s (B(s)).
        perturb_mask: ``[S, J]`` bool, which entries of ``perturb_set`` are real.
        terminal: ``[S]`` bool, states that end the episode (default: none).

    Raises:
        ValueError: naming the field that is wrong (shapes, index range, probabilities,
            gamma, empty perturbation sets).

    Examples:
        >>> import torch
        >>> P = torch.tensor([[[0., 1.], [1., 0.]], [[0., 1.], [0., 1.]]])  # [S=2, A=2, S=2]
        >>> m = TabularSAMDP.from_dense(P, torch.tensor([1., 0.]), 0.9, [[0, 1], [1]])
        >>> m.num_states, m.num_actions, m.perturb_set.shape
        (2, 2, torch.Size([2, 2]))
    """

    next_state: Tensor
    prob: Tensor
    initial: Tensor
    gamma: float
    perturb_set: Tensor
    perturb_mask: Tensor
    terminal: Tensor = field(default=None)  # type: ignore[assignment]
    _successors: tuple[Tensor, Tensor] | None = field(default=None, init=False, repr=False)
    _successor_matrix: scipy.sparse.csr_matrix | None = field(default=None, init=False,
                                                              repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "prob", _as_float64(self.prob, "prob"))
        object.__setattr__(self, "initial", _as_float64(self.initial, "initial"))
        if self.initial.dim() != 1:
            raise ValueError(f"initial must be a [S] distribution, got shape "
                             f"{tuple(self.initial.shape)}")
        if self.terminal is None:
            object.__setattr__(self, "terminal",
                               torch.zeros(self.initial.shape[0], dtype=torch.bool,
                                           device=self.initial.device))
        self._validate()

    def _validate(self) -> None:
        ns, p = self.next_state, self.prob
        if ns.dim() != 3:
            raise ValueError(f"next_state must be [S, A, M], got shape {tuple(ns.shape)}")
        if ns.dtype != torch.long:
            raise ValueError(f"next_state must be long (int64), got {ns.dtype}")
        if p.shape != ns.shape:
            raise ValueError(
                f"prob must have the shape of next_state {tuple(ns.shape)}, got {tuple(p.shape)}"
            )
        S, A, _ = ns.shape
        if S == 0 or A == 0:
            raise ValueError(f"need at least one state and one action, got S={S}, A={A}")
        if ns.min() < 0 or ns.max() >= S:
            raise ValueError(f"next_state has indices outside [0, {S}): "
                             f"min {int(ns.min())}, max {int(ns.max())}")
        if not torch.isfinite(p).all() or (p < 0).any():
            raise ValueError("prob must be finite and non-negative")
        sums = p.sum(-1)
        bad = (sums - 1).abs() > PROB_ATOL
        if bad.any():
            s, a = (int(i) for i in bad.nonzero()[0])
            raise ValueError(
                f"prob[{s}, {a}] sums to {float(sums[s, a]):.10g}; transition probabilities "
                "of every (state, action) must sum to 1"
            )
        # rows built in float32: make them exact (float64-built ones are left bit-identical)
        if (sums - 1).abs().max() > RENORMALISE_ABOVE:
            object.__setattr__(self, "prob", p / sums.unsqueeze(-1))
        if self.initial.shape != (S,):
            raise ValueError(f"initial must be [S]=[{S}], got {tuple(self.initial.shape)}")
        if not bool(torch.isfinite(self.initial).all()):
            raise ValueError("initial has non-finite entries (NaN or inf)")
        if (self.initial < 0).any() or abs(float(self.initial.sum()) - 1) > PROB_ATOL:
            raise ValueError(
                f"initial must be a probability distribution (non-negative, sum 1); "
                f"it sums to {float(self.initial.sum()):.10g}"
            )
        if abs(float(self.initial.sum()) - 1) > RENORMALISE_ABOVE:
            object.__setattr__(self, "initial", self.initial / self.initial.sum())
        try:
            gamma = float(self.gamma)
        except (TypeError, ValueError, RuntimeError):
            gamma = float("nan")
        if isinstance(self.gamma, (bool, str, bytes)) or not 0.0 <= gamma < 1.0:
            raise ValueError(f"gamma must be a number in [0, 1), got {self.gamma!r}")
        object.__setattr__(self, "gamma", gamma)
        ps, pm = self.perturb_set, self.perturb_mask
        if ps.dim() != 2 or ps.shape[0] != S or ps.dtype != torch.long:
            raise ValueError(f"perturb_set must be long [S={S}, J], got {tuple(ps.shape)} "
                             f"of {ps.dtype}")
        if pm.shape != ps.shape or pm.dtype != torch.bool:
            raise ValueError(f"perturb_mask must be bool with shape {tuple(ps.shape)}, "
                             f"got {tuple(pm.shape)} of {pm.dtype}")
        if ps.min() < 0 or ps.max() >= S:
            raise ValueError(f"perturb_set has states outside [0, {S})")
        empty = ~pm.any(1)
        if empty.any():
            raise ValueError(f"perturbation set B(s) is empty for state {int(empty.nonzero()[0])};"
                             " every B(s) needs at least one state")
        if self.terminal.shape != (S,) or self.terminal.dtype != torch.bool:
            raise ValueError(f"terminal must be bool [S]=[{S}], got {tuple(self.terminal.shape)}")

    # ---------------------------------------------------------------- construction
    @staticmethod
    def from_dense(P, initial, gamma: float, perturb_sets: Sequence[Sequence[int]] | None = None,
                   *, terminal=None) -> TabularSAMDP:
        """Build from a dense transition tensor (small problems).

        Args:
            P: ``[S, A, S]`` transition probabilities P(s' | s, a), torch or numpy.
            initial: ``[S]`` initial distribution.
            gamma: discount factor in [0, 1).
            perturb_sets: B(s) as a list of state lists (default: B(s) = {s}).
            terminal: optional ``[S]`` bool.
        """
        P = _as_float64(P, "P")
        if P.dim() != 3 or P.shape[0] != P.shape[2]:
            raise ValueError(f"P must be [S, A, S], got shape {tuple(P.shape)}")
        S = P.shape[0]
        M = max(int((P > 0).sum(-1).max()), 1)
        prob, next_state = P.topk(M, dim=-1)
        if perturb_sets is None:
            perturb_sets = [[s] for s in range(S)]
        if len(perturb_sets) != S:
            raise ValueError(f"perturb_sets must list B(s) for all {S} states, "
                             f"got {len(perturb_sets)}")
        J = max((len(b) for b in perturb_sets), default=1) or 1
        ps = torch.zeros(S, J, dtype=torch.long)
        pm = torch.zeros(S, J, dtype=torch.bool)
        for s, b in enumerate(perturb_sets):
            b = [_state(x, s) for x in b]
            if len(set(b)) != len(b):
                raise ValueError(f"perturb_sets[{s}] lists a state twice: {b}")
            ps[s, : len(b)] = torch.tensor(b, dtype=torch.long)
            pm[s, : len(b)] = True
            if b:
                ps[s, len(b):] = b[0]
        term = None if terminal is None else torch.as_tensor(terminal, dtype=torch.bool)
        return TabularSAMDP(next_state.contiguous(), prob.contiguous(), initial, gamma,
                            ps, pm, term)

    # ---------------------------------------------------------------- views
    @property
    def num_states(self) -> int:
        return self.next_state.shape[0]

    @property
    def num_actions(self) -> int:
        return self.next_state.shape[1]

    @property
    def device(self) -> torch.device:
        return self.next_state.device

    def successors(self) -> tuple[Tensor, Tensor]:
        """The transition table with each state's successors listed once (cached).

        Returns ``(succ [S, K], P [S, A, K])``: ``succ[s, k]`` are the distinct successors of
        s over all actions and outcomes (padded by repeating one) and ``P[s, a, k]`` the
        probability of reaching ``succ[s, k]`` from (s, a), zero from terminal states. A
        slippery grid has K = 4 successors where the padded table has A * M = 16 entries,
        so a backup gathers 4x fewer values.
        """
        if self._successors is None:
            S, A, M = self.next_state.shape
            flat = self.next_state.reshape(S, A * M)
            srt, order = flat.sort(1)
            new = torch.ones_like(srt, dtype=torch.bool)
            new[:, 1:] = srt[:, 1:] != srt[:, :-1]
            rank_sorted = new.long().cumsum(1) - 1  # [S, A*M] rank of each sorted entry
            K = int(rank_sorted[:, -1].max()) + 1
            rank = torch.empty_like(rank_sorted).scatter_(1, order, rank_sorted)
            succ = srt[:, :1].expand(S, K).clone()
            succ.scatter_(1, rank_sorted, srt)
            live = (~self.terminal).to(self.prob).view(S, 1, 1)
            P = torch.zeros(S, A, K, dtype=self.prob.dtype, device=self.device)
            P.scatter_add_(2, rank.view(S, A, M), self.prob * live)
            object.__setattr__(self, "_successors", (succ, P))
        return self._successors

    def successor_matrix(self) -> scipy.sparse.csr_matrix:
        """:meth:`successors` as one sparse matrix ``[S * A, S]`` on the CPU (cached): row
        ``s * A + a`` holds P(. | s, a), zero from terminal states, its entries in the order
        of ``succ[s]``. A product with it is the backup's sum_s' P(s' | s, a) V(s') for every
        (s, a) at once (:func:`~neural_samm.samdp.operators.expected_next_value`)."""
        if self._successor_matrix is None:
            succ, P = (t.cpu() for t in self.successors())
            S, A, K = P.shape
            cols = succ.unsqueeze(1).expand(S, A, K).reshape(-1).numpy().astype(np.int32)
            indptr = np.arange(0, S * A * K + 1, K, dtype=np.int32)
            matrix = scipy.sparse.csr_matrix((P.reshape(-1).numpy(), cols, indptr),
                                             shape=(S * A, S))
            object.__setattr__(self, "_successor_matrix", matrix)
        return self._successor_matrix

    def dense_transitions(self) -> Tensor:
        """``[S, A, S]`` dense P(s' | s, a) (small S only; used by test oracles)."""
        S, A, _ = self.next_state.shape
        out = torch.zeros(S, A, S, dtype=torch.float64, device=self.device)
        return out.scatter_add_(2, self.next_state, self.prob)

    def perturbation_sets(self) -> list[list[int]]:
        """B(s) as Python lists (small S only)."""
        return [row[mask].tolist() for row, mask in zip(self.perturb_set, self.perturb_mask,
                                                        strict=True)]

    def to(self, device: torch.device | str) -> TabularSAMDP:
        """This SA-MDP on ``device`` (``self`` when it is there already). The tables are
        copied as they are, so they are not validated again (checking them would read
        them back from the device), and the successor cache moves with them."""
        device = torch.device(device)
        if device == self.device:
            return self
        moved = copy.copy(self)
        for name in ("next_state", "prob", "initial", "perturb_set", "perturb_mask",
                     "terminal"):
            object.__setattr__(moved, name, getattr(self, name).to(device))
        cache = self._successors
        object.__setattr__(moved, "_successors",
                           None if cache is None else tuple(t.to(device) for t in cache))
        return moved

    # ---------------------------------------------------------------- kernels
    def as_kernel(self, adversary_kernel, *, check: bool = True) -> PerturbationKernel:
        """Normalise an adversary kernel argument to a :class:`PerturbationKernel`.

        Accepts ``None`` (no adversary: the identity), a :class:`PerturbationKernel`, or a
        dense ``[S, S]`` tensor/array nu(s_hat | s). With ``check``, a kernel that puts mass
        outside B(s) is refused (the identity of "no adversary" is always allowed).
        """
        if adversary_kernel is None:
            return PerturbationKernel.identity(self.num_states, device=self.device)
        if isinstance(adversary_kernel, PerturbationKernel):
            kernel = adversary_kernel
        else:
            dense = _as_float64(adversary_kernel, "adversary_kernel")
            if dense.shape != (self.num_states, self.num_states):
                raise ValueError(f"adversary_kernel must be [S, S]=[{self.num_states}, "
                                 f"{self.num_states}], got {tuple(dense.shape)}")
            kernel = PerturbationKernel.from_dense(dense)
        if kernel.num_states != self.num_states:
            raise ValueError(f"adversary_kernel covers {kernel.num_states} states, "
                             f"the SA-MDP has {self.num_states}")
        if check:
            self.check_kernel(kernel)
        return kernel.to(self.device)

    def check_kernel(self, kernel: PerturbationKernel) -> None:
        """Raise ``ValueError`` if a kernel puts mass outside some B(s)."""
        ok = kernel.supported_on(self.perturb_set, self.perturb_mask)
        states = torch.arange(self.num_states, device=kernel.index.device)
        identity = kernel.shown_state() == states
        identity &= kernel.weight.max(1).values > 1 - 1e-12
        if bool(identity.all()):
            return
        if not bool(ok.all()):
            s = int((~ok).nonzero()[0])
            raise ValueError(f"adversary kernel puts mass outside B({s}) = "
                             f"{self.perturb_set[s][self.perturb_mask[s]].tolist()}")

    def perturb_values(self, values: Tensor, *, invalid: float) -> Tensor:
        """``[S, J, ...]``: ``values[perturb_set]`` with padding entries set to ``invalid``."""
        out = values[self.perturb_set]
        mask = self.perturb_mask.reshape(*self.perturb_mask.shape, *([1] * (values.dim() - 1)))
        return out.masked_fill(~mask, invalid)
