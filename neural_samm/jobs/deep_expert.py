"""The deep-expert job (``neural-samm train-expert``): a DQN expert trained against its
adversary, evaluated, recorded, and written as a reusable model directory.

Pipeline (config ``env`` + ``adversary`` + ``dqn``):

1. the environment: a batched :class:`~neural_samm.samdp.GridEnv` (``dqn.num_envs``
   sub-envs, ``dqn.obs`` observations, reward ``phi_true(s) . true_weights``), or
   gymnasium's CartPole-v1 through TorchRL's ``GymEnv``;
2. the adversary in the loop: the environment face of ``adversary.kind``
   (:meth:`neural_samm.adversaries.Adversary.attack_factory`): on grids any kind with a grid
   face (uniform / rs / critic over B(s), the critic reading the learner's live Q-network,
   Appendix B.2); on CartPole any kind with a continuous face (uniform noise or PGD on the
   live Q-network in an L-inf ball of radius ``eps``); on grids ``learned`` by ATLA's
   alternation (:mod:`neural_samm.rl.deep.alternation`: the adversary re-learned against
   the learner at every checkpoint boundary, and once more against the trained expert,
   whose evaluation and demonstrations meet that last one);
3. :func:`neural_samm.rl.deep.train_dqn` (double DQN, checkpoints every
   ``checkpoint_every`` frames, ``resume``);
4. evaluation of the recorded (epsilon-greedy, ``dqn.demo_epsilon``) expert under every
   registered kind that can attack a learner on its env (:func:`attack_kinds`), ``none``
   included (success rate on grids, return on both);
5. ``dqn.demo_episodes`` demonstrations through its adversary
   (:func:`neural_samm.data.record_demonstrations`; on grids true and shown *states*, so
   the tabular Eq. 10/11 estimators apply unchanged).

The model directory: ``card.yaml`` (config, command, seed, metrics, package versions,
files), ``config.yaml``, ``metrics.json``, ``q_network.pt`` (state dict), ``demos.pt``; on
grids also ``policy.pt`` (``[S, A]`` the greedy observation policy) and
``adversary_kernel.pt`` (the tabular kernel the adversary applies to this expert,
:meth:`~neural_samm.adversaries.Adversary.induced_kernel`: for the critic, argmin over B(s)
of max_a Q), which ``neural-samm irl`` with
``demos.source: <dir>`` starts from. ``checkpoints/`` and ``tb/`` stay beside them (not
shipped in ``models/``).
"""

from __future__ import annotations

import datetime
import math
import os
import platform
import shlex
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
import yaml
from torch import nn

from ..adversaries import Adversary, NoAdversary, kinds_for, make_adversary
from ..config import ConfigError, ExperimentConfig, config_to_dict, dump_config, load_config
from ..config.dqn import BALL_REGULARISERS, MAX_BUFFER_BYTES, MAX_Q_PARAMETERS
from ..config.errors import shown
from ..data import Demonstrations, record_demonstrations, save_demonstrations
from ..registry import ADVERSARIES
from ..rng import isolated
from .build import Problem, build_problem, require_own_expert, run_device
from .io import atomic_write_text, write_json
from .model_dir import (
    GRID_FILES,
    MODEL_FILES,
    LoadedExpert,
    ModelDirError,
    load_deep_expert,
)

__all__ = [
    "MAX_Q_PARAMETERS",
    "DeepExpert",
    "LoadedExpert",
    "ModelDirError",
    "attack_kinds",
    "check_expert_config",
    "deep_adversary",
    "load_deep_expert",
    "train_deep_expert",
]


def _family(cfg: ExperimentConfig) -> str:
    """The environment face a deep expert on this env meets: ``grid`` or ``continuous``."""
    return "continuous" if cfg.env.kind == "cartpole" else "grid"


