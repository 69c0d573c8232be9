"""The DQN TD loss of one minibatch on plain tensors: what
:class:`~torchrl.objectives.DQNLoss`'s ``forward`` computes (TD(0) target, double DQN on or
off, its ``loss_function`` and ``"mean"`` reduction), op for op, so training is bitwise
the same (``tests/test_td_loss.py``: loss and gradients against DQNLoss, and a run's final
weights against a run through DQNLoss).

The DQNLoss object stays: it owns the target parameters (its
``target_value_network_params``, which TorchRL's :class:`~torchrl.objectives.HardUpdate`,
:class:`~.learner.FusedSoftUpdate` and the checkpoint read and write in place); the
:class:`TDLoss` reads the online parameters through the Q-network itself and the target
ones through a copy of the Q-network whose parameters share those target tensors' memory.

Why hand-written: ``DQNLoss.forward`` swaps the parameters into the network functionally
(``to_module``) for each of its network calls, three an update with double DQN, and
clones, steps and indexes TensorDicts around them. On CartPole's preset (MLP [256, 256],
batch 64, 128 updates per 256 frames) that machinery cost about as much as the maths: in
a cProfile of HEAD's whole 50k-frame run the training phases took 420 of 704 s, 278 s of
them inside ``DQNLoss.forward`` (``to_module`` swaps alone 60 s); a gradient step
(loss, backward, clipping, fused Adam, target update) took 10.0 ms of CPU through
DQNLoss and 7.0 ms here (one process, medians of 7 interleaved rounds of 512 updates, one
thread, 2 cores at load 4.7-5.2), and a whole 1-env run's training phases 346 s -> 264 s
and 244 s (seeds 0, 1; ``docs/results.md``).
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchrl.objectives import DQNLoss
from torchrl.objectives.value import TD0Estimator

from .explore import greedy_action

__all__ = ["TDLoss"]

_DISTANCES = {"l2": F.mse_loss, "l1": F.l1_loss, "smooth_l1": F.smooth_l1_loss}


class TDLoss:
    """``loss(observation, action, next_observation, reward, terminated) -> []`` the mean
    TD loss of a minibatch, as ``dqn_loss(batch)["loss"]`` computes it.

    Shapes: ``observation``, ``next_observation`` ``[B, *obs]``; ``action`` ``[B, A]``
    one-hot (a OneHot spec) or ``[B]`` indices (Categorical); ``reward``, ``terminated``
    ``[B, 1]``. The target is ``reward + gamma * (1 - terminated) * Q_target(s', a')``
    with ``a' = argmax Q_target(s')`` or, with double DQN, ``argmax Q(s')`` (the online
    network, without gradient); truncated transitions bootstrap, as in DQNLoss (only
    ``terminated`` masks). With one-hot actions a tie in the argmax selects every tied
    action and sums their values, as TorchRL's ``QValueModule`` does.

    Args:
        dqn_loss: the run's DQNLoss (``delay_value=True``, its value estimator made): its
            gamma, double-DQN flag, loss function, action space and target parameters.
        q_network: the plain Q-network the DQNLoss wraps; its parameters must be the
            DQNLoss's online parameters (the same tensors).

    Raises:
        ValueError: a DQNLoss whose settings this does not reproduce (no target network,
            another reduction or value estimator, an action space other than one-hot or
            categorical, a network with buffers or parameters DQNLoss does not hold).
    """

    def __init__(self, dqn_loss: DQNLoss, q_network: nn.Module):
        estimator = dqn_loss.value_estimator
        problems = [msg for bad, msg in (
            (not dqn_loss.delay_value, "delay_value=False"),
            (dqn_loss.reduction != "mean", f"reduction {dqn_loss.reduction!r}"),
            (dqn_loss.loss_function not in _DISTANCES,
             f"loss_function {dqn_loss.loss_function!r}"),
            (dqn_loss.action_space not in ("one_hot", "categorical"),
             f"action space {dqn_loss.action_space!r}"),
            (not isinstance(estimator, TD0Estimator) or estimator.average_rewards,
             f"value estimator {type(estimator).__name__}"),
            (any(True for _ in q_network.buffers()), "a network with buffers"),
        ) if bad]
        if problems:
            raise ValueError(f"TDLoss reproduces DQNLoss with a delayed target, TD(0), mean "
                             f"reduction and one-hot or categorical actions; got "
                             f"{', '.join(problems)}")
        self.q_network = q_network
        self.target_network = _target_copy(dqn_loss, q_network)
        # float32 [], as the estimator multiplies (it moves it to the rewards' device)
        where = next(q_network.parameters()).device
        self.gamma: Tensor = estimator.gamma.to(where)
        self.double_dqn = bool(dqn_loss.double_dqn)
        self.categorical = dqn_loss.action_space == "categorical"
        self.distance = _DISTANCES[dqn_loss.loss_function]

    def __call__(self, observation: Tensor, action: Tensor, next_observation: Tensor,
                 reward: Tensor, terminated: Tensor) -> Tensor:
        q = self.q_network(observation)
        chosen = self._select(q, action)
        with torch.no_grad():
            target = self.target(next_observation, reward, terminated)
        return self.distance(chosen, target, reduction="none").mean()

    def target(self, next_observation: Tensor, reward: Tensor, terminated: Tensor) -> Tensor:
        """``[B]`` the TD(0) targets (``TD0Estimator.value_estimate`` with DQNLoss's next
        value)."""
        if self.double_dqn:
            next_action = greedy_action(self.q_network(next_observation),
                                        self.categorical)
            next_value = self._select(self.target_network(next_observation), next_action,
                                      keepdim=True)
        else:
            q_next = self.target_network(next_observation)
            next_value = self._select(q_next, greedy_action(q_next, self.categorical),
                                      keepdim=True)
        not_terminated = (~terminated).int()
        return (reward + self.gamma * not_terminated * next_value).squeeze(-1)

    def _select(self, q: Tensor, action: Tensor, keepdim: bool = False) -> Tensor:
        """TorchRL's ``_select_action_value``: the value of ``action`` in ``q`` (with
        ``keepdim`` also ``QValueModule``'s ``chosen_action_value``, the same products and
        sums)."""
        if self.categorical:
            if action.ndim != q.ndim:
                action = action.unsqueeze(-1)
            out = torch.gather(q, -1, index=action)
            return out if keepdim else out.squeeze(-1)
        return (q * action.to(torch.float)).sum(-1, keepdim=keepdim)


def _target_copy(dqn_loss: DQNLoss, q_network: nn.Module) -> nn.Module:
    """A copy of ``q_network`` whose parameters are views of ``dqn_loss``'s target
    parameters (the same memory, no gradient): the updaters' and a checkpoint's in-place
    writes to those are what it computes with."""
    online, target = dqn_loss.value_network_params, dqn_loss.target_value_network_params
    key_of = {id(v): k for k, v in online.items(True, True)}
    copy_net = copy.deepcopy(q_network)
    for (name, p), (_, p_copy) in zip(q_network.named_parameters(),
                                      copy_net.named_parameters(), strict=True):
        key = key_of.get(id(p))
        if key is None:
            raise ValueError(f"TDLoss: the Q-network's parameter {name} is not one of the "
                             f"DQNLoss's online parameters")
        p_copy.requires_grad_(False)
        p_copy.data = target.get(key).data
    return copy_net
