"""Tests for neural_samm.eval: Table 1b correlations, Table 1a/4 and Table 2 shaping, exact
rollout metrics (Table 2) and the theorem diagnostics of Section 4.4 / Appendix A.2.

Every number is checked against an independent computation: hand formulas (Pearson, ranks
with ties), a numpy Monte-Carlo simulation of the episodes, hand-worked corridors, and
hand-computed values of the paper's bounds.
"""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import pytest
import torch

from neural_samm.adversaries import GoalDistanceAdversary, RandomAdversary
from neural_samm.eval import (
    FEATURE_TABLE_COLUMNS,
    TABLE2_COLUMNS,
    Correlation,
    PolicyMetrics,
    believed_gap,
    contraction_bound,
    contraction_bound_eps0,
    diagnostics_row,
    feature_matching_table,
    format_markdown,
    format_mean_std,
    iteration_bound,
    lemma1_bound,
    perturbation_radius,
    policy_metrics,
    project_on_line,
    projection_ratio,
    reward_correlation,
    table2,
)
from neural_samm.features import PaperGridFeatures, feature_table
from neural_samm.samdp import PerturbationKernel, TabularSAMDP, feature_expectations, paper_grid

F64 = torch.float64


def t64(x) -> torch.Tensor:
    return torch.tensor(x, dtype=F64)


# ================================================================ correlation (Table 1b)


def pearson_by_hand(x: np.ndarray, y: np.ndarray) -> float:
    dx, dy = x - x.mean(), y - y.mean()
    return float((dx * dy).sum() / math.sqrt((dx * dx).sum() * (dy * dy).sum()))


def average_ranks(x: np.ndarray) -> np.ndarray:
    """1-based ranks, ties get the mean of the ranks they span."""
    return np.array([1 + (x < v).sum() + ((x == v).sum() - 1) / 2 for v in x])


def test_correlation_matches_hand_formulas_with_ties():
    rng = np.random.default_rng(0)
    x = rng.normal(size=25)
    y = 0.7 * x + rng.normal(scale=0.5, size=25)
    y[[3, 7, 11]] = y[5]            # ties in the recovered reward
    x[[2, 9]] = x[4]                # and in the true one
    c = reward_correlation(torch.from_numpy(x), torch.from_numpy(y))
    assert isinstance(c, Correlation) and c.n == 25
    assert c.pcc == pytest.approx(pearson_by_hand(x, y), abs=1e-12)
    assert c.scc == pytest.approx(pearson_by_hand(average_ranks(x), average_ranks(y)), abs=1e-12)
    assert c.as_dict() == {"pcc": c.pcc, "scc": c.scc}


def test_correlation_perfect_and_inverted_rankings():
    x = np.arange(10, dtype=float)
    up = reward_correlation(x, np.exp(x))            # monotone but not linear
    assert up.scc == pytest.approx(1.0)
    assert 0.5 < up.pcc < 1.0
    assert up.pcc == pytest.approx(pearson_by_hand(x, np.exp(x)), abs=1e-12)
    down = reward_correlation(x, -3.0 * x + 2.0)     # affine, decreasing
    assert down.pcc == pytest.approx(-1.0) and down.scc == pytest.approx(-1.0)
    same = reward_correlation(x, 0.1 * x + 5.0)      # a positive rescaling is a perfect match
    assert same.pcc == pytest.approx(1.0) and same.scc == pytest.approx(1.0)


def test_correlation_constant_input_is_nan_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        c = reward_correlation([1.0, 2.0, 3.0], [0.5, 0.5, 0.5])
        assert math.isnan(c.pcc) and math.isnan(c.scc)
        c = reward_correlation(torch.zeros(4), torch.arange(4.0))
        assert math.isnan(c.pcc) and math.isnan(c.scc)


def test_correlation_states_mask_and_indices():
    x = np.array([0.0, 1.0, 2.0, 3.0, 100.0])
    y = np.array([0.0, 1.0, 2.0, 3.0, -100.0])     # the last state spoils the match
    assert reward_correlation(x, y).pcc < 0
    mask = torch.tensor([True, True, True, True, False])
    for states in (mask, [0, 1, 2, 3], np.array([0, 1, 2, 3])):
        c = reward_correlation(x, y, states=states)
        assert c.n == 4 and c.pcc == pytest.approx(1.0) and c.scc == pytest.approx(1.0)


