"""Best-snapshot selection of the deep loop (neural_samm.rl.deep.selection): the returned
network is the one that scored best, the evaluation leaves training untouched, and a
resumed run selects the same snapshot."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import GymEnv

from neural_samm.rl.deep import DQNConfig, evaluate_policy, load_checkpoint, train_dqn
from neural_samm.rl.deep.selection import EVAL_SEED_OFFSET
from neural_samm.samdp import paper_grid
from neural_samm.samdp.torch_env import GridEnv

GRID = paper_grid(terminal_goal=True)


def _grid_env(seed):
    return lambda: GridEnv(GRID, batch_size=(16,), obs_mode="coords", seed=seed)


def _same(a, b) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def _cfg(seed, **kw):
    return DQNConfig.grid(frames=3072, init_random_frames=512, checkpoint_every=1024,
                          updates_per_batch=8, eps_frames=2048, seed=seed, select_every=512,
                          select_episodes=16, **kw)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_selected_network_is_the_best_evaluated_and_training_is_untouched(seed):
    cfg = _cfg(seed)
    res = train_dqn(_grid_env(seed), cfg, progress=False)
    assert res.eval_frames.tolist() == list(range(512, 3073, 512))
    best = int(torch.argmax(res.eval_returns.flip(0)))  # ties: the later evaluation
    best = len(res.eval_returns) - 1 - best
    assert res.selected_frames == int(res.eval_frames[best])
    # an independent replay of the evaluation scores the returned network the same
    again = evaluate_policy(_grid_env(seed)(), res.policy, episodes=16,
                            seed=seed + EVAL_SEED_OFFSET)
    assert again.mean_return == pytest.approx(float(res.eval_returns[best]), abs=1e-6)
    # the evaluations draw nothing from the training run's generators
    plain = train_dqn(_grid_env(seed), cfg.replace(select_every=0), progress=False)
    assert torch.equal(plain.losses, res.losses)
    assert torch.equal(plain.episode_returns, res.episode_returns)
    assert plain.selected_frames is None and plain.eval_returns.numel() == 0
    if res.selected_frames == cfg.total_frames:
        assert _same(plain.q_network, res.q_network)


def test_resume_selects_the_same_snapshot(tmp_path):
    cfg = _cfg(3)
    full = train_dqn(_grid_env(3), cfg, progress=False)
    stopped = train_dqn(_grid_env(3), cfg, progress=False, checkpoint_dir=tmp_path,
                        stop_after_frames=1)
    saved = load_checkpoint(tmp_path / "dqn_checkpoint.pt")["selection"]
    assert saved["frames"] == [512, 1024]
    # an interrupted run returns its live network, so it names no selected snapshot
    assert stopped.frames == 1024 and stopped.eval_frames.tolist() == [512, 1024]
    assert stopped.selected_frames is None
    resumed = train_dqn(_grid_env(3), cfg, progress=False, checkpoint_dir=tmp_path,
                        resume=True)
    assert resumed.resumed_from == 1024
    assert resumed.selected_frames == full.selected_frames
    assert torch.equal(resumed.eval_returns, full.eval_returns)
    assert _same(resumed.q_network, full.q_network)
    # resuming a finished run returns the same snapshot again
    done = train_dqn(_grid_env(3), cfg, progress=False, checkpoint_dir=tmp_path, resume=True)
    assert done.selected_frames == full.selected_frames and _same(done.q_network,
                                                                  full.q_network)



def test_select_clean_too_keeps_the_snapshot_with_the_best_lower_return(monkeypatch):
    """``clean_too``: a snapshot's score is the lower of its return under the adversary and
    clean, whichever is lower, and the kept snapshot is the best by that score (a network
    that does well only under its attack loses to one that does well both ways)."""
    from torch import nn

    from neural_samm.rl.deep.selection import Selection

    returns = {}  # (snapshot, attacked?) -> mean return, what the episodes would give

    def play(q_network, actor, env_fn, adversary, episodes, seed):
        return returns[(q_network.tag, adversary is not None)]

    monkeypatch.setattr(Selection, "_play", staticmethod(play))
    nets = []
    for tag, attacked, clean in ((0, 500.0, 120.0), (1, 450.0, 480.0), (2, 90.0, 470.0)):
        net = nn.Linear(1, 1)
        net.tag = tag
        returns[(tag, True)], returns[(tag, False)] = attacked, clean
        nets.append(net)
    for clean_too, scores, kept in ((False, [500.0, 450.0, 90.0], 0),
                                    (True, [120.0, 450.0, 90.0], 1)):
        sel = Selection()
        for i, net in enumerate(nets):
            sel.evaluate(net, None, None, lambda q: None, episodes=5, seed=0,
                         frames=100 * (i + 1), clean_too=clean_too)
        assert sel.returns == scores and sel.best_frames == 100 * (kept + 1)
    sel = Selection()  # no adversary: the training conditions are clean, one play
    sel.evaluate(nets[0], None, None, None, episodes=5, seed=0, frames=1, clean_too=True)
    assert sel.returns == [120.0]


def test_select_clean_too_in_training_scores_replay_and_training_is_untouched():
    """``DQNConfig.select_clean_too`` under the critic adversary on the grid: the same
    training, every score at most the attacked-only score of the same snapshot, and the
    kept network's score is the lower of its replays under the critic and clean."""
    from neural_samm.adversaries import make_adversary

    factory = make_adversary("critic").attack_factory(grid=GRID, obs_mode="coords")
    for seed in (0, 1):
        cfg = _cfg(seed, select_clean_too=True)
        res = train_dqn(_grid_env(seed), cfg, adversary=factory, progress=False)
        alone = train_dqn(_grid_env(seed), cfg.replace(select_clean_too=False),
                          adversary=factory, progress=False)
        assert torch.equal(alone.losses, res.losses)
        assert (res.eval_returns <= alone.eval_returns + 1e-9).all()
        best = int(torch.argmax(res.eval_returns.flip(0)))
        best = len(res.eval_returns) - 1 - best
        assert res.selected_frames == int(res.eval_frames[best])
        sd = seed + EVAL_SEED_OFFSET
        env = _grid_env(seed)()
        attacked = evaluate_policy(env.append_transform(factory(res.q_network)), res.policy,
                                   episodes=16, seed=sd).mean_return
        clean = evaluate_policy(_grid_env(seed)(), res.policy, episodes=16,
                                seed=sd).mean_return
        assert float(res.eval_returns[best]) == pytest.approx(min(attacked, clean), abs=1e-6)


def test_select_every_must_be_whole_batches():
    with pytest.raises(ValueError, match="select_every"):
        DQNConfig.grid(select_every=100)


@pytest.mark.slow
def test_cartpole_preset_reaches_full_return():
    # issue 11: the CartPole preset (50k frames, rl-zoo's hyper-parameters, best snapshot)
    cfg = DQNConfig.cartpole(seed=3)
    res = train_dqn(lambda: GymEnv("CartPole-v1"), cfg, progress=False)
    ev = evaluate_policy(GymEnv("CartPole-v1"), res.policy, episodes=20, seed=10_003)
    assert ev.mean_return >= 475
