"""Misuse that used to give a silent wrong result (issue 13): each is refused with a message
naming what is wrong, or accepted where the input is meaningful (float32 tables)."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
import torch

from neural_samm.config import ConfigError, parse_config
from neural_samm.features import PaperGridFeatures, feature_table
from neural_samm.irl import samm_irl
from neural_samm.samdp import (
    PerturbationKernel,
    TabularSAMDP,
    feature_expectations,
    paper_grid,
    policy_evaluation,
)

NAN = float("nan")


def _dense(dtype=np.float64, seed=0):
    rng = np.random.default_rng(seed)
    P = rng.random((4, 2, 4)).astype(dtype)
    P /= P.sum(-1, keepdims=True)
    return P, np.full(4, 0.25, dtype)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_float32_tables_are_accepted_and_renormalised(seed):
    P32, init32 = _dense(np.float32, seed)
    model = TabularSAMDP.from_dense(P32, init32, 0.9)
    assert float((model.prob.sum(-1) - 1).abs().max()) < 1e-15
    # the same model as the float64 table it approximates, to float32 precision
    exact = TabularSAMDP.from_dense(P32.astype(np.float64) / P32.astype(np.float64).sum(
        -1, keepdims=True), init32.astype(np.float64), 0.9)
    pol = torch.full((4, 2), 0.5, dtype=torch.float64)
    r = torch.arange(4, dtype=torch.float64)
    assert torch.allclose(policy_evaluation(model, pol, r).v, policy_evaluation(exact, pol, r).v,
                          atol=1e-9)


def test_non_integer_perturbation_sets_are_refused_not_truncated():
    P, init = _dense()
    with pytest.raises(ValueError, match=r"perturb_sets\[0\] holds 0.7; states are integer"):
        TabularSAMDP.from_dense(P, init, 0.9, [[0.7], [1.2], [2.9], [3]])
    ok = TabularSAMDP.from_dense(P, init, 0.9, [[np.int64(0)], [torch.tensor(1)], [2], [3]])
    assert ok.perturb_set[:, 0].tolist() == [0, 1, 2, 3]


def test_nan_is_refused_at_every_entry_point():
    P, init = _dense()
    with pytest.raises(ValueError, match="initial has non-finite"):
        TabularSAMDP.from_dense(P, np.array([NAN, 0.5, 0.25, 0.25]), 0.9)
    with pytest.raises(ValueError, match="weight has non-finite"):
        PerturbationKernel(torch.zeros(4, 1, dtype=torch.long),
                           torch.full((4, 1), NAN, dtype=torch.float64))
    model = TabularSAMDP.from_dense(P, init, 0.9)
    pol = torch.full((4, 2), 0.5, dtype=torch.float64)
    bad_pol = pol.clone()
    bad_pol[0, 0] = NAN
    with pytest.raises(ValueError, match="policy has non-finite"):
        policy_evaluation(model, bad_pol, torch.zeros(4))
    phi = torch.ones(4, 2, dtype=torch.float64)
    phi[1, 1] = NAN
    with pytest.raises(ValueError, match="features have non-finite"):
        feature_expectations(model, pol, phi)


@pytest.mark.parametrize("scale", [1e300, -50.0, 11.0])
def test_an_expert_mu_no_policy_can_reach_is_refused(scale):
    grid = paper_grid()
    model = grid.build()
    phi = feature_table(PaperGridFeatures(grid), grid)
    pol = torch.full((model.num_states, model.num_actions), 1 / model.num_actions,
                     dtype=torch.float64)
    mu = feature_expectations(model, pol, phi).believed
    # the five features lie in [0, 1]: with gamma 0.9 every expectation lies in [0, 10]
    bad = mu.clone()
    bad[0] = scale
    with pytest.raises(ValueError, match=r"expert_mu\[0\] = .* is outside what any policy"):
        samm_irl(model, phi, bad, iterations=2)


@pytest.mark.parametrize("override, key", [
    ("irl.iterations=1000000000000000000000000", "irl.iterations"),
    ("env.rows=1000000000", "env.rows"),
    ("demos.episodes=1000000000", "demos.episodes"),
    ("seed=99999999999999999999", "seed"),
])
def test_sizes_beyond_the_documented_limits_are_refused(override, key):
    with pytest.raises(ConfigError, match=rf"{key}: \d+ is out of range; must be an integer "
                                          r"in \[\d+, \d+\]"):
        parse_config({}, [override] if "demos" not in key else [override, "demos.max_steps=5"])


@pytest.mark.parametrize("overrides, message", [
    (["env.rows=2000", "env.cols=2000", "env.goal=[1999, 1999]", "env.perturb_radius=1999"],
     "env.perturb_radius: 1999 gives B(s) up to 7997 states on 4,000,000 states"),
    (["env.rows=300", "env.cols=300", "env.goal=[299, 299]", "features.kind=one_hot",
      "features.true_kind=paper_grid"],
     "features.kind: one_hot features of the 90,000 states hold 8,100,000,000 numbers"),
    (["features.kind=paper_grid[-nosuch]"],  # was a ValueError (exit 1) without the key
     "features.kind: feature spec 'paper_grid[-nosuch]': unknown feature 'nosuch'"),
])
def test_tables_beyond_the_limit_are_refused_before_they_are_built(overrides, message):
    """Keys each inside its own limits whose tables together are not (they allocated 8 GB
    to 260 TB before a word): refused when the problem is built, before any table."""
    from neural_samm.jobs import build_problem

    with pytest.raises(ConfigError, match=re.escape(message)):
        build_problem(parse_config({}, overrides))


def test_true_weights_that_overflow_the_reward_are_refused_naming_the_key():
    """Each weight is a finite float, but phi w overflows: it was "reward has non-finite
    entries" from an operator, exit 1, without the key."""
    from neural_samm.jobs import build_problem

    with pytest.raises(ConfigError, match=r"true_weights: \[1e\+308, 1e\+308, 0\.0, 0\.0, 0\.0\] "
                                          "give a true reward that is not finite"):
        build_problem(parse_config({}, ["true_weights=[1e308, 1e308, 0, 0, 0]"]))


