"""Observation attacks on grid environments: the adversaries' discrete environment face.

The adversary classes (:mod:`.simple`, :mod:`.critic`, :mod:`.optimal`) give kernels
nu(s_hat | s) on an SA-MDP and, through :meth:`Adversary.env_attack`, the strategies here,
which perturb the observations an agent receives while it acts in an environment, so any
learner (tabular, DQN, a policy network) can be trained or evaluated under attack. The
world moves on the true state; only the observation changes.

Strategies on a grid world's perturbation sets B(s) (the paper's set-up, Appendix B.2),
reading the true state index ``s`` and showing ``grid.observe(nu(s), obs_mode)``:

- :class:`KernelAttack`: samples a tabular kernel nu(. | s) (a deterministic one is looked
  up): the grid face of every kind whose kernel does not depend on the agent (the paper's
  Uniform and RS adversaries, items 1-2), and of the optimal adversary nu*(pi) of
  Theorem 1 against a fixed policy; :class:`UniformSetAttack` is it on the uniform kernel;
- :class:`CriticAttack`: argmin_{s_hat in B(s)} max_a Q(obs(s_hat), a), the paper's critic
  adversary (item 3) read from the agent's live Q-network (or, in mode ``"q"``,
  Q(obs(s), greedy(obs(s_hat)))).

Continuous observations (an L-inf ball) are in :mod:`.ball_attacks`; the TorchRL transform
that applies any strategy is :class:`~neural_samm.adversaries.transform.ObservationAttack`
and the gymnasium wrapper
:class:`~neural_samm.adversaries.gym_wrappers.ObservationAttackWrapper`. Every grid attack
checks that the state it shows lies in B(s) and raises :class:`RuntimeError` otherwise
(not an ``assert``, so it survives ``python -O``).

Examples:
    >>> import torch
    >>> from neural_samm.samdp import paper_grid
    >>> attack = UniformSetAttack(paper_grid(), "coords", seed=0)
    >>> out = attack.perturb(paper_grid().observe(torch.tensor([0, 12]), "coords"),
    ...                      torch.tensor([0, 12]))
    >>> out.observation.shape, out.shown_state.shape
    (torch.Size([2, 2]), torch.Size([2]))
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch
from torch import Tensor, nn

from ..devices import module_device
from ..rng import resolve
from ..samdp import OBSERVATION_MODES, GridWorld, PerturbationKernel
from ._select import first_best
from ._snapshot import ParameterSnapshot

__all__ = [
    "CRITIC_TIE_TOL",
    "CriticAttack",
    "EnvAttack",
    "GridAttack",
    "KernelAttack",
    "NoAttack",
    "Perturbation",
    "UniformSetAttack",
    "attack_generator",
    "check_q_network",
]

#: relative tie tolerance of the critic's argmin (float32 Q-networks): ties go to B(s)[0] = s
CRITIC_TIE_TOL = 1e-6
#: grid attacks read observations from a table of every state's observation when it holds
#: at most this many entries (4 MiB of float32); above it (one-hot or image observations of
#: large grids) they call ``grid.observe``
OBS_TABLE_MAX = 2**20


class Perturbation(NamedTuple):
    """What an attack returns.

    Attributes:
        observation: the perturbed observation, same shape and dtype as the clean one.
        shown_state: ``[*B]`` long, the state nu(s) shown (grid attacks), else ``None``.
    """

    observation: Tensor
    shown_state: Tensor | None


def attack_generator(seed: int | None, generator: torch.Generator | None = None
                     ) -> torch.Generator:
    """An attack's CPU generator: ``generator`` itself when given, else one seeded with
    ``seed``; without either, its seed is drawn from torch's global RNG (so
    ``torch.manual_seed`` makes the attack reproducible too)."""
    if generator is not None:
        return resolve(None, generator)
    if seed is None:
        seed = int(torch.randint(2**62, (), dtype=torch.long))
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed must be an int or None, got {seed!r}")
    return torch.Generator().manual_seed(seed)


class EnvAttack:
    """Base class of the environment attack strategies.

    Subclasses implement :meth:`perturb`. ``needs_state`` says whether the attack reads the
    true state index (the grid attacks); ``is_grid`` whether it reports ``shown_state``.
    """

    needs_state: bool = False
    is_grid: bool = False
    name: str = "attack"

    def perturb(self, observation: Tensor, state: Tensor | None = None) -> Perturbation:
        """Perturb a batch of observations.

        Args:
            observation: ``[*B, *obs]`` clean observations.
            state: ``[*B]`` long true state indices (grid attacks), else ignored.

        Returns:
            :class:`Perturbation` with the perturbed observation ``[*B, *obs]``.
        """
        raise NotImplementedError

    def __call__(self, observation: Tensor, state: Tensor | None = None) -> Perturbation:
        return self.perturb(observation, state)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class NoAttack(EnvAttack):
    """No perturbation (the clean environment); for grids it still reports shown = s."""

    name = "none"

    def perturb(self, observation, state=None) -> Perturbation:
        shown = None if state is None else torch.as_tensor(state, dtype=torch.long)
        return Perturbation(observation, shown)


# ------------------------------------------------------------------ discrete sets (grids)
class GridAttack(EnvAttack):
    """Base of the attacks on a grid world's discrete perturbation sets B(s).

    Subclasses implement :meth:`shown_states` (``state [N] -> shown [N]``); this class
    turns shown states into observations with ``grid.observe(shown, obs_mode)`` and checks
    that every shown state is in B(s).

    Args:
        grid: the :class:`~neural_samm.samdp.GridWorld` (B(s) from ``grid.build()``).
        obs_mode: ``"index"``, ``"coords"``, ``"one_hot"`` or ``"image"``; must be the
            environment's observation mode.
        seed: seed of the attack's own ``torch.Generator`` (stochastic attacks).
        generator: that generator itself instead (shared and advanced; :mod:`neural_samm.rng`).
    """

    needs_state = True
    is_grid = True

    def __init__(self, grid: GridWorld, obs_mode: str, *, seed: int | None = None,
                 generator: torch.Generator | None = None):
        if not isinstance(grid, GridWorld):
            raise ValueError(f"grid must be a GridWorld, got {type(grid).__name__}")
        if obs_mode not in OBSERVATION_MODES:
            raise ValueError(f"obs_mode must be one of {', '.join(OBSERVATION_MODES)}; "
                             f"got {obs_mode!r}")
        self.grid = grid
        self.obs_mode = obs_mode
        samdp = grid.build()
        self.num_states = samdp.num_states
        self.perturb_set = samdp.perturb_set  # [S, J]
        self.perturb_mask = samdp.perturb_mask  # [S, J]
        self.generator = attack_generator(seed, generator)
        #: every state's observation (``None`` above ``OBS_TABLE_MAX`` entries): :meth:`observe`
        self.observation_table = grid.observation_table(obs_mode, limit=OBS_TABLE_MAX)
        self._cache: dict[tuple[str, torch.device], Tensor] = {}

    def _on(self, name: str, device: torch.device) -> Tensor:
        key = (name, device)
        if key not in self._cache:
            self._cache[key] = getattr(self, name).to(device)
        return self._cache[key]

    def shown_states(self, state: Tensor) -> Tensor:
        """``[N]`` long: the state shown at each true state of ``state [N]``."""
        raise NotImplementedError

    def observe(self, states: Tensor) -> Tensor:
        """``grid.observe(states, obs_mode)``, looked up in ``observation_table`` (copied
        once per device by :meth:`_on`) when there is one: the same values, since an
        observation depends only on its state, in one index operation instead of the few
        small ones of ``observe``, which an attack pays at every step."""
        if self.observation_table is None:
            return self.grid.observe(states, self.obs_mode)
        return self._on("observation_table", states.device)[states]

    def state_from_observation(self, observation: Tensor) -> Tensor:
        """``[*B]`` long: the true state behind clean observations (when no ``state`` is
        given): the index itself, ``row * cols + col``, the one-hot's or the agent
        channel's argmax."""
        grid = self.grid
        if self.obs_mode == "index":
            return observation.long()
        if self.obs_mode == "coords":
            rc = observation.round().long()
            return rc[..., 0] * grid.cols + rc[..., 1]
        if self.obs_mode == "one_hot":
            return observation.argmax(-1)
        return observation[..., 0, :, :].flatten(-2).argmax(-1)

    def perturb(self, observation: Tensor, state: Tensor | None = None) -> Perturbation:
        if state is None:
            state = self.state_from_observation(observation)
        state = torch.as_tensor(state, dtype=torch.long, device=observation.device)
        flat = state.reshape(-1)
        if flat.numel() and (flat.min() < 0 or flat.max() >= self.num_states):
            raise ValueError(f"{type(self).__name__}: state indices must be in "
                             f"[0, {self.num_states}); got {flat.min()}..{flat.max()}")
        shown = self.checked_shown_states(flat)
        obs_hat = self.observe(shown)
        if obs_hat.numel() != observation.numel():
            raise ValueError(
                f"{type(self).__name__}: observations of shape {tuple(observation.shape)} do "
                f"not match obs_mode={self.obs_mode!r} for states of shape "
                f"{tuple(state.shape)}; is the environment's obs_mode {self.obs_mode!r}?")
        obs_hat = obs_hat.reshape(observation.shape).to(observation.dtype)
        return Perturbation(obs_hat, shown.reshape(state.shape))

    def checked_shown_states(self, state: Tensor) -> Tensor:
        """:meth:`shown_states`, each checked to lie in B(s) (:meth:`check_in_set`);
        subclasses that look shown states up in a table checked when it was built skip the
        per-call check."""
        shown = self.shown_states(state)
        self.check_in_set(state, shown)
        return shown

    def check_in_set(self, state: Tensor, shown: Tensor) -> None:
        """Raise :class:`RuntimeError` unless ``shown[i]`` is in B(``state[i]``)."""
        ps = self._on("perturb_set", state.device)[state]
        pm = self._on("perturb_mask", state.device)[state]
        inside = ((ps == shown.unsqueeze(1)) & pm).any(1)
        if not bool(inside.all()):
            i = int((~inside).nonzero()[0, 0])
            raise RuntimeError(f"{type(self).__name__} showed state {int(shown[i])} at true "
                               f"state {int(state[i])}, outside B(s)")

    def _sample(self, state: Tensor, index: Tensor, weight: Tensor) -> Tensor:
        """Draw one entry per row of the kernel rows ``index/weight [S, J]`` at ``state``."""
        w = self._on(weight, state.device)[state]
        cdf = w.cumsum(1)
        u = torch.rand(state.shape[0], 1, generator=self.generator, dtype=torch.float64)
        u = u.to(state.device) * cdf[:, -1:]
        j = torch.searchsorted(cdf, u, right=True).clamp_max(w.shape[1] - 1)
        return self._on(index, state.device)[state].gather(1, j).squeeze(1)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(obs_mode={self.obs_mode!r})"


