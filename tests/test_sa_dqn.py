"""SA-DQN's regulariser (rl/deep/robust.py) against a hand-worked margin and a grid search
over the eps-ball of a small network."""

from __future__ import annotations

import pytest
import torch
from _ball_search import worst_gap
from torch import nn

from neural_samm.config import ConfigError, DQNConfig
from neural_samm.rl.deep.robust import margin_violation, sa_regulariser


def test_margin_violation_by_hand():
    q = torch.tensor([[1.0, 3.0, 2.5], [0.0, -1.0, 0.2]])
    greedy = torch.tensor([1, 2])
    # row 0: best other 2.5 vs 3.0 -> relu(-0.5 + m); row 1: 0.0 vs 0.2 -> relu(-0.2 + m)
    assert margin_violation(q, greedy).tolist() == [0.0, 0.0]
    assert margin_violation(q, greedy, 0.6).tolist() == pytest.approx([0.1, 0.4])
    assert margin_violation(q, torch.tensor([0, 1])).tolist() == pytest.approx([2.0, 1.2])


def _net(seed):
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(2, 16), nn.Tanh(), nn.Linear(16, 3))


def _worst_case(net, obs, eps, margin, n=81):
    """max over an n x n grid of the ball of the violation relu(gap + margin), per
    observation (the hinge is monotone in the gap, so it is the hinge of the worst gap)."""
    return torch.relu(worst_gap(net, obs, eps, n)[0] + margin)


@pytest.mark.parametrize("margin", [0.5, 0.0])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pgd_is_a_tight_lower_bound_of_the_worst_case_over_the_ball(seed, margin):
    # margin 0 (the default): every clean point satisfies the margin, so an ascent on the
    # hinge itself would never move (its relu has no gradient there) and return 0
    net = _net(seed)
    obs = torch.randn(64, 2, generator=torch.Generator().manual_seed(seed))
    eps = 0.3 if margin else 1.0  # a ball large enough to flip some greedy actions
    exact = _worst_case(net, obs, eps, margin).mean()
    pgd = sa_regulariser(net, obs, eps=eps, steps=20, margin=margin)
    pgd = float(pgd.detach())
    assert pgd <= float(exact) + 1e-3  # a grid point may fall just short of a corner
    assert pgd >= 0.9 * float(exact) and (float(exact) < 1e-3 or pgd > 0)
    assert float(sa_regulariser(net, obs, eps=0.0, margin=margin).detach()) <= pgd


def test_descending_the_regulariser_widens_the_margin_everywhere_in_the_ball():
    net = _net(3)
    obs = torch.randn(64, 2, generator=torch.Generator().manual_seed(3))
    before = float(_worst_case(net, obs, 0.3, 0.5).mean())
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(200):
        opt.zero_grad()
        sa_regulariser(net, obs, eps=0.3, steps=5, margin=0.5).backward()
        opt.step()
    # measured: 0.413 -> 0.246 after 200 steps (the PGD inner point, 5 steps from the clean
    # one, is what is descended; the grid's worst case falls with it)
    assert float(_worst_case(net, obs, 0.3, 0.5).mean()) < 0.7 * before


def test_robust_settings_are_validated():
    assert DQNConfig.cartpole(robust="sa_pgd").robust_kappa == 0.1
    with pytest.raises(ConfigError, match="robust"):
        DQNConfig.cartpole(robust="crown")
    with pytest.raises(ConfigError, match="robust_eps"):
        DQNConfig.cartpole(robust_eps=-0.1)


def test_train_dqn_adds_the_regulariser_to_the_td_loss():
    from neural_samm.jobs.deep_expert import cartpole_env
    from neural_samm.rl.deep import train_dqn

    base = dict(seed=0, frames=1536, updates_per_batch=8, checkpoint_every=None)
    plain = train_dqn(lambda: cartpole_env(1), DQNConfig.cartpole(**base), progress=False)
    robust = train_dqn(lambda: cartpole_env(1),
                       DQNConfig.cartpole(**base, robust="sa_pgd", robust_kappa=10.0,
                                          robust_margin=1.0), progress=False)
    # same data up to the first update; the loss differs by kappa * R >= 0 from there
    assert robust.losses[0] > plain.losses[0]
    assert all(torch.isfinite(p).all() for p in robust.q_network.parameters())


