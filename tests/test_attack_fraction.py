"""``dqn.attack_fraction``: the training adversary on a random share of the observations
(:class:`~neural_samm.adversaries.intermittent.IntermittentAttack`).

Every check recomputes the expected output independently: the Bernoulli choices from a
fresh generator with the same seed, the attacked rows from a fresh copy of the inner attack
applied to those rows alone.
"""

from __future__ import annotations

import math

import pytest
import torch

from neural_samm.adversaries import make_adversary
from neural_samm.adversaries.ball_attacks import EpsBallAttack
from neural_samm.adversaries.env_attacks import NoAttack, UniformSetAttack
from neural_samm.adversaries.intermittent import IntermittentAttack, with_attack_fraction
from neural_samm.config import ConfigError, parse_config
from neural_samm.rl.deep import DQNConfig, train_dqn
from neural_samm.rl.deep.checkpoint import CHECKPOINT_NAME, load_checkpoint
from neural_samm.rl.deep.learner import generators_of
from neural_samm.samdp import paper_grid
from neural_samm.samdp.torch_env import GridEnv

GRID = paper_grid()


def _choices(batch, fraction, seed):
    return torch.rand(batch, generator=torch.Generator().manual_seed(seed),
                      dtype=torch.float64) < fraction


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("batch", [(2000,), (40, 50)])
def test_ball_attack_on_a_fraction_matches_an_independent_recomputation(seed, batch):
    obs = torch.randn(*batch, 4, generator=torch.Generator().manual_seed(10 + seed))
    fraction = 0.3
    wrapped = IntermittentAttack(EpsBallAttack(0.1, seed=7), fraction, seed=seed)
    out = wrapped.perturb(obs)
    chosen = _choices(batch, fraction, seed)
    # the attacked rows: a fresh inner attack on those rows alone
    expected = obs.clone()
    expected[chosen] = EpsBallAttack(0.1, seed=7).perturb(obs[chosen]).observation
    assert torch.equal(out.observation, expected)
    assert out.shown_state is None
    changed = (out.observation != obs).any(-1)
    assert torch.equal(changed, chosen)  # uniform noise moves every chosen row
    n = chosen.numel()  # the share is binomial(n, 0.3): within 4 standard deviations
    assert abs(int(chosen.sum()) - n * fraction) < 4 * math.sqrt(n * fraction * (1 - fraction))
    assert (out.observation - obs).abs().max() <= 0.1 + 1e-6


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_grid_attack_on_a_fraction_shows_the_true_state_elsewhere(seed):
    gen = torch.Generator().manual_seed(seed)
    state = torch.randint(GRID.build().num_states, (300,), generator=gen)
    obs = GRID.observe(state, "coords")
    wrapped = IntermittentAttack(UniformSetAttack(GRID, "coords", seed=5), 0.5, seed=seed)
    out = wrapped.perturb(obs, state)
    chosen = _choices(state.shape, 0.5, seed)
    inner = UniformSetAttack(GRID, "coords", seed=5).perturb(obs[chosen], state[chosen])
    shown = state.clone()
    shown[chosen] = inner.shown_state
    assert torch.equal(out.shown_state, shown)
    assert torch.equal(out.observation, GRID.observe(shown, "coords").to(obs.dtype))
    samdp = GRID.build()
    members = (samdp.perturb_set[state] == shown[:, None]) & samdp.perturb_mask[state]
    assert bool(members.any(1).all())  # every shown state in B(s)
    assert 0 < int(chosen.sum()) < 300


def test_fraction_one_attacks_every_observation_and_none_chosen_calls_nothing():
    obs = torch.randn(64, 4, generator=torch.Generator().manual_seed(3))
    full = IntermittentAttack(EpsBallAttack(0.2, seed=1), 1.0, seed=0).perturb(obs)
    assert torch.equal(full.observation, EpsBallAttack(0.2, seed=1).perturb(obs).observation)

    class Counting(NoAttack):
        calls = 0

        def perturb(self, observation, state=None):
            Counting.calls += 1
            return super().perturb(observation + 1, state)

    # a fraction so small that no row of one observation is chosen on this seed
    tiny = IntermittentAttack(Counting(), 1e-12, seed=0)
    out = tiny.perturb(obs[:1])
    assert Counting.calls == 0 and torch.equal(out.observation, obs[:1])


