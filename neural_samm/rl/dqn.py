"""Deep Q-learning in TorchRL with an observation adversary inside the training loop.

What it implements:

- DQN (Mnih et al., "Human-level control through deep reinforcement learning", Nature
  2015): an epsilon-greedy behaviour policy fills an experience-replay buffer; minibatches
  sampled uniformly from it train a Q-network towards ``r + gamma * max_a' Q_target(s', a')``
  with a delayed (target) copy of the network.
- Double DQN (van Hasselt, Guez & Silver, "Deep Reinforcement Learning with Double
  Q-learning", AAAI 2016): the bootstrap action is chosen by the online network and valued
  by the target network, ``r + gamma * Q_target(s', argmax_a' Q(s', a'))``
  (``DQNConfig.double_dqn``, on by default).

How it relates to the paper (``shared/paper/samm_irl.txt``): SAMM-IRL assumes an expert that
was trained *against* an adversary nu and acts on what it observes, a ~ pi(. | nu(s)),
while the world moves on the true state s. The paper's tabular experts are trained with
SARSA and its modification (Eq. 65-66, Appendix B.2.1; :func:`neural_samm.rl.sarsa`); this
module is the deep analogue for large or continuous observation spaces. The adversary is a
TorchRL :class:`~torchrl.envs.Transform` appended to the environment (built by
``adversary(q_network)``, e.g.
:func:`neural_samm.adversaries.env_attacks.observation_attack_factory`), so the agent
stores, learns from and acts on the *perturbed* observation, exactly the agent of an
SA-MDP; the critic adversary of Appendix B.2 (item 3) reads the learner's live Q-network in
the single-process collector. When the transform keeps ``"clean_observation"``, the loop
logs the attack's effect on the agent (how much it moves Q and how often it flips the greedy
action).

Pieces (TorchRL 0.15): :class:`~torchrl.collectors.Collector`,
:class:`~torchrl.data.TensorDictReplayBuffer` over a
:class:`~torchrl.data.LazyTensorStorage`, :class:`~torchrl.objectives.DQNLoss`
(``delay_value=True``), :class:`~torchrl.objectives.SoftUpdate` /
:class:`~torchrl.objectives.HardUpdate`, :class:`~torchrl.modules.QValueActor` and
:class:`~torchrl.modules.EGreedyModule`, TensorBoard via
:class:`~torchrl.record.loggers.tensorboard.TensorboardLogger`.

Checkpoints and exact resumption: every ``checkpoint_every`` frames the loop (1) writes,
when ``checkpoint_dir`` is given, an atomic checkpoint (``neural_samm.atomic.atomic_write``)
of tensors and plain numbers only, loadable with ``torch.load(..., weights_only=True)``:
online and target networks, optimiser, epsilon, counters, the replay buffer, the torch RNG
state, the states of the adversary's generators (``torch.Generator``) and the histories; and (2)
reseeds the environment with ``seed + frames`` and resets it. Step (2) runs whether or not
checkpoints are written, so an uninterrupted run and a run resumed from any checkpoint take
the same path by construction and end with bitwise-identical weights on the same machine
(CPU). The cost is one truncated episode per checkpoint interval (its transitions stay
valid: a cut episode is not marked done, so its last transition bootstraps).

Speed (``benchmarks/dqn.py``): the gradient phase samples all its minibatches in one call,
uses fused Adam and applies the target update without TorchRL's per-call bookkeeping (same
result); the collector skips trajectory ids and the buffer stores only the keys DQNLoss
reads. TorchRL costs ~0.35 ms per environment step at batch size 1, so batch the
environment (a batched ``GridEnv``, or a gymnasium ``SyncVectorEnv`` behind ``GymWrapper``
with ``autoreset_mode=SAME_STEP``) when collection dominates.

Examples:
    >>> from torchrl.envs import GymEnv
    >>> res = train_dqn(lambda: GymEnv("CartPole-v1"), DQNConfig.cartpole())  # doctest: +SKIP
    >>> ev = evaluate_policy(GymEnv("CartPole-v1"), res.policy, episodes=10)  # doctest: +SKIP
    >>> ev.mean_return  # doctest: +SKIP
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torch import Tensor, nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase, ExplorationType, Transform, set_exploration_type
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate

from ..atomic import atomic_write

__all__ = [
    "CHECKPOINT_NAME",
    "LOSS_FUNCTIONS",
    "OBS_KINDS",
    "TARGET_UPDATES",
    "DQNConfig",
    "DQNResult",
    "EvalResult",
    "evaluate_policy",
    "load_checkpoint",
    "make_q_network",
    "train_dqn",
]

LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")
TARGET_UPDATES = ("hard", "soft")
OBS_KINDS = ("auto", "vector", "image")
CHECKPOINT_NAME = "dqn_checkpoint.pt"
_CHECKPOINT_FORMAT = 1
# keys a transition needs in the replay buffer (DQNLoss reads nothing else)
_BUFFER_KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"),
                ("next", "done"), ("next", "terminated"), ("next", "truncated"))


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


# ----------------------------------------------------------------------------- config
@dataclass(frozen=True)
class DQNConfig:
    """Hyper-parameters of :func:`train_dqn` (DQN, Mnih et al. 2015; double DQN, van Hasselt
    et al. 2016). All counts are in environment frames unless they say "updates".

    Attributes:
        frames: total environment frames; rounded up to a whole number of batches.
        frames_per_batch: frames collected between two training phases (SB3's
            ``train_freq``); a multiple of the env's batch size.
        init_random_frames: frames of uniformly random actions before learning starts (SB3's
            ``learning_starts``); a multiple of ``frames_per_batch``.
        buffer_size: replay-buffer capacity (transitions).
        batch_size: minibatch size of one gradient update.
        updates_per_batch: gradient updates after each batch (SB3's ``gradient_steps``); the
            update-to-data ratio is ``updates_per_batch * batch_size / frames_per_batch``.
        lr: Adam learning rate.
        gamma: discount factor in [0, 1].
        double_dqn: use the double-DQN target (van Hasselt et al. 2016).
        loss_function: TD-error loss, one of ``"l2"``, ``"l1"``, ``"smooth_l1"`` (Huber).
        target_update: ``"hard"`` (copy every ``target_update_every`` updates, Mnih et al.)
            or ``"soft"`` (Polyak averaging with ``tau`` after every update).
        target_update_every: updates between hard copies (>= 1).
        tau: soft-update rate in (0, 1].
        eps_start, eps_end: epsilon of the epsilon-greedy behaviour policy, in [0, 1].
        eps_frames: frames over which epsilon decays linearly from start to end (>= 1).
        hidden: hidden layer widths of the Q-network (MLP, or the CNN's head).
        max_grad_norm: clip the gradient norm to this (``None``: no clipping).
        checkpoint_every: frames between checkpoint boundaries (a multiple of
            ``frames_per_batch``; ``None``: none). At each boundary the env is reseeded
            with ``seed + frames`` and reset, so resumed and uninterrupted runs agree.
        seed: seed of torch's RNG and of the environment.

    The defaults are :meth:`cartpole`'s (rl-baselines3-zoo's CartPole-v1 DQN) with a 50k
    frame budget.

    Raises:
        ValueError: naming the field and the allowed values.
    """

    frames: int = 50_000
    frames_per_batch: int = 256
    init_random_frames: int = 1024
    buffer_size: int = 100_000
    batch_size: int = 64
    updates_per_batch: int = 128
    lr: float = 2.3e-3
    gamma: float = 0.99
    double_dqn: bool = True
    loss_function: str = "smooth_l1"
    target_update: str = "hard"
    target_update_every: int = 128
    tau: float = 0.005
    eps_start: float = 1.0
    eps_end: float = 0.04
    eps_frames: int = 8_000
    hidden: tuple[int, ...] = (256, 256)
    max_grad_norm: float | None = 10.0
    checkpoint_every: int | None = 10_240
    seed: int = 0

    def __post_init__(self):
        def bad(name, allowed):
            raise ValueError(f"DQNConfig.{name} must be {allowed}; got {getattr(self, name)!r}")

        for name in ("frames", "frames_per_batch", "buffer_size", "batch_size",
                     "updates_per_batch", "target_update_every", "eps_frames"):
            v = getattr(self, name)
            if not _is_int(v) or v < 1:
                bad(name, "an int >= 1")
        if not _is_int(self.init_random_frames) or self.init_random_frames < 0:
            bad("init_random_frames", "an int >= 0")
        if self.init_random_frames % self.frames_per_batch:
            bad("init_random_frames", f"a multiple of frames_per_batch "
                                      f"({self.frames_per_batch})")
        if not _is_num(self.lr) or self.lr <= 0:
            bad("lr", "a finite number > 0")
        if not _is_num(self.gamma) or not 0.0 <= self.gamma <= 1.0:
            bad("gamma", "a number in [0, 1]")
        if not isinstance(self.double_dqn, bool):
            bad("double_dqn", "a bool")
        if self.loss_function not in LOSS_FUNCTIONS:
            bad("loss_function", f"one of {', '.join(LOSS_FUNCTIONS)}")
        if self.target_update not in TARGET_UPDATES:
            bad("target_update", f"one of {', '.join(TARGET_UPDATES)}")
        if not _is_num(self.tau) or not 0.0 < self.tau <= 1.0:
            bad("tau", "a number in (0, 1]")
        for name in ("eps_start", "eps_end"):
            v = getattr(self, name)
            if not _is_num(v) or not 0.0 <= v <= 1.0:
                bad(name, "a number in [0, 1]")
        if isinstance(self.hidden, list):  # e.g. from YAML
            object.__setattr__(self, "hidden", tuple(self.hidden))
        if (not isinstance(self.hidden, tuple) or not self.hidden
                or not all(_is_int(h) and h >= 1 for h in self.hidden)):
            bad("hidden", "a non-empty tuple of ints >= 1, e.g. (256, 256)")
        if self.max_grad_norm is not None and (not _is_num(self.max_grad_norm)
                                               or self.max_grad_norm <= 0):
            bad("max_grad_norm", "None or a finite number > 0")
        if self.checkpoint_every is not None:
            if not _is_int(self.checkpoint_every) or self.checkpoint_every < 1:
                bad("checkpoint_every", "None or an int >= 1")
            if self.checkpoint_every % self.frames_per_batch:
                bad("checkpoint_every", f"None or a multiple of frames_per_batch "
                                        f"({self.frames_per_batch})")
        if not _is_int(self.seed) or self.seed < 0:
            bad("seed", "an int >= 0")

    @property
    def total_frames(self) -> int:
        """``frames`` rounded up to whole batches: the frames :func:`train_dqn` collects."""
        return -(-self.frames // self.frames_per_batch) * self.frames_per_batch

    def replace(self, **changes) -> DQNConfig:
        """A copy with ``changes`` applied (validated again)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"DQNConfig has no field(s) {', '.join(sorted(unknown))}")
        return DQNConfig(**{**asdict(self), **changes})

    @classmethod
    def cartpole(cls, **overrides) -> DQNConfig:
        """rl-baselines3-zoo's tuned CartPole-v1 DQN (``hyperparams/dqn.yml``): lr 2.3e-3,
        batch 64, buffer 1e5, learning starts ~1k, gamma 0.99, train every 256 frames with
        128 gradient steps, target copied before each training phase, epsilon 1 -> 0.04
        over 16% of 50k frames, MLP [256, 256], Huber loss, gradient norm <= 10 (SB3's
        defaults). ``learning_starts`` is 1024 here (a multiple of the batch)."""
        base = dict(frames=50_000, frames_per_batch=256, init_random_frames=1024,
                    buffer_size=100_000, batch_size=64, updates_per_batch=128, lr=2.3e-3,
                    gamma=0.99, double_dqn=True, loss_function="smooth_l1",
                    target_update="hard", target_update_every=128, eps_start=1.0,
                    eps_end=0.04, eps_frames=8_000, hidden=(256, 256), max_grad_norm=10.0,
                    checkpoint_every=10_240)
        return cls(**{**base, **overrides})

    @classmethod
    def grid(cls, **overrides) -> DQNConfig:
        """For the batched 5 x 5 grid (:class:`~neural_samm.samdp.GridEnv` with 16 sub-envs,
        coords or image observations): 20k frames, gamma 0.9 (the paper's, Table 3),
        batches of 256 frames with 32 updates of 128 (utd 16), soft target (tau 0.02),
        epsilon 1 -> 0.05 over 6k frames, MLP [64, 64]."""
        base = dict(frames=20_480, frames_per_batch=256, init_random_frames=512,
                    buffer_size=50_000, batch_size=128, updates_per_batch=32, lr=1e-3,
                    gamma=0.9, double_dqn=True, loss_function="smooth_l1",
                    target_update="soft", tau=0.02, target_update_every=1, eps_start=1.0,
                    eps_end=0.05, eps_frames=6_144, hidden=(64, 64), max_grad_norm=10.0,
                    checkpoint_every=5_120)
        return cls(**{**base, **overrides})


