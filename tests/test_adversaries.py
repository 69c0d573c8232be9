"""Tests for :mod:`neural_samm.adversaries` against brute force and hand-worked examples."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import oracles as O
import pytest
import torch

from neural_samm.adversaries import (
    CriticAdversary,
    OptimalAdversary,
    make_adversary,
    solve_optimal_adversary,
)
from neural_samm.rl import optimal_adversary
from neural_samm.samdp import GridWorld, PerturbationKernel, TabularSAMDP, random_grid

ATOL = 1e-8


def _build(P, p0, gamma, B, term=None):
    return TabularSAMDP.from_dense(torch.from_numpy(P), torch.from_numpy(p0), gamma, B,
                                   terminal=None if term is None else torch.from_numpy(term))


def _kernel_np(kernel) -> np.ndarray:
    if isinstance(kernel, PerturbationKernel):
        return kernel.dense().numpy()
    return np.asarray(kernel)


def _assert_supported(K: np.ndarray, B) -> None:
    for s, b in enumerate(B):
        np.testing.assert_allclose(K[s].sum(), 1.0, atol=1e-12)
        outside = [t for t in range(len(B)) if t not in b]
        assert np.all(K[s, outside] == 0.0), (s, K[s], b)


# ---------------------------------------------------------------- 5. optimal vs brute force


@pytest.mark.parametrize("terminal", [False, True])
@pytest.mark.parametrize("seed", range(5))
def test_optimal_adversary_matches_brute_force(seed, terminal):
    rng = np.random.default_rng(500 + seed)
    S, A = int(rng.integers(4, 7)), int(rng.integers(2, 4))
    P, p0, gamma, B, term = O.random_problem(rng, S, A, outcomes=2, max_b=3,
                                             terminal=terminal, gamma=0.9,
                                             include_self=bool(seed % 2))
    m = _build(P, p0, gamma, B, term)
    pi = O.random_policy(rng, S, A)
    R = rng.normal(size=S)
    for reward_on in ("true_state", "believed"):
        V_all, _ = O.adversary_values(P, pi, R, gamma, B, term, reward_on)
        V_min = V_all.min(0)
        # one deterministic adversary is worst in every state at once (Lemma 1)
        assert np.any(np.all(V_all <= V_min + 1e-9, axis=1))
        for solver in ("value_iteration", "policy_iteration", "auto"):
            res = solve_optimal_adversary(m, torch.from_numpy(pi), torch.from_numpy(R),
                                          reward_on=reward_on, solver=solver)
            np.testing.assert_allclose(res.values.numpy(), V_min, atol=ATOL, rtol=0)
            assert res.value == pytest.approx(p0 @ V_min, abs=ATOL)
            shown = res.shown.numpy()
            assert all(shown[s] in B[s] for s in range(S))
            K = O.deterministic_kernel(shown, S)
            np.testing.assert_allclose(res.kernel.numpy(), K, atol=0)
            np.testing.assert_allclose(res.sparse.dense().numpy(), K, atol=0)
            # evaluating its kernel independently gives its values in every state
            V_own = O.evaluate(P, pi, K, R, gamma, term, reward_on)
            np.testing.assert_allclose(V_own, V_min, atol=ATOL, rtol=0)
            # without the input checks (the RSO ascent's calls): the same result, bit for bit
            quick = solve_optimal_adversary(m, torch.from_numpy(pi), torch.from_numpy(R),
                                            reward_on=reward_on, solver=solver, check=False)
            assert torch.equal(quick.values, res.values) and torch.equal(quick.shown, res.shown)
        # the wrappers agree
        k = OptimalAdversary().attack(m, policy=torch.from_numpy(pi),
                                      reward=torch.from_numpy(R), reward_on=reward_on)
        V_k = O.evaluate(P, pi, _kernel_np(k), R, gamma, term, reward_on)
        np.testing.assert_allclose(V_k, V_min, atol=ATOL, rtol=0)
        oa = optimal_adversary(m, torch.from_numpy(pi), torch.from_numpy(R),
                               reward_on=reward_on)
        np.testing.assert_allclose(oa.values.numpy(), V_min, atol=ATOL, rtol=0)


@pytest.mark.parametrize("seed", range(3))
def test_optimal_adversary_with_a_padding_first_column(seed):
    """B(s) stored behind a padding column 0 (allowed by TabularSAMDP; ``from_dense`` and the
    grids happen to put a member there): both solvers still show members of B(s) only and
    reach the brute-force minimum (policy iteration used to start from column 0 and keep a
    padding entry that scored lower than every member)."""
    rng = np.random.default_rng(900 + seed)
    S, A = 5, 3
    P, p0, gamma, B, term = O.random_problem(rng, S, A, outcomes=2, max_b=3,
                                             terminal=False, gamma=0.9, include_self=False)
    m = _build(P, p0, gamma, B, term)
    pad = torch.zeros(S, 1, dtype=m.perturb_set.dtype)  # points at state 0, never valid
    padded = dataclasses.replace(
        m, perturb_set=torch.cat([pad, m.perturb_set], 1),
        perturb_mask=torch.cat([torch.zeros(S, 1, dtype=torch.bool), m.perturb_mask], 1))
    pi = O.random_policy(rng, S, A)
    R = rng.normal(size=S)
    V_all, _ = O.adversary_values(P, pi, R, gamma, B, term, "true_state")
    for solver in ("value_iteration", "policy_iteration"):
        res = solve_optimal_adversary(padded, torch.from_numpy(pi), torch.from_numpy(R),
                                      solver=solver)
        assert all(int(res.shown[s]) in B[s] for s in range(S)), (solver, res.shown, B)
        np.testing.assert_allclose(res.values.numpy(), V_all.min(0), atol=ATOL, rtol=0)


def test_optimal_adversary_deterministic_policy_on_grid():
    """A deterministic policy on a 2x3 grid with slip: still matches brute force."""
    g = GridWorld(rows=2, cols=3, goal=(1, 2), danger=((0, 1),), initial=((0, 0, 1.0),),
                  slip=0.2, gamma=0.9, perturb_radius=1)
    m = g.build()
    P, B, p0 = m.dense_transitions().numpy(), m.perturbation_sets(), m.initial.numpy()
    R = np.array([0.0, -1.0, 0.0, 0.0, 0.0, 1.0])
    pi = np.eye(4)[[3, 1, 1, 3, 3, 0]]
    for solver in ("value_iteration", "policy_iteration"):
        res = solve_optimal_adversary(m, torch.from_numpy(pi), torch.from_numpy(R),
                                      solver=solver)
        V_min = O.worst_case_values(P, pi, R, 0.9, B)
        np.testing.assert_allclose(res.values.numpy(), V_min, atol=ATOL, rtol=0)
        assert res.value == pytest.approx(p0 @ V_min, abs=ATOL)


# ---------------------------------------------------------------- 6. simple and critic kinds


def _grid3():
    return GridWorld(rows=3, cols=3, goal=(2, 2), initial=((0, 0, 1.0),), gamma=0.9)


def test_uniform_kernel_rows():
    g = _grid3()
    m = g.build()
    K = make_adversary("uniform").kernel(m)
    for s, b in enumerate(m.perturbation_sets()):
        expect = np.zeros(9)
        expect[b] = 1.0 / len(b)
        np.testing.assert_allclose(K[s].numpy(), expect, atol=1e-15)
    # hand-checked sizes: corners 3, edges 4, centre 5
    assert [len(b) for b in m.perturbation_sets()] == [3, 4, 3, 4, 5, 4, 3, 4, 3]


def test_none_kernel_is_identity():
    m = _grid3().build()
    np.testing.assert_allclose(make_adversary("none").kernel(m).numpy(), np.eye(9))


def test_goal_distance_hand_worked_3x3():
    """Goal (2, 2); ties go to the first entry of B(s) (s, up, down, left, right).

    (0,0): {0:4, 3:3, 1:3} -> 0 (no shift helps).  (0,1): {1:3, 4:2, 0:4, 2:2} -> 0.
    (0,2): {2:2, 5:1, 1:3} -> 1.  (1,0): {3:3, 0:4, 6:2, 4:2} -> 0.
    (1,1): {4:2, 1:3, 7:1, 3:3, 5:1} -> 1 (up before left).  (1,2): {5:1, 2:2, 8:0, 4:2} -> 2.
    (2,0): {6:2, 3:3, 7:1} -> 3.  (2,1): {7:1, 4:2, 6:2, 8:0} -> 4.  goal: {8:0, 5:1, 7:1} -> 5.
    """
    g = _grid3()
    m = g.build()
    K = make_adversary("rs", grid=g).kernel(m).numpy()
    np.testing.assert_allclose(K, O.deterministic_kernel([0, 0, 1, 0, 1, 2, 3, 4, 5], 9))
    g2 = GridWorld(rows=3, cols=3, goal=(2, 2), initial=((0, 0, 1.0),), perturb_goal=False)
    K2 = make_adversary("rs", grid=g2).kernel(g2.build()).numpy()
    np.testing.assert_allclose(K2, O.deterministic_kernel([0, 0, 1, 0, 1, 2, 3, 4, 8], 9))


@pytest.mark.parametrize("seed", range(3))
def test_goal_distance_maximises_manhattan_distance(seed):
    g = random_grid(4, 5, 3, seed=seed, perturb_radius=2)
    m = g.build()
    K = make_adversary("rs", grid=g).kernel(m).numpy()
    shown = K.argmax(1)
    _assert_supported(K, m.perturbation_sets())

    def dist(t):
        return abs(t // 5 - g.goal[0]) + abs(t % 5 - g.goal[1])

    for s, b in enumerate(m.perturbation_sets()):
        assert dist(shown[s]) == max(dist(t) for t in b)


def test_rs_needs_the_grid():
    with pytest.raises(ValueError, match="needs the grid"):
        make_adversary("rs")
    with pytest.raises(ValueError, match="adversary kind must be one of"):
        make_adversary("pgd")


def test_critic_value_hand_checked():
    """B(0) = {0, 1, 2}, B(1) = {1, 3}, B(2) = {2}, B(3) = {3, 0}; V = (3, 1, 2, 0.5).

    argmin V over B(s): 0 -> 1, 1 -> 3, 2 -> 2, 3 -> 3.
    """
    P = np.full((4, 2, 4), 0.25)
    m = _build(P, np.full(4, 0.25), 0.9, [[0, 1, 2], [1, 3], [2], [3, 0]])
    V = torch.tensor([3.0, 1.0, 2.0, 0.5], dtype=torch.float64)
    K = CriticAdversary("value").kernel(m, values=V).numpy()
    np.testing.assert_allclose(K, O.deterministic_kernel([1, 3, 2, 3], 4))
    K = make_adversary("critic").kernel(m, values=V).numpy()
    np.testing.assert_allclose(K, O.deterministic_kernel([1, 3, 2, 3], 4))


def test_critic_q_hand_checked():
    """Q(0, .) = (1, 5); pi(.|0) = (1, 0), pi(.|1) = (0, 1), pi(.|2) = (0.5, 0.5):
    scores at s=0 over B(0) = {0, 1, 2}: 1, 5, 3 -> shows 0.
    Q(1, .) = (4, 2): scores over B(1) = {1, 2}: 2, 3 -> 1.
    Q(2, .) = (0, -1): scores over B(2) = {2, 0, 1}: -0.5, 0, -1 -> 1.
    """
    P = np.full((3, 2, 3), 1 / 3)
    m = _build(P, np.full(3, 1 / 3), 0.9, [[0, 1, 2], [1, 2], [2, 0, 1]])
    pi = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]], dtype=torch.float64)
    Q = torch.tensor([[1.0, 5.0], [4.0, 2.0], [0.0, -1.0]], dtype=torch.float64)
    K = CriticAdversary("q").kernel(m, policy=pi, q=Q).numpy()
    np.testing.assert_allclose(K, O.deterministic_kernel([0, 1, 1], 3))


@pytest.mark.parametrize("seed", range(4))
def test_critic_defaults_use_clean_tables(seed):
    """Without tables the critic reads the clean V / Q of the policy (numpy oracle)."""
    rng = np.random.default_rng(600 + seed)
    S, A = 6, 3
    P, p0, gamma, B, term = O.random_problem(rng, S, A, terminal=bool(seed % 2))
    m = _build(P, p0, gamma, B, term)
    pi, R = O.random_policy(rng, S, A), rng.normal(size=S)
    V = O.evaluate(P, pi, np.eye(S), R, gamma, term)
    Q = O.q_values(P, V, R, gamma, term)
    ctx = dict(policy=torch.from_numpy(pi), reward=torch.from_numpy(R))
    shown_v = CriticAdversary("value").kernel(m, **ctx).numpy().argmax(1)
    shown_q = CriticAdversary("q").kernel(m, **ctx).numpy().argmax(1)
    def first_min(x):  # ties (e.g. every action at a terminal state) go to the first entry
        x = np.asarray(x)
        return int(np.flatnonzero(x <= x.min() + 1e-12 * (1 + abs(x.min())))[0])

    for s, b in enumerate(B):
        assert shown_v[s] == b[first_min(V[b])]
        assert shown_q[s] == b[first_min([pi[o] @ Q[s] for o in b])]


@pytest.mark.parametrize("seed", range(6))
def test_optimal_is_strongest_on_random_samdps(seed):
    """V_opt <= V_kind elementwise for every kind; critic-q (one policy-improvement step of
    the adversary from "no attack") is never weaker than no attack when s in B(s)."""
    rng = np.random.default_rng(700 + seed)
    S, A = int(rng.integers(4, 7)), int(rng.integers(2, 4))
    P, p0, gamma, B, term = O.random_problem(rng, S, A, outcomes=2, max_b=3,
                                             terminal=bool(seed % 2))
    m = _build(P, p0, gamma, B, term)
    pi, R = O.random_policy(rng, S, A), rng.normal(size=S)
    ctx = dict(policy=torch.from_numpy(pi), reward=torch.from_numpy(R))
    for reward_on in ("true_state", "believed"):
        V_opt = O.worst_case_values(P, pi, R, gamma, B, term, reward_on)
        kernels = {kind: make_adversary(kind).kernel(m, reward_on=reward_on, **ctx).numpy()
                   for kind in ("none", "uniform", "critic", "optimal")}
        kernels["critic_q"] = CriticAdversary("q").kernel(m, **ctx).numpy()
        kernels["random"] = O.random_kernel(rng, B)
        for kind, K in kernels.items():
            if kind != "none":
                _assert_supported(K, B)
            V = O.evaluate(P, pi, K, R, gamma, term, reward_on)
            assert np.all(V_opt <= V + 1e-9), kind
        np.testing.assert_allclose(
            O.evaluate(P, pi, kernels["optimal"], R, gamma, term, reward_on), V_opt, atol=ATOL)
    V_clean = O.evaluate(P, pi, np.eye(S), R, gamma, term)
    V_cq = O.evaluate(P, pi, kernels["critic_q"], R, gamma, term)
    assert np.all(V_cq <= V_clean + 1e-9)


def test_critic_q_is_an_improvement_step_under_believed_reward():
    """With r(s, o) = R(o) (reward_on="believed"), one greedy step of the adversary's
    policy iteration from "no attack" (s in B(s)) picks argmin_o R(o) + gamma sum_a
    pi(a|o) sum_s' P(s'|s,a) V_clean(s') and, by the policy-improvement theorem, can only
    lower V. The library's critic-q is checked against that property here."""
    rng = np.random.default_rng(0)
    S, A = 5, 2
    P, p0, gamma, B, _ = O.random_problem(rng, S, A)
    m = _build(P, p0, gamma, B)
    pi, R = O.random_policy(rng, S, A), rng.normal(size=S)
    V_clean = O.evaluate(P, pi, np.eye(S), R, gamma)
    # the oracle's greedy step does satisfy the property
    ev = np.einsum("sat,t->sa", P, V_clean)
    greedy = [b[int(np.argmin([R[o] + gamma * pi[o] @ ev[s] for o in b]))]
              for s, b in enumerate(B)]
    V_greedy = O.evaluate(P, pi, O.deterministic_kernel(greedy, S), R, gamma, None, "believed")
    assert np.all(V_greedy <= V_clean + 1e-9)
    K = CriticAdversary("q").kernel(m, policy=torch.from_numpy(pi), reward=torch.from_numpy(R),
                                    reward_on="believed").numpy()
    V = O.evaluate(P, pi, K, R, gamma, None, "believed")
    assert np.all(V <= V_clean + 1e-9), (V, V_clean)


@pytest.mark.parametrize("seed", range(3))
def test_optimal_is_strongest_on_grids(seed):
    g = random_grid(2, 3, 1, seed=seed, n_initial=2, slip=0.1, perturb_goal=bool(seed % 2))
    m = g.build()
    S = m.num_states
    P, B = m.dense_transitions().numpy(), m.perturbation_sets()
    rng = np.random.default_rng(seed)
    R = -0.1 * np.ones(S)
    R[g.goal_state] = 1.0
    R[[g.state(*d) for d in g.danger]] = -1.0
    pi = O.random_policy(rng, S, 4)
    assert S == 6
    ctx = dict(policy=torch.from_numpy(pi), reward=torch.from_numpy(R))
    V_opt = O.worst_case_values(P, pi, R, g.gamma, B)
    for kind in ("none", "uniform", "rs", "critic", "optimal"):
        K = make_adversary(kind, grid=g).kernel(m, **ctx).numpy()
        V = O.evaluate(P, pi, K, R, g.gamma)
        assert np.all(V_opt <= V + 1e-9), kind


def test_adaptive_adversaries_need_inputs():
    m = _grid3().build()
    with pytest.raises(ValueError, match="critic adversary needs a policy"):
        make_adversary("critic").attack(m)
    with pytest.raises(ValueError, match="needs a policy"):
        CriticAdversary("q").attack(m)
    with pytest.raises(ValueError, match="optimal adversary needs the agent's policy"):
        make_adversary("optimal").attack(m)
    with pytest.raises(ValueError, match="mode must be one of"):
        CriticAdversary("v")
    pi = torch.full((9, 4), 0.25, dtype=torch.float64)
    with pytest.raises(ValueError, match="solver must be one of"):
        solve_optimal_adversary(m, pi, torch.zeros(9), solver="lp")
    with pytest.raises(ValueError, match="reward_on must be one of"):
        solve_optimal_adversary(m, pi, torch.zeros(9), reward_on="shown")


# ---------------------------------------------------------------- 7. the no-optimal-policy example


def example_samdp(gamma: float, both: bool) -> TabularSAMDP:
    """s1=0, s2=1 (reward 0), s3=2 absorbing (0), s4=3, s5=4 (reward 1, then s3).

    s1: a1 -> s4, a2 -> s3;  s2: a2 -> s5, a1 -> s3.  B(s1) = {s1, s2};
    B(s2) = {s2} (or {s1, s2} with ``both``); the rest singletons. P0 uniform on s1, s2.
    """
    P = np.zeros((5, 2, 5))
    P[0, 0, 3] = P[0, 1, 2] = 1.0
    P[1, 1, 4] = P[1, 0, 2] = 1.0
    P[2:, :, 2] = 1.0
    B = [[0, 1], [1, 0] if both else [1], [2], [3], [4]]
    return TabularSAMDP.from_dense(P, np.array([0.5, 0.5, 0, 0, 0]), gamma, B)


EXAMPLE_R = torch.tensor([0.0, 0.0, 0.0, 1.0, 1.0], dtype=torch.float64)


def example_policy(p: float, q: float) -> torch.Tensor:
    pi = torch.full((5, 2), 0.5, dtype=torch.float64)
    pi[0] = torch.tensor([p, 1 - p])
    pi[1] = torch.tensor([q, 1 - q])
    return pi


@pytest.mark.parametrize("both", [False, True])
def test_no_optimal_policy_example_closed_form(both):
    gamma = 0.9
    m = example_samdp(gamma, both)
    grid = np.linspace(0.0, 1.0, 6)
    for p, q in itertools.product(grid, grid):
        pi = example_policy(p, q)
        v1 = gamma * min(p, q)
        v2 = gamma * (min(1 - p, 1 - q) if both else 1 - q)
        for solver in ("value_iteration", "policy_iteration"):
            for reward_on in ("true_state", "believed"):
                res = solve_optimal_adversary(m, pi, EXAMPLE_R, reward_on=reward_on,
                                              solver=solver)
                v = res.values.numpy()
                np.testing.assert_allclose(v[:2], [v1, v2], atol=1e-9)
                np.testing.assert_allclose(v[2:], [0.0, 1.0, 1.0], atol=1e-9)
                assert res.value == pytest.approx(0.5 * (v1 + v2), abs=1e-9)
                # the adversary shows s2 at s1 exactly when that hurts (q < p)
                assert int(res.shown[0]) == (1 if q < p - 1e-12 else 0)
    # no policy is optimal in every state (B(s2) = {s2}): V(s1) = gamma needs q = 1,
    # V(s2) = gamma needs q = 0
    if not both:
        best1 = solve_optimal_adversary(m, example_policy(1, 1), EXAMPLE_R).values
        best2 = solve_optimal_adversary(m, example_policy(1, 0), EXAMPLE_R).values
        assert float(best1[0]) == pytest.approx(gamma) and float(best1[1]) == 0.0
        assert float(best2[1]) == pytest.approx(gamma) and float(best2[0]) == 0.0


@pytest.mark.parametrize("reward_on", ["true_state", "believed"])
def test_optimal_adversary_bellman_fixed_point_on_a_larger_grid(reward_on):
    """12 x 12 grid with slip (too big to enumerate adversaries): the returned values solve
    Eq. 6 (checked with a numpy backup over every s_hat in B(s)), both solvers agree, and
    the returned kernel's own exact values are the returned values."""
    g = random_grid(12, 12, 10, seed=5, slip=0.1, perturb_radius=2, terminal_goal=True)
    m = g.build()
    S = m.num_states
    P, B, term = m.dense_transitions().numpy(), m.perturbation_sets(), m.terminal.numpy()
    rng = np.random.default_rng(5)
    R = rng.normal(size=S)
    pi = O.random_policy(rng, S, 4)
    res = {solver: solve_optimal_adversary(m, torch.from_numpy(pi), torch.from_numpy(R),
                                           reward_on=reward_on, solver=solver)
           for solver in ("value_iteration", "policy_iteration")}
    for r in res.values():
        V = r.values.numpy()
        ev = np.einsum("sat,t->sa", P, V) * ~term[:, None]
        backup = np.array([min((R[o] if reward_on == "believed" else R[s])
                               + g.gamma * pi[o] @ ev[s] for o in b) for s, b in enumerate(B)])
        np.testing.assert_allclose(backup, V, atol=1e-8, rtol=0)
        K = O.deterministic_kernel(r.shown.numpy(), S)
        np.testing.assert_allclose(O.evaluate(P, pi, K, R, g.gamma, term, reward_on), V,
                                   atol=1e-8, rtol=0)
    np.testing.assert_allclose(res["value_iteration"].values.numpy(),
                               res["policy_iteration"].values.numpy(), atol=1e-8, rtol=0)
