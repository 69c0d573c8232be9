"""SAMM-IRL with a deep inner solver: the reward transform, RBF features on continuous
observations, and the loop on the 5x5 grid."""

import math

import pytest
import torch

from neural_samm.adversaries import ObservationAttack, RandomAdversary, UniformSetAttack
from neural_samm.data import discounted_feature_sums, record_demonstrations
from neural_samm.eval import reward_correlation
from neural_samm.features import BoxRBFFeatures, PaperGridFeatures, feature_table
from neural_samm.irl.deep import FeatureReward, deep_samm_irl, rollout_feature_expectations
from neural_samm.rl import best_response
from neural_samm.rl.deep import DQNConfig
from neural_samm.samdp import GridEnv, feature_expectations, paper_grid


def test_box_rbf_by_hand_and_its_lipschitz_bound():
    rbf = BoxRBFFeatures(((0.0, 2.0), (-1.0, 1.0)), per_dim=3)  # centres 0,1,2 and -1,0,1
    assert rbf.dim == 6 and rbf.names[0] == "rbf_d0_0"
    phi = rbf(torch.tensor([1.0, 0.5]))
    expect = [math.exp(-0.5), 1.0, math.exp(-0.5), math.exp(-0.5 * 2.25), math.exp(-0.125),
              math.exp(-0.125)]
    torch.testing.assert_close(phi, torch.tensor(expect))
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(4000, 2, generator=gen) * 2
    y = x + torch.randn(4000, 2, generator=gen) * 0.05
    ratio = ((rbf(x) - rbf(y)).norm(dim=1) / (x - y).norm(dim=1)).max()
    assert float(ratio) <= rbf.lipschitz_bound() * (1 + 1e-6)
    assert float(ratio) >= 0.5 * rbf.lipschitz_bound()  # and not absurdly loose
    assert (rbf(x) > 0).all() and (rbf(x) <= 1).all()
    with pytest.raises(ValueError, match=r"reads \[\.\.\., 2\] observations"):
        rbf(torch.zeros(3))
    with pytest.raises(ValueError, match="per_dim"):
        BoxRBFFeatures(((0, 1),), per_dim=1)


@pytest.fixture(scope="module")
def grid_world():
    grid = paper_grid(terminal_goal=True)
    samdp = grid.build()
    phi = feature_table(PaperGridFeatures(grid), grid)
    return grid, samdp, phi


def _attacked(grid, n, seed, reward=None):
    env = GridEnv(grid, batch_size=(n,), obs_mode="coords", max_steps=40, seed=seed,
                  reward=reward)
    return env.append_transform(ObservationAttack(UniformSetAttack(grid, "coords",
                                                                   seed=seed)))


def test_feature_reward_is_w_dot_phi_of_the_shown_state(grid_world):
    grid, _, phi = grid_world
    w = torch.tensor([0.3, -0.2, 0.5, -1.0, 0.1])
    env = _attacked(grid, 8, 0).append_transform(
        FeatureReward(lambda s: phi[s], w, feature_key="shown_state"))
    td = env.rollout(15, break_when_any_done=False)
    expect = (phi[td["shown_state"]].float() @ w).unsqueeze(-1)
    torch.testing.assert_close(td["next", "reward"], expect)
    assert (td["shown_state"] != td["state"]).any()  # the reward reads what was shown


def test_rollout_expectations_of_a_random_policy_match_the_exact_ones(grid_world):
    """mu~ of uniformly random actions from 3000 attacked rollouts vs the exact Eq. 11
    (4 standard errors; 100-step episodes leave at most 0.9^100 / 0.1 < 3e-4 untruncated)."""
    grid, samdp, phi = grid_world
    n = 3000
    env = GridEnv(grid, batch_size=(n,), obs_mode="coords", max_steps=100, seed=1)
    env = env.append_transform(ObservationAttack(UniformSetAttack(grid, "coords", seed=1)))
    torch.manual_seed(1)
    mu = rollout_feature_expectations(env, None, lambda s: phi[s], max_steps=100,
                                      gamma=samdp.gamma)
    demos = record_demonstrations(env, None, max_steps=100, gamma=samdp.gamma)
    se = discounted_feature_sums(demos, phi)[1].std(0) / n ** 0.5
    uniform = torch.full((samdp.num_states, 4), 0.25, dtype=torch.float64)
    exact = feature_expectations(samdp, uniform, phi, RandomAdversary().attack(samdp))
    assert ((mu - exact.believed).abs() <= 4 * se + 1e-3).all(), (mu, exact.believed, se)


@pytest.mark.slow
def test_deep_samm_irl_recovers_the_grid_reward():
    """Deep SAMM-IRL on the paper grid against the exact expert's mu~_E (uniform adversary,
    the paper's w*): the selected iterate is within a fifth of the random start's distance
    to mu~_E and its reward ranks states like the truth (SCC > 0.6; measured 0.73, where
    tabular SAMM-IRL gets 0.95)."""
    grid = paper_grid()
    samdp = grid.build()
    phi = feature_table(PaperGridFeatures(grid), grid)
    w_true = torch.tensor([0.68, 0.34, 0.34, -0.51, -0.17], dtype=torch.float64)
    kernel = RandomAdversary().attack(samdp)
    expert = best_response(samdp, phi @ w_true, kernel, reward_on="believed")
    mu_E = feature_expectations(samdp, expert.policy, phi, kernel).believed

    def make_env(batch):
        return GridEnv(grid, batch_size=(batch,), obs_mode="coords", max_steps=40)

    dqn = DQNConfig.grid(frames=6_144, checkpoint_every=None)
    res = deep_samm_irl(make_env, lambda s: phi[s], mu_E,
                        attack=lambda: ObservationAttack(UniformSetAttack(grid, "coords",
                                                                          seed=0)),
                        feature_key="shown_state", dqn=dqn, num_envs=16, iterations=4,
                        episodes=256, max_steps=40, gamma=samdp.gamma, seed=0)
    assert res.final_distance < 0.2 * res.history[0].distance
    scc = reward_correlation(phi @ w_true, phi @ res.w.double()).scc
    assert scc > 0.6, scc


def test_deep_samm_irl_runs_its_loop_and_warm_starts(grid_world, monkeypatch):
    """Two cheap iterations: every DQN after the first starts from the previous network,
    and w^(1) is mu~_E - mu~^(0) normalised (Eq. 30-31 with mu_bar = mu^(0))."""
    grid, samdp, phi = grid_world
    from neural_samm.irl import deep as deep_module

    seen = []
    real = deep_module.train_dqn

    def spy(env_fn, cfg, **kwargs):
        seen.append(kwargs.get("init_q_network"))
        return real(env_fn, cfg, **kwargs)

    monkeypatch.setattr(deep_module, "train_dqn", spy)
    mu_E = torch.tensor([0.5, 3.0, 3.0, 0.2, 2.0], dtype=torch.float64)
    dqn = DQNConfig.grid(frames=512, init_random_frames=256, checkpoint_every=None)
    res = deep_samm_irl(lambda b: GridEnv(grid, batch_size=(b,), obs_mode="coords",
                                          max_steps=20),
                        lambda s: phi[s], mu_E, feature_key="state", dqn=dqn, num_envs=16,
                        iterations=2, episodes=64, max_steps=20, gamma=samdp.gamma, seed=0)
    assert len(res.history) == 3 and seen[0] is None and seen[1] is res.history[1].model
    w1 = res.history[1].w.double()
    mu0 = res.history[0].believed_mu
    torch.testing.assert_close(w1, (mu_E - mu0) / (mu_E - mu0).norm())
    assert res.selected in (1, 2)
