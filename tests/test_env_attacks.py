"""Environment attacks: the TorchRL ``ObservationAttack`` transform, its strategies and the
gymnasium ``ObservationAttackWrapper``.

Numbers are checked against independent computations: perturbation sets rebuilt here from
the grid's coordinates (not from ``perturb_set``), brute-force argmins, binomial tolerances
on empirical frequencies, the closed form of the worst L-inf perturbation of a linear
Q-function, and exact success probabilities from the absorbing Markov chain of the
attacked expert.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import GymEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from neural_samm.adversaries import (
    CriticAdversary,
    CriticAttack,
    EnvAttack,
    EpsBallAttack,
    GoalDistanceAdversary,
    GridAttack,
    KernelAttack,
    ObservationAttack,
    ObservationAttackWrapper,
    PGDAttack,
    RandomAdversary,
    UniformSetAttack,
    check_ball,
    make_adversary,
    solve_optimal_adversary,
)
from neural_samm.rl import value_iteration
from neural_samm.samdp import PerturbationKernel, expected_next_value, paper_grid
from neural_samm.samdp.torch_env import GridEnv, default_reward

MODES = ("index", "coords", "one_hot", "image")


# ----------------------------------------------------------------------------- helpers
def brute_sets(grid) -> list[list[int]]:
    """B(s) in the grid's order (s, then shifts 1..r up/down/left/right, clipped, first
    occurrence kept), rebuilt from the cell coordinates."""
    out = []
    for s in range(grid.num_states):
        r, c = divmod(s, grid.cols)
        cands = [s]
        for k in range(1, grid.perturb_radius + 1):
            for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                rr = min(max(r + k * dr, 0), grid.rows - 1)
                cc = min(max(c + k * dc, 0), grid.cols - 1)
                cands.append(rr * grid.cols + cc)
        seen = []
        for x in cands:
            if x not in seen:
                seen.append(x)
        if s == grid.goal_state and not grid.perturb_goal:
            seen = [s]
        out.append(seen)
    return out


class TabularQ(nn.Module):
    """A Q-table as a Q-network over grid observations: the row of the observed state
    (``obs @ q`` for one-hot observations)."""

    def __init__(self, q: torch.Tensor, grid=None, mode: str = "one_hot"):
        super().__init__()
        self.register_buffer("q", q.to(torch.float32))
        self.grid, self.mode = grid, mode

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.mode == "one_hot":
            return obs @ self.q
        if self.mode == "index":
            return self.q[obs]
        if self.mode == "coords":
            return self.q[obs[..., 0].long() * self.grid.cols + obs[..., 1].long()]
        return self.q[obs[..., 0, :, :].flatten(-2).argmax(-1)]


def random_qnet(obs_dim: int = 4, actions: int = 2, seed: int = 0) -> nn.Module:
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(obs_dim, 32), nn.Tanh(), nn.Linear(32, actions))


def grid_attack(kind, grid, mode, seed=0):
    """The grid face of an adversary kind (the critic on a random Q-table, the optimal
    adversary sampling the uniform kernel)."""
    S = grid.num_states
    q = torch.randn(S, 4, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    samdp = grid.build()
    kernel = RandomAdversary().attack(samdp)
    return make_adversary(kind, grid=grid).env_attack(
        grid=grid, obs_mode=mode, q_network=TabularQ(q, grid, mode), kernel=kernel, seed=seed)


def ball_attack(kind, eps, q_network, seed=0):
    """The continuous face of ``uniform`` (eps-ball noise) or ``critic`` (PGD)."""
    return make_adversary(kind, eps=eps).env_attack(q_network=q_network, seed=seed)


# ----------------------------------------------------------------------------- specs
@pytest.mark.parametrize("kind", ["uniform", "rs", "critic", "optimal"])
@pytest.mark.parametrize("mode", MODES)
def test_check_env_specs_grid(kind, mode):
    grid = paper_grid(terminal_goal=True)
    env = TransformedEnv(GridEnv(grid, batch_size=(3,), obs_mode=mode, seed=0),
                         ObservationAttack(grid_attack(kind, grid, mode)))
    check_env_specs(env, seed=0)
    keys = env.observation_spec.keys()
    assert "clean_observation" in keys and "shown_state" in keys
    assert env.observation_spec["shown_state"].dtype == torch.int64
    assert env.observation_spec["clean_observation"] == env.observation_spec["observation"]


@pytest.mark.parametrize("kind", ["uniform", "critic"])
def test_check_env_specs_cartpole(kind):
    attack = ball_attack(kind, 0.05, random_qnet())
    assert isinstance(attack, EpsBallAttack if kind == "uniform" else PGDAttack)
    env = TransformedEnv(GymEnv("CartPole-v1"), ObservationAttack(attack))
    check_env_specs(env, seed=0)
    td = env.rollout(30)
    delta = (td["observation"] - td["clean_observation"]).abs()
    assert float(delta.max()) <= 0.05 + 1e-6
    assert float(delta.max()) > 0.01  # it did perturb
    nxt = (td["next", "observation"] - td["next", "clean_observation"]).abs()
    assert float(nxt.max()) <= 0.05 + 1e-6
    # the next observation of step t is the observation of step t + 1 (consistent)
    assert torch.equal(td["next", "observation"][:-1], td["observation"][1:])
    assert "shown_state" not in td.keys()


# ----------------------------------------------------------------------------- bounds
@pytest.mark.parametrize("kind", ["uniform", "rs", "critic", "optimal"])
@pytest.mark.parametrize("mode", ["coords", "one_hot"])
def test_shown_state_in_B_s_over_many_steps(kind, mode):
    grid = paper_grid(terminal_goal=True, slip=0.2)
    sets = brute_sets(grid)
    env = TransformedEnv(GridEnv(grid, batch_size=(64,), obs_mode=mode, seed=1,
                                 categorical_action_encoding=True),
                         ObservationAttack(grid_attack(kind, grid, mode, seed=2)))
    td = env.rollout(60, break_when_any_done=False)  # with auto-resets (reset obs included)
    state = td["state"].reshape(-1).tolist()
    shown = td["shown_state"].reshape(-1).tolist()
    assert all(o in sets[s] for s, o in zip(state, shown, strict=True))
    torch.testing.assert_close(td["observation"], grid.observe(td["shown_state"], mode))
    torch.testing.assert_close(td["clean_observation"], grid.observe(td["state"], mode))
    torch.testing.assert_close(td["next", "clean_observation"],
                               grid.observe(td["next", "state"], mode))
    torch.testing.assert_close(td["next", "observation"],
                               grid.observe(td["next", "shown_state"], mode))
    if kind == "uniform":
        assert (td["shown_state"] != td["state"]).float().mean() > 0.3


def test_grid_attack_raises_outside_B_s():
    grid = paper_grid()

    class Cheat(GridAttack):
        def shown_states(self, state):
            return (state + 12) % self.num_states  # far away: not in B(s)

    with pytest.raises(RuntimeError, match="outside B"):
        Cheat(grid, "coords").perturb(grid.observe(torch.tensor([0]), "coords"),
                                      torch.tensor([0]))


def test_eps_ball_bounds_and_clipping():
    torch.manual_seed(0)
    obs = torch.randn(2000, 4) * 3
    attack = EpsBallAttack(0.3, low=-2.0, high=torch.tensor([2.0, 5.0, 5.0, 5.0]), seed=0)
    out = attack(obs).observation
    d = (out.double() - obs.double()).abs()
    assert float(d.max()) <= 0.3
    # inside [low, high] wherever the ball allows it
    assert bool(((out >= -2.0) | (obs < -2.3)).all())
    assert bool(((out[:, 0] <= 2.0) | (obs[:, 0] > 2.3)).all())
    # uniform noise away from the bounds: mean |delta| = eps / 2, max close to eps
    free = (obs.abs() < 1.5).all(1)
    assert abs(float(d[free].mean()) - 0.15) < 0.01
    assert float(d.max()) > 0.29
    # exact in float32 even for large observations (rounding is stepped back inside)
    big = torch.full((100, 3), 12345.678)
    assert float((EpsBallAttack(1e-3, seed=1)(big).observation.double()
                  - big.double()).abs().max()) <= 1e-3


def test_check_ball_raises():
    obs = torch.zeros(3, 2)
    with pytest.raises(RuntimeError, match="L-inf ball"):
        check_ball(obs + 0.2, obs, 0.1, "test")
    check_ball(obs + 0.1, obs, 0.1, "test")


# ----------------------------------------------------------------------------- PGD
def test_pgd_linear_q_reaches_the_closed_form_worst_case():
    """For Q(x) = W x + b, min over |x_hat - x|_inf <= eps of Q(x_hat, a*) is
    Q(x, a*) - eps * |W[a*]|_1 (a corner of the box); sign-gradient PGD reaches it."""
    torch.manual_seed(1)
    net = nn.Linear(4, 3)
    obs = torch.randn(256, 4)
    eps = 0.2
    out = PGDAttack(net, eps, steps=10)(obs).observation
    with torch.no_grad():
        q_clean = net(obs)
        a = q_clean.argmax(-1, keepdim=True)
        q_adv = net(out).gather(-1, a).squeeze(-1)
        expected = q_clean.gather(-1, a).squeeze(-1) - eps * net.weight.abs().sum(1)[a[:, 0]]
    torch.testing.assert_close(q_adv, expected, atol=1e-5, rtol=0)
    assert float((out - obs).abs().max()) <= eps + 1e-6


def test_pgd_beats_random_noise_and_stays_in_ball():
    qnet = random_qnet(seed=2)
    for p in qnet.parameters():
        p.requires_grad_(True)
    torch.manual_seed(3)
    obs = torch.randn(512, 4)
    eps = 0.1
    with torch.no_grad():  # as in a collector: the attack must enable grad itself
        pgd = PGDAttack(qnet, eps, steps=20)(obs).observation
    noisy = EpsBallAttack(eps, seed=4)(obs).observation
    with torch.no_grad():
        q0 = qnet(obs)
        a = q0.argmax(-1, keepdim=True)
        clean_q = q0.gather(-1, a).squeeze(-1)
        pgd_q = qnet(pgd).gather(-1, a).squeeze(-1)
        noise_q = qnet(noisy).gather(-1, a).squeeze(-1)
    assert float((pgd - obs).abs().max()) <= eps + 1e-6
    assert bool((pgd_q <= clean_q + 1e-6).all())  # the best iterate includes the start
    assert float(pgd_q.mean()) < float(noise_q.mean()) - 1e-3
    assert float(pgd_q.mean()) < float(clean_q.mean()) - 1e-3
    # the best random perturbation of 20 draws per state is still no better than PGD
    draws = EpsBallAttack(eps, seed=5)(obs.expand(20, 512, 4)).observation
    with torch.no_grad():
        best_random = qnet(draws).gather(-1, a.expand(20, 512, 1)).squeeze(-1).min(0).values
    assert float(pgd_q.mean()) <= float(best_random.mean())
    assert all(p.grad is None for p in qnet.parameters())  # only d/d obs was taken


def test_pgd_under_inference_mode_and_targeted():
    qnet = random_qnet(actions=3, seed=4)
    obs = torch.randn(128, 4, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        out = PGDAttack(qnet, 0.3, steps=10, targeted=True)(obs).observation
    with torch.no_grad():
        q0 = qnet(obs)
        worst = q0.argmin(-1, keepdim=True)
        lp_clean = torch.log_softmax(q0, -1).gather(-1, worst)
        lp_adv = torch.log_softmax(qnet(out), -1).gather(-1, worst)
    assert bool((lp_adv >= lp_clean - 1e-6).all())
    assert float((lp_adv - lp_clean).mean()) > 1e-3
    assert float((out - obs).abs().max()) <= 0.3 + 1e-6


class _Counting(nn.Module):
    def __init__(self, net: nn.Module):
        super().__init__()
        self.net, self.calls = net, 0

    def forward(self, x):
        self.calls += 1
        return self.net(x)


def _reference_pgd(net, obs, eps, steps, targeted, target=None, start=None):
    """PGD written out as the textbook loop: a separate clean pass for the target, a graph
    at every iterate, the best iterate kept (the start included)."""
    from neural_samm.adversaries.ball_attacks import project_ball

    step_size = 2.5 * eps / steps
    with torch.no_grad():
        q0 = net(obs)
    if target is None:
        target = q0.argmin(-1) if targeted else q0.argmax(-1)
    target = target.unsqueeze(-1)

    def loss_of(q):
        if targeted:
            return -torch.log_softmax(q, -1).gather(-1, target).squeeze(-1)
        return q.gather(-1, target).squeeze(-1)

    x = obs.clone() if start is None else start
    best, best_loss = x.clone(), None
    for t in range(steps + 1):
        x = x.detach().requires_grad_(True)
        loss = loss_of(net(x))
        if best_loss is None:
            best_loss = loss.detach()
        else:
            better = loss.detach() < best_loss
            best_loss = torch.where(better, loss.detach(), best_loss)
            best = torch.where(better.unsqueeze(-1), x.detach(), best)
        if t < steps:
            (grad,) = torch.autograd.grad(loss.sum(), x)
            x = project_ball(x.detach() - step_size * grad.sign(), obs, eps)
    return best


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pgd_equals_the_textbook_loop_bitwise_with_one_forward_per_iterate(seed):
    """The attack reuses its start's forward pass as the clean pass and builds no graph at
    the last iterate; the result is the textbook loop's, bit for bit, and the network runs
    steps + 1 times (steps + 2 with a random start, which needs the clean pass apart)."""
    gen = torch.Generator().manual_seed(seed)
    for dtype in (torch.float32, torch.float64):
        net = random_qnet(actions=3, seed=10 + seed).to(dtype)
        obs = torch.randn(9, 4, generator=gen, dtype=dtype)
        for steps in (1, 4):
            for targeted in (False, True):
                counted = _Counting(net)
                out = PGDAttack(counted, 0.1, steps=steps, targeted=targeted)(obs)
                assert counted.calls == steps + 1
                ref = _reference_pgd(net, obs, 0.1, steps, targeted)
                assert torch.equal(out.observation, ref)
                goal = torch.randint(3, (9,), generator=gen)
                counted.calls = 0
                out = PGDAttack(counted, 0.1, steps=steps).perturb_towards(obs, goal)
                assert counted.calls == steps + 1
                assert torch.equal(out.observation,
                                   _reference_pgd(net, obs, 0.1, steps, True, target=goal))
                counted.calls = 0
                attack = PGDAttack(counted, 0.1, steps=steps, targeted=targeted,
                                   random_start=True, seed=seed)
                out = attack(obs)
                assert counted.calls == steps + 2
                u = torch.rand(obs.shape, generator=torch.Generator().manual_seed(seed),
                               dtype=torch.float64)
                from neural_samm.adversaries.ball_attacks import project_ball

                start = project_ball(obs.to(torch.float64) + (2 * u - 1) * 0.1, obs, 0.1)
                assert torch.equal(out.observation,
                                   _reference_pgd(net, obs, 0.1, steps, targeted, start=start))


def test_pgd_in_a_collector_reads_live_weights():
    from torchrl.collectors import Collector

    qnet = random_qnet(seed=5)
    env = TransformedEnv(GymEnv("CartPole-v1"), ObservationAttack(PGDAttack(qnet, 0.05)))
    collector = Collector(env, None, frames_per_batch=40, total_frames=40,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    delta = (batch["observation"] - batch["clean_observation"]).abs()
    assert 0.04 < float(delta.max()) <= 0.05 + 1e-6  # PGD ran (grad enabled) and stayed in
    # live weights: changing the network changes the attack
    obs = torch.randn(16, 4, generator=torch.Generator().manual_seed(1))
    attack = PGDAttack(qnet, 0.05)
    before = attack(obs).observation
    with torch.no_grad():
        qnet[-1].weight.neg_()
    assert not torch.equal(before, attack(obs).observation)


# ----------------------------------------------------------------------------- grid kinds
@pytest.mark.parametrize("mode", MODES)
def test_grid_attacks_observe_through_the_table_as_grid_observe(mode, monkeypatch):
    """The attacks' table of every state's observation gives ``grid.observe``'s values,
    dtype and shape; above ``OBS_TABLE_MAX`` entries they call ``grid.observe`` itself."""
    from neural_samm.adversaries import env_attacks

    grid = paper_grid()
    states = torch.randint(grid.num_states, (3, 7), generator=torch.Generator().manual_seed(0))
    expected = grid.observe(states, mode)
    for limit in (env_attacks.OBS_TABLE_MAX, 1):
        monkeypatch.setattr(env_attacks, "OBS_TABLE_MAX", limit)
        attack = UniformSetAttack(grid, mode, seed=0)
        got = attack.observe(states)
        assert got.dtype == expected.dtype and torch.equal(got, expected)
        assert (attack.observation_table is None) == (limit == 1)
        out = attack.perturb(expected, states)
        assert torch.equal(out.observation, grid.observe(out.shown_state, mode))


def test_uniform_frequencies_match_uniform_over_B_s():
    grid = paper_grid(perturb_radius=2)
    sets = brute_sets(grid)
    S, n = grid.num_states, 3000
    state = torch.arange(S).repeat_interleave(n)
    out = UniformSetAttack(grid, "coords", seed=7)(grid.observe(state, "coords"), state)
    counts = torch.zeros(S, S)
    counts.index_put_((state, out.shown_state), torch.ones(len(state)), accumulate=True)
    for s in range(S):
        B = sets[s]
        assert set(counts[s].nonzero().flatten().tolist()) == set(B)
        p = 1 / len(B)
        sigma = (p * (1 - p) / n) ** 0.5
        freq = counts[s, B] / n
        assert float((freq - p).abs().max()) < 4.5 * sigma + 1e-9, s


def test_rs_matches_the_tabular_goal_distance_kernel():
    for grid in (paper_grid(), paper_grid(perturb_radius=2, perturb_goal=True)):
        S = grid.num_states
        state = torch.arange(S)
        shown = grid_attack("rs", grid, "index")(state, state).shown_state
        tabular = GoalDistanceAdversary.from_grid(grid).kernel(grid.build())
        assert torch.equal(tabular[state, shown], torch.ones(S, dtype=torch.float64))
        # brute force: farthest from the goal in Manhattan distance, first in B(s)'s order
        gr, gc = grid.goal
        for s, B in enumerate(brute_sets(grid)):
            dist = [abs(o // grid.cols - gr) + abs(o % grid.cols - gc) for o in B]
            assert int(shown[s]) == B[dist.index(max(dist))]


def test_rs_perturbs_the_reset_observation():
    # P0 on (2, 0), (0, 4), (0, 0), (2, 2): RS shows (1, 0) (distance 7), (0, 3), (0, 0)
    # itself and (1, 2)
    grid = paper_grid(initial=((2, 0, 0.25), (0, 4, 0.25), (0, 0, 0.25), (2, 2, 0.25)))
    show = {grid.state(2, 0): grid.state(1, 0), grid.state(0, 4): grid.state(0, 3),
            0: 0, grid.state(2, 2): grid.state(1, 2)}
    env = TransformedEnv(GridEnv(grid, batch_size=(64,), obs_mode="coords", seed=0),
                         ObservationAttack(grid_attack("rs", grid, "coords")))
    td = env.reset()
    start = td["state"]
    assert set(start.tolist()) == set(show)
    expected = torch.tensor([show[s] for s in start.tolist()])
    assert torch.equal(td["shown_state"], expected)
    torch.testing.assert_close(td["observation"], grid.observe(expected, "coords"))
    torch.testing.assert_close(td["clean_observation"], grid.observe(start, "coords"))


def test_uniform_perturbs_reset_observations():
    grid = paper_grid()
    sets = brute_sets(grid)
    env = TransformedEnv(GridEnv(grid, batch_size=(4000,), obs_mode="one_hot", seed=0),
                         ObservationAttack(UniformSetAttack(grid, "one_hot", seed=1)))
    td = env.reset()
    moved = (td["shown_state"] != td["state"]).float().mean()
    # P(shown != s) at reset = sum_s P0(s) (1 - 1/|B(s)|)
    p0 = grid.build().initial
    expected = sum(float(p0[s]) * (1 - 1 / len(sets[s])) for s in range(grid.num_states))
    assert abs(float(moved) - expected) < 4 * (expected * (1 - expected) / 4000) ** 0.5


@pytest.mark.parametrize("batch", [1, 400])  # per-candidate and all-states code paths
def test_critic_matches_brute_force_argmin(batch):
    grid = paper_grid(perturb_radius=2, perturb_goal=True)
    S = grid.num_states
    q = torch.randn(S, 4, generator=torch.Generator().manual_seed(11), dtype=torch.float64)
    attack = CriticAttack(TabularQ(q), grid, "one_hot")
    state = torch.arange(S).repeat(batch)[: max(batch, S)]
    shown = attack(grid.observe(state, "one_hot"), state).shown_state
    v = q.to(torch.float32).max(1).values.tolist()
    sets = brute_sets(grid)
    for s, o in zip(state.tolist(), shown.tolist(), strict=True):
        B = sets[s]
        assert o == min(B, key=lambda x: v[x])
    # the same choice as the tabular critic adversary on V = max_a Q
    table = CriticAdversary("value").attack(grid.build(), values=q.max(1).values).shown_state()
    assert torch.equal(shown, table[state])


def test_critic_reads_live_weights():
    grid = paper_grid()
    q = torch.zeros(grid.num_states, 4)
    net = TabularQ(q)
    attack = CriticAttack(net, grid, "one_hot")
    s = torch.tensor([12])
    obs = grid.observe(s, "one_hot")
    assert int(attack(obs, s).shown_state) == 12  # all tied: no perturbation
    net.q[grid.state(3, 2)] = -1.0  # (3, 2) is below (2, 2)
    assert int(attack(obs, s).shown_state) == grid.state(3, 2)


def test_optimal_attack_frequencies_match_the_kernel():
    grid = paper_grid(perturb_radius=2)
    samdp = grid.build()
    S = grid.num_states
    w = torch.rand(samdp.perturb_set.shape, generator=torch.Generator().manual_seed(5),
                   dtype=torch.float64) * samdp.perturb_mask
    kernel = PerturbationKernel(samdp.perturb_set, w / w.sum(1, keepdim=True))
    dense = kernel.dense()
    n = 4000
    state = torch.arange(S).repeat_interleave(n)
    out = KernelAttack(kernel, grid, "index", seed=3)(state, state)
    freq = torch.zeros(S, S, dtype=torch.float64)
    freq.index_put_((state, out.shown_state), torch.ones(len(state), dtype=torch.float64),
                    accumulate=True)
    freq /= n
    sigma = (dense * (1 - dense) / n).sqrt()
    assert bool(((freq - dense).abs() <= 4.5 * sigma + 1e-12).all())
    assert bool((freq[dense == 0] == 0).all())
    # the deterministic optimal adversary nu*(pi) of an expert is reproduced exactly
    r = default_reward(grid).double()
    policy = value_iteration(samdp, r).policy
    best = solve_optimal_adversary(samdp, policy, r)
    attack = make_adversary("optimal").env_attack(grid=grid, obs_mode="index", kernel=best.sparse)
    shown = attack(torch.arange(S), torch.arange(S)).shown_state
    assert torch.equal(shown, best.shown)


def test_optimal_attack_rejects_kernels_outside_B_s():
    grid = paper_grid()
    bad = PerturbationKernel.deterministic((torch.arange(25) + 12) % 25)
    with pytest.raises(ValueError, match="outside B"):
        KernelAttack(bad, grid, "coords")


# ----------------------------------------------------------------------------- faces
def test_faces_errors_name_the_missing_input():
    grid = paper_grid()
    with pytest.raises(ValueError, match="one of none, uniform, rs, critic, optimal"):
        make_adversary("fgsm")
    with pytest.raises(ValueError, match="obs_mode"):
        make_adversary("uniform").env_attack(grid=grid)
    with pytest.raises(ValueError, match="needs the grid"):
        make_adversary("rs")
    with pytest.raises(ValueError, match="obs_mode must be one of"):
        make_adversary("rs", grid=grid).env_attack(grid=grid, obs_mode="pixels")
    with pytest.raises(ValueError, match="needs q_network"):
        make_adversary("critic").env_attack(grid=grid, obs_mode="one_hot")
    with pytest.raises(ValueError, match="needs q_network"):
        make_adversary("critic", eps=0.1).env_attack()
    with pytest.raises(ValueError, match="cannot attack continuous"):
        make_adversary("rs", grid=grid).env_attack(q_network=random_qnet())
    with pytest.raises(ValueError, match="eps"):
        make_adversary("uniform", eps=-1.0)
    with pytest.raises(ValueError, match="needs kernel"):
        make_adversary("optimal").env_attack(grid=grid, obs_mode="coords")
    with pytest.raises(ValueError, match="steps"):
        PGDAttack(random_qnet(), 0.1, steps=0)
    with pytest.raises(ValueError, match="eps must be"):
        EpsBallAttack(-1.0)
    with pytest.raises(ValueError, match="floating-point"):
        EpsBallAttack(0.1)(torch.tensor([1, 2]))
    with pytest.raises(ValueError, match="attack must be an EnvAttack"):
        ObservationAttack("uniform")  # type: ignore[arg-type]
    assert isinstance(make_adversary("none").env_attack(), EnvAttack)


def test_attack_factory_takes_the_q_network():
    grid = paper_grid()
    q = torch.zeros(grid.num_states, 4)
    q[grid.state(3, 2)] = -1.0
    build = make_adversary("critic").attack_factory(grid=grid, obs_mode="one_hot")
    transform = build(TabularQ(q))
    assert isinstance(transform, ObservationAttack) and isinstance(transform.attack,
                                                                   CriticAttack)
    td = TensorDict({"observation": grid.observe(torch.tensor([12]), "one_hot"),
                     "state": torch.tensor([12])}, batch_size=[1])
    transform(td)
    assert int(td["shown_state"]) == grid.state(3, 2)
    uniform = make_adversary("uniform").attack_factory(grid=grid, obs_mode="index")(None)
    assert isinstance(uniform.attack, UniformSetAttack)


def test_uniform_grid_face_is_the_tabular_kernel_sampled():
    # the same generator seed gives the same draws as sampling the tabular kernel by hand
    grid = paper_grid(perturb_radius=2)
    samdp = grid.build()
    kernel = RandomAdversary().attack(samdp)
    state = torch.arange(grid.num_states).repeat(40)
    face = make_adversary("uniform").env_attack(grid=grid, obs_mode="index", seed=4)
    shown = face(state, state).shown_state
    gen = torch.Generator().manual_seed(4)
    u = torch.rand(state.shape[0], 1, generator=gen, dtype=torch.float64)
    cdf = kernel.weight[state].cumsum(1)
    j = torch.searchsorted(cdf, u * cdf[:, -1:], right=True).clamp_max(cdf.shape[1] - 1)
    assert torch.equal(shown, kernel.index[state].gather(1, j).squeeze(1))


def test_critic_q_mode_grid_face_matches_its_induced_kernel():
    # Q(obs(s), greedy(obs(s_hat))), brute force over B(s), and the tabular kernel of the
    # same choice (what a learner of tabular IRL meets)
    grid = paper_grid(perturb_radius=2, perturb_goal=True)
    S = grid.num_states
    q = torch.randn(S, 4, generator=torch.Generator().manual_seed(12), dtype=torch.float64)
    adversary = make_adversary("critic", mode="q")
    attack = adversary.env_attack(grid=grid, obs_mode="one_hot", q_network=TabularQ(q))
    state = torch.arange(S)
    shown = attack(grid.observe(state, "one_hot"), state).shown_state
    qf = q.to(torch.float32).double()
    for s, B in enumerate(brute_sets(grid)):
        assert int(shown[s]) == min(B, key=lambda o: float(qf[s, qf[o].argmax()]))
    induced = adversary.induced_kernel(grid.build(), qf)
    assert torch.equal(induced.shown_state(), shown)


# ----------------------------------------------------------------------------- the issue
def exact_success(samdp, policy, kernel, steps: int) -> float:
    """P(the goal is reached within ``steps`` steps) for pi o nu: absorbing chain."""
    P = torch.einsum("sa,sat->st", kernel @ policy, samdp.dense_transitions())
    goal = int(samdp.terminal.nonzero()[0, 0])
    P[goal] = 0.0
    P[goal, goal] = 1.0
    d = samdp.initial.clone()
    for _ in range(steps - 1):  # states s_0..s_{steps-1} act; reaching the goal by then wins
        d = d @ P
    return float(d[goal])


@pytest.mark.parametrize("slip", [0.0, 0.1])
def test_critic_lowers_expert_success_more_than_uniform(slip):
    """The critic adversary lowers a trained grid expert's success more than uniform noise
    over the same sets B(s).

    Set-up: the paper's 5x5 grid with a terminal goal (GridEnv's default reward, +1 goal and
    -1 danger), the exact clean expert from value iteration, its Q-table as a Q-network over
    one-hot observations. With deterministic moves the critic traps the expert (success 0)
    while uniform noise never stops it; with slip 0.1 the numbers are non-trivial and are
    checked against the exact absorbing-chain probabilities of pi o nu."""
    grid = paper_grid(terminal_goal=True, slip=slip)
    samdp = grid.build()
    reward = default_reward(grid).double()
    expert = value_iteration(samdp, reward)
    q = reward.view(-1, 1) + samdp.gamma * expected_next_value(samdp, expert.values)
    qnet = TabularQ(q)
    policy = TensorDictModule(lambda obs: qnet(obs).argmax(-1), in_keys=["observation"],
                              out_keys=["action"])
    n, steps = 2048, 100
    success = {}
    for kind in ("none", "uniform", "critic"):
        env = GridEnv(grid, batch_size=(n,), obs_mode="one_hot", max_steps=steps, seed=0,
                      categorical_action_encoding=True)
        if kind != "none":
            env = TransformedEnv(env, make_adversary(kind).observation_attack(
                grid=grid, obs_mode="one_hot", q_network=qnet, seed=1))
        td = env.rollout(steps, policy, break_when_any_done=False)
        done = td["next", "done"].squeeze(-1)
        first = done.to(torch.int8).argmax(1, keepdim=True)  # end of the first episode
        assert bool(done.gather(1, first).all())
        success[kind] = float(td["next", "terminated"].squeeze(-1).gather(1, first)
                              .float().mean())
    assert success["critic"] < success["uniform"] <= success["none"]
    V = q.max(1).values
    kernels = {"none": torch.eye(grid.num_states, dtype=torch.float64),
               "uniform": RandomAdversary().kernel(samdp),
               "critic": CriticAdversary("value").kernel(samdp, values=V)}
    for kind, kernel in kernels.items():
        p = exact_success(samdp, expert.policy, kernel, steps)
        tol = 4 * (p * (1 - p) / n) ** 0.5 + 1e-9
        assert abs(success[kind] - p) <= tol, (kind, success[kind], p)
    if slip == 0.0:
        assert success == {"none": 1.0, "uniform": 1.0, "critic": 0.0}


# ----------------------------------------------------------------------------- gymnasium
class TinyGridGym(gym.Env):
    """A minimal gymnasium grid (coords observations, info["state"]) for the wrapper."""

    def __init__(self, grid, mode="coords"):
        self.grid, self.mode = grid, mode
        self.samdp = grid.build()
        self.observation_space = gym.spaces.Box(0, max(grid.rows, grid.cols), (2,),
                                                np.float32)
        self.action_space = gym.spaces.Discrete(4)

    def _obs(self):
        return self.grid.observe(torch.tensor(self.s), self.mode).numpy()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = int(self.np_random.integers(self.grid.num_states))
        return self._obs(), {"state": self.s}

    def step(self, action):
        self.s = int(self.samdp.next_state[self.s, int(action), 0])
        return self._obs(), 0.0, False, False, {"state": self.s}


def test_gym_wrapper_grid_info_keys_and_bounds():
    grid = paper_grid()
    sets = brute_sets(grid)
    env = ObservationAttackWrapper(TinyGridGym(grid), UniformSetAttack(grid, "coords"))
    obs, info = env.reset(seed=0)
    moved = 0
    for t in range(300):
        s, shown = info["state"], info["shown_state"]
        assert shown in sets[s]
        np.testing.assert_array_equal(obs, grid.observe(torch.tensor(shown), "coords"))
        np.testing.assert_array_equal(info["clean_observation"],
                                      grid.observe(torch.tensor(s), "coords"))
        assert obs.dtype == np.float32 and obs.shape == (2,)
        moved += shown != s
        obs, _, _, _, info = env.step(t % 4)
    assert moved > 100
    # reset(seed=k) reseeds the attack: the same episode twice
    a = [env.reset(seed=3)[1]["shown_state"]] + [env.step(1)[4]["shown_state"]
                                                 for _ in range(20)]
    b = [env.reset(seed=3)[1]["shown_state"]] + [env.step(1)[4]["shown_state"]
                                                 for _ in range(20)]
    assert a == b


@pytest.mark.parametrize("kind", ["uniform", "critic"])
def test_gym_wrapper_cartpole(kind):
    eps = 0.05
    attack = ball_attack(kind, eps, random_qnet(seed=6))
    env = ObservationAttackWrapper(gym.make("CartPole-v1"), attack)
    obs, info = env.reset(seed=0)
    gaps = []
    for _ in range(60):
        clean = info["clean_observation"]
        assert obs.dtype == clean.dtype == np.float32 and obs.shape == (4,)
        gaps.append(float(np.abs(obs.astype(np.float64) - clean.astype(np.float64)).max()))
        obs, _, term, trunc, info = env.step(env.action_space.sample())
        if term or trunc:
            obs, info = env.reset()
    assert max(gaps) <= eps + 1e-6
    assert min(gaps) > 0.0 and "shown_state" not in info
    if kind == "critic":  # PGD: sign steps end on the ball's surface
        assert np.median(gaps) > 0.9 * eps


@pytest.mark.parametrize("mode", ["index", "coords"])
def test_gym_wrapper_grid_gym_env(mode):
    gym_env = pytest.importorskip("neural_samm.samdp.gym_env")
    grid = paper_grid(terminal_goal=True)
    sets = brute_sets(grid)
    env = ObservationAttackWrapper(gym_env.GridGymEnv(grid=grid, obs_mode=mode),
                                   grid_attack("rs", grid, mode))
    obs, info = env.reset(seed=0)
    table = GoalDistanceAdversary.from_grid(grid).attack(grid.build()).shown_state()
    moved = 0
    for t in range(60):
        s, shown = info["state"], info["shown_state"]
        assert shown == int(table[s]) and shown in sets[s]
        expected = grid.observe(torch.tensor(shown), mode).numpy()
        if mode == "index":
            assert isinstance(obs, type(info["clean_observation"])) and obs == shown
            assert info["clean_observation"] == s
        else:
            np.testing.assert_array_equal(obs, expected)
            np.testing.assert_array_equal(info["clean_observation"],
                                          grid.observe(torch.tensor(s), mode).numpy())
        assert env.observation_space.contains(obs)
        moved += shown != s
        obs, _, term, trunc, info = env.step(t % 4)
        if term or trunc:
            obs, info = env.reset()
    assert moved > 0


@pytest.mark.parametrize("mode", MODES)
def test_grid_attack_recovers_the_state_from_the_observation(mode):
    grid = paper_grid(perturb_radius=2)
    state = torch.arange(grid.num_states).repeat(3)
    obs = grid.observe(state, mode)
    a = UniformSetAttack(grid, mode, seed=9)(obs, state)
    b = UniformSetAttack(grid, mode, seed=9)(obs)  # no state: read it off the observation
    assert torch.equal(a.shown_state, b.shown_state)
    assert torch.equal(a.observation, b.observation) and a.observation.dtype == obs.dtype


def test_torchrl_gym_wrapper_of_grid_gym_env_without_state_key():
    """A TorchRL GymWrapper of GridGymEnv has no "state" key: the grid attack reads the state
    off the clean observation and declares "shown_state" itself."""
    gym_env = pytest.importorskip("neural_samm.samdp.gym_env")
    from torchrl.envs import GymWrapper

    grid = paper_grid(terminal_goal=True)
    sets = brute_sets(grid)
    env = TransformedEnv(GymWrapper(gym_env.GridGymEnv(grid=grid, obs_mode="coords")),
                         ObservationAttack(UniformSetAttack(grid, "coords", seed=0)))
    check_env_specs(env, seed=0)
    td = env.rollout(40)
    clean = td["clean_observation"].long()
    state = (clean[:, 0] * grid.cols + clean[:, 1]).tolist()
    assert all(o in sets[s] for s, o in zip(state, td["shown_state"].tolist(), strict=True))
    torch.testing.assert_close(td["observation"], grid.observe(td["shown_state"], "coords"))
