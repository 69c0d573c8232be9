"""Demonstrations from environment rollouts (TorchRL), the same type as the tabular sampler.

An expert acting in a batched TorchRL env (N sub-environments, one episode each, possibly
wrapped in an observation adversary, :class:`neural_samm.adversaries.ObservationAttack`)
is recorded with ``env.rollout(T, policy, break_when_any_done=False)``; this module turns
the ``[N, T]`` tensordict into :class:`~neural_samm.data.Demonstrations`:

- on a grid with an attack that writes ``"shown_state"``: ``state`` = the true state index
  (``"state"``), ``observed`` = the shown state nu(s_t) (``"shown_state"``), both ``[N, T]``
  long, so :func:`~neural_samm.data.empirical_feature_expectations` with a feature table
  gives the paper's mu (Eq. 10) and mu~ (Eq. 11) unchanged;
- on any env with an attack that keeps ``"clean_observation"``: ``state`` = the clean
  observation, ``observed`` = the perturbed ``"observation"`` (``[N, T, *obs]`` float), for
  feature maps over observations (a callable);
- without an attack: both are ``"state"`` (grids) or ``"observation"``.

Each row is one episode: the steps after the first ``done`` (the env's automatic reset
starts a new episode there) are padding, ``valid`` False and zero.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from .demonstrations import Demonstrations

if TYPE_CHECKING:  # tensordict is imported by whoever made the rollout
    from tensordict import TensorDictBase

__all__ = ["demonstrations_from_rollout", "record_demonstrations", "rollout_keys"]


def rollout_keys(td: TensorDictBase) -> tuple[str, str]:
    """The ``(state, observed)`` keys of a rollout, as the module docs choose them."""
    keys = set(td.keys())
    if "shown_state" in keys and "state" in keys:
        return "state", "shown_state"
    if "clean_observation" in keys:
        return "clean_observation", "observation"
    if "state" in keys:
        return "state", "state"
    return "observation", "observation"


def demonstrations_from_rollout(td: TensorDictBase, *, gamma: float,
                                state_key: str | None = None,
                                observed_key: str | None = None) -> Demonstrations:
    """:class:`Demonstrations` of a ``[N, T]`` rollout (one episode per row; see the module).

    Args:
        td: the rollout, batch ``[N, T]``, with ``"action"`` (one-hot ``[N, T, A]`` or
            categorical ``[N, T]``), ``("next", "reward")``, ``("next", "done")`` and
            ``("next", "terminated")``.
        gamma: the discount of the demonstrations.
        state_key, observed_key: override the keys :func:`rollout_keys` picks.

    Raises:
        ValueError: ``td`` is not ``[N, T]`` or lacks a key.
    """
    if td.batch_dims != 2:
        raise ValueError(f"a rollout must have batch dims [N, T]; got {tuple(td.batch_size)} "
                         "(use a batched env, or td.unsqueeze(0) for one episode)")
    default_state, default_observed = rollout_keys(td)
    state_key = state_key or default_state
    observed_key = observed_key or default_observed
    for key in (state_key, observed_key, "action", ("next", "reward"), ("next", "done")):
        if key not in td.keys(include_nested=True):
            raise ValueError(f"the rollout has no key {key!r}; keys: "
                             f"{sorted(map(str, td.keys(include_nested=True)))}")
    N, T = td.batch_size
    done = td["next", "done"].reshape(N, T).bool()
    terminated = td.get(("next", "terminated"), td["next", "done"]).reshape(N, T).bool()
    valid = (done.long().cumsum(1) - done.long()) == 0  # up to and including the first done
    action = td["action"]
    if action.dim() == 3:  # one-hot
        action = action.float().argmax(-1)
    action = action.long().reshape(N, T)

    def masked(x: torch.Tensor) -> torch.Tensor:
        m = valid.reshape(N, T, *([1] * (x.dim() - 2)))
        return torch.where(m, x, torch.zeros((), dtype=x.dtype, device=x.device))

    state, observed = td[state_key], td[observed_key]
    if not state.is_floating_point():
        state, observed = state.long(), observed.long()
    return Demonstrations(state=masked(state), observed=masked(observed),
                          action=masked(action),
                          reward=masked(td["next", "reward"].reshape(N, T).double()),
                          done=terminated & valid, valid=valid, gamma=gamma)


def record_demonstrations(env, policy, *, max_steps: int, gamma: float,
                          state_key: str | None = None,
                          observed_key: str | None = None) -> Demonstrations:
    """Roll out ``policy`` in the batched ``env`` (one episode per sub-environment, at most
    ``max_steps`` steps) and return its :class:`Demonstrations` (keys as in
    :func:`demonstrations_from_rollout`)."""
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    if len(env.batch_size) != 1:
        raise ValueError(f"record_demonstrations needs an env with batch_size [N]; got "
                         f"{tuple(env.batch_size)}")
    with torch.no_grad():
        td = env.rollout(max_steps, policy, break_when_any_done=False)
    return demonstrations_from_rollout(td, gamma=gamma, state_key=state_key,
                                       observed_key=observed_key)
