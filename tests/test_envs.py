"""The TorchRL GridEnv and the gymnasium GridGymEnv against the tabular SA-MDP tables."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

import neural_samm  # registers neural_samm/Grid-v0
from neural_samm.samdp import (
    MOVES,
    OBSERVATION_MODES,
    GridEnv,
    GridGymEnv,
    GridWorld,
    paper_grid,
    policy_evaluation_dense,
)
from neural_samm.samdp.torch_env import default_reward


def small_grid(**overrides) -> GridWorld:
    spec = dict(rows=3, cols=4, goal=(2, 3), danger=((1, 1),),
                initial=((0, 0, 0.5), (2, 0, 0.3), (0, 3, 0.2)))
    spec.update(overrides)
    return GridWorld(**spec)


def brute_force_move(grid: GridWorld, s: int, direction: int) -> int:
    """The cell reached from s by moving in ``direction`` (walls: stay), by hand."""
    r, c = divmod(s, grid.cols)
    dr, dc = MOVES[direction]
    r2, c2 = r + dr, c + dc
    if not (0 <= r2 < grid.rows and 0 <= c2 < grid.cols):
        return s
    return r2 * grid.cols + c2


def reset_to(env: GridEnv, states: torch.Tensor) -> TensorDict:
    return env.reset(TensorDict({"state": states}, batch_size=env.batch_size), set_state=True)


def one_hot(actions: torch.Tensor) -> torch.Tensor:
    return torch.nn.functional.one_hot(actions, 4).bool()


# ------------------------------------------------------------------ specs
@pytest.mark.parametrize("obs_mode", OBSERVATION_MODES)
@pytest.mark.parametrize("batch_size", [(), (64,)])
@pytest.mark.parametrize("categorical", [False, True])
def test_check_env_specs(obs_mode, batch_size, categorical):
    for grid in (paper_grid(), small_grid(slip=0.3, terminal_goal=True)):
        env = GridEnv(grid, batch_size=batch_size, obs_mode=obs_mode,
                      categorical_action_encoding=categorical, seed=0)
        check_env_specs(env)
        assert env.observation_spec["state"].dtype == torch.int64
        assert env.observation_spec["state"].shape == torch.Size(batch_size)
        td = env.rollout(3)
        S = grid.num_states
        obs_shape = {"index": (), "coords": (2,), "one_hot": (S,),
                     "image": (3, grid.rows, grid.cols)}[obs_mode]
        assert td["observation"].shape == (*batch_size, 3, *obs_shape)
        assert td["next", "reward"].shape == (*batch_size, 3, 1)
        for key in ("done", "terminated", "truncated"):
            assert td["next", key].shape == (*batch_size, 3, 1)
            assert td["next", key].dtype == torch.bool
        action_shape = batch_size if categorical else (*batch_size, 4)
        assert env.action_spec.shape == action_shape


def test_large_grid_observes_on_the_fly():
    grid = GridWorld(rows=50, cols=50, goal=(49, 49), initial=((0, 0, 0.5), (10, 10, 0.5)))
    env = GridEnv(grid, batch_size=(4,), obs_mode="one_hot", seed=0)  # 2500^2 > table limit
    assert env._obs_table is None
    check_env_specs(env)
    td = env.rollout(3)
    assert torch.equal(td["next", "observation"], grid.observe(td["next", "state"], "one_hot"))
    genv = GridGymEnv(grid=grid, obs_mode="one_hot")
    obs, info = genv.reset(seed=0)
    assert genv._obs_table is None and obs.shape == (2500,) and obs[info["state"]] == 1.0


def test_attributes():
    grid = small_grid()
    env = GridEnv(grid)
    assert env.grid is grid
    assert env.action_names == ("up", "down", "left", "right")
    assert torch.equal(env.samdp.next_state, grid.build().next_state)
    expected = torch.zeros(grid.num_states)
    expected[grid.goal_state] = 1.0
    expected[grid.state(1, 1)] = -1.0
    assert torch.equal(env.reward_table, expected)
    assert torch.equal(default_reward(grid), expected)


# ------------------------------------------------------------------ dynamics
@pytest.mark.parametrize("obs_mode", OBSERVATION_MODES)
def test_deterministic_step_matches_tabular(obs_mode):
    grid = small_grid()
    m = grid.build()
    S, A = m.num_states, m.num_actions
    reward = torch.randn(S, generator=torch.Generator().manual_seed(1))
    env = GridEnv(grid, batch_size=(S * A,), obs_mode=obs_mode, reward=reward,
                  categorical_action_encoding=True, seed=0)
    states = torch.arange(S).repeat_interleave(A)
    actions = torch.arange(A).repeat(S)
    td = reset_to(env, states)
    assert torch.equal(td["state"], states)
    assert torch.equal(td["observation"], grid.observe(states, obs_mode))
    td["action"] = actions
    nxt = env.step(td)["next"]
    expected = m.next_state[states, actions, 0]
    assert torch.equal(nxt["state"], expected)
    brute = torch.tensor([brute_force_move(grid, int(s), int(a)) if int(s) != grid.goal_state
                          else grid.goal_state for s, a in zip(states, actions, strict=True)])
    assert torch.equal(nxt["state"], brute)
    assert torch.equal(nxt["observation"], grid.observe(expected, obs_mode))
    assert torch.equal(nxt["reward"].squeeze(-1), reward[states])
    assert torch.equal(nxt["step_count"].squeeze(-1), torch.ones(S * A, dtype=torch.long))


def test_one_hot_actions_match_categorical():
    grid = small_grid()
    m = grid.build()
    S, A = m.num_states, m.num_actions
    env = GridEnv(grid, batch_size=(S * A,), seed=0)
    states = torch.arange(S).repeat_interleave(A)
    actions = torch.arange(A).repeat(S)
    td = reset_to(env, states)
    td["action"] = one_hot(actions)
    assert torch.equal(env.step(td)["next", "state"], m.next_state[states, actions, 0])


def test_one_hot_decoding_fast_path_and_fallbacks():
    env = GridEnv(small_grid(), batch_size=(1000,))
    idx = torch.randint(4, (1000,), generator=torch.Generator().manual_seed(0))
    hot = one_hot(idx)
    assert torch.equal(env._decode_one_hot(hot), idx)
    unaligned = torch.zeros(4001, dtype=torch.bool)[1:].view(1000, 4)  # storage offset 1
    unaligned.copy_(hot)
    assert torch.equal(env._decode_one_hot(unaligned), idx)
    assert torch.equal(env._decode_one_hot(hot.long()), idx)
    assert torch.equal(env._decode_one_hot(hot.float()), idx)
    assert torch.equal(env._decode_one_hot(hot.t().contiguous().t()), idx)  # non-contiguous


def test_one_hot_decoding_matches_argmax_on_any_batch_shape():
    gen = torch.Generator().manual_seed(1)
    for batch_size in ((), (7,), (2, 3)):
        env = GridEnv(small_grid(), batch_size=batch_size)
        n = max(1, torch.Size(batch_size).numel())
        for _ in range(20):
            hot = one_hot(torch.randint(4, (n,), generator=gen))
            hot[torch.rand(n, generator=gen) < 0.2] = False  # all-False rows: argmax 0
            hot = hot.view(*batch_size, 4)
            expected = hot.to(torch.uint8).argmax(-1).reshape(-1)
            assert torch.equal(env._decode_one_hot(hot), expected)
        a = env.rand_action()["action"]  # the fast rand_action's rows decode as argmax too
        assert a.dtype == torch.bool and a.shape == (*batch_size, 4)
        assert torch.equal(env._decode_one_hot(a), a.to(torch.uint8).argmax(-1).reshape(-1))


@pytest.mark.parametrize("obs_mode", OBSERVATION_MODES)
def test_observation_lookup_matches_grid_observe(obs_mode):
    """The table lookups (one integer per row where rows are 1-8 bytes) give grid.observe."""
    gen = torch.Generator().manual_seed(0)
    for grid in (small_grid(), GridWorld(rows=1, cols=2, goal=(0, 1), initial=((0, 0, 1.0),)),
                 paper_grid()):
        for batch_size in ((), (5,), (2, 3)):
            env = GridEnv(grid, batch_size=batch_size, obs_mode=obs_mode)
            assert env._obs_table is not None
            for shape in (batch_size, (grid.num_states,)):
                states = torch.randint(grid.num_states, shape, generator=gen)
                expected = grid.observe(states, obs_mode)
                got = env._observe(states)
                assert got.dtype == expected.dtype and got.shape == expected.shape
                assert got.is_contiguous() and torch.equal(got, expected)
                got.fill_(7)  # a fresh tensor: writing to it leaves the table alone
                assert torch.equal(env._observe(states), expected)


def test_inverse_cdf_sampling_matches_counting():
    """Successors and P0 draws are #{k : cdf[k] <= u}, counted by hand with the same u."""
    from neural_samm.samdp.torch_env import initial_cdf, transition_cdf

    grid = small_grid(slip=0.3, initial=((0, 0, 0.5), (2, 0, 0.25), (0, 3, 0.25)))
    m = grid.build()
    S, A = m.num_states, m.num_actions
    env = GridEnv(grid, batch_size=(S * A * 50,), categorical_action_encoding=True, seed=3)
    states = torch.arange(S).repeat_interleave(A * 50)
    actions = torch.arange(A).repeat_interleave(50).repeat(S)
    td = reset_to(env, states)
    td["action"] = actions
    rng = env._rng.get_state()
    nxt = env.step(td)["next", "state"]
    u = torch.rand((S * A * 50, 1), generator=torch.Generator().set_state(rng))
    cdf = transition_cdf(m.prob).float()[states, actions]  # [N, M]
    k = (cdf <= u).sum(-1)
    assert torch.equal(nxt, m.next_state[states, actions, k])
    support, init = initial_cdf(m.initial)
    rng = env._rng.get_state()
    drawn = env._sample_initial(10_000)
    u = torch.rand((10_000, 1), generator=torch.Generator().set_state(rng))
    assert torch.equal(drawn, support[(init.float() <= u).sum(-1)])
    # the identity behind the one-kernel count, on rows with ties, zeros and exact hits
    prob = torch.rand(200, 6, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    prob[prob < 0.3] = 0.0
    prob[:, 0] += 1e-3
    rows = transition_cdf(prob / prob.sum(-1, keepdim=True)).float()
    u = torch.cat([rows[:, :1], rows[:, 2:3], torch.rand(200, 1), torch.zeros(200, 1)], 1)
    for j in range(u.shape[1]):
        uj = u[:, j:j + 1]
        assert torch.equal(torch.searchsorted(rows, uj, right=True).view(-1),
                           (rows <= uj).sum(-1))


def test_auto_reset_flags_are_distinct_tensors():
    env = GridEnv(small_grid(), batch_size=(16,), max_steps=1, seed=0)
    td = env.rand_action(env.reset())
    _, td = env.step_and_maybe_reset(td)  # every sub-env truncated and reset
    assert bool((td["step_count"] == 0).all())
    flags = [td[k] for k in ("done", "terminated", "truncated")]
    for i, flag in enumerate(flags):
        assert flag.shape == (16, 1) and not bool(flag.any())
        flag.fill_(True)
        assert all(not bool(other.any()) for other in flags[i + 1:])


def test_max_steps_can_be_changed_and_is_validated():
    env = GridEnv(small_grid(), batch_size=(3,), max_steps=5, seed=0)
    env.max_steps = 2
    trunc = env.rollout(4, break_when_any_done=False)["next", "truncated"].squeeze(-1)
    assert torch.equal(trunc, torch.tensor([False, True, False, True]).expand(3, 4))
    env.max_steps = None
    assert not bool(env.rollout(150)["next", "done"].any())
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="max_steps"):
            env.max_steps = bad
    assert env.max_steps is None