@pytest.mark.parametrize("kwargs, match", [
    (dict(true_reward=[1.0, 2.0], recovered_reward=[1.0, 2.0, 3.0]), "same shape"),
    (dict(true_reward=[[1.0, 2.0]], recovered_reward=[[1.0, 2.0]]), r"\[S\]"),
    (dict(true_reward=[1.0, float("nan"), 2.0], recovered_reward=[1.0, 2.0, 3.0]),
     "non-finite"),
    (dict(true_reward=[1.0], recovered_reward=[2.0]), "at least 2"),
    (dict(true_reward=[1.0, 2.0, 3.0], recovered_reward=[1.0, 2.0, 3.0], states=[0]),
     "at least 2"),
    (dict(true_reward=[1.0, 2.0, 3.0], recovered_reward=[1.0, 2.0, 3.0], states=[0, 5]),
     "outside"),
    (dict(true_reward=[1.0, 2.0, 3.0], recovered_reward=[1.0, 2.0, 3.0],
          states=torch.tensor([True, False])), "mask"),
])
def test_correlation_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        reward_correlation(**kwargs)


# ================================================================ tables (Table 1a / 4)

FEATURE_TABLE_MD = """\
| feature | mu_E | mu_pi | w_true | w_recovered | w_true*mu_E | w_true*mu_pi |
| ------- | ---: | ----: | -----: | ----------: | ----------: | -----------: |
| goal    | 0.12 |  0.02 |   0.50 |        0.24 |        0.06 |         0.01 |
| danger  | 0.00 |  0.42 |  -0.64 |       -0.50 |        0.00 |        -0.27 |
| total   |    - |     - |      - |           - |        0.06 |        -0.26 |"""


def test_feature_matching_table_rows_totals_and_markdown():
    rows = feature_matching_table(["goal", "danger"], t64([0.12, 0.004]), np.array([0.02, 0.42]),
                                  [0.5, -0.64], [0.24, -0.5])
    assert [list(r) for r in rows] == [list(FEATURE_TABLE_COLUMNS)] * 3
    assert rows[0] == pytest.approx({"feature": "goal", "mu_E": 0.12, "mu_pi": 0.02,
                                     "w_true": 0.5, "w_recovered": 0.24,
                                     "w_true*mu_E": 0.06, "w_true*mu_pi": 0.01})
    assert rows[1]["w_true*mu_E"] == pytest.approx(-0.64 * 0.004)
    assert rows[1]["w_true*mu_pi"] == pytest.approx(-0.64 * 0.42)
    total = rows[2]
    assert total["feature"] == "total"
    assert total["w_true*mu_E"] == pytest.approx(0.5 * 0.12 - 0.64 * 0.004)   # Eq. 12, left
    assert total["w_true*mu_pi"] == pytest.approx(0.5 * 0.02 - 0.64 * 0.42)   # Eq. 12, right
    assert total["mu_E"] is None and total["w_recovered"] is None
    assert format_markdown(rows) == FEATURE_TABLE_MD


def test_feature_matching_table_errors():
    with pytest.raises(ValueError, match="learner_mu has 3 entries"):
        feature_matching_table(["a", "b"], [1, 2], [1, 2, 3], [1, 2], [1, 2])
    with pytest.raises(ValueError, match="unique"):
        feature_matching_table(["a", "a"], [1, 2], [1, 2], [1, 2], [1, 2])
    with pytest.raises(ValueError, match=r"\[k\]"):
        feature_matching_table(["a"], [[1.0]], [1.0], [1.0], [1.0])


def test_format_markdown_columns_types_and_escaping():
    rows = [{"name": "a|b", "n": 3, "x": torch.tensor(-0.004), "flag": True},
            {"name": "c", "x": np.float64(12.3456), "n": 10}]
    # "-0.00" is written "0.00"; bools are text (left), numbers right-aligned; a missing key
    # is "-"; "|" is escaped; columns= picks the order
    expected = """\
| name | x     | n   | flag |
| ---- | ----: | --: | ---- |
| a\\|b |  0.00 |   3 | True |
| c    | 12.35 |  10 | -    |"""
    assert format_markdown(rows, columns=["name", "x", "n", "flag"]) == expected
    assert format_markdown([{"v": 1 / 3}], floatfmt=".3g") == "| v     |\n| ----: |\n| 0.333 |"
    assert format_markdown([{"v": None}], missing="n/a") == "| v   |\n| --: |\n| n/a |"


def test_format_markdown_errors():
    with pytest.raises(ValueError, match="no columns"):
        format_markdown([])
    with pytest.raises(ValueError, match="mapping"):
        format_markdown([[1, 2]])
    with pytest.raises(ValueError, match="floatfmt"):
        format_markdown([{"a": 1.0}], floatfmt="q")