def attack_kinds(cfg: ExperimentConfig) -> tuple[str, ...]:
    """The registered adversary kinds that can attack a DQN learner on the config's env
    (those with its face whose environment face needs at most the learner's Q-network)."""
    return kinds_for(_family(cfg), provided=frozenset({"q_network"}))


def evaluation_kinds(cfg: ExperimentConfig) -> tuple[str, ...]:
    """The kinds that can attack a trained (fixed) expert on the config's env: those of
    :func:`attack_kinds` and the ones that also learn in the clean env against it (the
    learned adversary on CartPole) or, on grids, whose tabular face computes a kernel
    against its greedy policy (the optimal and the learned adversary)."""
    family = _family(cfg)
    provided = {"q_network", "env_fn"} | ({"kernel"} if family == "grid" else set())
    return kinds_for(family, provided=frozenset(provided))


def alternates(cfg: ExperimentConfig, kind: str | None = None) -> bool:
    """Whether ``train-expert`` trains against ``kind`` (default ``adversary.kind``) by
    ATLA's alternation on the config's env (:mod:`neural_samm.rl.deep.alternation`)."""
    kind = cfg.adversary.kind if kind is None else kind
    return kind in ADVERSARIES and _family(cfg) in ADVERSARIES[kind].alternates_on


def deep_adversary(cfg: ExperimentConfig, kind: str | None = None,
                   problem: Problem | None = None) -> Adversary:
    """The adversary ``kind`` (default ``adversary.kind``) for a deep expert on the config's
    env (a grid's kinds read ``problem``'s world), with the config's keys for it
    (:meth:`~neural_samm.config.AdversaryConfig.options_for`)."""
    kind = _attacking_kind(cfg, kind)
    return make_adversary(kind, grid=None if problem is None else problem.grid,
                          **cfg.adversary.options_for(kind))


def _attacking_kind(cfg: ExperimentConfig, kind: str | None = None) -> str:
    """``kind`` (default ``adversary.kind``), checked to be able to attack a DQN learner on
    the config's env; raises :class:`ConfigError` naming the kinds that can."""
    kind = cfg.adversary.kind if kind is None else kind
    allowed = [*attack_kinds(cfg), *(k for k in ADVERSARIES.names() if alternates(cfg, k))]
    if kind not in allowed:
        hint = (f" ({kind} attacks a fixed policy only: evaluate a trained model with "
                f"`neural-samm evaluate --attacks {kind}`)"
                if kind in evaluation_kinds(cfg) else "")
        raise ConfigError([f"adversary.kind: {kind!r} cannot attack a deep expert on "
                           f"{cfg.env.kind} while it trains; allowed: {', '.join(allowed)}"
                           + hint], cfg.name)
    return kind


def cartpole_env(num_envs: int = 1):
    """gymnasium's CartPole-v1 as a TorchRL env: ``GymEnv`` for one, else ``num_envs`` in a
    gymnasium ``SyncVectorEnv`` (same-step autoreset) behind ``GymWrapper``, batch [N]."""
    from torchrl.envs import GymEnv, GymWrapper

    if num_envs == 1:
        return GymEnv("CartPole-v1")
    import gymnasium as gym

    vec = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")] * num_envs,
                                   autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    return GymWrapper(vec)


def _make_env(cfg: ExperimentConfig, problem: Problem | None, batch: int, seed: int):
    if problem is None:
        env = cartpole_env()
        env.set_seed(seed)
        return env
    from ..samdp import GridEnv

    return GridEnv(problem.grid, batch_size=(batch,), obs_mode=cfg.dqn.obs,
                   reward=problem.true_reward.float(), max_steps=cfg.dqn.max_steps, seed=seed)


