"""ATLA's alternation on grids (neural_samm.rl.deep.alternation, ``adversary.kind: learned`` in
train-expert): the kernel swap, each round's values against exact solvers, resumption, the
model directory and the evaluation under the optimal and learned adversaries of a fixed
model."""

from __future__ import annotations

import json

import pytest
import torch

from neural_samm.adversaries import solve_optimal_adversary
from neural_samm.adversaries.env_attacks import KernelAttack
from neural_samm.config import parse_config
from neural_samm.jobs import build_problem
from neural_samm.jobs.deep_expert import train_deep_expert
from neural_samm.rl.deep import DQNConfig, train_dqn
from neural_samm.rl.deep.alternation import Alternation, greedy_policy, q_table
from neural_samm.samdp import GridEnv, PerturbationKernel, paper_grid
from neural_samm.samdp.operators import policy_evaluation_dense
from neural_samm.samdp.torch_env import default_reward

GRID = paper_grid()


def _shown(attack: KernelAttack) -> torch.Tensor:
    states = torch.arange(GRID.build().num_states)
    return attack.perturb(GRID.observe(states, "coords"), states).shown_state


def test_replace_kernel_swaps_what_is_shown_and_refuses_a_kernel_outside_b():
    m = GRID.build()
    attack = KernelAttack(PerturbationKernel.identity(m.num_states), GRID, "coords", seed=0)
    assert torch.equal(_shown(attack), torch.arange(m.num_states))
    for seed in range(3):
        g = torch.Generator().manual_seed(seed)
        policy = torch.rand(m.num_states, 4, generator=g, dtype=torch.float64)
        policy /= policy.sum(1, keepdim=True)
        opt = solve_optimal_adversary(m, policy, default_reward(GRID).double())
        attack.replace_kernel(opt.sparse)
        assert torch.equal(_shown(attack), opt.shown)
    outside = torch.zeros(m.num_states, dtype=torch.long)  # every state shown as state 0
    with pytest.raises(ValueError, match="outside B"):
        attack.replace_kernel(PerturbationKernel.deterministic(outside))
    assert torch.equal(_shown(attack), opt.shown)  # a refused kernel changes nothing


def _small_run(checkpoint_dir=None, resume=False, stop_after_frames=None, seed=0):
    reward = default_reward(GRID).float()
    alt = Alternation(GRID, "coords", reward,
                      config=DQNConfig.grid(frames=256, init_random_frames=0, seed=7))
    cfg = DQNConfig.grid(frames=1024, checkpoint_every=256, seed=seed)
    res = train_dqn(lambda: GridEnv(GRID, batch_size=(16,), obs_mode="coords", reward=reward,
                                    max_steps=20, seed=seed), cfg,
                    adversary=alt.factory, on_segment=alt.on_segment, progress=False,
                    checkpoint_dir=checkpoint_dir, resume=resume,
                    stop_after_frames=stop_after_frames)
    return alt, res


@pytest.mark.parametrize("seed", [0, 1])
def test_each_round_learns_against_the_live_policy_and_is_never_better_than_optimal(seed):
    """Rounds at every checkpoint boundary after a clean first segment; each round's values
    recomputed by a direct solve (Eq. 4) and a second optimal-adversary solver (Eq. 6)."""
    alt, res = _small_run(seed=seed)
    m, r = GRID.build(), default_reward(GRID).double()
    assert [rd.frames for rd in alt.rounds] == [256, 512, 768]
    for rd in alt.rounds:
        learned = policy_evaluation_dense(m, rd.policy, r,
                                          PerturbationKernel.deterministic(rd.shown)).value
        clean = policy_evaluation_dense(m, rd.policy, r).value
        vi = solve_optimal_adversary(m, rd.policy, r, solver="value_iteration", tol=1e-12)
        assert abs(rd.learned_value - float(learned)) < 1e-8
        assert abs(rd.clean_value - float(clean)) < 1e-8
        assert abs(rd.optimal_value - vi.value) < 1e-8
        assert rd.optimal_value <= rd.learned_value + 1e-9
    # the env's attack samples the last round's adversary
    assert alt._attacks and all(torch.equal(_shown(a), alt.rounds[-1].shown)
                                for a in alt._attacks)
    last = greedy_policy(q_table(GRID, res.q_network, "coords"))
    assert last.shape == (m.num_states, 4) and torch.equal(last.sum(1), torch.ones(25).double())


def test_a_resumed_alternation_ends_like_an_uninterrupted_one(tmp_path):
    _, full = _small_run()
    _small_run(checkpoint_dir=tmp_path, stop_after_frames=512)
    alt, resumed = _small_run(checkpoint_dir=tmp_path, resume=True)
    assert [rd.frames for rd in alt.rounds] == [512, 768]  # re-learned at the resume
    a, b = full.q_network.state_dict(), resumed.q_network.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def _atla_cfg(**dqn):
    return parse_config({"name": "atla", "env": {"terminal_goal": True,
                                                 "reward_on": "true_state"},
                         "true_weights": [1, 0, 0, -1, 0],
                         "adversary": {"kind": "learned", "frames": 256},
                         "dqn": {"frames": 1024, "checkpoint_every": 512, "num_envs": 16,
                                 "max_steps": 20, "eval_episodes": 32, "demo_episodes": 16,
                                 "demo_max_steps": 20, "demo_epsilon": 0.0, **dqn}})


