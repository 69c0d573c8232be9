"""Observation attacks for environments: the adversaries' environment face.

The tabular adversaries (:mod:`.simple`, :mod:`.critic`, :mod:`.optimal`) return kernels
nu(s_hat | s); the classes here perturb the observations an agent receives while it acts in
an environment, so any learner (tabular, DQN, a policy network) can be trained or evaluated
under attack. The world moves on the true state; only the observation changes.

Attack strategies (each a small class with :meth:`EnvAttack.perturb`):

- discrete perturbation sets of a grid world (the paper's set-up, Appendix B.2), reading
  the true state index ``s`` and showing ``grid.observe(nu(s), obs_mode)``:

  * :class:`UniformSetAttack`: nu(s) ~ Uniform(B(s)), the paper's "Random/Uniform"
    perturbation (Appendix B.2, item 1);
  * :class:`GoalDistanceAttack`: the state of B(s) farthest from the goal, the paper's "RS"
    adversary (Appendix B.2, item 2), via the tabular :class:`GoalDistanceAdversary`;
  * :class:`CriticAttack`: argmin_{s_hat in B(s)} max_a Q(obs(s_hat), a), the paper's critic
    adversary (Appendix B.2, item 3) with V = max_a Q read from the agent's live Q-network;
  * :class:`OptimalAttack`: samples a tabular kernel, e.g. the optimal adversary nu*(pi) of
    Theorem 1 from :func:`~neural_samm.adversaries.solve_optimal_adversary`;

- continuous observations (an L-inf ball of radius ``eps`` in raw observation units):

  * :class:`EpsBallAttack`: uniform noise in the ball (the continuous "Uniform");
  * :class:`PGDAttack`: projected gradient descent on a Q-network (Zhang et al. 2020,
    SA-DQN's attack).

Every grid attack checks that the state it shows lies in B(s), and every ball attack that
``|obs_hat - obs|_inf <= eps`` (+1e-6); a violation raises :class:`RuntimeError` (not an
``assert``, so it survives ``python -O``).

:class:`ObservationAttack` is the TorchRL :class:`~torchrl.envs.Transform` that applies a
strategy at reset and at every step, keeps the clean observation under ``clean_key`` and,
for grid attacks, the shown state nu(s) under ``"shown_state"``. The gymnasium counterpart
is :class:`~neural_samm.adversaries.gym_wrappers.ObservationAttackWrapper`.

Examples:
    >>> import torch
    >>> from neural_samm.samdp import paper_grid
    >>> attack = UniformSetAttack(paper_grid(), "coords", seed=0)
    >>> out = attack.perturb(paper_grid().observe(torch.tensor([0, 12]), "coords"),
    ...                      torch.tensor([0, 12]))
    >>> out.observation.shape, out.shown_state.shape
    (torch.Size([2, 2]), torch.Size([2]))
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from torch import Tensor, nn
from torchrl.data import Bounded
from torchrl.envs import Transform

from ..samdp import OBSERVATION_MODES, GridWorld, PerturbationKernel
from .simple import GoalDistanceAdversary, first_best

__all__ = [
    "ENV_ATTACK_KINDS",
    "PGD_OBJECTIVES",
    "CriticAttack",
    "EnvAttack",
    "EpsBallAttack",
    "GoalDistanceAttack",
    "GridAttack",
    "NoAttack",
    "ObservationAttack",
    "OptimalAttack",
    "PGDAttack",
    "Perturbation",
    "UniformSetAttack",
    "check_ball",
    "make_env_attack",
    "observation_attack_factory",
    "project_ball",
]

#: slack of the eps-ball check (raw observation units)
BALL_TOLERANCE = 1e-6
#: relative tie tolerance of the critic's argmin (float32 Q-networks): ties go to B(s)[0] = s
CRITIC_TIE_TOL = 1e-6


class Perturbation(NamedTuple):
    """What an attack returns.

    Attributes:
        observation: the perturbed observation, same shape and dtype as the clean one.
        shown_state: ``[*B]`` long, the state nu(s) shown (grid attacks), else ``None``.
    """

    observation: Tensor
    shown_state: Tensor | None


def _generator(seed: int | None) -> torch.Generator:
    """A CPU generator; without a seed it is drawn from torch's global RNG (so
    ``torch.manual_seed`` makes the attack reproducible too)."""
    if seed is None:
        seed = int(torch.randint(2**62, (), dtype=torch.long))
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed must be an int or None, got {seed!r}")
    return torch.Generator().manual_seed(seed)


def _check_eps(eps) -> float:
    try:
        value = float(eps)
    except (TypeError, ValueError):
        value = float("nan")
    if isinstance(eps, bool) or not math.isfinite(value) or value < 0:
        raise ValueError(f"eps must be a finite number >= 0 (raw observation units), "
                         f"got {eps!r}")
    return value


class EnvAttack:
    """Base class of the environment attack strategies.

    Subclasses implement :meth:`perturb`. ``needs_state`` says whether the attack reads the
    true state index (the grid attacks); ``is_grid`` whether it reports ``shown_state``.
    """

    needs_state: bool = False
    is_grid: bool = False
    name: str = "attack"

    def perturb(self, observation: Tensor, state: Tensor | None = None) -> Perturbation:
        """Perturb a batch of observations.

        Args:
            observation: ``[*B, *obs]`` clean observations.
            state: ``[*B]`` long true state indices (grid attacks), else ignored.

        Returns:
            :class:`Perturbation` with the perturbed observation ``[*B, *obs]``.
        """
        raise NotImplementedError

    def __call__(self, observation: Tensor, state: Tensor | None = None) -> Perturbation:
        return self.perturb(observation, state)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class NoAttack(EnvAttack):
    """No perturbation (the clean environment); for grids it still reports shown = s."""

    name = "none"

    def perturb(self, observation, state=None) -> Perturbation:
        shown = None if state is None else torch.as_tensor(state, dtype=torch.long)
        return Perturbation(observation, shown)


# ------------------------------------------------------------------ discrete sets (grids)
class GridAttack(EnvAttack):
    """Base of the attacks on a grid world's discrete perturbation sets B(s).

    Subclasses implement :meth:`shown_states` (``state [N] -> shown [N]``); this class
    turns shown states into observations with ``grid.observe(shown, obs_mode)`` and checks
    that every shown state is in B(s).

    Args:
        grid: the :class:`~neural_samm.samdp.GridWorld` (B(s) from ``grid.build()``).
        obs_mode: ``"index"``, ``"coords"``, ``"one_hot"`` or ``"image"``; must be the
            environment's observation mode.
        seed: seed of the attack's own ``torch.Generator`` (stochastic attacks).
    """

    needs_state = True
    is_grid = True

    def __init__(self, grid: GridWorld, obs_mode: str, *, seed: int | None = None):
        if not isinstance(grid, GridWorld):
            raise ValueError(f"grid must be a GridWorld, got {type(grid).__name__}")
        if obs_mode not in OBSERVATION_MODES:
            raise ValueError(f"obs_mode must be one of {', '.join(OBSERVATION_MODES)}; "
                             f"got {obs_mode!r}")
        self.grid = grid
        self.obs_mode = obs_mode
        samdp = grid.build()
        self.num_states = samdp.num_states
        self.perturb_set = samdp.perturb_set  # [S, J]
        self.perturb_mask = samdp.perturb_mask  # [S, J]
        self.generator = _generator(seed)
        self._cache: dict[tuple[str, torch.device], Tensor] = {}

    def _on(self, name: str, device: torch.device) -> Tensor:
        key = (name, device)
        if key not in self._cache:
            self._cache[key] = getattr(self, name).to(device)
        return self._cache[key]

    def shown_states(self, state: Tensor) -> Tensor:
        """``[N]`` long: the state shown at each true state of ``state [N]``."""
        raise NotImplementedError

    def state_from_observation(self, observation: Tensor) -> Tensor:
        """``[*B]`` long: the true state behind clean observations (when no ``state`` is
        given): the index itself, ``row * cols + col``, the one-hot's or the agent
        channel's argmax."""
        grid = self.grid
        if self.obs_mode == "index":
            return observation.long()
        if self.obs_mode == "coords":
            rc = observation.round().long()
            return rc[..., 0] * grid.cols + rc[..., 1]
        if self.obs_mode == "one_hot":
            return observation.argmax(-1)
        return observation[..., 0, :, :].flatten(-2).argmax(-1)

    def perturb(self, observation: Tensor, state: Tensor | None = None) -> Perturbation:
        if state is None:
            state = self.state_from_observation(observation)
        state = torch.as_tensor(state, dtype=torch.long, device=observation.device)
        flat = state.reshape(-1)
        if flat.numel() and (flat.min() < 0 or flat.max() >= self.num_states):
            raise ValueError(f"{type(self).__name__}: state indices must be in "
                             f"[0, {self.num_states}); got {flat.min()}..{flat.max()}")
        shown = self.shown_states(flat)
        self.check_in_set(flat, shown)
        obs_hat = self.grid.observe(shown, self.obs_mode)
        if obs_hat.numel() != observation.numel():
            raise ValueError(
                f"{type(self).__name__}: observations of shape {tuple(observation.shape)} do "
                f"not match obs_mode={self.obs_mode!r} for states of shape "
                f"{tuple(state.shape)}; is the environment's obs_mode {self.obs_mode!r}?")
        obs_hat = obs_hat.reshape(observation.shape).to(observation.dtype)
        return Perturbation(obs_hat, shown.reshape(state.shape))

    def check_in_set(self, state: Tensor, shown: Tensor) -> None:
        """Raise :class:`RuntimeError` unless ``shown[i]`` is in B(``state[i]``)."""
        ps = self._on("perturb_set", state.device)[state]
        pm = self._on("perturb_mask", state.device)[state]
        inside = ((ps == shown.unsqueeze(1)) & pm).any(1)
        if not bool(inside.all()):
            i = int((~inside).nonzero()[0, 0])
            raise RuntimeError(f"{type(self).__name__} showed state {int(shown[i])} at true "
                               f"state {int(state[i])}, outside B(s)")

    def _sample(self, state: Tensor, index: Tensor, weight: Tensor) -> Tensor:
        """Draw one entry per row of the kernel rows ``index/weight [S, J]`` at ``state``."""
        w = self._on(weight, state.device)[state]
        cdf = w.cumsum(1)
        u = torch.rand(state.shape[0], 1, generator=self.generator, dtype=torch.float64)
        u = u.to(state.device) * cdf[:, -1:]
        j = torch.searchsorted(cdf, u, right=True).clamp_max(w.shape[1] - 1)
        return self._on(index, state.device)[state].gather(1, j).squeeze(1)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(obs_mode={self.obs_mode!r})"