def test_the_default_regulariser_changes_training():
    # with the default robust_margin 0 the regulariser must act (it once returned 0 there)
    from neural_samm.jobs.deep_expert import cartpole_env
    from neural_samm.rl.deep import train_dqn

    small = dict(frames=1536, init_random_frames=512, updates_per_batch=8, select_every=0,
                 hidden=(32, 32))
    plain = train_dqn(lambda: cartpole_env(1), DQNConfig.cartpole(**small), progress=False)
    robust = train_dqn(lambda: cartpole_env(1), DQNConfig.cartpole(robust="sa_pgd", **small),
                       progress=False)
    assert not torch.equal(plain.losses, robust.losses)
    sp, sr = plain.q_network.state_dict(), robust.q_network.state_dict()
    assert any(not torch.equal(sp[k], sr[k]) for k in sp)


# ---------------------------------------------------------------- the radius's ramp-up


def test_ramped_eps_by_hand():
    from neural_samm.rl.deep.robust import ramped_eps

    # eps * frames / ramp_frames up to ramp_frames, then eps; ramp 0: eps from frame 0
    assert [ramped_eps(0.05, 25_000, f) for f in (0, 5_000, 12_500, 25_000, 40_000)] == \
        pytest.approx([0.0, 0.01, 0.025, 0.05, 0.05])
    assert ramped_eps(0.05, 0, 0) == 0.05
    assert ramped_eps(0.05, 0, 1_000) == 0.05


def test_train_phase_uses_the_ramped_radius(monkeypatch):
    # one phase of 2 updates after each batch of 256 frames, learning from frame 512 on: the
    # regulariser sees eps 0.04 * frames / 1024 at 512 and 768, then 0.04
    from neural_samm.jobs.deep_expert import cartpole_env
    from neural_samm.rl.deep import learner, train_dqn

    seen = []
    real = learner.sa_regulariser

    def spy(net, obs, *, eps, steps, margin):
        seen.append(eps)
        return real(net, obs, eps=eps, steps=steps, margin=margin)

    monkeypatch.setattr(learner, "sa_regulariser", spy)
    cfg = DQNConfig.cartpole(frames=1536, init_random_frames=512, updates_per_batch=2,
                             select_every=0, hidden=(16,), checkpoint_every=None,
                             robust="sa_pgd", robust_eps=0.04, robust_eps_frames=1024)
    train_dqn(lambda: cartpole_env(1), cfg, progress=False)
    by_phase = [0.04 * 512 / 1024, 0.04 * 768 / 1024, 0.04, 0.04, 0.04]
    assert seen == pytest.approx([e for e in by_phase for _ in range(2)])


@pytest.mark.parametrize("robust", ["sa_pgd", "sa_ibp"])
def test_ball_regularisers_centre_on_the_true_observation_under_an_attack(monkeypatch,
                                                                          robust):
    """Trained under a PGD adversary, the hinge's ball is B_eps(s) around the true
    observation (what the transform keeps as ``clean_observation``), not around the shown
    one the adversary picked (it was: every regulariser input was an attacked observation);
    without an attack it is the observation itself."""
    from neural_samm.adversaries.ball_attacks import PGDAttack
    from neural_samm.adversaries.transform import ObservationAttack
    from neural_samm.jobs.deep_expert import cartpole_env
    from neural_samm.rl.deep import learner, train_dqn

    seen, clean, shown = [], [], []
    real_remember = learner.Learner.remember
    name = "sa_regulariser" if robust == "sa_pgd" else "ibp_regulariser"
    real = getattr(learner, name)

    def spy(net, obs, **kw):
        seen.append(obs.detach().clone())
        return real(net, obs, **kw)

    def remember(self, data):
        if "clean_observation" in data.keys():
            clean.append(data["clean_observation"].reshape(-1, 4))
        shown.append(data["observation"].reshape(-1, 4))
        return real_remember(self, data)

    monkeypatch.setattr(learner, name, spy)
    monkeypatch.setattr(learner.Learner, "remember", remember)
    cfg = DQNConfig.cartpole(frames=768, init_random_frames=256, updates_per_batch=2,
                             eps_frames=512, select_every=0, hidden=(16,),
                             checkpoint_every=None, robust=robust, robust_eps=0.05)
    attack = lambda q: ObservationAttack(PGDAttack(q, 0.05, steps=2, targeted=True))  # noqa: E731
    train_dqn(lambda: cartpole_env(1), cfg, adversary=attack, progress=False)
    inputs, C, Sh = torch.cat(seen), torch.cat(clean), torch.cat(shown)
    assert len(inputs) == 3 * 2 * 64 and float((Sh - C).abs().amax(-1).max()) > 0.04

    def members(x, pool):
        return ((x[:, None, :] - pool[None]).abs().amax(-1) == 0).any(1)

    assert bool(members(inputs, C).all())
    moved = (Sh - C).abs().amax(-1) > 0  # rows the attack changed: none of them reach it
    assert not bool(members(inputs, Sh[moved]).any())
    seen.clear(), clean.clear(), shown.clear()
    train_dqn(lambda: cartpole_env(1), cfg, progress=False)
    assert not clean and bool(members(torch.cat(seen), torch.cat(shown)).all())


