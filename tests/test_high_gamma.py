"""The exact operators at discounts near 1 on problems too large for dense solves (issue 13).

From ``HIGH_GAMMA`` (0.999) on, problems above ``HIGH_GAMMA_DENSE_MAX_STATES`` states are
solved by sparse LU factorisations: policy evaluation and occupancy directly, value
iteration and the optimal adversary by policy iteration over them, soft value iteration by
Newton steps over them. Each test compares against an independent computation: a numpy
dense solve of the same equations (``tests/oracles.py``), a numpy Bellman residual, or a
closed form. To keep the dense oracles cheap, the fixture ``sparse_from_101`` lowers the
dense limits to 100 states so that 400-state problems take the large-problem path.
"""

from __future__ import annotations

import importlib

import numpy as np
import oracles as O
import pytest
import torch

from neural_samm.rl import soft_value_iteration, value_iteration
from neural_samm.samdp import GridWorld, PerturbationKernel, TabularSAMDP
from neural_samm.samdp.operators import (
    HIGH_GAMMA,
    HIGH_GAMMA_DENSE_MAX_STATES,
    SparsePattern,
    SparseSolve,
    feature_expectations,
    occupancy,
    occupancy_dense,
    policy_evaluation,
)

OPS = importlib.import_module("neural_samm.samdp.operators")
OPT = importlib.import_module("neural_samm.adversaries.optimal")
SOFT = importlib.import_module("neural_samm.rl.soft")
VI = importlib.import_module("neural_samm.rl.value_iteration")

GAMMAS = (0.999, 0.9999)


@pytest.fixture
def sparse_from_101(monkeypatch):
    """Dense solves only up to 100 states (instead of 2048), in every solver."""
    monkeypatch.setattr(OPS, "HIGH_GAMMA_DENSE_MAX_STATES", 100)
    monkeypatch.setattr(OPT, "HIGH_GAMMA_DENSE_MAX_STATES", 100)
    monkeypatch.setattr(SOFT, "NEWTON_MAX_STATES", 100)


def _dense(m: TabularSAMDP):
    """``(P [S, A, S], P0, gamma, term)`` as numpy, for the oracles."""
    return (m.dense_transitions().numpy(), m.initial.numpy(), m.gamma,
            m.terminal.numpy())


def _grid(n: int, gamma: float, *, slip: float = 0.1, terminal_goal: bool = False,
          seed: int = 0):
    """An n x n grid with a random reward (goal 1, others in [-0.1, 0]), a random
    softmax policy and a random kernel over B(s) (numpy ``[S, S]``)."""
    g = GridWorld(rows=n, cols=n, goal=(n - 1, n - 1), initial=((0, 0, 0.6), (n - 1, 0, 0.4)),
                  slip=slip, gamma=gamma, terminal_goal=terminal_goal)
    m = g.build()
    rng = np.random.default_rng(seed)
    R = -0.1 * rng.random(m.num_states)
    R[g.goal_state] = 1.0
    pi = O.random_policy(rng, m.num_states, m.num_actions)
    K = O.random_kernel(rng, m.perturbation_sets())
    return g, m, R, pi, K


def _random(gamma: float, seed: int = 0, S: int = 300):
    """A random SA-MDP with terminal states (not a grid: successors anywhere)."""
    rng = np.random.default_rng(100 + seed)
    P, p0, _, B, term = O.random_problem(rng, S, 3, outcomes=3, terminal=True, gamma=gamma)
    m = TabularSAMDP.from_dense(torch.from_numpy(P), torch.from_numpy(p0), gamma, B,
                                terminal=torch.from_numpy(term))
    return None, m, rng.normal(size=S), O.random_policy(rng, S, 3), O.random_kernel(rng, B)


def _problems(gamma):
    return {"grid": _grid(20, gamma), "terminal_grid": _grid(20, gamma, terminal_goal=True),
            "random": _random(gamma)}


def _rel(x, ref) -> float:
    x = x.numpy() if isinstance(x, torch.Tensor) else x
    return float(np.abs(x - ref).max() / np.abs(ref).max())


# ---------------------------------------------------------------- the sparse solve itself


