"""``neural-samm evaluate``: a model directory under every attack, checked against the
tabular model and against itself (an attack of radius 0 changes nothing)."""

from __future__ import annotations

import json
import math
import shutil

import pytest
import torch
import yaml

from neural_samm.cli import main
from neural_samm.config import ConfigError
from neural_samm.jobs.evaluate import check_model_dir, evaluate_model

GRID = "models/grid_critic_dqn"
CARTPOLE = "models/cartpole_critic_dqn"


def _greedy_success_probability(cfg, q_network) -> float:
    """P0-weighted fraction of start cells from which the greedy policy reaches the goal
    (slip 0, no adversary: each start has one path), from the tabular model."""
    from neural_samm.jobs import build_problem

    problem = build_problem(cfg)
    samdp, grid = problem.samdp, problem.grid
    assert cfg.env.slip == 0.0
    obs = grid.observe(torch.arange(samdp.num_states), cfg.dqn.obs)
    with torch.no_grad():
        greedy = q_network(obs).argmax(1)
    goal = grid.state(*cfg.env.goal)
    p = 0.0
    for s in torch.nonzero(samdp.initial).flatten().tolist():
        state, reached = s, False
        for _ in range(25):  # a path that reaches the goal does so in a few steps; else a cycle
            if state == goal:
                reached = True
                break
            state = int(samdp.next_state[state, greedy[state], 0])
        p += float(samdp.initial[s]) * reached
    return p


def test_grid_model_clean_success_matches_the_tabular_paths(tmp_path):
    ev = evaluate_model(GRID, tmp_path / "ev", episodes=128, seed=3)
    table = json.loads((tmp_path / "ev" / "evaluation.json").read_text())
    assert set(table) >= {"none", "uniform", "critic"}
    assert all(list(by) == ["B(s)"] for by in table.values())
    assert (tmp_path / "ev" / "robustness.png").stat().st_size > 1000
    cfg, loaded = check_model_dir(GRID)
    p = _greedy_success_probability(cfg, loaded.q_network)
    got = ev.table["none"]["B(s)"]["success_rate"]
    assert abs(got - p) <= 4 * math.sqrt(max(p * (1 - p), 1e-3) / 128), (got, p)


def test_cartpole_attacks_of_radius_zero_change_nothing(tmp_path):
    ev = evaluate_model(CARTPOLE, tmp_path / "ev", episodes=2, attacks=["none", "pgd"],
                        eps=[0.0, 0.2])
    none, pgd = ev.table["none"], ev.table["pgd"]
    assert none["0"]["mean_return"] == pgd["0"]["mean_return"]
    assert none["0.2"]["mean_return"] == none["0"]["mean_return"]  # same seed, no attack
    assert pgd["0.2"]["mean_return"] != pgd["0"]["mean_return"]  # the attack acts
    assert none["0"]["success_rate"] is None


def test_a_clean_model_is_attacked_at_the_radii_asked(tmp_path):
    """A model trained without an adversary (no eps of its own) is attacked with the attack
    kind's defaults at each radius (it used to be refused: "adversary.eps: unknown key")."""
    ev = evaluate_model("models/cartpole_dqn", tmp_path / "ev", episodes=1,
                        attacks=["none", "pgd"], eps=[0.0, 0.3])
    none, pgd = ev.table["none"], ev.table["pgd"]
    assert none["0"]["mean_return"] == pgd["0"]["mean_return"] == none["0.3"]["mean_return"]
    assert pgd["0.3"]["mean_return"] != pgd["0"]["mean_return"]  # the attack acts


def test_a_model_directory_that_does_not_match_its_card_is_refused(tmp_path):
    bad = tmp_path / "m"
    shutil.copytree(GRID, bad)
    card = yaml.safe_load((bad / "card.yaml").read_text())
    card["config"]["seed"] = 7
    (bad / "card.yaml").write_text(yaml.safe_dump(card, sort_keys=False))
    with pytest.raises(ConfigError, match="its config differs from"):
        check_model_dir(bad)
    card["config"]["seed"] = 0
    card["q_network"]["hidden"] = [32]
    (bad / "card.yaml").write_text(yaml.safe_dump(card, sort_keys=False))
    with pytest.raises(ConfigError, match=r"does not match card\.yaml.s q_network"):
        check_model_dir(bad)
    card["q_network"]["hidden"] = [100_000, 100_000]  # 40 GB of weights: sized, not built
    (bad / "card.yaml").write_text(yaml.safe_dump(card, sort_keys=False))
    with pytest.raises(ConfigError, match=r"10,00\d,\d{3},\d{3} parameters; at most 50,000,000"):
        check_model_dir(bad)
    (bad / "demos.pt").unlink()
    with pytest.raises(ConfigError, match=r"missing demos\.pt"):
        check_model_dir(bad)