def _attack(cfg: ExperimentConfig, problem: Problem | None, kind: str, seed: int,
            kernel=None):
    """``q_network -> Transform`` of an adversary kind's environment face, or ``None`` for
    ``none`` (no transform at all); ``kernel``: the one a grid face that samples a given
    kernel (the optimal and the learned adversary against a fixed expert) samples."""
    adversary = make_adversary(kind, grid=None if problem is None else problem.grid,
                               **cfg.adversary.options_for(kind))
    if isinstance(adversary, NoAdversary):  # the clean env: no transform at all
        return None
    if problem is None:
        extra = {"env_fn": cartpole_env} if "env_fn" in adversary.needs_on("continuous") else {}
        return adversary.attack_factory(seed=seed, **extra)
    extra = {} if kernel is None else {"kernel": kernel}
    return adversary.attack_factory(grid=problem.grid, obs_mode=cfg.dqn.obs, seed=seed,
                                    **extra)


def _dqn_config(cfg: ExperimentConfig):
    """The DQNConfig of the ``dqn`` section (its preset and the keys it sets, the run's seed)."""
    return cfg.dqn.to_dqn_config(cfg.env, seed=cfg.seed)


def _env_attack_name(cfg, problem, kind: str, q_network: nn.Module, kernel=None) -> str:
    """The name of the environment strategy the kind uses here (``pgd`` for the critic on
    CartPole)."""
    build = _attack(cfg, problem, kind, 0, kernel)
    return "none" if build is None else build(q_network).attack.name


def _attacked_env(cfg, problem, kind: str, q_network: nn.Module, batch: int, seed: int,
                  kernel=None):
    env = _make_env(cfg, problem, batch, seed)
    build = _attack(cfg, problem, kind, seed, kernel)
    if build is None:
        return env
    from ..adversaries.transform import append_attack

    return append_attack(env, build(q_network))


def _alternation(cfg: ExperimentConfig, problem: Problem, progress: bool):
    """ATLA's adversary side for this grid expert (:class:`~neural_samm.rl.deep.alternation.
    Alternation`): the kind's DQN (its ``grid_config``) re-learned against the learner at
    every checkpoint boundary, paid the negated true reward."""
    from ..rl.deep.alternation import Alternation

    adversary = make_adversary(cfg.adversary.kind, grid=problem.grid,
                               **cfg.adversary.options_for(cfg.adversary.kind))
    return Alternation(problem.grid, cfg.dqn.obs, problem.true_reward,
                       config=adversary.grid_config(), name=adversary.name, seed=cfg.seed,
                       progress=progress)


def _check_unused_dqn_keys(cfg: ExperimentConfig) -> None:
    changed = cfg.dqn.unused_keys(cfg.env)
    if changed:
        raise ConfigError([f"dqn.{k}: not used by a {cfg.env.kind} expert" for k in changed],
                          cfg.name)


def _check_sizes(cfg: ExperimentConfig, problem: Problem | None, dqn_cfg) -> None:
    """The Q-network (sized on PyTorch's ``meta`` device) and the replay buffer on this
    env's observations: at most :data:`MAX_Q_PARAMETERS` and :data:`MAX_BUFFER_BYTES`."""
    from ..rl.deep import q_network_size

    obs = [4] if problem is None else \
        list(problem.grid.observe(torch.tensor(0), cfg.dqn.obs).shape)
    size = q_network_size(obs, 2 if problem is None else 4, dqn_cfg.hidden)
    issues = []
    if size > MAX_Q_PARAMETERS:
        issues.append(f"dqn.hidden: {list(dqn_cfg.hidden)} on {obs} observations makes a "
                      f"Q-network of {size:,} parameters; at most {MAX_Q_PARAMETERS:,}")
    need = dqn_cfg.buffer_size * (8 * math.prod(obs) + 64)  # two float32 observations
    if need > MAX_BUFFER_BYTES:
        issues.append(f"dqn.buffer_size: {dqn_cfg.buffer_size:,} transitions of {obs} "
                      f"observations take ~{need / 2**30:.1f} GiB; at most "
                      f"{MAX_BUFFER_BYTES // 2**30} GiB")
    if issues:
        raise ConfigError(issues, cfg.name)


