"""Tests for :mod:`neural_samm.samdp`: exact operators, grids and validation.

Every number is checked against an independent plain-numpy computation (``oracles.py``),
a Monte-Carlo simulation or a hand-written construction.
"""

from __future__ import annotations

import importlib

import numpy as np
import oracles as O
import pytest
import torch

from neural_samm.samdp import (
    GridWorld,
    PerturbationKernel,
    TabularSAMDP,
    feature_expectations,
    occupancy,
    occupancy_dense,
    paper_grid,
    policy_evaluation,
    policy_evaluation_dense,
    random_grid,
)

ATOL = 1e-8


def _build(P, p0, gamma, B, term):
    return TabularSAMDP.from_dense(torch.from_numpy(P), torch.from_numpy(p0), gamma, B,
                                   terminal=torch.from_numpy(term))


# ---------------------------------------------------------------- 1. exact operators


@pytest.mark.parametrize("terminal", [False, True])
@pytest.mark.parametrize("seed", range(6))
def test_evaluation_occupancy_features_match_numpy(seed, terminal):
    rng = np.random.default_rng(100 + seed)
    S, A = int(rng.integers(3, 8)), int(rng.integers(2, 4))
    P, p0, gamma, B, term = O.random_problem(rng, S, A, outcomes=3, max_b=3,
                                             terminal=terminal, gamma=0.85)
    m = _build(P, p0, gamma, B, term)
    assert np.allclose(m.dense_transitions().numpy(), P, atol=1e-15)
    assert [sorted(b) for b in m.perturbation_sets()] == [sorted(b) for b in B]
    pi = O.random_policy(rng, S, A)
    K = O.random_kernel(rng, B)
    R = rng.normal(size=S)
    phi = rng.random((S, 3))
    pi_t, R_t = torch.from_numpy(pi), torch.from_numpy(R)
    # the same kernel in the three accepted forms
    forms = [torch.from_numpy(K), K, PerturbationKernel.from_dense(torch.from_numpy(K))]
    for kernel in forms:
        for reward_on in ("true_state", "believed"):
            V = O.evaluate(P, pi, K, R, gamma, term, reward_on)
            R_eff = O.effective_reward(R, K, reward_on)
            Q = O.q_values(P, V, R_eff, gamma, term)
            it = policy_evaluation(m, pi_t, R_t, kernel, reward_on=reward_on)
            de = policy_evaluation_dense(m, pi_t, R_t, kernel, reward_on=reward_on)
            for res in (it, de):
                np.testing.assert_allclose(res.v.numpy(), V, atol=ATOL, rtol=0)
                np.testing.assert_allclose(res.q.numpy(), Q, atol=ATOL, rtol=0)
                assert res.value == pytest.approx(p0 @ V, abs=ATOL)
            np.testing.assert_allclose(it.v.numpy(), de.v.numpy(), atol=ATOL, rtol=0)
            # V(s) = sum_a (pi o nu)(a|s) Q(s, a): Q and V are consistent
            np.testing.assert_allclose(((K @ pi) * it.q.numpy()).sum(1), V, atol=ATOL)
            d = O.occupancy(P, pi, K, p0, gamma, term)
            # P0 . V == d . R_eff (the occupancy-weighted reward identity)
            assert p0 @ V == pytest.approx(d @ R_eff, abs=ATOL)
        d = O.occupancy(P, pi, K, p0, gamma, term)
        d_it = occupancy(m, pi_t, kernel).numpy()
        d_de = occupancy_dense(m, pi_t, kernel).numpy()
        np.testing.assert_allclose(d_it, d, atol=ATOL, rtol=0)
        np.testing.assert_allclose(d_de, d, atol=ATOL, rtol=0)
        if not terminal:
            assert d_it.sum() == pytest.approx(1 / (1 - gamma), abs=1e-8)
        else:
            assert d_it.sum() < 1 / (1 - gamma)
        for dense in (False, True):
            fe = feature_expectations(m, pi_t, torch.from_numpy(phi), kernel, dense=dense)
            np.testing.assert_allclose(fe.occupancy.numpy(), d, atol=ATOL, rtol=0)
            np.testing.assert_allclose(fe.actual.numpy(), d @ phi, atol=ATOL, rtol=0)
            np.testing.assert_allclose(fe.believed.numpy(), d @ (K @ phi), atol=ATOL, rtol=0)