@pytest.fixture(scope="module")
def atla_model(tmp_path_factory):
    out = tmp_path_factory.mktemp("atla") / "model"
    cfg = _atla_cfg()
    return cfg, train_deep_expert(cfg, out, progress=False, command="test"), out


def test_train_expert_alternates_and_writes_the_last_adversary(atla_model):
    cfg, expert, out = atla_model
    metrics = json.loads((out / "metrics.json").read_text())
    rounds = metrics["alternation"]
    assert [rd["frames"] for rd in rounds] == [512, 1024]  # one boundary, then the last turn
    assert metrics["env_attack"] == "learned" and "learned" in metrics["evaluation"]
    problem = build_problem(cfg)
    policy = greedy_policy(q_table(problem.grid, expert.q_network, "coords"))
    saved = torch.load(out / "adversary_kernel.pt", weights_only=True)
    kernel = PerturbationKernel(saved["index"], saved["weight"])
    value = policy_evaluation_dense(problem.samdp, policy, problem.true_reward, kernel).value
    assert abs(float(value) - rounds[-1]["learned_value"]) < 1e-8
    opt = solve_optimal_adversary(problem.samdp, policy, problem.true_reward).value
    assert abs(opt - rounds[-1]["optimal_value"]) < 1e-8
    # the demonstrations were recorded under that kernel: shown = its shown state
    d = expert.demos
    assert torch.equal(d.observed[d.valid], kernel.shown_state()[d.state[d.valid]])


def test_evaluate_a_grid_model_under_its_exact_and_learned_optimal_adversaries(atla_model,
                                                                                tmp_path):
    from neural_samm.jobs.evaluate import _fixed_kernel, evaluate_model

    cfg, expert, out = atla_model
    problem = build_problem(cfg)
    policy = greedy_policy(q_table(problem.grid, expert.q_network, "coords"))
    exact = solve_optimal_adversary(problem.samdp, policy, problem.true_reward)
    k = _fixed_kernel(cfg, problem, "optimal", expert.q_network)
    assert torch.equal(k.shown_state(), exact.shown)
    assert _fixed_kernel(cfg, problem, "critic", expert.q_network) is None
    ev = evaluate_model(out, tmp_path / "ev", episodes=16, attacks=["none", "optimal", "learned"])
    assert set(ev.table) == {"none", "optimal", "learned"}
    assert all(set(v) == {"B(s)"} for v in ev.table.values())


def test_the_learned_kind_still_cannot_train_a_cartpole_expert(tmp_path):
    from neural_samm.config import ConfigError

    cfg = parse_config({"env": {"kind": "cartpole"}, "adversary": {"kind": "learned"}})
    with pytest.raises(ConfigError, match="'learned' cannot attack a deep expert on cartpole"):
        train_deep_expert(cfg, tmp_path / "x", progress=False)
    assert not (tmp_path / "x").exists()


def test_the_shipped_atla_config_is_the_critic_expert_config_but_for_its_adversary():
    from pathlib import Path

    from neural_samm.config import config_to_dict, load_config

    root = Path(__file__).resolve().parent.parent / "configs"
    atla = config_to_dict(load_config(root / "expert_grid_atla.yaml"))
    critic = config_to_dict(load_config(root / "expert_grid_critic.yaml"))
    assert atla["adversary"]["kind"] == "learned" and critic["adversary"]["kind"] == "critic"
    for d in (atla, critic):
        d.pop("name"), d.pop("adversary")
    assert atla == critic


@pytest.mark.parametrize("every", [None, 1024, 2048])
def test_an_alternation_without_a_boundary_inside_the_run_is_refused(tmp_path, every):
    from neural_samm.config import ConfigError

    with pytest.raises(ConfigError, match=r"dqn\.checkpoint_every: .* re-learns its adversary"):
        train_deep_expert(_atla_cfg(checkpoint_every=every), tmp_path / "x", progress=False)
    assert not (tmp_path / "x").exists()


def test_the_optimal_kind_cannot_train_a_grid_expert_and_the_refusal_names_learned(tmp_path):
    from neural_samm.config import ConfigError

    cfg = _atla_cfg().replace(adversary=_atla_cfg().adversary.replace(kind="optimal"))
    with pytest.raises(ConfigError, match=r"allowed: none, uniform, rs, critic, learned "
                                          r"\(optimal attacks a fixed policy only"):
        train_deep_expert(cfg, tmp_path / "x", progress=False)
    assert not (tmp_path / "x").exists()


def test_evaluate_on_a_grid_includes_the_exact_optimal_adversary_by_default(atla_model,
                                                                            tmp_path):
    from neural_samm.jobs.evaluate import evaluate_model

    _, _, out = atla_model
    ev = evaluate_model(out, tmp_path / "ev", episodes=8)
    assert list(ev.table) == ["none", "uniform", "rs", "critic", "optimal"]
