"""The tabular sampler: N episodes of an observation policy under an adversary, all at once.

At each step t of an episode the world is in the true state s_t, the adversary shows the
agent o_t ~ nu(. | s_t) (an element of the perturbation set B(s_t)), the agent acts
a_t ~ pi(. | o_t) and the world moves on the *true* state, s_{t+1} ~ P(. | s_t, a_t) (paper
Section 4, Eq. 4-5). :func:`sample_demonstrations` draws every episode of a step at once by
inverse CDF with one seeded ``torch.Generator``, and returns
:class:`~neural_samm.data.Demonstrations` with state indices ``[N, T]``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..rng import resolve
from ..samdp import PerturbationKernel, TabularSAMDP, check_reward_on
from ..samdp.kernel import PROB_ATOL
from .demonstrations import DEMONSTRATION_FIELDS, Demonstrations

__all__ = ["sample_demonstrations"]


def _draw(cdf: Tensor, gen: torch.Generator) -> Tensor:
    """Inverse-CDF draw of one index per row of ``cdf [..., K]`` (cumulative weights).

    Entries of zero weight are never drawn: index j is drawn iff cdf[j-1] <= x < cdf[j] with
    x uniform on [0, total).
    """
    total = cdf[..., -1:]
    u = torch.rand(total.shape, generator=gen, dtype=torch.float64, device=cdf.device)
    x = torch.minimum(u * total, torch.nextafter(total, torch.zeros_like(total)))
    return (cdf <= x).sum(-1)


def _draw_n(cdf: Tensor, n: int, gen: torch.Generator) -> Tensor:
    """``[n]`` draws from one distribution given its ``cdf [K]`` (no ``[n, K]`` temporary)."""
    total = cdf[-1:]
    u = torch.rand(n, generator=gen, dtype=torch.float64, device=cdf.device)
    x = torch.minimum(u * total, torch.nextafter(total, torch.zeros_like(total)))
    return torch.searchsorted(cdf, x, right=True)


def _check_count(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return value


def sample_demonstrations(samdp: TabularSAMDP, policy: Tensor,
                          adversary_kernel: PerturbationKernel | Tensor | None = None, *,
                          episodes: int, max_steps: int, seed: int | None = None,
                          generator: torch.Generator | None = None,
                          reward: Tensor | None = None,
                          reward_on: str = "true_state") -> Demonstrations:
    """Roll out an observation policy under an adversary kernel, all episodes at once.

    Each episode starts at s_0 ~ P0. At step t: o_t ~ nu(. | s_t), a_t ~ pi(. | o_t), the
    step records (s_t, o_t, a_t, r_t) with r_t = R(s_t) (``reward_on="true_state"``) or R(o_t)
    (``"believed"``), then s_{t+1} ~ P(. | s_t, a_t). An episode ends after a terminal state
    (``done`` there) or after ``max_steps`` steps. The loop runs over time steps, every
    draw is vectorised over the N episodes (inverse CDF with a seeded ``torch.Generator`` on
    the SA-MDP's device), so the same seed on the same device gives identical data. T is the
    longest episode (at most ``max_steps``).

    Args:
        samdp: the problem.
        policy: ``[S, A]`` observation policy pi(a | o).
        adversary_kernel: ``None`` (no attack), a :class:`PerturbationKernel`, or a dense
            ``[S, S]`` nu(o | s); must stay inside B(s).
        episodes: N >= 1.
        max_steps: the horizon, >= 1.
        seed: seed of the generator the draws come from (one of ``seed`` and
            ``generator`` is required).
        generator: draw from this ``torch.Generator`` (on the SA-MDP's device) instead,
            advancing it; ``seed`` is then ignored (:mod:`neural_samm.rng`).
        reward: ``[S]`` state reward to record (default: zeros).
        reward_on: ``"true_state"`` or ``"believed"`` (which state earns the recorded reward).

    Returns:
        :class:`Demonstrations` with ``state``/``observed`` ``[N, T]`` long.

    Examples:
        >>> import torch
        >>> from neural_samm.samdp import paper_grid
        >>> m = paper_grid().build()
        >>> pi = torch.full((m.num_states, m.num_actions), 1 / m.num_actions)
        >>> d = sample_demonstrations(m, pi, episodes=8, max_steps=20, seed=0)
        >>> d.state.shape, d.num_steps
        (torch.Size([8, 20]), 160)
    """
    episodes = _check_count(episodes, "episodes")
    max_steps = _check_count(max_steps, "max_steps")
    if seed is None and generator is None:
        raise ValueError("sample_demonstrations needs seed= or generator=")
    reward_on = check_reward_on(reward_on)
    device = samdp.device
    S, A = samdp.num_states, samdp.num_actions
    kernel = samdp.as_kernel(adversary_kernel)
    policy = torch.as_tensor(policy, dtype=torch.float64, device=device)
    if policy.shape != (S, A):
        raise ValueError(f"policy must be [S, A]=[{S}, {A}], got {tuple(policy.shape)}")
    if not bool(torch.isfinite(policy).all()) or bool((policy < 0).any()) or \
            bool(((policy.sum(1) - 1).abs() > PROB_ATOL).any()):
        raise ValueError("policy rows must be probability distributions over actions "
                         "(non-negative, summing to 1)")
    if reward is None:
        reward = torch.zeros(S, dtype=torch.float64, device=device)
    else:
        reward = torch.as_tensor(reward, dtype=torch.float64, device=device)
        if reward.shape != (S,):
            raise ValueError(f"reward must be a state reward [S]=[{S}], "
                             f"got {tuple(reward.shape)}")

    gen = resolve(seed, generator, device=device)
    policy_cdf = policy.cumsum(1)  # [S, A]
    kernel_cdf = kernel.weight.to(torch.float64).clamp_min(0.0).cumsum(1)  # [S, J]
    trans_cdf = samdp.prob.cumsum(2)  # [S, A, M]
    N = episodes
    s = _draw_n(samdp.initial.clamp_min(0.0).cumsum(0), N, gen)  # [N]
    alive = torch.ones(N, dtype=torch.bool, device=device)
    cols: dict[str, list[Tensor]] = {n: [] for n in DEMONSTRATION_FIELDS}
    for _ in range(max_steps):
        o = kernel.index[s, _draw(kernel_cdf[s], gen)]  # [N]
        a = _draw(policy_cdf[o], gen)  # [N]
        r = reward[s] if reward_on == "true_state" else reward[o]
        term = samdp.terminal[s] & alive
        cols["state"].append(s.where(alive, 0))
        cols["observed"].append(o.where(alive, 0))
        cols["action"].append(a.where(alive, 0))
        cols["reward"].append(r.where(alive, 0.0))
        cols["done"].append(term)
        cols["valid"].append(alive)
        alive = alive & ~term
        if not bool(alive.any()):
            break
        m = _draw(trans_cdf[s, a], gen)  # [N]
        s = samdp.next_state[s, a, m]
    data = {n: torch.stack(v, dim=1) for n, v in cols.items()}
    return Demonstrations(**data, gamma=samdp.gamma)