@pytest.mark.parametrize("bad", [0, 0.0, -0.1, 1.5, math.nan, True, "half", None])
def test_bad_fractions_are_refused(bad):
    with pytest.raises(ValueError, match=r"fraction must be a number in \(0, 1\]"):
        IntermittentAttack(NoAttack(), bad)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="attack must be an EnvAttack"):
        IntermittentAttack(lambda x: x, 0.5)
    with pytest.raises(ValueError, match="event_dims must be an int >= 0"):
        IntermittentAttack(NoAttack(), 0.5, event_dims=-1)
    grid = IntermittentAttack(UniformSetAttack(GRID, "coords", seed=0), 0.5, seed=0)
    with pytest.raises(ValueError, match="needs the true states"):
        grid.perturb(GRID.observe(torch.tensor([0, 1]), "coords"))
    with pytest.raises(ValueError, match="fewer than event_dims"):
        IntermittentAttack(NoAttack(), 0.5, event_dims=2).perturb(torch.zeros(3))


def test_with_attack_fraction_wraps_the_transform_attack():
    factory = make_adversary("uniform").attack_factory(grid=GRID, obs_mode="coords")
    assert with_attack_fraction(factory, 1.0, seed=0) is factory  # unchanged runs
    transform = with_attack_fraction(factory, 0.25, seed=9)(None)
    assert isinstance(transform.attack, IntermittentAttack)
    assert transform.attack.fraction == 0.25 and transform.attack.is_grid
    # the wrapper's generator and the inner attack's both go into a checkpoint
    assert len(generators_of(transform)) == 2
    with pytest.raises(ValueError, match="needs an adversary transform that is an "
                                         "ObservationAttack"):
        with_attack_fraction(lambda q: torch.nn.Identity(), 0.5, seed=0)(None)


def _grid_env(seed):
    return lambda: GridEnv(GRID, batch_size=(16,), obs_mode="coords", seed=seed)


def _same(a, b):
    return all(torch.equal(x, y) for x, y in zip(a.state_dict().values(),
                                                 b.state_dict().values(), strict=True))


def test_training_on_a_fraction_resumes_exactly_and_differs_from_the_full_attack(tmp_path):
    factory = make_adversary("uniform").attack_factory(grid=GRID, obs_mode="coords")
    cfg = DQNConfig.grid(frames=2048, init_random_frames=256, checkpoint_every=768,
                         updates_per_batch=4, eps_frames=1024, seed=1, attack_fraction=0.5)

    def run(config, **kw):
        return train_dqn(_grid_env(1), config, adversary=factory, progress=False, **kw)

    full = run(cfg)
    run(cfg, checkpoint_dir=tmp_path, stop_after_frames=1)
    resumed = run(cfg, checkpoint_dir=tmp_path, resume=True)
    assert resumed.resumed_from == 768
    assert _same(resumed.q_network, full.q_network)
    assert torch.equal(resumed.attack["action_changed"], full.attack["action_changed"])
    assert len(load_checkpoint(tmp_path / CHECKPOINT_NAME)["rng_adversary"]) == 2
    every = run(cfg.replace(attack_fraction=1.0))
    assert not _same(every.q_network, full.q_network)
    # half the observations attacked: the attack changes fewer greedy actions
    assert float(full.attack["action_changed"].mean()) < float(
        every.attack["action_changed"].mean())


def test_training_refuses_a_fraction_without_an_adversary():
    cfg = DQNConfig.grid(frames=512, init_random_frames=256, attack_fraction=0.5)
    with pytest.raises(ValueError, match=r"attack_fraction 0\.5 .* there is no adversary"):
        train_dqn(_grid_env(0), cfg, progress=False)


def test_config_refuses_a_fraction_of_no_adversary_and_out_of_range_values():
    base = {"env": {"kind": "cartpole"}, "dqn": {"preset": "cartpole"}}
    with pytest.raises(ConfigError) as err:
        parse_config({**base, "adversary": {"kind": "none"}}, ["dqn.attack_fraction=0.5"])
    msg = str(err.value)
    assert "dqn.attack_fraction" in msg and "adversary.kind is 'none'" in msg
    assert "\n" not in msg.strip()
    for bad in ("0", "1.5"):
        with pytest.raises(ConfigError, match=r"dqn\.attack_fraction"):
            parse_config({**base, "adversary": {"kind": "critic"}},
                         [f"dqn.attack_fraction={bad}"])
    cfg = parse_config({**base, "adversary": {"kind": "critic"}}, ["dqn.attack_fraction=0.5"])
    assert cfg.dqn.to_dqn_config(cfg.env).attack_fraction == 0.5
    assert parse_config({**base, "adversary": {"kind": "none"}}, []).dqn.to_dqn_config(
        cfg.env).attack_fraction == 1.0