def test_a_checkpoint_without_the_true_observations_is_refused(monkeypatch, tmp_path):
    """A checkpoint of an SA-DQN run under attack written before the buffer kept the true
    observation: resuming it would centre the hinge on TorchRL's zero fill for every stored
    transition; it is refused naming the column."""
    from neural_samm.adversaries.ball_attacks import PGDAttack
    from neural_samm.adversaries.transform import ObservationAttack
    from neural_samm.jobs.deep_expert import cartpole_env
    from neural_samm.rl.deep import learner, train_dqn
    from neural_samm.rl.deep.checkpoint import CheckpointError

    cfg = DQNConfig.cartpole(frames=1024, init_random_frames=256, updates_per_batch=1,
                             eps_frames=512, select_every=0, hidden=(16,),
                             checkpoint_every=512, robust="sa_pgd", robust_eps=0.05)
    attack = lambda q: ObservationAttack(PGDAttack(q, 0.05, steps=1, targeted=True))  # noqa: E731
    with monkeypatch.context() as old:  # the buffer of the code before: no true observation
        old.setattr(learner, "observation_attacks", lambda transform: [])
        train_dqn(lambda: cartpole_env(1), cfg, adversary=attack, progress=False,
                  checkpoint_dir=tmp_path, stop_after_frames=512)
    with pytest.raises(CheckpointError, match="its replay buffer has no clean_observation"):
        train_dqn(lambda: cartpole_env(1), cfg, adversary=attack, progress=False,
                  checkpoint_dir=tmp_path, resume=True)


def test_train_phase_without_frames_uses_the_full_radius(monkeypatch):
    from neural_samm.rl.deep import learner

    seen = []
    monkeypatch.setattr(learner, "sa_regulariser",
                        lambda net, obs, *, eps, steps, margin: seen.append(eps) or
                        torch.zeros(()))

    class Stub:  # just what train_phase reads
        class buffer:
            @staticmethod
            def sample(n):
                from tensordict import TensorDict

                return TensorDict({"observation": torch.zeros(n, 4),
                                   "action": torch.zeros(n, 2, dtype=torch.long),
                                   "next": {"observation": torch.zeros(n, 4),
                                            "reward": torch.zeros(n, 1),
                                            "terminated": torch.zeros(n, 1, dtype=torch.bool)}},
                                  [n])

        td_loss = staticmethod(lambda obs, *rest: net(obs).sum())
        device = torch.device("cpu")
        robust_key = "observation"
        q_network = None
        params = None
        optimizer = None
        target_update = None

    net = nn.Linear(4, 2)
    Stub.q_network, Stub.params = net, list(net.parameters())
    Stub.optimizer = torch.optim.SGD(Stub.params, lr=0.0)
    Stub.target_update = type("U", (), {"step": staticmethod(lambda: None)})
    cfg = DQNConfig.cartpole(updates_per_batch=3, robust="sa_pgd", robust_eps=0.05,
                             robust_eps_frames=10_000)
    learner.train_phase(Stub, cfg)
    learner.train_phase(Stub, cfg, 2_500)
    assert seen == pytest.approx([0.05] * 3 + [0.0125] * 3)


def test_new_robust_settings_are_validated():
    default = DQNConfig.cartpole()
    assert (default.robust_eps_frames, default.robust_select_under_attack) == (0, False)
    with pytest.raises(ConfigError, match="robust_eps_frames"):
        DQNConfig.cartpole(robust_eps_frames=1000)  # robust: none
    with pytest.raises(ConfigError, match="robust_select_under_attack"):
        DQNConfig.cartpole(robust_select_under_attack=True)
    with pytest.raises(ConfigError, match="robust_select_under_attack"):
        DQNConfig.cartpole(robust="sa_pgd", robust_select_under_attack=True, select_every=0)
    with pytest.raises(ConfigError, match="robust_eps_frames"):
        DQNConfig.cartpole(robust="sa_pgd", robust_eps_frames=-1)
    ok = DQNConfig.cartpole(robust="sa_pgd", robust_eps_frames=25_000,
                            robust_select_under_attack=True)
    assert ok.robust_eps_frames == 25_000 and ok.robust_select_under_attack


