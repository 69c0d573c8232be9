"""Tests for :mod:`neural_samm.rl`: value iteration, best response and RSO vs brute force."""

from __future__ import annotations

import numpy as np
import oracles as O
import pytest
import torch

from neural_samm.adversaries import make_adversary
from neural_samm.rl import best_response, evaluate, rso_optimize, value_iteration
from neural_samm.samdp import GridWorld, TabularSAMDP

ATOL = 1e-8


def _build(P, p0, gamma, B, term=None):
    return TabularSAMDP.from_dense(torch.from_numpy(P), torch.from_numpy(p0), gamma, B,
                                   terminal=None if term is None else torch.from_numpy(term))


def _grid(rows, cols, **kw):
    spec = dict(rows=rows, cols=cols, goal=(rows - 1, cols - 1), danger=((0, cols - 1),),
                initial=((0, 0, 0.7), (rows - 1, 0, 0.3)), gamma=0.9)
    spec.update(kw)
    return GridWorld(**spec)


def _grid_reward(g: GridWorld) -> np.ndarray:
    R = np.full(g.num_states, -0.05)
    R[g.goal_state] = 1.0
    for d in g.danger:
        R[g.state(*d)] = -1.0
    return R


def _np(m: TabularSAMDP):
    return (m.dense_transitions().numpy(), m.initial.numpy(), m.gamma,
            m.perturbation_sets(), m.terminal.numpy())


# ---------------------------------------------------------------- 8. value iteration


def _vi_cases():
    cases = []
    for spec in (dict(rows=2, cols=2), dict(rows=2, cols=3, slip=0.2),
                 dict(rows=2, cols=3, terminal_goal=True, slip=0.1)):
        g = _grid(**spec)
        cases.append((g.build(), _grid_reward(g)))
    for seed, terminal in ((0, False), (1, True), (2, False)):
        rng = np.random.default_rng(800 + seed)
        P, p0, gamma, B, term = O.random_problem(rng, 5, 3, outcomes=3, terminal=terminal)
        cases.append((_build(P, p0, gamma, B, term), rng.normal(size=5)))
    return cases


@pytest.mark.parametrize("case", range(6))
def test_value_iteration_matches_brute_force(case):
    m, R = _vi_cases()[case]
    P, p0, gamma, _, term = _np(m)
    S, A = m.num_states, m.num_actions
    V_all, _ = O.deterministic_policy_values(P, np.eye(S), R, gamma, term)
    V_star = V_all.max(0)
    vi = value_iteration(m, torch.from_numpy(R))
    np.testing.assert_allclose(vi.values.numpy(), V_star, atol=ATOL, rtol=0)
    assert vi.value == pytest.approx(p0 @ V_star, abs=ATOL)
    pol = vi.policy.numpy()
    assert np.all((pol == 0) | (pol == 1)) and np.all(pol.sum(1) == 1)
    np.testing.assert_allclose(O.evaluate(P, pol, np.eye(S), R, gamma, term), V_star,
                               atol=ATOL, rtol=0)
    # the wrapper ``evaluate`` gives the same numbers
    np.testing.assert_allclose(evaluate(m, vi.policy, torch.from_numpy(R)).v.numpy(), V_star,
                               atol=ATOL, rtol=0)
    assert A ** S == V_all.shape[0]


def test_value_iteration_hand_worked_corridor():
    """1 x 3 corridor, goal at the right end (absorbing, R=1), others R=0, gamma=0.5:
    V(goal) = 2, V(middle) = 0.5 * 2 = 1, V(left) = 0.5; optimal action 'right' (3)."""
    g = GridWorld(rows=1, cols=3, goal=(0, 2), initial=((0, 0, 1.0),), gamma=0.5)
    vi = value_iteration(g.build(), torch.tensor([0.0, 0.0, 1.0]))
    assert vi.values.tolist() == pytest.approx([0.5, 1.0, 2.0], abs=1e-9)
    assert vi.policy.argmax(1)[:2].tolist() == [3, 3]
    assert vi.value == pytest.approx(0.5, abs=1e-9)


# ---------------------------------------------------------------- 9. best response


def _grid_kernels(g: GridWorld, m: TabularSAMDP, R: np.ndarray):
    vi = value_iteration(m, torch.from_numpy(R))
    ctx = dict(policy=vi.policy, reward=torch.from_numpy(R))
    return {kind: make_adversary(kind, grid=g).kernel(m, **ctx).numpy()
            for kind in ("uniform", "rs", "critic")}


def _check_best_response(m, R, K, reward_on, *, restarts=4, method="auto"):
    P, p0, gamma, _, term = _np(m)
    V_all, _ = O.deterministic_policy_values(P, K, R, gamma, term, reward_on)
    best_det = float((V_all @ p0).max())
    br = best_response(m, torch.from_numpy(R), torch.from_numpy(K), reward_on=reward_on,
                       restarts=restarts, seed=0, method=method)
    pol = br.policy.numpy()
    np.testing.assert_allclose(pol.sum(1), 1.0, atol=1e-12)
    V = O.evaluate(P, pol, K, R, gamma, term, reward_on)
    assert br.value == pytest.approx(p0 @ V, abs=1e-8)
    np.testing.assert_allclose(br.values.numpy(), V, atol=1e-8, rtol=0)
    assert br.value >= best_det - 1e-6, (br.value, best_det)
    assert br.value == pytest.approx(max(br.restarts), abs=1e-12)
    # the bound: the clean optimum of the reward each true state earns under the kernel
    R_eff = R if reward_on == "true_state" else K @ R
    V_clean, _ = O.deterministic_policy_values(P, np.eye(m.num_states), R_eff, gamma, term,
                                               "true_state")
    assert br.bound == pytest.approx(float((V_clean @ p0).max()), abs=1e-8)
    assert br.value <= br.bound + 1e-9
    return br, best_det


