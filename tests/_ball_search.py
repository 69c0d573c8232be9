"""A brute force over a 2-d L-inf ball, the independent computation the SA-DQN tests
(tests/test_sa_dqn.py, tests/test_sa_ibp.py) check the regularisers against."""

from __future__ import annotations

import torch

from neural_samm.rl.deep.robust import margin_gap


def worst_gap(net, obs, eps, n):
    """``(max over an n x n grid of the ball of max_{a != a*} Q(a) - Q(a*), a*)`` per
    observation ``obs [B, 2]``, a* the greedy actions at the clean observations."""
    ticks = torch.linspace(-eps, eps, n)
    grid = torch.stack(torch.meshgrid(ticks, ticks, indexing="ij"), -1).reshape(-1, 2)
    with torch.no_grad():
        greedy = net(obs).argmax(-1)
        pts = obs[:, None, :] + grid[None]  # [B, n*n, 2]
        gap = margin_gap(net(pts), greedy[:, None].expand(-1, pts.shape[1]))
    return gap.max(1).values, greedy
