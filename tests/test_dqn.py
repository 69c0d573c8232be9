"""DQN (neural_samm.rl.deep): config validation, networks, exact resumption, learning."""

from __future__ import annotations

import os
import re
import shutil

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, GymEnv, RewardSum, TransformedEnv
from torchrl.modules import QValueActor
from torchrl.objectives import DQNLoss, SoftUpdate

from neural_samm.config import ConfigError
from neural_samm.rl.deep import (
    CHECKPOINT_NAME,
    DQNConfig,
    evaluate_policy,
    load_checkpoint,
    make_q_network,
    train_dqn,
)
from neural_samm.rl.deep.checkpoint import CheckpointError
from neural_samm.rl.deep.learner import make_target_update
from neural_samm.rl.deep.records import History, attack_effect
from neural_samm.samdp import GridWorld, paper_grid
from neural_samm.samdp.torch_env import GridEnv

GRID = paper_grid(terminal_goal=True)


def _grid_env(seed=0, batch=16, obs_mode="coords", grid=GRID):
    return lambda: GridEnv(grid, batch_size=(batch,), obs_mode=obs_mode, seed=seed)


def _same_weights(a: nn.Module, b: nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


# ----------------------------------------------------------------------------- config
@pytest.mark.parametrize("field, value", [
    ("frames", 0), ("frames", 1.5), ("frames_per_batch", -1), ("buffer_size", True),
    ("batch_size", 0), ("updates_per_batch", 0), ("init_random_frames", -256),
    ("init_random_frames", 100), ("lr", 0.0), ("lr", float("nan")), ("gamma", 1.5),
    ("double_dqn", 1), ("loss_function", "mse"), ("target_update", "polyak"),
    ("target_update_every", 0), ("tau", 0.0), ("tau", 1.5), ("eps_start", -0.1),
    ("eps_end", 2.0), ("eps_frames", 0), ("hidden", ()), ("hidden", 64),
    ("hidden", (64, 0)), ("max_grad_norm", 0.0), ("checkpoint_every", 0),
    ("checkpoint_every", 1000), ("seed", -1),
    # upper bounds (docs/reliability.md, "Resume and checkpoints")
    ("frames", 10**12), ("buffer_size", 10**12), ("batch_size", 10**9),
    ("updates_per_batch", 10**9), ("hidden", (100_000, 100_000)), ("hidden", (8,) * 17),
])
def test_config_rejects_bad_field_naming_it(field, value):
    with pytest.raises(ValueError, match=rf"DQNConfig\.{field}"):
        DQNConfig(**{field: value})


def test_config_presets_and_rounding():
    cp = DQNConfig.cartpole()
    assert (cp.lr, cp.batch_size, cp.frames_per_batch, cp.updates_per_batch) == \
        (2.3e-3, 64, 256, 128)
    assert cp.hidden == (256, 256) and cp.eps_end == 0.04
    g = DQNConfig.grid(frames=1000)
    assert g.gamma == 0.9 and g.total_frames == 1024  # rounded up to whole batches of 256
    assert DQNConfig.cartpole(frames=20_000).total_frames == 79 * 256
    assert cp.replace(lr=1e-3).lr == 1e-3
    assert DQNConfig(hidden=[32, 16]).hidden == (32, 16)  # lists (YAML) become tuples
    with pytest.raises(ValueError, match="no field"):
        cp.replace(learning_rate=1e-3)
    with pytest.raises(ValueError, match=r"DQNConfig\.tau"):
        cp.replace(tau=2.0)


@pytest.mark.parametrize(("fields", "key", "match"), [
    (dict(frames=1), "frames", "below one collector batch"),
    (dict(frames=256, init_random_frames=512), "frames", "ends before learning starts"),
    (dict(batch_size=60_000, buffer_size=50_000, frames=65_536), "batch_size",
     "more than the replay buffer holds"),
    (dict(batch_size=10_000, updates_per_batch=10_000, buffer_size=10**5), "updates_per_batch",
     "samples per phase"),
    (dict(frames=10**8, updates_per_batch=10_000), "frames", "minibatch samples"),
])
def test_config_refuses_runs_that_never_train_or_take_days(fields, key, match):
    with pytest.raises(ConfigError, match=rf"^DQNConfig\.{key}: .*{match}"):
        DQNConfig.grid(**fields)


# ----------------------------------------------------------------------------- networks
def test_make_q_network_shapes_and_errors():
    mlp = make_q_network([4], 2, (16, 16))
    assert mlp(torch.randn(7, 4)).shape == (7, 2)
    assert mlp(torch.randn(3, 5, 4)).shape == (3, 5, 2)
    assert mlp(torch.randn(4)).shape == (2,)
    assert mlp(torch.tensor([[1, 2, 3, 4]])).dtype == torch.float32  # int input is cast
    cnn = make_q_network(torch.Size([3, 5, 5]), 4, (32,))
    assert cnn(torch.rand(6, 3, 5, 5)).shape == (6, 4)
    assert cnn(torch.rand(2, 6, 3, 5, 5)).shape == (2, 6, 4)
    assert cnn(torch.rand(3, 5, 5)).shape == (4,)
    # batched and unbatched calls agree
    x = torch.rand(6, 3, 5, 5)
    torch.testing.assert_close(cnn(x)[2], cnn(x[2]))
    env = GridEnv(GRID, batch_size=(2,), obs_mode="image", seed=0)
    from_spec = make_q_network(env.observation_spec["observation"].shape[1:], 4)
    assert from_spec(env.reset()["observation"]).shape == (2, 4)
    with pytest.raises(ValueError, match="obs_kind"):
        make_q_network([4], 2, obs_kind="graph")
    with pytest.raises(ValueError, match="obs_kind 'image'"):
        make_q_network([4], 2, obs_kind="image")
    with pytest.raises(ValueError, match="scalar state index"):
        make_q_network([], 2)
    with pytest.raises(ValueError, match="num_actions"):
        make_q_network([4], 0)
    with pytest.raises(ValueError, match="hidden"):
        make_q_network([4], 2, hidden=(0,))


# ----------------------------------------------------------------------------- pieces
class _ScriptedEnv(EnvBase):
    """2 sub-envs whose reward, done and terminated at step t (a global step counter, not
    reset by partial resets) are read off tables ``[2, T]``."""

    def __init__(self, reward, done, terminated):
        super().__init__(batch_size=(2,))
        self.table = {"reward": reward, "done": done, "terminated": terminated}
        self.t = 0
        self.observation_spec = Composite(observation=Unbounded((2, 1)), shape=(2,))
        self.action_spec = Categorical(1, shape=(2,))
        self.reward_spec = Unbounded((2, 1))

    def _reset(self, td):
        return TensorDict({"observation": torch.full((2, 1), float(self.t)),
                           **{k: torch.zeros(2, 1, dtype=torch.bool)
                              for k in ("done", "terminated", "truncated")}}, [2])

    def _step(self, td):
        t, self.t = self.t, self.t + 1
        done, term = self.table["done"][:, t], self.table["terminated"][:, t]
        return TensorDict({"observation": torch.full((2, 1), float(self.t)),
                           "reward": self.table["reward"][:, t].unsqueeze(-1),
                           "done": done.unsqueeze(-1), "terminated": term.unsqueeze(-1),
                           "truncated": (done & ~term).unsqueeze(-1)}, [2])

    def _set_seed(self, seed):
        return seed


def test_episode_tracker_matches_hand_computation():
    # 2 sub-envs, two batches of 4 steps; rewards r and done flags by hand, summed by
    # History from the batches as in train_dqn, and by TorchRL's RewardSum (on the env here
    # only to compare: train_dqn no longer appends it)
    r1 = torch.tensor([[1.0, 2.0, 3.0, 4.0], [1.0, 1.0, 1.0, 1.0]])
    d1 = torch.tensor([[False, True, False, True], [False, False, False, False]])
    t1 = torch.tensor([[False, True, False, False], [False, False, False, False]])
    r2 = torch.tensor([[5.0, 0.0, 0.0, 0.0], [1.0, 2.0, 0.0, 0.0]])
    d2 = torch.tensor([[True, False, False, False], [False, True, False, False]])
    env = TransformedEnv(_ScriptedEnv(torch.cat([r1, r2], 1), torch.cat([d1, d2], 1),
                                      torch.cat([t1, d2], 1)), RewardSum())
    tr = History()
    collector = Collector(env, None, frames_per_batch=8, total_frames=16,
                          auto_register_policy_transforms=False)
    theirs = []
    for batch in collector:
        tr.add_episodes(batch, 2)
        tr.frames += batch.numel()
        done = batch["next", "done"].reshape(2, -1)
        theirs.append(batch["next", "episode_reward"].reshape(2, -1)[done])
        carried = batch["next", "episode_reward"].reshape(2, -1)[:, -1]  # 0 after a done
        assert torch.equal(tr.running, carried.masked_fill(done[:, -1], 0.0))
    collector.shutdown()
    returns, successes, end_frames = tr.episodes()
    assert torch.equal(returns, torch.cat(theirs))
    # env 0: [1+2], [3+4] (truncated), [5]; env 1: [1+1+1+1 + 1+2]
    assert returns.tolist() == [3.0, 7.0, 5.0, 7.0]
    assert successes.tolist() == [True, False, True, True]
    # two frames per time step: step t (0-based) ends at frame frames_before + 2 (t + 1)
    assert end_frames.tolist() == [4, 8, 10, 12]
    running = batch["next", "episode_reward"][:, -1].flatten()  # the sums carried on
    assert running.tolist() == [0.0, 0.0]
    tr.running = torch.tensor([2.0, 3.0])
    tr.start_segment()  # a checkpoint boundary resets the env: the episodes under way go
    assert tr.running is None


def _tiny_loss(seed=0):
    torch.manual_seed(seed)
    spec = GymEnv("CartPole-v1").action_spec_unbatched
    net = nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 2))
    return DQNLoss(QValueActor(net, in_keys=["observation"], spec=spec), delay_value=True,
                   action_space=spec)