def test_sparse_solve_matches_a_dense_solve_with_repeated_successors():
    """(I - gamma P) V = r and its transpose, P assembled from ``w [S, K]`` and ``succ``
    with repeated successors (their weights add up), against torch.linalg.solve."""
    gen = torch.Generator().manual_seed(3)
    S, K, gamma = 60, 5, 0.9999
    succ = torch.randint(0, S, (S, K), generator=gen)
    succ[:, 1] = succ[:, 0]  # a repeated successor in every row
    w = torch.rand(S, K, generator=gen, dtype=torch.float64)
    w = w / w.sum(1, keepdim=True)
    w[7] = 0.0  # a terminal state's row
    P = torch.zeros(S, S, dtype=torch.float64).scatter_add_(1, succ, w)
    M = torch.eye(S, dtype=torch.float64) - gamma * P
    r = torch.randn(S, generator=gen, dtype=torch.float64)
    lu = SparseSolve(w, succ, gamma)
    assert _rel(lu.values(r), torch.linalg.solve(M, r).numpy()) < 1e-12
    assert _rel(lu.occupancy(r), torch.linalg.solve(M.T, r).numpy()) < 1e-12



@pytest.mark.parametrize("seed", [0, 1, 2])
def test_an_ordered_pattern_solves_the_same_systems_with_the_same_fill(seed):
    """``SparsePattern(ordered=True)`` fixes SuperLU's minimum-degree order once and hands it
    permuted matrices: the solves (both transposes, one and several right-hand sides) match
    a dense solve of the unpermuted system, for many weights on one structure (repeated
    successors, a terminal row), and the factorisation holds exactly as many entries as
    SuperLU's own ordering of the same matrix gives."""
    gen = torch.Generator().manual_seed(seed)
    S, K, gamma = 80, 4, 0.95
    succ = torch.randint(0, S, (S, K), generator=gen)
    succ[:, 1] = succ[:, 0]
    plain, ordered = SparsePattern(succ), SparsePattern(succ, ordered=True)
    assert plain.order is None and sorted(ordered.order.tolist()) == list(range(S))
    for _ in range(3):
        w = torch.rand(S, K, generator=gen, dtype=torch.float64)
        w = w / w.sum(1, keepdim=True)
        w[5] = 0.0
        P = torch.zeros(S, S, dtype=torch.float64).scatter_add_(1, succ, w)
        M = torch.eye(S, dtype=torch.float64) - gamma * P
        b = torch.randn(S, 3, generator=gen, dtype=torch.float64)
        lu = SparseSolve(w, succ, gamma, pattern=ordered)
        assert _rel(lu.values(b[:, 0]), torch.linalg.solve(M, b[:, 0]).numpy()) < 1e-12
        assert _rel(lu.occupancy(b[:, 0]), torch.linalg.solve(M.T, b[:, 0]).numpy()) < 1e-12
        assert _rel(lu.values(b), torch.linalg.solve(M, b).numpy()) < 1e-12
        assert _rel(lu.occupancy(b), torch.linalg.solve(M.T, b).numpy()) < 1e-12
        own = SparseSolve(w, succ, gamma, pattern=plain).lu
        assert lu.lu.L.nnz + lu.lu.U.nnz == own.L.nnz + own.U.nnz
        q = ordered.order  # the ordered system is the plain one permuted symmetrically
        assert np.array_equal(ordered.system(w, gamma).toarray(),
                              plain.system(w, gamma).toarray()[np.ix_(q, q)])


# ---------------------------------------------------------------- evaluation and occupancy


@pytest.mark.parametrize("gamma", GAMMAS)
@pytest.mark.parametrize("case", ["grid", "terminal_grid", "random"])
def test_policy_evaluation_is_a_sparse_solve_matching_the_dense_oracle(sparse_from_101,
                                                                       gamma, case):
    _, m, R, pi, K = _problems(gamma)[case]
    assert OPS.use_sparse(m) and not OPS.use_dense(m)
    P, p0, _, term = _dense(m)
    for reward_on in ("true_state", "believed"):
        pe = policy_evaluation(m, torch.from_numpy(pi), torch.from_numpy(R),
                               torch.from_numpy(K), reward_on=reward_on)
        assert pe.iterations == 0
        V = O.evaluate(P, pi, K, R, gamma, term, reward_on)
        assert _rel(pe.v, V) < 1e-9
        Q = O.q_values(P, V, O.effective_reward(R, K, reward_on), gamma, term)
        assert _rel(pe.q, Q) < 1e-9
        assert pe.value == pytest.approx(p0 @ V, rel=1e-9)