# ----------------------------------------------------------------------------- networks
class _MLPQNetwork(nn.Module):
    """``[..., D] -> [..., A]`` Q-values; integer inputs are cast to float."""

    def __init__(self, in_dim: int, num_actions: int, hidden: Sequence[int]):
        super().__init__()
        layers, width = [], in_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, num_actions))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: Tensor) -> Tensor:
        return self.net(obs if obs.is_floating_point() else obs.float())


class _ConvQNetwork(nn.Module):
    """``[..., C, H, W] -> [..., A]``: two 3x3 conv layers (32 channels, padding 1, ReLU)
    and an MLP head over the flattened feature map."""

    def __init__(self, in_shape: Sequence[int], num_actions: int, hidden: Sequence[int],
                 channels: int = 32):
        super().__init__()
        c, h, w = in_shape
        self.in_shape = tuple(in_shape)
        self.conv = nn.Sequential(nn.Conv2d(c, channels, 3, padding=1), nn.ReLU(),
                                  nn.Conv2d(channels, channels, 3, padding=1), nn.ReLU(),
                                  nn.Flatten())
        self.head = _MLPQNetwork(channels * h * w, num_actions, hidden)

    def forward(self, obs: Tensor) -> Tensor:
        lead = obs.shape[:-3]
        x = obs if obs.is_floating_point() else obs.float()
        x = self.conv(x.reshape(-1, *self.in_shape))
        return self.head(x).reshape(*lead, -1)


