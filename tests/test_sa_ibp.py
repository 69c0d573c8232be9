"""SA-DQN's convex-relaxation variant (``dqn.robust: sa_ibp``, rl/deep/robust.py): the
interval bound against a hand-worked network, a grid search over the eps-ball and the
clean margin at eps 0; its place in training and its refusals."""

from __future__ import annotations

import pytest
import torch
from _ball_search import worst_gap
from torch import nn

from neural_samm.config import ConfigError, DQNConfig
from neural_samm.rl.deep.robust import (
    check_ibp_network,
    ibp_margin_bound,
    ibp_regulariser,
    margin_gap,
)


def _net(seed, hidden=(8, 8), actions=3):
    torch.manual_seed(seed)
    layers, width = [], 2
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    return nn.Sequential(*layers, nn.Linear(width, actions))


def test_the_bound_of_a_hand_worked_network():
    # h = relu(x); Q = (h, -h); at x = 0.5 the greedy action is 0 and Q(1) - Q(0) = -2h;
    # over [0.4, 0.6] the box of h is [0.4, 0.6], the difference row is -2, so the bound is
    # -2 * 0.5 + 2 * 0.1 = -0.8, which is also the exact maximum (at x = 0.4)
    net = nn.Sequential(nn.Linear(1, 1), nn.ReLU(), nn.Linear(1, 2))
    with torch.no_grad():
        net[0].weight.fill_(1.0)
        net[0].bias.zero_()
        net[2].weight.copy_(torch.tensor([[1.0], [-1.0]]))
        net[2].bias.zero_()
    obs = torch.tensor([[0.5]])
    bound = ibp_margin_bound(net, obs, torch.tensor([0]), 0.1)
    assert float(bound) == pytest.approx(-0.8, abs=1e-6)
    # the hinge: relu(-0.8 + margin)
    assert float(ibp_regulariser(net, obs, eps=0.1, margin=1.0)) == pytest.approx(0.2, abs=1e-6)
    assert float(ibp_regulariser(net, obs, eps=0.1)) == 0.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_bound_is_above_the_worst_case_and_exact_at_eps_0(seed):
    net = _net(seed)
    obs = torch.randn(32, 2, generator=torch.Generator().manual_seed(seed))
    with torch.no_grad():
        greedy = net(obs).argmax(-1)
        # eps 0: the box is a point, the bound is the clean margin gap
        assert torch.allclose(ibp_margin_bound(net, obs, greedy, 0.0),
                              margin_gap(net(obs), greedy), atol=1e-6)
        previous = None
        for eps in (0.05, 0.2, 0.5):
            exact, g = worst_gap(net, obs, eps, 201)
            assert torch.equal(g, greedy)
            bound = ibp_margin_bound(net, obs, greedy, eps)
            assert bool((bound >= exact - 1e-5).all())  # an upper bound everywhere
            if previous is not None:  # a larger ball, a larger (or equal) bound
                assert bool((bound >= previous - 1e-6).all())
            previous = bound


