"""Demonstrations: episodes that record the true state, the state shown, the action, the reward.

A demonstration is what an expert did while an adversary perturbed what it saw. At each
step t of an episode the world is in the true state s_t, the adversary shows the agent
o_t ~ nu(. | s_t) (an element of the perturbation set B(s_t)), the agent acts
a_t ~ pi(. | o_t) and the world moves on the *true* state, s_{t+1} ~ P(. | s_t, a_t) (paper
Section 4, Eq. 4-5). A :class:`Demonstrations` holds N such episodes padded to a common
length T; ``valid`` marks the real steps. The tabular sampler
(:func:`sample_demonstrations`) and environment rollouts produce the same type: for a
tabular SA-MDP ``state``/``observed`` are state indices ``[N, T]`` (long), for an
environment they are observations ``[N, T, *obs]`` (float).

The two discounted feature expectations of SAMM-IRL are estimated from demonstrations by
:func:`empirical_feature_expectations`, averaging over episodes:

- the *actual* perturbed feature expectation mu (Definition 2, Eq. 10):
  (1/N) sum_i sum_t gamma^t phi(s_t^i), on the true states;
- the *believed* perturbed feature expectation mu~ (Definition 3, Eq. 11):
  (1/N) sum_i sum_t gamma^t phi(o_t^i), on the states shown, o_t = nu(s_t).

Both are unbiased for the exact expectations of
:func:`neural_samm.samdp.feature_expectations` up to the truncation at ``max_steps`` (an
episode that hits a terminal state is complete; one cut at ``max_steps`` misses a tail of
weight at most gamma^T / (1 - gamma) per feature).

Files: :func:`save_demonstrations` writes a dict of tensors (``gamma`` as a 0-d tensor)
atomically; :func:`load_demonstrations` reads it with ``torch.load(..., weights_only=True)``.
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from ..atomic import atomic_write
from ..samdp import PerturbationKernel, TabularSAMDP, check_reward_on

__all__ = [
    "DEMONSTRATION_FIELDS",
    "Demonstrations",
    "discounted_feature_sums",
    "discounted_return",
    "empirical_feature_expectations",
    "load_demonstrations",
    "sample_demonstrations",
    "save_demonstrations",
]

#: the tensor fields of a :class:`Demonstrations` (and of its file, plus ``gamma``)
DEMONSTRATION_FIELDS = ("state", "observed", "action", "reward", "done", "valid")
_FILE_VERSION = 1
_PROB_ATOL = 1e-6

Features = Tensor | Callable[[Tensor], Tensor]


@dataclass(frozen=True, eq=False)
class Demonstrations:
    """N episodes padded to a common length T.

    Args:
        state: ``[N, T]`` long true states (tabular) or ``[N, T, *obs]`` float clean
            observations.
        observed: same shape and dtype as ``state``: what the agent was shown (the perturbed
            state nu(s_t) or observation).
        action: ``[N, T]`` long actions.
        reward: ``[N, T]`` float64 environment reward per step (zeros if unknown); any
            floating dtype is accepted and stored as float64.
        done: ``[N, T]`` bool, True at the last step of an episode that ended in a terminal
            state (False for an episode cut at the horizon).
        valid: ``[N, T]`` bool, real steps (True) vs padding; every row is a prefix of True
            with at least one True.
        gamma: discount factor in [0, 1].

    Padding steps hold zeros. Every tensor lives on the same device.

    Raises:
        TypeError: a field is not a tensor (or gamma not a number).
        ValueError: naming the field whose shape, dtype or content is wrong.

    Examples:
        >>> import torch
        >>> d = Demonstrations(state=torch.tensor([[0, 1, 2]]), observed=torch.tensor([[1, 1, 2]]),
        ...                    action=torch.tensor([[1, 1, 0]]), reward=torch.zeros(1, 3),
        ...                    done=torch.tensor([[False, True, False]]),
        ...                    valid=torch.tensor([[True, True, False]]), gamma=0.9)
        >>> d.num_episodes, d.lengths.tolist(), d.num_steps
        (1, [2], 2)
    """

    state: Tensor
    observed: Tensor
    action: Tensor
    reward: Tensor
    done: Tensor
    valid: Tensor
    gamma: float

    def __post_init__(self) -> None:
        for name in DEMONSTRATION_FIELDS:
            value = getattr(self, name)
            if not isinstance(value, Tensor):
                raise TypeError(f"Demonstrations.{name} must be a torch tensor, "
                                f"got {type(value).__name__}")
        if self.reward.is_floating_point() and self.reward.dtype != torch.float64:
            object.__setattr__(self, "reward", self.reward.to(torch.float64))
        gamma = self.gamma
        if isinstance(gamma, Tensor) and gamma.numel() == 1 and gamma.is_floating_point():
            gamma = float(gamma)
        if isinstance(gamma, bool) or not isinstance(gamma, (int, float)):
            raise TypeError(f"Demonstrations.gamma must be a number, got {gamma!r}")
        if not 0.0 <= float(gamma) <= 1.0:
            raise ValueError(f"Demonstrations.gamma must be in [0, 1], got {gamma!r}")
        object.__setattr__(self, "gamma", float(gamma))
        self._validate()

    def _validate(self) -> None:
        action = self.action
        if action.dim() != 2:
            raise ValueError(f"Demonstrations.action must be [N, T], got shape "
                             f"{tuple(action.shape)}")
        if action.dtype != torch.long:
            raise ValueError(f"Demonstrations.action must be long (int64), got {action.dtype}")
        N, T = action.shape
        if N == 0 or T == 0:
            raise ValueError(f"Demonstrations need at least one episode and one step; "
                             f"action has shape {tuple(action.shape)}")
        for name in ("reward", "done", "valid"):
            t = getattr(self, name)
            if t.shape != (N, T):
                raise ValueError(f"Demonstrations.{name} must be [N, T]=[{N}, {T}] like "
                                 f"action, got {tuple(t.shape)}")
        if self.reward.dtype != torch.float64:
            raise ValueError(f"Demonstrations.reward must be floating (stored as float64), "
                             f"got {self.reward.dtype}")
        for name in ("done", "valid"):
            if getattr(self, name).dtype != torch.bool:
                raise ValueError(f"Demonstrations.{name} must be bool, "
                                 f"got {getattr(self, name).dtype}")
        state = self.state
        if state.dim() < 2 or state.shape[:2] != (N, T):
            raise ValueError(f"Demonstrations.state must be [N, T, *obs] with [N, T]=[{N}, {T}]"
                             f" like action, got {tuple(state.shape)}")
        if not (state.dtype == torch.long or state.is_floating_point()):
            raise ValueError(f"Demonstrations.state must be long (state indices) or floating "
                             f"(observations), got {state.dtype}")
        if self.observed.shape != state.shape:
            raise ValueError(f"Demonstrations.observed must have the shape of state "
                             f"{tuple(state.shape)}, got {tuple(self.observed.shape)}")
        if self.observed.dtype != state.dtype:
            raise ValueError(f"Demonstrations.observed must have the dtype of state "
                             f"({state.dtype}), got {self.observed.dtype}")
        device = action.device
        for name in DEMONSTRATION_FIELDS:
            if getattr(self, name).device != device:
                raise ValueError(f"Demonstrations.{name} is on {getattr(self, name).device}, "
                                 f"action on {device}; all fields must share one device")
        valid, done = self.valid, self.done
        if not bool(valid[:, 0].all()):
            e = int((~valid[:, 0]).nonzero()[0, 0])
            raise ValueError(f"Demonstrations.valid: episode {e} has no valid step; every "
                             "episode needs at least one")
        gaps = valid[:, 1:] & ~valid[:, :-1]
        if bool(gaps.any()):
            e, t = (int(i) for i in gaps.nonzero()[0])
            raise ValueError(f"Demonstrations.valid: row {e} is not a prefix of True (step "
                             f"{t + 1} is valid after padding at step {t})")
        if bool((done & ~valid).any()):
            e, t = (int(i) for i in (done & ~valid).nonzero()[0])
            raise ValueError(f"Demonstrations.done is True on padding (episode {e}, step {t})")
        early = done[:, :-1] & valid[:, 1:]
        if bool(early.any()):
            e, t = (int(i) for i in early.nonzero()[0])
            raise ValueError(f"Demonstrations.done is True at step {t} of episode {e}, which "
                             "is not its last step; done marks only the final step")

    # ---------------------------------------------------------------- views
    @property
    def num_episodes(self) -> int:
        """N, the number of episodes."""
        return self.action.shape[0]

    @property
    def horizon(self) -> int:
        """T, the padded length."""
        return self.action.shape[1]

    @property
    def lengths(self) -> Tensor:
        """``[N]`` long: the number of real steps of each episode."""
        return self.valid.sum(1)

    @property
    def num_steps(self) -> int:
        """The number of real steps over all episodes."""
        return int(self.valid.sum())

    @property
    def is_tabular(self) -> bool:
        """Whether states are indices (``[N, T]`` long) rather than observations."""
        return self.state.dim() == 2 and self.state.dtype == torch.long

    @property
    def device(self) -> torch.device:
        return self.action.device

    def discounts(self) -> Tensor:
        """``[T]`` float64: gamma^t."""
        t = torch.arange(self.horizon, dtype=torch.float64, device=self.device)
        return torch.tensor(self.gamma, dtype=torch.float64, device=self.device).pow(t)

    def to(self, device: torch.device | str) -> Demonstrations:
        """A copy with every tensor on ``device``."""
        return Demonstrations(**{n: getattr(self, n).to(device) for n in DEMONSTRATION_FIELDS},
                              gamma=self.gamma)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write to ``path``; see :func:`save_demonstrations`."""
        return save_demonstrations(self, path)

    @staticmethod
    def load(path: str | os.PathLike[str], *,
             device: torch.device | str | None = None) -> Demonstrations:
        """Read from ``path``; see :func:`load_demonstrations`."""
        return load_demonstrations(path, device=device)