def make_q_network(obs_shape: Sequence[int] | torch.Size | object, num_actions: int,
                   hidden: Sequence[int] = (256, 256), obs_kind: str = "auto") -> nn.Module:
    """The Q-network Q(o, .) of DQN (Mnih et al. 2015): a plain ``nn.Module`` mapping
    observations to action values, ``[..., *obs] -> [..., A]``.

    Args:
        obs_shape: the *unbatched* observation shape, or a TorchRL spec (its ``.shape``).
            ``[D]`` for vector observations, ``[C, H, W]`` for images.
        num_actions: number of discrete actions A (>= 1).
        hidden: hidden widths of the MLP (for images: of the head after the convolutions).
        obs_kind: ``"vector"`` (MLP), ``"image"`` (two 3x3 conv layers + MLP head, as a small
            version of the Nature-DQN torso) or ``"auto"`` (image for 3-d shapes, else
            vector).

    Raises:
        ValueError: for a bad shape, kind, action count or hidden widths.
    """
    shape = getattr(obs_shape, "shape", obs_shape)
    try:
        shape = tuple(int(s) for s in shape)
    except TypeError:
        raise ValueError(f"obs_shape must be a shape (sequence of ints) or a spec; "
                         f"got {obs_shape!r}") from None
    if obs_kind not in OBS_KINDS:
        raise ValueError(f"obs_kind must be one of {', '.join(OBS_KINDS)}; got {obs_kind!r}")
    if not _is_int(num_actions) or num_actions < 1:
        raise ValueError(f"num_actions must be an int >= 1; got {num_actions!r}")
    hidden = tuple(hidden)
    if not hidden or not all(_is_int(h) and h >= 1 for h in hidden):
        raise ValueError(f"hidden must be a non-empty sequence of ints >= 1; got {hidden!r}")
    if obs_kind == "auto":
        obs_kind = "image" if len(shape) == 3 else "vector"
    if obs_kind == "image":
        if len(shape) != 3 or min(shape) < 1:
            raise ValueError(f"obs_kind 'image' needs obs_shape [C, H, W]; got {list(shape)}")
        return _ConvQNetwork(shape, num_actions, hidden)
    if len(shape) != 1 or shape[0] < 1:
        raise ValueError(f"obs_kind 'vector' needs obs_shape [D]; got {list(shape)} (for a "
                         f"scalar state index use a one-hot or coords observation)")
    return _MLPQNetwork(shape[0], num_actions, hidden)


