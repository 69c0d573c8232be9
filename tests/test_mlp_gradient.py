"""PGD's gradient through a plain ReLU MLP without autograd (adversaries/mlp_gradient.py):
the same bits as autograd, the same attack as a textbook autograd PGD, the same DQN
training, and autograd kept for every network the fast path does not recognise."""

import pytest
import torch
from torch import nn
from torchrl.envs import GymEnv

from neural_samm.adversaries import ObservationAttack, ball_attacks
from neural_samm.adversaries.ball_attacks import PGDAttack, project_ball
from neural_samm.adversaries.env_attacks import check_q_network
from neural_samm.adversaries.mlp_gradient import objective_grad, relu_mlp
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
        with torch.no_grad():
            q, acts = mlp.forward(x)
            g = mlp.input_grad(objective_grad(q, target, targeted), acts, x.shape)
        assert torch.equal(q, q_ref.detach())
        assert torch.equal(g, g_ref)


def _textbook_pgd(net, obs, eps, steps, targeted):
    """PGD written out with autograd: clean pass, signed steps, projection, best iterate."""
    with torch.no_grad():
        q0 = net(obs)
    target = (q0.argmin(-1) if targeted else q0.argmax(-1)).unsqueeze(-1)
    step = 2.5 * eps / steps
    x, best = obs.clone(), obs.clone()
    with torch.no_grad():
        best_loss = _loss(net(obs), target, targeted)
    for _ in range(steps):
        x = x.detach().requires_grad_(True)
        (g,) = torch.autograd.grad(_loss(net(x), target, targeted).sum(), x)
        x = project_ball(x.detach() - step * g.sign(), obs, eps)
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
    refused = {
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


@pytest.mark.parametrize("seed", [0, 1])
def test_dqn_under_pgd_is_the_same_with_and_without_the_fast_path(seed, monkeypatch):
    cfg = DQNConfig.cartpole(frames=1024, init_random_frames=256, seed=seed)

    def run():
        def factory(q_network):
            return ObservationAttack(PGDAttack(q_network, 0.05, steps=1, targeted=True))

        return train_dqn(lambda: GymEnv("CartPole-v1"), cfg, adversary=factory,
                         progress=False)

    fast = run()
    monkeypatch.setattr(ball_attacks, "relu_mlp", lambda *a: None)
    slow = run()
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