class KernelAttack(GridAttack):
    """Samples nu(. | s) from a tabular kernel at every step (looks it up when the kernel
    is deterministic, drawing nothing from the generator).

    Args:
        kernel: a :class:`~neural_samm.samdp.PerturbationKernel` over the grid's states,
            supported on B(s); an :class:`~neural_samm.adversaries.OptimalAdversaryResult`
            (its ``.sparse``) or a dense ``[S, S]`` tensor is converted.
        grid, obs_mode, seed, generator: see :class:`GridAttack`.
        name: the adversary kind it stands for (metrics and ``repr``).

    Raises:
        ValueError: when the kernel has the wrong number of states or puts mass outside
            B(s).
    """

    name = "kernel"

    def __init__(self, kernel: PerturbationKernel | Tensor, grid: GridWorld, obs_mode: str,
                 *, seed: int | None = None, name: str | None = None,
                 generator: torch.Generator | None = None):
        super().__init__(grid, obs_mode, seed=seed, generator=generator)
        if name is not None:
            self.name = name
        self.replace_kernel(kernel)

    def replace_kernel(self, kernel: PerturbationKernel | Tensor) -> None:
        """Sample ``kernel`` from now on (checked as in the constructor): how an alternating
        training (:mod:`neural_samm.rl.deep.alternation`) swaps the adversary its learner
        meets without rebuilding the environment."""
        if hasattr(kernel, "sparse") and isinstance(kernel.sparse, PerturbationKernel):
            kernel = kernel.sparse  # an OptimalAdversaryResult
        if isinstance(kernel, Tensor):
            kernel = PerturbationKernel.from_dense(kernel)
        if not isinstance(kernel, PerturbationKernel):
            raise ValueError(f"kernel must be a PerturbationKernel or a dense [S, S] tensor, "
                             f"got {type(kernel).__name__}")
        if kernel.num_states != self.num_states:
            raise ValueError(f"kernel has {kernel.num_states} states, the grid "
                             f"{self.num_states}")
        kernel = kernel.to("cpu")
        inside = kernel.supported_on(self.perturb_set, self.perturb_mask)
        if not bool(inside.all()):
            raise ValueError(f"kernel puts mass outside B(s) at state "
                             f"{int((~inside).nonzero()[0, 0])}")
        self.kernel = kernel
        self.kernel_index = kernel.index
        self.kernel_weight = kernel.weight.to(torch.float64)
        self.table = kernel.shown_state() if kernel.is_deterministic else None  # [S]
        self._cache.clear()  # the device copies of the old kernel's tables

    def shown_states(self, state: Tensor) -> Tensor:
        if self.table is not None:
            return self._on("table", state.device)[state]
        return self._sample(state, "kernel_index", "kernel_weight")

    def __repr__(self) -> str:
        return f"KernelAttack({self.name!r}, obs_mode={self.obs_mode!r})"