# ----------------------------------------------------------------------------- results
@dataclass
class DQNResult:
    """What :func:`train_dqn` returns.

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
            ``value_loss`` (see :func:`train_dqn`), and ``frames``.
        resumed_from: frames of the checkpoint resumed from (0 for a fresh run).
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
    checkpoint_path: Path | None = None


@dataclass
class EvalResult:
    """What :func:`evaluate_policy` returns: ``mean_return`` / ``std_return`` (population)
    of the undiscounted returns, ``success_rate`` (fraction of episodes ended by
    ``terminated``, i.e. reaching the goal of a grid), and ``returns [E]``,
    ``lengths [E]``, ``successes [E]``."""

    mean_return: float
    std_return: float
    success_rate: float
    returns: Tensor
    lengths: Tensor
    successes: Tensor


# ----------------------------------------------------------------------------- helpers
class _EpisodeTracker:
    """Running undiscounted returns of every sub-env across batches ``[*B, T]``."""

    def __init__(self, n_envs: int):
        self.running = torch.zeros(n_envs, dtype=torch.float64)
        self.returns: list[Tensor] = []
        self.successes: list[Tensor] = []
        self.end_frames: list[Tensor] = []
        self.last: tuple[Tensor, Tensor] | None = None  # (returns, successes) of the last batch

    def reset(self) -> None:
        self.running.zero_()

    def update(self, data: TensorDictBase, n_envs: int, frames_before: int) -> None:
        """Consume a collector batch shaped ``[*B, T]`` (``B`` flattened to ``n_envs``)."""
        reward = data.get(("next", "reward")).reshape(n_envs, -1).to(torch.float64)
        done = data.get(("next", "done")).reshape(n_envs, -1)
        term = data.get(("next", "terminated")).reshape(n_envs, -1)
        T = reward.shape[1]
        self.last = None
        csum = reward.cumsum(1) + self.running.unsqueeze(1)  # [N, T] return so far
        if bool(done.any()):
            rows, ts = done.nonzero(as_tuple=True)  # row-major: chronological per row
            ends = csum[rows, ts]
            prev = torch.zeros_like(ends)
            same = rows[1:] == rows[:-1]
            prev[1:] = torch.where(same, ends[:-1], torch.zeros_like(ends[:-1]))
            self.returns.append((ends - prev).to(torch.float32))
            self.successes.append(term[rows, ts])
            self.last = (self.returns[-1], self.successes[-1])
            # frame index: the collector interleaves sub-envs, n_envs frames per time step
            self.end_frames.append(frames_before + (ts + 1) * n_envs)
            last = torch.full((n_envs,), -1, dtype=torch.long)
            last.scatter_reduce_(0, rows, ts, reduce="amax")
            base = torch.where(last >= 0, csum.gather(1, last.clamp(min=0).unsqueeze(1))
                               .squeeze(1), torch.zeros_like(self.running))
            self.running = csum[:, T - 1] - base
        else:
            self.running = csum[:, T - 1].clone()

    def tensors(self) -> tuple[Tensor, Tensor, Tensor]:
        def cat(xs, dtype):
            return torch.cat(xs).to(dtype) if xs else torch.zeros(0, dtype=dtype)
        return (cat(self.returns, torch.float32), cat(self.successes, torch.bool),
                cat(self.end_frames, torch.int64))

    def load(self, returns: Tensor, successes: Tensor, end_frames: Tensor) -> None:
        self.returns, self.successes, self.end_frames = [returns], [successes], [end_frames]


@torch.no_grad()
def _attack_effect(q_network: nn.Module, data: TensorDictBase) -> dict[str, float] | None:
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


def _generators_of(transform: Transform) -> list[torch.Generator]:
    """The ``torch.Generator`` attributes of an adversary transform, of the transforms of a
    ``Compose`` and of their ``attack`` objects, in a fixed order: their states go into the
    checkpoint so a stochastic adversary resumes exactly too."""
    found: list[torch.Generator] = []
    stack = list(getattr(transform, "transforms", [])) or [transform]
    for t in stack:
        for obj in (t, getattr(t, "attack", None)):
            if obj is None:
                continue
            for name in sorted(vars(obj)):
                value = vars(obj)[name]
                if isinstance(value, torch.Generator) and value.device.type == "cpu":
                    found.append(value)
    return found


def _num_actions(spec) -> int:
    space = getattr(spec, "space", None)
    n = getattr(space, "n", None)
    if n is None:
        raise ValueError(f"DQN needs a discrete action spec (OneHot or Categorical); got "
                         f"{type(spec).__name__}")
    return int(n)


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Load a :func:`train_dqn` checkpoint with ``torch.load(..., weights_only=True)``.

    Returns the dict: ``format``, ``config`` (the :class:`DQNConfig` as a dict), ``frames``,
    ``updates``, ``loss`` (DQNLoss state: online and target parameters), ``q_network``,
    ``optimizer``, ``egreedy``, ``replay_buffer``, ``rng_torch``, ``rng_cuda`` (a list, empty
    on CPU), ``rng_adversary`` (the adversary's generator states), ``history`` (tensors) and
    ``attack`` (tensors). Everything is a tensor or a plain Python number/string/container.
    """
    return torch.load(Path(path), map_location=map_location, weights_only=True)