def test_a_model_whose_demonstrations_leave_the_world_is_refused(tmp_path):
    import dataclasses
    import shutil

    import yaml

    from neural_samm.config import load_config
    from neural_samm.data import load_demonstrations
    from neural_samm.data.files import save_demonstrations
    from neural_samm.jobs import build_problem
    from neural_samm.jobs.pipeline import expert_from_model

    model = tmp_path / "m"
    shutil.copytree("models/grid_critic_dqn", model)
    cfg = load_config("configs/irl_grid_critic_dqn.yaml")
    problem = build_problem(cfg)
    expert_from_model(cfg, problem, model)  # the shipped model is accepted
    demos = load_demonstrations(model / "demos.pt")
    far = demos.observed.clone()
    far[0, 0] = problem.grid.state(4, 4) if int(demos.state[0, 0]) == 0 else 0
    save_demonstrations(dataclasses.replace(demos, observed=far), model / "demos.pt")
    with pytest.raises(ValueError, match=r"outside its perturbation set B\(s\)"):
        expert_from_model(cfg, problem, model)
    shutil.copy("models/grid_critic_dqn/demos.pt", model / "demos.pt")
    card = yaml.safe_load((model / "card.yaml").read_text())
    card["metrics"]["adversary"] = "uniform"  # an edited card no longer reports the run
    (model / "card.yaml").write_text(yaml.safe_dump(card, sort_keys=False))
    with pytest.raises(ValueError, match=r"metrics\.adversary 'uniform' differs"):
        expert_from_model(cfg, problem, model)


# --- train-expert resume and checkpoints
# A resume that would continue a checkpoint under another world, adversary or
# hyper-parameter, to fewer frames, or from a broken checkpoint is refused in one line naming
# the key or the file (exit 2), and the model directory is left exactly as it was.