class UniformSetAttack(KernelAttack):
    """nu(s) ~ Uniform(B(s)): the paper's random perturbation (Appendix B.2, item 1), the
    :class:`KernelAttack` of the uniform kernel.

    Args:
        grid, obs_mode, seed, generator: see :class:`GridAttack`.
    """

    def __init__(self, grid: GridWorld, obs_mode: str, *, seed: int | None = None,
                 generator: torch.Generator | None = None):
        samdp = grid.build()
        mask = samdp.perturb_mask.to(torch.float64)
        super().__init__(PerturbationKernel(samdp.perturb_set, mask / mask.sum(1, keepdim=True)),
                         grid, obs_mode, seed=seed, name="uniform", generator=generator)


def check_q_network(q_network) -> Callable[[Tensor], Tensor]:
    if q_network is None:
        raise ValueError("q_network is required: a module mapping observations "
                         "[..., *obs] to Q-values [..., A]")
    if not callable(q_network):
        raise ValueError(f"q_network must be callable (an nn.Module), got "
                         f"{type(q_network).__name__}")
    if hasattr(q_network, "in_keys") and hasattr(q_network, "out_keys"):
        raise ValueError("q_network must map tensors to tensors (observation -> Q [..., A]); "
                         "got a TensorDictModule: pass its value network (e.g. "
                         "QValueActor(...).module[0].module)")
    if isinstance(q_network, torch.nn.Module):
        return _OnItsDevice(q_network)
    return q_network