def test_no_adversary_is_identity_kernel():
    rng = np.random.default_rng(7)
    P, p0, gamma, B, term = O.random_problem(rng, 5, 3, terminal=True)
    m = _build(P, p0, gamma, B, term)
    pi, R = O.random_policy(rng, 5, 3), rng.normal(size=5)
    V = O.evaluate(P, pi, np.eye(5), R, gamma, term)
    for reward_on in ("true_state", "believed"):
        res = policy_evaluation(m, torch.from_numpy(pi), torch.from_numpy(R), None,
                                reward_on=reward_on)
        np.testing.assert_allclose(res.v.numpy(), V, atol=ATOL, rtol=0)


def test_hand_worked_two_state_chain():
    """Two states, one action: 0 -> 1 -> 1 (absorbing); R = (1, 2); gamma = 0.5.

    V(1) = 2 / (1 - 0.5) = 4, V(0) = 1 + 0.5 * 4 = 3. If B(0) = {0, 1} and the adversary
    shows 1 at 0 with reward on the believed state, V(0) = 2 + 0.5 * 4 = 4.
    With state 1 terminal: V(1) = 2, V(0) = 1 + 0.5 * 2 = 2; d = (1, 0.5).
    """
    P = torch.tensor([[[0.0, 1.0]], [[0.0, 1.0]]])
    m = TabularSAMDP.from_dense(P, torch.tensor([1.0, 0.0]), 0.5, [[0, 1], [1]])
    pi = torch.ones(2, 1, dtype=torch.float64)
    R = torch.tensor([1.0, 2.0])
    assert policy_evaluation(m, pi, R).v.tolist() == pytest.approx([3.0, 4.0], abs=1e-9)
    K = PerturbationKernel.deterministic(torch.tensor([1, 1]))
    assert policy_evaluation(m, pi, R, K, reward_on="believed").v.tolist() == pytest.approx(
        [4.0, 4.0], abs=1e-9)
    assert policy_evaluation(m, pi, R, K, reward_on="true_state").v.tolist() == pytest.approx(
        [3.0, 4.0], abs=1e-9)
    mt = TabularSAMDP.from_dense(P, torch.tensor([1.0, 0.0]), 0.5, [[0, 1], [1]],
                                 terminal=[False, True])
    assert policy_evaluation(mt, pi, R).v.tolist() == pytest.approx([2.0, 2.0], abs=1e-9)
    assert occupancy(mt, pi).tolist() == pytest.approx([1.0, 0.5], abs=1e-9)


def test_perturbation_kernel_dense_and_believe():
    rng = np.random.default_rng(3)
    B = [[0, 2], [1], [2, 0, 3], [3, 1]]
    K = O.random_kernel(rng, B)
    k = PerturbationKernel.from_dense(torch.from_numpy(K))
    np.testing.assert_allclose(k.dense().numpy(), K, atol=1e-15)
    x = rng.normal(size=(4, 3))
    np.testing.assert_allclose(k.believe(torch.from_numpy(x)).numpy(), K @ x, atol=1e-14)
    np.testing.assert_allclose(PerturbationKernel.identity(4).dense().numpy(), np.eye(4))
    det = PerturbationKernel.deterministic(torch.tensor([2, 1, 0, 3]))
    np.testing.assert_allclose(det.dense().numpy(), O.deterministic_kernel([2, 1, 0, 3], 4))
    assert det.is_deterministic and not k.is_deterministic
    P = np.full((4, 1, 4), 0.25)
    m = TabularSAMDP.from_dense(P, np.full(4, 0.25), 0.9, B)
    assert k.supported_on(m.perturb_set, m.perturb_mask).all()
    m.as_kernel(det)  # every shown state lies in its B(s)
    # shows 2 at state 1, outside B(1) = {1}
    with pytest.raises(ValueError, match=r"outside B\(1\) = \[1\]"):
        m.as_kernel(PerturbationKernel.deterministic(torch.tensor([2, 2, 0, 3])))


# ---------------------------------------------------------------- 2. Monte Carlo