@pytest.mark.parametrize("gamma", GAMMAS)
@pytest.mark.parametrize("case", ["grid", "terminal_grid", "random"])
def test_occupancy_and_feature_expectations_match_the_dense_oracle(sparse_from_101, gamma,
                                                                   case):
    _, m, _, pi, K = _problems(gamma)[case]
    P, p0, _, term = _dense(m)
    d_ref = O.occupancy(P, pi, K, p0, gamma, term)
    d = occupancy(m, torch.from_numpy(pi), torch.from_numpy(K))
    assert _rel(d, d_ref) < 1e-9
    if not term.any():  # no episode ends: the occupancy is the whole horizon
        assert float(d.sum()) == pytest.approx(1 / (1 - gamma), rel=1e-10)
    phi = np.random.default_rng(1).random((m.num_states, 3))
    fe = feature_expectations(m, torch.from_numpy(pi), torch.from_numpy(phi),
                              torch.from_numpy(K), dense=False)
    assert _rel(fe.actual, d_ref @ phi) < 1e-9
    assert _rel(fe.believed, d_ref @ (K @ phi)) < 1e-9


def test_ordinary_discounts_still_sweep():
    """Below HIGH_GAMMA nothing changes: a 2500-state problem is swept (iterations > 0)."""
    _, m, R, pi, K = _grid(50, 0.9)
    assert m.num_states > HIGH_GAMMA_DENSE_MAX_STATES and m.gamma < HIGH_GAMMA
    assert not OPS.use_sparse(m) and not OPS.use_dense(m)
    pe = policy_evaluation(m, torch.from_numpy(pi), torch.from_numpy(R), torch.from_numpy(K))
    assert pe.iterations > 0


# ---------------------------------------------------------------- value iteration


@pytest.mark.parametrize("gamma", GAMMAS)
def test_value_iteration_matches_the_closed_form_on_a_deterministic_grid(gamma):
    """60 x 60 = 3600 states (above the dense limit, no patching), no slip, goal paying 1 per
    step: V*(s) = gamma^d(s) / (1 - gamma) with d the Manhattan distance to the goal. A
    deterministic grid is where plain policy iteration needs one round per cell of the
    diameter; the lookahead settles in a few."""
    n = 60
    g = GridWorld(rows=n, cols=n, goal=(n - 1, n - 1), initial=((0, 0, 1.0),), gamma=gamma)
    m = g.build()
    assert OPS.use_sparse(m)
    r = torch.zeros(m.num_states, dtype=torch.float64)
    r[g.goal_state] = 1.0
    rows, cols = np.divmod(np.arange(m.num_states), n)
    exact = gamma ** ((n - 1 - rows) + (n - 1 - cols)) / (1 - gamma)
    vi = value_iteration(m, r)
    assert _rel(vi.values, exact) < 1e-10
    # every greedy action moves towards the goal (down or right, except on the goal)
    action = vi.policy.argmax(1).numpy()
    off_goal = np.arange(m.num_states) != g.goal_state
    assert np.isin(action[off_goal], [1, 3]).all()
    pe = policy_evaluation(m, vi.policy, r)
    assert _rel(pe.v, exact) < 1e-10
    assert float(occupancy(m, vi.policy).sum()) == pytest.approx(1 / (1 - gamma), rel=1e-10)