def test_format_mean_std():
    assert format_mean_std([0.8, 1.0]) == "0.90 ± 0.14"            # sample std sqrt(0.02)
    assert format_mean_std(np.array([0.8, 1.0]), ddof=0) == "0.90 ± 0.10"
    assert format_mean_std(torch.tensor([0.91, 0.91, 0.91]), ".3f") == "0.910 ± 0.000"
    assert format_mean_std([0.5]) == "0.50 ± nan"
    with pytest.raises(ValueError, match="non-empty"):
        format_mean_std([])
    with pytest.raises(ValueError, match="ddof"):
        format_mean_std([1.0, 2.0], ddof=-1)


# ================================================================ rollout metrics (Table 2)


def corridor(perturb_sets=None, initial=(1.0, 0.0, 0.0, 0.0, 0.0)) -> TabularSAMDP:
    """5 states in a row, actions 0 = left, 1 = right (walls stay put), goal 4 absorbing."""
    P = torch.zeros(5, 2, 5, dtype=F64)
    for s in range(5):
        P[s, 0, max(s - 1, 0)] = 1.0
        P[s, 1, min(s + 1, 4)] = 1.0
    P[4, :, :] = 0.0
    P[4, :, 4] = 1.0
    return TabularSAMDP.from_dense(P, t64(initial), 0.9, perturb_sets)


CORRIDOR_R = t64([-1.0, -2.0, -3.0, -4.0, 20.0])
RIGHT = torch.tensor([[0.0, 1.0]] * 5, dtype=F64)


@pytest.mark.parametrize("horizon, rate, steps, reward, visits", [
    (100, 100.0, 4.0, 10.0, [1, 1, 1, 1, 1]),
    (4, 100.0, 4.0, 10.0, [1, 1, 1, 1, 1]),      # arrives exactly at the last step
    (3, 0.0, math.nan, -10.0, [1, 1, 1, 1, 0]),
    (0, 0.0, math.nan, -1.0, [1, 0, 0, 0, 0]),
])
def test_corridor_deterministic(horizon, rate, steps, reward, visits):
    m = policy_metrics(corridor(), RIGHT, CORRIDOR_R, 4, horizon=horizon)
    assert m.goal_rate == rate
    assert (math.isnan(steps) and math.isnan(m.average_steps_to_goal)) \
        or m.average_steps_to_goal == steps
    assert m.expected_total_reward == pytest.approx(reward)
    assert m.state_visits.tolist() == visits
    assert m.hitting_time.shape == (horizon + 1,)
    assert m.policy_stability is None and m.visit_cosine is None
    assert m.horizon == horizon and m.goal_state == 4


def test_corridor_adversary_loop_stability_and_cosine():
    # the adversary shows true state 2 as the goal 4; the policy walks left on seeing 4
    samdp = corridor(perturb_sets=[[0], [1], [2, 4], [3], [4]])
    nu = PerturbationKernel.deterministic(torch.tensor([0, 1, 4, 3, 4]))
    policy = RIGHT.clone()
    policy[4] = t64([1.0, 0.0])
    m = policy_metrics(samdp, policy, CORRIDOR_R, 4, adversary_kernel=nu, horizon=6,
                       reference_policy=RIGHT)
    # s = 0, 1, 2, 1, 2, 1, 2: never reaches the goal
    assert m.state_visits.tolist() == [1, 3, 3, 0, 0]
    assert m.goal_rate == 0.0 and math.isnan(m.average_steps_to_goal)
    assert m.expected_total_reward == pytest.approx(-1 - 3 * 2 - 3 * 3)
    # the reference (always right, also attacked) visits 0..4 once; it acts in 0..3 and the
    # two effective policies differ only in state 2 (TV 1): stability 1/4
    assert m.policy_stability == pytest.approx(0.25)
    assert m.visit_cosine == pytest.approx(7 / math.sqrt(95))
    # the dense form of the kernel gives the same numbers
    m2 = policy_metrics(samdp, policy, CORRIDOR_R, 4, adversary_kernel=nu.dense(), horizon=6,
                        reference_policy=RIGHT)
    assert m2.state_visits.tolist() == m.state_visits.tolist()
    # a reference acting without the adversary: it takes "right" in state 2 as well, same TV
    m3 = policy_metrics(samdp, policy, CORRIDOR_R, 4, adversary_kernel=nu, horizon=6,
                        reference_policy=RIGHT, reference_kernel=PerturbationKernel.identity(5))
    assert m3.policy_stability == pytest.approx(0.25)