def test_rand_action_is_uniform_and_in_spec():
    for categorical in (False, True):
        env = GridEnv(small_grid(), batch_size=(40_000,), categorical_action_encoding=categorical)
        torch.manual_seed(0)
        a = env.rand_action()["action"]
        assert env.action_spec.is_in(a)
        idx = a if categorical else a.float().argmax(-1)
        freq = torch.bincount(idx, minlength=4).double() / 40_000
        assert bool(((freq - 0.25).abs() < 5 * (0.25 * 0.75 / 40_000) ** 0.5).all())


def test_type_checked_path_gives_same_rollout():
    grid = small_grid(slip=0.3, terminal_goal=True)
    outs = []
    for checks in (False, True):
        env = GridEnv(grid, batch_size=(16,), max_steps=6, seed=4)
        env.run_type_checks = checks
        torch.manual_seed(0)
        outs.append(env.rollout(20, break_when_any_done=False))
    assert (outs[0] == outs[1]).all()


def test_transition_cdf_never_picks_padding():
    from neural_samm.samdp.torch_env import transition_cdf

    prob = torch.tensor([[[0.5, 0.5, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0],
                          [0.2, 0.3, 0.5, 0.0], [0.1, 0.2, 0.3, 0.4]]], dtype=torch.float64)
    cdf = transition_cdf(prob).float()  # float32, as GridEnv uses it
    u = torch.cat([(torch.arange(100_000) + 0.5) / 100_000,
                   torch.tensor([0.0, 1 - 2 ** -24])]).view(-1, 1, 1, 1)
    m = (cdf <= u).sum(-1)  # [U, 1, 4]
    counts = torch.stack([(m == k).double().mean(0) for k in range(4)], -1)  # [1, 4, 4]
    assert torch.allclose(counts, prob, atol=1e-4)
    assert bool((prob.expand_as(counts).gather(-1, m.max(0).values.unsqueeze(-1)) > 0).all())


