"""Tests of neural_samm.data: sampling demonstrations, empirical expectations, files.

Numbers are checked against independent computations: the exact operators of
neural_samm.samdp (Eq. 10-11) within a few standard errors, a finite-horizon propagation of
the state distribution written here in numpy, a hand-worked deterministic episode, and
chi-square tests of the sampled frequencies.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest
import torch
from scipy import stats

from neural_samm.adversaries import RandomAdversary
from neural_samm.data import (
    DEMONSTRATION_FIELDS,
    Demonstrations,
    discounted_feature_sums,
    discounted_return,
    empirical_feature_expectations,
    load_demonstrations,
    sample_demonstrations,
    save_demonstrations,
)
from neural_samm.samdp import (
    PerturbationKernel,
    TabularSAMDP,
    feature_expectations,
    paper_grid,
    policy_evaluation,
)

# ---------------------------------------------------------------- helpers


def _stochastic_policy(S: int, A: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.softmax(torch.randn(S, A, generator=gen, dtype=torch.float64), dim=1)


def _features(S: int, k: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.rand(S, k, generator=gen, dtype=torch.float64)


def _grid_setup(terminal_goal: bool = False):
    samdp = paper_grid(terminal_goal=terminal_goal).build()
    kernel = RandomAdversary().attack(samdp)
    policy = _stochastic_policy(samdp.num_states, samdp.num_actions, seed=1)
    phi = _features(samdp.num_states, 4, seed=2)
    return samdp, kernel, policy, phi


def _within_se(per_episode: torch.Tensor, exact: torch.Tensor, n_se: float = 4.0,
               atol: float = 1e-9) -> None:
    """Assert mean(per_episode [N, ...]) is within n_se standard errors of exact."""
    mean = per_episode.mean(0)
    se = per_episode.std(0) / per_episode.shape[0] ** 0.5
    err = (mean - exact).abs()
    assert bool((err <= n_se * se + atol).all()), (mean, exact, se)


def _small_problem(seed: int = 0):
    """A 4-state, 2-action SA-MDP with stochastic transitions and a stochastic kernel."""
    rng = np.random.default_rng(seed)
    S, A = 4, 2
    P = rng.random((S, A, S)) + 0.05
    P[0, 1, 3] = 0.0  # a zero-probability successor
    P /= P.sum(-1, keepdims=True)
    B = [[0, 1], [1, 2, 0], [2], [3, 0, 2]]
    samdp = TabularSAMDP.from_dense(P, [0.5, 0.2, 0.0, 0.3], 0.9, B)
    K = np.zeros((S, S))
    for s, b in enumerate(B):
        w = rng.random(len(b)) + 0.2
        K[s, b] = w / w.sum()
    policy = torch.tensor([[0.7, 0.3], [0.2, 0.8], [0.5, 0.5], [0.9, 0.1]],
                          dtype=torch.float64)
    return samdp, torch.tensor(K), policy, P


def _chi_square(counts: np.ndarray, probs: np.ndarray) -> tuple[float, int]:
    """Pooled chi-square statistic of rows of counts [R, C] against probs [R, C]."""
    stat, df = 0.0, 0
    for c, p in zip(counts, probs, strict=True):
        n = c.sum()
        if n == 0:
            continue
        assert c[p == 0].sum() == 0, "a zero-probability outcome was sampled"
        e = n * p[p > 0]
        stat += float(((c[p > 0] - e) ** 2 / e).sum())
        df += int((p > 0).sum()) - 1
    return stat, df


def _demo(**overrides) -> dict:
    base = dict(state=torch.tensor([[0, 1, 2], [3, 0, 0]]),
                observed=torch.tensor([[1, 1, 2], [3, 0, 0]]),
                action=torch.tensor([[1, 0, 1], [0, 0, 0]]),
                reward=torch.zeros(2, 3, dtype=torch.float64),
                done=torch.tensor([[False, False, False], [True, False, False]]),
                valid=torch.tensor([[True, True, True], [True, False, False]]),
                gamma=0.9)
    base.update(overrides)
    return base


# ---------------------------------------------------------------- convergence to Eq. 10-11


@pytest.mark.parametrize("terminal_goal", [False, True])
def test_empirical_expectations_match_exact_within_standard_errors(terminal_goal):
    samdp, kernel, policy, phi = _grid_setup(terminal_goal)
    exact = feature_expectations(samdp, policy, phi, kernel)
    demos = sample_demonstrations(samdp, policy, kernel, episodes=4000, max_steps=250, seed=3)
    assert 0.9**250 < 1e-11  # truncation is negligible
    actual_sums, believed_sums = discounted_feature_sums(demos, phi)
    _within_se(actual_sums, exact.actual)
    _within_se(believed_sums, exact.believed)
    mu, mu_tilde = empirical_feature_expectations(demos, phi)
    assert mu.dtype == mu_tilde.dtype == torch.float64 and mu.shape == (4,)
    torch.testing.assert_close(mu, actual_sums.mean(0))
    torch.testing.assert_close(mu_tilde, believed_sums.mean(0))
    # actual and believed differ under the uniform adversary, so both checks have teeth
    assert float((exact.actual - exact.believed).abs().max()) > 0.05
    if terminal_goal:
        goal = samdp.terminal.nonzero()[0, 0]
        last = demos.lengths - 1
        rows = torch.arange(demos.num_episodes)
        ended = demos.done.any(1)
        assert bool(ended.any())
        assert bool((demos.state[rows[ended], last[ended]] == goal).all())
        assert bool((demos.done.sum(1) <= 1).all())
    else:
        assert not bool(demos.done.any())
        assert bool((demos.lengths == 250).all())


@pytest.mark.parametrize("reward_on", ["true_state", "believed"])
def test_discounted_return_matches_policy_evaluation(reward_on):
    samdp, kernel, policy, phi = _grid_setup()
    reward = phi @ torch.tensor([0.5, -1.0, 0.25, 2.0], dtype=torch.float64)
    exact = policy_evaluation(samdp, policy, reward, kernel, reward_on=reward_on).value
    demos = sample_demonstrations(samdp, policy, kernel, episodes=4000, max_steps=250, seed=4,
                                  reward=reward, reward_on=reward_on)
    returns = discounted_return(demos)
    assert returns.shape == (4000,) and returns.dtype == torch.float64
    _within_se(returns, torch.tensor(exact, dtype=torch.float64))
    # the recorded per-step reward is R(s_t) or R(o_t), exactly
    source = demos.state if reward_on == "true_state" else demos.observed
    expected = torch.where(demos.valid, reward[source], 0.0)
    torch.testing.assert_close(demos.reward, expected, rtol=0, atol=0)


def test_error_shrinks_with_more_episodes():
    samdp, kernel, policy, phi = _grid_setup()
    exact = feature_expectations(samdp, policy, phi, kernel)
    errors = {100: [], 4000: []}
    for seed in range(4):
        for n in errors:
            demos = sample_demonstrations(samdp, policy, kernel, episodes=n, max_steps=200,
                                          seed=100 * seed + n)
            mu, mu_tilde = empirical_feature_expectations(demos, phi)
            errors[n].append(float((mu - exact.actual).norm() + (mu_tilde - exact.believed)
                                   .norm()))
    assert np.mean(errors[4000]) < 0.5 * np.mean(errors[100])


def test_truncation_bias_equals_exact_finite_horizon_value():
    samdp, kernel, policy, phi = _grid_setup(terminal_goal=True)
    T = 3
    # exact 3-step expectations: propagate the state distribution by hand (numpy)
    P = samdp.dense_transitions().numpy()
    K = kernel.dense().numpy()
    pi_eff = K @ policy.numpy()  # (pi o nu)(a | s)
    P_pi = np.einsum("sa,sat->st", pi_eff, P)
    live = ~samdp.terminal.numpy()
    f = phi.numpy()
    d = samdp.initial.numpy().copy()
    actual, believed = np.zeros(4), np.zeros(4)
    for t in range(T):
        actual += 0.9**t * d @ f
        believed += 0.9**t * d @ (K @ f)
        d = (d * live) @ P_pi
    infinite = feature_expectations(samdp, policy, phi, kernel)
    assert float(np.abs(infinite.actual.numpy() - actual).max()) > 0.5  # truncation matters

    demos = sample_demonstrations(samdp, policy, kernel, episodes=20000, max_steps=T, seed=5)
    assert demos.horizon == T and bool((demos.lengths <= T).all())
    actual_sums, believed_sums = discounted_feature_sums(demos, phi)
    _within_se(actual_sums, torch.from_numpy(actual))
    _within_se(believed_sums, torch.from_numpy(believed))


# ---------------------------------------------------------------- hand-worked example


def _chain():
    """States 0-1-2-3 in a chain (3 terminal), 4 a self-loop; action 0 right, 1 stay."""
    S = 5
    P = torch.zeros(S, 2, S, dtype=torch.float64)
    for s in range(4):
        P[s, 0, min(s + 1, 3)] = 1.0
        P[s, 1, s] = 1.0
    P[4, :, 4] = 1.0
    B = [[0, 1], [1], [2, 3], [3], [4]]
    terminal = torch.tensor([False, False, False, True, False])
    return S, P, B, terminal


def test_hand_worked_deterministic_episodes():
    S, P, B, terminal = _chain()
    samdp = TabularSAMDP.from_dense(P, [1 / 3, 0, 1 / 3, 0, 1 / 3], 0.9, B, terminal=terminal)
    kernel = PerturbationKernel.deterministic(torch.tensor([1, 1, 3, 3, 4]))
    # pi(o): o=0 stay, o=1 right, o=2 stay, o=3 right, o=4 stay
    policy = torch.tensor([[0.0, 1.0], [1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    reward = torch.tensor([0.0, 1.0, 2.0, 10.0, -1.0])
    demos = sample_demonstrations(samdp, policy, kernel, episodes=30, max_steps=5, seed=0,
                                  reward=reward, reward_on="believed")
    F, Tr = False, True
    templates = {
        # start 0: shown 1 -> right; 1 shown 1 -> right; 2 shown 3 -> right; 3 terminal
        0: dict(state=[0, 1, 2, 3, 0], observed=[1, 1, 3, 3, 0], action=[0, 0, 0, 0, 0],
                reward=[1.0, 1.0, 10.0, 10.0, 0.0], done=[F, F, F, Tr, F],
                valid=[Tr, Tr, Tr, Tr, F]),
        2: dict(state=[2, 3, 0, 0, 0], observed=[3, 3, 0, 0, 0], action=[0, 0, 0, 0, 0],
                reward=[10.0, 10.0, 0.0, 0.0, 0.0], done=[F, Tr, F, F, F],
                valid=[Tr, Tr, F, F, F]),
        # start 4: loops until the horizon cuts it (done stays False)
        4: dict(state=[4] * 5, observed=[4] * 5, action=[1] * 5, reward=[-1.0] * 5,
                done=[F] * 5, valid=[Tr] * 5),
    }
    assert demos.state.shape == (30, 5) and demos.horizon == 5
    starts = demos.state[:, 0].tolist()
    assert set(starts) == {0, 2, 4}
    for i, s0 in enumerate(starts):
        for name, row in templates[s0].items():
            assert getattr(demos, name)[i].tolist() == row, (i, name)
    expected_return = {0: 1 + 0.9 + 0.81 * 10 + 0.729 * 10, 2: 10 + 9.0,
                       4: -sum(0.9**t for t in range(5))}
    returns = discounted_return(demos)
    for i, s0 in enumerate(starts):
        assert float(returns[i]) == pytest.approx(expected_return[s0], rel=1e-12)
    # hand-computed discounted feature sums with phi = one-hot of the state
    eye = torch.eye(S, dtype=torch.float64)
    actual, believed = discounted_feature_sums(demos, eye)
    i0 = starts.index(0)
    torch.testing.assert_close(actual[i0], torch.tensor([1, 0.9, 0.81, 0.729, 0],
                                                        dtype=torch.float64))
    torch.testing.assert_close(believed[i0], torch.tensor([0, 1.9, 0, 0.81 + 0.729, 0],
                                                          dtype=torch.float64))
    assert demos.lengths.tolist() == [{0: 4, 2: 2, 4: 5}[s] for s in starts]
    assert demos.num_steps == sum({0: 4, 2: 2, 4: 5}[s] for s in starts)


def test_horizon_is_the_longest_episode():
    S, P, B, terminal = _chain()
    samdp = TabularSAMDP.from_dense(P, [0, 0, 1.0, 0, 0], 0.9, B, terminal=terminal)
    policy = torch.tensor([[1.0, 0.0]] * S)
    demos = sample_demonstrations(samdp, policy, episodes=3, max_steps=50, seed=0)
    assert demos.horizon == 2  # 2 -> 3 (terminal): every episode ends after two steps
    assert demos.state.tolist() == [[2, 3]] * 3
    assert demos.observed.tolist() == [[2, 3]] * 3  # no adversary: shown as itself
    assert demos.done.tolist() == [[False, True]] * 3
    assert torch.equal(demos.reward, torch.zeros(3, 2, dtype=torch.float64))


# ---------------------------------------------------------------- sampling statistics


def test_sampled_frequencies_match_kernel_policy_and_dynamics():
    samdp, K, policy, P = _small_problem()
    demos = sample_demonstrations(samdp, policy, K, episodes=3000, max_steps=20, seed=7)
    v = demos.valid
    s, o, a = demos.state[v].numpy(), demos.observed[v].numpy(), demos.action[v].numpy()
    S, A = policy.shape
    alpha = 1e-4

    counts = np.zeros((S, S))
    np.add.at(counts, (s, o), 1)
    stat, df = _chi_square(counts, K.numpy())
    assert stat < stats.chi2.ppf(1 - alpha, df), ("nu(o|s)", stat, df)

    counts = np.zeros((S, A))
    np.add.at(counts, (o, a), 1)
    stat, df = _chi_square(counts, policy.numpy())
    assert stat < stats.chi2.ppf(1 - alpha, df), ("pi(a|o)", stat, df)

    s_next = demos.state[:, 1:][v[:, 1:]].numpy()
    s_prev, a_prev = demos.state[:, :-1][v[:, 1:]].numpy(), demos.action[:, :-1][v[:, 1:]]
    counts = np.zeros((S * A, S))
    np.add.at(counts, (s_prev * A + a_prev.numpy(), s_next), 1)
    stat, df = _chi_square(counts, P.reshape(S * A, S))
    assert stat < stats.chi2.ppf(1 - alpha, df), ("P(s'|s,a)", stat, df)

    counts = np.bincount(demos.state[:, 0].numpy(), minlength=S)[None]
    stat, df = _chi_square(counts, samdp.initial.numpy()[None])
    assert stat < stats.chi2.ppf(1 - alpha, df), ("P0", stat, df)
    # the frequencies are not trivially right: the kernel really perturbs
    assert (s != o).mean() > 0.3


def test_same_seed_same_data_different_seed_different_data():
    samdp, kernel, policy, phi = _grid_setup()
    a = sample_demonstrations(samdp, policy, kernel, episodes=50, max_steps=30, seed=11,
                              reward=phi[:, 0])
    b = sample_demonstrations(samdp, policy, kernel, episodes=50, max_steps=30, seed=11,
                              reward=phi[:, 0])
    c = sample_demonstrations(samdp, policy, kernel, episodes=50, max_steps=30, seed=12,
                              reward=phi[:, 0])
    for name in DEMONSTRATION_FIELDS:
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    assert a.gamma == b.gamma == 0.9
    assert not torch.equal(a.state, c.state)
    assert not torch.equal(a.observed, c.observed)
    assert not torch.equal(a.action, c.action)


def test_dense_kernel_and_sparse_kernel_agree():
    samdp, K, policy, _ = _small_problem()
    dense = sample_demonstrations(samdp, policy, K, episodes=40, max_steps=10, seed=2)
    sparse = sample_demonstrations(samdp, policy, PerturbationKernel.from_dense(K),
                                   episodes=40, max_steps=10, seed=2)
    for name in DEMONSTRATION_FIELDS:
        assert torch.equal(getattr(dense, name), getattr(sparse, name)), name


@pytest.mark.parametrize("kwargs, field", [
    (dict(episodes=0), "episodes"),
    (dict(max_steps=0), "max_steps"),
    (dict(seed=1.5), "seed"),
    (dict(reward_on="shown"), "reward_on"),
    (dict(reward=torch.zeros(3)), "reward"),
    (dict(policy=torch.full((4, 3), 1 / 3)), "policy"),
    (dict(policy=torch.tensor([[0.5, 0.6]] * 4)), "policy"),
])
def test_sample_argument_errors_name_the_field(kwargs, field):
    samdp, K, policy, _ = _small_problem()
    args = dict(episodes=5, max_steps=5, seed=0, policy=policy)
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        sample_demonstrations(samdp, args.pop("policy"), K, **args)


def test_kernel_outside_perturbation_sets_is_refused():
    samdp, _, policy, _ = _small_problem()
    bad = torch.eye(4, dtype=torch.float64)[[1, 1, 3, 3]]  # shows 3 at state 2, B(2) = {2}
    with pytest.raises(ValueError, match="B\\(2\\)"):
        sample_demonstrations(samdp, policy, bad, episodes=5, max_steps=5, seed=0)


# ---------------------------------------------------------------- feature maps


def test_callable_features_equal_table_features():
    samdp, kernel, policy, phi = _grid_setup()
    demos = sample_demonstrations(samdp, policy, kernel, episodes=64, max_steps=40, seed=9)
    seen = []

    def feature_map(x):
        seen.append(x.shape)
        return phi[x]

    by_table = empirical_feature_expectations(demos, phi)
    by_call = empirical_feature_expectations(demos, feature_map)
    for t, c in zip(by_table, by_call, strict=True):
        torch.testing.assert_close(t, c, rtol=0, atol=0)
    assert seen == [(demos.num_steps,), (demos.num_steps,)]  # only valid steps are mapped


def test_observation_demonstrations_with_a_feature_map():
    # two episodes of 2-d observations, the second padded; phi(x) = [x0, x0 * x1]
    state = torch.tensor([[[1.0, 2.0], [0.5, 0.0], [2.0, 1.0]],
                          [[3.0, 1.0], [9.0, 9.0], [9.0, 9.0]]])
    observed = state + 1.0
    demos = Demonstrations(state=state, observed=observed,
                           action=torch.zeros(2, 3, dtype=torch.long),
                           reward=torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]],
                                               dtype=torch.float32),
                           done=torch.tensor([[False, False, True], [False, False, False]]),
                           valid=torch.tensor([[True, True, True], [True, False, False]]),
                           gamma=0.5)
    assert not demos.is_tabular and demos.reward.dtype == torch.float64

    def phi(x):
        return torch.stack([x[..., 0], x[..., 0] * x[..., 1]], dim=-1)

    mu, mu_tilde = empirical_feature_expectations(demos, phi)
    ep0 = np.array([1.0, 2.0]) + 0.5 * np.array([0.5, 0.0]) + 0.25 * np.array([2.0, 2.0])
    ep1 = np.array([3.0, 3.0])
    np.testing.assert_allclose(mu.numpy(), (ep0 + ep1) / 2, rtol=1e-6)
    ep0 = np.array([2.0, 6.0]) + 0.5 * np.array([1.5, 1.5]) + 0.25 * np.array([3.0, 6.0])
    ep1 = np.array([4.0, 8.0])
    np.testing.assert_allclose(mu_tilde.numpy(), (ep0 + ep1) / 2, rtol=1e-6)
    np.testing.assert_allclose(discounted_return(demos).numpy(), [1 + 1 + 0.75, 4.0])
    with pytest.raises(ValueError, match="callable"):
        empirical_feature_expectations(demos, torch.rand(4, 2))


def test_feature_table_errors():
    demos = Demonstrations(**_demo())
    with pytest.raises(ValueError, match="state"):
        empirical_feature_expectations(demos, torch.rand(3, 2))  # state 3 outside [0, 3)
    with pytest.raises(ValueError, match=r"\[S, k\]"):
        empirical_feature_expectations(demos, torch.rand(4))
    with pytest.raises(ValueError, match=r"\[n, k\]"):
        empirical_feature_expectations(demos, lambda x: torch.zeros(3, 2))


# ---------------------------------------------------------------- files


def test_save_load_round_trip(tmp_path):
    samdp, kernel, policy, phi = _grid_setup(terminal_goal=True)
    demos = sample_demonstrations(samdp, policy, kernel, episodes=20, max_steps=15, seed=1,
                                  reward=phi[:, 1])
    path = save_demonstrations(demos, tmp_path / "sub" / "demos.pt")
    assert path == tmp_path / "sub" / "demos.pt"
    assert os.listdir(tmp_path / "sub") == ["demos.pt"]  # no temp file left behind
    loaded = load_demonstrations(path)
    for name in DEMONSTRATION_FIELDS:
        a, b = getattr(demos, name), getattr(loaded, name)
        assert a.dtype == b.dtype and torch.equal(a, b), name
    assert loaded.gamma == demos.gamma == 0.9
    # overwrite through the method form, then load through the static method
    demos.save(path)
    again = Demonstrations.load(path, device="cpu")
    assert torch.equal(again.observed, demos.observed)
    assert os.listdir(tmp_path / "sub") == ["demos.pt"]
    # the file is a plain dict of tensors
    raw = torch.load(path, weights_only=True)
    assert set(raw) == {*DEMONSTRATION_FIELDS, "gamma", "version"}
    assert all(isinstance(v, torch.Tensor) for v in raw.values())


def test_load_rejects_missing_and_unknown_fields(tmp_path):
    demos = Demonstrations(**_demo())
    path = save_demonstrations(demos, tmp_path / "d.pt")
    raw = torch.load(path, weights_only=True)
    for field in ("observed", "gamma"):
        broken = {k: v for k, v in raw.items() if k != field}
        torch.save(broken, tmp_path / "missing.pt")
        with pytest.raises(ValueError, match=f"lacks the field.*{field}"):
            load_demonstrations(tmp_path / "missing.pt")
    torch.save({**raw, "extra": torch.zeros(1)}, tmp_path / "extra.pt")
    with pytest.raises(ValueError, match="extra"):
        load_demonstrations(tmp_path / "extra.pt")
    torch.save({**raw, "gamma": 0.9}, tmp_path / "float_gamma.pt")
    with pytest.raises(ValueError, match="gamma must be a tensor"):
        load_demonstrations(tmp_path / "float_gamma.pt")
    torch.save([raw["state"]], tmp_path / "list.pt")
    with pytest.raises(ValueError, match="not a dict"):
        load_demonstrations(tmp_path / "list.pt")
    torch.save({**raw, "valid": torch.zeros(2, 3, dtype=torch.bool)}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="valid"):
        load_demonstrations(tmp_path / "bad.pt")
    with pytest.raises(FileNotFoundError):
        load_demonstrations(tmp_path / "nope.pt")


_UNPICKLED: list[str] = []


def _record_unpickle() -> str:
    _UNPICKLED.append("ran")
    return "payload"


class _Sneaky:
    def __reduce__(self):
        return (_record_unpickle, ())


def test_load_uses_weights_only(tmp_path):
    demos = Demonstrations(**_demo())
    raw = torch.load(save_demonstrations(demos, tmp_path / "d.pt"), weights_only=True)
    torch.save({**raw, "state": _Sneaky()}, tmp_path / "sneaky.pt")
    with pytest.raises(ValueError, match="weights_only"):
        load_demonstrations(tmp_path / "sneaky.pt")
    assert _UNPICKLED == []  # the object's code never ran
    # a full (unsafe) load would have run it: the test file really holds an object
    torch.load(tmp_path / "sneaky.pt", weights_only=False)
    assert _UNPICKLED == ["ran"]


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize("overrides, exc, field", [
    (dict(action=torch.zeros(2, 4, dtype=torch.long)), ValueError, "reward"),
    (dict(action=torch.zeros(2, 3)), ValueError, "action"),
    (dict(action=torch.zeros(6, dtype=torch.long)), ValueError, "action"),
    (dict(state=torch.zeros(2, 4, dtype=torch.long)), ValueError, "state"),
    (dict(state=torch.zeros(2, 3, dtype=torch.bool)), ValueError, "state"),
    (dict(observed=torch.zeros(2, 3, 1, dtype=torch.long)), ValueError, "observed"),
    (dict(observed=torch.zeros(2, 3)), ValueError, "observed"),
    (dict(reward=torch.zeros(2, 3, dtype=torch.long)), ValueError, "reward"),
    (dict(reward=torch.zeros(3, 2)), ValueError, "reward"),
    (dict(done=torch.zeros(2, 3, dtype=torch.long)), ValueError, "done"),
    (dict(valid=torch.ones(2, 3)), ValueError, "valid"),
    (dict(valid=torch.tensor([[True, False, True], [True, False, False]])), ValueError,
     "valid"),
    (dict(valid=torch.tensor([[True, True, True], [False, False, False]]),
          done=torch.zeros(2, 3, dtype=torch.bool)), ValueError, "valid"),
    (dict(done=torch.tensor([[False, False, False], [False, True, False]])), ValueError,
     "done"),
    (dict(done=torch.tensor([[True, False, False], [True, False, False]])), ValueError,
     "done"),
    (dict(gamma=1.5), ValueError, "gamma"),
    (dict(gamma="0.9"), TypeError, "gamma"),
    (dict(state=[[0, 1, 2], [3, 0, 0]]), TypeError, "state"),
])
def test_validation_errors_name_the_field(overrides, exc, field):
    with pytest.raises(exc, match=f"Demonstrations.{field}"):
        Demonstrations(**_demo(**overrides))


def test_views_and_to():
    demos = Demonstrations(**_demo(gamma=torch.tensor(0.5, dtype=torch.float64)))
    assert demos.gamma == 0.5 and isinstance(demos.gamma, float)
    assert demos.num_episodes == 2 and demos.horizon == 3 and demos.is_tabular
    assert demos.lengths.tolist() == [3, 1] and demos.num_steps == 4
    torch.testing.assert_close(demos.discounts(),
                               torch.tensor([1.0, 0.5, 0.25], dtype=torch.float64))
    moved = demos.to("cpu")
    assert moved is not demos
    for name in DEMONSTRATION_FIELDS:
        assert torch.equal(getattr(moved, name), getattr(demos, name))
    with pytest.raises(dataclasses.FrozenInstanceError):
        demos.gamma = 0.1  # type: ignore[misc]


# ---------------------------------------------------------------- episodes: index, cat, device


def _fields_equal(a: Demonstrations, b: Demonstrations) -> bool:
    return a.gamma == b.gamma and all(
        getattr(a, n).dtype == getattr(b, n).dtype and torch.equal(getattr(a, n), getattr(b, n))
        for n in DEMONSTRATION_FIELDS)


def test_indexing_selects_episodes():
    samdp, kernel, policy, phi = _grid_setup(terminal_goal=True)
    demos = sample_demonstrations(samdp, policy, kernel, episodes=12, max_steps=40, seed=4,
                                  reward=phi[:, 0])
    assert len(demos) == 12
    head = demos[:5]
    assert len(head) == 5 and head.horizon == demos.horizon and head.gamma == demos.gamma
    for n in DEMONSTRATION_FIELDS:
        assert torch.equal(getattr(head, n), getattr(demos, n)[:5]), n
    # an int keeps the episode axis; negative ints count from the end
    assert _fields_equal(demos[3], demos[3:4]) and _fields_equal(demos[-1], demos[11:12])
    assert _fields_equal(demos[torch.tensor(3)], demos[3:4])
    # iterating yields the episodes one by one; joining them gives the set back
    assert [len(e) for e in demos] == [1] * 12 and _fields_equal(torch.cat(list(demos)), demos)
    # index lists, long tensors and bool masks pick the same rows as on each tensor
    picked = demos[[7, 0, 7]]
    assert picked.state.tolist() == [demos.state[7].tolist(), demos.state[0].tolist(),
                                     demos.state[7].tolist()]
    assert _fields_equal(picked, demos[torch.tensor([7, 0, 7])])
    ended = demos.done.any(1)  # the episodes that reached the goal: a mixed mask
    assert 0 < int(ended.sum()) < 12
    assert _fields_equal(demos[ended], demos[ended.nonzero()[:, 0]])
    assert bool(demos[ended].done.any(1).all()) and not bool(demos[~ended].done.any())
    # per-episode estimates of a selection are those rows of the whole
    sums = discounted_feature_sums(demos, phi)
    for whole, part in zip(sums, discounted_feature_sums(picked, phi), strict=True):
        torch.testing.assert_close(part, whole[[7, 0, 7]], rtol=0, atol=0)
    torch.testing.assert_close(discounted_return(demos[ended]),
                               discounted_return(demos)[ended], rtol=0, atol=0)


@pytest.mark.parametrize("index, exc, match", [
    ((slice(None), slice(0, 2)), TypeError, "episodes only"),
    (1.0, TypeError, "float"),
    (2, IndexError, "out of range"),
    (-3, IndexError, "out of range"),
    ([0, 5], IndexError, "out of range"),
    (slice(1, 1), IndexError, "selects none"),
    (torch.tensor([True, False, True]), IndexError, r"\[N\]=\[2\]"),
    (torch.zeros(2, 2, dtype=torch.long), IndexError, r"\[n\]"),
    (torch.tensor([False, False]), IndexError, "selects none"),
])
def test_indexing_errors(index, exc, match):
    demos = Demonstrations(**_demo())
    with pytest.raises(exc, match=match):
        demos[index]


def test_cat_joins_episodes_and_pads_the_shorter_horizon():
    samdp, kernel, policy, phi = _grid_setup(terminal_goal=True)
    a = sample_demonstrations(samdp, policy, kernel, episodes=40, max_steps=30, seed=1,
                              reward=phi[:, 1])
    b = sample_demonstrations(samdp, policy, kernel, episodes=25, max_steps=6, seed=2,
                              reward=phi[:, 1])
    assert a.horizon == 30 and b.horizon == 6  # the horizons differ
    both = torch.cat([a, b])
    assert _fields_equal(both, Demonstrations.cat([a, b]))
    assert len(both) == 65 and both.horizon == 30 and both.gamma == 0.9
    for n in DEMONSTRATION_FIELDS:
        assert torch.equal(getattr(both, n)[:40], getattr(a, n)), n
        assert torch.equal(getattr(both, n)[40:, :6], getattr(b, n)), n
        assert not bool(getattr(both, n)[40:, 6:].any()), n  # padding is zeros / False
    assert both.lengths.tolist() == a.lengths.tolist() + b.lengths.tolist()
    assert both.num_steps == a.num_steps + b.num_steps
    # every estimate of an episode is unchanged; the mean is the episode-weighted mean
    for whole, pa, pb in zip(discounted_feature_sums(both, phi), discounted_feature_sums(a, phi),
                             discounted_feature_sums(b, phi), strict=True):
        torch.testing.assert_close(whole, torch.cat([pa, pb]), rtol=0, atol=0)
    mu, mu_tilde = empirical_feature_expectations(both, phi)
    (mu_a, mut_a), (mu_b, mut_b) = (empirical_feature_expectations(d, phi) for d in (a, b))
    torch.testing.assert_close(mu, (40 * mu_a + 25 * mu_b) / 65)
    torch.testing.assert_close(mu_tilde, (40 * mut_a + 25 * mut_b) / 65)
    # (a padded row sums more zeros in another order: equal up to rounding)
    torch.testing.assert_close(discounted_return(both),
                               torch.cat([discounted_return(a), discounted_return(b)]))
    # equal horizons need no padding; one part is itself; dim=0 may be spelled out
    assert _fields_equal(torch.cat((a[:10], a[10:]), dim=0), a)
    assert _fields_equal(torch.cat([b]), b)
    # observations join too
    obs = Demonstrations(**_demo(state=torch.rand(2, 3, 4), observed=torch.rand(2, 3, 4)))
    joined = torch.cat([obs, obs[1]])
    assert joined.state.shape == (3, 3, 4) and torch.equal(joined.observed[2], obs.observed[1])


def test_cat_errors_name_the_field():
    demos = Demonstrations(**_demo())
    with pytest.raises(ValueError, match=r"Demonstrations\.gamma differs"):
        torch.cat([demos, Demonstrations(**_demo(gamma=0.5))])
    with pytest.raises(ValueError, match=r"Demonstrations\.state"):
        torch.cat([demos, Demonstrations(**_demo(state=torch.rand(2, 3),
                                                 observed=torch.rand(2, 3)))])
    with pytest.raises(ValueError, match=r"Demonstrations\.state"):
        torch.cat([Demonstrations(**_demo(state=torch.rand(2, 3, 4),
                                          observed=torch.rand(2, 3, 4))),
                   Demonstrations(**_demo(state=torch.rand(2, 3, 5),
                                          observed=torch.rand(2, 3, 5)))])
    with pytest.raises(TypeError, match="part 1 is a Tensor"):
        torch.cat([demos, torch.zeros(2, 3)])
    with pytest.raises(ValueError, match="dim 0"):
        torch.cat([demos, demos], dim=1)
    with pytest.raises(ValueError, match="at least one part"):
        Demonstrations.cat([])
    with pytest.raises(TypeError):
        torch.stack([demos, demos])  # only cat is defined on demonstrations


def test_to_moves_every_field_and_keeps_numbers():
    samdp, kernel, policy, phi = _grid_setup()
    demos = sample_demonstrations(samdp, policy, kernel, episodes=30, max_steps=20, seed=4,
                                  reward=phi[:, 2])
    targets = ["cpu", torch.device("cpu")] + (["cuda"] if torch.cuda.is_available() else [])
    for device in targets:
        moved = demos.to(device)
        assert moved.device.type == torch.device(device).type
        for n in DEMONSTRATION_FIELDS:
            t = getattr(moved, n)
            assert t.device == moved.device and t.dtype == getattr(demos, n).dtype, n
            assert torch.equal(t.cpu(), getattr(demos, n)), n
        for x, y in zip(empirical_feature_expectations(moved, phi),
                        empirical_feature_expectations(demos, phi), strict=True):
            assert x.device == moved.device
            torch.testing.assert_close(x.cpu(), y)
        assert _fields_equal(moved[:4].to("cpu"), demos[:4])
        assert _fields_equal(torch.cat([moved, moved]).to("cpu"), torch.cat([demos, demos]))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU")
def test_load_onto_a_gpu(tmp_path):
    demos = Demonstrations(**_demo())
    loaded = load_demonstrations(save_demonstrations(demos.to("cuda"), tmp_path / "d.pt"),
                                 device="cuda")
    assert loaded.device.type == "cuda" and _fields_equal(loaded.to("cpu"), demos)
    assert torch.load(tmp_path / "d.pt", weights_only=True)["state"].device.type == "cpu"


# ---------------------------------------------------------------- old files and foreign objects

_REPO = os.path.join(os.path.dirname(__file__), os.pardir)

#: what the loader of the first (single-file) demonstrations module returned for the shipped
#: files: shape, dtype and the first 16 hex digits of the SHA-256 of each field's bytes
#: (``models/cartpole_critic_dqn/demos.pt`` was here until it was re-trained on 2026-12-24:
#: digests of a file the current writer wrote would only check the code against itself)
_SHIPPED = {
    "models/grid_critic_dqn/demos.pt": (0.9, {
        "state": ((256, 50), torch.int64, "4527cbb22fccbbc6"),
        "observed": ((256, 50), torch.int64, "972412fb623b67f9"),
        "action": ((256, 50), torch.int64, "e747055cec7f8c70"),
        "reward": ((256, 50), torch.float64, "f05512f4f9949dc6"),
        "done": ((256, 50), torch.bool, "1385fa3d64044782"),
        "valid": ((256, 50), torch.bool, "614f5f4b61120bc6"),
    }),
}


@pytest.mark.parametrize("name", sorted(_SHIPPED))
def test_shipped_files_load_as_before(name):
    import hashlib

    path = os.path.join(_REPO, name)
    gamma, fields = _SHIPPED[name]
    demos = load_demonstrations(path)
    assert demos.gamma == gamma and demos.device == torch.device("cpu")
    raw = torch.load(path, weights_only=True)
    assert set(raw) == {*DEMONSTRATION_FIELDS, "gamma", "version"} and int(raw["version"]) == 1
    for n, (shape, dtype, digest) in fields.items():
        t = getattr(demos, n)
        assert tuple(t.shape) == shape and t.dtype == dtype, n
        assert hashlib.sha256(t.contiguous().numpy().tobytes()).hexdigest()[:16] == digest, n
        assert torch.equal(t, raw[n]), n  # the loader hands back the stored tensor as is
    # the shipped episodes are complete rows: one terminal or horizon cut each
    assert bool((demos.done.sum(1) <= 1).all()) and demos.num_steps == int(raw["valid"].sum())


@pytest.mark.parametrize("value, what", [
    ("state", "str"),
    ([torch.zeros(2, 3, dtype=torch.long)], "list"),
    ({"index": torch.zeros(2, 3, dtype=torch.long)}, "dict"),
    ("tensordict", "TensorDict"),
])
def test_load_refuses_fields_that_are_not_tensors(tmp_path, value, what):
    # strings, lists and dicts (and TensorDicts, which tensordict registers as safe) pass
    # torch.load(weights_only=True); the loader still refuses them, naming the field
    if value == "tensordict":
        from tensordict import TensorDict

        value = TensorDict(index=torch.zeros(2, 3, dtype=torch.long), batch_size=[2, 3])
    raw = torch.load(save_demonstrations(Demonstrations(**_demo()), tmp_path / "d.pt"),
                     weights_only=True)
    torch.save({**raw, "state": value}, tmp_path / "odd.pt")
    assert not isinstance(torch.load(tmp_path / "odd.pt", weights_only=True)["state"],
                          torch.Tensor)
    with pytest.raises(ValueError, match=f"field state must be a tensor, got {what}"):
        load_demonstrations(tmp_path / "odd.pt")


def test_load_refuses_a_whole_file_that_is_an_object(tmp_path):
    from tensordict import TensorDict

    demos = Demonstrations(**_demo())
    torch.save(TensorDict({n: getattr(demos, n) for n in DEMONSTRATION_FIELDS},
                          batch_size=[2, 3]), tmp_path / "td.pt")
    with pytest.raises(ValueError, match="TensorDict, not a dict of tensors"):
        load_demonstrations(tmp_path / "td.pt")
    torch.save(demos, tmp_path / "pickled.pt")  # the dataclass itself: a pickled object
    with pytest.raises(ValueError, match="weights_only"):
        load_demonstrations(tmp_path / "pickled.pt")