def test_corridor_geometric_start_hand_worked():
    # in state 0 the agent goes right with prob 1/2 (else bumps the wall); then always right.
    # G ~ Geometric(1/2) on {1, 2, ...} is the time it leaves 0, tau = G + 3.
    policy = RIGHT.clone()
    policy[0] = t64([0.5, 0.5])
    m = policy_metrics(corridor(), policy, CORRIDOR_R, 4, horizon=5)
    assert m.goal_rate == pytest.approx(75.0)                      # Pr(G <= 2)
    assert m.average_steps_to_goal == pytest.approx((0.5 * 4 + 0.25 * 5) / 0.75)
    expected_visits = [1 + 0.5 + 0.25 + 0.125 + 0.0625 + 0.03125,  # E[min(G, 6)]
                       31 / 32, 15 / 16, 7 / 8, 3 / 4]             # state j: Pr(G <= 6 - j)
    assert m.state_visits.tolist() == pytest.approx(expected_visits)
    assert m.expected_total_reward == pytest.approx(4.78125)
    assert m.hitting_time.tolist() == pytest.approx([0, 0, 0, 0, 0.5, 0.25])
    # stability vs "always right": TV 1/2 in state 0 only, weighted by the reference's visits
    # of states 0..3 (one each): 1/8
    m = policy_metrics(corridor(), policy, CORRIDOR_R, 4, horizon=5, reference_policy=RIGHT)
    assert m.policy_stability == pytest.approx(0.5 / 4)