def _perturb_online(loss, i):
    gen = torch.Generator().manual_seed(i)
    with torch.no_grad():
        for p in loss.value_network_params.values(True, True):
            p.add_(torch.randn(p.shape, generator=gen))


def test_fast_soft_update_equals_torchrl_soft_update_bitwise():
    a, b = _tiny_loss(), _tiny_loss()
    ref, fast = SoftUpdate(a, tau=0.3), make_target_update(b, DQNConfig.grid(tau=0.3))
    before = [t.clone() for t in b.target_value_network_params.values(True, True)]
    for i in range(5):
        _perturb_online(a, i)
        _perturb_online(b, i)
        ref.step()
        fast.step()
    ta = list(a.target_value_network_params.values(True, True))
    tb = list(b.target_value_network_params.values(True, True))
    assert all(torch.equal(x, y) for x, y in zip(ta, tb, strict=True))
    # the targets really moved (the equality is not vacuous)
    assert not any(torch.equal(x, y) for x, y in zip(before, tb, strict=True))


def test_hard_update_copies_every_n_updates():
    loss = _tiny_loss()
    upd = make_target_update(loss, DQNConfig(target_update="hard", target_update_every=3))
    online = loss.value_network_params.flatten_keys()
    target = loss.target_value_network_params.flatten_keys()
    key = next(iter(online.keys()))
    copied = []
    for i in range(1, 8):
        _perturb_online(loss, i)
        upd.step()
        copied.append(bool(torch.equal(online[key], target[key])))
    assert copied == [False, False, True, False, False, True, False]