def test_feature_expectations_monte_carlo():
    """Simulate the documented semantics (shown o ~ nu(.|s), a ~ pi(.|o), s' ~ P(.|s, a),
    episode ends after a terminal state) and compare discounted sums with Eq. 10 / 11."""
    rng = np.random.default_rng(2024)
    S, A, gamma = 4, 2, 0.6
    P = np.zeros((S, A, S))
    P[0, 0] = [0.1, 0.6, 0.3, 0.0]
    P[0, 1] = [0.0, 0.0, 0.5, 0.5]
    P[1, 0] = [0.5, 0.0, 0.0, 0.5]
    P[1, 1] = [0.0, 0.3, 0.7, 0.0]
    P[2, 0] = [0.2, 0.2, 0.2, 0.4]
    P[2, 1] = [1.0, 0.0, 0.0, 0.0]
    P[3, :] = [0.0, 0.0, 0.0, 1.0]
    term = np.array([False, False, False, True])
    p0 = np.array([0.5, 0.3, 0.2, 0.0])
    B = [[0, 1], [1, 2], [2, 0, 1], [3, 2]]
    K = np.zeros((S, S))
    K[0, [0, 1]] = [0.3, 0.7]
    K[1, [1, 2]] = [0.5, 0.5]
    K[2, [2, 0, 1]] = [0.2, 0.5, 0.3]
    K[3, [3, 2]] = [0.6, 0.4]
    pi = np.array([[0.8, 0.2], [0.1, 0.9], [0.5, 0.5], [0.3, 0.7]])
    phi = rng.random((S, 2))
    m = TabularSAMDP.from_dense(P, p0, gamma, B, terminal=term)
    fe = feature_expectations(m, torch.from_numpy(pi), torch.from_numpy(phi),
                              torch.from_numpy(K))

    N, H = 60_000, 70
    s = rng.choice(S, size=N, p=p0)
    alive = np.ones(N, dtype=bool)
    actual = np.zeros((N, 2))
    believed = np.zeros((N, 2))
    cK, cpi, cP = K.cumsum(1), pi.cumsum(1), P.cumsum(2)
    for t in range(H):
        o = (rng.random(N)[:, None] > cK[s]).sum(1)
        a = (rng.random(N)[:, None] > cpi[o]).sum(1)
        w = (gamma ** t) * alive[:, None]
        actual += w * phi[s]
        believed += w * phi[o]
        alive &= ~term[s]
        s = np.minimum((rng.random(N)[:, None] > cP[s, a]).sum(1), S - 1)
    for mc, exact in ((actual, fe.actual.numpy()), (believed, fe.believed.numpy())):
        se = mc.std(0) / np.sqrt(N)
        assert np.all(np.abs(mc.mean(0) - exact) < 4.5 * se), (mc.mean(0), exact, se)
    # and the two really differ here, so the test tells Eq. 10 from Eq. 11
    assert np.abs(fe.actual.numpy() - fe.believed.numpy()).max() > 10 * se.max()


# ---------------------------------------------------------------- 3. grids


GRID_SPECS = [
    dict(rows=2, cols=3, goal=(1, 2), initial=((0, 0, 1.0),), slip=0.0, perturb_radius=1,
         perturb_goal=True, terminal_goal=False),
    dict(rows=3, cols=3, goal=(0, 2), initial=((2, 0, 0.25), (1, 1, 0.75)), slip=0.2,
         perturb_radius=1, perturb_goal=False, terminal_goal=False),
    dict(rows=4, cols=3, goal=(2, 1), initial=((0, 0, 0.5), (3, 2, 0.5)), slip=0.2,
         perturb_radius=2, perturb_goal=True, terminal_goal=True),
    dict(rows=3, cols=5, goal=(1, 4), initial=((0, 0, 1.0),), slip=0.0, perturb_radius=2,
         perturb_goal=False, terminal_goal=True),
    dict(rows=1, cols=4, goal=(0, 0), initial=((0, 3, 1.0),), slip=0.1, perturb_radius=3,
         perturb_goal=True, terminal_goal=False),
]


@pytest.mark.parametrize("spec", GRID_SPECS)
def test_grid_matches_hand_construction(spec):
    g = GridWorld(gamma=0.8, **spec)
    m = g.build()
    P, p0, B, term = O.grid_by_hand(spec["rows"], spec["cols"], spec["goal"],
                                    spec["initial"], spec["slip"], spec["perturb_radius"],
                                    spec["perturb_goal"], spec["terminal_goal"])
    np.testing.assert_allclose(m.dense_transitions().numpy(), P, atol=1e-14)
    np.testing.assert_allclose(m.initial.numpy(), p0, atol=1e-14)
    assert m.terminal.numpy().tolist() == term.tolist()
    sets = m.perturbation_sets()
    assert [set(b) for b in sets] == B
    assert all(len(b) == len(set(b)) for b in sets)  # deduplicated
    assert all(b[0] == s for s, b in enumerate(sets))  # s itself first (tie rule)
    assert m.gamma == 0.8