# ----------------------------------------------------------------------------- training
def train_dqn(env_fn: Callable[[], EnvBase], config: DQNConfig | None = None, *,
              adversary: Callable[[nn.Module], Transform] | None = None,
              log_dir: str | Path | None = None, checkpoint_dir: str | Path | None = None,
              resume: bool = False, progress: bool = True, stop_after_frames: int | None = None,
              obs_kind: str = "auto", device: str | torch.device = "cpu",
              init_q_network: nn.Module | None = None) -> DQNResult:
    """Train a (double) DQN (Mnih et al. 2015; van Hasselt et al. 2016) with TorchRL,
    optionally against an observation adversary that reads the learner's live Q-network.

    Loop: a :class:`~torchrl.collectors.Collector` runs the epsilon-greedy policy
    (``init_random_frames`` of uniform actions first) for ``frames_per_batch`` frames; the
    transitions go to the replay buffer; then ``updates_per_batch`` minibatches of
    ``batch_size`` are drawn uniformly (in one sampling call per phase, the same
    distribution as one call per update since the buffer does not change in between) and
    each takes an Adam step on :class:`~torchrl.objectives.DQNLoss`, followed by the target
    update. Epsilon decays by the frames collected (``EGreedyModule.step``).

    Args:
        env_fn: builds the environment (a TorchRL ``EnvBase``, batched or not) with an
            ``"observation"`` key and a discrete action spec. It is called once, after
            ``torch.manual_seed(config.seed)``; the loop then seeds it with
            ``env.set_seed(config.seed + frames)`` at the start and at every checkpoint
            boundary (a seed passed to the env itself is overridden).
        config: hyper-parameters (default ``DQNConfig()``).
        adversary: ``q_network -> Transform``; the transform is appended to the env, so the
            agent acts on, stores and learns from the perturbed ``"observation"``. A
            transform that keeps ``"clean_observation"`` enables the attack-effect logs.
        log_dir: TensorBoard folder (an experiment ``dqn`` inside it), or ``None``.
            Scalars: ``train/loss``, ``train/epsilon``, ``train/fps``,
            ``episode/return``, ``episode/success``, ``attack/q_abs_diff``,
            ``attack/action_changed``, ``attack/value_loss``.
        checkpoint_dir: folder of the checkpoint ``dqn_checkpoint.pt`` (overwritten
            atomically every ``config.checkpoint_every`` frames), or ``None``.
        resume: continue from ``checkpoint_dir``'s checkpoint when there is one (the config
            must match it except for ``frames``); the result equals that of an
            uninterrupted run.
        progress: show a tqdm bar.
        stop_after_frames: stop at the first checkpoint boundary at or after this many
            frames (after writing the checkpoint), to simulate an interruption.
        obs_kind: Q-network kind for :func:`make_q_network`.
        device: where the networks and the replay buffer live.
        init_q_network: warm start: a Q-network of the same architecture whose weights the
            new network (and its target) start from (e.g. the previous iteration's of
            SAMM-IRL's deep inner solver). Ignored when resuming from a checkpoint.

    Returns:
        :class:`DQNResult`.

    Raises:
        ValueError: bad arguments, an env without a discrete action spec or
            ``"observation"``, or a checkpoint that does not match ``config``.
    """
    from tqdm.auto import tqdm

    cfg = DQNConfig() if config is None else config
    if not isinstance(cfg, DQNConfig):
        raise ValueError(f"config must be a DQNConfig, got {type(cfg).__name__}")
    if resume and checkpoint_dir is None:
        raise ValueError("resume=True needs checkpoint_dir")
    if stop_after_frames is not None and (not _is_int(stop_after_frames)
                                          or stop_after_frames < 1):
        raise ValueError(f"stop_after_frames must be None or an int >= 1; "
                         f"got {stop_after_frames!r}")
    device = torch.device(device)
    ckpt_path = None if checkpoint_dir is None else Path(checkpoint_dir) / CHECKPOINT_NAME
    saved = load_checkpoint(ckpt_path, device) if (resume and ckpt_path.exists()) else None
    if saved is not None:
        _check_saved_config(saved, cfg)

    torch.manual_seed(cfg.seed)
    env = env_fn()
    if not isinstance(env, EnvBase):
        raise ValueError(f"env_fn must return a TorchRL EnvBase, got {type(env).__name__}")
    n_envs = max(1, env.batch_size.numel())
    if cfg.frames_per_batch % n_envs:
        raise ValueError(f"DQNConfig.frames_per_batch ({cfg.frames_per_batch}) must be a "
                         f"multiple of the env's batch size ({n_envs})")
    if "observation" not in env.observation_spec.keys():
        raise ValueError(f"the env needs an 'observation' key; it has "
                         f"{list(env.observation_spec.keys())}")
    action_spec = env.action_spec_unbatched
    obs_shape = env.observation_spec["observation"].shape[env.batch_dims:]
    q_network = make_q_network(obs_shape, _num_actions(action_spec), cfg.hidden,
                               obs_kind).to(device)
    if init_q_network is not None:
        try:
            q_network.load_state_dict(init_q_network.state_dict())
        except RuntimeError as exc:
            raise ValueError(f"init_q_network does not match the Q-network of this env and "
                             f"config: {exc}") from None
    adversary_rngs: list[torch.Generator] = []
    if adversary is not None:
        transform = adversary(q_network)
        if not isinstance(transform, Transform):
            raise ValueError(f"adversary(q_network) must return a TorchRL Transform; got "
                             f"{type(transform).__name__}")
        env = env.append_transform(transform)
        adversary_rngs = _generators_of(transform)

    actor = QValueActor(q_network, in_keys=["observation"], spec=action_spec)
    egreedy = EGreedyModule(action_spec, eps_init=cfg.eps_start, eps_end=cfg.eps_end,
                            annealing_num_steps=cfg.eps_frames).to(device)
    explore = TensorDictSequential(actor, egreedy)
    loss_module = DQNLoss(actor, loss_function=cfg.loss_function, delay_value=True,
                          double_dqn=cfg.double_dqn, action_space=action_spec)
    loss_module.make_value_estimator(gamma=cfg.gamma)
    params = list(loss_module.parameters())
    # fused Adam (torch >= 2.4 on CPU and CUDA): the same update rule in one kernel per
    # tensor, ~3x cheaper than the per-tensor loop for these small networks
    optimizer = torch.optim.Adam(params, lr=cfg.lr, fused=device.type in ("cpu", "cuda"))
    updater = _TargetUpdate(loss_module, cfg)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=device))
    tracker = _EpisodeTracker(n_envs)
    losses: list[float] = []
    loss_frames: list[int] = []
    attack_hist: dict[str, list[float]] = {}
    frames, updates = 0, 0
    if saved is not None:
        loss_module.load_state_dict(saved["loss"])
        optimizer.load_state_dict(saved["optimizer"])
        egreedy.load_state_dict(saved["egreedy"])
        buffer.load_state_dict(saved["replay_buffer"])
        frames, updates = int(saved["frames"]), int(saved["updates"])
        h = saved["history"]
        tracker.load(h["returns"], h["successes"], h["end_frames"])
        losses, loss_frames = h["losses"].tolist(), h["loss_frames"].tolist()
        attack_hist = {k: v.tolist() for k, v in saved["attack"].items()}
    resumed_from = frames

    def checkpoint() -> None:
        returns, successes, end_frames = tracker.tensors()
        state = {
            "format": _CHECKPOINT_FORMAT,
            "config": asdict(cfg),
            "frames": frames,
            "updates": updates,
            "loss": loss_module.state_dict(),
            "q_network": q_network.state_dict(),
            "optimizer": optimizer.state_dict(),
            "egreedy": egreedy.state_dict(),
            "replay_buffer": buffer.state_dict(),
            "rng_torch": torch.get_rng_state(),
            "rng_cuda": (torch.cuda.get_rng_state_all() if device.type == "cuda" else []),
            "rng_adversary": [g.get_state() for g in adversary_rngs],
            "history": {"returns": returns, "successes": successes, "end_frames": end_frames,
                        "losses": torch.tensor(losses, dtype=torch.float32),
                        "loss_frames": torch.tensor(loss_frames, dtype=torch.int64)},
            "attack": {k: torch.tensor(v) for k, v in attack_hist.items()},
        }
        atomic_write(ckpt_path, lambda fh: torch.save(state, fh), binary=True)

    total = cfg.total_frames
    logger = None
    if log_dir is not None:
        from torchrl.record.loggers.tensorboard import TensorboardLogger
        logger = TensorboardLogger(exp_name="dqn", log_dir=str(log_dir))

    t0 = time.perf_counter()
    train_seconds = 0.0
    remaining = total - frames
    if remaining > 0:
        random_left = max(0, cfg.init_random_frames - frames)
        collector = Collector(env, explore, frames_per_batch=cfg.frames_per_batch,
                              total_frames=remaining, init_random_frames=random_left or None,
                              policy_device=device, storing_device=device,
                              track_traj_ids=False,  # unused here; ~15% of a CartPole step
                              auto_register_policy_transforms=False)
        if saved is not None:
            torch.set_rng_state(saved["rng_torch"].cpu())
            if saved["rng_cuda"]:
                torch.cuda.set_rng_state_all([t.cpu() for t in saved["rng_cuda"]])
            if len(saved["rng_adversary"]) != len(adversary_rngs):
                raise ValueError(f"the checkpoint holds {len(saved['rng_adversary'])} "
                                 f"adversary generator states, the adversary has "
                                 f"{len(adversary_rngs)}: not the same adversary")
            for g, st in zip(adversary_rngs, saved["rng_adversary"], strict=True):
                g.set_state(st.cpu())

        def boundary() -> None:
            # reseed and reset the env: both the resumed and the uninterrupted run do this
            collector.set_seed(cfg.seed + frames, static_seed=True)
            collector.reset()
            tracker.reset()

        boundary()
        learn_from = max(cfg.init_random_frames, cfg.batch_size)
        bar = tqdm(total=total, initial=frames, disable=not progress, unit="frame",
                   desc="dqn", dynamic_ncols=True)
        t_batch = time.perf_counter()
        try:
            for data in collector:
                n = data.numel()
                tracker.update(data, n_envs, frames)
                frames += n
                egreedy.step(n)
                effect = _attack_effect(q_network, data)
                buffer.extend(data.select(*_BUFFER_KEYS).reshape(-1))
                if frames >= learn_from:
                    t_train = time.perf_counter()
                    mean_loss = _train_phase(loss_module, optimizer, updater, buffer, params,
                                             cfg, updates)
                    updates += cfg.updates_per_batch
                    train_seconds += time.perf_counter() - t_train
                    losses.append(mean_loss)
                    loss_frames.append(frames)
                if effect is not None:
                    for k, v in effect.items():
                        attack_hist.setdefault(k, []).append(v)
                    attack_hist.setdefault("frames", []).append(float(frames))
                now = time.perf_counter()
                fps = n / max(now - t_batch, 1e-9)
                t_batch = now
                if logger is not None:
                    _log_batch(logger, frames, losses, loss_frames, egreedy, fps, tracker,
                               effect)
                bar.update(n)
                if progress and tracker.returns:
                    bar.set_postfix(ret=f"{float(tracker.returns[-1].mean()):.2f}",
                                    eps=f"{float(egreedy.eps):.3f}", refresh=False)
                if (cfg.checkpoint_every is not None and frames % cfg.checkpoint_every == 0
                        and frames < total):
                    if ckpt_path is not None:
                        checkpoint()
                    if stop_after_frames is not None and frames >= stop_after_frames:
                        break
                    boundary()
        finally:
            bar.close()
            collector.shutdown(close_env=False)
    if ckpt_path is not None and frames >= total and frames > resumed_from:
        checkpoint()
    wall = time.perf_counter() - t0
    if logger is not None:
        logger.experiment.flush()
    returns, successes, end_frames = tracker.tensors()
    return DQNResult(
        q_network=q_network, policy=QValueActor(q_network, in_keys=["observation"],
                                                spec=action_spec),
        frames=frames, episode_returns=returns, episode_successes=successes,
        episode_end_frames=end_frames, losses=torch.tensor(losses, dtype=torch.float32),
        loss_frames=torch.tensor(loss_frames, dtype=torch.int64), epsilon=float(egreedy.eps),
        wall_seconds=wall, frames_per_second=(frames - resumed_from) / max(wall, 1e-9),
        train_seconds=train_seconds,
        attack={k: torch.tensor(v) for k, v in attack_hist.items()},
        resumed_from=resumed_from,
        checkpoint_path=ckpt_path if ckpt_path is not None and ckpt_path.exists() else None)