def test_attack_effect_hand_example():
    # Q(o) = o @ W: 2 actions; clean obs [1, 0] -> Q [2, 1]; shown [0, 1] -> Q [0, 3]
    q = nn.Linear(2, 2, bias=False)
    with torch.no_grad():
        q.weight.copy_(torch.tensor([[2.0, 0.0], [1.0, 3.0]]))
    td = TensorDict({"clean_observation": torch.tensor([[1.0, 0.0], [1.0, 0.0]]),
                     "observation": torch.tensor([[0.0, 1.0], [1.0, 0.0]])}, [2])
    eff = attack_effect(q, td)
    # |Q(clean) - Q(shown)|: row 0: |2-0|, |1-3| -> 2; row 1: 0 -> mean 1.0
    assert eff["q_abs_diff"] == pytest.approx(1.0)
    assert eff["action_changed"] == pytest.approx(0.5)  # row 0 flips 0 -> 1
    assert eff["value_loss"] == pytest.approx(0.5)  # row 0: Q(o,0) - Q(o,1) = 2 - 1
    assert attack_effect(q, td.exclude("clean_observation")) is None


# ----------------------------------------------------------------------------- evaluation
def _down_then_right_policy():
    # coords (row, col): down (1) until the last row, then right (3)
    def act(obs):
        a = torch.where(obs[..., 0] < 4, torch.ones_like(obs[..., 0]),
                        torch.full_like(obs[..., 0], 3)).long()
        return torch.nn.functional.one_hot(a, 4).bool()
    return TensorDictModule(act, in_keys=["observation"], out_keys=["action"])