def _trained_on(cfg: ExperimentConfig) -> dict:
    """The keys that decide what a checkpoint holds, flattened (``env.slip``): ``seed``,
    ``env``, ``true_weights`` (and the true reward's features), ``adversary``, a family's
    ``layouts``, ``dqn.num_envs`` / ``obs`` / ``max_steps`` and every resolved DQN
    hyper-parameter but ``frames``. A resume may change the rest: ``dqn.frames`` upward
    (:func:`~neural_samm.rl.deep.checkpoint.read_for_resume`), the evaluation and
    demonstration keys, and the sections train-expert does not read."""
    d = config_to_dict(cfg)
    keys = {"seed": cfg.seed, "true_weights": d["true_weights"]}
    for section in ("env", "adversary") + (("layouts",) if cfg.env.is_family else ()):
        keys.update({f"{section}.{k}": v for k, v in d[section].items()})
    if cfg.env.kind != "cartpole":
        keys["features.true_kind"] = cfg.features.resolved_true_kind(cfg.env)
    keys.update({f"dqn.{k}": getattr(cfg.dqn, k) for k in ("num_envs", "obs", "max_steps")})
    keys.update({f"dqn.{k}": list(v) if isinstance(v, tuple) else v
                 for k, v in _dqn_config(cfg).model_dump().items() if k not in ("frames", "seed")})
    return keys


def _check_resume(cfg: ExperimentConfig, out: Path, dqn_cfg) -> None:
    """Refuse to resume ``out``'s checkpoint with ``cfg`` unless it was trained with the same
    :func:`_trained_on` keys (``out/config.yaml``) and the checkpoint itself passes
    :func:`~neural_samm.rl.deep.checkpoint.read_for_resume`: one line per key or the
    checkpoint's problem, before anything is written."""
    from ..rl.deep.checkpoint import CHECKPOINT_NAME, CheckpointError, read_for_resume

    recorded = out / "config.yaml"
    if not recorded.is_file():
        raise ConfigError([f"{recorded}: missing, so what the checkpoint was trained with "
                           "is unknown; start again with --overwrite"], "--resume")
    before, now = _trained_on(load_config(recorded)), _trained_on(cfg)
    changed = [f"{k}: {shown(now.get(k))}, but {out} was trained with {shown(before.get(k))} "
               f"({recorded}); resume with the same value, or start again with --overwrite"
               for k in {**before, **now} if before.get(k) != now.get(k)]
    if changed:
        raise ConfigError(changed, "--resume")
    try:
        read_for_resume(out / "checkpoints" / CHECKPOINT_NAME, dqn_cfg, torch.device("cpu"),
                        keys="dqn.")
    except CheckpointError as exc:
        raise ConfigError([str(exc)], "--resume") from None
    except ConfigError as exc:  # its lines name the keys
        raise ConfigError(exc.errors, "--resume") from None


def _versions() -> dict:
    import gymnasium
    import tensordict
    import torchrl

    from .. import __version__

    versions = {"neural_samm": __version__, "python": platform.python_version(),
                "torch": torch.__version__, "torchrl": torchrl.__version__,
                "tensordict": tensordict.__version__, "gymnasium": gymnasium.__version__}
    return {k: str(v) for k, v in versions.items()}


@dataclass(frozen=True)
class DeepExpert:
    """A trained deep expert: its Q-network, training result, metrics, demonstrations and
    the model directory it was written to."""

    q_network: nn.Module
    result: object
    metrics: dict
    demos: Demonstrations
    out_dir: Path


def _policy(q_network: nn.Module, spec, epsilon: float):
    """The recorded expert: greedy in Q, with probability ``epsilon`` a uniform action."""
    from tensordict.nn import TensorDictSequential
    from torchrl.modules import EGreedyModule, QValueActor

    actor = QValueActor(q_network, in_keys=["observation"], spec=spec)
    return TensorDictSequential(actor, EGreedyModule(spec, eps_init=epsilon, eps_end=epsilon,
                                                     annealing_num_steps=1))