# -------------------------------------------------------------------- sampling


def _draw(cdf: Tensor, gen: torch.Generator) -> Tensor:
    """Inverse-CDF draw of one index per row of ``cdf [..., K]`` (cumulative weights).

    Entries of zero weight are never drawn: index j is drawn iff cdf[j-1] <= x < cdf[j] with
    x uniform on [0, total).
    """
    total = cdf[..., -1:]
    u = torch.rand(total.shape, generator=gen, dtype=torch.float64, device=cdf.device)
    x = torch.minimum(u * total, torch.nextafter(total, torch.zeros_like(total)))
    return (cdf <= x).sum(-1)


def _draw_n(cdf: Tensor, n: int, gen: torch.Generator) -> Tensor:
    """``[n]`` draws from one distribution given its ``cdf [K]`` (no ``[n, K]`` temporary)."""
    total = cdf[-1:]
    u = torch.rand(n, generator=gen, dtype=torch.float64, device=cdf.device)
    x = torch.minimum(u * total, torch.nextafter(total, torch.zeros_like(total)))
    return torch.searchsorted(cdf, x, right=True)


def _check_count(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return value


def sample_demonstrations(samdp: TabularSAMDP, policy: Tensor,
                          adversary_kernel: PerturbationKernel | Tensor | None = None, *,
                          episodes: int, max_steps: int, seed: int,
                          reward: Tensor | None = None,
                          reward_on: str = "true_state") -> Demonstrations:
    """Roll out an observation policy under an adversary kernel, all episodes at once.

    Each episode starts at s_0 ~ P0. At step t: o_t ~ nu(. | s_t), a_t ~ pi(. | o_t), the
    step records (s_t, o_t, a_t, r_t) with r_t = R(s_t) (``reward_on="true_state"``) or R(o_t)
    (``"believed"``), then s_{t+1} ~ P(. | s_t, a_t). An episode ends after a terminal state
    (``done`` there) or after ``max_steps`` steps. The loop runs over time steps, every
    draw is vectorised over the N episodes (inverse CDF with a seeded ``torch.Generator`` on
    the SA-MDP's device), so the same seed on the same device gives identical data. T is the
    longest episode (at most ``max_steps``).

    Args:
        samdp: the problem.
        policy: ``[S, A]`` observation policy pi(a | o).
        adversary_kernel: ``None`` (no attack), a :class:`PerturbationKernel`, or a dense
            ``[S, S]`` nu(o | s); must stay inside B(s).
        episodes: N >= 1.
        max_steps: the horizon, >= 1.
        seed: seed of the generator.
        reward: ``[S]`` state reward to record (default: zeros).
        reward_on: ``"true_state"`` or ``"believed"`` (which state earns the recorded reward).

    Returns:
        :class:`Demonstrations` with ``state``/``observed`` ``[N, T]`` long.

    Examples:
        >>> import torch
        >>> from neural_samm.samdp import paper_grid
        >>> m = paper_grid().build()
        >>> pi = torch.full((m.num_states, m.num_actions), 1 / m.num_actions)
        >>> d = sample_demonstrations(m, pi, episodes=8, max_steps=20, seed=0)
        >>> d.state.shape, d.num_steps
        (torch.Size([8, 20]), 160)
    """
    episodes = _check_count(episodes, "episodes")
    max_steps = _check_count(max_steps, "max_steps")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed must be an int, got {seed!r}")
    reward_on = check_reward_on(reward_on)
    device = samdp.device
    S, A = samdp.num_states, samdp.num_actions
    kernel = samdp.as_kernel(adversary_kernel)
    policy = torch.as_tensor(policy, dtype=torch.float64, device=device)
    if policy.shape != (S, A):
        raise ValueError(f"policy must be [S, A]=[{S}, {A}], got {tuple(policy.shape)}")
    if not bool(torch.isfinite(policy).all()) or bool((policy < 0).any()) or \
            bool(((policy.sum(1) - 1).abs() > _PROB_ATOL).any()):
        raise ValueError("policy rows must be probability distributions over actions "
                         "(non-negative, summing to 1)")
    if reward is None:
        reward = torch.zeros(S, dtype=torch.float64, device=device)
    else:
        reward = torch.as_tensor(reward, dtype=torch.float64, device=device)
        if reward.shape != (S,):
            raise ValueError(f"reward must be a state reward [S]=[{S}], "
                             f"got {tuple(reward.shape)}")

    gen = torch.Generator(device=device).manual_seed(seed)
    policy_cdf = policy.cumsum(1)  # [S, A]
    kernel_cdf = kernel.weight.to(torch.float64).clamp_min(0.0).cumsum(1)  # [S, J]
    trans_cdf = samdp.prob.cumsum(2)  # [S, A, M]
    N = episodes
    s = _draw_n(samdp.initial.clamp_min(0.0).cumsum(0), N, gen)  # [N]
    alive = torch.ones(N, dtype=torch.bool, device=device)
    cols: dict[str, list[Tensor]] = {n: [] for n in DEMONSTRATION_FIELDS}
    for _ in range(max_steps):
        o = kernel.index[s, _draw(kernel_cdf[s], gen)]  # [N]
        a = _draw(policy_cdf[o], gen)  # [N]
        r = reward[s] if reward_on == "true_state" else reward[o]
        term = samdp.terminal[s] & alive
        cols["state"].append(s.where(alive, 0))
        cols["observed"].append(o.where(alive, 0))
        cols["action"].append(a.where(alive, 0))
        cols["reward"].append(r.where(alive, 0.0))
        cols["done"].append(term)
        cols["valid"].append(alive)
        alive = alive & ~term
        if not bool(alive.any()):
            break
        m = _draw(trans_cdf[s, a], gen)  # [N]
        s = samdp.next_state[s, a, m]
    data = {n: torch.stack(v, dim=1) for n, v in cols.items()}
    return Demonstrations(**data, gamma=samdp.gamma)


# -------------------------------------------------------------------- estimates


def _phi(features: Features, x: Tensor, name: str) -> Tensor:
    """Features of the valid steps ``x [n, *obs]`` -> ``[n, k]`` float64."""
    if isinstance(features, Tensor):
        if features.dim() != 2:
            raise ValueError(f"features table must be [S, k], got {tuple(features.shape)}")
        if x.dtype != torch.long or x.dim() != 1:
            raise ValueError(f"a features table [S, k] needs tabular demonstrations "
                             f"(long states [N, T]); {name} is {x.dtype} with per-step shape "
                             f"{tuple(x.shape[1:])}; pass a callable feature map instead")
        S = features.shape[0]
        if x.numel() and (int(x.min()) < 0 or int(x.max()) >= S):
            raise ValueError(f"demonstrations.{name} holds states outside the features table "
                             f"[0, {S}): min {int(x.min())}, max {int(x.max())}")
        return features.to(device=x.device, dtype=torch.float64)[x]
    if not callable(features):
        raise TypeError(f"features must be an [S, k] tensor or a callable, "
                        f"got {type(features).__name__}")
    phi = features(x)
    if not isinstance(phi, Tensor) or phi.dim() != 2 or phi.shape[0] != x.shape[0]:
        shape = tuple(phi.shape) if isinstance(phi, Tensor) else type(phi).__name__
        raise ValueError(f"features({name}) must map [n, *obs] to [n, k]; for n={x.shape[0]} "
                         f"it returned {shape}")
    return phi.to(torch.float64)


def discounted_feature_sums(demos: Demonstrations,
                            features: Features) -> tuple[Tensor, Tensor]:
    """Per-episode discounted feature sums, actual and believed.

    Args:
        demos: the demonstrations.
        features: ``[S, k]`` table phi indexed by state (tabular demos), or a callable
            mapping observations ``[n, *obs]`` to ``[n, k]`` (it sees only valid steps).

    Returns:
        ``(actual, believed)``, each ``[N, k]`` float64: sum_t gamma^t phi(s_t) and
        sum_t gamma^t phi(o_t) over the valid steps of each episode (the per-episode terms of
        Eq. 10 and Eq. 11).
    """
    valid = demos.valid
    w = demos.discounts().expand_as(valid)[valid]  # [n]
    episode = torch.arange(demos.num_episodes, device=demos.device)
    episode = episode.unsqueeze(1).expand_as(valid)[valid]  # [n]
    out = []
    for name in ("state", "observed"):
        phi = _phi(features, getattr(demos, name)[valid], name)  # [n, k]
        sums = torch.zeros(demos.num_episodes, phi.shape[1], dtype=torch.float64,
                           device=phi.device)
        out.append(sums.index_add_(0, episode.to(phi.device),
                                   phi * w.to(phi.device).unsqueeze(1)))
    return out[0], out[1]


def empirical_feature_expectations(demos: Demonstrations,
                                   features: Features) -> tuple[Tensor, Tensor]:
    """Empirical actual (Eq. 10) and believed (Eq. 11) perturbed feature expectations.

    mu = (1/N) sum_i sum_t gamma^t phi(s_t^i) and mu~ = (1/N) sum_i sum_t gamma^t phi(o_t^i)
    over valid steps, estimates of ``feature_expectations(...).actual`` / ``.believed``.

    Args:
        demos: the demonstrations.
        features: ``[S, k]`` table or a callable ``[n, *obs] -> [n, k]``.

    Returns:
        ``(actual_mu, believed_mu)``, each ``[k]`` float64.
    """
    actual, believed = discounted_feature_sums(demos, features)
    return actual.mean(0), believed.mean(0)


def discounted_return(demos: Demonstrations) -> Tensor:
    """``[N]`` float64: sum_t gamma^t r_t over the valid steps of each episode."""
    return (demos.reward * demos.discounts() * demos.valid).sum(1)


# -------------------------------------------------------------------- files


def save_demonstrations(demos: Demonstrations, path: str | os.PathLike[str]) -> Path:
    """Write ``demos`` to ``path`` atomically; return the path.

    The file is a ``torch.save`` of a dict of CPU tensors: the fields of
    :data:`DEMONSTRATION_FIELDS`, ``gamma`` (0-d float64) and ``version`` (0-d long). It is
    written to a temporary file in the same directory that then replaces ``path``.
    """
    if not isinstance(demos, Demonstrations):
        raise TypeError(f"expected Demonstrations, got {type(demos).__name__}")
    path = Path(path)
    payload = {n: getattr(demos, n).detach().cpu() for n in DEMONSTRATION_FIELDS}
    payload["gamma"] = torch.tensor(demos.gamma, dtype=torch.float64)
    payload["version"] = torch.tensor(_FILE_VERSION, dtype=torch.long)
    return atomic_write(path, lambda fh: torch.save(payload, fh), binary=True)


def load_demonstrations(path: str | os.PathLike[str], *,
                        device: torch.device | str | None = None) -> Demonstrations:
    """Read demonstrations written by :func:`save_demonstrations`.

    Loads with ``torch.load(..., weights_only=True)`` onto the CPU, then moves to ``device``
    if given.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not a demonstrations file (not loadable with weights_only,
            not a dict, a missing or unknown field, a field that is not a tensor, an
            unsupported version) or its content fails :class:`Demonstrations` validation.
    """
    path = Path(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except (pickle.UnpicklingError, RuntimeError, EOFError, AttributeError) as e:
        raise ValueError(f"{path} is not a demonstrations file (refused by "
                         f"torch.load(weights_only=True)): {e}") from e
    if not isinstance(payload, dict):
        raise ValueError(f"{path} holds a {type(payload).__name__}, not a dict of tensors")
    expected = (*DEMONSTRATION_FIELDS, "gamma", "version")
    missing = [n for n in expected if n not in payload]
    if missing:
        raise ValueError(f"{path} lacks the field(s) {', '.join(missing)}")
    unknown = sorted(str(k) for k in payload if k not in expected)
    if unknown:
        raise ValueError(f"{path} holds unknown field(s) {', '.join(unknown)}")
    for n in expected:
        if not isinstance(payload[n], Tensor):
            raise ValueError(f"{path}: field {n} must be a tensor, "
                             f"got {type(payload[n]).__name__}")
    version = payload["version"]
    if version.numel() != 1 or int(version) != _FILE_VERSION:
        raise ValueError(f"{path}: field version is {version.tolist()}, this library reads "
                         f"version {_FILE_VERSION}")
    gamma = payload["gamma"]
    if gamma.numel() != 1 or not gamma.is_floating_point():
        raise ValueError(f"{path}: field gamma must be a 0-d floating tensor, got shape "
                         f"{tuple(gamma.shape)} of {gamma.dtype}")
    try:
        demos = Demonstrations(**{n: payload[n] for n in DEMONSTRATION_FIELDS},
                               gamma=float(gamma))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: {e}") from e
    return demos if device is None else demos.to(device)