class _TargetUpdate:
    """The target-network update of DQN, with TorchRL's updaters' semantics at a lower cost.

    ``"hard"`` (Mnih et al. 2015): copy the online parameters into the target every
    ``target_update_every`` gradient updates, i.e. what ``HardUpdate(loss,
    value_network_update_interval=N).step()`` after each update does; here a
    ``HardUpdate(loss, value_network_update_interval=1)`` is stepped only when a copy is
    due (its per-call bookkeeping costs about as much as an Adam step).
    ``"soft"`` (Polyak averaging, tau): the ``lerp_`` of ``SoftUpdate._step`` applied to all
    parameters in one fused ``torch._foreach_lerp_`` call; bitwise the same result as
    ``SoftUpdate(loss, tau=tau).step()`` (tested).
    """

    def __init__(self, loss_module: DQNLoss, cfg: DQNConfig):
        self.kind, self.every, self.tau = cfg.target_update, cfg.target_update_every, cfg.tau
        if self.kind == "soft":
            self.updater = SoftUpdate(loss_module, tau=cfg.tau)
            keys = list(self.updater._sources.keys(True, True))
            self._src = [self.updater._sources.get(k).data for k in keys]
            self._tgt = [self.updater._targets.get(
                ("target_" + k[0], *k[1:]) if isinstance(k, tuple) else "target_" + k).data
                for k in keys]
        else:
            self.updater = HardUpdate(loss_module, value_network_update_interval=1)

    @torch.no_grad()
    def step(self, updates_done: int) -> None:
        """Call after each gradient update; ``updates_done`` counts them, this one included."""
        if self.kind == "soft":
            torch._foreach_lerp_(self._tgt, self._src, self.tau)
        elif updates_done % self.every == 0:
            self.updater.step()