@pytest.mark.parametrize("gamma", GAMMAS)
@pytest.mark.parametrize("slip", [0.0, 0.1])
def test_value_iteration_matches_dense_policy_iteration(sparse_from_101, gamma, slip):
    """The sparse policy iteration against the dense one (Howard's, the path of small
    problems) and a numpy Bellman-optimality residual; with a random reward no two actions
    tie, so the policies are equal."""
    _, m, R, _, _ = _grid(20, gamma, slip=slip)
    assert OPS.use_sparse(m) and m.num_states > VI.POLICY_ITERATION_MAX_STATES
    r = torch.from_numpy(R)
    vi = value_iteration(m, r)
    v_dense = VI._policy_iteration(m, r, 1000)
    assert _rel(vi.values, v_dense.numpy()) < 1e-9
    assert torch.equal(vi.policy, VI._greedy(m, v_dense))
    P, _, _, term = _dense(m)
    V = vi.values.numpy()
    bellman = R + gamma * np.where(term, 0.0, 1.0) * (P @ V).max(1)
    assert _rel(bellman, V) < 1e-9
    V_pi = O.evaluate(P, vi.policy.numpy(), np.eye(m.num_states), R, gamma, term)
    assert _rel(V_pi, V) < 1e-9


@pytest.mark.parametrize("slip", [0.0, 0.1])
@pytest.mark.parametrize("terminal_goal", [False, True])
def test_factorised_sizes_at_a_low_discount_match_the_dense_oracle_and_the_sweeps(
        slip, terminal_goal):
    """21 x 21 = 441 states at gamma 0.9 (:func:`OPS.factorised`; no patching): value
    iteration is sparse policy iteration there and the feature expectations a sparse LU
    solve; both against the dense oracles (Howard's policy iteration, the dense occupancy)
    to 1e-12 and the sweeps they replace (to their tolerance, the same greedy policy)."""
    _, m, R, pi, K = _grid(21, 0.9, slip=slip, terminal_goal=terminal_goal, seed=7)
    assert OPS.factorised(m) and not OPS.use_sparse(m) and m.gamma < HIGH_GAMMA
    r = torch.from_numpy(R)
    vi = value_iteration(m, r)
    v_dense = VI._policy_iteration(m, r, 1000)
    assert _rel(vi.values, v_dense.numpy()) < 1e-12
    assert torch.equal(vi.policy, VI._greedy(m, v_dense))
    v = r.clone()  # the sweeps of value iteration, to its tolerance
    for _ in range(2000):
        v = r + m.gamma * OPS.expected_next_value(m, v).max(1).values
    assert _rel(vi.values, v.numpy()) < 1e-9
    assert torch.equal(vi.policy, VI._greedy(m, v))
    phi = torch.from_numpy(np.random.default_rng(8).random((m.num_states, 3)))
    kernel = torch.from_numpy(K)
    fe = feature_expectations(m, torch.from_numpy(pi), phi, kernel)
    d_dense = occupancy_dense(m, torch.from_numpy(pi), kernel)
    assert _rel(fe.occupancy, d_dense.numpy()) < 1e-12
    d_sweeps = occupancy(m, torch.from_numpy(pi), kernel)
    assert _rel(fe.occupancy, d_sweeps.numpy()) < 1e-8
    np.testing.assert_allclose(fe.believed.numpy(),
                               d_dense.numpy() @ (K @ phi.numpy()), rtol=1e-11, atol=0)


def test_factorised_refuses_a_structure_that_fills_in():
    """Random dynamics (500 states, 8 random successors) fill their LU factors far beyond
    FILL_PER_STATE_MAX entries a state, so below HIGH_GAMMA they are swept, not factorised;
    a grid of the same size is factorised."""
    rng = np.random.default_rng(9)
    P, p0, gamma, B, _ = O.random_problem(rng, 500, 3, outcomes=8, gamma=0.9)
    m = TabularSAMDP.from_dense(torch.from_numpy(P), torch.from_numpy(p0), gamma, B)
    assert not OPS.factorised(m)
    assert OPS.ordered_pattern(m.successors()[0]).fill > OPS.FILL_PER_STATE_MAX
    r = torch.from_numpy(rng.normal(size=500))
    v_dense = VI._policy_iteration(m, r, 1000)  # the sweeps still reach V*
    assert _rel(value_iteration(m, r).values, v_dense.numpy()) < 1e-9
    grid = GridWorld(rows=23, cols=23, goal=(22, 22), initial=((0, 0, 1.0),), slip=0.1,
                     gamma=0.9).build()
    assert OPS.factorised(grid)
    assert 10 < OPS.ordered_pattern(grid.successors()[0]).fill <= OPS.FILL_PER_STATE_MAX