class UniformSetAttack(GridAttack):
    """nu(s) ~ Uniform(B(s)): the paper's random perturbation (Appendix B.2, item 1).

    Args:
        grid, obs_mode, seed: see :class:`GridAttack`.
    """

    name = "uniform"

    def __init__(self, grid: GridWorld, obs_mode: str, *, seed: int | None = None):
        super().__init__(grid, obs_mode, seed=seed)
        mask = self.perturb_mask.to(torch.float64)
        self.uniform_weight = mask / mask.sum(1, keepdim=True)  # [S, J]

    def shown_states(self, state: Tensor) -> Tensor:
        return self._sample(state, "perturb_set", "uniform_weight")


class GoalDistanceAttack(GridAttack):
    """The paper's "RS" adversary (Appendix B.2, item 2): show the state of B(s) farthest
    from the goal in Manhattan distance; ties go to B(s)[0] = s.

    The choice is the tabular :class:`~neural_samm.adversaries.GoalDistanceAdversary`
    kernel, looked up per state (deterministic).

    Args:
        grid, obs_mode: see :class:`GridAttack`.
    """

    name = "rs"

    def __init__(self, grid: GridWorld, obs_mode: str, *, seed: int | None = None):
        super().__init__(grid, obs_mode, seed=seed)
        kernel = GoalDistanceAdversary.from_grid(grid).attack(grid.build())
        self.table = kernel.shown_state()  # [S]

    def shown_states(self, state: Tensor) -> Tensor:
        return self._on("table", state.device)[state]