def test_slippery_frequencies_match_prob():
    grid = small_grid(slip=0.3)
    m = grid.build()
    S, A = m.num_states, m.num_actions
    n = 3000  # samples per (s, a)
    env = GridEnv(grid, batch_size=(S * A * n,), categorical_action_encoding=True, seed=3)
    states = torch.arange(S).repeat_interleave(A * n)
    actions = torch.arange(A).repeat_interleave(n).repeat(S)
    td = reset_to(env, states)
    td["action"] = actions
    nxt = env.step(td)["next", "state"]
    counts = torch.zeros(S, A, S, dtype=torch.float64)
    counts.index_put_((states, actions, nxt), torch.ones(nxt.shape, dtype=torch.float64),
                      accumulate=True)
    freq = counts / n
    P = m.dense_transitions()  # [S, A, S], independent of the env's cumulative tables
    tol = 5 * torch.sqrt(P * (1 - P) / n) + 1e-12
    assert bool(((freq - P).abs() <= tol).all())
    assert bool((freq[P == 0] == 0).all())  # never an impossible successor
    # slip outcomes: intended move with 1 - slip, each other direction with slip / 3
    s = grid.state(1, 2)
    for a in range(A):
        p_hand = torch.zeros(S, dtype=torch.float64)
        for d in range(A):
            p_hand[brute_force_move(grid, s, d)] += 0.7 if d == a else 0.1
        assert torch.allclose(P[s, a], p_hand)