# ---------------------------------------------------------------- the optimal adversary


@pytest.mark.parametrize("gamma", GAMMAS)
@pytest.mark.parametrize("reward_on", ["true_state", "believed"])
def test_optimal_adversary_sparse_policy_iteration_matches_dense(sparse_from_101, monkeypatch,
                                                                 gamma, reward_on):
    """Sparse policy iteration (with its lookahead) against the dense one and a numpy
    residual of Eq. 6: V(s) = min_{j in B(s)} r(s, j) + gamma sum_a pi(a|B(s)_j) P(.|s,a) V."""
    _, m, R, pi, _ = _grid(20, gamma)
    r, policy = torch.from_numpy(R), torch.from_numpy(pi)
    sparse = OPT.solve_optimal_adversary(m, policy, r, reward_on=reward_on)  # auto: PI
    assert sparse.sweeps > sparse.iterations  # the lookahead backups ran
    monkeypatch.setattr(OPT, "HIGH_GAMMA_DENSE_MAX_STATES", 2048)
    dense = OPT.solve_optimal_adversary(m, policy, r, reward_on=reward_on)
    assert dense.sweeps == dense.iterations
    assert _rel(sparse.values, dense.values.numpy()) < 1e-9
    P, _, _, term = _dense(m)
    V = sparse.values.numpy()
    live = (~term)[:, None].astype(float)
    best = np.full(m.num_states, np.inf)
    for s, b in enumerate(m.perturbation_sets()):
        for o in b:
            total = (R[s] if reward_on == "true_state" else R[o]) + gamma * live[s, 0] * (
                pi[o] @ (P[s] @ V))
            best[s] = min(best[s], total)
    assert _rel(best, V) < 1e-9
    # the values are those of the kernel it returns
    V_k = O.evaluate(P, pi, sparse.kernel.numpy(), R, gamma, term, reward_on)
    assert _rel(V_k, V) < 1e-9


def test_optimal_adversary_auto_uses_policy_iteration_at_high_gamma():
    """625 states (above POLICY_ITERATION_MAX_STATES) at gamma 0.999: ``auto`` takes (dense)
    policy iteration, a few rounds, where value iteration needed thousands of backups."""
    _, m, R, pi, _ = _grid(25, 0.999)
    assert m.num_states > OPT.POLICY_ITERATION_MAX_STATES
    auto = OPT.solve_optimal_adversary(m, torch.from_numpy(pi), torch.from_numpy(R))
    assert auto.iterations == auto.sweeps < 50
    P, _, gamma, term = _dense(m)
    V_k = O.evaluate(P, pi, auto.kernel.numpy(), R, gamma, term)
    assert _rel(V_k, auto.values.numpy()) < 1e-9


# ---------------------------------------------------------------- soft value iteration


@pytest.mark.parametrize("gamma", GAMMAS)
def test_soft_newton_with_sparse_solves_matches_dense_newton(sparse_from_101, monkeypatch,
                                                             gamma):
    _, m, R, _, K = _grid(20, gamma)
    r, kernel = torch.from_numpy(R), torch.from_numpy(K)
    sparse = soft_value_iteration(m, r, kernel, temperature=0.5)  # auto: Newton at any size
    assert sparse.iterations < 50
    monkeypatch.setattr(SOFT, "NEWTON_MAX_STATES", 2048)
    dense = soft_value_iteration(m, r, kernel, temperature=0.5)
    assert _rel(sparse.values, dense.values.numpy()) < 1e-9
    assert _rel(sparse.policy, dense.policy.numpy()) < 1e-9
    # the soft Bellman equations in numpy, on the believed reward
    P, _, _, term = _dense(m)
    R_eff, V = K @ R, sparse.values.numpy()
    Q = R_eff[:, None] + gamma * np.where(term, 0.0, 1.0)[:, None] * (P @ V)
    soft_max = 0.5 * np.log(np.exp((Q - Q.max(1, keepdims=True)) / 0.5).sum(1)) + Q.max(1)
    assert _rel(np.where(term, R_eff, soft_max), V) < 1e-9
    under = O.evaluate(P, sparse.policy.numpy(), K, R, gamma, term, "believed")
    assert _rel(sparse.values_under_attack, under) < 1e-9


