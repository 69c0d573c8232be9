"""Demonstrations recorded from TorchRL rollouts agree with the tabular model."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs import TransformedEnv

from neural_samm.adversaries import ObservationAttack, RandomAdversary, UniformSetAttack
from neural_samm.data import (
    demonstrations_from_rollout,
    discounted_feature_sums,
    empirical_feature_expectations,
    load_demonstrations,
    record_demonstrations,
    save_demonstrations,
)
from neural_samm.features import PaperGridFeatures, feature_table
from neural_samm.rl import best_response
from neural_samm.samdp import GridEnv, feature_expectations, paper_grid

W_TRUE = torch.tensor([0.68, 0.34, 0.34, -0.51, -0.17], dtype=torch.float64)


class _Tabular(torch.nn.Module):
    """a ~ pi(. | o) for an observation policy table over state indices."""

    def __init__(self, policy, seed):
        super().__init__()
        self.policy = policy.float()
        self.gen = torch.Generator().manual_seed(seed)

    def forward(self, obs):
        return torch.multinomial(self.policy[obs], 1, generator=self.gen).squeeze(-1)


@pytest.fixture(scope="module")
def world():
    grid = paper_grid(terminal_goal=True)
    samdp = grid.build()
    phi = feature_table(PaperGridFeatures(grid), grid)
    kernel = RandomAdversary().attack(samdp)
    expert = best_response(samdp, phi @ W_TRUE, kernel, reward_on="believed").policy
    return grid, samdp, phi, kernel, expert


def _env(grid, n, seed, reward=None):
    env = GridEnv(grid, batch_size=(n,), obs_mode="index", categorical_action_encoding=True,
                  reward=reward, max_steps=200, seed=seed)
    return TransformedEnv(env, ObservationAttack(UniformSetAttack(grid, "index", seed=seed)))


def test_rollout_feature_expectations_match_the_exact_ones(world):
    """Eq. 10/11 from an attacked TorchRL rollout vs the exact occupancy solve (4 sigma)."""
    grid, samdp, phi, kernel, expert = world
    n = 3000
    policy = TensorDictModule(_Tabular(expert, 0), ["observation"], ["action"])
    demos = record_demonstrations(_env(grid, n, 1), policy, max_steps=80, gamma=samdp.gamma)
    assert demos.state.dtype == torch.long and demos.state.shape[0] == n
    exact = feature_expectations(samdp, expert, phi, kernel)
    actual, believed = empirical_feature_expectations(demos, phi)
    sums_actual, sums_believed = discounted_feature_sums(demos, phi)
    for est, ref, sums in ((actual, exact.actual, sums_actual),
                           (believed, exact.believed, sums_believed)):
        se = sums.std(0) / n ** 0.5
        assert ((est - ref).abs() <= 4 * se + 2e-3).all(), (est, ref)
    # the shown state is in B(s) and differs from the true one on some steps
    shown, true = demos.observed[demos.valid], demos.state[demos.valid]
    members = samdp.perturb_set[true]
    assert (members == shown.unsqueeze(1)).logical_and(samdp.perturb_mask[true]).any(1).all()
    assert (shown != true).any()
    # episodes end at the goal (terminated) and nothing follows a done step
    assert demos.done.any() and (demos.state[demos.done] == grid.goal_state).all()
    last = demos.lengths - 1
    assert torch.equal(demos.done.any(1), demos.done[torch.arange(n), last])
    assert not demos.valid[:, 1:][demos.done[:, :-1]].any()


def test_rewards_and_padding_of_a_rollout(world, tmp_path):
    grid, samdp, phi, _, expert = world
    reward = (phi @ W_TRUE).float()
    policy = TensorDictModule(_Tabular(expert, 3), ["observation"], ["action"])
    demos = record_demonstrations(_env(grid, 16, 4, reward), policy, max_steps=30,
                                  gamma=samdp.gamma)
    v = demos.valid
    assert torch.allclose(demos.reward[v], reward.double()[demos.state[v]], atol=1e-6)
    assert (demos.reward[~v] == 0).all() and (demos.state[~v] == 0).all()
    path = save_demonstrations(demos, tmp_path / "demos.pt")
    back = load_demonstrations(path)
    for name in ("state", "observed", "action", "reward", "done", "valid"):
        assert torch.equal(getattr(back, name), getattr(demos, name))
    assert back.gamma == demos.gamma


def test_hand_made_rollout_one_hot_actions_and_errors():
    """A 2 x 3 rollout by hand: one-hot actions decode, steps after the first done are
    padding, float observations pick clean/perturbed keys."""
    done = torch.tensor([[False, True, False], [False, False, False]]).unsqueeze(-1)
    obs = torch.arange(12.0).reshape(2, 3, 2)
    td = TensorDict({
        "observation": obs + 0.5, "clean_observation": obs,
        "action": torch.nn.functional.one_hot(torch.tensor([[1, 2, 3], [0, 0, 1]]), 4),
        "next": {"reward": torch.ones(2, 3, 1), "done": done, "terminated": done},
    }, batch_size=[2, 3])
    demos = demonstrations_from_rollout(td, gamma=0.5)
    assert demos.valid.tolist() == [[True, True, False], [True, True, True]]
    assert demos.action.tolist() == [[1, 2, 0], [0, 0, 1]]
    assert demos.done.tolist() == [[False, True, False], [False, False, False]]
    assert torch.equal(demos.state[0, :2], obs[0, :2]) and (demos.state[0, 2] == 0).all()
    assert torch.equal(demos.observed[1], obs[1] + 0.5)
    with pytest.raises(ValueError, match=r"batch dims \[N, T\]"):
        demonstrations_from_rollout(td[0], gamma=0.5)
    with pytest.raises(ValueError, match="no key 'missing'"):
        demonstrations_from_rollout(td, gamma=0.5, state_key="missing")
