"""Tabular SARSA (Eq. 65) and the paper's modified SARSA (Eq. 66) in an SA-MDP.

The paper trains both the expert and the observer with a "modified Sarsa model" and
compares it with the original Sarsa (Section 5, Figure 5; Appendix B.2.1), using the
hyper-parameters of Table 3 (:data:`SARSA_DEFAULTS`).

The learner is an agent that only sees the shown state: at every step the world is in the
true state s_t, the adversary shows o_t ~ nu(. | s_t), the agent picks a_t epsilon-greedily
on ``Q[o_t]`` and the world moves on the true state, s_{t+1} ~ P(. | s_t, a_t). So the
Q-table is over *observed* states, ``Q [S, A]`` with ``Q[o, a]``; the agent never indexes
anything by s_t. Rewards are state rewards: ``reward_on="true_state"`` pays r_t = R(s_t),
``"believed"`` pays r_t = R(o_t) (its mean over nu is the believed reward of
:mod:`neural_samm.samdp.operators`). The paper's r_{t+1} is the reward of the step out of
s_t; with state rewards that is R(s_t), which matches the library's V = R + gamma P V.

Updates (alpha the step size, gamma the SA-MDP's discount):

    Eq. 65 (SARSA):          Q(o_t, a_t) += alpha (r_t + gamma Q(o_{t+1}, a_{t+1}) - Q(o_t, a_t))
    Eq. 66 (modified SARSA): Q(o_t, a_t) += alpha (r_t + gamma E_{s ~ P0}[Q(s, a_{t+1})]
                                                  - Q(o_t, a_t))

At a terminal s_t the target is r_t alone and the episode ends; otherwise an episode ends
after ``max_steps`` updates, the last of which still bootstraps.

The inner loop runs over plain Python floats and lists (a 5 x 5 grid at the Table 3
settings, 500 episodes x 100 steps, takes about a tenth of a second); the results are
returned as torch tensors.
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
import torch
from torch import Tensor

from ..rng import numpy_rng
from ..samdp import TabularSAMDP, policy_evaluation
from ..samdp.operators import _check_reward, check_reward_on
from ..samdp.threads import small_problem_single_threaded
from .result import PolicyResult

__all__ = ["SARSA_DEFAULTS", "SARSA_METHODS", "SarsaResult", "sarsa"]

#: The paper's Table 3 (Appendix B.1): epsilon-greedy exploration, step size, episodes and
#: steps per episode. gamma (0.9 in Table 3) is the SA-MDP's own ``gamma``.
SARSA_DEFAULTS = MappingProxyType({"epsilon": 0.1, "alpha": 0.1, "episodes": 500,
                                   "max_steps": 100})

#: ``SarsaResult.method`` of Eq. 65 and Eq. 66.
SARSA_METHODS = ("sarsa", "modified_sarsa")


@dataclass(frozen=True)
class SarsaResult:
    """What a SARSA run learned.

    Attributes:
        q: ``[S, A]`` float64, the learned table Q(o, a) over observed states.
        policy: ``[S, A]`` the greedy observation policy w.r.t. ``q`` (ties split uniformly);
            the learned policy, used for demonstrations and evaluation.
        epsilon_policy: ``[S, A]`` the epsilon-greedy behaviour policy,
            ``(1 - epsilon) * policy + epsilon / A``.
        episode_returns: ``[episodes]`` float64, the undiscounted sum of the rewards received
            in each episode.
        method: ``"sarsa"`` (Eq. 65) or ``"modified_sarsa"`` (Eq. 66).
        visits: ``[S, A]`` int64, how many updates each (o, a) received.
    """

    q: Tensor
    policy: Tensor
    epsilon_policy: Tensor
    episode_returns: Tensor
    method: str
    visits: Tensor | None = None

    def to_policy_result(self, samdp: TabularSAMDP, reward: Tensor, adversary_kernel=None,
                         reward_on: str = "true_state") -> PolicyResult:
        """The greedy policy as a :class:`PolicyResult`, valued exactly.

        ``value`` is E_{s ~ P0} V_{pi o nu}(s) of the greedy policy under ``adversary_kernel``
        (:func:`neural_samm.samdp.policy_evaluation`), ``values`` its ``[S]`` state values.
        """
        pv = policy_evaluation(samdp, self.policy, reward, adversary_kernel,
                               reward_on=reward_on)
        return PolicyResult(policy=self.policy, value=pv.value, values=pv.v,
                            method=self.method, history=(pv.value,), restarts=(pv.value,))


# ---------------------------------------------------------------- validation


def _check_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    if value < 1:
        raise ValueError(f"{name} must be >= 1, got {value}")
    return int(value)


def _check_unit(value, name: str, *, open_left: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    low_ok = value > 0.0 if open_left else value >= 0.0
    if not (low_ok and value <= 1.0):
        interval = "(0, 1]" if open_left else "[0, 1]"
        raise ValueError(f"{name} must be in {interval}, got {value}")
    return value


def _check_q_init(q_init, S: int, A: int) -> np.ndarray:
    if q_init is None:
        return np.zeros((S, A))
    if isinstance(q_init, Tensor):
        q_init = q_init.detach().cpu().numpy()
    q = np.asarray(q_init, dtype=np.float64)
    if q.shape != (S, A):
        raise ValueError(f"q_init must be [S, A]=[{S}, {A}], got {tuple(q.shape)}")
    if not np.isfinite(q).all():
        raise ValueError("q_init has non-finite entries")
    return q


# ---------------------------------------------------------------- sampling tables


def _sampler_rows(support: np.ndarray, weight: np.ndarray) -> tuple[list, list]:
    """Per-row (outcomes, inner CDF) lists for inverse-CDF sampling with ``bisect``.

    Row i keeps its positive-weight outcomes ``out[i]`` and ``cdf[i]``, the cumulative
    weights of all but the last of them: ``out[i][bisect_right(cdf[i], u)]`` with
    u ~ U[0, 1) draws an outcome (the last outcome absorbs the rounding of the sum).
    """
    outs, cdfs = [], []
    for idx_row, w_row in zip(support.tolist(), weight.tolist(), strict=True):
        pairs = [(i, w) for i, w in zip(idx_row, w_row, strict=True) if w > 0.0]
        total = sum(w for _, w in pairs)
        acc, cdf = 0.0, []
        for _, w in pairs[:-1]:
            acc += w / total
            cdf.append(acc)
        outs.append([i for i, _ in pairs])
        cdfs.append(cdf)
    return outs, cdfs


# ---------------------------------------------------------------- the learner


@small_problem_single_threaded
def sarsa(samdp: TabularSAMDP, reward: Tensor, adversary_kernel=None, *,
          reward_on: str = "true_state", modified: bool = False,
          episodes: int = SARSA_DEFAULTS["episodes"],
          max_steps: int = SARSA_DEFAULTS["max_steps"],
          alpha: float = SARSA_DEFAULTS["alpha"], epsilon: float = SARSA_DEFAULTS["epsilon"],
          seed: int = 0, q_init: Tensor | None = None,
          generator: torch.Generator | None = None) -> SarsaResult:
    """Tabular SARSA (Eq. 65) or modified SARSA (Eq. 66) on the shown states.

    Each episode draws s_0 ~ P0 and o_0 ~ nu(. | s_0), picks a_0 epsilon-greedily on
    ``Q[o_0]`` (greedy ties broken uniformly at random) and then repeats: receive r_t
    (R(s_t), or R(o_t) with ``reward_on="believed"``); if s_t is terminal, move Q(o_t, a_t)
    towards r_t and end the episode; else draw s_{t+1} ~ P(. | s_t, a_t),
    o_{t+1} ~ nu(. | s_{t+1}), a_{t+1} epsilon-greedy on ``Q[o_{t+1}]`` and update

    - Eq. 65 (``modified=False``):
      Q(o_t, a_t) += alpha (r_t + gamma Q(o_{t+1}, a_{t+1}) - Q(o_t, a_t));
    - Eq. 66 (``modified=True``):
      Q(o_t, a_t) += alpha (r_t + gamma sum_s P0(s) Q(s, a_{t+1}) - Q(o_t, a_t)).

    An episode that meets no terminal state stops after ``max_steps`` updates; the last one
    bootstraps like the others.

    Reading of Eq. 66 (the paper is ambiguous here): its target
    r_{t+1} + gamma E_{s ~ P0}[Q(s, a)] leaves the action ``a`` unbound. This function takes
    a = a_{t+1}, the next action actually chosen (as in Eq. 65, of which Eq. 66 replaces only
    the bootstrap state). And since the agent's table is over observed states, Q(s, a) for
    s ~ P0 reads the row of the observation index s (the table has no other rows). Note
    that the target then depends on the transition only through which a_{t+1} was chosen at
    o_{t+1}; with epsilon = 1 the fixed point is Q(s, a) = R(s) + gamma E_P0[R] / (1 - gamma)
    on a clean MDP, whatever the dynamics.

    Args:
        samdp: the SA-MDP (gamma, P0, dynamics and terminal states are taken from it).
        reward: ``[S]`` state reward.
        adversary_kernel: the adversary nu(o | s): ``None`` (no attack), a
            :class:`~neural_samm.samdp.PerturbationKernel` or a dense ``[S, S]`` kernel.
        reward_on: ``"true_state"`` (R(s_t)) or ``"believed"`` (R(o_t)).
        modified: use Eq. 66 instead of Eq. 65.
        episodes: number of episodes (Table 3: 500).
        max_steps: updates per episode at most (Table 3: 100).
        alpha: step size in (0, 1] (Table 3: 0.1).
        epsilon: exploration rate in [0, 1] (Table 3: 0.1); epsilon = 1 is the uniform policy.
        seed: seed of the ``numpy`` generator; the same seed gives the same result.
        generator: a ``torch.Generator`` to draw the numpy generator's seed from instead
            (advancing it; :func:`neural_samm.rng.numpy_rng`).
        q_init: optional ``[S, A]`` initial table (default zeros).

    Returns:
        :class:`SarsaResult` (tensors on ``samdp.device``).

    Raises:
        ValueError: naming the argument that is out of range or of the wrong shape.

    Examples:
        >>> from neural_samm.samdp import GridWorld
        >>> g = GridWorld(rows=3, cols=3, goal=(2, 2), initial=((0, 0, 1.0),))
        >>> m = g.build()
        >>> R = torch.zeros(9, dtype=torch.float64); R[g.goal_state] = 1.0
        >>> res = sarsa(m, R, seed=0)
        >>> res.q.shape, res.episode_returns.shape, res.method
        (torch.Size([9, 4]), torch.Size([500]), 'sarsa')
    """
    S, A = samdp.num_states, samdp.num_actions
    reward_on = check_reward_on(reward_on)
    reward_t = _check_reward(samdp, reward)
    episodes = _check_int(episodes, "episodes")
    max_steps = _check_int(max_steps, "max_steps")
    alpha = _check_unit(alpha, "alpha", open_left=True)
    epsilon = _check_unit(epsilon, "epsilon", open_left=False)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    q0 = _check_q_init(q_init, S, A)
    kernel = samdp.as_kernel(adversary_kernel)

    # ---- plain-Python tables: rewards, terminal flags, P0, P(.|s,a) and nu(.|s) samplers
    R = reward_t.cpu().tolist()
    term = samdp.terminal.cpu().tolist()
    p0 = samdp.initial.cpu().numpy()
    p0_out, p0_cdf = _sampler_rows(np.arange(S)[None, :], p0[None, :])
    p0_out, p0_cdf = p0_out[0], p0_cdf[0]
    p0_list = p0.tolist()
    p0_support = [(s, p0_list[s]) for s in p0_out]
    ns = samdp.next_state.cpu().numpy()
    pr = samdp.prob.cpu().numpy()
    trans_det = bool(((pr > 0).sum(-1) == 1).all())
    if trans_det:  # one successor per (s, a): no draw needed
        succ_det = np.take_along_axis(ns, pr.argmax(-1)[..., None], -1)[..., 0]
        succ_det = succ_det.reshape(-1).tolist()
        trans_out = trans_cdf = None
    else:
        trans_out, trans_cdf = _sampler_rows(ns.reshape(S * A, -1), pr.reshape(S * A, -1))
    k_idx = kernel.index.cpu().numpy()
    k_w = kernel.weight.cpu().numpy()
    kern_det = bool(((k_w > 0).sum(-1) == 1).all())
    if kern_det:
        shown_det = np.take_along_axis(k_idx, k_w.argmax(-1)[:, None], 1)[:, 0].tolist()
        kern_out = kern_cdf = None
    else:
        kern_out, kern_cdf = _sampler_rows(k_idx, k_w)

    gamma = samdp.gamma
    believed = reward_on == "believed"
    Q = q0.tolist()
    visits = [[0] * A for _ in range(S)]
    returns = [0.0] * episodes
    rng = numpy_rng(seed, generator)
    n_u = 4 * (max_steps + 1)  # uniforms per episode: 4 per decision (s, o, explore, action)

    def choose(row: list, u_explore: float, u_action: float) -> int:
        if u_explore < epsilon:
            return int(u_action * A)
        m = max(row)
        n_ties = row.count(m)
        if n_ties == 1:
            return row.index(m)
        k = int(u_action * n_ties)
        return [b for b in range(A) if row[b] == m][k]

    def shown(s: int, u: float) -> int:
        if kern_det:
            return shown_det[s]
        return kern_out[s][bisect_right(kern_cdf[s], u)]

    for ep in range(episodes):
        U = rng.random(n_u).tolist()
        if modified:  # EQ[b] = sum_s P0(s) Q(s, b), refreshed exactly each episode
            EQ = [sum(p * Q[s][b] for s, p in p0_support) for b in range(A)]
        s = p0_out[bisect_right(p0_cdf, U[0])]
        o = shown(s, U[1])
        a = choose(Q[o], U[2], U[3])
        G = 0.0
        k = 4
        for _ in range(max_steps):
            r = R[o] if believed else R[s]
            G += r
            row = Q[o]
            visits[o][a] += 1
            if term[s]:  # the target is r_t alone; the episode ends
                delta = alpha * (r - row[a])
                row[a] += delta
                if modified:
                    EQ[a] += p0_list[o] * delta
                break
            if trans_det:
                s2 = succ_det[s * A + a]
            else:
                sa = s * A + a
                s2 = trans_out[sa][bisect_right(trans_cdf[sa], U[k])]
            o2 = shown(s2, U[k + 1])
            a2 = choose(Q[o2], U[k + 2], U[k + 3])
            k += 4
            if modified:
                delta = alpha * (r + gamma * EQ[a2] - row[a])
                row[a] += delta
                EQ[a] += p0_list[o] * delta
            else:
                row[a] += alpha * (r + gamma * Q[o2][a2] - row[a])
            s, o, a = s2, o2, a2
        returns[ep] = G

    device = samdp.device
    q = torch.tensor(Q, dtype=torch.float64, device=device)
    best = q == q.max(1, keepdim=True).values
    policy = best.to(torch.float64) / best.sum(1, keepdim=True)
    eps_policy = (1.0 - epsilon) * policy + epsilon / A
    return SarsaResult(q=q, policy=policy, epsilon_policy=eps_policy,
                       episode_returns=torch.tensor(returns, dtype=torch.float64, device=device),
                       method="modified_sarsa" if modified else "sarsa",
                       visits=torch.tensor(visits, dtype=torch.long, device=device))
