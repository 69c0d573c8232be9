"""SA-DQN's regulariser (rl/deep/robust.py) against a hand-worked margin and a grid search
over the eps-ball of a small network."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from neural_samm.config import ConfigError, DQNConfig
from neural_samm.rl.deep.robust import margin_violation, sa_regulariser


def test_margin_violation_by_hand():
    q = torch.tensor([[1.0, 3.0, 2.5], [0.0, -1.0, 0.2]])
    greedy = torch.tensor([1, 2])
    # row 0: best other 2.5 vs 3.0 -> relu(-0.5 + m); row 1: 0.0 vs 0.2 -> relu(-0.2 + m)
    assert margin_violation(q, greedy).tolist() == [0.0, 0.0]
    assert margin_violation(q, greedy, 0.6).tolist() == pytest.approx([0.1, 0.4])
    assert margin_violation(q, torch.tensor([0, 1])).tolist() == pytest.approx([2.0, 1.2])


def _net(seed):
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(2, 16), nn.Tanh(), nn.Linear(16, 3))


def _worst_case(net, obs, eps, margin, n=81):
    """max over an n x n grid of the ball of the violation, per observation."""
    ticks = torch.linspace(-eps, eps, n)
    grid = torch.stack(torch.meshgrid(ticks, ticks, indexing="ij"), -1).reshape(-1, 2)
    with torch.no_grad():
        greedy = net(obs).argmax(-1)
        pts = obs[:, None, :] + grid[None]  # [B, n*n, 2]
        v = margin_violation(net(pts), greedy[:, None].expand(-1, pts.shape[1]), margin)
    return v.max(1).values


@pytest.mark.parametrize("margin", [0.5, 0.0])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pgd_is_a_tight_lower_bound_of_the_worst_case_over_the_ball(seed, margin):
    # margin 0 (the default): every clean point satisfies the margin, so an ascent on the
    # hinge itself would never move (its relu has no gradient there) and return 0
    net = _net(seed)
    obs = torch.randn(64, 2, generator=torch.Generator().manual_seed(seed))
    eps = 0.3 if margin else 1.0  # a ball large enough to flip some greedy actions
    exact = _worst_case(net, obs, eps, margin).mean()
    pgd = sa_regulariser(net, obs, eps=eps, steps=20, margin=margin)
    pgd = float(pgd.detach())
    assert pgd <= float(exact) + 1e-3  # a grid point may fall just short of a corner
    assert pgd >= 0.9 * float(exact) and (float(exact) < 1e-3 or pgd > 0)
    assert float(sa_regulariser(net, obs, eps=0.0, margin=margin).detach()) <= pgd


def test_descending_the_regulariser_widens_the_margin_everywhere_in_the_ball():
    net = _net(3)
    obs = torch.randn(64, 2, generator=torch.Generator().manual_seed(3))
    before = float(_worst_case(net, obs, 0.3, 0.5).mean())
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(200):
        opt.zero_grad()
        sa_regulariser(net, obs, eps=0.3, steps=5, margin=0.5).backward()
        opt.step()
    # measured: 0.413 -> 0.246 after 200 steps (the PGD inner point, 5 steps from the clean
    # one, is what is descended; the grid's worst case falls with it)
    assert float(_worst_case(net, obs, 0.3, 0.5).mean()) < 0.7 * before


def test_robust_settings_are_validated():
    assert DQNConfig.cartpole(robust="sa_pgd").robust_kappa == 0.1
    with pytest.raises(ConfigError, match="robust"):
        DQNConfig.cartpole(robust="crown")
    with pytest.raises(ConfigError, match="robust_eps"):
        DQNConfig.cartpole(robust_eps=-0.1)


def test_train_dqn_adds_the_regulariser_to_the_td_loss():
    from neural_samm.jobs.deep_expert import cartpole_env
    from neural_samm.rl.deep import train_dqn

    base = dict(seed=0, frames=1536, updates_per_batch=8, checkpoint_every=None)
    plain = train_dqn(lambda: cartpole_env(1), DQNConfig.cartpole(**base), progress=False)
    robust = train_dqn(lambda: cartpole_env(1),
                       DQNConfig.cartpole(**base, robust="sa_pgd", robust_kappa=10.0,
                                          robust_margin=1.0), progress=False)
    # same data up to the first update; the loss differs by kappa * R >= 0 from there
    assert robust.losses[0] > plain.losses[0]
    assert all(torch.isfinite(p).all() for p in robust.q_network.parameters())


def test_the_default_regulariser_changes_training():
    # with the default robust_margin 0 the regulariser must act (it once returned 0 there)
    from neural_samm.jobs.deep_expert import cartpole_env
    from neural_samm.rl.deep import train_dqn

    small = dict(frames=1536, init_random_frames=512, updates_per_batch=8, select_every=0,
                 hidden=(32, 32))
    plain = train_dqn(lambda: cartpole_env(1), DQNConfig.cartpole(**small), progress=False)
    robust = train_dqn(lambda: cartpole_env(1), DQNConfig.cartpole(robust="sa_pgd", **small),
                       progress=False)
    assert not torch.equal(plain.losses, robust.losses)
    sp, sr = plain.q_network.state_dict(), robust.q_network.state_dict()
    assert any(not torch.equal(sp[k], sr[k]) for k in sp)