def _train_phase(loss_module: DQNLoss, optimizer: torch.optim.Optimizer, updater: _TargetUpdate,
                 buffer: TensorDictReplayBuffer, params: list[Tensor], cfg: DQNConfig,
                 updates_before: int) -> float:
    """``updates_per_batch`` Adam steps on DQNLoss (Mnih et al. 2015), each followed by the
    target update; returns the mean loss. One sampling call draws all minibatches."""
    big = buffer.sample(cfg.batch_size * cfg.updates_per_batch)
    total = torch.zeros(())
    for i, batch in enumerate(big.split(cfg.batch_size)):
        loss = loss_module(batch)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
        optimizer.step()
        updater.step(updates_before + i + 1)
        total += loss.detach()
    return float(total) / cfg.updates_per_batch


def _log_batch(logger, frames, losses, loss_frames, egreedy, fps, tracker, effect) -> None:
    """TensorBoard scalars of one batch (step = frames collected)."""
    if loss_frames and loss_frames[-1] == frames:
        logger.log_scalar("train/loss", losses[-1], step=frames)
    logger.log_scalar("train/epsilon", float(egreedy.eps), step=frames)
    logger.log_scalar("train/fps", fps, step=frames)
    if tracker.last is not None:
        returns, successes = tracker.last
        logger.log_scalar("episode/return", float(returns.mean()), step=frames)
        logger.log_scalar("episode/success", float(successes.float().mean()), step=frames)
    if effect is not None:
        for k, v in effect.items():
            logger.log_scalar(f"attack/{k}", v, step=frames)


