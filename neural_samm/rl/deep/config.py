"""The hyper-parameters of the deep loop: :class:`DQNConfig` and its presets.

:func:`config_dict` is the one place that turns a config into a plain dict (checkpoints,
the resume check, model cards read it), so swapping the dataclass for a schema model changes
one line.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

__all__ = ["LOSS_FUNCTIONS", "TARGET_UPDATES", "DQNConfig", "config_dict", "is_int", "is_num"]

LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")
TARGET_UPDATES = ("hard", "soft")


def is_int(v) -> bool:
    """An ``int`` that is not a ``bool``."""
    return isinstance(v, int) and not isinstance(v, bool)


def is_num(v) -> bool:
    """A finite ``int`` or ``float`` that is not a ``bool``."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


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
            if not is_int(v) or v < 1:
                bad(name, "an int >= 1")
        if not is_int(self.init_random_frames) or self.init_random_frames < 0:
            bad("init_random_frames", "an int >= 0")
        if self.init_random_frames % self.frames_per_batch:
            bad("init_random_frames", f"a multiple of frames_per_batch "
                                      f"({self.frames_per_batch})")
        if not is_num(self.lr) or self.lr <= 0:
            bad("lr", "a finite number > 0")
        if not is_num(self.gamma) or not 0.0 <= self.gamma <= 1.0:
            bad("gamma", "a number in [0, 1]")
        if not isinstance(self.double_dqn, bool):
            bad("double_dqn", "a bool")
        if self.loss_function not in LOSS_FUNCTIONS:
            bad("loss_function", f"one of {', '.join(LOSS_FUNCTIONS)}")
        if self.target_update not in TARGET_UPDATES:
            bad("target_update", f"one of {', '.join(TARGET_UPDATES)}")
        if not is_num(self.tau) or not 0.0 < self.tau <= 1.0:
            bad("tau", "a number in (0, 1]")
        for name in ("eps_start", "eps_end"):
            v = getattr(self, name)
            if not is_num(v) or not 0.0 <= v <= 1.0:
                bad(name, "a number in [0, 1]")
        if isinstance(self.hidden, list):  # e.g. from YAML
            object.__setattr__(self, "hidden", tuple(self.hidden))
        if (not isinstance(self.hidden, tuple) or not self.hidden
                or not all(is_int(h) and h >= 1 for h in self.hidden)):
            bad("hidden", "a non-empty tuple of ints >= 1, e.g. (256, 256)")
        if self.max_grad_norm is not None and (not is_num(self.max_grad_norm)
                                               or self.max_grad_norm <= 0):
            bad("max_grad_norm", "None or a finite number > 0")
        if self.checkpoint_every is not None:
            if not is_int(self.checkpoint_every) or self.checkpoint_every < 1:
                bad("checkpoint_every", "None or an int >= 1")
            if self.checkpoint_every % self.frames_per_batch:
                bad("checkpoint_every", f"None or a multiple of frames_per_batch "
                                        f"({self.frames_per_batch})")
        if not is_int(self.seed) or self.seed < 0:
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
        return DQNConfig(**{**config_dict(self), **changes})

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


def config_dict(cfg: DQNConfig) -> dict:
    """``cfg`` as a plain dict of its fields (``hidden`` stays a tuple)."""
    return asdict(cfg)
