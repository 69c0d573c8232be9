"""Randomness (neural_samm.rng): a generator argument beside every seed, the rule that a
generator wins, and no change to torch's global RNG by any public entry point."""

import numpy as np
import pytest
import torch

from neural_samm.adversaries import UniformSetAttack, make_adversary
from neural_samm.adversaries.ball_attacks import EpsBallAttack
from neural_samm.data import sample_demonstrations
from neural_samm.features.learned import MLPEncoder
from neural_samm.features.pretrain import pretrain
from neural_samm.irl import samm_irl
from neural_samm.irl.samm import initial_policy
from neural_samm.rl import best_response, sarsa
from neural_samm.rl.deep import DQNConfig, train_dqn
from neural_samm.rng import child_seed, isolated, numpy_rng, resolve
from neural_samm.samdp import GridEnv, paper_grid, random_grid
from neural_samm.samdp.objectworld import random_objectworld

GRID = paper_grid()
M = GRID.build()
R = torch.linspace(-1, 1, M.num_states, dtype=torch.float64)
UNIFORM = torch.full((M.num_states, M.num_actions), 1.0 / M.num_actions, dtype=torch.float64)


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_resolve_rule():
    g = _gen(5)
    assert resolve(0, g) is g  # a generator wins over the seed
    a, b = resolve(7), resolve(7)
    assert torch.equal(torch.rand(4, generator=a), torch.rand(4, generator=b))
    assert torch.equal(torch.rand(3, generator=resolve(7)), torch.rand(3, generator=_gen(7)))
    for bad in (-1, True, 1.5, "3"):
        with pytest.raises(ValueError, match="seed must be an int >= 0"):
            resolve(bad)
    with pytest.raises(TypeError, match=r"torch\.Generator"):
        resolve(0, np.random.default_rng(0))
    # a child seed advances its generator; numpy generators follow the same rule
    g = _gen(1)
    first, second = child_seed(g), child_seed(g)
    assert first != second and 0 <= first < 2**63
    assert numpy_rng(3).integers(1 << 30) == np.random.default_rng(3).integers(1 << 30)
    x, y = numpy_rng(0, _gen(2)).random(), numpy_rng(0, _gen(2)).random()
    assert x == y and x != np.random.default_rng(0).random()


def test_isolated_restores_the_callers_rng():
    torch.manual_seed(123)
    state = torch.get_rng_state()
    with isolated(9):
        inside = torch.rand(3)
    assert torch.equal(torch.get_rng_state(), state)
    with isolated(9):
        assert torch.equal(torch.rand(3), inside)  # the same seed, the same draws
    torch.manual_seed(9)
    assert torch.equal(torch.rand(3), inside)  # isolated(s) draws what manual_seed(s) would


@pytest.mark.parametrize("seed", [0, 3, 11])
def test_seed_equals_generator_seeded_alike(seed):
    """``seed=s`` is shorthand for ``generator=torch.Generator().manual_seed(s)``."""
    kw = dict(episodes=16, max_steps=12)
    a = sample_demonstrations(M, UNIFORM, episodes=16, max_steps=12, seed=seed)
    b = sample_demonstrations(M, UNIFORM, **kw, generator=_gen(seed))
    assert torch.equal(a.state, b.state) and torch.equal(a.action, b.action)
    assert random_grid(7, 6, 3, seed) == random_grid(7, 6, 3, generator=_gen(seed))
    assert random_objectworld(6, 6, 4, seed=seed) == random_objectworld(6, 6, 4,
                                                                       generator=_gen(seed))
    assert torch.equal(initial_policy(M, seed=seed), initial_policy(M, generator=_gen(seed)))
    ua = UniformSetAttack(GRID, "index", seed=seed)
    ub = UniformSetAttack(GRID, "index", generator=_gen(seed))
    states = torch.arange(M.num_states).repeat(4)
    assert torch.equal(ua.shown_states(states), ub.shown_states(states))


def test_a_generator_chains_calls():
    g = _gen(0)
    first = sample_demonstrations(M, UNIFORM, episodes=8, max_steps=10, generator=g)
    second = sample_demonstrations(M, UNIFORM, episodes=8, max_steps=10, generator=g)
    assert not torch.equal(first.state, second.state)  # g advanced
    g = _gen(0)
    again = sample_demonstrations(M, UNIFORM, episodes=8, max_steps=10, generator=g)
    assert torch.equal(again.state, first.state)  # the chain replays from the same start
    with pytest.raises(ValueError, match="seed= or generator="):
        sample_demonstrations(M, UNIFORM, episodes=8, max_steps=10)
    with pytest.raises(ValueError, match="seed= or generator="):
        random_grid(5, 5, 2)