def _check_saved_config(saved: dict, cfg: DQNConfig) -> None:
    if saved.get("format") != _CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint format {saved.get('format')!r} is not supported "
                         f"(expected {_CHECKPOINT_FORMAT})")
    now = asdict(cfg)
    old = saved["config"]
    diff = sorted(k for k in now if k != "frames" and _norm(old.get(k)) != _norm(now[k]))
    if diff:
        raise ValueError("the checkpoint was written with a different config: "
                         + ", ".join(f"{k}={old.get(k)!r} (now {now[k]!r})" for k in diff))


def _norm(v):
    return tuple(v) if isinstance(v, list) else v


# ----------------------------------------------------------------------------- evaluation
@torch.no_grad()
def evaluate_policy(env: EnvBase, policy: Callable[[TensorDictBase], TensorDictBase],
                    episodes: int = 10, *, max_steps: int = 100_000,
                    seed: int | None = None) -> EvalResult:
    """Roll out ``policy`` (deterministic exploration, e.g. :attr:`DQNResult.policy`) for
    ``episodes`` whole episodes and summarise their undiscounted returns.

    On a batched env every sub-env contributes its first ``ceil(episodes / B)`` episodes
    (so the sample is not biased towards short episodes); the first ``episodes`` of those
    are kept, sub-env by sub-env. Success is an episode that ended with ``terminated``
    (a grid's goal; for CartPole termination is failure).

    Args:
        env: TorchRL environment (with its adversary transform, if any).
        policy: TensorDict module writing ``"action"``.
        episodes: number of episodes (>= 1).
        max_steps: safety cap on steps per sub-env; exceeding it raises.
        seed: reseed the env first (``env.set_seed``), or ``None``.

    Returns:
        :class:`EvalResult`.

    Raises:
        ValueError: bad ``episodes``/``max_steps``; RuntimeError if episodes do not end.
    """
    if not _is_int(episodes) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1; got {episodes!r}")
    if not _is_int(max_steps) or max_steps < 1:
        raise ValueError(f"max_steps must be an int >= 1; got {max_steps!r}")
    if seed is not None:
        env.set_seed(seed)
    n_envs = max(1, env.batch_size.numel())
    per_env = -(-episodes // n_envs)
    running = torch.zeros(n_envs, dtype=torch.float64)
    length = torch.zeros(n_envs, dtype=torch.int64)
    got: list[list[tuple[float, int, bool]]] = [[] for _ in range(n_envs)]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        for _ in range(max_steps):
            td = policy(td)
            td, td_next = env.step_and_maybe_reset(td)
            nxt = td.get("next")
            running += nxt.get("reward").reshape(n_envs).to(torch.float64)
            length += 1
            done = nxt.get("done").reshape(n_envs)
            if bool(done.any()):
                term = nxt.get("terminated").reshape(n_envs)
                for i in done.nonzero().flatten().tolist():
                    if len(got[i]) < per_env:
                        got[i].append((float(running[i]), int(length[i]), bool(term[i])))
                running[done] = 0.0
                length[done] = 0
            if all(len(g) >= per_env for g in got):
                break
            td = td_next
        else:
            raise RuntimeError(f"evaluate_policy: episodes did not end within {max_steps} "
                               f"steps per sub-env")
    flat = [e for g in got for e in g][:episodes]
    returns = torch.tensor([e[0] for e in flat], dtype=torch.float32)
    lengths = torch.tensor([e[1] for e in flat], dtype=torch.int64)
    successes = torch.tensor([e[2] for e in flat], dtype=torch.bool)
    return EvalResult(mean_return=float(returns.mean()),
                      std_return=float(returns.std(unbiased=False)),
                      success_rate=float(successes.float().mean()), returns=returns,
                      lengths=lengths, successes=successes)