def _resume_cfg():
    return parse_config({"name": "resumed", "env": {"terminal_goal": True,
                                                    "reward_on": "true_state"},
                         "true_weights": [1, 0, 0, -1, 0], "adversary": {"kind": "critic"},
                         "dqn": {"frames": 1536, "checkpoint_every": 512, "max_steps": 20,
                                 "eval_episodes": 8, "demo_episodes": 8,
                                 "demo_max_steps": 20}})


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """A train-expert run of 1536 frames stopped after its 1024-frame checkpoint, with only
    what an interrupted run keeps (config.yaml, checkpoints/, tb/)."""
    from neural_samm.jobs.deep_expert import train_deep_expert
    from neural_samm.rl import deep as dqn_module

    out = tmp_path_factory.mktemp("interrupted") / "m"
    real = dqn_module.train_dqn
    dqn_module.train_dqn = lambda *a, **k: real(*a, **k, stop_after_frames=1024)
    try:
        train_deep_expert(_resume_cfg(), out, progress=False)
    finally:
        dqn_module.train_dqn = real
    for p in out.iterdir():
        if p.is_file() and p.name != "config.yaml":
            p.unlink()
    return out


def _tree(root):
    return {str(p.relative_to(root)): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*")) if p.is_file()}


def _refused_resume(interrupted, tmp_path, capsys, overrides, edit=None):
    import shutil

    from neural_samm.cli import main

    m = tmp_path / "m"
    shutil.copytree(interrupted, m)
    if edit is not None:
        edit(m)
    before = _tree(m)
    capsys.readouterr()
    rc = main(["train-expert", "--quiet", "--config", str(interrupted / "config.yaml"),
               "--out", str(m), "--resume", *overrides])
    err = "\n".join(ln for ln in capsys.readouterr().err.strip().splitlines()
                    if not ln.startswith("neural-samm train-expert: "))  # the job's banner
    assert rc == 2 and err.startswith("neural-samm: --resume: ")
    assert _tree(m) == before and sorted(p.name for p in tmp_path.iterdir()) == ["m"]
    return err


@pytest.mark.parametrize(("override", "line"), [
    ("env.slip=0.2", "env.slip: 0.2, but {m} was trained with 0.0 ({m}/config.yaml)"),
    ("true_weights=[0,0,0,-1,1]", "true_weights: [0.0, 0.0, 0.0, -1.0, 1.0], but {m} was "
                                  "trained with [1.0, 0.0, 0.0, -1.0, 0.0]"),
    ("adversary.mode=q", "adversary.mode: 'q', but {m} was trained with 'value'"),
    ("seed=3", "seed: 3, but {m} was trained with 0"),
    ("dqn.obs=image", "dqn.obs: 'image', but {m} was trained with 'coords'"),
    ("dqn.num_envs=8", "dqn.num_envs: 8, but {m} was trained with 16"),
    ("dqn.max_steps=30", "dqn.max_steps: 30, but {m} was trained with 20"),
    ("dqn.lr=0.01", "dqn.lr: 0.01, but {m} was trained with 0.001"),
    ("dqn.preset=cartpole", "dqn.init_random_frames: 1024, but {m} was trained with 512"),
    ("dqn.frames=768", "dqn.frames: 768 is fewer than the 1024 frames "
                       "{m}/checkpoints/dqn_checkpoint.pt holds; resume with dqn.frames >= 1024"),
])
def test_a_resume_that_changes_what_the_checkpoint_was_trained_on_is_refused(
        interrupted, tmp_path, capsys, override, line):
    err = _refused_resume(interrupted, tmp_path, capsys, [override])
    assert line.format(m=tmp_path / "m") in err


def _checkpoint_edit(fn):
    def edit(m):
        path = m / "checkpoints" / "dqn_checkpoint.pt"
        d = torch.load(path, weights_only=True)
        fn(d)
        torch.save(d, path)
    return edit


def _nan_weights(d):
    k = next(iter(d["q_network"]))
    d["q_network"][k] = torch.full_like(d["q_network"][k], NAN)


@pytest.mark.parametrize(("edit", "what"), [
    (_checkpoint_edit(lambda d: d.__setitem__("frames", -256)), "frames is -256"),
    (_checkpoint_edit(lambda d: d.__setitem__("frames", 10**9)), "frames is 1000000000, "
                                                                "beyond the 1536 frames"),
    (_checkpoint_edit(_nan_weights), "q_network.net.0.weight holds NaN or inf"),
    (_checkpoint_edit(lambda d: d["rng_adversary"].append(d["rng_torch"])),
     "holds 2 adversary generator states; this run's adversary has 1"),
    (_checkpoint_edit(lambda d: d.pop("replay_buffer")), "not a checkpoint written by "
                                                         "neural-samm: it has no replay_buffer"),
    (lambda m: (m / "checkpoints" / "dqn_checkpoint.pt").write_bytes(b"\x80\x02garbage"),
     "not a checkpoint written by neural-samm"),
])
def test_a_broken_checkpoint_is_refused_naming_it_and_nothing_is_written(
        interrupted, tmp_path, capsys, edit, what):
    err = _refused_resume(interrupted, tmp_path, capsys, [], edit)
    path = tmp_path / "m" / "checkpoints" / "dqn_checkpoint.pt"
    assert len(err.splitlines()) == 1
    assert err.startswith(f"neural-samm: --resume: {path}: ") and what in err


def test_a_resume_without_the_model_directory_config_is_refused(interrupted, tmp_path, capsys):
    err = _refused_resume(interrupted, tmp_path, capsys, [],
                          lambda m: (m / "config.yaml").unlink())
    assert f"{tmp_path / 'm'}/config.yaml: missing" in err


def test_a_resume_may_change_what_happens_after_training(interrupted, tmp_path):
    import shutil

    import yaml

    from neural_samm.cli import main

    m = tmp_path / "m"
    shutil.copytree(interrupted, m)
    rc = main(["train-expert", "--quiet", "--config", str(interrupted / "config.yaml"),
               "--out", str(m), "--resume", "dqn.frames=1536", "dqn.demo_episodes=4",
               "dqn.eval_episodes=4"])
    assert rc == 0
    card = yaml.safe_load((m / "card.yaml").read_text())
    assert card["metrics"]["frames"] == 1536 and card["metrics"]["demos"]["episodes"] == 4
    assert yaml.safe_load((m / "config.yaml").read_text())["dqn"]["demo_episodes"] == 4


def test_all_zero_features_are_refused_before_the_loop():
    """Features that are zero in every state: every w gives the zero reward (used to stop
    inside the loop with "samm stopped before its first weight step")."""
    from neural_samm.irl import samm_irl

    model = paper_grid().build()
    phi = torch.zeros(model.num_states, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="features are zero in every state"):
        samm_irl(model, phi, torch.zeros(3, dtype=torch.float64))


def test_demonstrations_that_never_reach_the_goal_warn():
    """demos.max_steps=1 from the paper grid's start cells (none is the goal): no recorded
    episode reaches it, and the run says so (it used to run silently)."""
    from neural_samm.config import parse_config
    from neural_samm.jobs.build import build_problem
    from neural_samm.jobs.experts import train_expert
    from neural_samm.jobs.pipeline import expert_feature_expectations

    cfg = parse_config({"demos": {"exact": False, "episodes": 20, "max_steps": 1}})
    problem = build_problem(cfg)
    expert = train_expert(problem, "uniform", seed=0)
    with pytest.warns(UserWarning, match="none of the 20 recorded episodes reaches the goal"):
        expert_feature_expectations(problem, expert, cfg.demos, seed=0)
    long = cfg.demos.replace(max_steps=50)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the expert reaches the goal within 50 steps
        expert_feature_expectations(problem, expert, long, seed=0)