class OptimalAttack(GridAttack):
    """Samples nu(. | s) from a tabular kernel, e.g. the optimal adversary nu*(pi) of
    Theorem 1 (``solve_optimal_adversary(samdp, policy, reward).sparse``).

    Args:
        kernel: a :class:`~neural_samm.samdp.PerturbationKernel` over the grid's states,
            supported on B(s); an :class:`~neural_samm.adversaries.OptimalAdversaryResult`
            (its ``.sparse``) or a dense ``[S, S]`` tensor is converted.
        grid, obs_mode, seed: see :class:`GridAttack`.

    Raises:
        ValueError: when the kernel has the wrong number of states or puts mass outside
            B(s).
    """

    name = "optimal"

    def __init__(self, kernel: PerturbationKernel | Tensor, grid: GridWorld, obs_mode: str,
                 *, seed: int | None = None):
        super().__init__(grid, obs_mode, seed=seed)
        if hasattr(kernel, "sparse") and isinstance(kernel.sparse, PerturbationKernel):
            kernel = kernel.sparse  # an OptimalAdversaryResult
        if isinstance(kernel, Tensor):
            kernel = PerturbationKernel.from_dense(kernel)
        if not isinstance(kernel, PerturbationKernel):
            raise ValueError(f"kernel must be a PerturbationKernel or a dense [S, S] tensor, "
                             f"got {type(kernel).__name__}")
        if kernel.num_states != self.num_states:
            raise ValueError(f"kernel has {kernel.num_states} states, the grid "
                             f"{self.num_states}")
        kernel = kernel.to("cpu")
        inside = kernel.supported_on(self.perturb_set, self.perturb_mask)
        if not bool(inside.all()):
            raise ValueError(f"kernel puts mass outside B(s) at state "
                             f"{int((~inside).nonzero()[0, 0])}")
        self.kernel = kernel
        self.kernel_index = kernel.index
        self.kernel_weight = kernel.weight.to(torch.float64)

    def shown_states(self, state: Tensor) -> Tensor:
        return self._sample(state, "kernel_index", "kernel_weight")


