"""Table 2's rollout metrics, computed exactly on a tabular SA-MDP (no sampling).

The paper's Table 2 compares the expert, the observer trained under attack, and the observer
re-optimized with the recovered reward, by rolling out episodes of at most 100 steps
(Appendix B, Table 3's "max steps per trajectory"). Here the same quantities are computed
exactly by propagating the state distribution through the padded transition tables for
``horizon`` steps, keeping only the mass that has not yet reached the goal.

Episode semantics (the Monte-Carlo oracle of ``tests/test_eval.py`` follows them):

- s_0 ~ P0. At each step t < horizon the agent in true state s_t is shown o ~ nu(.|s_t),
  acts a ~ pi(.|o) and the world moves to s_{t+1} ~ P(.|s_t, a). A step is one action, so
  an episode of ``horizon`` steps visits at most ``horizon + 1`` states s_0..s_horizon.
- The episode ends at tau_goal = min{t : s_t = goal} (first hitting; the goal may be
  absorbing or terminal), at the first terminal state, or after ``horizon`` steps,
  whichever comes first. Call that time tau_end.
- Every state of the episode s_0..s_{tau_end} is *visited* once per occurrence and pays its
  true reward R(s_t) once. In particular the goal pays its reward once on arrival and the
  episode stops there: with an absorbing goal it would otherwise pay again at every
  remaining step, and a policy's score would depend on how early it arrives times the
  horizon instead of on the route. The start state pays too (the library's state-reward
  convention, as in V(s) = R(s) + gamma ...).

Hence ``expected_total_reward == state_visits @ true_reward`` and
``state_visits.sum() == E[tau_end] + 1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..samdp import PerturbationKernel, TabularSAMDP

__all__ = ["TABLE2_COLUMNS", "TABLE2_ROWS", "PolicyMetrics", "policy_metrics", "table2"]

#: The paper's default horizon: max steps per trajectory (Table 3).
DEFAULT_HORIZON = 100


@dataclass(frozen=True)
class PolicyMetrics:
    """Table 2's metrics of one policy (see the module docs for the episode semantics).

    Attributes:
        goal_rate: Pr(tau_goal <= horizon) in percent ("Frequency of Reaching the Goal").
        expected_total_reward: E[sum_{t <= tau_end} R(s_t)], undiscounted true reward.
        average_steps_to_goal: E[tau_goal | tau_goal <= horizon] (``nan`` if the goal is
            never reached).
        state_visits: ``[S]`` expected number of visits of each state per episode.
        hitting_time: ``[horizon + 1]`` Pr(tau_goal = t), the first-hitting distribution.
        horizon: the horizon used.
        goal_state: the goal used.
        policy_stability: mean total-variation distance to the reference's actions on the
            reference's visited states (see :func:`policy_metrics`); ``None`` without a
            reference.
        visit_cosine: cosine similarity of ``state_visits`` with the reference's; ``None``
            without a reference.
    """

    goal_rate: float
    expected_total_reward: float
    average_steps_to_goal: float
    state_visits: Tensor
    hitting_time: Tensor
    horizon: int
    goal_state: int
    policy_stability: float | None = None
    visit_cosine: float | None = None

    def as_dict(self) -> dict:
        """The scalar metrics (for ``metrics.json``); ``state_visits`` as a list."""
        return {"goal_rate": self.goal_rate,
                "expected_total_reward": self.expected_total_reward,
                "average_steps_to_goal": self.average_steps_to_goal,
                "policy_stability": self.policy_stability,
                "visit_cosine": self.visit_cosine,
                "horizon": self.horizon,
                "goal_state": self.goal_state,
                "state_visits": self.state_visits.tolist()}


# ---------------------------------------------------------------- validation

def _check_policy(samdp: TabularSAMDP, policy, name: str) -> Tensor:
    S, A = samdp.num_states, samdp.num_actions
    try:
        policy = torch.as_tensor(policy, dtype=torch.float64, device=samdp.device)
    except (TypeError, ValueError, RuntimeError) as e:
        raise TypeError(f"{name} must be a tensor [S, A]: {e}") from e
    if policy.shape != (S, A):
        raise ValueError(f"{name} must be an observation policy [S, A]=[{S}, {A}], "
                         f"got {tuple(policy.shape)}")
    if not bool(torch.isfinite(policy).all()) or (policy < -1e-12).any() \
            or ((policy.sum(1) - 1).abs() > 1e-6).any():
        raise ValueError(f"{name} rows must be probability distributions over the {A} actions")
    return policy.clamp_min(0.0)


def _check_reward(samdp: TabularSAMDP, reward) -> Tensor:
    reward = torch.as_tensor(reward, dtype=torch.float64, device=samdp.device)
    if reward.shape != (samdp.num_states,):
        raise ValueError(f"true_reward must be a state reward [S]=[{samdp.num_states}], "
                         f"got {tuple(reward.shape)}")
    if not bool(torch.isfinite(reward).all()):
        raise ValueError("true_reward has non-finite entries")
    return reward


def _check_goal(samdp: TabularSAMDP, goal_state) -> int:
    if isinstance(goal_state, Tensor) and goal_state.numel() == 1:
        goal_state = goal_state.item()
    if isinstance(goal_state, bool) or not isinstance(goal_state, int):
        raise ValueError(f"goal_state must be an int state index, got {goal_state!r}")
    if not 0 <= goal_state < samdp.num_states:
        raise ValueError(f"goal_state {goal_state} is outside [0, {samdp.num_states})")
    return goal_state


def _check_horizon(horizon) -> int:
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 0:
        raise ValueError(f"horizon must be an int >= 0 (max steps per episode), got {horizon!r}")
    return horizon


# ---------------------------------------------------------------- propagation

@dataclass(frozen=True)
class _Rollout:
    visits: Tensor       # [S]
    hitting: Tensor      # [horizon + 1]
    effective: Tensor    # [S, A] (pi o nu)(a | s)


def _propagate(samdp: TabularSAMDP, policy: Tensor, kernel: PerturbationKernel, goal: int,
               horizon: int) -> _Rollout:
    """Exact episode statistics by forward propagation of the "still running" mass.

    ``alive[s]`` = Pr(s_t = s, tau_end >= t). Each step adds it to the visits, records the
    goal mass as first hits, removes the mass on stopping states (goal, terminal) and pushes
    the rest through the effective dynamics with one scatter-add (``O(S * A * M)``).
    """
    S = samdp.num_states
    effective = kernel.believe(policy)                                 # [S, A]
    w = (effective.unsqueeze(-1) * samdp.prob).reshape(S, -1)          # [S, A*M]
    idx = samdp.next_state.reshape(-1)
    stop = samdp.terminal.clone()
    stop[goal] = True
    alive = samdp.initial.clone()
    visits = torch.zeros_like(alive)
    hitting = torch.zeros(horizon + 1, dtype=torch.float64, device=samdp.device)
    for t in range(horizon + 1):
        visits += alive
        hitting[t] = alive[goal]
        if t == horizon:
            break
        running = alive.masked_fill(stop, 0.0)
        alive = torch.zeros_like(alive).index_add_(0, idx, (w * running.unsqueeze(1)).reshape(-1))
    return _Rollout(visits=visits, hitting=hitting, effective=effective)


def _cosine(x: Tensor, y: Tensor) -> float:
    nx, ny = float(x.norm()), float(y.norm())
    if nx == 0.0 or ny == 0.0:
        return math.nan
    return float(x @ y) / (nx * ny)


def policy_metrics(samdp: TabularSAMDP, policy, true_reward, goal_state: int, *,
                   adversary_kernel=None, horizon: int = DEFAULT_HORIZON,
                   reference_policy=None, reference_kernel=None) -> PolicyMetrics:
    """Table 2's metrics of an observation policy, exactly (module docs: episode semantics).

    Args:
        samdp: the problem (its P0 starts the episodes, its ``terminal`` states end them).
        policy: ``[S, A]`` observation policy pi(a | o).
        true_reward: ``[S]`` the actual reward R*(s) the environment pays.
        goal_state: the goal's state index.
        adversary_kernel: the adversary nu(o | s) the policy acts under (``None``: none; a
            :class:`~neural_samm.samdp.PerturbationKernel` or a dense ``[S, S]``). Table 2
            evaluates in the non-perturbed MDP, i.e. ``None``.
        horizon: max steps (actions) per episode; the paper uses 100.
        reference_policy: ``[S, A]`` the policy to compare with (the expert), or ``None``.
        reference_kernel: the adversary the reference acts under (default ``None``: the same
            as ``adversary_kernel``; pass ``PerturbationKernel.identity(S)`` for a reference
            acting without attack).

    Returns:
        :class:`PolicyMetrics`. With a reference:

        - ``policy_stability`` (this library's definition; the paper names the metric but
          does not define it): the mean, over the states where the reference acts, weighted
          by the reference's expected visits there, of the total-variation distance
          0.5 * sum_a |(pi o nu)(a|s) - (pi_ref o nu_ref)(a|s)| between the two effective
          action distributions. The goal and terminal states are left out (the episode ends
          there, no action is taken). 0 means "acts like the reference wherever the
          reference goes", 1 "never takes the reference's actions"; ``nan`` if the
          reference never acts.
        - ``visit_cosine``: cos(state_visits, reference state_visits), in [0, 1].

    Raises:
        ValueError: bad shapes, a policy that is not row-stochastic, a goal outside the
            states, a negative or non-int horizon, a kernel outside B(s).

    Examples:
        >>> import torch
        >>> from neural_samm.samdp import TabularSAMDP
        >>> P = torch.zeros(3, 1, 3); P[0, 0, 1] = P[1, 0, 2] = P[2, 0, 2] = 1
        >>> m = TabularSAMDP.from_dense(P, torch.tensor([1., 0., 0.]), 0.9)
        >>> r = policy_metrics(m, torch.ones(3, 1), torch.tensor([0., -1., 5.]), 2)
        >>> r.goal_rate, r.expected_total_reward, r.average_steps_to_goal
        (100.0, 4.0, 2.0)
    """
    goal = _check_goal(samdp, goal_state)
    horizon = _check_horizon(horizon)
    reward = _check_reward(samdp, true_reward)
    policy = _check_policy(samdp, policy, "policy")
    kernel = samdp.as_kernel(adversary_kernel)
    run = _propagate(samdp, policy, kernel, goal, horizon)
    hit = float(run.hitting.sum())
    steps = torch.arange(horizon + 1, dtype=torch.float64, device=samdp.device)
    avg_steps = float(steps @ run.hitting) / hit if hit > 0 else math.nan
    stability = cosine = None
    if reference_policy is not None:
        ref_policy = _check_policy(samdp, reference_policy, "reference_policy")
        ref_kernel = kernel if reference_kernel is None else samdp.as_kernel(reference_kernel)
        ref = _propagate(samdp, ref_policy, ref_kernel, goal, horizon)
        acts = ref.visits.clone()
        acts[goal] = 0.0
        acts = acts.masked_fill(samdp.terminal, 0.0)
        tv = 0.5 * (run.effective - ref.effective).abs().sum(1)
        total = float(acts.sum())
        stability = float(acts @ tv) / total if total > 0 else math.nan
        cosine = _cosine(run.visits, ref.visits)
    elif reference_kernel is not None:
        raise ValueError("reference_kernel was given without a reference_policy")
    return PolicyMetrics(goal_rate=100.0 * hit,
                         expected_total_reward=float(run.visits @ reward),
                         average_steps_to_goal=avg_steps, state_visits=run.visits,
                         hitting_time=run.hitting, policy_stability=stability,
                         visit_cosine=cosine, horizon=horizon, goal_state=goal)


# ---------------------------------------------------------------- Table 2

#: Table 2's rows: (row label, :class:`PolicyMetrics` attribute).
TABLE2_ROWS = (
    ("Frequency of Reaching the Goal", "goal_rate"),
    ("Expected Total Reward", "expected_total_reward"),
    ("Policy Stability", "policy_stability"),
    ("Average Steps to Goal", "average_steps_to_goal"),
    ("Cosine Similarity of State Visits", "visit_cosine"),
)
#: Table 2's columns.
TABLE2_COLUMNS = ("Metric", "Expert", "Observer (original)", "Observer (re-optimized)")


def table2(expert_metrics: PolicyMetrics, observer_metrics: PolicyMetrics,
           reoptimized_metrics: PolicyMetrics) -> list[dict]:
    """The rows of the paper's Table 2 (expert vs observer before/after re-optimization).

    Args:
        expert_metrics: the expert's :class:`PolicyMetrics` (computed without a reference,
            its stability and cosine cells are ``None``, printed ``-`` as in the paper).
        observer_metrics: the observer trained under attack ("original").
        reoptimized_metrics: the policy re-optimized with the recovered reward.

    Returns:
        Five dicts with the keys :data:`TABLE2_COLUMNS`, in the paper's row order; print
        them with :func:`neural_samm.eval.format_markdown`.
    """
    cols = dict(zip(TABLE2_COLUMNS[1:], (expert_metrics, observer_metrics,
                                         reoptimized_metrics), strict=True))
    for name, m in cols.items():
        if not isinstance(m, PolicyMetrics):
            raise ValueError(f"table2: the {name!r} column needs PolicyMetrics, got "
                             f"{type(m).__name__}")
    return [{"Metric": label, **{name: getattr(m, attr) for name, m in cols.items()}}
            for label, attr in TABLE2_ROWS]
