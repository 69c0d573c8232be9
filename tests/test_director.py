"""The learned adversary on continuous observations (neural_samm.rl.deep.director): targeted
PGD against a hand-made linear victim, the director's MDP against CartPole stepped by hand,
and the kind's wiring (evaluate asks for it, train-expert refuses it)."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from neural_samm.adversaries import make_adversary
from neural_samm.adversaries.ball_attacks import PGDAttack
from neural_samm.config import ConfigError, parse_config

pytest.importorskip("gymnasium")


def _linear_victim() -> nn.Module:
    """Q(x) = (x0 - x1, x1 - x0) on 2-d observations: action 0 iff x0 > x1."""
    net = nn.Linear(2, 2, bias=False)
    with torch.no_grad():
        net.weight.copy_(torch.tensor([[1.0, -1.0], [-1.0, 1.0]]))
    return net


def test_pgd_towards_a_target_reaches_it_inside_the_ball():
    q = _linear_victim()
    obs = torch.tensor([[0.10, 0.0], [0.0, 0.05], [0.5, 0.0]])
    attack = PGDAttack(q, 0.1, steps=10)
    out = attack.perturb_towards(obs, torch.tensor([1, 0, 1])).observation
    assert (out - obs).abs().max() <= 0.1 + 1e-6
    # rows 0 and 1 can be flipped within eps 0.1 (gap 0.1 and 0.05 < 2 eps); row 2 cannot
    # (gap 0.5 > 2 eps): it ends at the corner nearest the target, x0 - x1 = 0.3
    assert q(out).argmax(-1).tolist() == [1, 0, 0]
    assert torch.allclose(out[2], torch.tensor([0.4, 0.1]), atol=1e-6)
    # towards the action already taken: the action does not change
    same = attack.perturb_towards(obs, torch.tensor([0, 1, 0])).observation
    assert q(same).argmax(-1).tolist() == [0, 1, 0]
    with pytest.raises(ValueError, match="one action per observation"):
        attack.perturb_towards(obs, torch.tensor([0, 1]))


def _cartpole():
    from torchrl.envs import GymEnv

    return GymEnv("CartPole-v1")


def _cartpole_victim() -> nn.Module:
    """A fixed victim on CartPole's 4-d observation: push towards the side the pole leans."""
    net = nn.Linear(4, 2)
    with torch.no_grad():
        net.weight.copy_(torch.tensor([[0.0, 0.0, -1.0, -0.5], [0.0, 0.0, 1.0, 0.5]]))
        net.bias.zero_()
    return net


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_director_env_at_radius_zero_is_the_clean_victim_paid_minus_its_reward(seed):
    from neural_samm.rl.deep.director import DirectorEnv

    victim = _cartpole_victim()
    env = DirectorEnv(_cartpole(), victim, eps=0.0)
    env.set_seed(seed)
    td = env.reset()
    ref = _cartpole()
    ref.set_seed(seed)
    rtd = ref.reset()
    assert torch.equal(td["observation"], rtd["observation"])
    gen = torch.Generator().manual_seed(seed)
    for _ in range(30):
        target = int(torch.randint(2, (1,), generator=gen))
        td["action"] = torch.nn.functional.one_hot(torch.tensor(target), 2).bool()
        out = env.step(td)["next"]
        with torch.no_grad():  # eps 0: the victim takes its own greedy action
            a = int(victim(rtd["observation"]).argmax())
        rtd["action"] = torch.nn.functional.one_hot(torch.tensor(a), 2).to(
            ref.action_spec.dtype)
        rout = ref.step(rtd)["next"]
        assert torch.equal(out["observation"], rout["observation"])
        assert float(out["reward"]) == -float(rout["reward"]) == -1.0
        assert bool(out["done"]) == bool(rout["done"])
        if bool(out["done"]):
            break
        td, rtd = out, rout


def test_director_env_with_a_wide_ball_makes_the_victim_take_the_target():
    from neural_samm.rl.deep.director import DirectorEnv

    env = DirectorEnv(_cartpole(), _cartpole_victim(), eps=1.0)
    env.set_seed(3)
    td = env.reset()
    ref = _cartpole()
    ref.set_seed(3)
    rtd = ref.reset()
    for t in range(8):
        target = t % 2
        td["action"] = torch.nn.functional.one_hot(torch.tensor(target), 2).bool()
        rtd["action"] = torch.nn.functional.one_hot(torch.tensor(target), 2).to(
            ref.action_spec.dtype)
        out, rout = env.step(td)["next"], ref.step(rtd)["next"]
        assert torch.equal(out["observation"], rout["observation"])  # the target was taken
        td, rtd = out, rout


def test_the_learned_kind_on_cartpole_learns_a_director_inside_the_ball():
    from neural_samm.rl.deep.director import DirectorAttack

    victim = _cartpole_victim()
    adv = make_adversary("learned", eps=0.05, frames=512, pgd_steps=3)
    attack = adv.env_attack(q_network=victim, env_fn=_cartpole)
    assert isinstance(attack, DirectorAttack) and attack.eps == 0.05
    obs = torch.tensor([[0.0, 0.1, 0.02, -0.1], [0.1, 0.0, -0.03, 0.2]])
    out = attack.perturb(obs).observation
    assert out.shape == obs.shape and (out - obs).abs().max() <= 0.05 + 1e-6
    with pytest.raises(ValueError, match="needs env_fn"):
        adv.env_attack(q_network=victim)


def test_train_expert_refuses_the_learned_kind_on_cartpole_and_says_where_it_applies():
    from neural_samm.jobs.deep_expert import _attacking_kind, evaluation_kinds

    cfg = parse_config({}, ["env.kind=cartpole", "adversary.kind=learned"])
    assert "learned" in evaluation_kinds(cfg)
    with pytest.raises(ConfigError, match="evaluate --attacks learned"):
        _attacking_kind(cfg)


def test_evaluate_runs_the_learned_attack_only_when_asked(tmp_path, monkeypatch):
    from neural_samm.jobs import evaluate as ev_mod
    from neural_samm.rl import learned_adversary as la

    calls = []

    def few_frames(self, **context):
        calls.append(context["env_fn"])
        self.params = self.params.model_copy(update={"frames": 512, "pgd_steps": 2})
        return original(self, **context)

    original = la.LearnedAdversary._continuous_attack
    monkeypatch.setattr(la.LearnedAdversary, "_continuous_attack", few_frames)
    default = ev_mod.evaluate_model("models/cartpole_dqn", tmp_path / "a", episodes=1,
                                    attacks=None, eps=[0.05])
    assert "learned" not in default.table and not calls
    asked = ev_mod.evaluate_model("models/cartpole_dqn", tmp_path / "b", episodes=1,
                                  attacks=["none", "learned"], eps=[0.05])
    assert set(asked.table) == {"none", "learned"} and len(calls) == 1
    assert asked.table["learned"]["0.05"]["episodes"] == 1