def test_evaluate_policy_hand_worked_grid():
    grid = GridWorld(rows=5, cols=5, goal=(4, 4), danger=((1, 1),), initial=((0, 0, 1.0),),
                     terminal_goal=True)
    env = GridEnv(grid, batch_size=(3,), seed=0, max_steps=50)
    ev = evaluate_policy(env, _down_then_right_policy(), episodes=5)
    # (0,0) -> 4 downs -> 4 rights -> the step on the goal pays +1 and terminates
    assert ev.returns.tolist() == [1.0] * 5
    assert ev.lengths.tolist() == [9] * 5
    assert ev.success_rate == 1.0 and ev.mean_return == 1.0 and ev.std_return == 0.0
    always_down = TensorDictModule(
        lambda obs: torch.nn.functional.one_hot(torch.ones(obs.shape[:-1], dtype=torch.long),
                                                4).bool(),
        in_keys=["observation"], out_keys=["action"])
    ev = evaluate_policy(env, always_down, episodes=4)
    assert ev.success_rate == 0.0 and ev.lengths.tolist() == [50] * 4  # truncated, no reward
    assert ev.mean_return == 0.0
    with pytest.raises(ValueError, match="episodes"):
        evaluate_policy(env, always_down, episodes=0)


# ----------------------------------------------------------------------------- resume
def _resume_case(env_fn, cfg, tmp_path):
    full = train_dqn(env_fn, cfg, progress=False)
    stopped = train_dqn(env_fn, cfg, progress=False, checkpoint_dir=tmp_path,
                        stop_after_frames=1)
    assert stopped.frames == cfg.checkpoint_every  # stopped at the first boundary
    assert not _same_weights(stopped.q_network, full.q_network)
    resumed = train_dqn(env_fn, cfg, progress=False, checkpoint_dir=tmp_path, resume=True)
    assert resumed.resumed_from == cfg.checkpoint_every
    assert resumed.frames == full.frames == cfg.total_frames
    assert _same_weights(resumed.q_network, full.q_network)  # bitwise
    assert torch.equal(resumed.losses, full.losses)
    assert torch.equal(resumed.episode_returns, full.episode_returns)
    assert resumed.epsilon == full.epsilon
    return full, resumed


