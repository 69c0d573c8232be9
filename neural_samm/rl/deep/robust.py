"""SA-DQN's robustness regulariser (Zhang et al., NeurIPS 2020, "Robust Deep Reinforcement
Learning against Adversarial Perturbations on State Observations", Sec. 3.2 and Alg. 1).

For a batch of observations s with greedy actions a*(s) = argmax_a Q(s, a), the regulariser
is the hinge on the greedy action's Q-margin over the L-inf ball B_eps(s):

    R(theta) = mean_s max_{s_hat in B_eps(s)} relu(max_{a != a*} Q(s_hat, a) - Q(s_hat, a*)
                                                   + margin)

The inner maximisation is approximated by ``steps`` of projected signed-gradient ascent
(PGD, the paper's SA-DQN (PGD) variant) from the clean observation, so R is a lower bound on
the exact worst case (tested against a grid search). The gradient in theta flows through
the last evaluation only (the attack point is held fixed), as in the paper. ``train_dqn``
adds ``robust_kappa * R`` to the TD loss when ``DQNConfig.robust == "sa_pgd"``.

The paper's SA-DQN hinge is ``max(gap, -c)`` with a small constant ``c > 0``: it pushes the
greedy action's Q-margin up to ``c`` rather than only penalising flips. That is
``relu(gap + c) - c``, the same gradient as :func:`margin_violation` with ``margin = c``
(``DQNConfig.robust_margin``). Its SA-DQN training (the experiment details of the paper and
its reference code) also grows the radius linearly from 0 to the target over part of
training; :func:`ramped_eps` is that schedule (``DQNConfig.robust_eps_frames``).

The paper's other variant, SA-DQN (convex relaxation), bounds the inner maximum from above
instead: :func:`ibp_regulariser` (``DQNConfig.robust == "sa_ibp"``) propagates the ball
through the network by interval bound propagation (IBP; Gowal et al. 2018: the cheapest
convex relaxation; the paper's convex variant uses CROWN-IBP, which mixes it with a tighter
linear bound) and takes
the hinge on the bound, so R is an upper bound on the exact worst case (tested against a
grid search) and its gradient reaches every layer through the bound. It needs a plain
Linear / ReLU network (the deep loop's vector Q-network).

On a grid the adversary chooses within the perturbation sets B(s) instead of a ball, and
:func:`set_regulariser` (``DQNConfig.robust == "sa_set"``) takes the same hinge with the
inner maximum over B(s) computed exactly by enumeration.

Why hand-written: TorchRL has no adversarial regulariser for value losses; the PGD here is
the ten lines it needs, on the Q-network directly, and interval bounds through a Linear /
ReLU chain are a dozen (a bound-propagation library is not among the project's
dependencies and would be for this one function).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

__all__ = ["check_ibp_network", "ibp_margin_bound", "ibp_regulariser", "margin_gap",
           "margin_violation", "ramped_eps", "sa_regulariser", "set_regulariser"]


def margin_gap(q: Tensor, greedy: Tensor) -> Tensor:
    """``[...]`` max_{a != a*} q[..., a] - q[..., a*] (negative while a* stays greedy)."""
    q_star = q.gather(-1, greedy.unsqueeze(-1)).squeeze(-1)
    others = q.masked_fill(nn.functional.one_hot(greedy, q.shape[-1]).bool(), float("-inf"))
    return others.max(-1).values - q_star


def margin_violation(q: Tensor, greedy: Tensor, margin: float = 0.0) -> Tensor:
    """``[...]`` relu(max_{a != a*} q[..., a] - q[..., a*] + margin)."""
    return torch.relu(margin_gap(q, greedy) + margin)


def ramped_eps(eps: float, ramp_frames: int, frames: int) -> float:
    """The regulariser's radius after ``frames`` environment frames: ``eps * frames /
    ramp_frames`` up to ``ramp_frames``, then ``eps`` (``ramp_frames`` 0: ``eps`` from the
    start): SA-DQN's linear schedule of the radius from 0 to its target (module docs;
    ``DQNConfig.robust_eps_frames``)."""
    if ramp_frames <= 0 or frames >= ramp_frames:
        return float(eps)
    return float(eps) * max(0, int(frames)) / ramp_frames


def sa_regulariser(q_network: nn.Module, obs: Tensor, *, eps: float, steps: int = 5,
                   margin: float = 0.0) -> Tensor:
    """The SA-DQN hinge (module docs) of ``q_network`` on observations ``obs [B, d]``;
    differentiable in the network's parameters."""
    obs = obs.detach().float()
    with torch.no_grad():
        greedy = q_network(obs).argmax(-1)
    if eps == 0:
        return margin_violation(q_network(obs), greedy, margin).mean()
    step = 2.5 * eps / steps
    x = obs.clone()
    for _ in range(steps):
        x.requires_grad_(True)
        # ascend the margin gap itself: the hinge's relu has no gradient where the margin
        # holds, which is everywhere at the clean point when margin = 0
        gap = margin_gap(q_network(x), greedy).sum()
        (grad,) = torch.autograd.grad(gap, x)
        with torch.no_grad():
            x = torch.clamp(x + step * grad.sign(), obs - eps, obs + eps)
    return margin_violation(q_network(x.detach()), greedy, margin).mean()