# ---------------------------------------------------------------- the best response's model


@pytest.mark.parametrize("gamma", GAMMAS)
def test_best_response_objective_at_high_gamma_matches_dense(gamma):
    """The ascent's objective (J, direction, V) off the dense path against the dense path."""
    from neural_samm.rl.linear import ObservationObjective

    _, m, R, _, K = _grid(12, gamma)
    kernel = m.as_kernel(torch.from_numpy(K))
    theta = torch.randn(2, m.num_states, m.num_actions, dtype=torch.float64,
                        generator=torch.Generator().manual_seed(0))
    r_eff = kernel.believe(torch.from_numpy(R))
    J0, d0, v0 = ObservationObjective(m, kernel, r_eff, dense=True)(theta)
    J1, d1, v1 = ObservationObjective(m, kernel, r_eff, dense=False)(theta)
    assert _rel(J1, J0.numpy()) < 1e-9 and _rel(v1, v0.numpy()) < 1e-9
    assert _rel(d1, d0.numpy()) < 1e-8


# ---------------------------------------------------------------- size


def _large_grid_checks(n: int, gamma: float):
    """Every operator on an n x n grid at ``gamma``: value iteration on the deterministic
    grid against its closed form; evaluation, occupancy, the optimal adversary and the soft
    expert on the slippery one, checked against each other."""
    g = GridWorld(rows=n, cols=n, goal=(n - 1, n - 1), initial=((0, 0, 1.0),), gamma=gamma)
    m = g.build()
    r = torch.zeros(m.num_states, dtype=torch.float64)
    r[g.goal_state] = 1.0
    rows, cols = np.divmod(np.arange(m.num_states), n)
    exact = gamma ** ((n - 1 - rows) + (n - 1 - cols)) / (1 - gamma)
    assert _rel(value_iteration(m, r).values, exact) < 1e-9

    g = GridWorld(rows=n, cols=n, goal=(n - 1, n - 1), initial=((0, 0, 1.0),), gamma=gamma,
                  slip=0.1)
    m = g.build()
    gen = torch.Generator().manual_seed(0)
    S, A = m.num_states, m.num_actions
    r = -0.01 * torch.rand(S, generator=gen, dtype=torch.float64)
    r[g.goal_state] = 1.0
    pi = torch.softmax(torch.randn(S, A, generator=gen, dtype=torch.float64), 1)
    w = m.perturb_mask.to(torch.float64)
    uniform = PerturbationKernel(m.perturb_set.clone(), w / w.sum(1, keepdim=True))
    pe = policy_evaluation(m, pi, r, uniform)
    residual = pe.v - (uniform.believe(pi) * pe.q).sum(1)  # V = sum_a (pi o nu)(a|s) Q(s, a)
    assert float(residual.abs().max()) < 1e-9 * float(pe.v.abs().max())
    d = occupancy(m, pi, uniform)
    assert float(d.sum()) == pytest.approx(1 / (1 - gamma), rel=1e-10)
    assert float(d @ r) == pytest.approx(pe.value, rel=1e-9)  # E_P0 V = sum_s d(s) R(s)
    adv = OPT.solve_optimal_adversary(m, pi, r)
    assert adv.value <= pe.value
    assert _rel(policy_evaluation(m, pi, r, adv.sparse).v, adv.values.numpy()) < 1e-9
    soft = soft_value_iteration(m, r, uniform, temperature=0.1)
    assert soft.iterations < 50
    assert soft.values_under_attack is not None


def test_operators_on_a_100x100_grid_at_gamma_0_9999():
    _large_grid_checks(100, 0.9999)


@pytest.mark.slow
def test_operators_on_a_316x316_grid_at_gamma_0_9999():
    _large_grid_checks(316, 0.9999)