def test_terminal_trap_ends_episode():
    # 0 -> (a0) terminal trap 1, (a1) goal 2
    P = torch.zeros(3, 2, 3, dtype=F64)
    P[0, 0, 1] = P[0, 1, 2] = 1.0
    P[1, :, 1] = 1.0
    P[2, :, 2] = 1.0
    samdp = TabularSAMDP.from_dense(P, t64([1.0, 0.0, 0.0]), 0.9,
                                    terminal=[False, True, False])
    policy = t64([[0.3, 0.7], [0.5, 0.5], [0.5, 0.5]])
    ref = t64([[0.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    R = t64([1.0, -5.0, 3.0])
    m = policy_metrics(samdp, policy, R, 2, reference_policy=ref)
    assert m.goal_rate == pytest.approx(70.0)
    assert m.average_steps_to_goal == pytest.approx(1.0)
    assert m.state_visits.tolist() == pytest.approx([1.0, 0.3, 0.7])
    assert m.expected_total_reward == pytest.approx(1.0 - 0.3 * 5 + 0.7 * 3)
    assert m.policy_stability == pytest.approx(0.3)   # only state 0 is a decision state
    assert m.visit_cosine == pytest.approx(1.7 / (math.sqrt(1.58) * math.sqrt(2)))


def monte_carlo(samdp, policy, kernel, reward, goal, horizon, n, rng):
    """Simulate n episodes with the documented semantics, plain numpy."""
    P = samdp.dense_transitions().numpy()
    K = kernel.dense().numpy()
    pi, R, p0 = policy.numpy(), reward.numpy(), samdp.initial.numpy()
    term = samdp.terminal.numpy()
    S = P.shape[0]

    def draw(probs):  # one categorical draw per row of probs [n, X]
        u = rng.random(probs.shape[0])[:, None]
        return np.minimum((probs.cumsum(1) < u).sum(1), probs.shape[1] - 1)

    s = rng.choice(S, size=n, p=p0)
    alive = np.ones(n, dtype=bool)
    visits = np.zeros((n, S))
    total = np.zeros(n)
    hit_time = np.full(n, -1)
    for t in range(horizon + 1):
        i = np.nonzero(alive)[0]
        visits[i, s[i]] += 1
        total[i] += R[s[i]]
        at_goal = alive & (s == goal)
        hit_time[at_goal] = t
        alive &= ~(at_goal | term[s])
        if t == horizon or not alive.any():
            break
        o = draw(K[s])
        a = draw(pi[o])
        s = np.where(alive, draw(P[s, a]), s)
    return visits, total, hit_time


def stochastic_policy(rng, S, bias):
    logits = rng.normal(size=(S, 4)) + np.log(np.array(bias))
    p = np.exp(logits)
    return torch.from_numpy(p / p.sum(1, keepdims=True))


@pytest.mark.parametrize("overrides, horizon, bias", [
    ({}, 100, (1.0, 1.0, 1.0, 1.0)),                            # paper grid, absorbing goal
    ({"slip": 0.2, "terminal_goal": True}, 12, (0.5, 2.0, 0.5, 2.0)),
])
def test_rollout_metrics_match_monte_carlo_on_paper_grid(overrides, horizon, bias):
    grid = paper_grid(**overrides)
    samdp = grid.build()
    goal = grid.goal_state
    assert goal == 24
    rng = np.random.default_rng(1)
    policy = stochastic_policy(rng, samdp.num_states, bias)
    kernel = RandomAdversary().attack(samdp)
    phi = feature_table(PaperGridFeatures(grid), grid)
    reward = phi @ t64([1.0, 0.3, 0.3, -1.0, -0.2])
    m = policy_metrics(samdp, policy, reward, goal, adversary_kernel=kernel, horizon=horizon)
    # the documented identities
    assert m.expected_total_reward == pytest.approx(float(m.state_visits @ reward))
    assert float(m.hitting_time.sum()) * 100 == pytest.approx(m.goal_rate)

    n = 20_000
    visits, total, hit_time = monte_carlo(samdp, policy, kernel, reward, goal, horizon, n, rng)
    hit = hit_time >= 0
    p = m.goal_rate / 100
    assert 0.05 < p < 0.95                       # a non-trivial test of the truncation
    assert abs(hit.mean() - p) <= 5 * math.sqrt(p * (1 - p) / n)
    assert abs(total.mean() - m.expected_total_reward) <= 5 * total.std() / math.sqrt(n)
    steps = hit_time[hit]
    assert abs(steps.mean() - m.average_steps_to_goal) <= 5 * steps.std() / math.sqrt(hit.sum())
    se = visits.std(0) / math.sqrt(n)
    assert np.all(np.abs(visits.mean(0) - m.state_visits.numpy()) <= 5 * se + 1e-12)


def test_reference_itself_gives_stability_zero_cosine_one():
    grid = paper_grid()
    samdp = grid.build()
    rng = np.random.default_rng(2)
    policy = stochastic_policy(rng, samdp.num_states, (1.0, 2.0, 1.0, 2.0))
    kernel = RandomAdversary().attack(samdp)
    reward = torch.zeros(samdp.num_states, dtype=F64)
    m = policy_metrics(samdp, policy, reward, 24, adversary_kernel=kernel,
                       reference_policy=policy)
    assert m.policy_stability == pytest.approx(0.0, abs=1e-15)
    assert m.visit_cosine == pytest.approx(1.0)
    other = policy_metrics(samdp, policy, reward, 24, adversary_kernel=kernel,
                           reference_policy=policy, reference_kernel=None)
    assert other.policy_stability == pytest.approx(0.0, abs=1e-15)
    # acting under the attack vs a clean reference: a strictly positive distance
    clean_ref = policy_metrics(samdp, policy, reward, 24, adversary_kernel=kernel,
                               reference_policy=policy,
                               reference_kernel=PerturbationKernel.identity(25))
    assert 0 < clean_ref.policy_stability < 1 and 0 < clean_ref.visit_cosine < 1


@pytest.mark.parametrize("kwargs, match", [
    (dict(goal_state=25), "outside"),
    (dict(goal_state=True), "int"),
    (dict(horizon=-1), "horizon"),
    (dict(horizon=2.0), "horizon"),
    (dict(policy=torch.ones(25, 3) / 3), r"\[S, A\]"),
    (dict(policy=torch.ones(25, 4)), "probability"),
    (dict(true_reward=torch.zeros(24)), r"\[S\]"),
    (dict(reference_kernel=PerturbationKernel.identity(25)), "without a reference_policy"),
    (dict(reference_policy=torch.ones(25, 2)), "reference_policy"),
])
def test_policy_metrics_errors(kwargs, match):
    samdp = paper_grid().build()
    args = dict(policy=torch.ones(25, 4) / 4, true_reward=torch.zeros(25), goal_state=24)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        policy_metrics(samdp, args.pop("policy"), args.pop("true_reward"),
                       args.pop("goal_state"), **args)


def test_kernel_outside_perturbation_sets_is_refused():
    samdp = paper_grid().build()
    far = torch.arange(25)
    far[0] = 24                                   # (0, 0) shown as (4, 4): not in B(s)
    with pytest.raises(ValueError, match="outside B"):
        policy_metrics(samdp, torch.ones(25, 4) / 4, torch.zeros(25), 24,
                       adversary_kernel=PerturbationKernel.deterministic(far))


def _metrics(rate, reward, steps, stability, cosine):
    return PolicyMetrics(goal_rate=rate, expected_total_reward=reward,
                         average_steps_to_goal=steps, state_visits=torch.zeros(2),
                         hitting_time=torch.zeros(1), horizon=100, goal_state=1,
                         policy_stability=stability, visit_cosine=cosine)


TABLE2_MD = """\
| Metric                            | Expert | Observer (original) | Observer (re-optimized) |
| --------------------------------- | -----: | ------------------: | ----------------------: |
| Frequency of Reaching the Goal    | 100.00 |               66.00 |                  100.00 |
| Expected Total Reward             |   1.41 |               -0.71 |                    1.42 |
| Policy Stability                  |      - |                0.60 |                    0.36 |
| Average Steps to Goal             |   7.12 |                7.12 |                    7.09 |
| Cosine Similarity of State Visits |      - |                0.33 |                    0.50 |"""


def test_table2_shape_and_markdown():
    rows = table2(_metrics(100.0, 1.41, 7.12, None, None),
                  _metrics(66.0, -0.71, 7.12, 0.60, 0.33),
                  _metrics(100.0, 1.42, 7.09, 0.36, 0.50))
    assert [r["Metric"] for r in rows] == [
        "Frequency of Reaching the Goal", "Expected Total Reward", "Policy Stability",
        "Average Steps to Goal", "Cosine Similarity of State Visits"]
    assert all(list(r) == list(TABLE2_COLUMNS) for r in rows)
    assert rows[2]["Observer (original)"] == 0.60 and rows[2]["Expert"] is None
    assert format_markdown(rows) == TABLE2_MD
    with pytest.raises(ValueError, match="PolicyMetrics"):
        table2(rows, rows, rows)


def test_policy_metrics_as_dict():
    m = policy_metrics(corridor(), RIGHT, CORRIDOR_R, 4)
    d = m.as_dict()
    assert d["goal_rate"] == 100.0 and d["state_visits"] == [1, 1, 1, 1, 1]
    assert d["policy_stability"] is None


# ================================================================ theory (Section 4.4)


def test_contraction_bound_hand_values_and_limits():
    assert contraction_bound(3, 0.5, 8.0) == pytest.approx(0.6)        # 3 / sqrt(9 + 16)
    assert contraction_bound(5, 0.9, 0.0) == 1.0
    assert contraction_bound(5, 0.9, 1e-9) == pytest.approx(1.0)
    assert contraction_bound(5, 0.9, t64(30.0)) == pytest.approx(5 / math.sqrt(25 + 9))
    values = [contraction_bound(5, 0.9, d) for d in (0.0, 1.0, 10.0, 100.0, 1e6)]
    assert all(a > b for a, b in itertools.pairwise(values))
    assert values[-1] < 1e-4                                            # d -> inf: -> 0
    assert contraction_bound_eps0(3, 0.5, 4.0) == pytest.approx(0.6)   # d = 2 eps0
    assert contraction_bound_eps0(3, 0.5, 0.0) == 1.0


@pytest.mark.parametrize("args, match", [
    ((0, 0.9, 1.0), "k"), ((3, 1.0, 1.0), "gamma"), ((3, -0.1, 1.0), "gamma"),
    ((3, 0.9, -1.0), "distance"), ((3, 0.9, float("nan")), "nan"), ((3, 0.9, "x"), "number"),
])
def test_contraction_bound_errors(args, match):
    with pytest.raises(ValueError, match=match):
        contraction_bound(*args)


def test_projection_ratio_hand_worked_2d():
    mu_i, mu_next = t64([0.0, 0.0]), t64([2.0, 0.0])
    # theta = 1/2: projection (1, 0), ratio |(0, 1)| / |(1, 1)| = 1/sqrt(2)
    assert project_on_line([1.0, 1.0], mu_i, mu_next).tolist() == pytest.approx([1.0, 0.0])
    assert projection_ratio([1.0, 1.0], mu_i, mu_next) == pytest.approx(1 / math.sqrt(2))
    # theta = 3/2 is not clipped: projection (3, 0), ratio 1 / sqrt(10)
    assert project_on_line([3.0, 1.0], mu_i, mu_next).tolist() == pytest.approx([3.0, 0.0])
    assert projection_ratio([3.0, 1.0], mu_i, mu_next) == pytest.approx(1 / math.sqrt(10))
    # off-origin line: mu_i = (1, 1), mu_next = (1, 3), mu_E = (2, 2): proj (1, 2)
    assert projection_ratio([2.0, 2.0], [1.0, 1.0], [1.0, 3.0]) == pytest.approx(
        1 / math.sqrt(2))
    # no step: ratio 1; already matched: nan
    assert projection_ratio([1.0, 1.0], mu_i, mu_i) == 1.0
    assert math.isnan(projection_ratio(mu_i, mu_i, mu_next))
    with pytest.raises(ValueError, match=r"\[k\]"):
        projection_ratio([1.0, 1.0], [0.0, 0.0, 0.0], mu_next)


def test_projection_ratio_is_at_most_one():
    g = torch.Generator().manual_seed(0)
    for _ in range(50):
        e, a, b = (torch.rand(5, generator=g, dtype=F64) for _ in range(3))
        r = projection_ratio(e, a, b)
        assert 0.0 <= r <= 1.0 + 1e-12
        # Pythagoras (Eq. 32): |e - proj|^2 = |e - a|^2 - ((e - a).(b - a))^2 / |b - a|^2
        lhs = float((e - project_on_line(e, a, b)).norm() ** 2)
        rhs = float((e - a) @ (e - a) - ((e - a) @ (b - a)) ** 2 / ((b - a) @ (b - a)))
        assert lhs == pytest.approx(rhs, abs=1e-12)


def test_lemma1_bound_and_gap_hand_values():
    assert lemma1_bound(2.0, 1.0, 0.9) == pytest.approx(20.0)
    assert lemma1_bound(1.5, 0.0, 0.5) == 0.0
    assert believed_gap([1.0, 2.0], t64([4.0, 6.0])) == pytest.approx(5.0)
    with pytest.raises(ValueError, match="lipschitz"):
        lemma1_bound(-1.0, 1.0, 0.9)
    with pytest.raises(ValueError, match=r"\[k\]"):
        believed_gap([1.0, 2.0], [1.0])


def test_perturbation_radius():
    grid = paper_grid()
    samdp = grid.build()
    coords = grid.coords()
    assert perturbation_radius(samdp, RandomAdversary().attack(samdp), coords) == 1.0
    assert perturbation_radius(samdp, None, coords) == 0.0
    assert perturbation_radius(samdp, GoalDistanceAdversary.from_grid(grid).attack(samdp),
                               coords) == 1.0
    grid2 = paper_grid(perturb_radius=2)
    samdp2 = grid2.build()
    assert perturbation_radius(samdp2, RandomAdversary().attack(samdp2), coords) == 2.0
    # a diagonal shift in a hand-made problem: sqrt(2); zero-weight entries do not count
    P = torch.zeros(3, 1, 3, dtype=F64)
    P[:, 0, 0] = 1.0
    m = TabularSAMDP.from_dense(P, t64([1.0, 0.0, 0.0]), 0.9, [[0, 1, 2], [1], [2]])
    pts = t64([[0.0, 0.0], [1.0, 1.0], [5.0, 5.0]])
    nu = PerturbationKernel(torch.tensor([[1, 2], [1, 1], [2, 2]]),
                            t64([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]))
    assert perturbation_radius(m, nu, pts) == pytest.approx(math.sqrt(2))
    with pytest.raises(ValueError, match="coords"):
        perturbation_radius(m, nu, pts[:2])


def test_lemma1_holds_on_paper_grid():
    grid = paper_grid()
    samdp = grid.build()
    fm = PaperGridFeatures(grid)
    phi = feature_table(fm, grid)
    L = fm.lipschitz_bound()
    coords = grid.coords()
    rng = np.random.default_rng(3)
    for adversary in (RandomAdversary(), GoalDistanceAdversary.from_grid(grid)):
        kernel = adversary.attack(samdp)
        delta = perturbation_radius(samdp, kernel, coords)
        assert delta == 1.0
        # Eq. 23 per state: ||phi(s) - phi(o)|| <= L ||s - o|| <= L delta on nu's support
        dense = kernel.dense()
        for s, o in dense.nonzero().tolist():
            assert float((phi[s] - phi[o]).norm()) <= L * float((coords[s] - coords[o]).norm()) \
                + 1e-12
        eps0 = lemma1_bound(L, delta, samdp.gamma)
        for _ in range(5):
            policy = stochastic_policy(rng, samdp.num_states, (1.0, 2.0, 1.0, 2.0))
            fe = feature_expectations(samdp, policy, phi, kernel)
            gap = believed_gap(fe.actual, fe.believed)
            # independent: ||sum_s d(s) (phi(s) - sum_o nu(o|s) phi(o))||
            assert gap == pytest.approx(float((fe.occupancy @ (phi - dense @ phi)).norm()))
            assert 0 < gap <= eps0


def test_iteration_bound_hand_values_and_edge_cases():
    b = iteration_bound(5, 0.9, 1.0, 0.1)
    # Eq. 47: 2 * 25 / (0.01 * 4 * 0.01) * log(5 / (0.1 * 0.8)) = 125000 * log(62.5)
    assert b.explicit == pytest.approx(125000 * 4.135166556742356)
    # Eq. 48, constant 1: 25 / (0.01 * 0.64) * log(1 / 0.8) = 3906.25 * 0.2231435513142097
    assert b.big_o == pytest.approx(3906.25 * 0.2231435513142097)
    # Eq. 46 without the small-eps0 approximation, and Eq. 47 as its first-order form
    c = 5 / math.sqrt(25 + 0.01 * 4 * 0.01)
    assert b.eq46 == pytest.approx(math.log(0.08 / 5) / math.log(c))
    small = iteration_bound(5, 0.9, 1.0, 1e-3)
    assert small.eq46 == pytest.approx(small.explicit, rel=1e-6)
    assert b.note == ""
    unreachable = iteration_bound(5, 0.9, 0.2, 0.1)     # eps == 2 eps0
    assert math.isinf(unreachable.explicit) and math.isinf(unreachable.big_o)
    assert "eps > 2 eps0" in unreachable.note
    clean = iteration_bound(5, 0.9, 0.5, 0.0)
    assert math.isinf(clean.explicit) and "Abbeel-Ng" in clean.note
    assert clean.big_o == pytest.approx(25 / (0.01 * 0.25) * math.log(2.0))
    with pytest.raises(ValueError, match="eps"):
        iteration_bound(5, 0.9, 0.0, 0.0)
    with pytest.raises(ValueError, match="eps0"):
        iteration_bound(5, 0.9, 1.0, -0.1)


def test_diagnostics_row():
    row = diagnostics_row(3, 0.5, [1.0, 1.0, 0.0], [0.0, 0.0, 0.0], [2.0, 0.0, 0.0],
                          lipschitz=2.0, delta=1.0, actual_mu=[1.0, 0.0, 0.0],
                          believed_mu=[0.0, 0.0, 0.0])
    assert row["distance"] == pytest.approx(math.sqrt(2))
    assert row["distance_next"] == pytest.approx(math.sqrt(2))
    assert row["projection_ratio"] == pytest.approx(1 / math.sqrt(2))
    assert row["contraction_bound"] == pytest.approx(3 / math.sqrt(9 + 0.25 * 2))
    assert row["contraction_holds"] is True
    assert row["eps0"] == pytest.approx(4.0)
    assert row["contraction_bound_eps0"] == pytest.approx(3 / math.sqrt(9 + 0.25 * 64))
    assert row["believed_gap"] == pytest.approx(1.0)
    assert row["lemma1_holds"] is True


def test_vacuity_of_bounds_hand_worked():
    from neural_samm.eval.theory import (
        VACUOUS_RATIO,
        is_vacuous,
        largest_feature_gap,
        lemma1_bound,
        vacuity_ratio,
    )

    # a 3-state chain, gamma 0.5; phi rows 5 apart in a line: (0, 0), (3, 4), (6, 8)
    P = torch.eye(3, dtype=torch.float64).unsqueeze(1)                  # [S, A=1, S]: stay
    m = TabularSAMDP.from_dense(P, torch.tensor([1.0, 0.0, 0.0]), 0.5, [[0, 1], [1, 2], [2]])
    phi = [[0.0, 0.0], [3.0, 4.0], [6.0, 8.0]]
    assert largest_feature_gap(m, phi) == pytest.approx(10.0 / 0.5)     # states 0 and 2
    # the adversary may show the next state: ||phi(s) - phi(o)|| <= 5 on its pairs
    shift = torch.tensor([[0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.0, 0.0, 1.0]],
                         dtype=torch.float64)
    assert largest_feature_gap(m, phi, shift) == pytest.approx(5.0 / 0.5)
    assert largest_feature_gap(m, phi, torch.eye(3, dtype=torch.float64)) == 0.0
    # Lemma 1 with L = 2, delta = 3: eps0 = 12 > 10, worse than trivial: vacuous
    eps0 = lemma1_bound(2.0, 3.0, 0.5)
    assert vacuity_ratio(eps0, largest_feature_gap(m, phi, shift)) == pytest.approx(1.2)
    assert is_vacuous(eps0, 10.0) and not is_vacuous(eps0, 20.0)       # 12 / 20 = 0.6
    # Theorem 3's factor against its trivial 1: 0.6 at d = 8, 3 / sqrt(9.09) at d = 0.6
    assert not is_vacuous(contraction_bound(3, 0.5, 8.0), 1.0)
    assert is_vacuous(contraction_bound(3, 0.5, 0.6), 1.0)
    assert VACUOUS_RATIO == 0.95 and is_vacuous(0.95, 1.0) and not is_vacuous(0.9499, 1.0)
    assert vacuity_ratio(0.0, 0.0) == 1.0 and math.isinf(vacuity_ratio(1.0, 0.0))
    with pytest.raises(ValueError, match="features must be"):
        largest_feature_gap(m, [[0.0], [1.0]])