def test_resume_equals_uninterrupted_run_grid(tmp_path):
    cfg = DQNConfig.grid(frames=3072, init_random_frames=512, checkpoint_every=1024,
                         updates_per_batch=8, eps_frames=2048, seed=3)
    full, _ = _resume_case(_grid_env(seed=3), cfg, tmp_path)
    # the final checkpoint loads with weights_only=True and holds the final weights
    ck = torch.load(tmp_path / CHECKPOINT_NAME, weights_only=True)
    assert ck["frames"] == cfg.total_frames
    assert all(torch.equal(ck["q_network"][k], v)
               for k, v in full.q_network.state_dict().items())
    assert ck["replay_buffer"]["_storage"]["_len"] == cfg.total_frames
    assert isinstance(ck["rng_torch"], torch.Tensor)
    # a different seed gives different weights (the equality above is not vacuous)
    other = train_dqn(_grid_env(seed=4), cfg.replace(seed=4), progress=False)
    assert not _same_weights(other.q_network, full.q_network)


def test_resume_with_a_stochastic_adversary(tmp_path):
    # the uniform attack draws from its own torch.Generator: its state is checkpointed too
    from neural_samm.adversaries import make_adversary

    factory = make_adversary("uniform").attack_factory(grid=GRID, obs_mode="coords")

    def run(**kw):
        cfg = DQNConfig.grid(frames=2048, init_random_frames=256, checkpoint_every=768,
                             updates_per_batch=4, eps_frames=1024, seed=1)
        return train_dqn(_grid_env(seed=1), cfg, adversary=factory, progress=False, **kw)

    full = run()
    run(checkpoint_dir=tmp_path, stop_after_frames=1)
    resumed = run(checkpoint_dir=tmp_path, resume=True)
    assert resumed.resumed_from == 768
    assert _same_weights(resumed.q_network, full.q_network)
    assert torch.equal(resumed.attack["action_changed"], full.attack["action_changed"])
    assert len(load_checkpoint(tmp_path / CHECKPOINT_NAME)["rng_adversary"]) == 1


