"""What the deep loop records while it trains: counters, training episodes, losses and the
attack's effect on the agent (:class:`History`), their TensorBoard scalars, and what a run
returns (:class:`DQNResult`).

Episode returns are summed from the collector's batches (:meth:`History.add_episodes`):
each sub-env's running float32 sum of ``("next", "reward")``, step by step, read at a
``done`` step and reset there, which is the arithmetic of TorchRL's
:class:`~torchrl.envs.transforms.RewardSum` (the returns are the same, bit for bit;
``tests/test_dqn.py``). An episode cut at a checkpoint boundary never reaches ``done`` (the
boundary resets the env, :meth:`History.start_segment` the sums), so it is left out. Why
not RewardSum itself: as a transform it wraps a clean env in TorchRL's ``TransformedEnv``,
whose layer cost a third of a CartPole step (606 -> 817 us per
``step_and_maybe_reset`` on a loaded machine; 9.4 -> 13.8 ms CPU per 256-frame batch of
the clean grid); summing a batch here costs one small loop over its time steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDictBase
from torch import Tensor, nn

from .selection import Selection

if TYPE_CHECKING:
    from torchrl.modules import QValueActor

__all__ = ["DQNResult", "History", "attack_effect", "log_batch"]



@dataclass
class DQNResult:
    """What :func:`~neural_samm.rl.deep.train_dqn` returns.

    Attributes:
        q_network: the trained Q-network ``[..., *obs] -> [..., A]``.
        policy: the greedy actor (:class:`~torchrl.modules.QValueActor` over ``q_network``),
            a TensorDict module reading ``"observation"`` and writing ``"action"``.
        frames: frames collected in total (including those before a resume).
        episode_returns: ``[E]`` undiscounted returns of the training episodes that ended
            (by termination or truncation; episodes cut at checkpoint boundaries are left
            out), in order of completion.
        episode_successes: ``[E]`` bool, the episode ended with ``terminated`` (a grid's goal).
        episode_end_frames: ``[E]`` int64, the frame counter when each episode ended.
        losses: ``[U]`` mean loss of each training phase.
        loss_frames: ``[U]`` frame counter at each training phase.
        epsilon: exploration epsilon at the end.
        wall_seconds: wall time of this call (not of the run before a resume).
        frames_per_second: frames collected by this call / ``wall_seconds``.
        train_seconds: the part of ``wall_seconds`` spent in gradient updates (sampling,
            loss, optimiser, target update); the rest is collection and bookkeeping.
        attack: per-batch attack-effect history, ``{name: [N] tensor}`` (empty without a
            ``"clean_observation"`` key): ``q_abs_diff``, ``action_changed``,
            ``value_loss`` (see :func:`attack_effect`), and ``frames``.
        resumed_from: frames of the checkpoint resumed from (0 for a fresh run).
        eval_frames, eval_returns: ``[K]`` frame counter and mean greedy return of each
            evaluation (``DQNConfig.select_every``; empty without).
        selected_frames: the frame counter of the snapshot ``q_network`` holds, the best
            evaluated one (:mod:`~neural_samm.rl.deep.selection`); ``None``: the last.
        checkpoint_path: the last checkpoint written or read, if any.
    """

    q_network: nn.Module
    policy: QValueActor
    frames: int
    episode_returns: Tensor
    episode_successes: Tensor
    episode_end_frames: Tensor
    losses: Tensor
    loss_frames: Tensor
    epsilon: float
    wall_seconds: float
    frames_per_second: float
    train_seconds: float = 0.0
    attack: dict[str, Tensor] = field(default_factory=dict)
    resumed_from: int = 0
    eval_frames: Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.int64))
    eval_returns: Tensor = field(default_factory=lambda: torch.zeros(0))
    selected_frames: int | None = None
    checkpoint_path: Path | None = None


@dataclass
class History:
    """Counters and per-batch records of one training run (a checkpoint holds all but
    ``last_episodes`` and ``train_seconds``).

    Attributes:
        frames, updates: frames collected and gradient updates taken so far.
        returns, successes, end_frames: per batch, ``[E_b]`` undiscounted returns, whether
            the episode ended with ``terminated`` and the frame counter at its end.
        losses, loss_frames: mean loss of each training phase and the frame counter then.
        attack: attack-effect history (``q_abs_diff``, ``action_changed``, ``value_loss``,
            ``frames``), one entry per batch.
        selection: the greedy evaluations and the best snapshot
            (:class:`~neural_samm.rl.deep.selection.Selection`).
        last_episodes: ``(returns, successes)`` of the newest batch, or ``None`` when no
            episode ended in it.
        train_seconds: wall time spent in training phases by this call.
        running: ``[n_envs]`` float32, the reward summed so far in each sub-env's current
            episode (``None`` at the start of a segment).
    """

    frames: int = 0
    updates: int = 0
    returns: list[Tensor] = field(default_factory=list)
    successes: list[Tensor] = field(default_factory=list)
    end_frames: list[Tensor] = field(default_factory=list)
    losses: list[float] = field(default_factory=list)
    loss_frames: list[int] = field(default_factory=list)
    attack: dict[str, list[float]] = field(default_factory=dict)
    selection: Selection = field(default_factory=Selection)
    last_episodes: tuple[Tensor, Tensor] | None = None
    train_seconds: float = 0.0
    running: Tensor | None = None

    def start_segment(self) -> None:
        """The env was reset (the start of a run or a checkpoint boundary): the episodes
        under way are dropped."""
        self.running = None

    def add_episodes(self, data: TensorDictBase, n_envs: int) -> None:
        """Record the episodes that ended in a collector batch ``[*B, T]`` (``B`` flattened
        to ``n_envs``; sub-env by sub-env, in time order), collected after ``frames``."""
        nxt = data.get("next")
        done = nxt.get("done").reshape(n_envs, -1).cpu()
        reward = nxt.get("reward").reshape(n_envs, -1).to(device="cpu", dtype=torch.float32)
        running = (torch.zeros(n_envs, dtype=torch.float32) if self.running is None
                   else self.running)
        sums = torch.empty_like(reward)  # the episode's return so far, at every step
        for t in range(reward.shape[1]):
            running = running + reward[:, t]
            sums[:, t] = running
            running = running.masked_fill(done[:, t], 0.0)
        self.running = running
        self.last_episodes = None
        if not bool(done.any()):
            return
        rows, ts = done.nonzero(as_tuple=True)
        returns = sums[rows, ts]
        successes = nxt.get("terminated").reshape(n_envs, -1).cpu()[rows, ts]
        self.returns.append(returns)
        self.successes.append(successes)
        # the collector interleaves sub-envs: n_envs frames per time step
        self.end_frames.append(self.frames + (ts + 1) * n_envs)
        self.last_episodes = (returns, successes)

    def add_loss(self, loss: float) -> None:
        self.losses.append(loss)
        self.loss_frames.append(self.frames)

    def add_attack(self, effect: dict[str, float]) -> None:
        for k, v in effect.items():
            self.attack.setdefault(k, []).append(v)
        self.attack.setdefault("frames", []).append(float(self.frames))

    def episodes(self) -> tuple[Tensor, Tensor, Tensor]:
        """``(returns [E] float32, successes [E] bool, end_frames [E] int64)``."""
        def cat(xs, dtype):
            return torch.cat(xs).to(dtype) if xs else torch.zeros(0, dtype=dtype)
        return (cat(self.returns, torch.float32), cat(self.successes, torch.bool),
                cat(self.end_frames, torch.int64))

    def loss_tensors(self) -> tuple[Tensor, Tensor]:
        """``(losses [U] float32, loss_frames [U] int64)``."""
        return (torch.tensor(self.losses, dtype=torch.float32),
                torch.tensor(self.loss_frames, dtype=torch.int64))

    def attack_tensors(self) -> dict[str, Tensor]:
        return {k: torch.tensor(v) for k, v in self.attack.items()}


@torch.no_grad()
def attack_effect(q_network: nn.Module, data: TensorDictBase) -> dict[str, float] | None:
    """Effect of the observation attack on the agent over a batch, from
    ``"clean_observation"`` (o) vs ``"observation"`` (o~): mean |Q(o, a) - Q(o~, a)| over
    actions (``q_abs_diff``), the fraction of steps whose greedy action changed
    (``action_changed``), and the agent's own estimate of what the attack costs,
    ``Q(o, argmax Q(o)) - Q(o, argmax Q(o~))`` (``value_loss`` >= 0)."""
    if "clean_observation" not in data.keys():
        return None
    clean, shown = data.get("clean_observation"), data.get("observation")
    q_clean, q_shown = q_network(clean), q_network(shown)
    a_clean, a_shown = q_clean.argmax(-1), q_shown.argmax(-1)
    value_loss = q_clean.max(-1).values - q_clean.gather(-1, a_shown.unsqueeze(-1)).squeeze(-1)
    return {"q_abs_diff": float((q_clean - q_shown).abs().mean()),
            "action_changed": float((a_clean != a_shown).float().mean()),
            "value_loss": float(value_loss.mean())}


def log_batch(logger, history: History, epsilon: float, fps: float,
              effect: dict[str, float] | None) -> None:
    """TensorBoard scalars of one batch (step = frames collected)."""
    frames = history.frames
    if history.loss_frames and history.loss_frames[-1] == frames:
        logger.log_scalar("train/loss", history.losses[-1], step=frames)
    logger.log_scalar("train/epsilon", epsilon, step=frames)
    logger.log_scalar("train/fps", fps, step=frames)
    if history.last_episodes is not None:
        returns, successes = history.last_episodes
        logger.log_scalar("episode/return", float(returns.mean()), step=frames)
        logger.log_scalar("episode/success", float(successes.float().mean()), step=frames)
    if effect is not None:
        for k, v in effect.items():
            logger.log_scalar(f"attack/{k}", v, step=frames)
