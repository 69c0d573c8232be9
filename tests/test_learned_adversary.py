"""The learned adversary (neural_samm.rl.deep.adversary): its MDP against a hand-worked
corridor, and DQN in it against the exact optimal adversary (solve_optimal_adversary)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from neural_samm.rl import evaluate, solve_optimal_adversary, value_iteration
from neural_samm.rl.deep import DQNConfig
from neural_samm.rl.deep.adversary import AdversaryMDPEnv, learn_adversary
from neural_samm.samdp import GridWorld
from neural_samm.samdp.torch_env import default_reward

# 1 x 3 corridor, goal (terminal) on the right; B(0) = {0, 1} at choices j = 0 and 4,
# B(1) = {1, 0, 2} at j = 0, 3, 4
CORRIDOR = GridWorld(rows=1, cols=3, goal=(0, 2), danger=(), initial=((0, 0, 1.0),),
                     terminal_goal=True, slip=0.0)
RIGHT, LEFT = 3, 2


def _corridor_env():
    m = CORRIDOR.build()
    policy = torch.zeros(3, 4, dtype=torch.float64)
    policy[0, RIGHT] = policy[1, LEFT] = policy[2, RIGHT] = 1.0  # shown 1: the victim goes left
    return AdversaryMDPEnv(m, policy, default_reward(CORRIDOR).double(), batch_size=(1,),
                           max_steps=10, seed=0)


def _step(env, state: int, choice: int):
    action = torch.zeros(1, 5, dtype=torch.bool)
    action[0, choice] = True
    td = TensorDict({"state": torch.tensor([state]), "step_count": torch.zeros(1, 1,
                                                                              dtype=torch.int64),
                     "action": action}, batch_size=(1,))
    nxt = env.step(td)["next"]
    return int(nxt["state"]), float(nxt["reward"]), bool(nxt["terminated"])


def test_adversary_mdp_hand_worked_corridor():
    env = _corridor_env()
    assert env.reset()["state"].tolist() == [0]  # P0 is the left cell
    assert _step(env, 0, 0) == (1, -0.0, False)  # shows 0: the victim walks right
    assert _step(env, 0, 4) == (0, -0.0, False)  # shows 1: it walks left, into the wall
    assert _step(env, 0, 2) == (1, -0.0, False)  # a padded choice shows B(0)[0] = 0
    assert _step(env, 1, 0) == (0, -0.0, False)  # shows 1: left, back to the start
    assert _step(env, 1, 4) == (2, -0.0, False)  # shows 2: right, onto the goal
    assert _step(env, 2, 0) == (2, -1.0, True)  # the goal pays R = +1, negated, and ends
    assert env.action_spec.shape[-1] == 5


def test_adversary_mdp_refuses_bad_shapes():
    m = CORRIDOR.build()
    with pytest.raises(ValueError, match="policy must be"):
        AdversaryMDPEnv(m, torch.ones(3, 3), torch.zeros(3))
    with pytest.raises(ValueError, match="observations must be"):
        AdversaryMDPEnv(m, torch.full((3, 4), 0.25), torch.zeros(3), observations=torch.ones(2, 2))


SMALL = GridWorld(rows=3, cols=4, goal=(2, 3), danger=((1, 1),), initial=((0, 0, 1.0),),
                  terminal_goal=True)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_learned_adversary_nearly_reaches_the_exact_optimum(seed):
    m, r = SMALL.build(), default_reward(SMALL).double()
    pi = 0.9 * value_iteration(m, r).policy + 0.1 / 4  # an epsilon-greedy victim
    clean = evaluate(m, pi, r).value
    exact = solve_optimal_adversary(m, pi, r).value
    obs = SMALL.observe(torch.arange(m.num_states), "coords").float()
    cfg = DQNConfig.grid(seed=seed, frames=6144, eps_frames=2048, init_random_frames=512)
    learned = learn_adversary(m, pi, r, observations=obs, config=cfg)
    assert exact - 1e-9 <= learned.value  # nothing beats the optimum (a sanity bound)
    # measured on seeds 0-2: 92-100% of the optimal attack's damage (0.3-12% value gap)
    assert (clean - learned.value) / (clean - exact) >= 0.85
    assert torch.equal(learned.kernel.index, m.perturb_set.cpu())


def test_the_learned_kind_from_a_config():
    from neural_samm.adversaries import make_adversary
    from neural_samm.config import ConfigError, parse_config

    m, r = SMALL.build(), default_reward(SMALL).double()
    pi = 0.9 * value_iteration(m, r).policy + 0.1 / 4
    clean, exact = evaluate(m, pi, r).value, solve_optimal_adversary(m, pi, r).value
    kind = make_adversary("learned", frames=6144)
    kernel = kind.attack(m, policy=pi, reward=r)  # one-hot observations of the true state
    value = evaluate(m, pi, r, kernel).value
    assert exact - 1e-9 <= value and (clean - value) / (clean - exact) >= 0.85
    with pytest.raises(ValueError, match="reward_on='true_state'"):
        kind.attack(m, policy=pi, reward=r, reward_on="believed")
    with pytest.raises(ValueError, match="needs the agent's policy"):
        kind.attack(m, reward=r)
    true_state = "env.reward_on=true_state"  # what the kind is paid (refused otherwise)
    cfg = parse_config({}, ["adversary.kind=learned", "adversary.frames=4096", true_state])
    assert cfg.adversary.options()["frames"] == 4096
    with pytest.raises(ConfigError, match=r"adversary\.frames"):
        parse_config({}, ["adversary.kind=learned", "adversary.frames=10", true_state])
    from neural_samm.jobs.irl import require_reward_settings

    believed = parse_config({}, ["adversary.kind=learned"])  # a config the irl job refuses
    with pytest.raises(ConfigError, match=r"env\.reward_on: 'believed', but the learned"):
        require_reward_settings(believed, [believed.adversary.kind], "adversary.kind")
    require_reward_settings(cfg, [cfg.adversary.kind], "adversary.kind")  # true_state: fine


def test_the_learned_kind_keeps_its_best_snapshot_of_a_tenth_of_the_batches():
    """The tabular face's DQN: the grid preset at ``frames`` with its snapshots judged by
    greedy episodes after every tenth of the batches (one-hot observations)."""
    from neural_samm.adversaries import make_adversary
    from neural_samm.rl.learned_adversary import SELECT_EPISODES

    for frames, every in ((20_480, 2048), (6144, 512), (1000, 256), (256, 256)):
        cfg = make_adversary("learned", frames=frames, dqn_seed=3).grid_config()
        assert (cfg.frames, cfg.select_every, cfg.seed) == (frames, every, 3)
        assert cfg.select_episodes == SELECT_EPISODES
        assert cfg.select_every % cfg.frames_per_batch == 0
    m, r = SMALL.build(), default_reward(SMALL).double()
    pi = 0.9 * value_iteration(m, r).policy + 0.1 / 4
    kind = make_adversary("learned", frames=2048, dqn_seed=1)
    res = learn_adversary(m, pi, r, config=kind.grid_config())
    evals = res.result.eval_frames.tolist()
    assert evals[:8] == [256 * k for k in range(1, 9)]  # 8 batches: judged after each
    assert res.result.selected_frames in evals
    assert torch.equal(kind.attack(m, policy=pi, reward=r).weight, res.kernel.weight)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_learned_kind_at_its_defaults_is_within_5_percent_on_the_paper_grid(seed):
    """``benchmarks/learned_adversary.py``'s paper-grid cell: the kind's kernel against the
    exact optimal adversary (Eq. 6) of an epsilon-greedy victim; measured shortfalls 1.3% /
    0.3% / 2.6% of the optimal attack's effect on seeds 0-2 (about 12 s each)."""
    from neural_samm.adversaries import make_adversary
    from neural_samm.samdp import paper_grid

    grid = paper_grid(terminal_goal=True)
    m, r = grid.build(), default_reward(grid).double()
    pi = 0.9 * value_iteration(m, r).policy + 0.1 / m.num_actions
    clean, exact = evaluate(m, pi, r).value, solve_optimal_adversary(m, pi, r).value
    kernel = make_adversary("learned", dqn_seed=seed).attack(m, policy=pi, reward=r)
    learned = evaluate(m, pi, r, kernel).value
    assert exact - 1e-9 <= learned
    assert (learned - exact) / (clean - exact) <= 0.05