def test_attack_generator_is_shared_and_advanced():
    g = _gen(4)
    attack = EpsBallAttack(0.1, generator=g)
    assert attack.generator is g
    obs = torch.zeros(5, 4)
    a = attack.perturb(obs).observation
    b = EpsBallAttack(0.1, generator=_gen(4)).perturb(obs).observation
    assert torch.equal(a, b)


def test_encoders_and_pretraining_take_a_generator():
    x = torch.rand(6, 2)
    e1 = MLPEncoder(2, 3, hidden=(8,), generator=_gen(1))
    e2 = MLPEncoder(2, 3, hidden=(8,), generator=_gen(1))
    e3 = MLPEncoder(2, 3, hidden=(8,), generator=_gen(2))
    assert torch.equal(e1(x), e2(x)) and not torch.equal(e1(x), e3(x))
    obs = torch.rand(40, 2)
    r1 = pretrain(e1, "autoencoder", obs, steps=5, batch_size=8, generator=_gen(3))
    r2 = pretrain(e2, "autoencoder", obs, steps=5, batch_size=8, generator=_gen(3))
    assert torch.equal(r1.losses, r2.losses)


def test_solvers_take_a_generator():
    kernel = make_adversary("uniform").attack(M)
    a, b, c = (best_response(M, R, kernel, restarts=3, steps=20, generator=_gen(s))
               for s in (2, 2, 3))
    assert torch.equal(a.policy, b.policy)
    assert a.restarts[2] != c.restarts[2]  # the random start differs with the generator
    # the deterministic starts (greedy clean policy, near-uniform) do not depend on it
    assert a.restarts[0] == c.restarts[0]
    s1, s2, s3 = (sarsa(M, R, kernel, episodes=20, generator=_gen(s)) for s in (5, 5, 6))
    assert torch.equal(s1.q, s2.q) and not torch.equal(s1.q, s3.q)
    # samm_irl: pi^(0), the restarts and the samples all come from the generator
    phi = torch.eye(M.num_states, dtype=torch.float64)[:, :5]
    mu = phi.mean(0) / (1 - M.gamma)
    kw = dict(adversary_kernel=kernel, iterations=3, expectations="sampled", episodes=20,
              max_steps=10)
    w1, w2, w3 = (samm_irl(M, phi, mu, **kw, generator=_gen(s)).w for s in (1, 1, 2))
    assert torch.equal(w1, w2) and not torch.equal(w1, w3)


def _global_rng_untouched(fn) -> None:
    torch.manual_seed(2024)
    before = torch.get_rng_state()
    fn()
    assert torch.equal(torch.get_rng_state(), before), "the global RNG was changed"


def test_public_entry_points_leave_the_global_rng_alone():
    phi = torch.eye(M.num_states, dtype=torch.float64)[:, :5]
    mu = phi.mean(0) / (1 - M.gamma)
    _global_rng_untouched(lambda: sample_demonstrations(M, UNIFORM, episodes=4, max_steps=5,
                                                        seed=0))
    _global_rng_untouched(lambda: MLPEncoder(2, 3, seed=1))
    _global_rng_untouched(lambda: samm_irl(M, phi, mu, iterations=2, seed=1))
    _global_rng_untouched(lambda: best_response(M, torch.ones(M.num_states), None, seed=0))


def test_train_dqn_leaves_the_global_rng_alone():
    cfg = DQNConfig.grid(frames=768, init_random_frames=256, checkpoint_every=None,
                         updates_per_batch=2, eps_frames=256, seed=2, select_every=0)
    env_fn = lambda: GridEnv(GRID, batch_size=(8,), obs_mode="coords", seed=2)  # noqa: E731
    results = []
    for pre in (0, 1):
        torch.manual_seed(pre)  # whatever the caller's RNG holds, the run is the same
        before = torch.get_rng_state()
        results.append(train_dqn(env_fn, cfg, progress=False))
        assert torch.equal(torch.get_rng_state(), before)
    a, b = (r.q_network.state_dict() for r in results)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_job_leaves_the_global_rng_alone():
    from neural_samm.config import ExperimentConfig
    from neural_samm.jobs.build import build_problem
    from neural_samm.jobs.pipeline import run_experiment

    cfg = ExperimentConfig().replace(irl=ExperimentConfig().irl.replace(iterations=2))
    problem = build_problem(cfg)
    outcomes = []
    for pre in (0, 1):
        torch.manual_seed(pre)
        before = torch.get_rng_state()
        outcomes.append(run_experiment(problem, "uniform", "samm", cfg.irl, cfg.demos,
                                       seed=cfg.seed))
        assert torch.equal(torch.get_rng_state(), before)
    assert torch.equal(outcomes[0].w, outcomes[1].w)
