"""The TorchRL face of the environment attacks: :class:`ObservationAttack`."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded
from torchrl.envs import EnvBase, Transform, TransformedEnv

from .env_attacks import EnvAttack

__all__ = ["ObservationAttack", "append_attack", "observation_attacks", "parts_of"]

#: the children of a ``TransformedEnv`` that its step reads as attributes
_CHILDREN = ("base_env", "_transform")


def append_attack(env: EnvBase, transform: Transform) -> TransformedEnv:
    """``env.append_transform(transform)``, with the transformed env's two children (the base
    env and the transform) also kept in its instance ``__dict__``; the same env otherwise.

    Why: TorchRL's ``TransformedEnv`` reads ``self.base_env`` and ``self.transform`` some 20
    times a step (its ``batch_size``, ``device``, ``batch_locked``, ``run_type_checks`` and
    ``_step`` read them), and both are ``nn.Module`` children, which Python finds only after
    the instance lookup failed, through ``nn.Module.__getattr__`` and TorchRL's own
    ``__getattr__`` (two Python frames a read). An instance ``__dict__`` entry is found
    first. Assigning a module to either name (how TorchRL replaces a child: ``_set_env``,
    ``to``, the ``transform`` setter, ``insert_transform``) makes ``nn.Module.__setattr__``
    delete that name's instance entry, so the env then reads ``_modules`` again, and
    ``state_dict``, ``children``, deepcopy and pickling keep the entries consistent. What
    would leave an entry stale, none of which TorchRL 0.15 does to an env: ``del`` of a
    child, assigning ``None`` to it, ``add_module`` / ``register_module`` under its name, or
    replacing a child of a ``copy.copy`` of the env (the copy shares ``_modules``). Every
    attacked env the library builds goes through here; a ``TransformedEnv`` built otherwise
    behaves the same, only slower (measured on a CartPole step through an attack that
    changes nothing: ~22 us saved of the ~45 us the layer adds; docs/results.md)."""
    out = env.append_transform(transform)
    if isinstance(out, TransformedEnv):
        modules = out._modules
        for name in _CHILDREN:
            if modules.get(name) is not None:
                out.__dict__[name] = modules[name]
    return out


class ObservationAttack(Transform):
    """TorchRL transform that shows the agent a perturbed observation.

    At reset and at every step it replaces ``in_key`` with ``attack``'s perturbation of it
    (so "observation" and ("next", "observation") are perturbed consistently and a DQN loss
    needs no change), keeps the clean observation under ``clean_key`` and, for grid attacks,
    writes the shown state nu(s) under ``shown_key`` (int64, ``[*B]``). Grid attacks read
    the true state from ``state_key`` (``GridEnv`` writes it); without it they recover it
    from the clean observation.

    Both new keys are declared in the observation spec. Under a collector (``no_grad``)
    gradient attacks open ``enable_grad`` themselves. An attack holding a Q-network calls
    it at every step (live weights in one process; copies in ``ParallelEnv`` workers go
    stale).

    Args:
        attack: an :class:`EnvAttack` (an adversary's :meth:`~Adversary.env_attack`).
        in_key: the observation key perturbed.
        clean_key: where the clean observation goes.
        state_key: the true-state key read by grid attacks.
        shown_key: where grid attacks write nu(s).

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from neural_samm.samdp import paper_grid
        >>> from neural_samm.adversaries import make_adversary
        >>> from neural_samm.samdp.torch_env import GridEnv
        >>> grid = paper_grid()
        >>> attack = make_adversary("uniform").observation_attack(grid=grid, obs_mode="coords",
        ...                                                       seed=0)
        >>> env = TransformedEnv(GridEnv(grid, batch_size=(64,), obs_mode="coords", seed=0),
        ...                      attack)
        >>> td = env.rollout(10)
        >>> td["observation"].shape, td["clean_observation"].shape, td["shown_state"].shape
        (torch.Size([64, 10, 2]), torch.Size([64, 10, 2]), torch.Size([64, 10]))
    """

    #: the keyword arguments naming tensordict keys (``Adversary.observation_attack``
    #: passes them through)
    KEY_ARGUMENTS = ("in_key", "clean_key", "state_key", "shown_key")

    def __init__(self, attack: EnvAttack, *, in_key: str = "observation",
                 clean_key: str = "clean_observation", state_key: str = "state",
                 shown_key: str = "shown_state"):
        if not isinstance(attack, EnvAttack):
            raise ValueError(f"attack must be an EnvAttack (an adversary's env_attack), got "
                             f"{type(attack).__name__}")
        keys = {"in_key": in_key, "clean_key": clean_key, "state_key": state_key,
                "shown_key": shown_key}
        for name, key in keys.items():
            if not isinstance(key, str) or not key:
                raise ValueError(f"{name} must be a non-empty string, got {key!r}")
        if len({in_key, clean_key, shown_key}) != 3:
            raise ValueError(f"in_key, clean_key and shown_key must differ; got {in_key!r}, "
                             f"{clean_key!r}, {shown_key!r}")
        super().__init__(in_keys=[in_key], out_keys=[in_key])
        self.attack = attack
        self.in_key, self.clean_key = in_key, clean_key
        self.state_key, self.shown_key = state_key, shown_key

    def _perturb_td(self, td: TensorDictBase) -> TensorDictBase:
        obs = td.get(self.in_key, None)
        if obs is None:
            raise KeyError(f"ObservationAttack: key {self.in_key!r} not found in {td}")
        state = td.get(self.state_key, None) if self.attack.needs_state else None
        out = self.attack.perturb(obs, state)
        td.set(self.clean_key, obs)
        td.set(self.in_key, out.observation)
        if self.attack.is_grid:
            shown = out.shown_state
            if state is not None:
                shown = shown.reshape(state.shape)
            td.set(self.shown_key, shown)
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._perturb_td(next_tensordict)

    def _reset(self, tensordict: TensorDictBase,
               tensordict_reset: TensorDictBase) -> TensorDictBase:
        # perturbs every sub-env; for partial resets TorchRL keeps the old (already
        # perturbed) entries of the sub-envs that were not reset
        return self._perturb_td(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Perturb ``in_key`` of a tensordict outside an environment."""
        return self._perturb_td(tensordict)

    def transform_observation_spec(self, observation_spec):
        if self.in_key not in observation_spec.keys():
            raise KeyError(f"ObservationAttack: {self.in_key!r} is not in the observation spec "
                           f"(keys: {list(observation_spec.keys())})")
        obs_spec = observation_spec[self.in_key]
        observation_spec[self.clean_key] = obs_spec.clone()
        if self.attack.is_grid:
            if self.state_key in observation_spec.keys():
                observation_spec[self.shown_key] = observation_spec[self.state_key].clone()
            else:
                obs_mode = self.attack.obs_mode
                event = {"index": 0, "coords": 1, "one_hot": 1, "image": 3}[obs_mode]
                shape = obs_spec.shape[: len(obs_spec.shape) - event]
                observation_spec[self.shown_key] = Bounded(
                    0, self.attack.num_states - 1, shape=shape, dtype=torch.int64,
                    device=obs_spec.device)
        return observation_spec

    def __repr__(self) -> str:
        return (f"ObservationAttack({self.attack!r}, in_key={self.in_key!r}, "
                f"clean_key={self.clean_key!r})")


def parts_of(transform: Transform) -> list[Transform]:
    """The transforms an adversary transform is made of: those of a ``Compose``, else the
    transform itself (the one spelling of the generators' walk, the attack fraction's and
    the ball regularisers' centre)."""
    return list(getattr(transform, "transforms", [])) or [transform]


def observation_attacks(transform: Transform) -> list[ObservationAttack]:
    """The :class:`ObservationAttack` parts of ``transform``, in order (:func:`parts_of`)."""
    return [t for t in parts_of(transform) if isinstance(t, ObservationAttack)]

