"""The critic attack's table of choices, kept while the Q-network's parameters are unchanged:
the same shown states as scoring at every call, however the parameters change."""

import pytest
import torch
from torch import nn

from neural_samm.adversaries import CriticAttack, ObservationAttack
from neural_samm.adversaries._snapshot import ParameterSnapshot
from neural_samm.rl.deep import DQNConfig, train_dqn
from neural_samm.samdp import paper_grid
from neural_samm.samdp.torch_env import GridEnv


class Counting(nn.Module):
    """An MLP over coords observations that counts its forward passes."""

    def __init__(self, seed: int):
        super().__init__()
        torch.manual_seed(seed)
        self.net = nn.Sequential(nn.Linear(2, 16), nn.ReLU(), nn.Linear(16, 4))
        self.calls = 0

    def forward(self, obs):
        self.calls += 1
        return self.net(obs)


def _pair(net, mode, grid):
    return (CriticAttack(net, grid, "coords", mode=mode),
            CriticAttack(net, grid, "coords", mode=mode, cache=False))


@pytest.mark.parametrize("mode", ["value", "q"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cached_choices_equal_fresh_ones_through_every_kind_of_update(mode, seed):
    grid = paper_grid(perturb_radius=2, perturb_goal=True)
    net = Counting(seed)
    cached, fresh = _pair(net, mode, grid)
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(net.parameters(), lr=0.5, fused=True)  # bumps no version counter
    other = Counting(seed + 10)

    def check(expect_forward: bool):
        for _ in range(3):
            state = torch.randint(grid.num_states, (16,), generator=gen)
            obs = grid.observe(state, "coords")
            before = net.calls
            got = cached(obs, state).shown_state
            used = net.calls - before
            assert torch.equal(got, fresh(obs, state).shown_state)
            assert used == (1 if expect_forward else 0)
            expect_forward = False  # the table is kept for the next calls

    check(True)
    for p in net.parameters():
        p.grad = torch.randn(p.shape, generator=gen)
    opt.step()
    check(True)
    with torch.no_grad():  # a write through .data: no version bump either
        net.net[0].weight.data[0, 0] += 1.0
    check(True)
    net.load_state_dict(other.state_dict())
    check(True)
    net.eval()  # a change of mode counts as a change
    check(True)


def test_the_cache_tells_moved_values_and_ignores_nothing():
    net = Counting(0)
    snap = ParameterSnapshot(net)
    assert snap.matches(net)
    with torch.no_grad():
        net.net[2].bias[1] = net.net[2].bias[1] + 2.0**-20  # the smallest of changes
    assert not snap.matches(net)
    assert ParameterSnapshot(net).matches(net)
    net.net.add_module("extra", nn.Linear(4, 4))
    assert not snap.matches(net)


def test_per_candidate_batches_and_plain_callables_are_not_cached():
    grid = paper_grid(perturb_radius=2)
    net = Counting(0)
    attack = CriticAttack(net, grid, "coords")
    state = torch.tensor([0, 7])  # 2 * |B(s)| < S: scores the candidates only
    for _ in range(2):
        attack(grid.observe(state, "coords"), state)
    assert net.calls == 2 and attack._table is None
    fn_calls = []

    def q_fn(obs):
        fn_calls.append(1)
        return net.net(obs)

    attack = CriticAttack(q_fn, grid, "coords")
    state = torch.arange(grid.num_states)
    for _ in range(2):
        attack(grid.observe(state, "coords"), state)
    assert len(fn_calls) == 2


def test_cache_refuses_a_non_bool():
    with pytest.raises(ValueError, match="cache must be a bool"):
        CriticAttack(Counting(0), paper_grid(), "coords", cache=1)


@pytest.mark.parametrize("seed", [0, 1])
def test_dqn_under_the_critic_is_the_same_with_and_without_the_cache(seed):
    grid = paper_grid(terminal_goal=True)
    cfg = DQNConfig.grid(frames=2048, init_random_frames=256, seed=seed)

    def run(cache):
        def factory(q_network):
            return ObservationAttack(CriticAttack(q_network, grid, "coords", cache=cache))

        return train_dqn(lambda: GridEnv(grid, batch_size=(16,), seed=seed), cfg,
                         adversary=factory, progress=False)

    a, b = run(True), run(False)
    for pa, pb in zip(a.q_network.parameters(), b.q_network.parameters(), strict=True):
        assert torch.equal(pa, pb)
    assert torch.equal(a.losses, b.losses)
    assert torch.equal(a.episode_returns, b.episode_returns)
    for key in a.attack:
        assert torch.equal(a.attack[key], b.attack[key])
    assert float(a.attack["action_changed"].mean()) > 0  # the attack did act