def check_ibp_network(q_network: nn.Module, obs: Tensor) -> list[nn.Linear]:
    """The linear layers :func:`ibp_margin_bound` propagates through, for observations like
    ``obs [B, d]``; raises ``ValueError`` unless ``q_network`` is a plain Linear / ReLU chain
    (:func:`~neural_samm.adversaries.mlp_gradient.relu_mlp`)."""
    from ...adversaries.mlp_gradient import relu_mlp

    mlp = relu_mlp(q_network, obs)
    if mlp is None:
        raise ValueError("robust='sa_ibp' bounds a plain Linear / ReLU Q-network (the deep "
                         f"loop's vector MLP); got {type(q_network).__name__} on observations "
                         f"of shape {tuple(obs.shape[1:])} (use robust='sa_pgd')")
    return mlp.layers


def ibp_margin_bound(q_network: nn.Module, obs: Tensor, greedy: Tensor, eps: float) -> Tensor:
    """``[...]`` an upper bound, by interval bound propagation, of max over the L-inf ball of
    radius ``eps`` around ``obs [..., d]`` of max_{a != a*} Q(s_hat, a) - Q(s_hat, a*), with
    ``greedy [...]`` the actions a*; differentiable in the network's parameters.

    Each hidden layer maps the box (centre c, radius r) to W c + b, |W| r and the ReLU clips
    its ends; the last layer is taken on the differences Q(a) - Q(a*) directly (rows
    W[a] - W[a*]), which is tighter than subtracting two intervals. At ``eps`` 0 it is the
    margin gap itself (:func:`margin_gap`)."""
    layers = check_ibp_network(q_network, obs)
    centre = obs
    radius = torch.full_like(obs, float(eps))
    for layer in layers[:-1]:
        centre = nn.functional.linear(centre, layer.weight, layer.bias)
        radius = nn.functional.linear(radius, layer.weight.abs())
        low, high = torch.relu(centre - radius), torch.relu(centre + radius)
        centre, radius = (high + low) / 2, (high - low) / 2
    last = layers[-1]
    w = last.weight - last.weight[greedy].unsqueeze(-2)  # [..., A, h]: rows W[a] - W[a*]
    bound = (w @ centre.unsqueeze(-1)).squeeze(-1) + (w.abs() @ radius.unsqueeze(-1)).squeeze(-1)
    if last.bias is not None:
        bound = bound + last.bias - last.bias[greedy].unsqueeze(-1)
    is_greedy = nn.functional.one_hot(greedy, last.out_features).bool()
    return bound.masked_fill(is_greedy, float("-inf")).max(-1).values


def ibp_regulariser(q_network: nn.Module, obs: Tensor, *, eps: float, margin: float = 0.0
                    ) -> Tensor:
    """SA-DQN's hinge on the interval bound (``DQNConfig.robust == "sa_ibp"``; module
    docs): mean_s relu(:func:`ibp_margin_bound` + margin), a*(s) the greedy actions at the
    clean observations."""
    obs = obs.detach().float()
    with torch.no_grad():
        greedy = q_network(obs).argmax(-1)
    return torch.relu(ibp_margin_bound(q_network, obs, greedy, eps) + margin).mean()


def set_regulariser(q_network: nn.Module, state: Tensor, observe: Callable[[Tensor], Tensor],
                    perturb_set: Tensor, perturb_mask: Tensor, *, margin: float = 0.0
                    ) -> Tensor:
    """The SA-DQN hinge over a grid's perturbation sets B(s) instead of an eps-ball
    (``DQNConfig.robust == "sa_set"``), with the inner maximum taken exactly:

        R(theta) = mean_s max_{s_hat in B(s)} relu(max_{a != a*} Q(o(s_hat), a)
                                                    - Q(o(s_hat), a*) + margin),

    a*(s) = argmax_a Q(o(s), a) at the clean observation o(s). On a grid the adversary
    chooses within B(s) (the paper's set-up, Appendix B.2), so B(s) is the set SA-DQN's
    robustness certificate has to cover; its few candidates are enumerated (one forward
    pass over ``[B, |B(s)|]`` observations), where the ball needs PGD. The gradient flows
    through the worst candidate's Q-values (the maximiser is held fixed, as in the paper).

    Args:
        q_network: ``[..., *obs] -> [..., A]``.
        state: ``[B]`` long true states of the minibatch.
        observe: ``[...] long -> [..., *obs]``, the observation of states (the env's
            ``obs_mode``; a table lookup on small grids).
        perturb_set, perturb_mask: ``[S, J]`` B(s) padded, and which entries are real.
        margin: the hinge constant c (module docs).
    """
    cand = perturb_set[state]  # [B, J]
    with torch.no_grad():
        greedy = q_network(observe(state)).argmax(-1)  # [B]
    q = q_network(observe(cand))  # [B, J, A]
    violation = margin_violation(q, greedy.unsqueeze(1).expand(cand.shape), margin)
    # relu >= 0, and B(s) always holds s itself: padding entries at 0 leave the max alone
    return violation.masked_fill(~perturb_mask[state], 0.0).max(1).values.mean()
