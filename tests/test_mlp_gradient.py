"""PGD through a plain ReLU MLP without autograd (adversaries/mlp_gradient.py): the same
bits as autograd, the same attack as a textbook autograd PGD, scripted or in plain Python,
the same DQN training, and autograd kept for every network the fast path does not
recognise."""

import pytest
import torch
from torch import nn
from torchrl.envs import GymEnv

from neural_samm.adversaries import ObservationAttack, ball_attacks
from neural_samm.adversaries.ball_attacks import PGDAttack, project_ball
from neural_samm.adversaries.env_attacks import check_q_network
from neural_samm.adversaries.intermittent import IntermittentAttack
from neural_samm.adversaries.mlp_gradient import (
    descend,
    mlp_forward,
    mlp_input_grad,
    objective_grad,
    relu_mlp,
    scripted_descend,
)
from neural_samm.adversaries.projection import as_bound
from neural_samm.rl.deep import DQNConfig, make_q_network, train_dqn


def _net(seed: int, d: int = 4, a: int = 2, hidden=(32, 16), dtype=torch.float32):
    torch.manual_seed(seed)
    return make_q_network((d,), a, hidden).to(dtype)


def _loss(q, target, targeted):
    if targeted:
        return -torch.log_softmax(q, -1).gather(-1, target).squeeze(-1)
    return q.gather(-1, target).squeeze(-1)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("targeted", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_input_gradient_is_autograds_to_the_bit(seed, targeted, dtype):
    net = _net(seed, d=5, a=3, hidden=(64, 32, 8), dtype=dtype)
    gen = torch.Generator().manual_seed(seed)
    for shape in [(5,), (1, 5), (7, 5), (2, 3, 5)]:
        x = (torch.randn(shape, generator=gen, dtype=torch.float64) * 3).to(dtype)
        xr = x.clone().requires_grad_(True)
        q_ref = net(xr)
        target = torch.randint(3, q_ref.shape[:-1], generator=gen).unsqueeze(-1)
        (g_ref,) = torch.autograd.grad(_loss(q_ref, target, targeted).sum(), xr)
        mlp = relu_mlp(net, x)
        assert mlp is not None
        weights, biases = mlp.parameters()
        with torch.no_grad():
            q, acts = mlp_forward(x, weights, biases)
            g = mlp_input_grad(objective_grad(q, target, targeted), acts, weights, x.shape)
        assert torch.equal(q, q_ref.detach())
        assert torch.equal(g, g_ref)


def _textbook_pgd(net, obs, eps, steps, targeted, low=None, high=None, target=None):
    """PGD written out with autograd: clean pass, signed steps, projection, best iterate
    (``target``: the actions to push towards, by the cross-entropy objective)."""
    if target is None:
        with torch.no_grad():
            q0 = net(obs)
        target = q0.argmin(-1) if targeted else q0.argmax(-1)
    else:
        targeted = True
    target = target.unsqueeze(-1)
    step = 2.5 * eps / steps
    x, best = obs.clone(), obs.clone()
    with torch.no_grad():
        best_loss = _loss(net(obs), target, targeted)
    for _ in range(steps):
        x = x.detach().requires_grad_(True)
        (g,) = torch.autograd.grad(_loss(net(x), target, targeted).sum(), x)
        x = project_ball(x.detach() - step * g.sign(), obs, eps, low, high)
        with torch.no_grad():
            loss = _loss(net(x), target, targeted)
        better = loss < best_loss
        best_loss = torch.where(better, loss, best_loss)
        best = torch.where(better.unsqueeze(-1), x, best)
    return best


@pytest.mark.parametrize("targeted", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_attack_equals_a_textbook_autograd_pgd(seed, targeted):
    net = _net(seed, hidden=(256, 256))
    gen = torch.Generator().manual_seed(100 + seed)
    for steps in (1, 3, 10):
        for batch in ((), (1,), (8,)):
            obs = torch.randn(*batch, 4, generator=gen)
            got = PGDAttack(net, 0.1, steps=steps, targeted=targeted).perturb(obs).observation
            assert torch.equal(got, _textbook_pgd(net, obs, 0.1, steps, targeted))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("seed", [0, 1])
def test_bounds_targets_and_batch_shapes_match_the_textbook(seed, dtype):
    net = _net(seed, hidden=(64, 64), dtype=dtype)
    gen = torch.Generator().manual_seed(200 + seed)
    low = torch.tensor([-0.5, -3e38, -0.2, -3e38], dtype=torch.float64)
    bounded = 0
    for shape in ((4,), (3, 4), (2, 3, 4), (0, 4)):
        obs = torch.randn(shape, generator=gen, dtype=torch.float64).to(dtype) * 0.3
        target = torch.randint(2, shape[:-1], generator=gen)
        for steps in (1, 3):
            for targeted in (False, True):
                attack = PGDAttack(net, 0.2, steps=steps, targeted=targeted, low=low,
                                   high=-low)
                got = attack.perturb(obs).observation
                assert torch.equal(got, _textbook_pgd(net, obs, 0.2, steps, targeted, low,
                                                      -low))
            got = PGDAttack(net, 0.2, steps=steps, low=low).perturb_towards(obs, target)
            assert torch.equal(got.observation,
                               _textbook_pgd(net, obs, 0.2, steps, True, low, None, target))
            free = PGDAttack(net, 0.2, steps=steps).perturb_towards(obs, target).observation
            bounded += not torch.equal(free, got.observation)
    assert bounded  # the bounds changed some attacks


def test_a_target_out_of_range_is_refused_on_both_paths():
    net = _net(0)
    obs = torch.randn(3, 4)
    for attack in (PGDAttack(net, 0.1), PGDAttack(lambda x: net(x), 0.1)):
        with pytest.raises(ValueError, match=r"target actions must lie in \[0, 2\); got 0..5"):
            attack.perturb_towards(obs, torch.tensor([0, 5, 1]))
        with pytest.raises(ValueError, match="one action per observation"):
            attack.perturb_towards(obs, torch.tensor([0, 1]))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_fast_path_and_autograd_give_the_same_attack(seed, monkeypatch):
    net = _net(seed, hidden=(64, 64))
    gen = torch.Generator().manual_seed(seed)
    obs = torch.randn(6, 4, generator=gen)
    cases = [dict(targeted=t, random_start=r, steps=s) for t in (False, True)
             for r in (False, True) for s in (1, 4)]
    fast = [PGDAttack(net, 0.2, seed=seed, **c).perturb(obs).observation for c in cases]
    monkeypatch.setattr(ball_attacks, "relu_mlp", lambda *a: None)
    slow = [PGDAttack(net, 0.2, seed=seed, **c).perturb(obs).observation for c in cases]
    for f, s in zip(fast, slow, strict=True):
        assert torch.equal(f, s)
    assert any(not torch.equal(f, obs) for f in fast)  # the attacks moved the observations


def test_the_descent_runs_scripted_with_the_bits_of_its_python_source():
    assert isinstance(scripted_descend.compiled, torch.jit.ScriptFunction)
    assert scripted_descend.on(torch.device("cpu")) is scripted_descend.compiled
    assert scripted_descend.on(torch.device("cuda")) is descend  # no TorchScript fuser there
    gen = torch.Generator().manual_seed(7)
    low = as_bound([-1.0, -3e38, -0.3, -3e38], torch.zeros(4))
    for seed in (0, 1):
        weights, biases = relu_mlp(_net(seed, hidden=(64, 32)), torch.zeros(4)).parameters()
        for shape in ((4,), (1, 4), (5, 4)):
            for targeted in (False, True):
                for steps in (1, 3):
                    obs = torch.randn(shape, generator=gen)
                    start = obs + 0.05 * (2 * torch.rand(shape, generator=gen) - 1)
                    target = torch.randint(2, shape[:-1], generator=gen)
                    for args in [(None, None, None, None), (start, None, None, None),
                                 (None, low, -low, None), (None, None, None, target)]:
                        s, lo, hi, tgt = args
                        with torch.no_grad():
                            ref = descend(obs, s, weights, biases, 0.1, 0.125, steps,
                                          targeted, lo, hi, tgt)
                            for _ in range(4):  # past the profiling executor's first runs
                                got = scripted_descend(obs, s, weights, biases, 0.1, 0.125,
                                                       steps, targeted, lo, hi, tgt)
                                assert torch.equal(got[0], ref[0])
                                assert torch.equal(got[1], ref[1])
                                assert got[2] is ref[2] is True
                        gap = (ref[0].double() - obs.double()).abs().max()
                        assert float(gap) <= 0.1
                        assert torch.equal(ref[1], mlp_forward(ref[0], weights, biases)[0])


@pytest.mark.parametrize("targeted", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_the_attack_keeps_the_q_values_it_computed_where_it_ends(seed, targeted):
    net = _net(seed, hidden=(64, 64))
    gen = torch.Generator().manual_seed(seed)
    for steps, shape in ((1, (16, 4)), (3, (4,)), (2, (2, 3, 4))):
        attack = PGDAttack(net, 0.1, steps=steps, targeted=targeted)
        obs = torch.randn(shape, generator=gen)
        shown = attack.perturb(obs).observation
        with torch.no_grad():
            assert torch.equal(attack.q_values_at(shown), net(shown))
        assert attack.q_values_at(shown.clone()) is None  # another tensor, same values
        assert attack.q_values_at(obs) is None
        attack.forget()
        assert attack.q_values_at(shown) is None
        shown = attack.perturb(obs).observation
        shown.add_(0.0)  # changed in place (its version moves)
        assert attack.q_values_at(shown) is None
        shown = attack.perturb(obs).observation
        with torch.no_grad():
            net.net[0].weight.mul_(1.0)  # a weight changed in place (its version moves)
        assert attack.q_values_at(shown) is None
        shown = attack.perturb(obs).observation
        net.load_state_dict(net.state_dict())
        assert attack.q_values_at(shown) is None
    custom = _Custom(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 2))  # the autograd path
    attack = PGDAttack(custom, 0.1, steps=2)
    assert attack.q_values_at(attack.perturb(torch.randn(3, 4)).observation) is None


def test_the_learner_shares_the_attacks_forward_pass_until_an_update():
    from neural_samm.rl.deep.learner import build_learner, shared_forward

    def factory(q_network):
        return ObservationAttack(PGDAttack(q_network, 0.05, steps=1, targeted=True))

    cfg = DQNConfig.cartpole(frames=1024, init_random_frames=256, seed=0)
    learner = build_learner(lambda: GymEnv("CartPole-v1"), cfg, adversary=factory,
                            obs_kind="auto", device=torch.device("cpu"), init_q_network=None)
    attack = learner.env.transform.attack
    assert learner.explore.module.q_hint == attack.q_values_at
    td = learner.env.reset()  # the reset shows an attacked observation
    with torch.no_grad():
        assert torch.equal(attack.q_values_at(td["observation"]),
                           learner.q_network(td["observation"]))
    for p in learner.params:
        p.grad = torch.ones_like(p)
    learner.optimizer.step()  # fused Adam: the weights' versions do not move
    assert attack.q_values_at(td["observation"]) is None
    other = make_q_network((4,), 2, (8,))
    assert shared_forward(factory(other), learner.q_network) is None
    assert shared_forward(factory(learner.q_network), learner.q_network) is not None
    half = IntermittentAttack(PGDAttack(learner.q_network, 0.05), 0.5, seed=0)
    assert shared_forward(ObservationAttack(half), learner.q_network) is None


class _Custom(nn.Sequential):
    def forward(self, x):
        return super().forward(x) * 2


def test_the_fast_path_takes_plain_relu_mlps_only():
    x = torch.randn(3, 4)
    mlp = make_q_network((4,), 2, (8,))
    plain = nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 2))
    assert relu_mlp(mlp, x) is not None
    assert relu_mlp(plain, x) is not None
    assert relu_mlp(check_q_network(mlp), x) is not None  # the attacks' device wrapper
    hooked = nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 2))
    hooked[1].register_forward_hook(lambda m, i, o: o * 0)
    as_buffer = nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 2))
    weight = as_buffer[2].weight.detach().clone()
    del as_buffer[2].weight
    as_buffer[2].register_buffer("weight", weight)  # still works as a Linear, not a parameter
    refused = {
        "a weight re-registered as a buffer": as_buffer,
        "tanh": nn.Sequential(nn.Linear(4, 8), nn.Tanh(), nn.Linear(8, 2)),
        "inplace relu": nn.Sequential(nn.Linear(4, 8), nn.ReLU(inplace=True), nn.Linear(8, 2)),
        "ends in a relu": nn.Sequential(nn.Linear(4, 8), nn.ReLU()),
        "custom forward": _Custom(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 2)),
        "a hook": hooked,
        "float64 weights": make_q_network((4,), 2, (8,)).double(),
        "another width": make_q_network((5,), 2, (8,)),
        "convolutions": make_q_network((1, 3, 3), 2, (8,)),
        "a function": lambda obs: mlp(obs),
    }
    for name, net in refused.items():
        assert relu_mlp(net, x) is None, name
    assert relu_mlp(mlp, x.long()) is None
    # a hooked network keeps its hook's effect through PGD (autograd path)
    obs = torch.randn(2, 4)
    out = PGDAttack(hooked, 0.1, steps=2).perturb(obs).observation
    assert torch.equal(out, obs)  # every Q is 0 after the hook: nothing is ever better