def test_resume_equals_uninterrupted_run_cartpole(tmp_path):
    cfg = DQNConfig.cartpole(frames=1792, init_random_frames=512, checkpoint_every=768,
                             updates_per_batch=4, eps_frames=1000, hidden=(32, 32),
                             target_update_every=8)
    _resume_case(lambda: GymEnv("CartPole-v1"), cfg, tmp_path)
    ck = load_checkpoint(tmp_path / CHECKPOINT_NAME)
    assert ck["config"]["hidden"] == (32, 32) and ck["updates"] == 4 * (1792 // 256 - 1)


def test_resume_mid_interval_of_hard_target_updates(tmp_path):
    # 4 updates per batch from the first batch on: 12 before the boundary at 768 frames, a
    # copy every 5, so HardUpdate's counter (12 % 5 = 2) must resume mid-interval
    cfg = DQNConfig.grid(frames=1536, init_random_frames=256, checkpoint_every=768,
                         updates_per_batch=4, eps_frames=1024, target_update="hard",
                         target_update_every=5, seed=2)
    _resume_case(_grid_env(seed=2), cfg, tmp_path)
    assert load_checkpoint(tmp_path / CHECKPOINT_NAME)["updates"] == 4 * 6


def test_importing_the_solvers_does_not_import_torchrl():
    import subprocess
    import sys

    code = ("import sys, neural_samm.rl, neural_samm.rl.deep as d; d.DQNConfig.grid(); "
            "d.make_q_network([2], 4); print('torchrl' in sys.modules); d.train_dqn; "
            "print('torchrl' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["False", "True"]


def test_resume_rejects_a_different_config(tmp_path):
    cfg = DQNConfig.grid(frames=1024, init_random_frames=256, checkpoint_every=512,
                         updates_per_batch=2)
    train_dqn(_grid_env(), cfg, progress=False, checkpoint_dir=tmp_path, stop_after_frames=1)
    with pytest.raises(ConfigError, match=r"^lr: 0\.01, but .*\.pt was trained with 0\.001$"):
        train_dqn(_grid_env(), cfg.replace(lr=1e-2), progress=False, checkpoint_dir=tmp_path,
                  resume=True)
    with pytest.raises(ValueError, match="checkpoint_dir"):
        train_dqn(_grid_env(), cfg, progress=False, resume=True)
    # more frames is allowed: training continues from the checkpoint
    longer = train_dqn(_grid_env(), cfg.replace(frames=1536), progress=False,
                       checkpoint_dir=tmp_path, resume=True)
    assert longer.resumed_from == 512 and longer.frames == 1536


def _small_cfg(**changes):
    return DQNConfig.grid(frames=1024, init_random_frames=256, checkpoint_every=512,
                          updates_per_batch=2, **changes)


@pytest.fixture(scope="module")
def stopped(tmp_path_factory):
    """A checkpoint at 512 of 1024 frames."""
    out = tmp_path_factory.mktemp("stopped")
    train_dqn(_grid_env(), _small_cfg(), progress=False, checkpoint_dir=out,
              stop_after_frames=1)
    return out / CHECKPOINT_NAME


class _Foreign:
    def __reduce__(self):  # harmless if it ever ran
        return (os.getcwd, ())


def _edited(fn):
    def edit(path, d):
        fn(d)
        torch.save(d, path)
    return edit


def _first_tensor(entry, value):
    def fn(d):
        k = next(iter(d[entry]))
        d[entry][k] = torch.full_like(d[entry][k], value)
    return fn


def _inf_moment(d):
    d["optimizer"]["state"][0]["exp_avg"][0] = float("inf")


@pytest.mark.parametrize(("edit", "match"), [
    (lambda p, d: p.write_bytes(b""), "an empty file, not a checkpoint written by neural-samm"),
    (lambda p, d: p.write_bytes(bytes(range(256)) * 16), "not a checkpoint written by "
                                                         "neural-samm: not a file of tensors"),
    (lambda p, d: p.write_bytes(p.read_bytes()[:5000]), "truncated, or not a torch file"),
    (lambda p, d: torch.save({"format": 1, "x": _Foreign()}, p),
     "asks for the Python object posix.getcwd"),
    (lambda p, d: torch.save([1, 2], p), "it holds a list, not a mapping"),
    (_edited(lambda d: d.__setitem__("format", 2)), "format 2 is not supported"),
    (_edited(lambda d: d.pop("loss")), "it has no loss"),
    (_edited(lambda d: d.pop("replay_buffer")), "it has no replay_buffer"),
    (_edited(lambda d: d.__setitem__("history", {"returns": "x"})),
     "history is a dict; expected a mapping of tensors"),
    (_edited(lambda d: d["history"].pop("successes")), "history has no successes"),
    (_edited(lambda d: d.__setitem__("frames", "512")), "frames is a str; expected int"),
    (_edited(lambda d: d.__setitem__("frames", -256)), "frames is -256; a checkpoint holds "
                                                       r"a positive multiple"),
    (_edited(lambda d: d.__setitem__("frames", 100)), "frames is 100"),
    (_edited(lambda d: d.__setitem__("frames", 10**9)), "beyond the 1024 frames of the run"),
    (_edited(lambda d: d["config"].__setitem__("lr", -1.0)), "its config is not a DQN config"),
    (_edited(lambda d: d["selection"].__setitem__("best_frames", "x")),
     "selection is not an evaluation record"),
    (_edited(lambda d: d.pop("format")), "it has no format entry"),
    (_edited(_first_tensor("q_network", float("nan"))), r"q_network\.net\.0\.weight holds NaN"),
    (_edited(_first_tensor("loss", float("inf"))), r"loss\..* holds NaN or inf"),
    (_edited(_inf_moment), r"optimizer\.state\.0\.exp_avg holds NaN or inf"),
])
def test_a_broken_checkpoint_is_refused_naming_the_file(stopped, tmp_path, edit, match):
    path = tmp_path / CHECKPOINT_NAME
    shutil.copy(stopped, path)
    edit(path, torch.load(path, weights_only=True))
    with pytest.raises(CheckpointError, match=rf"^{re.escape(str(path))}: .*{match}"):
        load_checkpoint(path)
    with pytest.raises(CheckpointError, match=re.escape(str(path))):  # before writing anything
        train_dqn(_grid_env(), _small_cfg(), progress=False, checkpoint_dir=tmp_path,
                  resume=True, log_dir=tmp_path / "tb")
    assert sorted(p.name for p in tmp_path.iterdir()) == [CHECKPOINT_NAME]


@pytest.mark.parametrize(("edit", "match"), [
    (lambda d: d["rng_adversary"].append(d["rng_torch"]),
     "holds 1 adversary generator states; this run's adversary has 0"),
    # another checkpoint boundary: the replay buffer does not hold those frames
    (lambda d: d.__setitem__("frames", 768), "its replay buffer holds 512 transitions; 768"),
])
def test_a_checkpoint_that_does_not_fit_the_run_is_refused_before_writing(stopped, tmp_path,
                                                                          edit, match):
    path = tmp_path / CHECKPOINT_NAME
    shutil.copy(stopped, path)
    _edited(edit)(path, torch.load(path, weights_only=True))
    with pytest.raises(CheckpointError, match=rf"^{re.escape(str(path))}: {match}"):
        train_dqn(_grid_env(), _small_cfg(), progress=False, checkpoint_dir=tmp_path,
                  resume=True, log_dir=tmp_path / "tb")
    assert sorted(p.name for p in tmp_path.iterdir()) == [CHECKPOINT_NAME]


def test_resume_to_fewer_frames_than_the_checkpoint_holds_is_refused(stopped, tmp_path):
    shutil.copy(stopped, tmp_path / CHECKPOINT_NAME)
    with pytest.raises(ConfigError, match=r"^frames: 256 is fewer than the 512 frames .*; "
                                          r"resume with frames >= 512$"):
        train_dqn(_grid_env(), _small_cfg().replace(frames=256), progress=False,
                  checkpoint_dir=tmp_path, resume=True)


def test_train_dqn_rejects_bad_env_and_batch():
    cfg = DQNConfig.grid(frames=256, init_random_frames=0, frames_per_batch=250,
                         checkpoint_every=None)
    with pytest.raises(ValueError, match="multiple of the env's batch size"):
        train_dqn(_grid_env(batch=16), cfg, progress=False)
    with pytest.raises(ValueError, match="EnvBase"):
        train_dqn(lambda: object(), DQNConfig.grid(), progress=False)


# ----------------------------------------------------------------------------- learning
def test_dqn_learns_the_5x5_grid():
    cfg = DQNConfig.grid(frames=10_240, eps_frames=3_072, seed=0)
    res = train_dqn(_grid_env(seed=0), cfg, progress=False)
    ev = evaluate_policy(GridEnv(GRID, batch_size=(16,), seed=100), res.policy, episodes=64)
    assert ev.success_rate >= 0.95
    # +1 at the goal and no danger cell on the way (the safe paths exist from every start)
    assert ev.mean_return >= 0.95
    # shortest safe paths from the P0 cells take 9, 5, 5, 7 steps (goal step included)
    assert set(ev.lengths.tolist()) <= {5, 7, 9}
    assert res.frames == 10_240 and res.frames_per_second > 0
    # learning starts with the batch that completes the 512 random frames (the 2nd)
    assert res.losses.numel() == 10_240 // 256 - 1


def test_critic_adversary_reads_the_live_q_network(tmp_path):
    from neural_samm.adversaries import make_adversary

    seen = []
    factory = make_adversary("critic").attack_factory(grid=GRID, obs_mode="coords")

    def adversary(q_network):
        seen.append(q_network)
        return factory(q_network)

    cfg = DQNConfig.grid(frames=2048, init_random_frames=256, updates_per_batch=4,
                         checkpoint_every=None)
    res = train_dqn(_grid_env(), cfg, adversary=adversary, progress=False,
                    log_dir=tmp_path / "tb")
    assert len(seen) == 1 and seen[0] is res.q_network
    n_batches = 2048 // 256
    assert res.attack["frames"].tolist() == [256.0 * (i + 1) for i in range(n_batches)]
    assert ((res.attack["action_changed"] >= 0) & (res.attack["action_changed"] <= 1)).all()
    assert (res.attack["value_loss"] >= 0).all()
    # the critic shows argmin V over B(s): under the final network, the perturbed
    # observation never has a higher value than the clean one
    env = GridEnv(GRID, batch_size=(64,), seed=5).append_transform(factory(res.q_network))
    td = env.reset()
    with torch.no_grad():
        v_clean = res.q_network(td["clean_observation"]).max(-1).values
        v_shown = res.q_network(td["observation"]).max(-1).values
    assert (v_shown <= v_clean + 1e-6).all()
    events = list((tmp_path / "tb").rglob("events.out.tfevents*"))
    assert len(events) == 1
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(events[0]))
    acc.Reload()
    assert set(acc.Tags()["scalars"]) >= {
        "train/loss", "train/epsilon", "train/fps", "episode/return", "episode/success",
        "attack/q_abs_diff", "attack/action_changed", "attack/value_loss"}
    logged = [e.value for e in acc.Scalars("attack/action_changed")]
    assert logged == pytest.approx(res.attack["action_changed"].tolist())


@pytest.mark.slow
def test_dqn_learns_the_grid_from_images():
    cfg = DQNConfig.grid(frames=10_240, eps_frames=3_072, seed=0)
    res = train_dqn(_grid_env(obs_mode="image"), cfg, progress=False)
    ev = evaluate_policy(GridEnv(GRID, batch_size=(16,), obs_mode="image", seed=100),
                         res.policy, episodes=64)
    assert ev.success_rate >= 0.95 and ev.mean_return >= 0.95


@pytest.mark.slow
def test_cartpole_policy_beats_random_by_a_wide_margin():
    cfg = DQNConfig.cartpole(frames=30_000, eps_frames=4_800, seed=0)
    res = train_dqn(lambda: GymEnv("CartPole-v1"), cfg, progress=False)
    learned = evaluate_policy(GymEnv("CartPole-v1"), res.policy, episodes=10, seed=123)
    env = GymEnv("CartPole-v1")
    random_policy = TensorDictModule(
        lambda obs: env.action_spec.rand(obs.shape[:-1]), in_keys=["observation"],
        out_keys=["action"])
    torch.manual_seed(0)
    rand = evaluate_policy(env, random_policy, episodes=50, seed=123)
    assert rand.mean_return < 40  # a random CartPole policy lasts ~22 steps
    assert learned.mean_return >= 4 * rand.mean_return
    assert learned.mean_return >= 100


def test_q_network_size_counts_without_allocating():
    """An MLP's weights and biases, counted by hand: 4 -> 256 -> 256 -> 2."""
    from neural_samm.rl.deep import make_q_network, q_network_size

    hand = (4 * 256 + 256) + (256 * 256 + 256) + (256 * 2 + 2)
    assert q_network_size([4], 2, (256, 256)) == hand
    assert hand == sum(p.numel() for p in make_q_network([4], 2, (256, 256)).parameters())
    assert q_network_size([100_000], 4, (100_000, 100_000)) > 10**10  # never allocated
