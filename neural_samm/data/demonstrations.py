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
"""

from __future__ import annotations

import os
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
        """Write to ``path``; see :func:`~neural_samm.data.save_demonstrations`."""
        from .files import save_demonstrations

        return save_demonstrations(self, path)

    @staticmethod
    def load(path: str | os.PathLike[str], *,
             device: torch.device | str | None = None) -> Demonstrations:
        """Read from ``path``; see :func:`~neural_samm.data.load_demonstrations`."""
        from .files import load_demonstrations

        return load_demonstrations(path, device=device)