@pytest.mark.parametrize("reward_on", ["true_state", "believed"])
@pytest.mark.parametrize("shape", [(2, 2), (2, 3)])
def test_best_response_beats_deterministic_on_small_grids(shape, reward_on):
    g = _grid(*shape, slip=0.1 if shape == (2, 3) else 0.0)
    m = g.build()
    R = _grid_reward(g)
    for K in _grid_kernels(g, m, R).values():
        _check_best_response(m, R, K, reward_on)


def test_best_response_beats_deterministic_on_3x3():
    g = _grid(3, 3, danger=((1, 1),), perturb_goal=False)
    m = g.build()
    R = _grid_reward(g)
    kernels = _grid_kernels(g, m, R)
    # uniform: a stochastic kernel where the best observation policy is stochastic
    br, best_det = _check_best_response(m, R, kernels["uniform"], "true_state")
    assert br.value > best_det + 1e-3


@pytest.mark.parametrize("kind", ["rs", "critic"])
@pytest.mark.parametrize("reward_on", ["true_state", "believed"])
def test_best_response_beats_deterministic_on_3x3_kinds(kind, reward_on):
    g = _grid(3, 3, danger=((1, 1),), slip=0.1)
    m = g.build()
    R = _grid_reward(g)
    _check_best_response(m, R, _grid_kernels(g, m, R)[kind], reward_on)


def _random_best_response_case(seed: int):
    """A random SA-MDP, its reward and a stochastic and a deterministic kernel."""
    rng = np.random.default_rng(900 + seed)
    S, A = int(rng.integers(4, 7)), int(rng.integers(2, 4))
    P, p0, gamma, B, term = O.random_problem(rng, S, A, outcomes=2, max_b=3,
                                             terminal=bool(seed % 2))
    m = _build(P, p0, gamma, B, term)
    R = rng.normal(size=S)
    kernels = (O.random_kernel(rng, B), O.deterministic_kernel([rng.choice(b) for b in B], S))
    return m, R, kernels


@pytest.mark.parametrize("seed", range(6))
def test_best_response_beats_deterministic_on_random_samdps(seed):
    m, R, kernels = _random_best_response_case(seed)
    for K in kernels:
        for reward_on in ("true_state", "believed"):
            _check_best_response(m, R, K, reward_on)


@pytest.mark.parametrize("seed", range(4))
def test_frank_wolfe_best_response_beats_deterministic_on_random_samdps(seed):
    """Frank-Wolfe (the solver above DENSE_MAX_STATES states), forced on small problems:
    against the brute force over every deterministic observation policy, and its iterates
    only ever improve J."""
    m, R, kernels = _random_best_response_case(seed)
    for K in kernels:
        for reward_on in ("true_state", "believed"):
            br, _ = _check_best_response(m, R, K, reward_on, restarts=2, method="frank_wolfe")
            assert br.method == "best_response_frank_wolfe"
            assert all(b > a for a, b in zip(br.history, br.history[1:], strict=False))


def test_frank_wolfe_on_the_stochastic_3x3_case():
    g = _grid(3, 3, danger=((1, 1),), perturb_goal=False)
    m = g.build()
    R = _grid_reward(g)
    kernels = _grid_kernels(g, m, R)
    br, best_det = _check_best_response(m, R, kernels["uniform"], "true_state",
                                        method="frank_wolfe")
    assert br.value > best_det + 1e-3  # it finds the stochastic optimum's neighbourhood
    ascent = best_response(m, torch.from_numpy(R), torch.from_numpy(kernels["uniform"]),
                           method="ascent")
    assert br.value == pytest.approx(ascent.value, rel=1e-4)


@pytest.mark.parametrize("case", range(6))
def test_frank_wolfe_without_adversary_is_policy_iteration(case):
    """With nu = identity the greedy step with alpha = 1 is policy iteration: the value
    iteration optimum, to rounding."""
    m, R = _vi_cases()[case]
    vi = value_iteration(m, torch.from_numpy(R))
    br = best_response(m, torch.from_numpy(R), None, restarts=1, method="frank_wolfe")
    assert br.value == pytest.approx(vi.value, abs=1e-9)
    assert br.bound == pytest.approx(vi.value, abs=1e-12)


def test_best_response_method_auto_and_refusal():
    from neural_samm.samdp.operators import DENSE_MAX_STATES

    big = _grid(21, 20)  # 420 states > DENSE_MAX_STATES
    assert big.build().num_states > DENSE_MAX_STATES
    m = big.build()
    R = torch.from_numpy(_grid_reward(big))
    K = make_adversary("uniform").attack(m)
    br = best_response(m, R, K, steps=20)
    assert br.method == "best_response_frank_wolfe_newton" and br.value <= br.bound
    fw = best_response(m, R, K, steps=20, method="frank_wolfe")
    assert fw.method == "best_response_frank_wolfe" and fw.value <= br.value + 1e-12
    small = _grid(3, 3).build()
    assert best_response(small, torch.zeros(9), None, steps=5).method == "best_response"
    with pytest.raises(ValueError, match="method must be one of auto, ascent, frank_wolfe, "
                                         "frank_wolfe_newton"):
        best_response(small, torch.zeros(9), None, method="newton")