def test_initial_distribution_matches_p0():
    grid = small_grid()
    n = 60_000
    env = GridEnv(grid, batch_size=(n,), seed=5)
    s = env.reset()["state"]
    freq = torch.bincount(s, minlength=grid.num_states).double() / n
    p0 = grid.build().initial
    tol = 5 * torch.sqrt(p0 * (1 - p0) / n) + 1e-12
    assert bool(((freq - p0).abs() <= tol).all())


def test_rewards_are_state_rewards_along_rollout():
    grid = small_grid(slip=0.2, terminal_goal=True)
    reward = torch.arange(grid.num_states, dtype=torch.float32) / 7 - 0.5
    env = GridEnv(grid, batch_size=(32,), reward=reward, max_steps=7, seed=0)
    torch.manual_seed(0)
    td = env.rollout(40, break_when_any_done=False)
    assert torch.equal(td["next", "reward"].squeeze(-1), reward[td["state"]])
    assert bool(td["next", "done"].any())  # resets happened along the way
    # the state moved along the tabular support at every step, reset or not
    P = env.samdp.dense_transitions()
    a = td["action"].float().argmax(-1)
    not_done = ~td["next", "done"].squeeze(-1)
    p = P[td["state"], a, td["next", "state"]]
    assert bool((p[not_done] > 0).all())


def test_discounted_return_matches_policy_evaluation():
    """Monte Carlo returns of the uniform policy equal the exact tabular value (terminal goal)."""
    grid = small_grid(slip=0.2, terminal_goal=True)
    m = grid.build()
    n, T = 20_000, 60
    env = GridEnv(grid, batch_size=(n,), max_steps=T, seed=11)
    torch.manual_seed(11)
    td = env.rollout(T, break_when_any_done=False)
    r = td["next", "reward"].squeeze(-1).double()  # [n, T]
    done = td["next", "done"].squeeze(-1)
    alive = torch.ones_like(done)
    alive[:, 1:] = ~(done.cumsum(1)[:, :-1] > 0)  # steps of the first episode
    ret = (r * alive * m.gamma ** torch.arange(T, dtype=torch.float64)).sum(1)
    pi = torch.full((m.num_states, 4), 0.25, dtype=torch.float64)
    exact = policy_evaluation_dense(m, pi, env.reward_table.double()).value
    assert abs(float(ret.mean()) - exact) < 5 * float(ret.std()) / n ** 0.5 + m.gamma ** T


# ------------------------------------------------------------------ episodes
def test_terminated_after_goal_reward():
    grid = GridWorld(rows=1, cols=3, goal=(0, 2), initial=((0, 1, 1.0),), terminal_goal=True)
    env = GridEnv(grid, categorical_action_encoding=True, seed=0)
    td = env.reset()
    assert int(td["state"]) == 1
    td["action"] = torch.tensor(3)  # right, into the goal
    td = env.step(td)
    assert int(td["next", "state"]) == 2 and not bool(td["next", "done"])
    assert float(td["next", "reward"]) == 0.0
    td = td["next"].clone()
    td["action"] = torch.tensor(2)
    td = env.step(td)
    assert bool(td["next", "terminated"]) and bool(td["next", "done"])
    assert not bool(td["next", "truncated"])
    assert float(td["next", "reward"]) == 1.0  # R(goal), received on the goal


def test_truncated_at_max_steps():
    env = GridEnv(small_grid(), batch_size=(5,), max_steps=4, seed=0)
    td = env.rollout(9, break_when_any_done=False)
    trunc = td["next", "truncated"].squeeze(-1)
    expected = torch.tensor([False, False, False, True] * 2 + [False]).expand(5, 9)
    assert torch.equal(trunc, expected)
    assert torch.equal(td["next", "done"].squeeze(-1), expected)
    assert not bool(td["next", "terminated"].any())
    assert torch.equal(td["step_count"][0].squeeze(-1), torch.tensor([0, 1, 2, 3] * 2 + [0]))
    env = GridEnv(small_grid(), batch_size=(5,), max_steps=None, seed=0)
    assert not bool(env.rollout(150)["next", "done"].any())


