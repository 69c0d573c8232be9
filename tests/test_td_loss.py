"""The deep loop's hand-written pieces against the TorchRL ones they stand in for:
:class:`~neural_samm.rl.deep.td_loss.TDLoss` against ``DQNLoss`` (loss and gradients on
random batches), the collector's :mod:`~neural_samm.rl.deep.explore` policies against
``QValueActor`` + ``EGreedyModule``, and whole short runs against runs through the TorchRL
pieces (bitwise)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.data import Categorical, OneHot
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate

from neural_samm.jobs.deep_expert import cartpole_env
from neural_samm.rl.deep import DQNConfig, train_dqn
from neural_samm.rl.deep import learner as learner_mod
from neural_samm.rl.deep import loop as loop_mod
from neural_samm.rl.deep.explore import decay_epsilon, explore_module, greedy_module
from neural_samm.rl.deep.td_loss import TDLoss
from neural_samm.samdp import paper_grid
from neural_samm.samdp.torch_env import GridEnv

N_OBS, N_ACT, B = 4, 3, 64


def _spec(kind: str):
    return OneHot(N_ACT) if kind == "one_hot" else Categorical(N_ACT)


def _losses(kind: str, double: bool, loss_function: str, *, tie: bool = False,
            seed: int = 0):
    """A DQNLoss and the TDLoss over it, the online network moved away from the target."""
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(N_OBS, 16), nn.ReLU(), nn.Linear(16, N_ACT))
    if tie:  # actions 0 and 1 get the same value: the one-hot argmax is a two-hot mask
        with torch.no_grad():
            net[2].weight[1] = net[2].weight[0]
            net[2].bias[1] = net[2].bias[0]
    spec = _spec(kind)
    dqn = DQNLoss(QValueActor(net, in_keys=["observation"], spec=spec),
                  loss_function=loss_function, delay_value=True, double_dqn=double,
                  action_space=spec)
    dqn.make_value_estimator(gamma=0.97)
    HardUpdate(dqn, value_network_update_interval=1)  # an updater, as the loop has
    with torch.no_grad():  # online != target, so which network is used where shows
        for p in net.parameters():
            p.add_(0.3 * torch.randn(p.shape))
        if tie:
            net[2].weight[1] = net[2].weight[0]
            net[2].bias[1] = net[2].bias[0]
    return dqn, TDLoss(dqn, net), net


def _batch(kind: str, seed: int) -> TensorDict:
    """Random transitions with every terminated / truncated mix (done = either)."""
    g = torch.Generator().manual_seed(seed)
    index = torch.randint(N_ACT, (B,), generator=g)
    action = (nn.functional.one_hot(index, N_ACT) if kind == "one_hot" else index)
    terminated = torch.rand(B, 1, generator=g) < 0.3
    truncated = (torch.rand(B, 1, generator=g) < 0.3) & ~terminated
    return TensorDict({
        "observation": torch.randn(B, N_OBS, generator=g), "action": action,
        "next": {"observation": torch.randn(B, N_OBS, generator=g),
                 "reward": torch.randn(B, 1, generator=g), "terminated": terminated,
                 "truncated": truncated, "done": terminated | truncated}}, [B])


def _grads(loss: torch.Tensor, net: nn.Module) -> list[torch.Tensor]:
    net.zero_grad(set_to_none=True)
    loss.backward()
    return [p.grad.clone() for p in net.parameters()]


@pytest.mark.parametrize("kind", ["one_hot", "categorical"])
@pytest.mark.parametrize("double", [False, True])
@pytest.mark.parametrize("loss_function", ["smooth_l1", "l2", "l1"])
@pytest.mark.parametrize("tie", [False, True])
def test_td_loss_and_gradient_equal_dqn_loss(kind, double, loss_function, tie):
    dqn, td_loss, net = _losses(kind, double, loss_function, tie=tie)
    for seed in range(3):
        batch = _batch(kind, seed)
        ref = dqn(batch.clone())["loss"]
        ref_grads = _grads(ref, net)
        ours = td_loss(batch["observation"], batch["action"], batch["next", "observation"],
                       batch["next", "reward"], batch["next", "terminated"])
        ours_grads = _grads(ours, net)
        torch.testing.assert_close(ours, ref, rtol=0, atol=1e-6)
        for a, b in zip(ours_grads, ref_grads, strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
        assert ours.item() > 0


def test_td_target_by_hand():
    # vanilla: r + gamma * (1 - terminated) * max_a Q_target(s', a); truncation bootstraps
    _, td_loss, _ = _losses("one_hot", False, "l2")
    batch = _batch("one_hot", 7)
    with torch.no_grad():
        q_next = td_loss.target_network(batch["next", "observation"])
        want = (batch["next", "reward"].squeeze(-1) + 0.97 * q_next.max(-1).values
                * (~batch["next", "terminated"].squeeze(-1)).float())
        got = td_loss.target(batch["next", "observation"], batch["next", "reward"],
                             batch["next", "terminated"])
    torch.testing.assert_close(got, want, rtol=0, atol=1e-6)
    assert bool(batch["next", "truncated"].any())  # truncated rows are among them


def test_target_network_reads_dqn_loss_target_in_place():
    dqn, td_loss, net = _losses("one_hot", True, "smooth_l1")
    obs = torch.randn(5, N_OBS)
    before = td_loss.target_network(obs)
    assert not torch.equal(before, net(obs))  # online moved away from the target
    HardUpdate(dqn, value_network_update_interval=1).step()  # copies online -> target
    torch.testing.assert_close(td_loss.target_network(obs), net(obs), rtol=0, atol=0)
    # a checkpoint's load_state_dict writes in place too
    state = {k: v + 1.0 if k.startswith("target_") else v for k, v in dqn.state_dict().items()}
    dqn.load_state_dict(state)
    assert not torch.equal(td_loss.target_network(obs), net(obs))
    assert not any(p.requires_grad for p in td_loss.target_network.parameters())


def test_td_loss_refuses_what_it_does_not_reproduce():
    net = nn.Linear(N_OBS, N_ACT)
    spec = OneHot(N_ACT)
    dqn = DQNLoss(QValueActor(net, in_keys=["observation"], spec=spec), delay_value=True,
                  action_space=spec, reduction="sum")
    dqn.make_value_estimator(gamma=0.9)
    with pytest.raises(ValueError, match="reduction 'sum'"):
        TDLoss(dqn, net)


@pytest.mark.parametrize("kind", ["one_hot", "categorical"])
@pytest.mark.parametrize("batch_shape", [(), (5,)])
@pytest.mark.parametrize("eps", [0.0, 0.4, 1.0])
def test_explore_policy_draws_what_qvalue_actor_and_egreedy_draw(kind, batch_shape, eps):
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(N_OBS, 16), nn.ReLU(), nn.Linear(16, N_ACT))
    spec = _spec(kind)
    egreedy = EGreedyModule(spec, eps_init=1.0, eps_end=0.0, annealing_num_steps=10)
    egreedy.eps.fill_(eps)
    reference = TensorDictSequential(QValueActor(net, in_keys=["observation"], spec=spec),
                                     egreedy)
    ours = explore_module(net, egreedy, spec)
    greedy = greedy_module(net, spec)
    for exploration in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
        with torch.no_grad(), set_exploration_type(exploration):
            for step in range(20):
                td = TensorDict({"observation": torch.randn(*batch_shape, N_OBS)},
                                batch_shape)
                torch.manual_seed(step)
                want = reference(td.clone())["action"]
                torch.manual_seed(step)
                got = ours(td.clone())["action"]
                assert got.dtype == want.dtype and torch.equal(got, want)
                if exploration is ExplorationType.DETERMINISTIC:
                    assert torch.equal(greedy(td.clone())["action"], want)


def test_decay_epsilon_equals_egreedy_step():
    ref = EGreedyModule(OneHot(2), eps_init=1.0, eps_end=0.04, annealing_num_steps=1000)
    ours = EGreedyModule(OneHot(2), eps_init=1.0, eps_end=0.04, annealing_num_steps=1000)
    for _ in range(12):  # past the end of the decay
        ref.step(128)
        decay_epsilon(ours, 128)
        assert torch.equal(ref.eps, ours.eps)
    assert float(ours.eps) == pytest.approx(0.04)


# ------------------------------------------------------------ whole runs, bitwise
def _reference_phase(learner, cfg, frames=None):
    """The training phase through TorchRL's DQNLoss, as before TDLoss."""
    big = learner.buffer.sample(cfg.batch_size * cfg.updates_per_batch)
    total = torch.zeros(())
    for batch in big.split(cfg.batch_size):
        loss = learner.loss(batch)["loss"]
        learner.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(learner.params, cfg.max_grad_norm)
        learner.optimizer.step()
        learner.target_update.step()
        total += loss.detach()
    return float(total) / cfg.updates_per_batch