@pytest.mark.parametrize(("seed", "n_envs"), [(0, 1), (1, 1), (0, 4)])
def test_dqn_under_pgd_is_the_same_with_and_without_the_fast_path(seed, n_envs, monkeypatch):
    from neural_samm.jobs.deep_expert import cartpole_env

    cfg = DQNConfig.cartpole(frames=1024, init_random_frames=256, seed=seed)

    def run():
        def factory(q_network):
            return ObservationAttack(PGDAttack(q_network, 0.05, steps=1, targeted=True))

        return train_dqn(lambda: cartpole_env(n_envs), cfg, adversary=factory,
                         progress=False)

    answers = []
    q_values_at = PGDAttack.q_values_at

    def counted(self, observation):
        q = q_values_at(self, observation)
        answers.append(q is not None)
        return q

    monkeypatch.setattr(PGDAttack, "q_values_at", counted)
    fast = run()
    # the policy acted on the attack's own forward pass at all but the first step after
    # each update (8 batches after the random frames); with several envs, not after a step
    # where one of them reset either (TorchRL merges the reset rows into a new tensor)
    calls = (cfg.frames - cfg.init_random_frames) // n_envs  # after the random frames
    if n_envs == 1:
        assert sum(answers) >= len(answers) - 8 and sum(answers) > 0.9 * calls
    else:
        assert sum(answers) > 0.6 * len(answers) and len(answers) > 0.9 * calls
    monkeypatch.setattr(ball_attacks, "relu_mlp", lambda *a: None)
    answers.clear()
    slow = run()
    assert not any(answers)  # the autograd path records nothing
    for pa, pb in zip(fast.q_network.parameters(), slow.q_network.parameters(), strict=True):
        assert torch.equal(pa, pb)
    assert torch.equal(fast.losses, slow.losses)
    for key in fast.attack:
        assert torch.equal(fast.attack[key], slow.attack[key])
    assert float(fast.attack["action_changed"].mean()) > 0  # the attack did act