def test_partial_reset_only_resets_masked():
    grid = small_grid(slip=0.3)
    env = GridEnv(grid, batch_size=(8,), seed=0)
    start = torch.tensor([5, 6, 7, 8, 9, 10, 1, 2])
    td = reset_to(env, start)
    for _ in range(3):
        td = env.rand_action(td)
        td = env.step(td)["next"].clone()
    before = td.clone()
    mask = torch.tensor([True, False, True, False, False, True, False, False]).unsqueeze(-1)
    td["_reset"] = mask
    out = env.reset(td)
    keep = ~mask.squeeze(-1)
    assert torch.equal(out["state"][keep], before["state"][keep])
    assert torch.equal(out["step_count"][keep], before["step_count"][keep])
    assert torch.equal(out["observation"][keep], before["observation"][keep])
    assert bool((out["step_count"][~keep] == 0).all())
    support = set(grid.build().initial.nonzero().squeeze(1).tolist())
    assert set(out["state"][~keep].tolist()) <= support
    assert torch.equal(out["observation"], grid.observe(out["state"], "coords"))


@pytest.mark.parametrize("transformed", [False, True])
def test_rollout_auto_reset_continuity(transformed):
    """Sub-envs that are not done carry on; done ones restart from P0 (plain and transformed)."""
    from torchrl.envs import RewardSum, TransformedEnv

    grid = small_grid(slip=0.3, terminal_goal=True)
    env = GridEnv(grid, batch_size=(32,), max_steps=5, seed=2)
    if transformed:
        env = TransformedEnv(env, RewardSum())
    torch.manual_seed(1)
    td = env.rollout(25, break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)[:, :-1]
    carried = td["next", "state"][:, :-1]
    now = td["state"][:, 1:]
    assert torch.equal(now[~done], carried[~done])
    assert torch.equal(td["step_count"][:, 1:].squeeze(-1)[~done],
                       td["next", "step_count"][:, :-1].squeeze(-1)[~done])
    support = set(grid.build().initial.nonzero().squeeze(1).tolist())
    assert done.any() and set(now[done].tolist()) <= support
    assert bool((td["step_count"][:, 1:].squeeze(-1)[done] == 0).all())
    assert torch.equal(td["observation"], grid.observe(td["state"], "coords"))


def test_fast_maybe_reset_equals_generic_reset():
    grid = small_grid(slip=0.3, terminal_goal=True)
    envs = [GridEnv(grid, batch_size=(64,), max_steps=5, seed=7) for _ in range(2)]
    tds = [e.reset() for e in envs]
    gen = torch.Generator().manual_seed(0)
    resets = 0
    for _ in range(12):
        a = one_hot(torch.randint(4, (64,), generator=gen))
        nxt = []
        for e, td in zip(envs, tds, strict=True):
            td["action"] = a
            nxt.append(e.step(td)["next"].clone())
        resets += int(nxt[0]["done"].sum())
        fast = envs[0].maybe_reset(nxt[0])
        slow = super(GridEnv, envs[1]).maybe_reset(nxt[1])
        for key in ("state", "observation", "step_count", "done", "terminated", "truncated"):
            assert torch.equal(fast[key], slow[key]), key
        tds = [fast, slow]
    assert resets > 64  # truncations at step 5 and 10, plus goals


def test_reset_to_given_states():
    env = GridEnv(small_grid(), batch_size=(4,), obs_mode="one_hot")
    states = torch.tensor([3, 0, 11, 6])
    td = reset_to(env, states)
    assert torch.equal(td["state"], states)
    assert torch.equal(td["observation"], small_grid().observe(states, "one_hot"))
    with pytest.raises(ValueError, match="state"):
        reset_to(env, torch.tensor([0, 1, 2, 12]))


def test_seeding_is_reproducible():
    grid = small_grid(slip=0.4)
    actions = one_hot(torch.randint(4, (20, 16), generator=torch.Generator().manual_seed(0)))

    def run(seed):
        env = GridEnv(grid, batch_size=(16,), seed=seed)
        td, states = env.reset(), []
        for t in range(20):
            td["action"] = actions[t]
            _, td = env.step_and_maybe_reset(td)
            states.append(td["state"].clone())
        return torch.stack(states)

    assert torch.equal(run(1), run(1))
    assert not torch.equal(run(1), run(2))
    env = GridEnv(grid, batch_size=(16,), seed=1)
    first = env.reset()["state"]
    env.set_seed(1)
    assert torch.equal(env.reset()["state"], first)


def test_collector_over_grid_env():
    env = GridEnv(small_grid(terminal_goal=True), batch_size=(16,), max_steps=10, seed=0)
    collector = Collector(env, None, frames_per_batch=160, total_frames=320,
                          auto_register_policy_transforms=False)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    for b in batches:
        assert b.numel() == 160
        assert torch.equal(b["next", "reward"].squeeze(-1), env.reward_table[b["state"]])