def _check_q_network(q_network) -> Callable[[Tensor], Tensor]:
    if q_network is None:
        raise ValueError("q_network is required: a module mapping observations "
                         "[..., *obs] to Q-values [..., A]")
    if not callable(q_network):
        raise ValueError(f"q_network must be callable (an nn.Module), got "
                         f"{type(q_network).__name__}")
    if hasattr(q_network, "in_keys") and hasattr(q_network, "out_keys"):
        raise ValueError("q_network must map tensors to tensors (observation -> Q [..., A]); "
                         "got a TensorDictModule: pass its value network (e.g. "
                         "QValueActor(...).module[0].module)")
    return q_network


class CriticAttack(GridAttack):
    """The paper's critic adversary (Appendix B.2, item 3) on B(s), batched:
    nu(s) = argmin_{s_hat in B(s)} V(s_hat), V(s_hat) = max_a Q(obs(s_hat), a).

    The Q-network is called at every perturbation, so it reads the live weights of a
    learner (a DQN attacked by its own critic). Scores are compared in float64 with a
    relative tie tolerance ``CRITIC_TIE_TOL``; ties go to the first entry of B(s), which is
    s itself (no perturbation unless it lowers the value).

    Args:
        q_network: callable ``[..., *obs] -> [..., A]`` (an ``nn.Module``).
        grid, obs_mode: see :class:`GridAttack`.

    Cost: one forward pass over ``min(S, N * J)`` observations per call (all S states when
    that is smaller than the N * J candidates of a batch of N).
    """

    name = "critic"

    def __init__(self, q_network: nn.Module, grid: GridWorld, obs_mode: str, *,
                 seed: int | None = None):
        super().__init__(grid, obs_mode, seed=seed)
        self.q_network = _check_q_network(q_network)

    @torch.no_grad()
    def values(self, states: Tensor) -> Tensor:
        """``[*states]`` float64: V(s_hat) = max_a Q(obs(s_hat), a) from the Q-network."""
        q = self.q_network(self.grid.observe(states, self.obs_mode))
        if q.shape[:-1] != states.shape:
            raise ValueError(f"q_network returned shape {tuple(q.shape)} for {states.numel()} "
                             f"observations; expected [..., A]")
        return q.max(-1).values.to(torch.float64)

    def shown_states(self, state: Tensor) -> Tensor:
        ps = self._on("perturb_set", state.device)[state]  # [N, J]
        pm = self._on("perturb_mask", state.device)[state]
        if self.num_states <= ps.numel():
            score = self.values(torch.arange(self.num_states, device=state.device))[ps]
        else:
            score = self.values(ps)
        j = first_best(score, pm, largest=False, tie_tol=CRITIC_TIE_TOL)
        return ps.gather(1, j.unsqueeze(1)).squeeze(1)

    def __repr__(self) -> str:
        return f"CriticAttack(obs_mode={self.obs_mode!r})"


# ------------------------------------------------------------------ continuous balls
def _as_bound(value, like: Tensor) -> Tensor | None:
    if value is None:
        return None
    return torch.as_tensor(value, dtype=torch.float64, device=like.device)


