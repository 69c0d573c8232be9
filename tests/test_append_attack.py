"""``append_attack``: the attacked env with its children in the instance dict is the env
``append_transform`` builds, step for step, and its entries follow TorchRL's own updates."""

from __future__ import annotations

import copy

import pytest
import torch
from torchrl.envs import Compose, GymEnv, StepCounter, TransformedEnv

from neural_samm.adversaries import ObservationAttack, make_adversary
from neural_samm.adversaries.env_attacks import NoAttack
from neural_samm.adversaries.transform import append_attack
from neural_samm.rl.deep.networks import make_q_network
from neural_samm.samdp import paper_grid
from neural_samm.samdp.torch_env import GridEnv


def _cartpole(seed: int):
    env = GymEnv("CartPole-v1")
    env.set_seed(seed)
    return env


def _grid(seed: int):
    return GridEnv(paper_grid(terminal_goal=True), batch_size=(6,), obs_mode="coords",
                   seed=seed)


def _pgd(seed: int):
    torch.manual_seed(seed)
    net = make_q_network((4,), 2, (64, 64))
    return lambda: make_adversary("critic", eps=0.05, pgd_steps=2).attack_factory()(net)


def _critic(seed: int):
    torch.manual_seed(seed)
    net = make_q_network((2,), 4, (32, 32))
    grid = paper_grid(terminal_goal=True)
    return lambda: make_adversary("critic").attack_factory(grid=grid, obs_mode="coords")(net)


def _uniform(seed: int):
    grid = paper_grid(terminal_goal=True)
    return lambda: make_adversary("uniform").observation_attack(grid=grid, obs_mode="coords",
                                                                seed=seed)


def _rollout(env, seed: int, steps: int):
    torch.manual_seed(seed)  # the random actions of a policy-less rollout
    with torch.no_grad():
        return env.rollout(steps, break_when_any_done=False)


@pytest.mark.parametrize("make_env,make_attack", [(_cartpole, _pgd), (_grid, _critic),
                                                  (_grid, _uniform)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rollouts_equal_those_of_append_transform(make_env, make_attack, seed):
    # long enough to cross several resets (CartPole under random actions ends in ~20 steps)
    build = make_attack(seed)
    plain = _rollout(make_env(seed).append_transform(build()), seed, 120)
    fast_env = append_attack(make_env(seed), build())
    fast = _rollout(fast_env, seed, 120)
    assert sorted(map(str, fast.keys(True, True))) == sorted(map(str, plain.keys(True, True)))
    assert (fast == plain).all()
    assert int(plain["next", "done"].sum()) >= 2
    assert "clean_observation" in fast.keys()


def test_children_are_the_modules_and_the_state_dict_is_unchanged():
    base = _cartpole(0)
    attack = ObservationAttack(NoAttack())
    env = append_attack(base, attack)
    assert env.__dict__["base_env"] is env._modules["base_env"] is base
    assert env.__dict__["_transform"] is env._modules["_transform"] is attack
    assert env.transform is attack and env.base_env is base
    plain = _cartpole(0).append_transform(ObservationAttack(NoAttack()))
    assert list(env.state_dict()) == list(plain.state_dict())
    assert [type(m) for m in env.children()] == [type(m) for m in plain.children()]


def test_entries_follow_torchrl_replacing_a_child():
    attack = ObservationAttack(NoAttack())
    env = append_attack(_cartpole(0), attack)
    env.append_transform(StepCounter())  # TorchRL replaces the transform by a Compose
    assert isinstance(env.transform, Compose) and env.transform is env._modules["_transform"]
    assert env.transform[0] is attack
    assert "_transform" not in env.__dict__  # dropped by nn.Module.__setattr__, not stale
    other = GymEnv("CartPole-v1")
    env.base_env = other  # through TransformedEnv's own setter path
    assert env.base_env is other and "base_env" not in env.__dict__
    td = env.rollout(5)
    assert "step_count" in td.keys() and "clean_observation" in td.keys()


def test_on_a_transformed_env_and_after_deepcopy():
    inner = TransformedEnv(_cartpole(0), StepCounter())
    env = append_attack(inner, ObservationAttack(NoAttack()))
    assert env is inner  # TorchRL appends in place to a transformed env
    assert env.transform is env._modules["_transform"]
    twin = copy.deepcopy(env)
    assert twin.__dict__["base_env"] is twin._modules["base_env"]
    assert twin.__dict__["base_env"] is not env.base_env
    assert twin.transform is twin._modules["_transform"]
    assert twin.rollout(5)["clean_observation"].shape == (5, 4)
