"""Attacks on continuous observations: an L-inf ball of radius ``eps`` in raw units.

- :class:`EpsBallAttack`: uniform noise in the ball (the continuous "Uniform");
- :class:`PGDAttack`: projected gradient descent on a Q-network (Zhang et al. 2020,
  SA-DQN's attack); the critic adversary's continuous face.

Every attack checks ``|obs_hat - obs|_inf <= eps`` (+ ``BALL_TOLERANCE``) and raises
:class:`RuntimeError` otherwise (not an ``assert``, so it survives ``python -O``). The ball
is in raw observation units, never after a running normaliser (attack strength would drift
with the normaliser's statistics).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from .env_attacks import EnvAttack, Perturbation, attack_generator, check_q_network
from .mlp_gradient import ReluMLP, objective, relu_mlp, scripted_descend
from .projection import as_bound, project_ball

__all__ = ["BALL_TOLERANCE", "PGD_OBJECTIVES", "EpsBallAttack", "PGDAttack", "check_ball",
           "project_ball"]

#: slack of the eps-ball check (raw observation units)
BALL_TOLERANCE = 1e-6


def _check_eps(eps) -> float:
    try:
        value = float(eps)
    except (TypeError, ValueError):
        value = float("nan")
    if isinstance(eps, bool) or not math.isfinite(value) or value < 0:
        raise ValueError(f"eps must be a finite number >= 0 (raw observation units), "
                         f"got {eps!r}")
    return value


def check_ball(observation_hat: Tensor, observation: Tensor, eps: float, who: str) -> None:
    """Raise :class:`RuntimeError` unless ``|obs_hat - obs|_inf <= eps + BALL_TOLERANCE``."""
    if observation_hat.shape != observation.shape:
        raise RuntimeError(f"{who} changed the observation shape: "
                           f"{tuple(observation.shape)} -> {tuple(observation_hat.shape)}")
    if observation.numel() == 0:
        return
    gap = float((observation_hat.detach().to(torch.float64)
                 - observation.detach().to(torch.float64)).abs().max())
    if not gap <= eps + BALL_TOLERANCE:  # also catches NaN
        raise RuntimeError(f"{who} left the L-inf ball: |obs_hat - obs|_inf = {gap:.6g} > "
                           f"eps = {eps:.6g}")


def _check_target(target: Tensor, batch_shape: torch.Size, num_actions: int) -> None:
    if target.shape != batch_shape:
        raise ValueError(f"target must be one action per observation, shape "
                         f"{tuple(batch_shape)}; got {tuple(target.shape)}")
    if target.numel() and not (0 <= int(target.min()) and int(target.max()) < num_actions):
        raise ValueError(f"target actions must lie in [0, {num_actions}); got "
                         f"{int(target.min())}..{int(target.max())}")


def _check_float(observation: Tensor, who: str) -> None:
    if not observation.is_floating_point():
        raise ValueError(f"{who} needs floating-point (continuous) observations, got "
                         f"{observation.dtype}; use a grid attack for discrete ones")


class EpsBallAttack(EnvAttack):
    """Uniform noise in the L-inf ball of radius ``eps`` (raw observation units): the
    continuous analogue of the paper's Uniform perturbation (Appendix B.2, item 1).

    obs_hat = clip(obs + U[-eps, eps]^d, low, high), kept inside the ball.

    Args:
        eps: radius >= 0.
        low, high: optional bounds of valid observations (scalars or ``[*obs]``).
        seed: seed of the attack's ``torch.Generator``.
        generator: that generator itself instead (:mod:`neural_samm.rng`).
    """

    name = "eps_ball"

    def __init__(self, eps: float, low=None, high=None, *, seed: int | None = None,
                 generator: torch.Generator | None = None):
        self.eps = _check_eps(eps)
        self.low, self.high = low, high
        self.generator = attack_generator(seed, generator)

    def perturb(self, observation: Tensor, state: Tensor | None = None) -> Perturbation:
        _check_float(observation, "EpsBallAttack")
        u = torch.rand(observation.shape, generator=self.generator, dtype=torch.float64)
        noise = (2 * u - 1).to(observation.device) * self.eps
        out = project_ball(observation.to(torch.float64) + noise, observation, self.eps,
                           self.low, self.high)
        check_ball(out, observation, self.eps, "EpsBallAttack")
        return Perturbation(out, None)

    def __repr__(self) -> str:
        return f"EpsBallAttack(eps={self.eps})"


PGD_OBJECTIVES = ("clean_action_q", "target_cross_entropy")


class PGDAttack(EnvAttack):
    """Projected gradient descent in the L-inf ball of radius ``eps`` (raw observation
    units) against a Q-network, as in SA-DQN (Zhang et al. 2020).

    Objective (minimised by the adversary), with Q0 = Q(obs) the clean Q-values:

    - ``targeted=False`` (``"clean_action_q"``): Q(obs_hat, a*) with a* = argmax_a Q0, the
      Q-value of the clean greedy action (so the agent's action looks worse);
    - ``targeted=True`` (``"target_cross_entropy"``): the cross-entropy
      -log softmax(Q(obs_hat))[a_w] towards the worst clean action a_w = argmin_a Q0.

    Steps: ``x <- Proj(x - step_size * sign(grad))`` from ``x = obs`` (or a uniform random
    start with ``random_start``); the attack returns the iterate with the lowest objective
    (the start included), so the objective never exceeds its value at the start. Gradients
    are taken only with respect to the observation (the network's ``.grad`` is untouched)
    under ``torch.enable_grad()`` (collectors run under ``no_grad``) and outside inference
    mode. The Q-network is read at every call (live weights).

    Args:
        q_network: callable ``[*B, *obs] -> [*B, A]``.
        eps: radius >= 0.
        steps: number of gradient steps >= 1.
        step_size: default ``2.5 * eps / steps``.
        targeted: see above.
        low, high: optional bounds of valid observations.
        random_start: start from a uniform point of the ball instead of obs.
        seed: seed of the random start.
        generator: draw the random start from this generator instead (:mod:`neural_samm.rng`).
    """

    name = "pgd"

    def __init__(self, q_network: nn.Module, eps: float, steps: int = 10,
                 step_size: float | None = None, targeted: bool = False, *, low=None,
                 high=None, random_start: bool = False, seed: int | None = None,
                 generator: torch.Generator | None = None):
        self.q_network = check_q_network(q_network)
        self.eps = _check_eps(eps)
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps must be an int >= 1, got {steps!r}")
        self.steps = steps
        if step_size is None:
            step_size = 2.5 * self.eps / steps
        try:
            step = float(step_size)
        except (TypeError, ValueError):
            step = float("nan")
        if not math.isfinite(step) or step < 0:
            raise ValueError(f"step_size must be a finite number >= 0, got {step_size!r}")
        self.step_size = step
        self.targeted = bool(targeted)
        self.objective = PGD_OBJECTIVES[int(self.targeted)]
        self.low, self.high = low, high
        self.random_start = bool(random_start)
        self.generator = attack_generator(seed, generator)
        self._last: tuple | None = None  # q_values_at's record of the last descent

    #: ``[*B]`` the adversary's objective (lower is better for it)
    _loss = staticmethod(objective)

    def perturb(self, observation: Tensor, state: Tensor | None = None) -> Perturbation:
        return self._descend(observation, None)

    def perturb_towards(self, observation: Tensor, target: Tensor) -> Perturbation:
        """The targeted descent (the cross-entropy objective whatever ``targeted`` says)
        towards the given actions ``target [*B]`` instead of the worst clean ones: the
        actor of a policy-perturbation adversary (PA-AD, Sun et al. 2022), whose director
        picks the action to induce (:mod:`neural_samm.rl.deep.director`)."""
        return self._descend(observation, torch.as_tensor(target, dtype=torch.long))

    def _descend(self, observation: Tensor, target: Tensor | None) -> Perturbation:
        """The descent; one forward pass per iterate (the start's doubles as the clean
        pass when it starts at obs) and one backward per step; the last iterate's forward
        runs without a graph. Forward values do not depend on the grad mode, so for a
        network whose forward pass is deterministic and stateless (no dropout, no batch norm
        in training mode) this is the textbook loop's arithmetic (separate clean pass
        included) to the bit. A plain ReLU MLP descends in
        :func:`~.mlp_gradient.descend` (autograd's own kernels in one TorchScript call, the
        same bits); any other network with autograd, here."""
        _check_float(observation, "PGDAttack")
        targeted = self.targeted if target is None else True
        mlp = relu_mlp(self.q_network, observation)
        if mlp is not None:  # inference_mode(False): a plain tensor comes back
            if not (torch.is_inference_mode_enabled() or torch.is_grad_enabled()):
                return self._descend_mlp(mlp, observation, target, targeted)  # collectors
            with torch.inference_mode(False), torch.no_grad():
                return self._descend_mlp(mlp, observation, target, targeted)
        with torch.inference_mode(False), torch.enable_grad():
            # an inference tensor cannot enter autograd
            obs = observation.detach().clone()
            x = self._start(obs)
            q, x_grad = self._autograd_pass(x)
            if q.dim() < 1:
                raise ValueError("q_network must return Q-values [..., A]")
            if target is None:
                if self.random_start:  # the target comes from the clean observation
                    with torch.no_grad():
                        q0 = self.q_network(obs)
                else:
                    q0 = q.detach()
                target = q0.argmin(-1) if targeted else q0.argmax(-1)
            else:
                _check_target(target, q.shape[:-1], q.shape[-1])
            target = target.to(q.device).unsqueeze(-1)
            event = obs.dim() - (q.dim() - 1)
            loss = self._loss(q, target, targeted)
            best, best_loss = x.detach(), loss.detach()
            for t in range(1, self.steps + 1):
                grad = self._autograd_gradient(loss, x_grad)
                x = project_ball(x.detach() - self.step_size * grad.sign(), obs, self.eps,
                                 self.low, self.high)
                if t < self.steps:
                    q, x_grad = self._autograd_pass(x)
                else:
                    with torch.no_grad():
                        q = self.q_network(x)
                loss = self._loss(q, target, targeted)
                better = loss.detach() < best_loss
                best_loss = torch.where(better, loss.detach(), best_loss)
                best = torch.where(better.reshape(*better.shape, *([1] * event)),
                                   x.detach(), best)
        best = best.detach()
        check_ball(best, observation, self.eps, "PGDAttack")
        return Perturbation(best, None)

    def _start(self, obs: Tensor) -> Tensor:
        """The first iterate: ``obs``, or a uniform point of the ball (``random_start``)."""
        if not self.random_start:
            return obs
        u = torch.rand(obs.shape, generator=self.generator, dtype=torch.float64)
        return project_ball(obs.to(torch.float64) + (2 * u - 1).to(obs.device) * self.eps,
                            obs, self.eps, self.low, self.high)

    def _descend_mlp(self, mlp: ReluMLP, observation: Tensor, target: Tensor | None,
                     targeted: bool) -> Perturbation:
        weights, biases = mlp.parameters()
        if target is not None:
            _check_target(target, observation.shape[:-1], weights[-1].shape[0])
            target = target.to(observation.device)
        start = self._start(observation) if self.random_start else None
        best, best_q, inside = scripted_descend.on(observation.device)(
            observation, start, weights, biases, self.eps, self.step_size, self.steps,
            targeted, as_bound(self.low, observation), as_bound(self.high, observation),
            target)
        if not inside:  # the descent's own check of the ball failed: measure and say
            check_ball(best, observation, self.eps, "PGDAttack")
        params = weights + [b for b in biases if b is not None]
        self._last = (best, best._version, best_q, params, [p._version for p in params])
        return Perturbation(best, None)

    def q_values_at(self, observation: Tensor) -> Tensor | None:
        """The Q-values the last descent computed at the observation it returned, if
        ``observation`` is that very tensor, unchanged (else ``None``). A policy acting on
        what the attack shows it would compute them again:
        :class:`~neural_samm.rl.deep.explore.EpsilonGreedyQPolicy` reads them here instead
        (the same values: the descent's forward pass is the network's, op for op). Only the
        plain-MLP descent records them (several envs: not after a step where one resets,
        whose rows TorchRL merges into a new tensor). They hold while the weights do: an
        in-place change of a weight (``load_state_dict``, ``copy_``, a plain optimiser)
        advances its version counter, which is checked here, but a fused optimiser's step
        does not, so whoever steps one calls :meth:`forget` (the DQN learner does, after
        every step of its fused Adam)."""
        last = self._last
        if last is None or observation is not last[0] or observation._version != last[1]:
            return None
        for p, version in zip(last[3], last[4], strict=True):
            if p._version != version:
                return None
        return last[2]

    def forget(self) -> None:
        """Drop the record :meth:`q_values_at` reads (the network's weights changed)."""
        self._last = None

    def _autograd_pass(self, x: Tensor) -> tuple[Tensor, Tensor]:
        x = x.detach().requires_grad_(True)
        return self.q_network(x), x

    @staticmethod
    def _autograd_gradient(loss: Tensor, x: Tensor) -> Tensor:
        (grad,) = torch.autograd.grad(loss.sum(), x)
        return grad

    def __repr__(self) -> str:
        return (f"PGDAttack(eps={self.eps}, steps={self.steps}, step_size={self.step_size}, "
                f"targeted={self.targeted})")