def project_ball(x: Tensor, observation: Tensor, eps: float, low=None, high=None) -> Tensor:
    """Project ``x`` onto {y : |y - obs|_inf <= eps} (and into [low, high] where that
    keeps it in the ball), exactly in the observation's dtype.

    Computed in float64 and rounded to ``observation.dtype``; entries the rounding pushes
    out of the ball are stepped back towards the observation with ``nextafter``.

    Args:
        x, observation: ``[*B, *obs]`` floating tensors.
        eps: the radius (raw units).
        low, high: optional bounds broadcastable to ``[*obs]``.
    """
    od = observation.detach().to(torch.float64)
    xd = x.detach().to(torch.float64)
    lo, hi = _as_bound(low, od), _as_bound(high, od)
    if lo is not None:
        xd = torch.maximum(xd, lo)
    if hi is not None:
        xd = torch.minimum(xd, hi)
    xd = torch.minimum(torch.maximum(xd, od - eps), od + eps)
    out = xd.to(observation.dtype)
    target = observation.detach()
    for _ in range(8):
        bad = (out.to(torch.float64) - od).abs() > eps
        if not bool(bad.any()):
            break
        out = torch.where(bad, torch.nextafter(out, target), out)
    return out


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
    """

    name = "eps_ball"

    def __init__(self, eps: float, low=None, high=None, *, seed: int | None = None):
        self.eps = _check_eps(eps)
        self.low, self.high = low, high
        self.generator = _generator(seed)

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
    """

    name = "pgd"

    def __init__(self, q_network: nn.Module, eps: float, steps: int = 10,
                 step_size: float | None = None, targeted: bool = False, *, low=None,
                 high=None, random_start: bool = False, seed: int | None = None):
        self.q_network = _check_q_network(q_network)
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
        self.generator = _generator(seed)

    def _loss(self, q: Tensor, target: Tensor) -> Tensor:
        """``[*B]`` the adversary's objective (lower is better for it)."""
        if self.targeted:
            return -torch.log_softmax(q, -1).gather(-1, target).squeeze(-1)
        return q.gather(-1, target).squeeze(-1)

    def perturb(self, observation: Tensor, state: Tensor | None = None) -> Perturbation:
        _check_float(observation, "PGDAttack")
        with torch.inference_mode(False), torch.enable_grad():
            obs = observation.detach().clone()
            with torch.no_grad():
                q0 = self.q_network(obs)
            if q0.dim() < 1:
                raise ValueError("q_network must return Q-values [..., A]")
            target = (q0.argmin(-1) if self.targeted else q0.argmax(-1)).unsqueeze(-1)
            event = obs.dim() - (q0.dim() - 1)
            x = obs
            if self.random_start:
                u = torch.rand(obs.shape, generator=self.generator, dtype=torch.float64)
                x = project_ball(obs.to(torch.float64) + (2 * u - 1).to(obs.device) * self.eps,
                                 obs, self.eps, self.low, self.high)
            best, best_loss = x.detach().clone(), None
            for t in range(self.steps + 1):
                x = x.detach().requires_grad_(t < self.steps)
                loss = self._loss(self.q_network(x), target)
                if best_loss is None:
                    best_loss = loss.detach().clone()
                else:
                    better = loss.detach() < best_loss
                    best_loss = torch.where(better, loss.detach(), best_loss)
                    best = torch.where(better.reshape(*better.shape, *([1] * event)),
                                       x.detach(), best)
                if t == self.steps:
                    break
                (grad,) = torch.autograd.grad(loss.sum(), x)
                x = project_ball(x.detach() - self.step_size * grad.sign(), obs, self.eps,
                                 self.low, self.high)
        best = best.detach()
        check_ball(best, observation, self.eps, "PGDAttack")
        return Perturbation(best, None)

    def __repr__(self) -> str:
        return (f"PGDAttack(eps={self.eps}, steps={self.steps}, step_size={self.step_size}, "
                f"targeted={self.targeted})")


# ------------------------------------------------------------------ factory
ENV_ATTACK_KINDS = ("none", "uniform", "eps_ball", "rs", "critic", "pgd", "optimal")


def _need(value, what: str, kind: str):
    if value is None:
        raise ValueError(f"env attack kind {kind!r} needs {what}")
    return value