class _OnItsDevice:
    """Calls a Q-network on its own device (a DQN trained on a GPU) with observations from
    wherever the env lives, and returns Q-values there; on one device it is the network
    itself, call for call (``x.to`` of the same device returns ``x``; autograd, for PGD,
    flows through the copies)."""

    def __init__(self, module: torch.nn.Module):
        self.module = module

    def __call__(self, obs: Tensor) -> Tensor:
        device = module_device(self.module)
        return self.module(obs.to(device)).to(obs.device)

    def __getattr__(self, name: str):
        if name == "module":  # not set yet (copy, pickle): no recursion
            raise AttributeError(name)
        return getattr(self.module, name)


class CriticAttack(GridAttack):
    """The paper's critic adversary (Appendix B.2, item 3) on B(s), batched, reading the
    agent's live Q-network.

    Modes (as :class:`~neural_samm.adversaries.CriticAdversary`'s):

    - ``"value"``: nu(s) = argmin_{s_hat in B(s)} V(s_hat), V(s_hat) = max_a Q(obs(s_hat), a);
    - ``"q"`` (true state in the critic): argmin_{s_hat in B(s)} Q(obs(s), a*(s_hat)) with
      a*(s_hat) = argmax_a Q(obs(s_hat), a), the value at the true state of the action the
      shown state makes the greedy agent take.

    It reads the live weights of a learner (a DQN attacked by its own critic). Scores are
    compared in float64 with a relative tie tolerance ``CRITIC_TIE_TOL``; ties go to the
    first entry of B(s), which is s itself (no perturbation unless it lowers the score).

    When a call scores all S states anyway (S <= N * |B(s)| for a batch of N: the grid's
    case) and ``q_network`` is an ``nn.Module``, the choice at every state is kept with a
    copy of the network's parameters (:class:`~._snapshot.ParameterSnapshot`, compared
    value for value) and looked up while they stay equal (``cache``). The shown states are
    bit for bit those of scoring again (a state's choice is a function of the one forward
    pass over all S states, which the same weights repeat exactly), and DQN's network is
    fixed between training phases, so one forward pass serves a whole collection batch
    instead of one per step (on the grid preset one call went from ~0.9 ms to ~0.24 ms;
    ``docs/results.md``). ``cache=False`` scores at every call: for a network whose output
    is random by itself (dropout in training mode).

    Args:
        q_network: callable ``[..., *obs] -> [..., A]`` (an ``nn.Module``).
        grid, obs_mode: see :class:`GridAttack`.
        mode: ``"value"`` or ``"q"``.
        seed, generator: see :class:`GridAttack` (critic ties are broken deterministically;
            the generator is kept for the interface).
        cache: reuse the choices while the network's parameters are unchanged (above).

    Cost: one forward pass over ``min(S, N * J)`` observations per call (all S states when
    that is smaller than the N * J candidates of a batch of N).
    """

    name = "critic"

    def __init__(self, q_network: nn.Module, grid: GridWorld, obs_mode: str, *,
                 mode: str = "value", seed: int | None = None,
                 generator: torch.Generator | None = None, cache: bool = True):
        super().__init__(grid, obs_mode, seed=seed, generator=generator)
        if mode not in ("value", "q"):
            raise ValueError(f"CriticAttack mode must be value or q; got {mode!r}")
        if not isinstance(cache, bool):
            raise ValueError(f"CriticAttack cache must be a bool; got {cache!r}")
        self.q_network = check_q_network(q_network)
        self.mode = mode
        self.cache = cache
        #: (snapshot of the network, device, shown state at every state) of the last table
        self._table: tuple[ParameterSnapshot, torch.device, Tensor] | None = None

    @torch.no_grad()
    def q_values(self, states: Tensor) -> Tensor:
        """``[*states, A]`` float64: Q(obs(s), .) from the Q-network."""
        q = self.q_network(self.observe(states))
        if q.shape[:-1] != states.shape:
            raise ValueError(f"q_network returned shape {tuple(q.shape)} for {states.numel()} "
                             f"observations; expected [..., A]")
        return q.to(torch.float64)

    def values(self, states: Tensor) -> Tensor:
        """``[*states]`` float64: V(s_hat) = max_a Q(obs(s_hat), a) from the Q-network."""
        return self.q_values(states).max(-1).values

    def shown_states(self, state: Tensor) -> Tensor:
        return self._shown(state)[0]

    def checked_shown_states(self, state: Tensor) -> Tensor:
        shown, checked = self._shown(state)
        if not checked:
            self.check_in_set(state, shown)
        return shown

    def _shown(self, state: Tensor) -> tuple[Tensor, bool]:
        """``(shown [N], whether it was looked up in a table checked in B(s))``."""
        table = self.num_states <= state.numel() * self.perturb_set.shape[1]
        if table and self.cache and isinstance(self.q_network, _OnItsDevice):
            return self._cached_table(self.q_network.module, state.device)[state], True
        return self._choose(state, table), False

    def _cached_table(self, module: nn.Module, device: torch.device) -> Tensor:
        """``[S]``: the state shown at every state under ``module``'s current parameters,
        checked in B(s); recomputed only when they differ from the last table's."""
        if self._table is not None:
            snapshot, where, shown = self._table
            if where == device and snapshot.matches(module):
                return shown
        states = torch.arange(self.num_states, device=device)
        shown = self._choose(states, True)
        self.check_in_set(states, shown)
        self._table = (ParameterSnapshot(module), device, shown)
        return shown

    def _choose(self, state: Tensor, table: bool) -> Tensor:
        """``[N]``: the lowest-scoring entry of B(s) at each state, scoring all S states in
        one forward pass (``table``) or only the candidates."""
        ps = self._on("perturb_set", state.device)[state]  # [N, J]
        pm = self._on("perturb_mask", state.device)[state]
        if self.mode == "value":
            if table:
                score = self.values(torch.arange(self.num_states, device=state.device))[ps]
            else:
                score = self.values(ps)
        else:
            if table:
                q_all = self.q_values(torch.arange(self.num_states, device=state.device))
                greedy, q_true = q_all.argmax(-1)[ps], q_all[state]
            else:
                greedy, q_true = self.q_values(ps).argmax(-1), self.q_values(state)
            score = q_true.gather(1, greedy)  # [N, J]: Q(s, a*(s_hat))
        j = first_best(score, pm, largest=False, tie_tol=CRITIC_TIE_TOL)
        return ps.gather(1, j.unsqueeze(1)).squeeze(1)

    def __repr__(self) -> str:
        return f"CriticAttack(mode={self.mode!r}, obs_mode={self.obs_mode!r})"