def _record(cfg, problem, kind: str, q_network, episodes: int, max_steps: int,
            seed: int, kernel=None) -> Demonstrations:
    """``episodes`` episodes of the epsilon-greedy expert under the env attack ``kind``."""
    from torchrl.envs import ExplorationType, set_exploration_type

    # the epsilon-greedy module draws from torch's RNG: seeded in a fork (neural_samm.rng)
    with isolated(seed), set_exploration_type(ExplorationType.RANDOM):
        batch = 1 if problem is None else episodes
        env = _attacked_env(cfg, problem, kind, q_network, batch, seed, kernel)
        policy = _policy(q_network, env.action_spec_unbatched, cfg.dqn.demo_epsilon)
        gamma = _dqn_config(cfg).gamma if problem is None else problem.samdp.gamma
        if problem is not None:
            return record_demonstrations(env, policy, max_steps=max_steps, gamma=gamma)
        return _record_serial(env, policy, episodes, max_steps, gamma)


def _evaluate(cfg, problem, q_network, seed: int, kernel=None) -> dict:
    """Return, success rate (episodes ended by ``terminated``) and length under every
    attack of the env, from rollouts of the recorded (epsilon-greedy) expert; with
    ``kernel``, also under the config's own kind sampling it (an alternation's last
    adversary)."""
    out = {}
    kinds = list(attack_kinds(cfg))
    if kernel is not None and cfg.adversary.kind not in kinds:
        kinds.append(cfg.adversary.kind)
    for kind in kinds:
        d = _record(cfg, problem, kind, q_network,
                    cfg.dqn.eval_episodes, cfg.dqn.max_steps if problem is not None else 500,
                    seed, kernel if kind == cfg.adversary.kind else None)
        returns = (d.reward * d.valid).sum(1)
        out[kind] = {"mean_return": float(returns.mean()),
                     "std_return": float(returns.std(unbiased=False)),
                     "success_rate": (None if problem is None  # CartPole: ending = failing
                                      else float(d.done.any(1).double().mean())),
                     "mean_length": float(d.lengths.double().mean()),
                     "episodes": d.num_episodes}
    return out


def check_expert_config(cfg: ExperimentConfig):
    """Refuse a ``train-expert`` config that cannot train here (one line each, before
    anything is written: the CLI calls it before it claims the model directory); returns
    its :class:`~neural_samm.rl.deep.DQNConfig`. The checks that need the built problem
    (``dqn.num_envs``, the network and buffer sizes) come once it is built."""
    require_own_expert(cfg, "train-expert")
    kind = cfg.adversary.kind
    _attacking_kind(cfg, kind)  # refuses a kind that cannot attack a learner here
    _check_unused_dqn_keys(cfg)
    if cfg.env.kind != "cartpole" and cfg.env.reward_on != "true_state":
        raise ConfigError(["env.reward_on: a deep grid expert collects the reward of the true "
                           "state (GridEnv pays R(s_t)); set env.reward_on: true_state so the "
                           "tabular IRL that starts from it models the same reward"], cfg.name)
    dqn_cfg = _dqn_config(cfg)
    if cfg.env.kind != "cartpole" and dqn_cfg.robust in BALL_REGULARISERS:
        raise ConfigError([f"dqn.robust: {dqn_cfg.robust} perturbs continuous observations "
                           "inside an L-inf ball; a grid's attacks choose within B(s) "
                           f"(env.kind {cfg.env.kind}: use robust: sa_set, the hinge over "
                           "B(s), or none)"], cfg.name)
    if cfg.env.kind == "cartpole" and dqn_cfg.robust == "sa_set":
        raise ConfigError(["dqn.robust: sa_set takes the hinge over a grid's perturbation "
                           "sets B(s); CartPole's observations are continuous (use robust: "
                           "sa_pgd or sa_ibp)"], cfg.name)
    if alternates(cfg) and (dqn_cfg.checkpoint_every is None
                            or dqn_cfg.checkpoint_every >= dqn_cfg.total_frames):
        raise ConfigError([f"dqn.checkpoint_every: {shown(dqn_cfg.checkpoint_every)}, but "
                           f"adversary.kind {kind} re-learns its adversary at the checkpoint "
                           f"boundaries (ATLA's alternation), so it needs some below dqn.frames "
                           f"({dqn_cfg.total_frames}); e.g. the grid preset's 5120"], cfg.name)
    if cfg.env.kind != "cartpole" and dqn_cfg.frames_per_batch % cfg.dqn.num_envs:
        raise ConfigError([f"dqn.num_envs: {cfg.dqn.num_envs} must divide the preset's "
                           f"frames_per_batch ({dqn_cfg.frames_per_batch})"], cfg.name)
    return dqn_cfg


