"""SA-DQN's hinge over a grid's perturbation sets B(s) (``robust: sa_set``): the exact
maximum against a brute force over B(s), its gradient, the config and job refusals, and a
short training in which it acts."""

import pytest
import torch
from torch import nn

from neural_samm.config import ConfigError, DQNConfig, load_config
from neural_samm.jobs.deep_expert import train_deep_expert
from neural_samm.rl.deep import train_dqn
from neural_samm.rl.deep.robust import set_regulariser
from neural_samm.samdp import paper_grid
from neural_samm.samdp.torch_env import GridEnv


def _tables(grid, mode="one_hot"):
    samdp = grid.build()
    obs = grid.observe(torch.arange(samdp.num_states), mode)
    return samdp, obs


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("margin", [0.0, 0.3])
def test_the_set_hinge_is_the_brute_force_maximum_over_b_of_s(seed, margin):
    grid = paper_grid(perturb_radius=2, perturb_goal=True)
    samdp, obs = _tables(grid)
    g = torch.Generator().manual_seed(seed)
    q_table = torch.randn(samdp.num_states, 4, generator=g)
    net = nn.Linear(samdp.num_states, 4, bias=False)  # one-hot obs: Q(o(s)) = q_table[s]
    with torch.no_grad():
        net.weight.copy_(q_table.T)
    state = torch.randint(samdp.num_states, (40,), generator=g)
    got = set_regulariser(net, state, obs.__getitem__, samdp.perturb_set,
                          samdp.perturb_mask, margin=margin)
    q = q_table.double().tolist()
    total = 0.0
    for s in state.tolist():
        a_star = max(range(4), key=lambda a: q[s][a])
        members = [int(x) for x, m in zip(samdp.perturb_set[s], samdp.perturb_mask[s],
                                          strict=True) if m]
        worst = max(max(max(q[o][a] for a in range(4) if a != a_star) - q[o][a_star]
                        + margin, 0.0) for o in members)
        total += worst
    assert float(got) == pytest.approx(total / len(state), rel=1e-6, abs=1e-7)


def test_the_set_hinge_is_zero_when_no_shown_state_flips_the_action_and_has_a_gradient():
    grid = paper_grid()
    samdp, obs = _tables(grid)
    S = samdp.num_states
    net = nn.Linear(S, 4, bias=False)
    with torch.no_grad():  # action 2 best everywhere by 1: no state of B(s) flips it
        net.weight.zero_()
        net.weight[2] = 1.0
    state = torch.arange(S)
    args = (state, obs.__getitem__, samdp.perturb_set, samdp.perturb_mask)
    assert float(set_regulariser(net, *args)) == 0.0
    # with margin 2 every member falls short by 1: the hinge is 1 and pushes the gap
    r = set_regulariser(net, *args, margin=2.0)
    assert float(r) == pytest.approx(1.0)
    r.backward()
    assert float(net.weight.grad.abs().sum()) > 0


def test_sa_set_refusals(tmp_path):
    with pytest.raises(ConfigError, match="robust_eps_frames"):
        DQNConfig.grid(robust="sa_set", robust_eps_frames=100)
    with pytest.raises(ConfigError, match="robust_select_under_attack"):
        DQNConfig.grid(robust="sa_set", robust_select_under_attack=True, select_every=256)
    cart = load_config("configs/expert_cartpole_critic.yaml",
                       ["adversary.eps=0.0", "dqn.robust=sa_set", "dqn.frames=2048"])
    with pytest.raises(ConfigError, match="sa_set takes the hinge over a grid"):
        train_deep_expert(cart, tmp_path / "c", progress=False, command="test")
    grid = load_config("configs/expert_grid_critic.yaml",
                       ["adversary.kind=none", "dqn.robust=sa_pgd", "dqn.frames=2048"])
    with pytest.raises(ConfigError, match="use robust: sa_set"):
        train_deep_expert(grid, tmp_path / "g", progress=False, command="test")
    assert not any(tmp_path.iterdir())  # refused runs leave nothing behind
    from neural_samm.jobs.deep_expert import cartpole_env

    with pytest.raises(ValueError, match="needs a grid env"):
        train_dqn(lambda: cartpole_env(1), DQNConfig.cartpole(robust="sa_set", frames=2048),
                  progress=False)


@pytest.mark.parametrize("seed", [0, 1])
def test_sa_set_changes_training_and_lowers_the_hinge(seed):
    grid = paper_grid(terminal_goal=True)
    samdp, obs = _tables(grid, "coords")
    small = dict(frames=2048, init_random_frames=256, seed=seed)
    runs = {}
    for robust in ("none", "sa_set"):
        cfg = DQNConfig.grid(robust=robust, robust_kappa=5.0, **small)
        runs[robust] = train_dqn(lambda: GridEnv(grid, batch_size=(16,), seed=seed), cfg,
                                 progress=False)
    plain, robust = runs["none"], runs["sa_set"]
    assert not torch.equal(plain.losses, robust.losses)

    def hinge(net):
        with torch.no_grad():
            return float(set_regulariser(net, torch.arange(samdp.num_states),
                                         obs.__getitem__, samdp.perturb_set,
                                         samdp.perturb_mask))

    assert hinge(robust.q_network) < hinge(plain.q_network)


@pytest.mark.parametrize("mode", ["coords", "one_hot", "image"])
def test_the_regulariser_observes_states_as_the_grid_does_with_and_without_a_table(
        monkeypatch, mode):
    from neural_samm.rl.deep import learner

    grid = paper_grid()
    env = GridEnv(grid, batch_size=(4,), obs_mode=mode)
    states = torch.randint(grid.num_states, (7, 5), generator=torch.Generator().manual_seed(3))
    with_table, ps, pm = learner._grid_sets(env, torch.device("cpu"))
    monkeypatch.setattr(learner, "OBS_TABLE_MAX", 1)  # every grid above it: no table
    without, ps2, pm2 = learner._grid_sets(env, torch.device("cpu"))
    expected = grid.observe(states, mode)
    assert torch.equal(with_table(states), expected)
    assert torch.equal(without(states), expected)
    samdp = grid.build()
    for got in (ps, ps2):
        assert torch.equal(got, samdp.perturb_set)
    for got in (pm, pm2):
        assert torch.equal(got, samdp.perturb_mask)
    assert grid.observation_table(mode, limit=1) is None
    assert torch.equal(grid.observation_table(mode), grid.observe(torch.arange(25), mode))
