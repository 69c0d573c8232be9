"""The pieces of the deep loop, built from one seed, and one training phase over them.

:func:`build_learner` makes the environment (with the adversary's transform appended; the
training episodes' returns are summed from the batches, :mod:`.records`), the Q-network,
the greedy actor (:class:`~torchrl.modules.QValueActor`) and the epsilon-greedy one
(:class:`~torchrl.modules.EGreedyModule`'s epsilon; the collector runs both in one module,
:mod:`.explore`), :class:`~torchrl.objectives.DQNLoss` with its delayed target network
(whose loss :class:`~.td_loss.TDLoss` computes on plain tensors) and its updater
(TorchRL's :class:`~torchrl.objectives.HardUpdate`, or :class:`FusedSoftUpdate`, which
computes what :class:`~torchrl.objectives.SoftUpdate` does at a tenth of the cost), fused
Adam and the replay buffer. :func:`train_phase` takes ``updates_per_batch`` gradient steps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer, TensorSpec
from torchrl.envs import EnvBase, Transform
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate

from ...adversaries.env_attacks import OBS_TABLE_MAX
from ...adversaries.transform import append_attack, observation_attacks, parts_of
from ...config.dqn import BALL_REGULARISERS
from .config import DQNConfig
from .explore import explore_module, greedy_module
from .networks import action_count, make_q_network
from .robust import (
    check_ibp_network,
    ibp_regulariser,
    ramped_eps,
    sa_regulariser,
    set_regulariser,
)
from .td_loss import TDLoss

__all__ = ["FusedSoftUpdate", "Learner", "build_learner", "generators_of", "make_target_update",
           "train_phase"]

# keys a transition needs in the replay buffer (DQNLoss reads nothing else)
_BUFFER_KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"),
                ("next", "done"), ("next", "terminated"), ("next", "truncated"))
# what TDLoss reads, in its argument order
_LOSS_KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"),
              ("next", "terminated"))


@dataclass
class Learner:
    """Everything :func:`~neural_samm.rl.deep.train_dqn` trains or steps.

    ``env`` has ``n_envs`` sub-envs (1 when unbatched); ``actor`` is the greedy
    :class:`~torchrl.modules.QValueActor` over ``q_network``; ``explore`` is the
    collector's epsilon-greedy policy, that actor followed by ``egreedy`` in one module
    (:mod:`.explore`; ``egreedy`` holds epsilon), ``greedy`` the actor's action alone
    (the greedy evaluations' policy); ``loss`` is TorchRL's DQNLoss, the
    owner of the target parameters (what the target updater and checkpoints read and
    write), whose loss ``td_loss`` computes on plain tensors (:class:`~.td_loss.TDLoss`);
    ``params`` are ``loss``'s trained parameters (what ``optimizer`` steps and the
    gradient clipping sees); ``adversary_rngs`` are the adversary's generators, whose
    states go into checkpoints; ``robust_sets`` is what the ``sa_set`` regulariser reads
    (the grid's observation of states, B(s) and its mask; ``None`` otherwise);
    ``robust_key`` is where the ball regularisers (``sa_pgd``, ``sa_ibp``) centre their ball:
    the true observation s that an attack transform keeps beside the shown one (SA-DQN's
    hinge is over B_eps(s) at a*(s)), else ``"observation"``."""

    env: EnvBase
    n_envs: int
    action_spec: TensorSpec
    device: torch.device
    q_network: nn.Module
    actor: QValueActor
    egreedy: EGreedyModule
    explore: TensorDictModule
    greedy: TensorDictModule
    loss: DQNLoss
    td_loss: TDLoss
    params: list[Tensor]
    optimizer: torch.optim.Optimizer
    target_update: FusedSoftUpdate | HardUpdate
    buffer: TensorDictReplayBuffer
    adversary_rngs: list[torch.Generator]
    robust_sets: tuple[Callable[[Tensor], Tensor], Tensor, Tensor] | None = None
    robust_key: str = "observation"

    def buffer_keys(self) -> tuple:
        """What :meth:`remember` stores: the keys DQNLoss reads, the true state for the
        ``sa_set`` regulariser, the true observation for the ball ones under an attack."""
        keys = _BUFFER_KEYS if self.robust_sets is None else (*_BUFFER_KEYS, "state")
        return keys if self.robust_key == "observation" else (*keys, self.robust_key)

    def remember(self, data: TensorDictBase) -> None:
        """Add a collector batch ``[*B, T]`` to the replay buffer (:meth:`buffer_keys`)."""
        self.buffer.extend(data.select(*self.buffer_keys()).reshape(-1))


def build_learner(env_fn: Callable[[], EnvBase], cfg: DQNConfig, *,
                  adversary: Callable[[nn.Module], Transform] | None, obs_kind: str,
                  device: torch.device, init_q_network: nn.Module | None) -> Learner:
    """Build the :class:`Learner`. Every random draw here, from ``env_fn`` to the network's
    initial weights, comes from torch's RNG, which :func:`~neural_samm.rl.deep.train_dqn`
    has seeded with ``cfg.seed`` in a fork (:func:`neural_samm.rng.isolated`)."""
    env = _checked_env(env_fn(), cfg)
    n_envs = max(1, env.batch_size.numel())
    action_spec = env.action_spec_unbatched
    obs_shape = env.observation_spec["observation"].shape[env.batch_dims:]
    q_network = make_q_network(obs_shape, action_count(action_spec), cfg.hidden,
                               obs_kind).to(device)
    if init_q_network is not None:
        try:
            q_network.load_state_dict(init_q_network.state_dict())
        except RuntimeError as exc:
            raise ValueError(f"init_q_network does not match the Q-network of this env and "
                             f"config: {exc}") from None
    if cfg.robust == "sa_ibp":  # refused before any frame is collected
        check_ibp_network(q_network, torch.zeros(1, *obs_shape, device=device))
    adversary_rngs: list[torch.Generator] = []
    shared = None
    robust_key = "observation"
    if adversary is not None:
        transform = adversary(q_network)
        if not isinstance(transform, Transform):
            raise ValueError(f"adversary(q_network) must return a TorchRL Transform; got "
                             f"{type(transform).__name__}")
        env = append_attack(env, transform)
        adversary_rngs = generators_of(transform)
        shared = shared_forward(transform, q_network)
        attacks = observation_attacks(transform)
        if cfg.robust in BALL_REGULARISERS and attacks:
            robust_key = attacks[0].clean_key  # the ball around the true observation

    spec = action_spec.to(device)  # the actions the policy writes live with the networks
    actor = QValueActor(q_network, in_keys=["observation"], spec=spec)
    egreedy = EGreedyModule(spec, eps_init=cfg.eps_start, eps_end=cfg.eps_end,
                            annealing_num_steps=cfg.eps_frames).to(device)
    loss = DQNLoss(actor, loss_function=cfg.loss_function, delay_value=True,
                   double_dqn=cfg.double_dqn, action_space=spec)
    loss.make_value_estimator(gamma=cfg.gamma)
    params = list(loss.parameters())
    # fused Adam (torch >= 2.4 on CPU and CUDA): the same update rule in one kernel per
    # tensor, ~3x cheaper than the per-tensor loop for these small networks
    optimizer = torch.optim.Adam(params, lr=cfg.lr, fused=device.type in ("cpu", "cuda"))
    if shared is not None:  # its record of Q-values goes stale at every update
        optimizer.register_step_post_hook(lambda *_: shared.forget())
    target_update = make_target_update(loss, cfg)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=device))
    robust_sets = _grid_sets(env, device) if cfg.robust == "sa_set" else None
    return Learner(env=env, n_envs=n_envs, action_spec=action_spec, device=device,
                   q_network=q_network, actor=actor, egreedy=egreedy,
                   explore=explore_module(q_network, egreedy, spec,
                                          None if shared is None else shared.q_values_at),
                   greedy=greedy_module(q_network, spec), loss=loss,
                   td_loss=TDLoss(loss, q_network), params=params,
                   optimizer=optimizer, target_update=target_update, buffer=buffer,
                   adversary_rngs=adversary_rngs, robust_sets=robust_sets,
                   robust_key=robust_key)


def shared_forward(transform: Transform, q_network: nn.Module):
    """The attack in ``transform`` when it attacks that very ``q_network`` and records its
    last forward pass (``PGDAttack.q_values_at`` / ``forget``), for the collector's policy
    to act on without running it again; else ``None``."""
    attack = getattr(transform, "attack", None)
    net = getattr(attack, "q_network", None)
    if not (hasattr(attack, "q_values_at") and hasattr(attack, "forget")) \
            or getattr(net, "module", net) is not q_network:
        return None
    return attack


def _grid_sets(env: EnvBase, device: torch.device
               ) -> tuple[Callable[[Tensor], Tensor], Tensor, Tensor]:
    """The observation of states (the env's ``obs_mode``, looked up in the grid's
    observation table where it holds at most ``OBS_TABLE_MAX`` entries, as the grid attacks
    do), B(s) ``[S, J]`` and its mask, on ``device``: what :func:`~.robust.set_regulariser`
    reads. The env (or the env under its transforms) must be a grid env with ``grid`` and
    ``obs_mode``."""
    base = getattr(env, "base_env", env)
    grid, obs_mode = getattr(base, "grid", None), getattr(base, "obs_mode", None)
    if grid is None or obs_mode is None or "state" not in env.observation_spec.keys():
        raise ValueError("robust='sa_set' takes SA-DQN's hinge over a grid's perturbation "
                         "sets B(s): it needs a grid env (GridEnv, which reports 'state'); "
                         f"got {type(base).__name__} (use robust='sa_pgd' for continuous "
                         "observations)")
    samdp = grid.build()
    table = grid.observation_table(obs_mode, limit=OBS_TABLE_MAX)
    if table is not None:
        observe = table.to(device).__getitem__
    else:
        def observe(states: Tensor) -> Tensor:
            return grid.observe(states, obs_mode).to(device)
    return observe, samdp.perturb_set.to(device), samdp.perturb_mask.to(device)


def _checked_env(env: object, cfg: DQNConfig) -> EnvBase:
    if not isinstance(env, EnvBase):
        raise ValueError(f"env_fn must return a TorchRL EnvBase, got {type(env).__name__}")
    n_envs = max(1, env.batch_size.numel())
    if cfg.frames_per_batch % n_envs:
        raise ValueError(f"DQNConfig.frames_per_batch ({cfg.frames_per_batch}) must be a "
                         f"multiple of the env's batch size ({n_envs})")
    if "observation" not in env.observation_spec.keys():
        raise ValueError(f"the env needs an 'observation' key; it has "
                         f"{list(env.observation_spec.keys())}")
    return env


def generators_of(transform: Transform) -> list[torch.Generator]:
    """The ``torch.Generator`` attributes of an adversary transform, of the transforms of a
    ``Compose`` and of their ``attack`` objects (and of the attacks those wrap, e.g.
    :class:`~neural_samm.adversaries.intermittent.IntermittentAttack`'s), in a fixed
    order: their states go into the checkpoint so a stochastic adversary resumes exactly
    too."""
    found: list[torch.Generator] = []
    for t in parts_of(transform):
        chain, obj = [], t
        while obj is not None and all(obj is not seen for seen in chain):
            chain.append(obj)  # the transform, its attack, an attack that one wraps, ...
            obj = getattr(obj, "attack", None)
        for obj in chain:
            for name in sorted(vars(obj)):
                value = vars(obj)[name]
                if isinstance(value, torch.Generator) and value.device.type == "cpu":
                    found.append(value)
    return found


def make_target_update(loss: DQNLoss, cfg: DQNConfig) -> FusedSoftUpdate | HardUpdate:
    """The target updater for ``cfg``, to ``step()`` after every gradient update: Polyak
    averaging with ``tau`` (``"soft"``, :class:`FusedSoftUpdate`) or TorchRL's
    :class:`~torchrl.objectives.HardUpdate`, a copy on every ``target_update_every``-th
    step (``"hard"``, Mnih et al. 2015)."""
    if cfg.target_update == "soft":
        return FusedSoftUpdate(loss, tau=cfg.tau)
    return HardUpdate(loss, value_network_update_interval=cfg.target_update_every)


class FusedSoftUpdate:
    """Polyak averaging of DQNLoss's target network, ``target <- target + tau * (online -
    target)``: bitwise what TorchRL's ``SoftUpdate(loss, tau=tau).step()`` computes (tested),
    in one ``torch._foreach_lerp_`` over the parameter lists read once from DQNLoss's public
    ``value_network_params`` / ``target_value_network_params``.

    Why not ``SoftUpdate.step()`` itself: it rebuilds ``.data`` views of the nested
    parameter TensorDicts at every call, ~0.24 ms a step against ~0.02 ms here; on the grid
    preset (32 updates per phase, MLP [64, 64]) that is ~10% of a training phase (CPU time
    per phase, median of 40 interleaved phases on one process: 57.3 ms with
    ``SoftUpdate.step()``, 51.9 ms with this). A ``SoftUpdate`` is still made at
    construction: it checks ``tau``, makes the initial copy and registers an updater with
    the loss (DQNLoss warns without one).
    """

    def __init__(self, loss: DQNLoss, tau: float):
        SoftUpdate(loss, tau=tau)
        self.tau = tau
        online, target = loss.value_network_params, loss.target_value_network_params
        keys = [k for k, v in online.items(True, True) if v.requires_grad]
        self._online = [online.get(k).data for k in keys]
        self._target = [target.get(k).data for k in keys]

    @torch.no_grad()
    def step(self) -> None:
        torch._foreach_lerp_(self._target, self._online, self.tau)


def train_phase(learner: Learner, cfg: DQNConfig, frames: int | None = None) -> float:
    """``updates_per_batch`` Adam steps on the DQN TD loss (Mnih et al. 2015; DQNLoss's,
    computed by :class:`~.td_loss.TDLoss`; with ``cfg.robust == "sa_pgd"`` plus SA-DQN's
    regulariser, :mod:`.robust`, at the radius :func:`~.robust.ramped_eps` gives after
    ``frames`` collected frames; ``None``: the full ``robust_eps``; with ``"sa_ibp"`` plus
    the same hinge on its interval bound, :func:`~.robust.ibp_regulariser`, at that radius;
    with ``"sa_set"`` plus
    the same hinge over the grid's B(s), :func:`~.robust.set_regulariser`), each followed by the
    target updater's ``step()``; returns the mean loss. One sampling call draws all the
    minibatches (the buffer does not change in between, so the distribution is that of one
    call per update); they are read as plain tensors once, then split."""
    big = learner.buffer.sample(cfg.batch_size * cfg.updates_per_batch)
    columns = [big.get(key).split(cfg.batch_size) for key in _LOSS_KEYS]
    total = torch.zeros((), device=learner.device)  # on the losses' device (CUDA too)
    robust_eps = (cfg.robust_eps if frames is None
                  else ramped_eps(cfg.robust_eps, cfg.robust_eps_frames, frames))
    states = (big.get("state").split(cfg.batch_size) if cfg.robust == "sa_set"
              else [None] * len(columns[0]))
    centres = (big.get(learner.robust_key).split(cfg.batch_size)
               if learner.robust_key != "observation" else columns[0])
    for obs, action, next_obs, reward, terminated, state, centre in zip(
            *columns, states, centres, strict=True):
        loss = learner.td_loss(obs, action, next_obs, reward, terminated)
        if cfg.robust == "sa_pgd":  # SA-DQN: the TD loss plus kappa * the margin hinge
            loss = loss + cfg.robust_kappa * sa_regulariser(
                learner.q_network, centre, eps=robust_eps, steps=cfg.robust_pgd_steps,
                margin=cfg.robust_margin)
        elif cfg.robust == "sa_ibp":  # the hinge on an interval bound of the worst case
            loss = loss + cfg.robust_kappa * ibp_regulariser(
                learner.q_network, centre, eps=robust_eps, margin=cfg.robust_margin)
        elif cfg.robust == "sa_set":  # the same hinge, maximised exactly over B(s)
            loss = loss + cfg.robust_kappa * set_regulariser(
                learner.q_network, state.reshape(-1), *learner.robust_sets,
                margin=cfg.robust_margin)
        learner.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(learner.params, cfg.max_grad_norm)
        learner.optimizer.step()
        learner.target_update.step()
        total += loss.detach()
    return float(total) / cfg.updates_per_batch
