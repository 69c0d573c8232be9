"""Demonstrations: episodes that record the true state, the state shown, the action, the reward.

A demonstration is what an expert did while an adversary perturbed what it saw: at step t
the world is in the true state s_t, the agent is shown o_t = nu(s_t) and acts a_t on it, the
world moves on s_t (paper Section 4). A :class:`Demonstrations` holds N such episodes padded
to a common length T; ``valid`` marks the real steps. The tabular sampler
(:func:`~neural_samm.data.sample_demonstrations`) and environment rollouts
(:func:`~neural_samm.data.record_demonstrations`) produce this one type: for a tabular
SA-MDP ``state``/``observed`` are state indices ``[N, T]`` (long), for an environment they
are observations ``[N, T, *obs]`` (float). The estimators of Eq. 10-11 live in
:mod:`neural_samm.data.estimators`, the file format in :mod:`neural_samm.data.files`.

Why a frozen dataclass and not a tensordict ``@tensorclass`` (measured with tensordict
0.15.7, torch 2.13 CPU, issue 9; a prototype with the same fields, checks and file):

- import: ``import neural_samm.data`` takes 1.3 s; with the tensorclass 2.6 s, because
  ``tensordict`` imports ``torch._dynamo`` (about 1 s of ``python -X importtime``). It does
  not import torchrl, but every tabular user would pay the second.
- code: the type is 218 lines as a tensorclass, 201 as this dataclass before indexing and
  joining were added. The checks with field-named errors stay as they are (tensordict's own
  are ``RuntimeError: batch dimension mismatch ... for key 'valid'``), and so does the file:
  ``torch.save`` of a tensorclass is refused by ``torch.load(weights_only=True)`` and
  ``.save`` writes a memmap folder. A tensorclass also needs its own ``__init__`` (the batch
  size from ``action``; gamma as a non-tensor) and a ``__post_init__`` for rebuilds.
- what it gives: ``demos[:10]``, ``torch.cat`` and ``.to`` come free but do not fit episodes:
  ``demos[3]`` drops the episode axis, ``demos[1:1]`` is an empty set whose means are NaN,
  ``torch.cat`` of two horizons is a size-mismatch error, of two gammas a list of gammas;
  and the type gains about 370 public attributes, most of them meaningless here
  (``demos + 1`` silently turns ``valid`` into a long tensor).
- speed: :func:`~neural_samm.data.empirical_feature_expectations` on 500 x 100 grid
  episodes takes 3.2-3.4 ms either way (field access 0.45 us instead of 0.03 us).

So episodes are selected and joined here, in about 100 lines: :meth:`Demonstrations.__getitem__`
(an int keeps the episode axis, selecting no episode is an error) and
:meth:`Demonstrations.cat`, also ``torch.cat`` (pads to the longest horizon, one gamma).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

__all__ = ["DEMONSTRATION_FIELDS", "Demonstrations"]

#: the tensor fields of a :class:`Demonstrations` (and of its file, plus ``gamma``)
DEMONSTRATION_FIELDS = ("state", "observed", "action", "reward", "done", "valid")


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

    Episodes are the rows: ``len(demos)`` is N, ``demos[:10]``, ``demos[[0, 3]]`` and
    ``demos[mask]`` select episodes (:meth:`__getitem__`; iterating yields them one by one),
    ``torch.cat([d1, d2])`` joins them, padding to the longer horizon (:meth:`cat`), and
    ``demos.to("cuda")`` moves them.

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
        >>> both = torch.cat([d, d[0]])
        >>> len(both), both.horizon, both[1].lengths.tolist()
        (2, 3, [2])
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

    # ---------------------------------------------------------------- episodes
    def __len__(self) -> int:
        return self.num_episodes

    def __getitem__(self, episodes: int | slice | Sequence[int] | Tensor) -> Demonstrations:
        """The episodes ``episodes`` selects, with the same horizon T and gamma.

        ``episodes`` indexes the episode axis only: an int (that one episode, kept as N=1),
        a slice, a sequence or integer tensor of indices, or a bool mask ``[N]``. A slice
        gives views of these tensors, the other forms copies.

        Raises:
            TypeError: a tuple (the time axis is not indexed) or a float index.
            IndexError: an index out of range, a mask that is not ``[N]``, or a selection
                of no episode.
        """
        N = self.num_episodes
        if isinstance(episodes, tuple):
            raise TypeError("Demonstrations index episodes only (demos[3], demos[:10], "
                            f"demos[mask]); got the tuple {episodes!r}")
        if isinstance(episodes, slice):
            index: slice | Tensor = episodes
        else:
            index = torch.as_tensor(episodes, device=self.device)
            if index.dtype == torch.bool:
                if index.shape != (N,):
                    raise IndexError(f"a bool mask over episodes must be [N]=[{N}], "
                                     f"got {tuple(index.shape)}")
            elif index.is_floating_point() or index.is_complex():
                raise TypeError(f"Demonstrations index episodes with ints, slices or bool "
                                f"masks; got {index.dtype}")
            elif index.dim() > 1:
                raise IndexError(f"episode indices must be one int or [n], got "
                                 f"{tuple(index.shape)}")
            else:
                index = index.long().reshape(-1)
                if index.numel() and not bool(((index >= -N) & (index < N)).all()):
                    raise IndexError(f"episode index out of range for {N} episodes: "
                                     f"{index.tolist()}")
        fields = {n: getattr(self, n)[index] for n in DEMONSTRATION_FIELDS}
        if fields["action"].shape[0] == 0:
            raise IndexError(f"{episodes!r} selects none of the {N} episodes")
        return Demonstrations(**fields, gamma=self.gamma)

    @staticmethod
    def cat(parts: Sequence[Demonstrations]) -> Demonstrations:
        """The episodes of ``parts`` in order, padded to the longest horizon.

        ``torch.cat(parts)`` does the same. A part with a shorter horizon gets padding steps
        (zeros, ``valid`` and ``done`` False) at its end, so every estimate of an episode is
        the same as in its part.

        Raises:
            TypeError: a part is not :class:`Demonstrations`.
            ValueError: the parts differ in gamma, device, or the per-step shape or dtype of
                ``state``; or there are no parts.
        """
        parts = list(parts)
        if not parts:
            raise ValueError("Demonstrations.cat needs at least one part")
        for i, part in enumerate(parts):
            if not isinstance(part, Demonstrations):
                raise TypeError(f"Demonstrations.cat: part {i} is a {type(part).__name__}, "
                                "not Demonstrations")
        first = parts[0]
        step = (first.state.shape[2:], first.state.dtype)
        for i, part in enumerate(parts[1:], start=1):
            if part.gamma != first.gamma:
                raise ValueError(f"Demonstrations.gamma differs: {first.gamma} in part 0, "
                                 f"{part.gamma} in part {i}")
            if part.device != first.device:
                raise ValueError(f"Demonstrations.action is on {first.device} in part 0, on "
                                 f"{part.device} in part {i}; move them to one device")
            if (part.state.shape[2:], part.state.dtype) != step:
                raise ValueError(f"Demonstrations.state: part 0 has steps of shape "
                                 f"{tuple(step[0])} {step[1]}, part {i} of shape "
                                 f"{tuple(part.state.shape[2:])} {part.state.dtype}")
        T = max(part.horizon for part in parts)

        def padded(x: Tensor) -> Tensor:
            if x.shape[1] == T:
                return x
            return torch.cat([x, x.new_zeros(x.shape[0], T - x.shape[1], *x.shape[2:])], 1)

        return Demonstrations(**{n: torch.cat([padded(getattr(p, n)) for p in parts])
                                 for n in DEMONSTRATION_FIELDS}, gamma=first.gamma)

    @classmethod
    def __torch_function__(cls, func, types, args=(), kwargs=None):
        """``torch.cat([d1, d2])`` (along episodes) is :meth:`cat`; other torch functions
        are not defined on demonstrations."""
        if func is not torch.cat:
            return NotImplemented
        kwargs = dict(kwargs or {})
        parts, *rest = args
        dim = rest[0] if rest else kwargs.pop("dim", 0)
        if dim != 0 or len(rest) > 1 or kwargs:
            raise ValueError("torch.cat of Demonstrations joins episodes (dim 0) and takes no "
                             f"other argument; got dim={dim!r}, {list(kwargs)}")
        return cls.cat(parts)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write to ``path``; see :func:`~neural_samm.data.save_demonstrations`."""
        from .files import save_demonstrations

        return save_demonstrations(self, path)

    @staticmethod
    def load(path: str | os.PathLike[str], *,
             device: torch.device | str | None = None) -> Demonstrations:
        """Read from ``path``; see :func:`~neural_samm.data.load_demonstrations`."""
        from .files import load_demonstrations

        return load_demonstrations(path, device=device)
