"""DQN hyper-parameters (:class:`DQNConfig`, with its presets) and the ``dqn`` section.

:class:`DQNConfig` is what :func:`neural_samm.rl.deep.train_dqn` trains with (DQN, Mnih et
al. 2015; double DQN, van Hasselt et al. 2016). The ``dqn`` section of an experiment
(:data:`DQNSectionConfig`) is a ``preset`` (``grid`` / ``cartpole``; ``auto``: by
``env.kind``), every :class:`DQNConfig` field but ``seed`` (``null``: the preset's value;
the DQN's seed is the experiment's) and the train-expert job's own keys.
"""

from __future__ import annotations

from collections.abc import Mapping
from itertools import pairwise
from types import MappingProxyType
from typing import Annotated, Any, ClassVar, Literal, get_args

from pydantic import Field, ValidationInfo, create_model, field_validator, model_validator
from pydantic_core import PydanticCustomError

from .base import ConfigModel
from .errors import Issues
from .fields import (
    MAX_EPISODES,
    MAX_LAYERS,
    MAX_PARAMETERS,
    MAX_STEPS,
    Bool,
    Float,
    NonNegInt,
    PosInt,
    listed,
)

__all__ = ["BALL_REGULARISERS", "DQN_GRID_OBS", "DQN_PRESETS", "LOSS_FUNCTIONS",
           "MAX_BUFFER_BYTES", "MAX_DQN_FRAMES", "MAX_Q_PARAMETERS", "PRESETS", "ROBUST_KINDS",
           "TARGET_UPDATES", "DQNConfig", "DQNSectionConfig"]

LossFunction = Literal["l2", "l1", "smooth_l1"]
LOSS_FUNCTIONS: tuple[str, ...] = get_args(LossFunction)
Robust = Literal["none", "sa_pgd", "sa_ibp", "sa_set"]
#: the ``robust`` settings whose hinge is over an L-inf ball of continuous observations
BALL_REGULARISERS = ("sa_pgd", "sa_ibp")
ROBUST_KINDS: tuple[str, ...] = get_args(Robust)
TargetUpdate = Literal["hard", "soft"]
TARGET_UPDATES: tuple[str, ...] = get_args(TargetUpdate)
#: Hyper-parameter presets of deep experts (``dqn.preset``).
DQNPreset = Literal["auto", "grid", "cartpole"]
DQN_PRESETS: tuple[str, ...] = get_args(DQNPreset)
#: Observations a deep grid expert can read (``dqn.obs``).
DQNGridObs = Literal["coords", "image"]
DQN_GRID_OBS: tuple[str, ...] = get_args(DQNGridObs)
Probability = Annotated[Float, Field(ge=0, le=1)]

# Upper bounds of what a deep expert may ask for: about a day of the 2-core, 24 GiB machine
# the project is measured on (docs/reliability.md, "Resume and checkpoints"). The grid preset
# collects and learns ~3,000 frames/s on one core (models/grid_critic_dqn: 20,480 frames in
# 6.3 s), one phase of 32 updates of 128 samples ~57 ms (~7e4 samples/s, rl/deep/learner.py).
#: the largest Q-network a config or a model card may ask for (200 MB of float32 weights),
#: and its most hidden layers: the package's network limits (config/fields.py)
MAX_Q_PARAMETERS = MAX_PARAMETERS
MAX_Q_LAYERS = MAX_LAYERS
#: environment frames of one run (~9 h at the grid preset's rate)
MAX_DQN_FRAMES = 100_000_000
MAX_BUFFER_SIZE = 10_000_000
#: the replay buffer's memory on the env's observations (checked by the train-expert job)
MAX_BUFFER_BYTES = 8 * 2**30
MAX_BATCH_SIZE = 100_000
MAX_UPDATES_PER_BATCH = 10_000
#: samples one training phase draws at once (batch_size * updates_per_batch)
MAX_PHASE_SAMPLES = 10_000_000
#: minibatch samples of a whole run (updates * batch_size; ~1.7 days at ~7e4 samples/s)
MAX_TRAINED_SAMPLES = 10_000_000_000
#: steps of one evaluation or recording (episodes * steps per episode)
MAX_RECORDED_STEPS = 10_000_000