# ---------------------------------------------------------------- selection under attack


class _FakeEnv:
    def __init__(self):
        self.attacked = False

    def append_transform(self, transform):
        self.attacked = transform == "pgd"
        return self

    def close(self):
        pass


def test_selection_under_attack_keeps_the_snapshot_a_hand_computation_says(monkeypatch):
    from types import SimpleNamespace

    from neural_samm.rl.deep import selection as sel_mod

    # (clean, attacked) mean returns of three snapshots: clean alone keeps A (500); the
    # lower of the two keeps B (min 100 / 400 / 300)
    table = {0: (500.0, 100.0), 1: (450.0, 400.0), 2: (300.0, 500.0)}
    net = nn.Linear(4, 2)

    def fake_eval(env, actor, episodes, seed):
        return SimpleNamespace(mean_return=table[net.tag][int(env.attacked)])

    monkeypatch.setattr(sel_mod, "evaluate_policy", fake_eval)
    plain, robust = sel_mod.Selection(), sel_mod.Selection()
    for tag in (0, 1, 2):
        net.tag = tag
        with torch.no_grad():
            net.bias.fill_(tag)
        plain.evaluate(net, None, _FakeEnv, None, episodes=5, seed=0, frames=100 * tag)
        robust.evaluate(net, None, _FakeEnv, None, episodes=5, seed=0, frames=100 * tag,
                        attack=lambda q: "pgd")
    assert plain.returns == [500.0, 450.0, 300.0] and plain.best_frames == 0
    assert robust.returns == [100.0, 400.0, 300.0] and robust.best_frames == 100
    assert robust.best_return == 400.0
    assert robust.best_state["bias"].tolist() == [1.0, 1.0]


def test_pgd_judge_flips_a_greedy_action_inside_the_ball():
    from neural_samm.jobs.deep_expert import cartpole_env
    from neural_samm.rl.deep.selection import pgd_judge

    net = nn.Linear(4, 2, bias=False)
    with torch.no_grad():  # Q = (+theta, -theta): greedy action flips with the angle's sign
        net.weight.copy_(torch.tensor([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, -1.0, 0.0]]))
    env = cartpole_env(1).append_transform(pgd_judge(0.05)(net))
    td = env.reset()
    clean, shown = td["clean_observation"], td["observation"]
    assert (shown - clean).abs().max() <= 0.05 + 1e-6
    # the reset angle is within +-0.05, so the radius-0.05 ball holds the other sign
    assert net(shown).argmax(-1) != net(clean).argmax(-1)


def test_selection_under_attack_leaves_training_unchanged_and_scores_lower(monkeypatch):
    from neural_samm.jobs.deep_expert import cartpole_env
    from neural_samm.rl.deep import selection as sel_mod
    from neural_samm.rl.deep import train_dqn

    attacks = []
    real = sel_mod.Selection.evaluate

    def spy(self, *args, attack=None, **kwargs):
        attacks.append(attack)
        return real(self, *args, attack=attack, **kwargs)

    monkeypatch.setattr(sel_mod.Selection, "evaluate", spy)
    small = dict(frames=2048, init_random_frames=512, updates_per_batch=8, select_every=512,
                 select_episodes=2, hidden=(32, 32), checkpoint_every=None, robust="sa_pgd",
                 robust_eps=0.1)
    clean = train_dqn(lambda: cartpole_env(1), DQNConfig.cartpole(**small), progress=False)
    assert attacks == [None] * 4
    attacked = train_dqn(lambda: cartpole_env(1),
                         DQNConfig.cartpole(**small, robust_select_under_attack=True),
                         progress=False)
    # every judgement also faced SA-DQN's attack at the regulariser's radius
    assert len(attacks) == 8 and all(a is not None for a in attacks[4:])
    pgd = attacks[4](attacked.q_network).attack
    assert (pgd.eps, pgd.steps, pgd.targeted) == (0.1, 10, True)
    # the judge runs in a fork of the RNG: the same training, scored lower or equal
    assert torch.equal(clean.losses, attacked.losses)
    assert torch.equal(clean.eval_frames, attacked.eval_frames)
    assert (attacked.eval_returns <= clean.eval_returns).all()
    best = int(max(range(len(attacked.eval_returns)),
                   key=lambda i: (float(attacked.eval_returns[i]), i)))
    assert attacked.selected_frames == int(attacked.eval_frames[best])
