"""The deep loop: :func:`train_dqn` collects batches with an epsilon-greedy actor, stores
them, learns from the replay buffer, and checkpoints at fixed frame boundaries; the steps
are the small functions below it, the pieces they step are a
:class:`~neural_samm.rl.deep.learner.Learner`."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, Transform
from torchrl.modules import QValueActor

from ...adversaries.intermittent import with_attack_fraction
from ...rng import isolated
from .checkpoint import (
    CHECKPOINT_NAME,
    read_for_resume,
    restore_learner,
    restore_rng,
    save_checkpoint,
)
from .config import DQNConfig, is_int
from .explore import decay_epsilon
from .learner import Learner, build_learner, train_phase
from .records import DQNResult, History, attack_effect, log_batch
from .selection import EVAL_SEED_OFFSET, Selection, pgd_judge

__all__ = ["ATTACK_FRACTION_SEED_OFFSET", "train_dqn"]

#: the generator choosing which observations are attacked (``attack_fraction < 1``) is
#: seeded ``config.seed + ATTACK_FRACTION_SEED_OFFSET`` (a generator of its own)
ATTACK_FRACTION_SEED_OFFSET = 20_000_000


def train_dqn(env_fn: Callable[[], EnvBase], config: DQNConfig | None = None, *,
              adversary: Callable[[nn.Module], Transform] | None = None,
              log_dir: str | Path | None = None, checkpoint_dir: str | Path | None = None,
              resume: bool = False, progress: bool = True, stop_after_frames: int | None = None,
              obs_kind: str = "auto", device: str | torch.device = "cpu",
              init_q_network: nn.Module | None = None,
              on_segment: Callable[[nn.Module, int], None] | None = None) -> DQNResult:
    """Train a (double) DQN (Mnih et al. 2015; van Hasselt et al. 2016) with TorchRL,
    optionally against an observation adversary that reads the learner's live Q-network.

    Loop: a :class:`~torchrl.collectors.Collector` runs the epsilon-greedy policy
    (``init_random_frames`` of uniform actions first) for ``frames_per_batch`` frames; the
    transitions go to the replay buffer; then ``updates_per_batch`` minibatches of
    ``batch_size`` are drawn uniformly (in one sampling call per phase, the same
    distribution as one call per update since the buffer does not change in between) and
    each takes an Adam step on :class:`~torchrl.objectives.DQNLoss`'s loss (computed on
    plain tensors by :class:`~neural_samm.rl.deep.td_loss.TDLoss`, bitwise the same),
    followed by the target update (TorchRL's :class:`~torchrl.objectives.SoftUpdate` rule
    or :class:`~torchrl.objectives.HardUpdate`). Epsilon decays by the frames collected
    (``EGreedyModule.step``).

    Args:
        env_fn: builds the environment (a TorchRL ``EnvBase``, batched or not) with an
            ``"observation"`` key and a discrete action spec. It is called once, with
            torch's RNG seeded by ``config.seed`` (in a fork of the caller's RNG,
            :func:`neural_samm.rng.isolated`); the loop then seeds it with
            ``env.set_seed(config.seed + frames)`` at the start and at every checkpoint
            boundary (a seed passed to the env itself is overridden).
        config: hyper-parameters (default ``DQNConfig()``).
        adversary: ``q_network -> Transform``; the transform is appended to the env, so the
            agent acts on, stores and learns from the perturbed ``"observation"`` (with
            ``config.attack_fraction < 1``, on that share of the observations only:
            :func:`~neural_samm.adversaries.intermittent.with_attack_fraction`). A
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
        obs_kind: Q-network kind for :func:`~neural_samm.rl.deep.make_q_network`.
        device: where the networks and the replay buffer live.
        init_q_network: warm start: a Q-network of the same architecture whose weights the
            new network (and its target) start from (e.g. the previous iteration's of
            SAMM-IRL's deep inner solver). Ignored when resuming from a checkpoint.
        on_segment: ``(q_network, frames) -> None``, called before every segment of
            collection (at the start, ``frames`` 0 or the frames resumed from, and at every
            checkpoint boundary after its checkpoint is written) with the live network.
            What it changes must be a function of the network and
            ``frames`` alone (and draw from no RNG of the run's) for a resumed run to equal
            an uninterrupted one: the alternation of
            :mod:`~neural_samm.rl.deep.alternation` re-learns its adversary here.

    Returns:
        :class:`DQNResult`.

    Raises:
        ValueError: bad arguments, an env without a discrete action spec or
            ``"observation"``.
        CheckpointError: (a ``ValueError``) a checkpoint that cannot be resumed from, naming
            its file (:mod:`.checkpoint`); nothing is written then.
        ConfigError: (a ``ValueError``) ``config`` differs from the checkpoint's in more than
            a growing ``frames``.
    """
    cfg = _checked_config(config, resume, checkpoint_dir, stop_after_frames)
    if cfg.attack_fraction < 1:
        if adversary is None:
            raise ValueError(f"attack_fraction {cfg.attack_fraction} is the share of "
                             f"observations the adversary attacks; there is no adversary")
        adversary = with_attack_fraction(adversary, cfg.attack_fraction,
                                         seed=cfg.seed + ATTACK_FRACTION_SEED_OFFSET)
    device = torch.device(device)
    ckpt_path = None if checkpoint_dir is None else Path(checkpoint_dir) / CHECKPOINT_NAME
    saved = read_for_resume(ckpt_path, cfg, device) if resume else None
    # every draw of the run (the env, the initial weights, exploration, the replay
    # buffer's sampler) comes from torch's RNG seeded with cfg.seed, in a fork: the
    # caller's global RNG is left as it was (neural_samm.rng)
    with isolated(cfg.seed, cuda=device.type == "cuda"):
        learner = build_learner(env_fn, cfg, adversary=adversary, obs_kind=obs_kind,
                                device=device, init_q_network=init_q_network)
        history = (History() if saved is None
                   else restore_learner(learner, saved, cfg, ckpt_path))
        history.selection = Selection.from_state_dict(None if saved is None
                                                      else saved.get("selection"))
        judge = _judge(cfg, env_fn, adversary, learner)
        resumed_from = history.frames
        logger = None  # the first thing written, once the checkpoint is checked
        if log_dir is not None:
            from torchrl.record.loggers.tensorboard import TensorboardLogger
            logger = TensorboardLogger(exp_name="dqn", log_dir=str(log_dir))
        t0 = time.perf_counter()
        if history.frames < cfg.total_frames:
            _collect_and_learn(learner, history, cfg, saved=saved, ckpt_path=ckpt_path,
                               logger=logger, progress=progress,
                               stop_after_frames=stop_after_frames, judge=judge,
                               on_segment=on_segment)
        sel = history.selection
        if judge is not None and history.frames >= cfg.total_frames and (
                not sel.frames or sel.frames[-1] != history.frames):
            judge(history, logger)  # the last network is a candidate too
        if (ckpt_path is not None and history.frames >= cfg.total_frames
                and history.frames > resumed_from):
            save_checkpoint(ckpt_path, cfg, learner, history)
        wall = time.perf_counter() - t0
        if logger is not None:
            logger.experiment.flush()
        return _result(learner, history, resumed_from, wall, ckpt_path, cfg.total_frames)


def _checked_config(config: DQNConfig | None, resume: bool, checkpoint_dir,
                    stop_after_frames: int | None) -> DQNConfig:
    cfg = DQNConfig() if config is None else config
    if not isinstance(cfg, DQNConfig):
        raise ValueError(f"config must be a DQNConfig, got {type(cfg).__name__}")
    if resume and checkpoint_dir is None:
        raise ValueError("resume=True needs checkpoint_dir")
    if stop_after_frames is not None and (not is_int(stop_after_frames)
                                          or stop_after_frames < 1):
        raise ValueError(f"stop_after_frames must be None or an int >= 1; "
                         f"got {stop_after_frames!r}")
    return cfg


def _judge(cfg: DQNConfig, env_fn, adversary, learner: Learner):
    """``judge(history, logger)``: one greedy evaluation of the live network into
    ``history.selection`` (:mod:`.selection`; with ``cfg.robust_select_under_attack`` also
    under :func:`~.selection.pgd_judge`'s attack at ``cfg.robust_eps``, with
    ``cfg.select_clean_too`` also without the adversary), or ``None`` when
    ``cfg.select_every`` is 0."""
    if not cfg.select_every:
        return None
    attack = pgd_judge(cfg.robust_eps) if cfg.robust_select_under_attack else None

    def judge(history: History, logger) -> None:
        mean = history.selection.evaluate(
            learner.q_network, learner.greedy, env_fn, adversary,
            episodes=cfg.select_episodes, seed=cfg.seed + EVAL_SEED_OFFSET,
            frames=history.frames, attack=attack, clean_too=cfg.select_clean_too)
        if logger is not None:
            logger.log_scalar("eval/return", mean, step=history.frames)
    return judge


def _collect_and_learn(learner: Learner, history: History, cfg: DQNConfig, *,
                       saved: dict | None, ckpt_path: Path | None, logger, progress: bool,
                       stop_after_frames: int | None, judge, on_segment=None) -> None:
    """Collect batches and learn from them until ``cfg.total_frames`` (or until the first
    checkpoint boundary at or after ``stop_after_frames``)."""
    from tqdm.auto import tqdm

    total = cfg.total_frames
    random_left = max(0, cfg.init_random_frames - history.frames)
    collector = Collector(learner.env, learner.explore, frames_per_batch=cfg.frames_per_batch,
                          total_frames=total - history.frames,
                          init_random_frames=random_left or None, policy_device=learner.device,
                          storing_device=learner.device,
                          track_traj_ids=False,  # unused here; ~15% of a CartPole step
                          auto_register_policy_transforms=False)
    if saved is not None:
        restore_rng(learner, saved)
    _start_segment(collector, cfg, history, learner, on_segment)
    bar = tqdm(total=total, initial=history.frames, disable=not progress, unit="frame",
               desc="dqn", dynamic_ncols=True)
    t_batch = time.perf_counter()
    try:
        for data in collector:
            effect = _learn_from_batch(learner, history, cfg, data)
            now = time.perf_counter()
            fps, t_batch = data.numel() / max(now - t_batch, 1e-9), now
            _report(bar, logger, learner, history, fps, effect)
            if judge is not None and history.frames % cfg.select_every == 0 \
                    and history.frames < total:
                judge(history, logger)
            if (cfg.checkpoint_every is not None and history.frames % cfg.checkpoint_every == 0
                    and history.frames < total):  # a checkpoint boundary
                if ckpt_path is not None:
                    save_checkpoint(ckpt_path, cfg, learner, history)
                if stop_after_frames is not None and history.frames >= stop_after_frames:
                    break
                _start_segment(collector, cfg, history, learner, on_segment)
    finally:
        bar.close()
        collector.shutdown(close_env=False)


def _start_segment(collector: Collector, cfg: DQNConfig, history: History, learner: Learner,
                   on_segment) -> None:
    """Reseed the env with ``seed + frames`` and reset it, at the start and at every
    checkpoint boundary, whether or not checkpoints are written: a resumed and an
    uninterrupted run take the same path from here (the episodes under way are dropped).
    ``on_segment`` (see :func:`train_dqn`) runs first."""
    if on_segment is not None:
        on_segment(learner.q_network, history.frames)
    collector.set_seed(cfg.seed + history.frames, static_seed=True)
    collector.reset()
    history.start_segment()


def _learn_from_batch(learner: Learner, history: History, cfg: DQNConfig,
                      data: TensorDictBase) -> dict[str, float] | None:
    """Record a collector batch, store it, decay epsilon and, once ``init_random_frames``
    (and one minibatch) are in the buffer, run a training phase; returns the attack's
    effect on the batch (``None`` without ``"clean_observation"``)."""
    n = data.numel()
    history.add_episodes(data, learner.n_envs)
    history.frames += n
    decay_epsilon(learner.egreedy, n)
    effect = attack_effect(learner.q_network, data)
    learner.remember(data)
    if history.frames >= max(cfg.init_random_frames, cfg.batch_size):
        t_train = time.perf_counter()
        mean_loss = train_phase(learner, cfg, history.frames)
        history.updates += cfg.updates_per_batch
        history.train_seconds += time.perf_counter() - t_train
        history.add_loss(mean_loss)
    if effect is not None:
        history.add_attack(effect)
    return effect


def _report(bar, logger, learner: Learner, history: History, fps: float,
            effect: dict[str, float] | None) -> None:
    """Advance the progress bar (newest episode return, epsilon) and log the batch."""
    eps = float(learner.egreedy.eps)
    if logger is not None:
        log_batch(logger, history, eps, fps, effect)
    bar.update(history.frames - bar.n)
    if not bar.disable and history.returns:
        bar.set_postfix(ret=f"{float(history.returns[-1].mean()):.2f}", eps=f"{eps:.3f}",
                        refresh=False)


def _result(learner: Learner, history: History, resumed_from: int, wall: float,
            ckpt_path: Path | None, total: int) -> DQNResult:
    """The run's :class:`DQNResult`; a finished run with evaluations returns its best
    snapshot (:mod:`.selection`), an interrupted one its live network."""
    returns, successes, end_frames = history.episodes()
    losses, loss_frames = history.loss_tensors()
    sel = history.selection
    selected = sel.best_state is not None and history.frames >= total
    if selected:
        learner.q_network.load_state_dict(sel.best_state)
    return DQNResult(
        q_network=learner.q_network,
        policy=QValueActor(learner.q_network, in_keys=["observation"],
                           spec=learner.action_spec),
        frames=history.frames, episode_returns=returns, episode_successes=successes,
        episode_end_frames=end_frames, losses=losses, loss_frames=loss_frames,
        epsilon=float(learner.egreedy.eps), wall_seconds=wall,
        frames_per_second=(history.frames - resumed_from) / max(wall, 1e-9),
        train_seconds=history.train_seconds, attack=history.attack_tensors(),
        resumed_from=resumed_from,
        eval_frames=torch.tensor(sel.frames, dtype=torch.int64),
        eval_returns=torch.tensor(sel.returns, dtype=torch.float32),
        selected_frames=sel.best_frames if selected else None,  # of the network returned
        checkpoint_path=ckpt_path if ckpt_path is not None and ckpt_path.exists() else None)