def test_paper_grid_matches_hand_construction():
    g = paper_grid()
    m = g.build()
    P, p0, B, _ = O.grid_by_hand(5, 5, (4, 4), g.initial, 0.0, 1, False, False)
    np.testing.assert_allclose(m.dense_transitions().numpy(), P, atol=1e-14)
    np.testing.assert_allclose(m.initial.numpy(), p0, atol=1e-14)
    assert [set(b) for b in m.perturbation_sets()] == B
    assert not m.terminal.any()
    # hand-checked corners: (0, 0) -> {itself, down, right}; goal not perturbable
    assert set(m.perturbation_sets()[0]) == {0, 5, 1}
    assert m.perturbation_sets()[24] == [24]
    assert set(m.perturbation_sets()[12]) == {12, 7, 17, 11, 13}


def test_random_grid_is_reproducible_and_disjoint():
    a, b = random_grid(6, 7, 5, seed=11), random_grid(6, 7, 5, seed=11)
    assert a == b
    cells = [a.goal, *a.danger, *[(r, c) for r, c, _ in a.initial]]
    assert len(set(cells)) == 1 + 5 + 4
    assert sum(p for _, _, p in a.initial) == pytest.approx(1.0, abs=1e-12)
    assert random_grid(6, 7, 5, seed=12) != a


# ---------------------------------------------------------------- 4. validation


def _tables():
    """A valid 2-state, 2-action table set to corrupt one field at a time."""
    ns = torch.tensor([[[0, 1], [1, 0]], [[1, 0], [0, 1]]])
    prob = torch.tensor([[[0.5, 0.5], [1.0, 0.0]], [[1.0, 0.0], [0.25, 0.75]]],
                        dtype=torch.float64)
    initial = torch.tensor([0.5, 0.5], dtype=torch.float64)
    ps = torch.tensor([[0, 1], [1, 1]])
    pm = torch.tensor([[True, True], [True, False]])
    return dict(next_state=ns, prob=prob, initial=initial, gamma=0.9, perturb_set=ps,
                perturb_mask=pm)


def test_valid_tables_build():
    m = TabularSAMDP(**_tables())
    assert m.perturbation_sets() == [[0, 1], [1]]
    np.testing.assert_allclose(m.dense_transitions()[1, 1].numpy(), [0.25, 0.75])


@pytest.mark.parametrize("field,value,match", [
    ("prob", torch.tensor([[[0.5, 0.4], [1.0, 0.0]], [[1.0, 0.0], [0.25, 0.75]]],
                          dtype=torch.float64), r"prob\[0, 0\] sums to 0\.9"),
    ("prob", torch.tensor([[[1.5, -0.5], [1.0, 0.0]], [[1.0, 0.0], [0.25, 0.75]]],
                          dtype=torch.float64), r"prob must be finite and non-negative"),
    ("prob", torch.ones(2, 2, 3, dtype=torch.float64), r"prob must have the shape"),
    ("next_state", torch.tensor([[[0, 2], [1, 0]], [[1, 0], [0, 1]]]), r"next_state"),
    ("next_state", torch.tensor([[[0, -1], [1, 0]], [[1, 0], [0, 1]]]), r"next_state"),
    ("next_state", torch.zeros(2, 2), r"next_state must be \[S, A, M\]"),
    ("next_state", torch.zeros(2, 2, 2, dtype=torch.int32), r"next_state must be long"),
    ("gamma", 1.0, r"gamma"),
    ("gamma", -0.1, r"gamma"),
    ("gamma", "0.9", r"gamma"),
    ("initial", torch.tensor([0.7, 0.7], dtype=torch.float64), r"initial"),
    ("initial", torch.tensor([1.5, -0.5], dtype=torch.float64), r"initial"),
    ("initial", torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64), r"initial must be \[S\]"),
    ("perturb_set", torch.tensor([[0, 2], [1, 1]]), r"perturb_set"),
    ("perturb_set", torch.tensor([[0, 1]]), r"perturb_set"),
    ("perturb_mask", torch.tensor([[True, True], [False, False]]),
     r"B\(s\) is empty for state 1"),
    ("perturb_mask", torch.tensor([[True, True]]), r"perturb_mask"),
    ("perturb_mask", torch.ones(2, 2), r"perturb_mask"),
    ("terminal", torch.tensor([True, False, False]), r"terminal"),
    ("terminal", torch.tensor([1, 0]), r"terminal"),
])
def test_tabular_validation_names_the_field(field, value, match):
    kw = _tables()
    kw[field] = value
    with pytest.raises(ValueError, match=match):
        TabularSAMDP(**kw)


def test_scalar_initial_is_a_value_error():
    kw = _tables()
    kw["initial"] = torch.tensor(1.0, dtype=torch.float64)
    kw["terminal"] = None
    with pytest.raises(ValueError, match="initial"):
        TabularSAMDP(**kw)