# ---------------------------------------------------------------- Frank-Wolfe + Newton


@pytest.mark.parametrize("seed", range(6))
def test_frank_wolfe_newton_beats_deterministic_on_random_samdps(seed):
    """Frank-Wolfe with Newton steps on the face (the solver above DENSE_MAX_STATES),
    forced on small problems: against the brute force over every deterministic observation
    policy, never below plain Frank-Wolfe by more than 1e-9, and J only ever increases."""
    m, R, kernels = _random_best_response_case(seed)
    for K in kernels:
        for reward_on in ("true_state", "believed"):
            br, _ = _check_best_response(m, R, K, reward_on, restarts=2,
                                         method="frank_wolfe_newton")
            assert br.method == "best_response_frank_wolfe_newton"
            assert all(b > a for a, b in zip(br.history, br.history[1:], strict=False))
            fw = best_response(m, torch.from_numpy(R), torch.from_numpy(K),
                               reward_on=reward_on, restarts=2, method="frank_wolfe")
            assert br.value >= fw.value - 1e-9, (br.value, fw.value)


@pytest.mark.parametrize("seed", range(8))
def test_frank_wolfe_newton_never_below_frank_wolfe_on_larger_random_samdps(seed):
    """6-11 states, 2-4 actions, stochastic and deterministic kernels, from the clean
    greedy and the uniform start: at the defaults J is never below plain Frank-Wolfe's by
    more than 1e-9 relative; with the Newton steps forced from the first iteration
    (``newton_gap=1``, which can end at a worse local maximum: the reason they wait) and at
    the defaults the solution is a policy and its reported J and V are exact."""
    from neural_samm.rl.frank_wolfe import frank_wolfe, frank_wolfe_newton
    from neural_samm.samdp import effective_reward

    rng = np.random.default_rng(3000 + seed)
    S, A = int(rng.integers(6, 12)), int(rng.integers(2, 5))
    P, p0, gamma, B, term = O.random_problem(rng, S, A, outcomes=3, max_b=4,
                                             terminal=seed % 3 == 0)
    m = _build(P, p0, gamma, B, term)
    R = rng.normal(size=S)
    for K in (O.random_kernel(rng, B), O.deterministic_kernel([rng.choice(b) for b in B], S)):
        kernel = m.as_kernel(torch.from_numpy(K))
        r = effective_reward(m, torch.from_numpy(R), kernel, "true_state")
        starts = [value_iteration(m, r).policy, torch.full((S, A), 1.0 / A, dtype=torch.float64)]
        for start in starts:
            old = frank_wolfe(m, kernel, r, start, steps=100)
            for kw in ({}, {"newton_gap": 1.0}):
                pi, J, V, hist, _ = frank_wolfe_newton(m, kernel, r, start, steps=100, **kw)
                np.testing.assert_allclose(pi.sum(1).numpy(), 1.0, atol=1e-12)
                assert float(pi.min()) >= 0.0
                V_np = O.evaluate(P, pi.numpy(), K, R, gamma, term)
                np.testing.assert_allclose(V.numpy(), V_np, atol=1e-9, rtol=0)
                assert J == pytest.approx(p0 @ V_np, abs=1e-9) and J == hist[-1]
                if not kw:
                    assert J >= old[1] - 1e-9 * abs(old[1]), (J, old[1])


@pytest.mark.parametrize("case", range(6))
def test_frank_wolfe_newton_without_adversary_is_value_iteration(case):
    """With nu = identity every stationary point is optimal, so the method reaches the value
    iteration optimum, at the defaults and with Newton steps from the first iteration."""
    from neural_samm.rl.frank_wolfe import frank_wolfe_newton

    m, R = _vi_cases()[case]
    vi = value_iteration(m, torch.from_numpy(R))
    br = best_response(m, torch.from_numpy(R), None, restarts=1, method="frank_wolfe_newton")
    assert br.value == pytest.approx(vi.value, abs=1e-9)
    kernel = m.as_kernel(None)
    uniform = torch.full((m.num_states, m.num_actions), 1.0 / m.num_actions,
                         dtype=torch.float64)
    _, J, _, _, _ = frank_wolfe_newton(m, kernel, torch.from_numpy(R), uniform, steps=200,
                                       newton_gap=1.0)
    assert J == pytest.approx(vi.value, abs=1e-8)


@pytest.mark.parametrize("seed", range(3))
def test_frank_wolfe_newton_follows_frank_wolfe_until_newton_steps(seed):
    """With the Newton steps switched off the predicted line search skips only trials that
    fail: the iterates are plain Frank-Wolfe's, bit for bit, with fewer evaluations. On a
    21 x 20 grid (the sparse path) and on a small random problem (the dense path)."""
    from neural_samm.rl.frank_wolfe import frank_wolfe, frank_wolfe_newton
    from neural_samm.rl.linear import LinearModel
    from neural_samm.samdp import effective_reward

    if seed == 0:
        g = _grid(21, 20, danger=((3, 4), (10, 10), (15, 3)))
        m = g.build()
        R = torch.from_numpy(_grid_reward(g))
        kernel = m.as_kernel(make_adversary("uniform").attack(m))
    else:
        m, R_np, kernels = _random_best_response_case(seed)
        R, kernel = torch.from_numpy(R_np), m.as_kernel(torch.from_numpy(kernels[0]))
    r = effective_reward(m, R, kernel, "true_state")
    start = value_iteration(m, r).policy
    calls = {"n": 0}
    original = LinearModel.values_and_occupancy, LinearModel.solver

    def counted(fn):
        def wrapper(*a, **k):
            calls["n"] += 1
            return fn(*a, **k)
        return wrapper

    try:
        LinearModel.values_and_occupancy = counted(original[0])
        LinearModel.solver = counted(original[1])
        old = frank_wolfe(m, kernel, r, start, steps=40)
        n_old, calls["n"] = calls["n"], 0
        new = frank_wolfe_newton(m, kernel, r, start, steps=40, newton_gap=0.0, late_gap=0.0)
        n_new = calls["n"]
    finally:
        LinearModel.values_and_occupancy, LinearModel.solver = original
    assert new[3] == old[3] and torch.equal(new[0], old[0]) and new[1] == old[1]
    assert n_new <= n_old
    if seed == 0:
        assert n_new < 0.8 * n_old, (n_new, n_old)  # 53 of 77 when written