def train_deep_expert(cfg: ExperimentConfig, out_dir: str | os.PathLike, *,
                      resume: bool = False, progress: bool = True,
                      command: str | None = None) -> DeepExpert:
    """Train, evaluate and record a DQN expert against ``adversary.kind`` (module docs).

    Args:
        cfg: the config (e.g. ``configs/expert_grid_critic.yaml``).
        out_dir: the model directory (created).
        resume: continue from ``out_dir/checkpoints`` (same result as an uninterrupted run).
            Refused (:func:`_check_resume`, nothing written) when ``cfg`` differs from
            ``out_dir/config.yaml`` in what training depends on, or the checkpoint cannot
            be resumed from; ``config.yaml`` is rewritten once training is done.
        progress: show progress bars.
        command: the command line recorded in ``card.yaml`` (default: this process's).

    Raises:
        ConfigError: a refused config, or a refused resume (module docs).
    """
    from ..rl.deep import train_dqn
    from ..rl.deep.checkpoint import CHECKPOINT_NAME, CheckpointError

    torch.set_num_threads(1)
    dqn_cfg = check_expert_config(cfg)
    kind = cfg.adversary.kind
    device = run_device(cfg)  # the networks and replay buffer; the envs step on the CPU
    problem = None if cfg.env.kind == "cartpole" else build_problem(cfg, device="cpu")
    _check_sizes(cfg, problem, dqn_cfg)
    out = Path(out_dir)
    resuming = resume and (out / "checkpoints" / CHECKPOINT_NAME).exists()
    if resuming:
        _check_resume(cfg, out, dqn_cfg)
    out.mkdir(parents=True, exist_ok=True)
    if not resuming:
        dump_config(cfg, out / "config.yaml")
    batch = cfg.dqn.num_envs
    alternation = _alternation(cfg, problem, progress) if alternates(cfg) else None
    adversary = (_attack(cfg, problem, kind, cfg.seed) if alternation is None
                 else alternation.factory)
    try:
        result = train_dqn(lambda: _make_env(cfg, problem, batch, cfg.seed), dqn_cfg,
                           adversary=adversary, log_dir=out / "tb",
                           checkpoint_dir=out / "checkpoints", resume=resume,
                           progress=progress, device=device,
                           on_segment=None if alternation is None else alternation.on_segment)
    except CheckpointError as exc:  # found once the learner is built; nothing written yet
        raise ConfigError([str(exc)], "--resume") from None
    if resuming:  # the config of what the directory now holds
        dump_config(cfg, out / "config.yaml")
    q_network = result.q_network.cpu().eval()  # evaluated, recorded and saved on the CPU
    # the alternation's last turn: the adversary of the trained expert, which its
    # evaluation, demonstrations and adversary_kernel.pt meet
    own = None if alternation is None else alternation.learn(q_network, result.frames).kernel
    metrics = {"frames": result.frames, "train_wall_seconds": result.wall_seconds,
               "frames_per_second": result.frames_per_second,
               "final_epsilon": result.epsilon, "adversary": cfg.adversary.kind,
               "selected_frames": result.selected_frames,
               "selection_returns": result.eval_returns.tolist(),
               "env_attack": _env_attack_name(cfg, problem, kind, q_network, own),
               "evaluation": _evaluate(cfg, problem, q_network, cfg.seed + 1, own)}
    if alternation is not None:
        metrics["alternation"] = [r.as_dict() for r in alternation.rounds]
    demos = _record(cfg, problem, kind, q_network, cfg.dqn.demo_episodes,
                    cfg.dqn.demo_max_steps, cfg.seed + 2, own)
    metrics["demos"] = {"episodes": demos.num_episodes, "steps": demos.num_steps}
    if problem is not None and not bool(demos.done.any()) and all(
            ev["success_rate"] == 0 for ev in metrics["evaluation"].values()):
        warnings.warn(f"the expert never reaches the goal (success 0 under every attack, no "
                      f"recorded episode within dqn.demo_max_steps={cfg.dqn.demo_max_steps} "
                      f"ends there; dqn.max_steps={cfg.dqn.max_steps}): its demonstrations "
                      "show nothing of the goal's reward", UserWarning, stacklevel=2)
    torch.save(q_network.state_dict(), out / "q_network.pt")
    save_demonstrations(demos, out / "demos.pt")
    files = list(MODEL_FILES)
    if problem is not None:
        from ..rl.deep.alternation import greedy_policy, q_table

        q = q_table(problem.grid, q_network, cfg.dqn.obs)
        eps = cfg.dqn.demo_epsilon  # the epsilon-greedy observation policy of the demos
        policy = (1 - eps) * greedy_policy(q) + eps / q.shape[1]
        kernel = (deep_adversary(cfg, kind, problem).induced_kernel(problem.samdp, q)
                  if own is None else own)
        torch.save(policy, out / "policy.pt")
        torch.save({"index": kernel.index, "weight": kernel.weight},
                   out / "adversary_kernel.pt")
        files += GRID_FILES
    write_json(out / "metrics.json", metrics)
    obs_shape = list(demos.state.shape[2:]) if problem is None else \
        list(problem.grid.observe(torch.tensor(0), cfg.dqn.obs).shape)
    card = {
        "name": cfg.name,
        "description": f"DQN expert on {cfg.env.kind} trained against the "
                       f"{cfg.adversary.kind} adversary ({kind} attack)",
        "command": command or " ".join(shlex.quote(a) for a in ["neural-samm", *sys.argv[1:]]),
        "seed": cfg.seed,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "q_network": {"obs_shape": obs_shape, "num_actions": 2 if problem is None else 4,
                      "hidden": list(dqn_cfg.hidden), "obs_mode": None if problem is None
                      else cfg.dqn.obs},
        "dqn": dqn_cfg.model_dump(mode="json"),
        "metrics": metrics,
        "versions": _versions(),
        "files": files,
        "config": config_to_dict(cfg),
    }
    atomic_write_text(out / "card.yaml", yaml.safe_dump(card, sort_keys=False))
    return DeepExpert(q_network=q_network, result=result, metrics=metrics, demos=demos,
                      out_dir=out)


def _record_serial(env, policy, episodes: int, max_steps: int, gamma: float) -> Demonstrations:
    """Episodes of an unbatched env (CartPole) one at a time, padded to a common length."""
    import tensordict

    from ..data import demonstrations_from_rollout

    with torch.no_grad():
        rollouts = [env.rollout(max_steps, policy) for _ in range(episodes)]
    td = tensordict.pad_sequence(rollouts, pad_dim=0, return_mask=False)
    return demonstrations_from_rollout(td, gamma=gamma)


