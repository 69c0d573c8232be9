"""The train-expert job: a DQN expert's model directory, read back and checked, and the
shipped reference models in models/."""

from pathlib import Path

import pytest
import torch
import yaml

from neural_samm.cli import main
from neural_samm.config import ConfigError, config_to_dict, load_config, parse_config
from neural_samm.data import empirical_feature_expectations
from neural_samm.jobs import build_problem
from neural_samm.jobs.deep_expert import load_deep_expert, train_deep_expert
from neural_samm.jobs.pipeline import expert_from_model

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = sorted(p.parent for p in (ROOT / "models").glob("*/card.yaml"))
CARD_KEYS = {"name", "description", "command", "seed", "q_network", "dqn", "metrics",
             "versions", "files", "config"}


def _grid_cfg(**dqn):
    return parse_config({"name": "tiny", "env": {"terminal_goal": True, "reward_on": "true_state"},
                         "true_weights": [1, 0, 0, -1, 0], "adversary": {"kind": "critic"},
                         "dqn": {"frames": 1024, "num_envs": 16, "max_steps": 20,
                                 "eval_episodes": 32, "demo_episodes": 32,
                                 "demo_max_steps": 20, "demo_epsilon": 0.0, **dqn}})


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("expert") / "tiny"
    cfg = _grid_cfg()
    return cfg, train_deep_expert(cfg, out, progress=False, command="test"), out


def _greedy_fraction(loaded, problem=None, obs_mode=None) -> tuple[float, int]:
    """Fraction of recorded actions that are the Q-network's greedy action on what was
    shown, and the number of steps."""
    d = loaded.demos
    shown = d.observed[d.valid]
    obs = shown if problem is None else problem.grid.observe(shown, obs_mode)
    with torch.no_grad():
        greedy = loaded.q_network(obs).argmax(-1)
    return float((greedy == d.action[d.valid]).double().mean()), int(d.valid.sum())


def test_model_directory_round_trip(tiny):
    cfg, expert, out = tiny
    for name in ("card.yaml", "config.yaml", "metrics.json", "q_network.pt", "demos.pt",
                 "policy.pt", "adversary_kernel.pt"):
        assert (out / name).exists(), name
    loaded = load_deep_expert(out)
    assert CARD_KEYS <= set(loaded.card) and loaded.card["command"] == "test"
    assert load_config(out / "config.yaml") == cfg
    obs = torch.rand(7, 2) * 4
    with torch.no_grad():
        assert torch.equal(loaded.q_network(obs), expert.q_network(obs))
    problem = build_problem(cfg)
    assert _greedy_fraction(loaded, problem, "coords")[0] == 1.0  # demo_epsilon 0
    # policy.pt is the greedy observation policy of the Q-network on every state
    coords = problem.grid.observe(torch.arange(25), "coords")
    with torch.no_grad():
        assert torch.equal(loaded.policy.argmax(1), loaded.q_network(coords).argmax(1))


def test_the_critic_kernel_is_argmin_over_the_perturbation_set(tiny):
    """adversary_kernel.pt vs a brute force over B(s) of max_a Q(obs(s_hat), a), and the
    recorded shown states follow it."""
    cfg, _, out = tiny
    loaded = load_deep_expert(out)
    problem = build_problem(cfg)
    samdp = problem.samdp
    with torch.no_grad():
        v = loaded.q_network(problem.grid.observe(torch.arange(25), "coords")).max(1).values
    dense = loaded.kernel.dense()
    for s in range(25):
        members = [int(x) for x, m in zip(samdp.perturb_set[s], samdp.perturb_mask[s],
                                          strict=True) if m]
        best = min(members, key=lambda o: (float(v[o]), o != s))
        assert dense[s, best] == 1.0, s
    d = loaded.demos
    assert torch.all(dense[d.state[d.valid], d.observed[d.valid]] == 1.0)


def test_irl_starts_from_a_model_directory(tiny, tmp_path):
    cfg, _, out = tiny
    problem = build_problem(cfg)
    expert, mu_E = expert_from_model(cfg, problem, out)
    loaded = load_deep_expert(out)
    assert torch.allclose(mu_E, empirical_feature_expectations(loaded.demos,
                                                               problem.features)[1])
    assert expert.adversary == "critic"
    rc = main(["irl", "--out", str(tmp_path / "irl"), "--quiet", f"demos.source={out}",
               "env.terminal_goal=true", "env.reward_on=true_state", "adversary.kind=critic",
               "true_weights=[1,0,0,-1,0]", "irl.iterations=3"])
    assert rc == 0 and (tmp_path / "irl" / "metrics.json").exists()


