"""Tests of tabular SARSA (Eq. 65) and modified SARSA (Eq. 66), neural_samm.rl.sarsa.

Reference numbers come from hand computations and from an independent numpy solve of the
fixed point of the update with a uniform behaviour policy (epsilon = 1), written below from
the documented semantics (no library operator is used in it).

Why the fixed point of the *expected update*: with epsilon = 1 the behaviour does not depend
on Q, so the stream of (s_t, o_t, a_t, s_{t+1}, o_{t+1}, a_{t+1}) is a fixed Markov chain,
and constant-step SARSA is linear stochastic approximation. Its iterates settle around the
Q that zeroes the expected update, where each (o, a) is weighted by how often it is updated:
n(s) nu(o | s) / A, with n(s) = sum_{t < max_steps} Pr(s_t = s, episode alive) the expected
visits per episode. That Q solves, for every shown o with W(o) = sum_s n(s) nu(o | s) > 0,

    Q(o, a) = sum_s [n(s) nu(o|s) / W(o)] (r(s, o) + gamma [s not terminal] B(s, a))

with B(s, a) = sum_{s'} P(s'|s,a) sum_{o'} nu(o'|s') (1/A) sum_b Q(o', b) for Eq. 65 and
B = (1/A) sum_b sum_{s0} P0(s0) Q(s0, b) for Eq. 66 (the next action a_{t+1} is uniform and
independent of everything else). On a clean MDP (nu = identity) the Eq. 65 solution is the
exact Q of the uniform policy, whatever n is.

Tolerances: a single constant-step run fluctuates around that point with a per-entry standard
deviation of about sqrt(alpha / 2) * sd(target) and an O(alpha) bias from the Markov
sampling. The stochastic tests take the mean of the final tables of several seeds (the
fluctuation shrinks by sqrt(#seeds)) and allow a few times the spread measured when the
test was written; each test also checks that the tolerance is far below the gap to the
wrong answers it must tell apart.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from neural_samm.rl import value_iteration
from neural_samm.rl.sarsa import SARSA_DEFAULTS, SARSA_METHODS, SarsaResult, sarsa
from neural_samm.samdp import (
    GridWorld,
    PerturbationKernel,
    TabularSAMDP,
    paper_grid,
    policy_evaluation,
)

# ---------------------------------------------------------------- helpers / oracle


def _goal_reward(g: GridWorld) -> torch.Tensor:
    R = torch.zeros(g.num_states, dtype=torch.float64)
    R[g.goal_state] = 1.0
    return R


def _uniform_policy(S: int, A: int) -> torch.Tensor:
    return torch.full((S, A), 1.0 / A, dtype=torch.float64)


def td_fixed_point(P, P0, gamma, K, R, term, max_steps, *, believed=False, modified=False,
                   q_init=0.0):
    """The fixed point of the expected epsilon = 1 SARSA update (see the module docstring).

    Plain numpy. Entries (o, a) never updated (W(o) = 0) stay at ``q_init``.
    Returns ``(Q [S, A], W [S])``.
    """
    S, A, _ = P.shape
    n = np.zeros(S)
    d = np.asarray(P0, dtype=float).copy()
    P_uniform = P.mean(1)  # [S, S'] under the uniform policy
    for _ in range(max_steps):
        n += d
        d = (d * ~term) @ P_uniform
    c = n[:, None] * K  # c[s, o]: expected updates at (true s, shown o) per episode
    W = c.sum(0)
    r = np.broadcast_to(R[None, :] if believed else R[:, None], (S, S))  # r[s, o]
    M = np.eye(S * A)
    b = np.full(S * A, float(q_init))
    for o in range(S):
        if W[o] <= 0:
            continue
        for a in range(A):
            i = o * A + a
            b[i] = (c[:, o] * r[:, o]).sum() / W[o]
            for s in range(S):
                if c[s, o] == 0 or term[s]:
                    continue
                w = gamma * c[s, o] / W[o]
                if modified:
                    for s0 in range(S):
                        M[i, s0 * A: (s0 + 1) * A] -= w * P0[s0] / A
                else:
                    for s1 in range(S):
                        for o1 in range(S):
                            p = P[s, a, s1] * K[s1, o1]
                            if p:
                                M[i, o1 * A: (o1 + 1) * A] -= w * p / A
    return np.linalg.solve(M, b).reshape(S, A), W


def _mean_q(samdp, R, kernel=None, *, seeds, **kw) -> np.ndarray:
    return np.mean([sarsa(samdp, R, kernel, seed=s, **kw).q.numpy() for s in range(seeds)], 0)


def _alias_chain(kernel_row1, *, gamma=0.5):
    """States 0 -> 1 -> 2 (terminal) whatever the action; P0 = delta_0; B(1) = {1, 0}.

    ``kernel_row1`` is nu(. | 1) over (0, 1); states 0 and 2 are shown as themselves.
    """
    P = np.zeros((3, 2, 3))
    P[0, :, 1] = 1.0
    P[1, :, 2] = 1.0
    P[2, :, 2] = 1.0
    m = TabularSAMDP.from_dense(torch.tensor(P), torch.tensor([1.0, 0.0, 0.0]), gamma,
                                [[0], [1, 0], [2]], terminal=[False, False, True])
    K = np.zeros((3, 3))
    K[0, 0] = K[2, 2] = 1.0
    K[1, 0], K[1, 1] = kernel_row1
    return m, P, K


# ---------------------------------------------------------------- defaults, shapes, API


def test_defaults_are_table_3():
    assert dict(SARSA_DEFAULTS) == {"epsilon": 0.1, "alpha": 0.1, "episodes": 500,
                                    "max_steps": 100}
    assert SARSA_METHODS == ("sarsa", "modified_sarsa")
    assert paper_grid().build().gamma == 0.9


def test_result_shapes_and_policies():
    g = GridWorld(rows=3, cols=3, goal=(2, 2), initial=((0, 0, 1.0),), gamma=0.9)
    m = g.build()
    res = sarsa(m, _goal_reward(g), episodes=20, max_steps=30, epsilon=0.2, seed=3)
    assert isinstance(res, SarsaResult)
    assert res.q.shape == (9, 4) and res.q.dtype == torch.float64
    assert res.episode_returns.shape == (20,)
    assert res.method == "sarsa"
    assert sarsa(m, _goal_reward(g), episodes=2, modified=True).method == "modified_sarsa"
    # greedy policy: uniform over the maximisers of each row
    q = res.q
    best = q == q.max(1, keepdim=True).values
    torch.testing.assert_close(res.policy, best.double() / best.sum(1, keepdim=True))
    torch.testing.assert_close(res.epsilon_policy, 0.8 * res.policy + 0.2 / 4)
    torch.testing.assert_close(res.epsilon_policy.sum(1), torch.ones(9, dtype=torch.float64))
    assert int(res.visits.sum()) == 20 * 30  # the goal is absorbing: every episode is full
    with pytest.raises(AttributeError):
        res.method = "x"  # frozen


def test_untouched_rows_split_ties_uniformly():
    # start at the absorbing goal: only the goal row is ever updated, all others keep zeros
    g = GridWorld(rows=3, cols=3, goal=(2, 2), initial=((2, 2, 1.0),))
    res = sarsa(g.build(), _goal_reward(g), episodes=3, max_steps=5)
    assert int(res.visits[:8].sum()) == 0
    torch.testing.assert_close(res.policy[:8], torch.full((8, 4), 0.25, dtype=torch.float64))


def test_to_policy_result_values_the_greedy_policy_exactly():
    g = paper_grid()
    m = g.build()
    R = _goal_reward(g)
    K = PerturbationKernel(m.perturb_set, m.perturb_mask.double()
                           / m.perturb_mask.sum(1, keepdim=True))
    res = sarsa(m, R, K, episodes=50, seed=1)
    for reward_on in ("true_state", "believed"):
        pr = res.to_policy_result(m, R, K, reward_on)
        ref = policy_evaluation(m, res.policy, R, K, reward_on=reward_on)
        assert pr.method == "sarsa"
        assert pr.value == pytest.approx(ref.value, abs=1e-12)
        torch.testing.assert_close(pr.values, ref.v)
        torch.testing.assert_close(pr.policy, res.policy)


# ---------------------------------------------------------------- hand-computed updates


def _hand_chain():
    P = np.zeros((3, 2, 3))
    P[0, :, 1] = P[1, :, 2] = P[2, :, 2] = 1.0
    m = TabularSAMDP.from_dense(torch.tensor(P), torch.tensor([1.0, 0.0, 0.0]), 0.9,
                                terminal=[False, False, True])
    q_init = torch.tensor([[0.5, 0.2], [0.1, 0.7], [0.3, 0.4]], dtype=torch.float64)
    return m, torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64), q_init


def test_one_episode_eq65_by_hand():
    m, R, q_init = _hand_chain()
    res = sarsa(m, R, epsilon=0.0, alpha=0.5, episodes=1, max_steps=10, q_init=q_init)
    # t=0: s=o=0, a0=argmax(.5,.2)=0, r=1, s1=1, a1=argmax(.1,.7)=1
    #      Q(0,0) = .5 + .5 (1 + .9 * .7 - .5) = 1.065
    # t=1: s=1, a=1, r=2, s2=2, a2=argmax(.3,.4)=1: Q(1,1) = .7 + .5 (2 + .9 * .4 - .7) = 1.53
    # t=2: s=2 terminal, r=3: Q(2,1) = .4 + .5 (3 - .4) = 1.7, and the episode ends
    expected = torch.tensor([[1.065, 0.2], [0.1, 1.53], [0.3, 1.7]], dtype=torch.float64)
    torch.testing.assert_close(res.q, expected, rtol=0, atol=1e-12)
    assert res.episode_returns.tolist() == [6.0]
    assert res.visits.tolist() == [[1, 0], [0, 1], [0, 1]]


def test_one_episode_eq66_by_hand_binds_the_next_action():
    m, R, q_init = _hand_chain()
    res = sarsa(m, R, epsilon=0.0, alpha=0.5, episodes=1, max_steps=10, q_init=q_init,
                modified=True)
    # P0 = delta_0, so E_{s~P0} Q(s, a_{t+1}) = Q(0, a_{t+1}).
    # t=0: a0=0, a1=1: Q(0,0) = .5 + .5 (1 + .9 * Q(0,1)=.2 - .5) = 0.84
    #      (binding a = a_t instead would give .5 + .5 (1 + .9 * .5 - .5) = 0.975)
    # t=1: a=1, a2=1: Q(1,1) = .7 + .5 (2 + .9 * .2 - .7) = 1.44
    # t=2: terminal: Q(2,1) = .4 + .5 (3 - .4) = 1.7
    expected = torch.tensor([[0.84, 0.2], [0.1, 1.44], [0.3, 1.7]], dtype=torch.float64)
    torch.testing.assert_close(res.q, expected, rtol=0, atol=1e-12)
    assert res.episode_returns.tolist() == [6.0]


def test_max_steps_truncation_still_bootstraps():
    m, R, q_init = _hand_chain()
    res = sarsa(m, R, epsilon=0.0, alpha=0.5, episodes=1, max_steps=1, q_init=q_init)
    expected = q_init.clone()
    expected[0, 0] = 1.065  # the single update bootstraps on Q(1, 1) = .7
    torch.testing.assert_close(res.q, expected, rtol=0, atol=1e-12)
    assert res.episode_returns.tolist() == [1.0]


def test_episode_returns_deterministic_cases():
    # absorbing goal paying 1, started on it: every episode pays exactly max_steps
    g = GridWorld(rows=3, cols=3, goal=(2, 2), initial=((2, 2, 1.0),))
    res = sarsa(g.build(), _goal_reward(g), episodes=7, max_steps=13, epsilon=0.5)
    assert res.episode_returns.tolist() == [13.0] * 7
    # terminal chain: R(0) + R(1) + R(2) under true rewards; under a kernel showing 0 at
    # state 1, the believed rewards are R(0) + R(0) + R(2)
    m, _, _ = _alias_chain((1.0, 0.0))
    R = torch.tensor([1.0, 2.0, 4.0], dtype=torch.float64)
    kern = PerturbationKernel.deterministic(torch.tensor([0, 0, 2]))
    res = sarsa(m, R, kern, episodes=5, epsilon=1.0)
    assert res.episode_returns.tolist() == [7.0] * 5
    res = sarsa(m, R, kern, episodes=5, epsilon=1.0, reward_on="believed")
    assert res.episode_returns.tolist() == [6.0] * 5


# ---------------------------------------------------------------- exploration


def _bandit():
    """State 0 -> terminal 1 (R=1) with action 0, -> terminal 2 (R=0) with the others."""
    P = np.zeros((3, 4, 3))
    P[0, 0, 1] = 1.0
    P[0, 1:, 2] = 1.0
    P[1, :, 1] = P[2, :, 2] = 1.0
    m = TabularSAMDP.from_dense(torch.tensor(P), torch.tensor([1.0, 0.0, 0.0]), 0.9,
                                terminal=[False, True, True])
    return m


def test_greedy_ties_are_broken_uniformly():
    m = _bandit()
    res = sarsa(m, torch.zeros(3, dtype=torch.float64), epsilon=0.0, episodes=4000)
    counts = res.visits[0].numpy()  # Q stays 0: every choice at state 0 is a 4-way tie
    assert counts.sum() == 4000
    # binomial(4000, 1/4): sd 27; allow 5 sd
    assert np.abs(counts - 1000).max() < 140


def test_epsilon_greedy_frequencies():
    m = _bandit()
    R = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    # start at the fixed point Q(0, 0) = gamma, Q(0, b) = 0, Q(1, .) = 1: greedy stays 0
    q_init = torch.tensor([[0.9, 0, 0, 0], [1, 1, 1, 1], [0, 0, 0, 0]], dtype=torch.float64)
    res = sarsa(m, R, epsilon=0.4, episodes=5000, q_init=q_init)
    freq = res.visits[0].double() / 5000
    # P(a=0) = 0.7, P(a=b) = 0.1 for b > 0; binomial sd <= 0.0065, allow 5 sd
    torch.testing.assert_close(freq, res.epsilon_policy[0], rtol=0, atol=0.033)
    torch.testing.assert_close(res.epsilon_policy[0],
                               torch.tensor([0.7, 0.1, 0.1, 0.1], dtype=torch.float64))
    torch.testing.assert_close(res.q, q_init, rtol=0, atol=1e-12)


# ---------------------------------------------------------------- learning


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_clean_grid_greedy_policy_is_optimal(seed):
    g = GridWorld(rows=3, cols=3, goal=(2, 2), initial=((0, 0, 1.0),), gamma=0.9)
    m = g.build()
    R = _goal_reward(g)
    res = sarsa(m, R, seed=seed)  # Table 3 settings
    vi = value_iteration(m, R)
    assert vi.value == pytest.approx(0.9 ** 4 / 0.1, abs=1e-8)  # 4 moves, then 1 forever
    assert res.to_policy_result(m, R).value == pytest.approx(vi.value, abs=1e-9)


def test_eq65_on_policy_fixed_point_is_exact_q_of_uniform_policy():
    # epsilon = 1: the behaviour is the uniform policy whatever Q is, so SARSA evaluates it.
    # gamma 0.5 keeps the bootstrapping amplification 1 / (1 - gamma) small; one run has a
    # max error about 0.04, the mean of 8 runs about 0.01 (values up to 2); tol 0.04.
    g = GridWorld(rows=3, cols=3, goal=(2, 2), initial=((0, 0, 1.0),), gamma=0.5)
    m = g.build()
    R = _goal_reward(g)
    q_exact = policy_evaluation(m, _uniform_policy(9, 4), R).q.numpy()
    oracle, _ = td_fixed_point(m.dense_transitions().numpy(), m.initial.numpy(), 0.5,
                               np.eye(9), R.numpy(), m.terminal.numpy(), 100)
    np.testing.assert_allclose(oracle, q_exact, atol=1e-8)
    q = _mean_q(m, R, seeds=8, epsilon=1.0, alpha=0.01, episodes=1000)
    assert np.abs(q - q_exact).max() < 0.04
    # the tolerance tells Eq. 65 from Q-learning (whose fixed point is Q*)
    q_star = value_iteration(m, R).values
    q_star = (R[:, None] + 0.5 * q_star[m.next_state[..., 0]]).numpy()
    assert np.abs(q_star - q_exact).max() > 0.3


def test_eq66_fixed_point():
    # Eq. 66 with epsilon = 1 on a clean grid with a two-state P0. The modified Bellman
    # equation Q(s, a) = R(s) + gamma (1/A) sum_b sum_s0 P0(s0) Q(s0, b): its target does not
    # depend on (a, s_{t+1}), so at the fixed point the target has no variance and constant-
    # step SARSA converges to it to rounding. The slowest mode is the level E_P0 Q, which
    # moves only at the P0 states' updates by a factor (1 - alpha (1 - gamma)); alpha = 0.5
    # and 1000 episodes (some 10^3 updates of each P0 pair) shrink it far below 1e-9.
    g = GridWorld(rows=3, cols=3, goal=(2, 2), initial=((0, 0, 0.6), (0, 2, 0.4)), gamma=0.9)
    m = g.build()
    R = _goal_reward(g)
    R[g.state(0, 2)] = 0.5
    S, A, gamma = 9, 4, 0.9
    p0 = m.initial.numpy()
    # the linear system (I - gamma * 1 (p0 (x) 1/A)^T) vec(Q) = vec(R 1^T)
    M = np.eye(S * A) - gamma * np.ones((S * A, 1)) @ np.repeat(p0 / A, A)[None, :]
    q_fp = np.linalg.solve(M, np.repeat(R.numpy(), A)).reshape(S, A)
    # closed form: E_P0 Q = E_P0 R / (1 - gamma), Q(s, a) = R(s) + gamma E_P0 R / (1 - gamma)
    closed = R.numpy()[:, None] + gamma * (p0 @ R.numpy()) / (1 - gamma)
    np.testing.assert_allclose(q_fp, np.broadcast_to(closed, (S, A)), atol=1e-12)
    oracle, _ = td_fixed_point(m.dense_transitions().numpy(), p0, gamma, np.eye(S),
                               R.numpy(), m.terminal.numpy(), 100, modified=True)
    np.testing.assert_allclose(oracle, q_fp, atol=1e-12)
    res = sarsa(m, R, epsilon=1.0, modified=True, alpha=0.5, episodes=1000, seed=0)
    np.testing.assert_allclose(res.q.numpy(), q_fp, atol=1e-9)
    # Eq. 65 under the same settings learns something else (the uniform policy's Q)
    q65 = policy_evaluation(m, _uniform_policy(S, A), R).q.numpy()
    assert np.abs(q65 - q_fp).max() > 1.0


@pytest.mark.parametrize("reward_on", ["true_state", "believed"])
def test_deterministic_alias_updates_the_shown_state(reward_on):
    # nu shows state 1 as 0. Per episode, o = 0 is seen at s = 0 and at s = 1 (once each,
    # with independent uniform actions), then o = 2 at the terminal s = 2. Fixed point:
    #   Q(2, .) = R(2);  q := Q(0, .) = 1/2 (r(0) + gamma q) + 1/2 (r(1) + gamma R(2))
    # with r(1) = R(1) (true) or R(0) (believed); row 1 is never updated.
    gamma = 0.5
    m, P, K = _alias_chain((1.0, 0.0), gamma=gamma)
    R = np.array([1.0, 2.0, 4.0])
    r1 = R[1] if reward_on == "true_state" else R[0]
    q = 0.5 * (R[0] + r1 + gamma * R[2]) / (1 - gamma / 2)  # 10/3 or 8/3
    expected = np.array([[q, q], [-7.0, -7.0], [R[2], R[2]]])
    oracle, W = td_fixed_point(P, m.initial.numpy(), gamma, K, R, m.terminal.numpy(), 100,
                               believed=reward_on == "believed", q_init=-7.0)
    np.testing.assert_allclose(oracle, expected, atol=1e-12)
    assert W[1] == 0
    kern = PerturbationKernel.deterministic(torch.tensor([0, 0, 2]))
    q_init = torch.full((3, 2), -7.0, dtype=torch.float64)
    runs = [sarsa(m, torch.tensor(R), kern, reward_on=reward_on, epsilon=1.0, alpha=0.01,
                  episodes=2000, seed=s, q_init=q_init) for s in range(16)]
    for r in runs:
        assert r.q[1].tolist() == [-7.0, -7.0]  # the true state 1 is never shown
        assert r.visits[1].tolist() == [0, 0]
        assert int(r.visits[0].sum()) == 2 * 2000
    q_mean = np.mean([r.q.numpy() for r in runs], 0)
    # one run: sd ~ sqrt(alpha/2) * 0.67 = 0.05; 16 runs: 0.012; tol 0.05. A learner indexing
    # true states would give Q(0, .) = r(0) + gamma (r(1) + gamma R(2)), more than 2 tol away
    # (besides failing the exact row-1 check above).
    np.testing.assert_allclose(q_mean, expected, atol=0.05)
    true_state_q0 = R[0] + gamma * (r1 + gamma * R[2])
    assert abs(true_state_q0 - q) > 0.1


def test_stochastic_alias_chain_fixed_point():
    # nu(. | 1) = 1/2 on 0 and 1/2 on 1. Expected updates of o = 0: 1 at s = 0, 1/2 at
    # s = 1, so P(s = 0 | o = 0) = 2/3. With q1 = Q(1, .) = R(1) + gamma R(2):
    #   q0 = 2/3 (R(0) + gamma (q0 + q1) / 2) + 1/3 q1
    gamma = 0.5
    m, P, K = _alias_chain((0.5, 0.5), gamma=gamma)
    R = np.array([1.0, 2.0, 4.0])
    q1 = R[1] + gamma * R[2]
    q0 = (2 / 3 * R[0] + (gamma / 3 + 1 / 3) * q1) / (1 - gamma / 3)  # 3.2
    expected = np.array([[q0, q0], [q1, q1], [R[2], R[2]]])
    oracle, _ = td_fixed_point(P, m.initial.numpy(), gamma, K, R, m.terminal.numpy(), 100)
    np.testing.assert_allclose(oracle, expected, atol=1e-12)
    # 4000 episodes: o = 1 gets ~1000 updates per action, so the start (zeros) is forgotten
    # to (1 - alpha)^1000 ~ 4e-5; then the noise of the mean of 16 runs is ~0.01; tol 0.05.
    q_mean = _mean_q(m, torch.tensor(R), torch.tensor(K), seeds=16, epsilon=1.0, alpha=0.01,
                     episodes=4000)
    np.testing.assert_allclose(q_mean, expected, atol=0.05)


@pytest.mark.parametrize("reward_on", ["true_state", "believed"])
def test_uniform_kernel_grid_fixed_point(reward_on):
    # nu uniform over B(s) on the 3x3 grid, epsilon = 1: Q converges to the visitation-
    # weighted fixed point of td_fixed_point. Measured over several seed blocks: the mean of
    # 8 runs within 0.033 (true) and 0.017 (believed), values up to 1.9; tol 0.08. The
    # true-state Q of the uniform policy under nu is more than 0.6 away.
    g = GridWorld(rows=3, cols=3, goal=(2, 2), initial=((0, 0, 1.0),), gamma=0.5)
    m = g.build()
    R = _goal_reward(g)
    K = np.zeros((9, 9))
    for s, b in enumerate(m.perturbation_sets()):
        K[s, b] = 1.0 / len(b)
    believed = reward_on == "believed"
    oracle, W = td_fixed_point(m.dense_transitions().numpy(), m.initial.numpy(), 0.5, K,
                               R.numpy(), m.terminal.numpy(), 100, believed=believed)
    assert (W > 0).all()
    q = _mean_q(m, R, torch.tensor(K), seeds=8, reward_on=reward_on, epsilon=1.0,
                alpha=0.01, episodes=1000)
    assert np.abs(q - oracle).max() < 0.08
    q_true = policy_evaluation(m, _uniform_policy(9, 4), R, torch.tensor(K),
                               reward_on=reward_on).q.numpy()
    assert np.abs(q_true - oracle).max() > 0.6


# ---------------------------------------------------------------- reproducibility, errors


def test_same_seed_same_result():
    g = paper_grid()
    m = g.build()
    R = _goal_reward(g)
    K = PerturbationKernel(m.perturb_set, m.perturb_mask.double()
                           / m.perturb_mask.sum(1, keepdim=True))
    for modified in (False, True):
        a = sarsa(m, R, K, modified=modified, episodes=50, seed=5)
        b = sarsa(m, R, K, modified=modified, episodes=50, seed=5)
        c = sarsa(m, R, K, modified=modified, episodes=50, seed=6)
        assert torch.equal(a.q, b.q) and torch.equal(a.visits, b.visits)
        assert torch.equal(a.episode_returns, b.episode_returns)
        assert not torch.equal(a.visits, c.visits)


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"alpha": 0.0}, "alpha"),
    ({"alpha": 1.5}, "alpha"),
    ({"alpha": float("nan")}, "alpha"),
    ({"epsilon": -0.1}, "epsilon"),
    ({"epsilon": 1.01}, "epsilon"),
    ({"episodes": 0}, "episodes"),
    ({"episodes": 2.5}, "episodes"),
    ({"max_steps": 0}, "max_steps"),
    ({"seed": -1}, "seed"),
    ({"reward_on": "shown"}, "reward_on"),
    ({"q_init": torch.zeros(9, 3)}, "q_init"),
    ({"q_init": torch.full((9, 4), float("inf"))}, "q_init"),
])
def test_validation(kwargs, name):
    g = GridWorld(rows=3, cols=3, goal=(2, 2), initial=((0, 0, 1.0),))
    m = g.build()
    with pytest.raises(ValueError, match=name):
        sarsa(m, _goal_reward(g), **kwargs)


def test_validation_reward_shape():
    m = GridWorld(rows=3, cols=3, goal=(2, 2), initial=((0, 0, 1.0),)).build()
    with pytest.raises(ValueError, match="reward"):
        sarsa(m, torch.zeros(8, dtype=torch.float64))
    with pytest.raises(ValueError, match="reward"):
        sarsa(m, torch.zeros(9, 1, dtype=torch.float64))