class _Doubled(type(make_q_network((4,), 2, (8,)))):
    """A subclass of the loop's MLP with its own forward: not declared, so not bypassed."""

    def forward(self, obs):
        return super().forward(obs) * 2


def test_only_the_declaring_class_is_taken_for_a_plain_mlp():
    x = torch.randn(2, 4)
    assert relu_mlp(_Doubled(4, 2, (8,)), x) is None
    obs = torch.randn(3, 4)
    torch.manual_seed(0)
    net = _Doubled(4, 2, (16,))
    got = PGDAttack(net, 0.1, steps=3, targeted=True).perturb(obs).observation
    assert torch.equal(got, _textbook_pgd(net, obs, 0.1, 3, True))


@pytest.mark.parametrize("fast", [True, False])
def test_under_inference_mode_the_attack_returns_a_plain_new_tensor(fast, monkeypatch):
    if not fast:
        monkeypatch.setattr(ball_attacks, "relu_mlp", lambda *a: None)
    net = _net(0)
    with torch.inference_mode():
        obs = torch.randn(3, 4)
        out = PGDAttack(net, 0.1, steps=2, targeted=True).perturb(obs).observation
    assert not out.is_inference()
    assert out.data_ptr() != obs.data_ptr()
    assert torch.equal(out, _textbook_pgd(net, obs.clone(), 0.1, 2, True))


def test_a_nan_observation_is_refused_on_both_paths():
    net = _net(0)
    obs = torch.tensor([0.1, float("nan"), 0.2, 0.3])
    for attack in (PGDAttack(net, 0.1, steps=2), PGDAttack(lambda x: net(x), 0.1, steps=2)):
        with pytest.raises(RuntimeError, match="left the L-inf ball"):
            attack.perturb(obs)


def test_a_function_torchscript_cannot_compile_runs_as_python():
    from neural_samm.adversaries._script import scripted

    def untyped(x):
        return x + len({id(v) for v in (x, None)})  # a set comprehension: not TorchScript

    fn = scripted(untyped)
    assert fn(torch.ones(2)).tolist() == [3.0, 3.0]
    assert fn.compiled is untyped
