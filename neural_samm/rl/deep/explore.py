"""The deep loop's policies, each one module over the Q-network: the collector's
epsilon-greedy one (:class:`EpsilonGreedyQPolicy`), what
``TensorDictSequential(QValueActor(q_network, spec=spec), EGreedyModule(spec, ...))``
writes to ``"action"``, computed in one call on the observation tensor (the same ops and
the same random draws, so training is bitwise the same; ``tests/test_td_loss.py``), and
the greedy evaluations' one (:class:`GreedyQPolicy`, QValueActor's action); plus
:func:`decay_epsilon`.

The :class:`~torchrl.modules.EGreedyModule` stays the owner of epsilon (its ``eps``
buffer, ``step()`` decay and checkpoint state); the policy reads its ``eps`` at every
call. The run's result still hands out a QValueActor (``DQNResult.policy``).

Why hand-written: with one environment the policy runs once per frame, and the two
TensorDict modules (QValueActor's value module, QValueModule's action and chosen-value
writes, EGreedyModule's nested-key handling) cost more than the Q-network's forward:
653 us a call against 464 us here (CartPole, MLP [256, 256], CPU time, medians of 7
interleaved rounds of 1000 calls, one thread, load 5.0), and a 1-env CartPole collector
batch 1576 -> 1344 us a frame (medians of 5 interleaved rounds of 768 frames, load 5.3).
It writes only ``"action"`` (the composition also wrote ``"action_value"`` and
``"chosen_action_value"``, which nothing in the loop reads).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import expand_as_right
from torch import Tensor, nn
from torchrl.data import Categorical, OneHot, TensorSpec
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import EGreedyModule

__all__ = ["EpsilonGreedyQPolicy", "GreedyQPolicy", "decay_epsilon", "explore_module",
           "greedy_action", "greedy_module"]


def greedy_action(q: Tensor, categorical: bool) -> Tensor:
    """TorchRL's ``QValueModule`` action for action values ``q`` ``[..., A]``: the index of
    the first maximum (categorical) or the (multi-)hot ``long`` mask of the maxima."""
    if categorical:
        return torch.argmax(q, dim=-1).to(torch.long)
    return (q == q.max(dim=-1, keepdim=True)[0]).to(torch.long)


class EpsilonGreedyQPolicy(nn.Module):
    """``observation [*B, *obs] -> action``: the greedy action of ``q_network`` replaced,
    with probability ``egreedy.eps`` per sub-env, by ``spec.rand`` (under TorchRL's
    ``RANDOM`` exploration type or none; greedy otherwise), drawing ``torch.rand(B)`` then
    ``spec.rand(B)`` as :class:`~torchrl.modules.EGreedyModule` does.

    Args:
        q_network: ``[..., *obs] -> [..., A]``.
        egreedy: the run's EGreedyModule (its ``eps`` is read at every call).
        spec: the *unbatched* action spec (OneHot or Categorical) of ``egreedy``.
        q_hint: optional ``observation -> Q-values of q_network there, or None``: an
            observation attack on ``q_network`` that has already run its forward pass on
            the observation it shows (:meth:`~neural_samm.adversaries.PGDAttack.q_values_at`);
            the policy computes the Q-values itself where it answers ``None``.
    """

    def __init__(self, q_network: nn.Module, egreedy: EGreedyModule, spec: TensorSpec,
                 q_hint: Callable[[Tensor], Tensor | None] | None = None):
        super().__init__()
        if egreedy.action_mask_key is not None:
            raise ValueError("EpsilonGreedyQPolicy does not read action masks")
        if not isinstance(spec, (OneHot, Categorical)):
            raise ValueError(f"EpsilonGreedyQPolicy needs a OneHot or Categorical action "
                             f"spec; got {type(spec).__name__}")
        self.q_network = q_network
        self.egreedy = egreedy
        self.action_spec = spec
        self.categorical = isinstance(spec, Categorical)
        self.q_hint = q_hint

    def forward(self, observation: Tensor) -> Tensor:
        q = None if self.q_hint is None else self.q_hint(observation)
        if q is None:
            q = self.q_network(observation)
        action = greedy_action(q, self.categorical)
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return action
        eps = self.egreedy.eps
        batch_shape = action.shape[:action.ndim - self.action_spec.ndim]
        cond = expand_as_right(torch.rand(batch_shape, device=eps.device) < eps, action)
        r = self.action_spec.rand(batch_shape)
        if r.device != eps.device:
            r = r.to(eps.device)
        return torch.where(cond, r, action)


class GreedyQPolicy(nn.Module):
    """``observation [*B, *obs] -> action``: the greedy action of ``q_network``, what
    :class:`~torchrl.modules.QValueActor` writes to ``"action"`` (``categorical``: an index,
    else a one-hot ``long`` mask)."""

    def __init__(self, q_network: nn.Module, categorical: bool):
        super().__init__()
        self.q_network = q_network
        self.categorical = categorical

    def forward(self, observation: Tensor) -> Tensor:
        return greedy_action(self.q_network(observation), self.categorical)


def greedy_module(q_network: nn.Module, spec: TensorSpec) -> TensorDictModule:
    """:class:`GreedyQPolicy` as a TensorDict module, ``"observation"`` -> ``"action"``: the
    policy of the loop's greedy evaluations (:mod:`.selection`): 239 us a call against
    QValueActor's 349 us (measured as for :class:`EpsilonGreedyQPolicy`), the same
    actions."""
    return TensorDictModule(GreedyQPolicy(q_network, isinstance(spec, Categorical)),
                            in_keys=["observation"], out_keys=["action"])


def explore_module(q_network: nn.Module, egreedy: EGreedyModule, spec: TensorSpec,
                   q_hint: Callable[[Tensor], Tensor | None] | None = None
                   ) -> TensorDictModule:
    """:class:`EpsilonGreedyQPolicy` as a TensorDict module, ``"observation"`` ->
    ``"action"``: the collector's policy."""
    return TensorDictModule(EpsilonGreedyQPolicy(q_network, egreedy, spec, q_hint),
                            in_keys=["observation"], out_keys=["action"])


def decay_epsilon(egreedy: EGreedyModule, frames: int) -> None:
    """``egreedy.step(frames)``, skipped once epsilon has reached ``eps_end`` (where every
    step leaves it as it is: ``max(eps_end, eps_end - delta)``). ``step(frames)`` loops
    over the frames, three tensor ops each: 15.5 ms of CPU per 256-frame batch (median of
    5 rounds, load 2.5), about 60 us a frame, spent on every batch after the decay has
    ended too (the last 84% of the CartPole preset's)."""
    if bool(egreedy.eps > egreedy.eps_end):
        egreedy.step(frames)