@pytest.mark.parametrize("seed", range(4))
def test_face_hessian_and_segment_series_match_finite_differences(seed):
    """face_hessian against central differences of the exact gradient, and the series
    along a segment against J evaluated there; surely_worse never skips an improving step."""
    from neural_samm.rl.face_newton import face_hessian
    from neural_samm.rl.frank_wolfe import _Point
    from neural_samm.rl.linear import ObservationObjective
    from neural_samm.rl.segment_series import segment_series, surely_worse

    rng = np.random.default_rng(4000 + seed)
    S, A = int(rng.integers(5, 9)), int(rng.integers(2, 4))
    P, p0, gamma, B, term = O.random_problem(rng, S, A, outcomes=3, max_b=3,
                                             terminal=seed % 2 == 1)
    m = _build(P, p0, gamma, B, term)
    K = O.random_kernel(rng, B) if seed < 2 else \
        O.deterministic_kernel([rng.choice(b) for b in B], S)
    obj = ObservationObjective(m, m.as_kernel(torch.from_numpy(K)), torch.from_numpy(
        rng.normal(size=S)))
    pi = torch.from_numpy(O.random_policy(rng, S, A))
    pt = _Point(obj, pi)
    rows = torch.from_numpy(rng.integers(0, S, size=4))
    refs = torch.zeros(4, dtype=torch.int64)
    acts = torch.ones(4, dtype=torch.int64)
    H = face_hessian(m, obj.kernel, pt.v, pt.d, pt.solve, rows, acts, refs).numpy()
    h = 1e-6
    for k in range(4):
        E = torch.zeros(S, A, dtype=torch.float64)
        E[rows[k], acts[k]] += 1.0
        E[rows[k], refs[k]] -= 1.0
        gp, gm = (_Point(obj, pi + t * E).grad for t in (h, -h))
        dg = (gp - gm) / (2 * h)
        col = (dg[rows, acts] - dg[rows, refs]).numpy()
        np.testing.assert_allclose(H[:, k], col, atol=1e-6, rtol=1e-5)
    greedy = torch.nn.functional.one_hot(pt.grad.argmax(1), A).to(torch.float64)
    c = segment_series(m, obj.kernel, pt.v, pt.d, pt.solve, greedy - pi)
    assert c[0] == pytest.approx(float(((greedy - pi) * pt.grad).sum()), abs=1e-12)
    for alpha in (1e-3, 0.01, 0.05):  # the series converges for small steps
        J = _Point(obj, torch.lerp(pi, greedy, alpha)).J
        taylor = sum(ck * alpha ** (i + 1) for i, ck in enumerate(c))
        assert pt.J + taylor == pytest.approx(J, abs=1e-10)
    for _ in range(20):  # random directions and steps: skipped ones are worse
        target = torch.from_numpy(O.random_policy(rng, S, A))
        c = segment_series(m, obj.kernel, pt.v, pt.d, pt.solve, target - pi)
        for alpha in (1.0, 0.5, 0.25, 0.125, 1 / 64):
            J = _Point(obj, torch.lerp(pi, target, alpha)).J
            if surely_worse(c, alpha, 1e-13 * abs(pt.J)):
                assert J < pt.J, (alpha, J, pt.J)