def _reference_bound(net, obs, greedy, eps):
    """The same interval bound written with lower / upper ends and W+ / W- (a second
    spelling of IBP), for every action pair, in the network's dtype."""
    low, high = obs - eps, obs + eps
    layers = [m for m in net if isinstance(m, nn.Linear)]
    for layer in layers[:-1]:
        wp, wm = layer.weight.clamp(min=0), layer.weight.clamp(max=0)
        low, high = (low @ wp.T + high @ wm.T + layer.bias,
                     high @ wp.T + low @ wm.T + layer.bias)
        low, high = torch.relu(low), torch.relu(high)
    last = layers[-1]
    out = []
    for i in range(obs.shape[0]):
        a_star = int(greedy[i])
        best = None
        for a in range(last.out_features):
            if a == a_star:
                continue
            d = last.weight[a] - last.weight[a_star]
            ub = (d.clamp(min=0) * high[i]).sum() + (d.clamp(max=0) * low[i]).sum() \
                + last.bias[a] - last.bias[a_star]
            best = ub if best is None else torch.maximum(best, ub)
        out.append(best)
    return torch.stack(out)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_bound_and_its_gradient_match_a_second_spelling_in_float64(seed):
    net = _net(seed, hidden=(6, 5), actions=4).double()
    obs = torch.randn(5, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    with torch.no_grad():
        greedy = net(obs).argmax(-1)
    ours = ibp_margin_bound(net, obs, greedy, 0.3)
    ref = _reference_bound(net, obs, greedy, 0.3)
    assert torch.allclose(ours, ref, rtol=0, atol=1e-12)
    g_ours = torch.autograd.grad(ours.sum(), list(net.parameters()))
    g_ref = torch.autograd.grad(ref.sum(), list(net.parameters()))
    for a, b in zip(g_ours, g_ref, strict=True):
        assert torch.allclose(a, b, rtol=0, atol=1e-12)
    # batch shapes: [2, 5, d] bounds row by row as [10, d] does
    stacked = ibp_margin_bound(net, torch.stack([obs, obs.flip(0)]),
                               torch.stack([greedy, greedy.flip(0)]), 0.3)
    assert torch.allclose(stacked, torch.stack([ours, ours.flip(0)]), rtol=0, atol=1e-12)


def test_descending_the_bound_widens_the_worst_case_margin():
    net = _net(3, hidden=(16,))
    obs = torch.randn(64, 2, generator=torch.Generator().manual_seed(3))
    before = float(worst_gap(net, obs, 0.2, 201)[0].clamp(min=-0.5).mean())
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(200):
        opt.zero_grad()
        loss = ibp_regulariser(net, obs, eps=0.2, margin=0.5)
        loss.backward()
        assert all(p.grad is not None for p in net.parameters())  # every layer is reached
        opt.step()
    after = float(worst_gap(net, obs, 0.2, 201)[0].clamp(min=-0.5).mean())
    assert after < before


def test_networks_the_bound_cannot_take_are_refused():
    with pytest.raises(ValueError, match=r"sa_ibp.*Linear / ReLU"):
        check_ibp_network(nn.Sequential(nn.Linear(2, 4), nn.Tanh(), nn.Linear(4, 2)),
                          torch.zeros(1, 2))
    assert len(check_ibp_network(_net(0), torch.zeros(1, 2))) == 3


def test_settings_are_validated():
    ok = DQNConfig.cartpole(robust="sa_ibp", robust_eps_frames=25_000,
                            robust_select_under_attack=True)
    assert ok.robust == "sa_ibp" and ok.robust_eps_frames == 25_000
    with pytest.raises(ConfigError, match="robust_eps_frames"):
        DQNConfig.grid(robust="sa_set", robust_eps_frames=100)


def test_train_dqn_adds_the_bound_to_the_td_loss():
    from neural_samm.jobs.deep_expert import cartpole_env
    from neural_samm.rl.deep import train_dqn

    base = dict(seed=0, frames=1536, updates_per_batch=8, checkpoint_every=None,
                select_every=0, hidden=(32, 32))
    plain = train_dqn(lambda: cartpole_env(1), DQNConfig.cartpole(**base), progress=False)
    zero = train_dqn(lambda: cartpole_env(1),
                     DQNConfig.cartpole(**base, robust="sa_ibp", robust_kappa=0.0),
                     progress=False)
    robust = train_dqn(lambda: cartpole_env(1),
                       DQNConfig.cartpole(**base, robust="sa_ibp", robust_kappa=10.0,
                                          robust_margin=1.0), progress=False)
    # kappa 0 adds exact zeros: the plain run bit for bit
    assert torch.equal(plain.losses, zero.losses)
    sp, sz = plain.q_network.state_dict(), zero.q_network.state_dict()
    assert all(torch.equal(sp[k], sz[k]) for k in sp)
    # the same data up to the first update; from there the loss adds kappa * R >= 0
    assert robust.losses[0] > plain.losses[0]
    assert all(torch.isfinite(p).all() for p in robust.q_network.parameters())
    # the radius reaches the bound: ramped from 0 over 10^6 frames it is ~0 here, and the
    # training differs from the one at the full radius
    ramped = train_dqn(lambda: cartpole_env(1),
                       DQNConfig.cartpole(**base, robust="sa_ibp", robust_kappa=10.0,
                                          robust_margin=1.0, robust_eps_frames=1_000_000),
                       progress=False)
    assert not torch.equal(ramped.losses, robust.losses)


def test_train_expert_refuses_sa_ibp_on_a_grid(tmp_path):
    from neural_samm.config import load_config
    from neural_samm.jobs.deep_expert import train_deep_expert

    grid = load_config("configs/expert_grid_critic.yaml",
                       ["adversary.kind=none", "dqn.robust=sa_ibp", "dqn.frames=2048"])
    with pytest.raises(ConfigError, match="sa_ibp perturbs continuous observations"):
        train_deep_expert(grid, tmp_path / "g", progress=False, command="test")
    assert not any(tmp_path.iterdir())  # nothing left behind


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_the_interval_bound_expert_keeps_400_under_pgd_at_eps_005(seed, tmp_path):
    # issue 11's anchor as benchmarks/robustness.py measures it (docs/results.md, "SA-DQN
    # with the interval bound"): report seeds 1 and 2 gave 416.5 and 491.5 under 10-step PGD
    # towards the worst action at eps 0.05, 20 episodes from seed 20000 + seed
    from neural_samm.config import load_config
    from neural_samm.jobs.deep_expert import train_deep_expert
    from neural_samm.jobs.evaluate import evaluate_model

    cfg = load_config("configs/expert_cartpole_critic.yaml",
                      ["adversary.eps=0.0", "dqn.robust=sa_ibp", "dqn.robust_kappa=1",
                       f"seed={seed}", f"name=sa_ibp_{seed}", "dqn.demo_episodes=1"])
    train_deep_expert(cfg, tmp_path / "m", progress=False, command="test")
    ev = evaluate_model(tmp_path / "m", tmp_path / "e", episodes=20, attacks=["critic"],
                        eps=[0.05], seed=20_000 + seed, pgd_steps=10,
                        pgd_objective="target_cross_entropy")
    assert ev.table["critic"]["0.05"]["mean_return"] >= 400