class DQNConfig(ConfigModel):
    """Hyper-parameters of :func:`~neural_samm.rl.deep.train_dqn` (DQN, Mnih et al. 2015;
    double DQN, van Hasselt et al. 2016). All counts are in environment frames unless they
    say "updates". The defaults are :meth:`cartpole`'s (rl-baselines3-zoo's CartPole-v1 DQN)
    with a 50k frame budget; :meth:`grid` is the batched 5 x 5 grid's.

    Raises:
        ConfigError: (a ``ValueError``) naming each bad field (``DQNConfig.lr: ...``).

    Examples:
        >>> DQNConfig.grid(frames=1000).total_frames  # rounded up to whole batches
        1024
        >>> DQNConfig.cartpole().replace(lr=1e-3).lr
        0.001
    """

    section: ClassVar[str] = "DQNConfig"

    frames: PosInt = Field(50_000, le=MAX_DQN_FRAMES, description="total environment frames; "
                           "rounded up to a whole number of batches; at least one batch and "
                           "enough to start learning")
    frames_per_batch: PosInt = Field(256, le=1_000_000, description="frames collected between "
                                     "two training phases (SB3's train_freq); a multiple of "
                                     "the env's batch size")
    init_random_frames: NonNegInt = Field(1024, le=MAX_DQN_FRAMES, description="frames of "
                                          "uniformly random actions before learning starts "
                                          "(SB3's learning_starts); a multiple of "
                                          "frames_per_batch")
    buffer_size: PosInt = Field(100_000, le=MAX_BUFFER_SIZE,
                                description="replay-buffer capacity (transitions)")
    batch_size: PosInt = Field(64, le=MAX_BATCH_SIZE, description="minibatch size of one "
                               "gradient update; at most buffer_size")
    updates_per_batch: PosInt = Field(128, le=MAX_UPDATES_PER_BATCH, description="gradient "
                                      "updates after each batch (SB3's gradient_steps)")
    lr: Float = Field(2.3e-3, gt=0, description="Adam learning rate")
    gamma: Probability = Field(0.99, description="discount factor")
    double_dqn: Bool = Field(True, description="the double-DQN target (van Hasselt et al. "
                                               "2016)")
    loss_function: LossFunction = Field("smooth_l1", description="TD-error loss (smooth_l1: "
                                                                 "Huber)")
    target_update: TargetUpdate = Field("hard", description="hard: copy every "
                                        "target_update_every updates; soft: Polyak averaging "
                                        "with tau after every update")
    target_update_every: PosInt = Field(128, description="updates between hard copies")
    tau: Float = Field(0.005, gt=0, le=1, description="soft-update rate")
    eps_start: Probability = Field(1.0, description="epsilon of the epsilon-greedy behaviour "
                                                    "policy at the start")
    eps_end: Probability = Field(0.04, description="epsilon at the end of its decay")
    eps_frames: PosInt = Field(8_000, description="frames over which epsilon decays linearly")
    hidden: Annotated[tuple[PosInt, ...],
                      listed("a non-empty list of layer widths, e.g. [256, 256]",
                             min_length=1), Field(max_length=MAX_Q_LAYERS)] = Field(
        (256, 256), description="hidden layer widths of the Q-network (MLP, or the CNN's "
                                "head); at most 50M parameters")
    max_grad_norm: Annotated[Float, Field(gt=0)] | None = Field(
        10.0, description="clip the gradient norm to this (null: no clipping)")
    checkpoint_every: PosInt | None = Field(
        10_240, description="frames between checkpoint boundaries, where the env is reseeded "
                            "(a multiple of frames_per_batch; null: none)")
    select_every: NonNegInt = Field(
        5_120, description="frames between greedy evaluations in the training conditions; the run "
                       "returns the best-scoring snapshot (rl-zoo's EvalCallback rule; a "
                       "multiple of frames_per_batch; 0: no evaluations, the last network)")
    select_episodes: PosInt = Field(5, le=10_000, description="episodes of each evaluation "
                                                           "(select_every)")
    robust: Robust = Field("none", description="robust training: sa_pgd adds SA-DQN's hinge "
                           "on the greedy action's Q-margin over the eps-ball (Zhang et al. "
                           "2020), maximised by PGD (continuous observations); sa_ibp the same "
                           "hinge on an interval bound of the worst case over the ball "
                           "(SA-DQN's convex-relaxation variant; a Linear/ReLU Q-network; "
                           "robust_pgd_steps unused); sa_set the same hinge over a grid's "
                           "perturbation sets B(s), maximised exactly (grids; robust_eps and "
                           "robust_pgd_steps unused)")
    robust_kappa: Float = Field(0.1, ge=0, description="weight of the SA-DQN regulariser")
    robust_eps: Float = Field(0.05, ge=0, description="L-inf radius of the regulariser's ball "
                                                      "(raw observation units)")
    robust_pgd_steps: PosInt = Field(5, le=1000, description="PGD steps of the regulariser's "
                                                             "inner maximisation")
    robust_margin: Float = Field(0.0, ge=0, description="the hinge is on Q-margin < this "
                                 "(SA-DQN's hinge constant c: relu(gap + c) pushes a margin "
                                 "of c; 0 penalises only flips)")
    robust_eps_frames: NonNegInt = Field(
        0, le=MAX_DQN_FRAMES, description="frames over which the regulariser's radius grows "
        "linearly from 0 to robust_eps (SA-DQN's eps schedule; 0: robust_eps from the "
        "start); needs robust sa_pgd or sa_ibp")
    robust_select_under_attack: Bool = Field(
        False, description="score each selection snapshot (select_every) by the lower of its "
        "return in the training conditions and under a 10-step PGD towards the worst action "
        "at robust_eps on the live Q-network, instead of the former alone; needs robust "
        "sa_pgd or sa_ibp and select_every > 0")
    select_clean_too: Bool = Field(
        False, description="score each selection snapshot (select_every) by the lower of its "
        "return in the training conditions (under the adversary it trains against) and "
        "clean (the same episodes without that adversary), instead of the former alone: for "
        "training under an adversary; needs select_every > 0")
    attack_fraction: Float = Field(
        1.0, gt=0, le=1, description="training under an adversary: the probability that each "
        "observation is attacked (the rest are shown clean), a mix of clean and attacked "
        "inputs; 1: every observation attacked")
    seed: NonNegInt = Field(0, description="seed of torch's RNG and of the environment")

    @field_validator("init_random_frames", "checkpoint_every", "select_every")
    @classmethod
    def _whole_batches(cls, value: int | None, info: ValidationInfo) -> int | None:
        batch = info.data.get("frames_per_batch")
        if value and batch is not None and value % batch:
            raise PydanticCustomError("config_multiple", "{value} must be a multiple of "
                                      "frames_per_batch ({batch})",
                                      {"value": value, "batch": batch})
        return value

    @field_validator("hidden")
    @classmethod
    def _network_size(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        # the hidden layers alone (one input, one action): the train-expert job sizes the
        # whole network on its env's observations too
        widths = (1, *value, 1)
        size = sum(a * b + b for a, b in pairwise(widths))
        if size > MAX_Q_PARAMETERS:
            raise PydanticCustomError("config_size", "{value} makes a Q-network of more than "
                                      "{size} parameters; at most {limit}",
                                      {"value": str(list(value)), "size": f"{size:,}",
                                       "limit": f"{MAX_Q_PARAMETERS:,}"})
        return value

    @model_validator(mode="after")
    def _work(self) -> DQNConfig:
        issues = Issues(in_field=False)
        start = max(self.init_random_frames, self.batch_size)  # the first training phase
        if self.frames < self.frames_per_batch:
            issues.add(("frames",), f"{self.frames} is below one collector batch "
                                    f"(frames_per_batch {self.frames_per_batch}); at least "
                                    f"{self.frames_per_batch}")
        elif self.total_frames < start:
            issues.add(("frames",), f"{self.frames} ends before learning starts (after "
                                    f"init_random_frames {self.init_random_frames} and one "
                                    f"minibatch of {self.batch_size}): the network would never "
                                    f"be trained; at least {start}")
        if self.batch_size > self.buffer_size:
            issues.add(("batch_size",), f"{self.batch_size} is more than the replay buffer "
                                        f"holds (buffer_size {self.buffer_size})")
        phase = self.batch_size * self.updates_per_batch
        if phase > MAX_PHASE_SAMPLES:
            issues.add(("updates_per_batch",), f"{self.updates_per_batch} updates of "
                       f"{self.batch_size} samples draw {phase:,} samples per phase; at most "
                       f"{MAX_PHASE_SAMPLES:,}")
        work = self.total_frames // self.frames_per_batch * phase
        if work > MAX_TRAINED_SAMPLES:
            issues.add(("frames",), f"{self.frames} frames train on {work:,} minibatch samples "
                       f"(updates_per_batch x batch_size per batch); at most "
                       f"{MAX_TRAINED_SAMPLES:,} (about a day)")
        if self.robust not in BALL_REGULARISERS:
            for key, default in (("robust_eps_frames", 0), ("robust_select_under_attack", False)):
                if getattr(self, key) != default:
                    issues.add((key,), f"{getattr(self, key)} applies to SA-DQN's regulariser "
                                       f"over the eps-ball only (robust: sa_pgd or sa_ibp; "
                                       f"robust is {self.robust}); leave it at {default}")
        for key in ("robust_select_under_attack", "select_clean_too"):
            if getattr(self, key) and not self.select_every:
                issues.add((key,), "judges the selection's snapshots; select_every is 0 (no "
                                   "selection)")
        issues.raise_any()
        return self

    @property
    def total_frames(self) -> int:
        """``frames`` rounded up to whole batches: the frames ``train_dqn`` collects."""
        return -(-self.frames // self.frames_per_batch) * self.frames_per_batch

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> DQNConfig:
        """The ``grid`` or ``cartpole`` preset (:data:`PRESETS`) with ``overrides``."""
        return cls(**{**PRESETS[name], **overrides})

    @classmethod
    def cartpole(cls, **overrides: Any) -> DQNConfig:
        """rl-baselines3-zoo's tuned CartPole-v1 DQN (``hyperparams/dqn.yml``): lr 2.3e-3,
        batch 64, buffer 1e5, learning starts ~1k, gamma 0.99, train every 256 frames with
        128 gradient steps, target copied before each training phase, epsilon 1 -> 0.04
        over 16% of 50k frames, MLP [256, 256], Huber loss, gradient norm <= 10 (SB3's
        defaults). ``learning_starts`` is 1024 here (a multiple of the batch). The run
        returns the best of its greedy evaluations (5 episodes every 5120 frames and at the
        end, rl-zoo's ``EvalCallback`` rule; :mod:`neural_samm.rl.deep.selection`), since
        the return of these hyper-parameters is not monotone in training time."""
        return cls.preset("cartpole", **overrides)

    @classmethod
    def grid(cls, **overrides: Any) -> DQNConfig:
        """For the batched 5 x 5 grid (:class:`~neural_samm.samdp.GridEnv` with 16 sub-envs,
        coords or image observations): 20k frames, gamma 0.9 (the paper's, Table 3),
        batches of 256 frames with 32 updates of 128 (utd 16), soft target (tau 0.02),
        epsilon 1 -> 0.05 over 6k frames, MLP [64, 64]."""
        return cls.preset("grid", **overrides)


#: The presets: field values that differ by environment (the others are the defaults).
PRESETS: Mapping[str, Mapping[str, Any]] = MappingProxyType({
    "cartpole": MappingProxyType(dict(
        frames=50_000, frames_per_batch=256, init_random_frames=1024, buffer_size=100_000,
        batch_size=64, updates_per_batch=128, lr=2.3e-3, gamma=0.99, double_dqn=True,
        loss_function="smooth_l1", target_update="hard", target_update_every=128,
        eps_start=1.0, eps_end=0.04, eps_frames=8_000, hidden=(256, 256), max_grad_norm=10.0,
        checkpoint_every=10_240, select_every=5_120, select_episodes=5)),
    "grid": MappingProxyType(dict(
        frames=20_480, frames_per_batch=256, init_random_frames=512, buffer_size=50_000,
        batch_size=128, updates_per_batch=32, lr=1e-3, gamma=0.9, double_dqn=True,
        loss_function="smooth_l1", target_update="soft", tau=0.02, target_update_every=1,
        eps_start=1.0, eps_end=0.05, eps_frames=6_144, hidden=(64, 64), max_grad_norm=10.0,
        checkpoint_every=5_120, select_every=0)),
})

#: The :class:`DQNConfig` fields a ``dqn`` section sets (the seed is the experiment's).
DQN_KEYS: tuple[str, ...] = tuple(k for k in DQNConfig.model_fields if k != "seed")
#: ``dqn`` job keys an env family ignores (they must stay at their defaults there)
IGNORED_BY = MappingProxyType({"cartpole": ("num_envs", "obs", "max_steps")})


class _DQNSection(ConfigModel):
    """``dqn``: a deep expert trained against the adversary (``neural-samm train-expert``).

    The DQN hyper-parameters are ``preset``'s unless set here (every :class:`DQNConfig`
    field; the DQN's seed is the experiment's ``seed``).

    On grids the expert sees ``obs`` in ``num_envs`` batched sub-environments, episodes of
    at most ``max_steps`` steps, and collects the true reward ``phi_true(s) .
    true_weights``; the adversary is ``adversary`` (its environment face). The trained
    expert acts epsilon-greedily with ``demo_epsilon`` (a deterministic policy can be
    trapped in cycles by a deterministic adversary): it is evaluated on ``eval_episodes``
    episodes under every attack of its env and records ``demo_episodes`` demonstrations of
    at most ``demo_max_steps`` steps through its adversary.

    In Python, :meth:`to_dqn_config` gives the :class:`DQNConfig` the job trains with. The
    keys and their ranges are in ``docs/config.md``.
    """

    section: ClassVar[str] = "dqn"

    preset: DQNPreset = Field("auto", description="the DQNConfig preset the hyper-parameters "
                              "start from; auto: cartpole on env.kind cartpole, else grid")
    num_envs: PosInt = Field(16, le=1_000_000, description="batched grid sub-environments "
                             "(grids only); divides frames_per_batch")
    obs: DQNGridObs = Field("coords", description="what a grid expert observes (grids only)")
    max_steps: PosInt = Field(100, le=MAX_STEPS, description="steps per grid episode (grids "
                                                            "only)")
    eval_episodes: PosInt = Field(200, le=MAX_EPISODES, description="evaluation episodes "
                                  "under each attack; times max_steps at most 10^7")
    demo_episodes: PosInt = Field(256, le=MAX_EPISODES, description="recorded "
                                  "demonstrations; times demo_max_steps at most 10^7")
    demo_max_steps: PosInt = Field(100, le=MAX_STEPS,
                                   description="steps per recorded demonstration")
    demo_epsilon: Probability = Field(0.05, description="the recorded expert acts "
                                                        "epsilon-greedily with this epsilon")

    @model_validator(mode="after")
    def _recorded_steps(self) -> _DQNSection:
        issues = Issues(in_field=False)
        for episodes, steps in (("eval_episodes", "max_steps"),
                                ("demo_episodes", "demo_max_steps")):
            n = getattr(self, episodes) * getattr(self, steps)
            if n > MAX_RECORDED_STEPS:
                issues.add((episodes,), f"{getattr(self, episodes):,} episodes of up to "
                           f"{getattr(self, steps):,} steps (dqn.{steps}) are {n:,} steps; at "
                           f"most {MAX_RECORDED_STEPS:,}")
        issues.raise_any()
        return self

    def resolved_preset(self, env: Any) -> str:
        """``preset`` with ``auto`` resolved by the env kind (an ``EnvConfig``)."""
        if self.preset != "auto":
            return self.preset
        return "cartpole" if env.kind == "cartpole" else "grid"

    def dqn_fields(self, env: Any, *, seed: int = 0) -> dict[str, Any]:
        """The :class:`DQNConfig` fields: the preset's, then those set here, and ``seed``."""
        given = {k: getattr(self, k) for k in DQN_KEYS if getattr(self, k) is not None}
        return {**PRESETS[self.resolved_preset(env)], **given, "seed": seed}

    def to_dqn_config(self, env: Any, *, seed: int = 0) -> DQNConfig:
        """The :class:`DQNConfig` the train-expert job trains with on ``env``."""
        return DQNConfig(**self.dqn_fields(env, seed=seed))

    def unused_keys(self, env: Any) -> tuple[str, ...]:
        """The job keys set away from their defaults that ``env``'s family ignores."""
        defaults = type(self).model_fields
        return tuple(k for k in IGNORED_BY.get(env.kind, ())
                     if getattr(self, k) != defaults[k].default)


def _preset_field(name: str) -> tuple[Any, Any]:
    """A :class:`DQNConfig` field as a ``dqn`` key: the same type and bounds, or null."""
    f = DQNConfig.model_fields[name]
    declared = Annotated[(f.annotation, *f.metadata)] if f.metadata else f.annotation
    null = "; here null means the preset's" if "null" in (f.description or "") \
        else " (null: the preset's)"
    return declared | None, Field(None, description=f"{f.description}{null}")


#: The ``dqn`` section: :class:`_DQNSection`'s keys plus every :class:`DQNConfig` field
#: but ``seed`` as an optional key (declared from DQNConfig, so the two cannot drift).
DQNSectionConfig = create_model("DQNSectionConfig", __base__=_DQNSection,
                                __module__=__name__, __doc__=_DQNSection.__doc__,
                                **{name: _preset_field(name) for name in DQN_KEYS})