def test_surely_worse_uses_the_three_highest_finite_pade_approximants():
    """surely_worse computes the Pade approximants from the highest order down and stops at
    three finite ones: its verdict equals the rule written out in full (every [k/k], k = 1..5,
    then the three highest-order finite ones), on the series of random segments of random
    problems (where some approximants have poles) and on random coefficient vectors."""
    import math

    from neural_samm.rl.frank_wolfe import _Point
    from neural_samm.rl.linear import ObservationObjective
    from neural_samm.rl.segment_series import pade_increment, segment_series, surely_worse

    def reference(c, alpha, scale):
        taylor = sum(ck * alpha ** (k + 1) for k, ck in enumerate(c))
        tail = abs(c[-1]) * alpha ** len(c) + abs(c[-2]) * alpha ** (len(c) - 1)
        if tail <= 1e-3 * abs(taylor) + scale and taylor + tail + scale < 0.0:
            return True
        pade = [pade_increment(c, alpha, k) for k in range(1, (len(c) - 1) // 2 + 1)]
        pade = [x for x in pade if math.isfinite(x)][-3:]
        return len(pade) >= 2 and max(pade) + 2.0 * (max(pade) - min(pade)) + scale < 0.0

    rng = np.random.default_rng(4200)
    series = [list(rng.normal(size=11) * 10.0 ** rng.integers(-3, 3, size=11))
              for _ in range(150)]
    for seed in range(4):
        P, p0, gamma, B, term = O.random_problem(rng, 7, 3, outcomes=3, max_b=3,
                                                 terminal=seed % 2 == 1)
        m = _build(P, p0, gamma, B, term)
        obj = ObservationObjective(m, m.as_kernel(torch.from_numpy(O.random_kernel(rng, B))),
                                   torch.from_numpy(rng.normal(size=7)))
        pt = _Point(obj, torch.from_numpy(O.random_policy(rng, 7, 3)))
        for _ in range(10):
            target = torch.from_numpy(O.random_policy(rng, 7, 3))
            series.append(segment_series(m, obj.kernel, pt.v, pt.d, pt.solve, target - pt.pi))
    verdicts = []
    for c in series:
        for alpha in (1.0, 0.5, 0.25, 0.125, 1 / 64):
            verdicts.append(surely_worse(c, alpha, 1e-13))
            assert verdicts[-1] == reference(c, alpha, 1e-13), (c, alpha)
    assert 0 < sum(verdicts) < len(verdicts)


@pytest.mark.parametrize("seed", range(4))
def test_dense_objective_matches_the_oracle_and_the_broadcast_spelling(seed):
    """ObservationObjective's fused dense path over R = 1-4 starts: J, V and the ascent
    direction against the numpy oracle (1e-10), and bit for bit against the same formulas
    written with torch.matmul's broadcasting and einsum (the spelling before the batched
    bmm / mm calls and :func:`action_average`, which must not change a result)."""
    from neural_samm.rl.linear import ObservationObjective
    from neural_samm.samdp.operators import action_average

    rng = np.random.default_rng(4300 + seed)
    S, A = int(rng.integers(5, 30)), int(rng.integers(2, 5))
    P, p0, gamma, B, term = O.random_problem(rng, S, A, outcomes=3, max_b=4,
                                             terminal=seed % 2 == 1)
    m = _build(P, p0, gamma, B, term)
    K = O.random_kernel(rng, B)
    R = rng.normal(size=S)
    obj = ObservationObjective(m, m.as_kernel(torch.from_numpy(K)), torch.from_numpy(R))
    assert obj.model.dense
    N, NT, Pd = obj.N, obj.NT, obj.model.P
    for n_starts in (1, 2, 3, 4):
        theta = torch.from_numpy(rng.normal(size=(n_starts, S, A)) * 2.0)
        J, direction, V = obj(theta)
        for r in range(n_starts):  # the oracle, start by start
            pi = torch.softmax(theta[r], 1).numpy()
            v = O.evaluate(P, pi, K, R, gamma, term)
            d = O.occupancy(P, pi, K, p0, gamma, term)
            q = O.q_values(P, v, R, gamma, term)
            grad = K.T @ (d[:, None] * q)
            d_obs = K.T @ d
            adv = grad - (pi * grad).sum(1, keepdims=True)
            want = np.where(d_obs[:, None] > 0, adv / np.maximum(d_obs, 1e-300)[:, None], 0.0)
            np.testing.assert_allclose(V[r].numpy(), v, rtol=1e-10, atol=1e-10)
            assert float(J[r]) == pytest.approx(float(p0 @ v), rel=1e-10, abs=1e-10)
            np.testing.assert_allclose(direction[r].numpy(), want, rtol=1e-9, atol=1e-9)
        # the broadcast spelling, op for op
        g = m.gamma
        pi = torch.softmax(theta, 2)
        P_pi = torch.bmm(torch.matmul(N, pi).transpose(0, 1), Pd).transpose(0, 1)
        lu, piv = torch.linalg.lu_factor(obj.model.eye - g * P_pi)
        v = torch.linalg.lu_solve(lu, piv, obj.r_col.expand(n_starts, S, 1))
        d = torch.linalg.lu_solve(lu, piv, obj.p0_col.expand(n_starts, S, 1), adjoint=True)
        q = obj.r_col + g * torch.matmul(obj.P_next, v).view(n_starts, S, A)
        grad = torch.matmul(NT, d * q)
        d_obs = torch.matmul(NT, d)[..., 0].unsqueeze(-1)
        adv = grad - (pi * grad).sum(-1, keepdim=True)
        old = torch.where(d_obs > 0, adv / d_obs.clamp_min(1e-300), torch.zeros_like(adv))
        assert torch.equal(V, v[..., 0]) and torch.equal(direction, old)
        assert torch.equal(J, v[..., 0] @ m.initial)
    for shape in ((S, A, S), (S, A, 3), (2 * S + 1, A + 1, 7)):  # dense P, successors
        table = torch.from_numpy(rng.random(shape))
        pol = torch.from_numpy(O.random_policy(rng, shape[0], shape[1]))
        assert torch.equal(action_average(pol, table), torch.einsum("sa,sat->st", pol, table))


def test_linear_model_solver_matches_values_and_occupancy():
    """LinearModel.solver: the factorisation of values_and_occupancy, dense and sparse, for
    vector and matrix right-hand sides."""
    from neural_samm.rl.linear import LinearModel

    rng = np.random.default_rng(4100)
    P, p0, gamma, B, term = O.random_problem(rng, 7, 3, outcomes=3, terminal=True)
    m = _build(P, p0, gamma, B, term)
    pi = torch.from_numpy(O.random_policy(rng, 7, 3))
    r = torch.from_numpy(rng.normal(size=7))
    for dense in (True, False):
        model = LinearModel(m, dense=dense, sparse=not dense)
        v, d = model.values_and_occupancy(pi, r)
        solve = model.solver(pi)
        np.testing.assert_allclose(solve.values(r).numpy(), v.numpy(), atol=1e-12)
        np.testing.assert_allclose(solve.occupancy(m.initial).numpy(), d.numpy(), atol=1e-12)
        rhs = torch.stack([r, m.initial, r - 1.0], 1)
        np.testing.assert_allclose(solve.values(rhs)[:, 1].numpy(),
                                   solve.values(m.initial).numpy(), atol=1e-12)
        np.testing.assert_allclose(solve.occupancy(rhs)[:, 0].numpy(),
                                   solve.occupancy(r).numpy(), atol=1e-12)
    with pytest.raises(NotImplementedError):
        LinearModel(m, dense=False, sparse=False).solver(pi)


# ---------------------------------------------------------------- 11. no adversary


@pytest.mark.parametrize("case", range(6))
def test_best_response_without_adversary_equals_value_iteration(case):
    m, R = _vi_cases()[case]
    vi = value_iteration(m, torch.from_numpy(R))
    br = best_response(m, torch.from_numpy(R), None, restarts=2)
    assert br.value == pytest.approx(vi.value, abs=1e-6)
    P, p0, gamma, _, term = _np(m)
    V = O.evaluate(P, br.policy.numpy(), np.eye(m.num_states), R, gamma, term)
    assert p0 @ V == pytest.approx(vi.value, abs=1e-6)


# ---------------------------------------------------------------- 10. RSO


def _check_rso(m, R, reward_on, method, **kw):
    P, p0, gamma, B, term = _np(m)
    res = rso_optimize(m, torch.from_numpy(R), method=method, reward_on=reward_on, seed=0, **kw)
    pol = res.policy.numpy()
    np.testing.assert_allclose(pol.sum(1), 1.0, atol=1e-12)
    V_worst = O.worst_case_values(P, pol, R, gamma, B, term, reward_on)
    assert res.value == pytest.approx(p0 @ V_worst, abs=ATOL)
    np.testing.assert_allclose(res.values.numpy(), V_worst, atol=ATOL, rtol=0)
    K = O.deterministic_kernel(res.adversary.shown.numpy(), m.num_states)
    np.testing.assert_allclose(O.evaluate(P, pol, K, R, gamma, term, reward_on), V_worst,
                               atol=ATOL, rtol=0)
    return res


def _rso_cases():
    cases = []
    g = _grid(2, 2)
    cases.append((g.build(), _grid_reward(g)))
    g = _grid(2, 2, perturb_goal=False, slip=0.2, initial=((0, 0, 0.5), (0, 1, 0.5)))
    cases.append((g.build(), _grid_reward(g)))
    for seed in range(3):
        rng = np.random.default_rng(1000 + seed)
        P, p0, gamma, B, term = O.random_problem(rng, 4, 2, outcomes=2, max_b=3,
                                                 terminal=seed == 1)
        cases.append((_build(P, p0, gamma, B, term), rng.normal(size=4)))
    return cases


@pytest.mark.parametrize("reward_on", ["true_state", "believed"])
@pytest.mark.parametrize("case", range(5))
def test_rso_danskin_beats_every_deterministic_policy(case, reward_on):
    m, R = _rso_cases()[case]
    P, p0, gamma, B, term = _np(m)
    det, _ = O.deterministic_rso_values(P, R, gamma, B, p0, term, reward_on)
    res = _check_rso(m, R, reward_on, "danskin", restarts=3, steps=300)
    assert res.value >= det.max() - 1e-6, (res.value, det.max())
    assert res.value == pytest.approx(max(res.restarts), abs=1e-8)
    # weak duality with nu = identity (s is in every B(s) here): J_RSO <= clean optimum
    if all(s in b for s, b in enumerate(B)) and reward_on == "true_state":
        assert res.value <= value_iteration(m, torch.from_numpy(R)).value + 1e-9


@pytest.mark.parametrize("case", range(5))
def test_rso_alternating_reports_its_best_iterate(case):
    """Algorithm 2 keeps the best iterate: its value is max(history), history[0] is the
    uniform start's RSO value, and the value is the exact worst case of its policy."""
    m, R = _rso_cases()[case]
    P, p0, gamma, B, term = _np(m)
    res = _check_rso(m, R, "true_state", "alternating", restarts=2, steps=200, rounds=6)
    S, A = m.num_states, m.num_actions
    uniform = np.full((S, A), 1.0 / A)
    assert res.history[0] == pytest.approx(
        p0 @ O.worst_case_values(P, uniform, R, gamma, B, term), abs=ATOL)
    assert res.value == pytest.approx(max(res.history), abs=1e-12)


def _example(gamma, both):
    """The notes' example (see test_adversaries.example_samdp), P0 uniform on s1, s2."""
    P = np.zeros((5, 2, 5))
    P[0, 0, 3] = P[0, 1, 2] = 1.0
    P[1, 1, 4] = P[1, 0, 2] = 1.0
    P[2:, :, 2] = 1.0
    B = [[0, 1], [1, 0] if both else [1], [2], [3], [4]]
    return _build(P, np.array([0.5, 0.5, 0, 0, 0]), gamma, B), np.array([0, 0, 0, 1.0, 1.0])


EXAMPLE_INIT = torch.tensor([[0.9, 0.1], [0.2, 0.8], [0.5, 0.5], [0.5, 0.5], [0.5, 0.5]],
                            dtype=torch.float64)


@pytest.mark.parametrize("method,both", [("danskin", False), ("danskin", True),
                                         ("alternating", False)])
def test_rso_no_optimal_policy_example_reaches_closed_form(both, method):
    """J(p, q) = gamma / 2 * (min(p, q) + (1 - q)) (or + min(1 - p, 1 - q)): max gamma / 2."""
    gamma = 0.9
    m, R = _example(gamma, both)
    res = _check_rso(m, R, "true_state", method, restarts=3, steps=300, init=EXAMPLE_INIT)
    assert res.value == pytest.approx(gamma / 2, abs=1e-6)
    p, q = float(res.policy[0, 0]), float(res.policy[1, 0])
    closed = gamma / 2 * (min(p, q) + (min(1 - p, 1 - q) if both else 1 - q))
    assert res.value == pytest.approx(closed, abs=1e-9)


def test_rso_alternating_oscillates_on_the_symmetric_example():
    """B(s1) = B(s2) = {s1, s2}, start p = 0.9, q = 0.2 (J = 0.45 * (0.2 + 0.1) = 0.135).

    nu* then swaps the two observations; the best response to a swap is (p, q) = (0, 1),
    whose nu* is the identity, whose best response is (1, 0), and so on: every later
    iterate has J = 0 and Algorithm 2 never settles, so the best iterate is the start.
    (Danskin ascent reaches gamma / 2 on the same problem.)
    """
    gamma = 0.9
    m, R = _example(gamma, True)
    res = _check_rso(m, R, "true_state", "alternating", restarts=2, steps=200, rounds=6,
                     init=EXAMPLE_INIT)
    assert res.history[0] == pytest.approx(0.135, abs=1e-9)
    assert len(res.history) == 7
    np.testing.assert_allclose(res.history[1:], 0.0, atol=1e-9)
    assert res.value == pytest.approx(0.135, abs=1e-9)
    np.testing.assert_allclose(res.policy.numpy(), EXAMPLE_INIT.numpy(), atol=1e-12)


def _aliasing_example(gamma):
    """A chain whose RSO optimum needs a stochastic policy.

    s0 (start): a1 -> s1, a2 -> D;  s1: a2 -> G, a1 -> D;  G (R=1) and D (R=0) -> Z
    (absorbing, R=0). B(s1) = {s1, s0}: the adversary may show s0 at s1.
    With p = pi(a1|s0), q = pi(a1|s1): J = V(s0) = gamma^2 p min(1-p, 1-q), maximised at
    p = 1/2, q <= 1/2 with J = gamma^2 / 4; every deterministic policy has J = 0.
    """
    P = np.zeros((5, 2, 5))
    P[0, 0, 1] = P[0, 1, 3] = 1.0
    P[1, 1, 2] = P[1, 0, 3] = 1.0
    P[2:, :, 4] = 1.0
    B = [[0], [1, 0], [2], [3], [4]]
    return _build(P, np.array([1.0, 0, 0, 0, 0]), gamma, B), np.array([0, 0, 1.0, 0, 0])


@pytest.mark.parametrize("method", ["danskin", "alternating"])
def test_rso_needs_a_stochastic_policy(method):
    gamma = 0.8
    m, R = _aliasing_example(gamma)
    P, p0, _, B, term = _np(m)
    det, _ = O.deterministic_rso_values(P, R, gamma, B, p0, term)
    assert det.max() == pytest.approx(0.0, abs=1e-12)
    init = torch.tensor([[0.9, 0.1], [0.1, 0.9], [0.5, 0.5], [0.5, 0.5], [0.5, 0.5]],
                        dtype=torch.float64)
    res = _check_rso(m, R, "true_state", method, restarts=3, steps=300, init=init)
    assert res.value == pytest.approx(gamma**2 / 4, abs=1e-6)
    assert float(res.policy[0, 0]) == pytest.approx(0.5, abs=2e-3)
    assert float(res.policy[1, 0]) <= 0.5 + 2e-3


def test_rso_rejects_unknown_method():
    m, R = _aliasing_example(0.8)
    with pytest.raises(ValueError, match="method must be one of"):
        rso_optimize(m, torch.from_numpy(R), method="minimax")
    with pytest.raises(ValueError, match="restarts must be >= 1"):
        best_response(m, torch.from_numpy(R), None, restarts=0)


def test_rso_danskin_single_start_from_uniform_reaches_deterministic_optimum():
    m, R = _rso_cases()[2]
    P, p0, gamma, B, term = _np(m)
    det, _ = O.deterministic_rso_values(P, R, gamma, B, p0, term)
    assert det.max() == pytest.approx(8.421388568515166, abs=1e-9)
    uniform = torch.full((4, 2), 0.5, dtype=torch.float64)
    res = _check_rso(m, R, "true_state", "danskin", restarts=1, steps=300, init=uniform)
    assert res.value >= det.max() - 1e-6, res.value


@pytest.mark.parametrize("gamma", [0.999, 0.9999, 0.99999])
def test_solvers_work_as_gamma_approaches_one(gamma):
    """A 1 x 4 corridor, goal absorbing at the right end paying 1 per step: the optimal
    values are gamma^k / (1 - gamma) at distance k (closed form), where the sweeps would
    need ~log(1e-14) / log(gamma) backups and a tolerance below the rounding of V."""
    from neural_samm.rl import best_response
    from neural_samm.samdp import GridWorld, occupancy, policy_evaluation

    grid = GridWorld(rows=1, cols=4, goal=(0, 3), initial=((0, 0, 1.0),), slip=0.0,
                     gamma=gamma)
    m = grid.build()
    r = torch.zeros(m.num_states, dtype=torch.float64)
    r[grid.goal_state] = 1.0
    exact = torch.tensor([gamma ** (3 - c) / (1 - gamma) for c in range(4)],
                         dtype=torch.float64)
    vi = value_iteration(m, r)
    assert torch.allclose(vi.values, exact, rtol=1e-10, atol=0)
    assert int(vi.policy[0].argmax()) == 3  # right
    pe = policy_evaluation(m, vi.policy, r)
    assert torch.allclose(pe.v, exact, rtol=1e-10, atol=0)
    assert best_response(m, r).value == pytest.approx(float(exact[0]), rel=1e-10)
    assert float(occupancy(m, vi.policy).sum()) == pytest.approx(1 / (1 - gamma), rel=1e-10)


# ---------------------------------------------------------------- the ascent's objective


@pytest.mark.parametrize("seed", range(4))
def test_observation_objective_agrees_with_numpy_on_both_paths(seed):
    """J, V and the ascent direction of a batch of logits: the fused dense path and the
    per-start iterative path against a numpy evaluation and a finite difference of J."""
    from neural_samm.rl.linear import ObservationObjective

    rng = np.random.default_rng(1200 + seed)
    S, A = int(rng.integers(4, 8)), int(rng.integers(2, 4))
    P, p0, gamma, B, term = O.random_problem(rng, S, A, outcomes=3, terminal=bool(seed % 2))
    m = _build(P, p0, gamma, B, term)
    K = O.random_kernel(rng, B)
    kernel = m.as_kernel(torch.from_numpy(K))
    R = rng.normal(size=S)
    theta = torch.from_numpy(rng.normal(size=(3, S, A)))
    outs = [ObservationObjective(m, kernel, torch.from_numpy(R), dense=d)(theta)
            for d in (True, False)]
    for J, direction, V in outs:
        for b in range(3):
            pi = torch.softmax(theta[b], 1).numpy()
            V_np = O.evaluate(P, pi, K, R, gamma, term)
            np.testing.assert_allclose(V[b].numpy(), V_np, atol=1e-9, rtol=0)
            assert float(J[b]) == pytest.approx(p0 @ V_np, abs=1e-9)
            # dJ/dtheta = pi * d_obs * direction, checked along a random direction u
            d_obs = K.T @ O.occupancy(P, pi, K, p0, gamma, term)
            u = rng.normal(size=(S, A))
            h = 1e-6
            Jp, Jm = (p0 @ O.evaluate(P, torch.softmax(theta[b] + t * torch.from_numpy(u), 1)
                                      .numpy(), K, R, gamma, term) for t in (h, -h))
            slope = (pi * d_obs[:, None] * direction[b].numpy() * u).sum()
            assert slope == pytest.approx((Jp - Jm) / (2 * h), abs=1e-6)


def _ascent_alone(objective, theta, steps, tol):
    """The documented line-search rule, one start at a time (the reference the lockstep
    ascent must follow)."""
    J, direction, _ = objective(theta)
    history = [J]
    scale = float(direction.abs().max())
    eta = 1.0 / scale if scale > 0 else 1.0
    stalled = 0
    for _ in range(steps):
        scale = float(direction.abs().max())
        if scale < 1e-14:
            break
        eta = min(eta, 1e6 / scale)
        for _ in range(40):
            cand = theta + eta * direction
            Jc, dc, _ = objective(cand)
            if Jc >= J - 1e-13 * (1 + abs(J)):
                break
            eta *= 0.5
        else:
            break
        gain = Jc - J
        theta, J, direction = cand, Jc, dc
        history.append(J)
        eta *= 2.0
        stalled = stalled + 1 if gain <= tol * (1 + abs(J)) else 0
        if stalled >= 20:
            break
    return theta, history


@pytest.mark.parametrize("seed", range(3))
def test_lockstep_ascent_follows_each_start_as_if_alone(seed):
    from neural_samm.rl.linear import ObservationObjective
    from neural_samm.rl.policy_gradient import per_start, softmax_ascent

    rng = np.random.default_rng(1300 + seed)
    S, A = 6, 3
    P, p0, gamma, B, term = O.random_problem(rng, S, A, outcomes=2, terminal=seed == 1)
    m = _build(P, p0, gamma, B, term)
    kernel = m.as_kernel(torch.from_numpy(O.random_kernel(rng, B)))
    fused = ObservationObjective(m, kernel, torch.from_numpy(rng.normal(size=S)))

    def single(theta):
        J, d, v = fused(theta.unsqueeze(0))
        return float(J[0]), d[0], v[0]

    # starts that stop at different rounds: far, random, and already at a deterministic policy
    starts = torch.stack([torch.from_numpy(rng.normal(size=(S, A))),
                          torch.from_numpy(3 * rng.normal(size=(S, A))),
                          40.0 * torch.nn.functional.one_hot(torch.arange(S) % A, A).double()])
    for steps, tol in ((25, 1e-10), (400, 1e-6)):
        theta, finals, _, histories = softmax_ascent(per_start(single), starts, steps=steps,
                                                     tol=tol)
        lengths = set()
        for b in range(3):
            theta_b, hist_b = _ascent_alone(single, starts[b], steps, tol)
            assert histories[b] == hist_b
            assert finals[b] == hist_b[-1]
            assert torch.equal(theta[b], theta_b)
            lengths.add(len(hist_b))
        if steps == 400:
            assert len(lengths) > 1  # the starts did finish at different rounds