@pytest.mark.parametrize("change, match", [
    ({"env": {"gamma": 0.5}}, r"env\.gamma is 0\.9 there, 0\.5 here"),
    ({"env": {"perturb_goal": True}}, r"env\.perturb_goal is False there"),
    ({"env": {"initial": [[0, 0, 1.0]]}}, r"env\.initial"),
    ({"true_weights": [1, 0, 0, -0.5, 0]}, "trained on another reward: true_weights"),
    ({"adversary": {"kind": "uniform"}}, "trained against the 'critic' adversary"),
])
def test_a_model_directory_must_match_the_world(tiny, change, match):
    """demos.source refuses a config whose world, reward or adversary differ from the
    model's (a different gamma would discount mu~_E and the learner differently)."""
    cfg, _, out = tiny
    raw = config_to_dict(cfg)
    for key, value in change.items():  # an adversary's keys are its kind's: replace it whole
        raw[key] = {**raw[key], **value} if isinstance(value, dict) and key != "adversary" \
            else value
    other = parse_config(raw)
    with pytest.raises(ConfigError, match=match):  # a refused config (exit 2), not a failure
        expert_from_model(other, build_problem(other), out)


def test_irl_from_a_model_of_another_world_is_refused_in_one_line(tmp_path, capsys):
    config = str(Path(__file__).resolve().parents[1] / "configs" / "irl_grid_critic_dqn.yaml")
    assert main(["irl", "--config", config, "--out", str(tmp_path / "r"), "--quiet",
                 "env.slip=0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "was trained on another world: env.slip is 0.0 there, 0.1 here" \
        in err[0], err
    assert not any(tmp_path.iterdir())


def test_other_jobs_refuse_a_model_directory(tmp_path, capsys):
    for job in ("reproduce", "ablate", "experts", "train-expert"):
        rc = main([job, "--out", str(tmp_path / job), "--quiet", "demos.source=models/x"])
        assert rc == 2, job
        assert f"the {job} job trains its own experts" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_unused_dqn_keys_are_refused(tmp_path):
    cart = parse_config({"env": {"kind": "cartpole"}, "adversary": {"kind": "critic"},
                         "dqn": {"num_envs": 8}})
    with pytest.raises(ConfigError, match=r"dqn\.num_envs: not used by a cartpole expert"):
        train_deep_expert(cart, tmp_path / "c", progress=False)
    with pytest.raises(ConfigError, match=r"dqn\.eps: not used by a grid expert"), \
            pytest.warns(FutureWarning, match=r"dqn\.eps is moved to adversary\.eps"):
        train_deep_expert(_grid_cfg(eps=0.3), tmp_path / "g", progress=False)


def test_the_network_and_buffer_are_sized_on_the_env_observations(tmp_path):
    # [7000, 7000] passes the schema's bound on the hidden layers alone (49M parameters);
    # behind the image torso of a 5x5 grid (800 inputs) it is 54.6M
    with pytest.raises(ConfigError, match=r"dqn\.hidden: \[7000, 7000\] on \[3, 5, 5\] "
                                          r"observations makes a Q-network of 54,6\d\d,\d+ "
                                          r"parameters; at most 50,000,000"):
        train_deep_expert(_grid_cfg(obs="image", hidden=[7000, 7000]), tmp_path / "h",
                          progress=False)
    big = parse_config({"env": {"rows": 20, "cols": 20, "terminal_goal": True,
                                "reward_on": "true_state", "goal": [19, 19]},
                        "adversary": {"kind": "critic"},
                        "dqn": {"obs": "image", "buffer_size": 10**7}})
    with pytest.raises(ConfigError, match=r"dqn\.buffer_size: 10,000,000 transitions of "
                                          r"\[3, 20, 20\] observations take ~90\.\d GiB; at "
                                          r"most 8 GiB"):
        train_deep_expert(big, tmp_path / "b", progress=False)
    assert not any(tmp_path.iterdir())


def test_bad_adversary_for_a_deep_expert(tmp_path):
    bad = parse_config({"env": {"kind": "cartpole"}, "adversary": {"kind": "rs"}})
    with pytest.raises(ConfigError, match="'rs' cannot attack a deep expert on cartpole"):
        train_deep_expert(bad, tmp_path / "x", progress=False)
    with pytest.raises(ConfigError, match=r"dqn\.num_envs: 7 must divide"):
        train_deep_expert(_grid_cfg(num_envs=7), tmp_path / "y", progress=False)
    with pytest.raises(ConfigError, match=r"env\.reward_on: a deep grid expert"):
        train_deep_expert(parse_config({"adversary": {"kind": "critic"}}), tmp_path / "z",
                          progress=False)
    assert not any((tmp_path / d).exists() for d in "xyz")


@pytest.mark.parametrize("model", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_model(model):
    """Each models/<name>/ loads, its card is complete and matches its config, and its
    recorded demonstrations follow its Q-network on what was shown: greedy actions at the
    epsilon-greedy rate (binomial 4 sigma)."""
    card = yaml.safe_load((model / "card.yaml").read_text())
    assert CARD_KEYS <= set(card)
    assert card["command"].startswith("neural-samm train-expert")
    for name in card["files"]:
        assert (model / name).exists(), name
    cfg = load_config(model / "config.yaml")
    assert cfg.seed == card["seed"] and card["config"]["name"] == cfg.name
    assert {"torch", "torchrl", "tensordict", "gymnasium", "neural_samm"} <= set(card["versions"])
    loaded = load_deep_expert(model)
    problem = None if cfg.env.kind == "cartpole" else build_problem(cfg)
    frac, n = _greedy_fraction(loaded, problem, cfg.dqn.obs)
    actions = card["q_network"]["num_actions"]
    expected = 1 - cfg.dqn.demo_epsilon * (actions - 1) / actions  # epsilon-greedy
    assert abs(frac - expected) <= 4 * (expected * (1 - expected) / n) ** 0.5 + 1e-9
    ev = card["metrics"]["evaluation"]
    assert set(ev) >= {"none", "critic"}


def test_resume_of_an_interrupted_job_ends_like_an_uninterrupted_one(tmp_path, monkeypatch):
    """train-expert --resume: a run stopped at its first checkpoint and resumed writes the
    same Q-network as a run that was never stopped."""
    from neural_samm.rl import deep as dqn_module

    cfg = _grid_cfg(frames=1024, checkpoint_every=512)
    full = train_deep_expert(cfg, tmp_path / "full", progress=False)
    real = dqn_module.train_dqn

    def interrupted(*args, **kwargs):
        return real(*args, **kwargs, stop_after_frames=512)

    monkeypatch.setattr(dqn_module, "train_dqn", interrupted)
    train_deep_expert(cfg, tmp_path / "cut", progress=False)
    monkeypatch.setattr(dqn_module, "train_dqn", real)
    assert (tmp_path / "cut" / "checkpoints" / dqn_module.CHECKPOINT_NAME).exists()
    rc = main(["train-expert", "--out", str(tmp_path / "cut"), "--quiet", "--resume",
               "--config", str(tmp_path / "full" / "config.yaml")])
    assert rc == 0
    a = torch.load(tmp_path / "full" / "q_network.pt", weights_only=True)
    b = torch.load(tmp_path / "cut" / "q_network.pt", weights_only=True)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert torch.equal(full.demos.action, load_deep_expert(tmp_path / "cut").demos.action)


def test_the_critic_hurts_the_shipped_grid_expert_more_than_uniform_noise():
    """The critic (argmin over B(s) of the expert's own max_a Q) lowers the shipped DQN
    expert's success more than uniform noise over the same sets (512 fresh epsilon-greedy
    episodes each, a different seed from the card's evaluation)."""
    from tensordict.nn import TensorDictSequential
    from torchrl.envs import ExplorationType, set_exploration_type
    from torchrl.modules import EGreedyModule, QValueActor

    from neural_samm.adversaries import make_adversary
    from neural_samm.data import record_demonstrations
    from neural_samm.samdp import GridEnv

    model = ROOT / "models" / "grid_critic_dqn"
    cfg = load_config(model / "config.yaml")
    loaded = load_deep_expert(model)
    problem = build_problem(cfg)
    success = {}
    for kind in ("uniform", "critic"):
        env = GridEnv(problem.grid, batch_size=(512,), obs_mode="coords",
                      reward=problem.true_reward.float(), max_steps=cfg.dqn.max_steps, seed=11)
        env = env.append_transform(make_adversary(kind).observation_attack(
            grid=problem.grid, obs_mode="coords", q_network=loaded.q_network, seed=11))
        spec = env.action_spec_unbatched
        policy = TensorDictSequential(
            QValueActor(loaded.q_network, in_keys=["observation"], spec=spec),
            EGreedyModule(spec, eps_init=cfg.dqn.demo_epsilon, eps_end=cfg.dqn.demo_epsilon,
                          annealing_num_steps=1))
        torch.manual_seed(11)
        with set_exploration_type(ExplorationType.RANDOM):
            demos = record_demonstrations(env, policy, max_steps=cfg.dqn.max_steps,
                                          gamma=problem.samdp.gamma)
        success[kind] = float(demos.done.any(1).double().mean())
    assert success["critic"] < success["uniform"] - 0.1, success


def test_a_deep_grid_expert_against_the_goal_distance_adversary(tmp_path):
    """Any kind with a grid face can attack a DQN learner: against rs the recorded shown
    states are the tabular goal-distance kernel's choice at every recorded true state, and
    the model's adversary kernel is that kernel."""
    from neural_samm.adversaries import GoalDistanceAdversary

    cfg = _grid_cfg().replace(adversary=_grid_cfg().adversary.replace(kind="rs"))
    expert = train_deep_expert(cfg, tmp_path / "rs", progress=False, command="test")
    problem = build_problem(cfg)
    table = GoalDistanceAdversary.from_grid(problem.grid).attack(problem.samdp).shown_state()
    d = expert.demos
    assert torch.equal(d.observed[d.valid], table[d.state[d.valid]])
    loaded = load_deep_expert(tmp_path / "rs")
    assert torch.equal(loaded.kernel.shown_state(), table)
    assert set(expert.metrics["evaluation"]) == {"none", "uniform", "rs", "critic"}


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_sigkill_at_random_points_then_resume_gives_the_same_model(tmp_path, seed):
    """A ``train-expert`` subprocess SIGKILLed at (seeded) random moments, five times, each
    time continued with ``--resume`` (or started again where no checkpoint was written yet),
    ends with a Q-network and demonstrations bitwise equal to an uninterrupted run. Each
    kill lands a random 0-0.5 s after the run writes a checkpoint (after a random 0-3 s
    from its start for the first), so it falls inside training, not after it."""
    import os
    import random
    import subprocess
    import sys
    import time

    from neural_samm.config import dump_config
    from neural_samm.rl.deep.checkpoint import CHECKPOINT_NAME

    cfg = _grid_cfg(frames=8192, checkpoint_every=256)
    config = tmp_path / "config.yaml"
    dump_config(cfg, config)
    full = tmp_path / "full"
    train_deep_expert(cfg, full, progress=False)
    out = tmp_path / "killed"
    checkpoint = out / "checkpoints" / CHECKPOINT_NAME
    command = [sys.executable, "-m", "neural_samm.cli", "train-expert", "--config",
               str(config), "--out", str(out), "--quiet"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    rng = random.Random(seed)

    def stamp():
        return checkpoint.stat().st_mtime_ns if checkpoint.is_file() else None

    kills = 0
    for attempt in range(12):
        extra = (["--resume"] if checkpoint.is_file()
                 else ["--overwrite"] if out.exists() else [])
        proc = subprocess.Popen(command + extra, env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        if kills < 5:
            before, started = stamp(), time.monotonic()
            delay = rng.uniform(0.0, 3.0) if attempt == 0 else None
            while proc.poll() is None:
                if delay is None and stamp() != before:
                    delay, started = rng.uniform(0.0, 0.5), time.monotonic()
                if delay is not None and time.monotonic() - started >= delay:
                    break
                time.sleep(0.02)
            if proc.poll() is None:
                proc.kill()
                proc.wait()
                kills += 1
                continue
        proc.wait(timeout=600)
        err = proc.stderr.read()
        assert proc.returncode == 0, (attempt, extra, err)
        break
    else:
        pytest.fail("the run never finished")
    assert kills == 5, f"only {kills} kills landed before the run finished"
    a = torch.load(full / "q_network.pt", weights_only=True)
    b = torch.load(out / "q_network.pt", weights_only=True)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert torch.equal(load_deep_expert(full).demos.action, load_deep_expert(out).demos.action)