def test_from_dense_validation():
    P = np.zeros((3, 2, 3))
    P[:, :, 0] = 1.0
    p0 = np.array([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"P must be \[S, A, S\]"):
        TabularSAMDP.from_dense(P[:, :, :2], p0, 0.9)
    with pytest.raises(ValueError, match=r"perturb_sets must list B\(s\) for all 3"):
        TabularSAMDP.from_dense(P, p0, 0.9, [[0], [1]])
    with pytest.raises(ValueError, match=r"perturb_sets\[1\] lists a state twice"):
        TabularSAMDP.from_dense(P, p0, 0.9, [[0], [1, 1], [2]])
    with pytest.raises(ValueError, match=r"B\(s\) is empty for state 2"):
        TabularSAMDP.from_dense(P, p0, 0.9, [[0], [1], []])
    with pytest.raises(ValueError, match=r"perturb_set has states outside"):
        TabularSAMDP.from_dense(P, p0, 0.9, [[0], [1], [3]])
    bad = P.copy()
    bad[2, 1, 1] = 0.5
    with pytest.raises(ValueError, match=r"prob\[2, 1\] sums to 1\.5"):
        TabularSAMDP.from_dense(bad, p0, 0.9)
    with pytest.raises(ValueError, match="gamma"):
        TabularSAMDP.from_dense(P, p0, 1.0)
    with pytest.raises(ValueError, match="initial"):
        TabularSAMDP.from_dense(P, np.array([0.5, 0.0, 0.0]), 0.9)
    with pytest.raises(ValueError, match="terminal"):
        TabularSAMDP.from_dense(P, p0, 0.9, terminal=[True, False])


def test_operator_argument_validation():
    m = TabularSAMDP(**_tables())
    pi = torch.full((2, 2), 0.5, dtype=torch.float64)
    R = torch.tensor([1.0, 0.0])
    with pytest.raises(ValueError, match=r"policy must be \[S, A\]"):
        policy_evaluation(m, torch.ones(2, 3) / 3, R)
    with pytest.raises(ValueError, match="policy rows"):
        policy_evaluation(m, torch.ones(2, 2), R)
    with pytest.raises(ValueError, match=r"reward must be a state reward"):
        policy_evaluation(m, pi, torch.ones(3))
    with pytest.raises(ValueError, match="reward has non-finite"):
        policy_evaluation(m, pi, torch.tensor([1.0, float("nan")]))
    with pytest.raises(ValueError, match="reward_on"):
        policy_evaluation(m, pi, R, reward_on="shown")
    with pytest.raises(ValueError, match=r"adversary_kernel must be \[S, S\]"):
        policy_evaluation(m, pi, R, torch.eye(3))
    with pytest.raises(ValueError, match=r"outside B\(1\)"):
        policy_evaluation(m, pi, R, torch.tensor([[0.0, 1.0], [1.0, 0.0]]))
    with pytest.raises(ValueError, match=r"features must be \[S=2, k\]"):
        feature_expectations(m, pi, torch.ones(3, 2))
    with pytest.raises(ValueError, match=r"row 0 sums to 0\.5"):
        PerturbationKernel(torch.tensor([[0, 1], [1, 0]]),
                           torch.tensor([[0.25, 0.25], [1.0, 0.0]], dtype=torch.float64))
    with pytest.raises(ValueError, match="index holds states outside"):
        PerturbationKernel(torch.tensor([[0], [2]]), torch.ones(2, 1, dtype=torch.float64))


@pytest.mark.parametrize("kw,match", [
    (dict(goal=(3, 0)), r"goal \(3, 0\) is outside the 3x3 grid"),
    (dict(goal=(0, -1)), r"goal \(0, -1\) is outside"),
    (dict(goal=(0, 1, 2)), r"GridWorld.goal must be a \[row, col\] pair"),
    (dict(danger=((2, 2),)), r"GridWorld.danger: cell \(2, 2\) is the goal"),
    (dict(danger=((1, 1), (1, 1))), r"GridWorld.danger lists a cell twice"),
    (dict(danger=((5, 1),)), r"danger cell \(5, 1\) is outside"),
    (dict(initial=((0, 0, 0.5), (1, 0, 0.4))), r"GridWorld.initial probabilities sum to 0\.9"),
    (dict(initial=()), r"GridWorld.initial is empty"),
    (dict(initial=((0, 0, 1.0), (0, 0, 0.0))), r"GridWorld.initial: probability"),
    (dict(initial=((0, 0, 0.5), (0, 0, 0.5))), r"GridWorld.initial lists a cell twice"),
    (dict(initial=((4, 0, 1.0),)), r"initial cell \(4, 0\) is outside"),
    (dict(slip=1.0), r"GridWorld.slip"),
    (dict(gamma=1.0), r"GridWorld.gamma"),
    (dict(perturb_radius=-1), r"GridWorld.perturb_radius must be >= 0"),
    (dict(perturb_radius=1.5), r"GridWorld.perturb_radius must be an int"),
    (dict(rows=1, cols=1, goal=(0, 0)), r"at least 2 cells"),
])
def test_gridworld_validation_names_the_field(kw, match):
    spec = dict(rows=3, cols=3, goal=(2, 2), initial=((0, 0, 1.0),))
    spec.update(kw)
    with pytest.raises(ValueError, match=match):
        GridWorld(**spec)


def test_numpy_float32_gamma_is_accepted():
    P = np.zeros((2, 1, 2))
    P[:, :, 0] = 1.0
    m = TabularSAMDP.from_dense(P, np.array([1.0, 0.0]), np.float32(0.5))
    assert m.gamma == pytest.approx(0.5)


def test_iterative_operators_on_a_larger_grid():
    """20 x 20 slippery grid, terminal goal, uniform-on-B(s) kernel: the gather/scatter
    iterations agree with a dense numpy solve."""
    g = random_grid(20, 20, 15, seed=3, slip=0.15, perturb_radius=2, terminal_goal=True)
    m = g.build()
    S = m.num_states
    P, p0, term = m.dense_transitions().numpy(), m.initial.numpy(), m.terminal.numpy()
    B = m.perturbation_sets()
    rng = np.random.default_rng(3)
    K = O.random_kernel(rng, B)
    pi = O.random_policy(rng, S, 4)
    R = rng.normal(size=S)
    kernel = PerturbationKernel.from_dense(torch.from_numpy(K))
    for reward_on in ("true_state", "believed"):
        V = O.evaluate(P, pi, K, R, g.gamma, term, reward_on)
        res = policy_evaluation(m, torch.from_numpy(pi), torch.from_numpy(R), kernel,
                                reward_on=reward_on)
        np.testing.assert_allclose(res.v.numpy(), V, atol=ATOL, rtol=0)
    d = O.occupancy(P, pi, K, p0, g.gamma, term)
    np.testing.assert_allclose(occupancy(m, torch.from_numpy(pi), kernel).numpy(), d,
                               atol=ATOL, rtol=0)


@pytest.mark.parametrize("spec", [dict(slip=0.0), dict(slip=0.2, terminal_goal=True),
                                  dict(slip=0.1, perturb_radius=2)])
def test_successor_form_equals_dense_transitions(spec):
    """samdp.successors() lists each successor once; scattered back it is the dense P
    (zero rows from terminal states)."""
    g = random_grid(4, 5, 2, seed=3, **spec)
    m = g.build()
    succ, P = m.successors()
    S, A = m.num_states, m.num_actions
    back = torch.zeros(S, A, S, dtype=torch.float64).scatter_add_(
        2, succ.unsqueeze(1).expand(S, A, succ.shape[1]).contiguous(), P)
    ref = m.dense_transitions() * (~m.terminal).view(-1, 1, 1).to(torch.float64)
    assert torch.allclose(back, ref, atol=0, rtol=0)
    # each listed successor is reachable and no state has a successor listed twice
    # (padding repeats the first entry with zero probability)
    for s in range(S):
        listed = succ[s][P[s].sum(0) > 0].tolist()
        assert len(listed) == len(set(listed))
        assert set(listed) == set(ref[s].nonzero()[:, 1].tolist())



@pytest.mark.parametrize("spec", [dict(slip=0.1), dict(slip=0.2, terminal_goal=True),
                                  dict(slip=0.1, perturb_radius=2)])
def test_expected_next_value_of_a_large_problem_is_the_dense_sum(spec):
    """Above DENSE_MAX_STATES the backup's sum_s' P(s'|s,a) V(s') is one sparse product
    (``successor_matrix``): the same numbers as the dense sum over P(s' | s, a) and the
    batched path's (to 1e-15 relative), on 21 x 21 grids with slips, a terminal goal and
    radius-2 perturbation sets; an autograd ``v`` keeps the batched path."""
    from neural_samm.samdp import expected_next_value
    from neural_samm.samdp.operators import DENSE_MAX_STATES

    m = random_grid(21, 21, 12, seed=5, **spec).build()
    assert m.num_states > DENSE_MAX_STATES
    gen = torch.Generator().manual_seed(1)
    v = torch.randn(m.num_states, generator=gen, dtype=torch.float64)
    live = (~m.terminal).view(-1, 1).to(torch.float64)
    dense = torch.einsum("sat,t->sa", m.dense_transitions(), v) * live
    succ, P = m.successors()
    batched = torch.bmm(P, v[succ].unsqueeze(2)).squeeze(2)
    got = expected_next_value(m, v)
    assert got.shape == (m.num_states, m.num_actions) and got.dtype == torch.float64
    assert torch.allclose(got, dense, rtol=1e-15, atol=1e-15)
    assert torch.allclose(got, batched, rtol=1e-15, atol=1e-15)
    w = v.clone().requires_grad_(True)
    expected_next_value(m, w).sum().backward()  # the batched path: differentiable
    assert torch.allclose(w.grad, (m.dense_transitions() * live.unsqueeze(2)).sum((0, 1)))
    OPS = importlib.import_module("neural_samm.samdp.operators")
    with pytest.MonkeyPatch.context() as mp:  # above the size bound: the batched product
        mp.setattr(OPS, "SUCCESSOR_MATRIX_MAX_ENTRIES", P.numel() - 1)
        fresh = random_grid(21, 21, 12, seed=5, **spec).build()
        assert torch.equal(expected_next_value(fresh, v), batched)
        assert fresh._successor_matrix is None

def test_the_old_reward_on_spelling_warns_and_means_true_state():
    """``reward_on="true"`` (renamed ``true_state``: YAML reads an unquoted true as a
    boolean) still works for one release with a FutureWarning, everywhere it is read."""
    from neural_samm.adversaries import make_adversary
    from neural_samm.features import PaperGridFeatures, feature_table
    from neural_samm.irl import samm_irl
    from neural_samm.samdp import check_reward_on

    grid = paper_grid()
    m = grid.build()
    pi = torch.full((m.num_states, 4), 0.25, dtype=torch.float64)
    R = torch.linspace(-1, 1, m.num_states, dtype=torch.float64)
    kernel = make_adversary("uniform").attack(m)
    with pytest.warns(FutureWarning, match="renamed 'true_state'"):
        old = policy_evaluation(m, pi, R, kernel, reward_on="true")
    new = policy_evaluation(m, pi, R, kernel, reward_on="true_state")
    assert torch.equal(old.v, new.v)
    with pytest.warns(FutureWarning):
        assert check_reward_on("true") == "true_state"
    with pytest.raises(ValueError, match="reward_on must be one of believed, true_state"):
        make_adversary("critic", mode="q").attack(m, policy=pi, reward=R, reward_on="bogus")
    phi = feature_table(PaperGridFeatures(grid), grid)
    with pytest.warns(FutureWarning):
        res = samm_irl(m, phi, phi.mean(0) * 5, adversary_kernel=kernel, iterations=1,
                       reward_on="true")
    assert res.options["reward_on"] == "true_state"


def test_kernel_rows_within_the_tolerance_are_renormalised_where_stored():
    from neural_samm.samdp.kernel import PROB_ATOL

    index = torch.tensor([[0, 1], [1, 0]])
    given = torch.tensor([[0.5, 0.5 + 0.5 * PROB_ATOL], [1.0, 0.0]], dtype=torch.float64)
    kernel = PerturbationKernel(index, given)
    assert (kernel.weight.sum(1) - 1).abs().max() < 1e-15
    assert torch.equal(kernel.weight[1], given[1])  # an exact row is kept bit for bit
    assert given[0, 1] == 0.5 + 0.5 * PROB_ATOL  # the caller's tensor is left alone
    # float32-built rows (1/3 three times) are made exact; float64 ones are kept as given
    third = torch.full((1, 3), 1 / 3, dtype=torch.float32).to(torch.float64)
    assert abs(float(PerturbationKernel(torch.tensor([[0, 0, 0]]), third).weight.sum()) - 1) \
        < 1e-15
    tenths = torch.full((1, 10), 0.1, dtype=torch.float64)
    assert torch.equal(PerturbationKernel(torch.zeros(1, 10, dtype=torch.long),
                                          tenths).weight, tenths)
    # the value under a renormalised kernel is the exact one (the reward 1 pays 1 / (1 - gamma))
    m = TabularSAMDP(**_tables())
    pi = torch.full((2, 2), 0.5, dtype=torch.float64)
    off = torch.tensor([[1 + 5e-7, 0.0], [1.0, 0.0]], dtype=torch.float64)
    value = policy_evaluation(m, pi, torch.ones(2, dtype=torch.float64),
                              PerturbationKernel(torch.tensor([[0, 1], [1, 0]]), off)).value
    assert value == pytest.approx(10.0, abs=1e-8)  # as given: 10 + ~5e-6


def test_a_reward_whose_values_overflow_is_refused():
    from neural_samm.rl import value_iteration

    m = TabularSAMDP(**_tables())  # gamma 0.9: values up to 10 max |R|
    pi = torch.full((2, 2), 0.5, dtype=torch.float64)
    for huge in (1e308, -1e308, 2e307):
        R = torch.tensor([huge, 0.0], dtype=torch.float64)
        with pytest.raises(ValueError, match=r"reward reaches .*: at gamma 0\.9 its values "
                                             r"\(up to max \|R\| / \(1 - gamma\)\) overflow "
                                             r"float64; rescale it"):
            policy_evaluation(m, pi, R)
        with pytest.raises(ValueError, match="overflow float64"):
            value_iteration(m, R)
    R = torch.tensor([1e307, 0.0], dtype=torch.float64)  # values up to 1e308: representable
    assert bool(torch.isfinite(policy_evaluation(m, pi, R).v).all())


def test_a_policy_off_by_5e7_is_renormalised_in_the_operators_copy():
    """A policy whose rows sum to 1 + 5e-7 (within PROB_ATOL, built in float32) is evaluated
    as its renormalised self (hand-worked: R = 1 everywhere gives V = 1 / (1 - gamma)), and
    the caller's tensor is left as it was."""
    from neural_samm.samdp import paper_grid, policy_evaluation

    m = paper_grid().build()
    pi = torch.full((m.num_states, m.num_actions), (1 + 5e-7) / m.num_actions,
                    dtype=torch.float64)
    before = pi.clone()
    v = policy_evaluation(m, pi, torch.ones(m.num_states, dtype=torch.float64)).v
    assert torch.allclose(v, torch.full_like(v, 1 / (1 - m.gamma)), rtol=1e-9, atol=0)
    assert torch.equal(pi, before)


def test_a_radius_beyond_the_grid_gives_the_same_perturbation_sets_and_allocates_nothing():
    # brute force: B(s) = {s + k * move, clamped to the grid : k = 0..r} for each state
    def brute(rows, cols, radius):
        sets = []
        for r in range(rows):
            for c in range(cols):
                cells = {(r, c)}
                for k in range(1, radius + 1):
                    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                        cells.add((min(max(r + k * dr, 0), rows - 1),
                                   min(max(c + k * dc, 0), cols - 1)))
                sets.append({a * cols + b for a, b in cells})
        return sets

    def built(radius):
        m = GridWorld(rows=4, cols=6, goal=(3, 5), initial=((0, 0, 1.0),),
                      perturb_radius=radius, perturb_goal=True).build()
        return [set(m.perturb_set[s][m.perturb_mask[s]].tolist()) for s in range(m.num_states)]

    assert built(3) == brute(4, 6, 3)
    assert built(10**12) == brute(4, 6, 5) == brute(4, 6, 9)


@pytest.mark.parametrize("seed", range(3))
def test_repeats_and_membership_agree_with_the_pairwise_comparison(seed):
    """The O(S J) duplicate marks of B(s) (``grid._repeats``) and kernel-in-B(s) test
    (``PerturbationKernel.supported_on``) equal the S x J x J comparisons they replace."""
    from neural_samm.samdp.grid import _repeats

    g = torch.Generator().manual_seed(seed)
    for S, J, hi in ((40, 5, 3), (200, 13, 10), (30, 1, 4), (100, 21, 60)):
        ps = torch.randint(0, hi, (S, J), generator=g)
        earlier = torch.ones(J, J, dtype=torch.bool).tril(-1)
        pairwise = ((ps.unsqueeze(2) == ps.unsqueeze(1)) & earlier).any(2)
        assert torch.equal(_repeats(ps), pairwise)
        mask = torch.rand(S, J, generator=g) > 0.3
        index = torch.randint(0, hi, (S, 4), generator=g)
        weight = torch.rand(S, 4, generator=g, dtype=torch.float64)
        weight[torch.rand(S, 4, generator=g) < 0.4] = 0.0
        weight[:, 0] += 1e-3
        kernel = PerturbationKernel(index, weight / weight.sum(1, keepdim=True))
        inside = ((index.unsqueeze(2) == ps.unsqueeze(1)) & mask.unsqueeze(1)).any(2)
        outside = (kernel.weight * ~inside).sum(1) <= 1e-9
        assert torch.equal(kernel.supported_on(ps, mask), outside)