# ------------------------------------------------------------------ gymnasium
@pytest.mark.parametrize("obs_mode", OBSERVATION_MODES)
def test_gym_env_matches_tabular_replay(obs_mode):
    spec = dict(rows=3, cols=4, goal=(2, 3), danger=((1, 1),), initial=((0, 0, 1.0),))
    env = GridGymEnv(**spec, obs_mode=obs_mode, max_steps=None, reward_timing="departure")
    grid, m = env.grid, env.samdp
    assert grid.terminal_goal
    actions = np.random.default_rng(0).integers(0, 4, 200)
    obs, info = env.reset(seed=0)
    s = grid.state(0, 0)
    tenv = GridEnv(grid, categorical_action_encoding=True, obs_mode=obs_mode, max_steps=None,
                   seed=0)
    td = tenv.reset()
    for a in actions:
        assert info["state"] == s == int(td["state"])
        expected_obs = grid.observe(torch.tensor(s), obs_mode)
        if obs_mode == "index":
            assert obs == s
        else:
            assert np.array_equal(obs, expected_obs.numpy())
        assert env.observation_space.contains(obs)
        obs, r, terminated, truncated, info = env.step(int(a))
        td["action"] = torch.tensor(int(a))
        td = tenv.step(td)["next"].clone()
        assert r == float(env.reward_table[s]) == float(td["reward"])
        assert terminated == (s == grid.goal_state) == bool(td["terminated"])
        assert not truncated
        if terminated:
            break
        assert brute_force_move(grid, s, int(a)) == int(m.next_state[s, a, 0])
        s = int(m.next_state[s, a, 0])
    else:
        pytest.fail("the random walk never reached the goal")


def test_gym_env_goal_terminates_and_truncates():
    corridor = dict(rows=1, cols=3, goal=(0, 2), initial=((0, 1, 1.0),), obs_mode="index")
    env = GridGymEnv(**corridor)  # arrival: the step onto the goal pays it and ends
    assert env.reset(seed=0)[0] == 1
    obs, r, term, trunc, info = env.step(3)
    assert (obs, r, term, trunc, info["state"]) == (2, 1.0, True, False, 2)
    env = GridGymEnv(**corridor, reward_timing="departure")  # the tabular convention
    obs, _ = env.reset(seed=0)
    assert obs == 1
    obs, r, term, trunc, info = env.step(3)
    assert (obs, r, term, trunc, info["state"]) == (2, 0.0, False, False, 2)
    obs, r, term, trunc, _ = env.step(0)
    assert (r, term, trunc) == (1.0, True, False)
    start_on_goal = GridGymEnv(**{**corridor, "initial": ((0, 2, 1.0),)})
    start_on_goal.reset(seed=0)
    assert start_on_goal.step(0)[1:3] == (1.0, True)  # pays R(goal) and ends at once
    env = GridGymEnv(rows=1, cols=3, goal=(0, 2), initial=((0, 0, 1.0),), max_steps=3)
    env.reset(seed=0)
    flags = [env.step(2)[3] for _ in range(3)]  # left into the wall
    assert flags == [False, False, True]


def test_gym_env_default_is_paper_grid_and_reproducible():
    env = GridGymEnv()
    assert env.grid == paper_grid(terminal_goal=True)
    env = GridGymEnv(slip=0.5)

    def run(seed):
        _, info = env.reset(seed=seed)
        states = [info["state"]]
        for a in [0, 1, 2, 3] * 10:
            *_, info = env.step(a)
            states.append(info["state"])
        return states

    assert run(3) == run(3)
    assert run(3) != run(4)


def test_gym_env_initial_distribution():
    env = GridGymEnv()  # paper P0: (0,0) 0.4, (0,4), (4,0), (2,0) 0.2 each
    env.reset(seed=0)
    n = 4000
    counts = np.bincount([env.reset()[1]["state"] for _ in range(n)], minlength=25)
    p0 = env.samdp.initial.numpy()
    assert np.all(np.abs(counts / n - p0) <= 5 * np.sqrt(p0 * (1 - p0) / n) + 1e-12)


def test_gymnasium_make_and_check_env():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("neural_samm/Grid-v0", rows=4, cols=4, goal=(3, 3),
                         initial=((0, 0, 1.0),))
    obs, info = env.reset(seed=0)
    assert info["state"] == 0 and np.array_equal(obs, np.zeros(2, np.float32))
    assert env.unwrapped.action_names == ("up", "down", "left", "right")
    assert env.unwrapped.grid.rows == 4 and env.unwrapped.grid.terminal_goal
    for obs_mode in OBSERVATION_MODES:
        check_env(GridGymEnv(obs_mode=obs_mode, slip=0.1, render_mode="ansi"),
                  skip_render_check=False)
    text = GridGymEnv(render_mode="ansi")
    text.reset(seed=0)
    picture = text.render()
    assert picture.count("G") == 1 and picture.count("X") == 3 and picture.count("A") == 1
    neural_samm.samdp.register_envs()  # idempotent
    assert env.spec.max_episode_steps == 100  # TimeLimit truncates, and says so
    obs, _ = env.reset(seed=0)
    for t in range(1, 101):
        obs, _, terminated, truncated, _ = env.step(0)  # up from the top row: stays put
        assert not terminated and truncated == (t == 100)
    short = gymnasium.make("neural_samm/Grid-v0", max_episode_steps=3)
    short.reset(seed=0)
    assert [short.step(0)[3] for _ in range(3)] == [False, False, True]