def _reference_explore(q_network, egreedy, spec, q_hint=None):
    return TensorDictSequential(QValueActor(q_network, in_keys=["observation"], spec=spec),
                                egreedy)


def _reference_greedy(q_network, spec):
    return QValueActor(q_network, in_keys=["observation"], spec=spec)


GRID = paper_grid(terminal_goal=True)


@pytest.mark.parametrize("case", ["cartpole_double_hard", "grid_categorical_soft_l2"])
def test_training_is_bitwise_that_through_dqn_loss(case, monkeypatch):
    if case == "cartpole_double_hard":
        def env_fn():
            return cartpole_env(1)
        cfg = DQNConfig.cartpole(frames=2048, init_random_frames=512, updates_per_batch=16,
                                 target_update_every=8, select_every=1024,
                                 select_episodes=2, hidden=(32, 32), seed=5)
    else:
        def env_fn():
            return GridEnv(GRID, batch_size=(8,), seed=1, categorical_action_encoding=True)
        cfg = DQNConfig.grid(frames=2048, init_random_frames=512, double_dqn=False,
                             loss_function="l2", select_every=1024, seed=2)
    ours = train_dqn(env_fn, cfg, progress=False)
    monkeypatch.setattr(loop_mod, "train_phase", _reference_phase)
    monkeypatch.setattr(learner_mod, "explore_module", _reference_explore)
    monkeypatch.setattr(learner_mod, "greedy_module", _reference_greedy)
    ref = train_dqn(env_fn, cfg, progress=False)
    sa, sb = ours.q_network.state_dict(), ref.q_network.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert torch.equal(ours.losses, ref.losses)
    assert torch.equal(ours.episode_returns, ref.episode_returns)
    assert torch.equal(ours.eval_returns, ref.eval_returns) and ours.eval_returns.numel() == 2
    assert ours.episode_returns.numel() > 10 and ours.epsilon == ref.epsilon