def make_env_attack(kind: str, *, grid: GridWorld | None = None, obs_mode: str | None = None,
                    q_network: nn.Module | None = None, eps: float | None = None,
                    kernel: PerturbationKernel | Tensor | None = None, low=None, high=None,
                    steps: int = 10, step_size: float | None = None, targeted: bool = False,
                    random_start: bool = False, seed: int | None = None) -> EnvAttack:
    """Build an environment attack by name.

    Kinds and what they need:

    - ``"none"``: nothing;
    - ``"uniform"`` (Appendix B.2 item 1), ``"rs"`` (item 2): ``grid``, ``obs_mode``;
    - ``"critic"`` (item 3): ``q_network``, ``grid``, ``obs_mode``;
    - ``"optimal"`` (Theorem 1): ``kernel``, ``grid``, ``obs_mode``;
    - ``"eps_ball"``: ``eps`` (``low``/``high`` optional);
    - ``"pgd"``: ``q_network``, ``eps`` (``steps``, ``step_size``, ``targeted``,
      ``random_start``, ``low``/``high`` optional).

    Raises:
        ValueError: for an unknown kind or a missing input (naming it).
    """
    if kind not in ENV_ATTACK_KINDS:
        raise ValueError(f"env attack kind must be one of {', '.join(ENV_ATTACK_KINDS)}; "
                         f"got {kind!r}")
    if kind == "none":
        return NoAttack()
    if kind in ("eps_ball", "pgd"):
        eps = _need(eps, "eps (the L-inf radius in raw observation units)", kind)
        if kind == "eps_ball":
            return EpsBallAttack(eps, low, high, seed=seed)
        return PGDAttack(_need(q_network, "q_network", kind), eps, steps, step_size, targeted,
                         low=low, high=high, random_start=random_start, seed=seed)
    grid = _need(grid, "grid (a GridWorld)", kind)
    obs_mode = _need(obs_mode, f"obs_mode (one of {', '.join(OBSERVATION_MODES)})", kind)
    if kind == "uniform":
        return UniformSetAttack(grid, obs_mode, seed=seed)
    if kind == "rs":
        return GoalDistanceAttack(grid, obs_mode, seed=seed)
    if kind == "critic":
        return CriticAttack(_need(q_network, "q_network", kind), grid, obs_mode, seed=seed)
    return OptimalAttack(_need(kernel, "kernel (a PerturbationKernel)", kind), grid, obs_mode,
                         seed=seed)


# ------------------------------------------------------------------ TorchRL transform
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
        attack: an :class:`EnvAttack` (see :func:`make_env_attack`).
        in_key: the observation key perturbed.
        clean_key: where the clean observation goes.
        state_key: the true-state key read by grid attacks.
        shown_key: where grid attacks write nu(s).

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from neural_samm.samdp import paper_grid
        >>> from neural_samm.samdp.torch_env import GridEnv
        >>> grid = paper_grid()
        >>> env = TransformedEnv(GridEnv(grid, batch_size=(64,), obs_mode="coords", seed=0),
        ...                      ObservationAttack(UniformSetAttack(grid, "coords", seed=0)))
        >>> td = env.rollout(10)
        >>> td["observation"].shape, td["clean_observation"].shape, td["shown_state"].shape
        (torch.Size([64, 10, 2]), torch.Size([64, 10, 2]), torch.Size([64, 10]))
    """

    def __init__(self, attack: EnvAttack, *, in_key: str = "observation",
                 clean_key: str = "clean_observation", state_key: str = "state",
                 shown_key: str = "shown_state"):
        if not isinstance(attack, EnvAttack):
            raise ValueError(f"attack must be an EnvAttack (see make_env_attack), got "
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


def observation_attack_factory(kind: str, **kwargs) -> Callable[[nn.Module], ObservationAttack]:
    """``q_network -> ObservationAttack``: the hook a learner (DQN) calls with its own
    Q-network; ``kwargs`` go to :func:`make_env_attack` (attacks that ignore the network,
    e.g. ``"uniform"``, ignore it). Key arguments of :class:`ObservationAttack`
    (``in_key``, ``clean_key``, ``state_key``, ``shown_key``) are split off."""
    transform_keys = ("in_key", "clean_key", "state_key", "shown_key")
    tkw = {k: kwargs.pop(k) for k in transform_keys if k in kwargs}
    if kind not in ENV_ATTACK_KINDS:
        raise ValueError(f"env attack kind must be one of {', '.join(ENV_ATTACK_KINDS)}; "
                         f"got {kind!r}")

    def build(q_network: nn.Module) -> ObservationAttack:
        kw = dict(kwargs)
        if kind in ("critic", "pgd"):
            kw["q_network"] = q_network
        return ObservationAttack(make_env_attack(kind, **kw), **tkw)

    return build