def test_rgb_array_render_draws_the_grid_the_goal_the_danger_and_the_agent():
    from gymnasium.utils.env_checker import check_env

    env = GridGymEnv(render_mode="rgb_array")
    check_env(env, skip_render_check=False)
    env.reset(seed=0, options={"state": 0})
    frame = env.render()
    g = env.grid
    assert frame.shape == (g.rows * 16, g.cols * 16, 3) and frame.dtype == np.uint8

    def colour(r, c):  # the middle pixel of a cell
        return tuple(frame[r * 16 + 8, c * 16 + 8])

    assert colour(0, 0) == (31, 119, 180)  # the agent
    assert colour(*g.goal) == (44, 160, 44)
    assert all(colour(*d) == (214, 39, 40) for d in g.danger)
    state = env.step(3)[4]["state"]  # right (or a slip)
    frame = env.render()
    r, c = divmod(state, g.cols)
    assert colour(r, c) == (31, 119, 180)
    assert state == 0 or colour(0, 0) == (235, 235, 235)


def test_sync_vector_env():
    vec = gymnasium.vector.SyncVectorEnv([lambda: GridGymEnv(obs_mode="coords")] * 4)
    obs, info = vec.reset(seed=0)
    assert obs.shape == (4, 2)
    obs, r, _, _, info = vec.step(np.array([1, 1, 3, 3]))
    assert r.shape == (4,)
    st = info["state"]
    assert np.array_equal(obs, np.stack([st // 5, st % 5], 1).astype(np.float32))


# ------------------------------------------------------------------ errors
def test_bad_arguments_raise_value_error():
    grid = small_grid()
    with pytest.raises(ValueError, match=r"obs_mode.*index, coords, one_hot, image"):
        GridEnv(grid, obs_mode="pixels")
    with pytest.raises(ValueError, match=r"reward must be a per-state reward \[S\]=\[12\]"):
        GridEnv(grid, reward=torch.zeros(11))
    with pytest.raises(ValueError, match="max_steps"):
        GridEnv(grid, max_steps=0)
    with pytest.raises(ValueError, match="grid"):
        GridEnv("not a grid")
    with pytest.raises(ValueError, match="obs_mode"):
        GridGymEnv(obs_mode="rgb")
    with pytest.raises(ValueError, match="reward"):
        GridGymEnv(reward=np.zeros((5, 5)))
    with pytest.raises(ValueError, match="render_mode"):
        GridGymEnv(render_mode="human")
    with pytest.raises(ValueError, match=r"GridWorld\.slip"):
        GridGymEnv(slip=1.5)
    with pytest.raises(ValueError, match="action"):
        env = GridGymEnv()
        env.reset(seed=0)
        env.step(4)


def test_gym_make_ends_on_arrival_with_the_goal_reward():
    # issue 14's check: down 5 and right 3 reach the goal; that step pays R(goal) and ends
    env = gymnasium.make("neural_samm/Grid-v0", rows=6, cols=4, goal=[5, 3], danger=(),
                         initial=((0, 0, 1.0),), slip=0.0)
    env.reset(seed=0)
    steps = [env.step(a) for a in [1] * 5 + [3] * 3]
    assert [s[1] for s in steps] == [0.0] * 7 + [1.0]
    assert [s[2] for s in steps] == [False] * 7 + [True]
    assert steps[-1][4]["state"] == 23


@pytest.mark.parametrize("timing", ["arrival", "departure"])
def test_gym_returns_match_the_tabular_values_under_each_timing(timing):
    # Monte-Carlo discounted returns of a fixed stochastic policy on a slippery grid against
    # exact policy evaluation: V(s0) (departure) and (V(s0) - R(s0)) / gamma (arrival)
    from gymnasium.utils.env_checker import check_env

    spec = dict(rows=3, cols=4, goal=(2, 3), danger=((1, 1), (0, 2)), initial=((1, 0, 1.0),),
                slip=0.2)
    env = GridGymEnv(**spec, obs_mode="index", max_steps=None, reward_timing=timing)
    check_env(GridGymEnv(**spec, reward_timing=timing), skip_render_check=True)
    m, r = env.samdp, torch.as_tensor(env.reward_table)
    rng = np.random.default_rng(0)
    policy = torch.as_tensor(rng.dirichlet(np.ones(4), size=m.num_states))
    v = policy_evaluation_dense(m, policy, r).v
    s0 = env.grid.state(1, 0)
    expected = float(v[s0]) if timing == "departure" else float((v[s0] - r[s0]) / m.gamma)
    env.reset(seed=1)
    cdf = np.cumsum(policy.numpy(), axis=1)  # inverse-CDF draws: rng.choice(p=) costs 80 us
    returns = []
    for _ in range(3000):
        s, _ = env.reset()
        g, disc, done = 0.0, 1.0, False
        while not done:
            a = min(int(np.searchsorted(cdf[s], rng.random(), side="right")), 3)
            s, rew, done, _, _ = env.step(a)
            g += disc * rew
            disc *= m.gamma
        returns.append(g)
    se = np.std(returns) / np.sqrt(len(returns))
    assert abs(np.mean(returns) - expected) <= 4 * se + 1e-9, (np.mean(returns), expected)


def test_torchrl_env_ends_on_arrival_with_the_goal_reward_and_passes_the_spec_check():
    # the gym check above, on the batched TorchRL env with reward_timing="arrival"
    grid = GridWorld(rows=6, cols=4, goal=(5, 3), initial=((0, 0, 1.0),), slip=0.0,
                     terminal_goal=True)
    env = GridEnv(grid, batch_size=(2,), obs_mode="index", categorical_action_encoding=True,
                  reward_timing="arrival", max_steps=None, seed=0)
    check_env_specs(env)
    td = env.reset()
    rewards, done = [], []
    for a in [1] * 5 + [3] * 3:
        td["action"] = torch.full((2,), a, dtype=torch.int64)
        td = env.step(td)["next"]
        rewards.append(td["reward"][0, 0].item())
        done.append(bool(td["terminated"][0, 0]))
    assert rewards == [0.0] * 7 + [1.0] and done == [False] * 7 + [True]
    assert int(td["state"][0]) == grid.goal_state
    with pytest.raises(ValueError, match="reward_timing"):
        GridEnv(grid, reward_timing="later")


@pytest.mark.parametrize("timing", ["arrival", "departure"])
def test_torchrl_returns_match_the_tabular_values_under_each_timing(timing):
    # Monte-Carlo discounted returns of a fixed stochastic policy in 4096 parallel episodes
    # against exact policy evaluation: V(s0) (departure), (V(s0) - R(s0)) / gamma (arrival)
    grid = GridWorld(rows=3, cols=4, goal=(2, 3), danger=((1, 1), (0, 2)),
                     initial=((1, 0, 1.0),), slip=0.2, terminal_goal=True)
    B = 4096
    env = GridEnv(grid, batch_size=(B,), obs_mode="index", categorical_action_encoding=True,
                  reward_timing=timing, max_steps=None, seed=3)
    m, r = env.samdp, env.reward_table.double()
    gen = torch.Generator().manual_seed(0)
    draws = -torch.rand(m.num_states, 4, generator=gen, dtype=torch.float64).log()
    policy = draws / draws.sum(1, keepdim=True)  # Dirichlet(1, 1, 1, 1) rows, seeded
    v = policy_evaluation_dense(m, policy, r).v
    s0 = grid.state(1, 0)
    expected = float(v[s0]) if timing == "departure" else float((v[s0] - r[s0]) / m.gamma)
    td = env.reset()
    g = torch.zeros(B, dtype=torch.float64)
    disc, alive = 1.0, torch.ones(B, dtype=torch.bool)
    for _ in range(400):  # gamma^400 is negligible; episodes end at the goal
        td["action"] = torch.multinomial(policy[td["state"]], 1, generator=gen).squeeze(1)
        nxt = env.step(td)["next"]
        g += disc * nxt["reward"][:, 0].double() * alive
        alive &= ~nxt["terminated"][:, 0]
        disc *= m.gamma
        td = nxt.select("observation", "state", "step_count", "done", "terminated",
                        "truncated")
        if not alive.any():
            break
    se = float(g.std() / B ** 0.5)
    assert abs(float(g.mean()) - expected) <= 4 * se + 1e-6, (float(g.mean()), expected)


def test_record_video_records_an_episode(tmp_path):
    """gymnasium's RecordVideo (moviepy, a dev dependency) on the rgb_array render: walking
    down then right to the goal ends the episode on arrival and leaves one video whose
    frames are the start and every step (9 frames on the 5x5 grid from (0, 0))."""
    from gymnasium.wrappers import RecordVideo
    from moviepy import VideoFileClip

    env = gymnasium.make("neural_samm/Grid-v0", render_mode="rgb_array",
                         initial=((0, 0, 1.0),), danger=())
    env = RecordVideo(env, video_folder=str(tmp_path / "video"), episode_trigger=lambda e: e == 0,
                      disable_logger=True)
    env.reset(seed=0)
    ends = [env.step(a)[2] for a in [1] * 4 + [3] * 4]  # down x4, right x4
    assert ends == [False] * 7 + [True]  # terminated on arrival at the goal
    env.close()
    (video,) = (tmp_path / "video").glob("*.mp4")
    clip = VideoFileClip(str(video))
    try:
        assert clip.size == [5 * 16, 5 * 16]
        assert round(clip.duration * clip.fps) == 9
    finally:
        clip.close()