@pytest.mark.parametrize("argv, message", [
    (["--model", GRID, "--eps", "0.1"], "--eps: a grid's attacks choose within B(s)"),
    (["--model", GRID, "--attacks", "none,learnedd"], "'learnedd' cannot attack this model"),
    (["--model", "nowhere"], "--model nowhere: not a directory"),
    (["--model", CARTPOLE, "--eps", "0.1,x"], "--eps: comma-separated numbers"),
])
def test_evaluate_refusals_are_one_line(tmp_path, capsys, argv, message):
    assert main(["evaluate", "--out", str(tmp_path / "ev"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "ev").exists()


def test_pgd_steps_strengthen_the_attack_and_grids_refuse_them(tmp_path):
    one = evaluate_model(CARTPOLE, tmp_path / "a", episodes=2, attacks=["pgd"], eps=[0.2])
    ten = evaluate_model(CARTPOLE, tmp_path / "b", episodes=2, attacks=["pgd"], eps=[0.2],
                         pgd_steps=10)
    assert one.table["pgd"]["0.2"]["mean_return"] != ten.table["pgd"]["0.2"]["mean_return"]
    # the objective reaches the attack: on the SA-DQN expert PGD on the clean action's Q
    # leaves 500 at eps 0.05 where PGD towards the worst action does not (docs/results.md)
    sa = "models/cartpole_sa_dqn"
    q = evaluate_model(sa, tmp_path / "e", episodes=2, attacks=["pgd"], eps=[0.05],
                       pgd_steps=10)
    ce = evaluate_model(sa, tmp_path / "d", episodes=2, attacks=["pgd"], eps=[0.05],
                        pgd_steps=10, pgd_objective="target_cross_entropy")
    assert ce.table["pgd"]["0.05"]["mean_return"] < q.table["pgd"]["0.05"]["mean_return"]
    with pytest.raises(ConfigError, match="--pgd-steps: a grid's attacks"):
        evaluate_model(GRID, tmp_path / "c", episodes=2, pgd_steps=10)
    with pytest.raises(ConfigError, match="--pgd-objective: a grid's attacks"):
        evaluate_model(GRID, tmp_path / "c", episodes=2, pgd_objective="clean_action_q")


def test_pgd_flags_reach_pgd_on_a_model_trained_without_it(tmp_path):
    """A clean model (adversary none) evaluated under PGD towards the worst action: the flags
    reach the attack (they were refused: "the model's adversary (none) has no PGD"); plain
    DQN falls under it at eps 0.1 where PGD on the clean action's Q leaves 500
    (docs/results.md: 138 against 500 over 10 episodes)."""
    clean = "models/cartpole_dqn"
    q = evaluate_model(clean, tmp_path / "q", episodes=2, attacks=["pgd"], eps=[0.1],
                       pgd_steps=10)
    ce = evaluate_model(clean, tmp_path / "ce", episodes=2, attacks=["pgd"], eps=[0.1],
                        pgd_steps=10, pgd_objective="target_cross_entropy")
    assert ce.table["pgd"]["0.1"]["mean_return"] < q.table["pgd"]["0.1"]["mean_return"]
    with pytest.raises(ConfigError, match="--pgd-steps: none of the attacks evaluated "
                                          r"\(none\) runs PGD"):
        evaluate_model(clean, tmp_path / "x", episodes=2, attacks=["none"], pgd_steps=10)
    assert not (tmp_path / "x").exists()


def test_at_radius_gives_the_flags_to_the_kind_that_takes_them():
    from neural_samm.config import AdversaryConfig
    from neural_samm.jobs.evaluate import _at_radius

    cfg, _ = check_model_dir("models/cartpole_dqn")
    pgd = {"pgd_steps": 7, "pgd_objective": "target_cross_entropy"}
    critic = AdversaryConfig(kind="critic", eps=0.05, **pgd)
    # a model trained without a radius: the evaluated kind's defaults, the radius, the flags
    assert _at_radius(cfg, "critic", 0.05, pgd).adversary == critic
    assert _at_radius(cfg, "uniform", 0.05, pgd).adversary == AdversaryConfig(
        kind="uniform", eps=0.05)
    # a model trained under the uniform ball (no PGD keys): the flags go to the critic
    ball = cfg.replace(adversary=AdversaryConfig(kind="uniform", eps=0.2))
    assert _at_radius(ball, "critic", 0.05, pgd).adversary == critic
    assert _at_radius(ball, "uniform", 0.05, pgd).adversary == AdversaryConfig(
        kind="uniform", eps=0.05)
    # a model trained under the learned kind (pgd_steps, no objective): its own keys, and
    # the critic gets both flags once
    learned = cfg.replace(adversary=AdversaryConfig(kind="learned", eps=0.2, pgd_steps=3))
    assert _at_radius(learned, "critic", 0.05, pgd).adversary == critic
    assert _at_radius(learned, "learned", 0.05, pgd).adversary == AdversaryConfig(
        kind="learned", eps=0.05, pgd_steps=7)
    # the model's own kind with every flag it takes: as before
    own = cfg.replace(adversary=AdversaryConfig(kind="critic", eps=0.2, pgd_steps=1))
    assert _at_radius(own, "critic", 0.05, pgd).adversary == critic


# every job that reads a model directory checks it the same way -------------------------
ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
IRL_CONFIG = str(ROOT / "configs" / "irl_grid_critic_dqn.yaml")


def _tree(root) -> dict:
    """Every file under ``root`` with its bytes' hash (a directory as ``dir``)."""
    import hashlib

    return {str(p.relative_to(root)): "dir" if p.is_dir() else
            hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*"))}


def _edit_pt(name, fn):
    def edit(m):
        obj = torch.load(m / name, weights_only=True)
        obj = fn(obj)
        torch.save(obj, m / name)
    return edit


def _edit_card(fn):
    def edit(m):
        card = yaml.safe_load((m / "card.yaml").read_text())
        fn(card)
        (m / "card.yaml").write_text(yaml.safe_dump(card, sort_keys=False))
    return edit


def _first_weight_nan(d):
    k = next(iter(d))
    d[k] = torch.full_like(d[k], float("nan"))
    return d


def _demos_fields(fn):
    def change(d):
        fn(d)
        return d
    return _edit_pt("demos.pt", change)


def _nan_reward(d):
    d["reward"] = d["reward"].clone()
    d["reward"][0, 0] = float("nan")


def _three_episodes(d):
    for k in ("state", "observed", "action", "reward", "done", "valid"):
        d[k] = d[k][:3].clone()


def _metrics_frames(m):
    metrics = json.loads((m / "metrics.json").read_text())
    metrics["frames"] = 12345
    (m / "metrics.json").write_text(json.dumps(metrics))


def _config_seed(m):
    path = m / "config.yaml"
    path.write_text(path.read_text().replace("seed: 0", "seed: 5", 1))


MODEL_EDITS = [
    ("kernel_missing", lambda m: (m / "adversary_kernel.pt").unlink(),
     "m: holds policy.pt but no adversary_kernel.pt"),
    ("q_network_nan", _edit_pt("q_network.pt", _first_weight_nan),
     "m/q_network.pt: weight net.0.weight has non-finite entries"),
    ("kernel_10_states", _edit_pt("adversary_kernel.pt",
                                  lambda k: {n: t[:10].clone() for n, t in k.items()}),
     "m/adversary_kernel.pt: the adversary kernel covers 10 states, the world of "
     "config.yaml has 25"),
    ("kernel_outside_bs", _edit_pt("adversary_kernel.pt",
                                   lambda k: {**k, "index": torch.full_like(k["index"], 24)}),
     "m/adversary_kernel.pt: adversary kernel puts mass outside B(0)"),
    ("demos_nan_reward", _demos_fields(_nan_reward),
     "m/demos.pt: field reward has non-finite entries"),
    ("demos_three_episodes", _demos_fields(_three_episodes),
     "m/demos.pt: holds 3 episodes of"),
    ("policy_nan", _edit_pt("policy.pt", lambda p: torch.where(torch.eye(*p.shape).bool(),
                                                               float("nan"), p)),
     "m/policy.pt: policy has non-finite entries (NaN or inf)"),
    ("policy_shape", _edit_pt("policy.pt", lambda p: p[:, :3].contiguous()),
     "m/policy.pt: policy must be [S, A]=[25, 4]"),
    ("policy_rows_sum_2", _edit_pt("policy.pt", lambda p: p * 2),
     "m/policy.pt: policy rows must be probability distributions"),
    ("policy_uniform", _edit_pt("policy.pt", lambda p: torch.full_like(p, 0.25)),
     "m/policy.pt: not the epsilon-greedy policy of q_network.pt"),
    ("card_without_config", _edit_card(lambda c: c.pop("config")),
     "m/card.yaml: has no config section"),
    ("card_config_adversary",
     _edit_card(lambda c: c["config"].__setitem__("adversary", {"kind": "uniform"})),
     "m/card.yaml: its config differs from m/config.yaml at adversary.kind ('uniform' in "
     "the card, 'critic' in config.yaml); the directory was edited or mixed"),
    ("card_obs_shape_huge",
     _edit_card(lambda c: c["q_network"].__setitem__("obs_shape", [100000, 100000])),
     "m/card.yaml: q_network is not a network this package builds"),
    ("config_yaml_seed", _config_seed, "m/card.yaml: its config differs from m/config.yaml at "
                                       "seed (0 in the card, 5 in config.yaml)"),
    ("metrics_json", _metrics_frames, "m/metrics.json: differs from card.yaml's metrics"),
]


@pytest.mark.parametrize("case, edit, message", MODEL_EDITS, ids=[c[0] for c in MODEL_EDITS])
def test_irl_and_evaluate_refuse_a_broken_model_directory_naming_the_file(
        tmp_path, monkeypatch, capsys, case, edit, message):
    """``irl``'s ``demos.source`` runs evaluate's check (it used to accept NaN weights, an
    edited config.yaml or metrics.json, NaN rewards; and to name no file for a bad policy
    or kernel): one line naming the file, exit 2, the model and the directory unchanged."""
    monkeypatch.chdir(tmp_path)
    shutil.copytree(ROOT / GRID, tmp_path / "m")
    edit(tmp_path / "m")
    before = _tree(tmp_path)
    with pytest.raises(ConfigError) as err:
        check_model_dir("m")
    assert message in str(err.value) and "\n" not in str(err.value), str(err.value)
    for argv in (["irl", "--quiet", "--config", IRL_CONFIG, "demos.source=m",
                  "irl.iterations=2", "--out", "out"],
                 ["evaluate", "--quiet", "--model", "m", "--episodes", "1", "--out", "out"]):
        assert main(argv) == 2, argv
        err_lines = capsys.readouterr().err.strip().splitlines()
        assert len(err_lines) == 1 and message in err_lines[0], (argv[0], err_lines)
        assert _tree(tmp_path) == before  # nothing written, the model untouched


def test_the_shipped_models_pass_the_check():
    for name in ("grid_critic_dqn", "cartpole_critic_dqn", "cartpole_dqn", "cartpole_sa_dqn",
                 "cartpole_sa_ibp_dqn"):
        check_model_dir(ROOT / "models" / name)


def test_a_model_without_a_radius_is_evaluated_at_the_default_radii(tmp_path):
    """``models/cartpole_dqn`` (trained clean, no ``adversary.eps``): without ``--eps`` its
    table has every radius of DEFAULT_RADII (it used to be eps 0 alone, where every attack
    returns the clean return); a model trained under attack keeps its own radius."""
    from neural_samm.jobs.evaluate import DEFAULT_RADII

    clean = evaluate_model("models/cartpole_dqn", tmp_path / "a", episodes=1,
                           attacks=["none", "pgd"])
    assert list(clean.table["pgd"]) == [f"{e:g}" for e in DEFAULT_RADII]
    at_zero = clean.table["pgd"]["0"]["mean_return"]
    assert clean.table["none"]["0"]["mean_return"] == at_zero  # radius 0 changes nothing
    own = evaluate_model(CARTPOLE, tmp_path / "b", episodes=1, attacks=["pgd"])
    assert list(own.table["pgd"]) == ["0.05"]  # its adversary.eps
