"""Tests for :mod:`neural_samm.config`: defaults, round trips, overrides and error messages."""

from __future__ import annotations

import pickle
import stat
from pathlib import Path

import pydantic
import pytest
import yaml

from neural_samm.config import (
    ENV_KINDS,
    EXPERT_SOLVERS,
    FEATURE_KINDS,
    IRL_INNER,
    IRL_METHODS,
    IRL_QP,
    IRL_SELECT,
    PAPER_TRUE_WEIGHTS,
    REWARD_ON,
    AdversaryConfig,
    ConfigError,
    DemosConfig,
    EnvConfig,
    ExperimentConfig,
    ExpertConfig,
    FeaturesConfig,
    IRLConfig,
    config_to_dict,
    dump_config,
    feature_dim,
    load_config,
    parse_config,
)
from neural_samm.registry import ADVERSARIES

ROOT = Path(__file__).resolve().parent.parent


def _error(mapping, overrides=(), **kwargs) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        parse_config(mapping, overrides, **kwargs)
    return info.value


def _message(mapping, overrides=()) -> str:
    return str(_error(mapping, overrides))


# --------------------------------------------------------------------------- defaults


def test_defaults_are_the_paper_set_up():
    cfg = parse_config({})
    assert cfg.name == "experiment"
    assert cfg.seed == 0
    env = cfg.env
    assert env.kind == "grid"
    assert (env.rows, env.cols) == (5, 5)
    assert env.goal == (4, 4)
    assert env.danger == ((1, 1), (1, 3), (3, 2))
    assert env.initial == ((0, 0, 0.4), (0, 4, 0.2), (4, 0, 0.2), (2, 0, 0.2))
    assert env.slip == 0.0
    assert env.gamma == 0.9
    assert env.perturb_radius == 1
    assert env.perturb_goal is False
    assert env.terminal_goal is False
    assert env.reward_on == "believed"
    assert cfg.features.kind == "paper_grid"
    assert cfg.true_weights == (0.68, 0.34, 0.34, -0.51, -0.17) == PAPER_TRUE_WEIGHTS
    assert cfg.adversary.kind == "uniform"
    assert cfg.expert.solver == "exact"
    assert cfg.demos == DemosConfig(exact=True)
    assert (cfg.demos.exact, cfg.demos.episodes, cfg.demos.max_steps) == (True, None, None)
    irl = cfg.irl
    assert (irl.method, irl.iterations, irl.inner) == ("samm", 30, "best_response")
    assert (irl.qp, irl.select, irl.tol) == ("projection", "closest", 1e-6)
    assert cfg == ExperimentConfig()
    assert parse_config(None) == cfg


def test_null_sections_mean_defaults():
    assert parse_config({"env": None, "irl": None}) == ExperimentConfig()


def test_choice_constants():
    assert ENV_KINDS == ("grid", "objectworld", "cartpole", "grid_family", "objectworld_family")
    assert FEATURE_KINDS == ("paper_grid", "one_hot", "rbf", "learned")
    assert ADVERSARIES.names() == ("none", "uniform", "rs", "critic", "optimal", "learned")
    assert EXPERT_SOLVERS == ("exact", "sarsa", "modified_sarsa")
    assert IRL_METHODS == ("samm", "max_margin", "mce", "sa_mce")
    assert IRL_INNER == ("best_response", "robust")
    assert IRL_QP == ("max_margin", "projection")
    assert IRL_SELECT == ("last", "closest", "mixture")
    assert REWARD_ON == ("believed", "true_state")


def test_configs_are_frozen_hashable_and_use_tuples():
    cfg = parse_config({"env": {"danger": [[0, 1]]}, "true_weights": [1, 0, 0, 0, 0]})
    with pytest.raises(pydantic.ValidationError, match="frozen"):
        cfg.seed = 1  # type: ignore[misc]
    assert isinstance(cfg.env.danger, tuple) and isinstance(cfg.env.danger[0], tuple)
    assert isinstance(cfg.env.goal, tuple)
    assert isinstance(cfg.true_weights, tuple)
    assert all(isinstance(w, float) for w in cfg.true_weights)
    assert hash(cfg) == hash(parse_config(config_to_dict(cfg)))
    assert pickle.loads(pickle.dumps(cfg)) == cfg  # process pools send configs to workers


def test_python_construction_validates_and_normalises():
    env = EnvConfig(goal=[4, 4], danger=[[1, 1]], initial=[[0, 0, 1]], gamma=0)
    assert env.danger == ((1, 1),)
    assert env.initial == ((0, 0, 1.0),)
    assert isinstance(env.gamma, float)
    with pytest.raises(ConfigError,
                       match=r"env\.rows: 1 is out of range; must be an integer in \[2, 2000\]"):
        EnvConfig(rows=1)
    with pytest.raises(ConfigError, match=r"irl\.iterations"):
        IRLConfig().replace(iterations=0)
    with pytest.raises(ConfigError, match=r"env: expected a mapping, got int 3"):
        ExperimentConfig(env=3)  # type: ignore[arg-type]
    assert ExperimentConfig(env={"rows": 6}).env == EnvConfig(rows=6)  # a mapping is validated
    with pytest.raises(ConfigError, match=r"true_weights"):
        ExperimentConfig(true_weights=(1.0, 2.0))


# --------------------------------------------------------------------------- round trips


def _custom() -> ExperimentConfig:
    return ExperimentConfig(
        name="custom",
        seed=7,
        env=EnvConfig(
            rows=3,
            cols=4,
            goal=(2, 3),
            danger=((0, 1),),
            initial=((0, 0, 0.5), (1, 0, 0.5)),
            slip=0.1,
            gamma=0.95,
            perturb_radius=2,
            perturb_goal=True,
            terminal_goal=True,
            reward_on="true_state",
        ),
        features=FeaturesConfig(kind="one_hot"),
        true_weights=tuple(float(i) / 12 for i in range(12)),
        adversary=AdversaryConfig(kind="critic"),
        expert=ExpertConfig(solver="modified_sarsa"),
        demos=DemosConfig(episodes=500, max_steps=100),
        irl=IRLConfig(method="max_margin", iterations=5, inner="robust", qp="max_margin",
                      select="mixture", tol=1e-3),
    )


@pytest.mark.parametrize("cfg", [ExperimentConfig(), _custom()], ids=["defaults", "custom"])
def test_dict_round_trip(cfg):
    plain = config_to_dict(cfg)
    assert parse_config(plain) == cfg
    # Plain YAML-able types only: safe_dump refuses tuples and other objects.
    assert yaml.safe_load(yaml.safe_dump(plain)) == plain


def test_config_to_dict_shape():
    plain = config_to_dict(ExperimentConfig())
    assert list(plain) == [
        "name", "seed", "device", "env", "layouts", "features", "true_weights", "adversary",
        "expert", "demos", "irl",
        "reproduce", "ablate", "dqn",
    ]
    assert plain["demos"] == {"exact": True}
    assert plain["env"]["danger"] == [[1, 1], [1, 3], [3, 2]]
    assert config_to_dict(_custom())["demos"] == {"exact": False, "episodes": 500, "max_steps": 100}
    with pytest.raises(TypeError):
        config_to_dict({"name": "x"})  # type: ignore[arg-type]


@pytest.mark.parametrize("cfg", [ExperimentConfig(), _custom()], ids=["defaults", "custom"])
def test_dump_load_round_trip(tmp_path, cfg):
    path = tmp_path / "out" / "exp.yaml"
    assert dump_config(cfg, path) == path
    assert load_config(path) == cfg
    assert [p.name for p in path.parent.iterdir()] == ["exp.yaml"]  # no temp file left
    # Overwriting keeps a single file too, and keeps the permissions.
    path.chmod(0o600)
    dump_config(cfg.replace(seed=99), path)
    assert load_config(path).seed == 99
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert [p.name for p in path.parent.iterdir()] == ["exp.yaml"]


def test_load_name_defaults_to_file_stem(tmp_path):
    path = tmp_path / "uniform_adv.yaml"
    path.write_text("adversary:\n  kind: uniform\n")
    assert load_config(path).name == "uniform_adv"
    path.write_text("name: explicit\n")
    assert load_config(path).name == "explicit"
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert load_config(empty) == ExperimentConfig().replace(name="empty")


def test_load_reads_yaml_quirks(tmp_path):
    path = tmp_path / "q.yaml"
    path.write_text("irl:\n  tol: 1e-4\nenv:\n  reward_on: true\n  slip: 0\n")
    with pytest.warns(FutureWarning, match=r"env\.reward_on: 'true' is renamed"):
        cfg = load_config(path)
    assert cfg.irl.tol == 1e-4
    assert cfg.env.reward_on == "true_state"  # the old spelling, renamed
    assert cfg.env.slip == 0.0 and isinstance(cfg.env.slip, float)


def test_load_refuses_duplicate_keys_and_bad_yaml(tmp_path):
    path = tmp_path / "dup.yaml"
    path.write_text("irl:\n  iterations: 3\n  iterations: 4\n")
    with pytest.raises(ConfigError, match=r"(?s)dup\.yaml.*duplicate key 'iterations'"):
        load_config(path)
    path.write_text("env: [1, 2\n")
    with pytest.raises(ConfigError, match=r"dup\.yaml: invalid YAML"):
        load_config(path)
    path.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match=r"expected a mapping"):
        load_config(path)


# --------------------------------------------------------------------------- overrides


def test_overrides_of_several_kinds():
    cfg = parse_config(
        {"irl": {"iterations": 10}},
        [
            "irl.iterations=5",
            "adversary.kind=rs",
            "env.danger=[[1,1]]",
            "seed=3",
            "irl.tol=1e-3",
            "name=override me",
            "demos={episodes: 2, max_steps: 9}",
        ],
    )
    assert cfg.irl.iterations == 5
    assert cfg.adversary.kind == "rs"
    assert cfg.env.danger == ((1, 1),)
    assert cfg.seed == 3
    assert cfg.irl.tol == 1e-3
    assert cfg.name == "override me"
    assert cfg.demos == DemosConfig(exact=False, episodes=2, max_steps=9)


def test_overrides_do_not_mutate_the_mapping():
    raw = {"irl": {"iterations": 10}}
    parse_config(raw, ["irl.iterations=5", "env.rows=6"])
    assert raw == {"irl": {"iterations": 10}}


def test_load_config_with_overrides(tmp_path):
    path = tmp_path / "exp.yaml"
    dump_config(ExperimentConfig(), path)
    cfg = load_config(path, ["adversary.kind=critic", "env.gamma=0.5"])
    assert (cfg.adversary.kind, cfg.env.gamma) == ("critic", 0.5)


def test_overrides_are_validated():
    msg = _message({}, ["irl.inner=robustt"])
    assert "irl.inner: 'robustt' is not one of best_response, robust" in msg
    msg = _message({}, ["irl.iterations=0"])
    assert "irl.iterations: 0 is out of range; must be an integer in [1, 100000]" in msg
    msg = _message({}, ["env.danger=[[4,4]]"])
    assert "env.danger[0]: [4, 4] is the goal cell" in msg


def test_bad_overrides():
    msg = _message({}, ["irl.iterations"])
    assert "override 'irl.iterations'" in msg and "no '='" in msg
    msg = _message({}, ["irl.iterationz=5"])
    assert "override 'irl.iterationz=5': unknown key path 'irl.iterationz'" in msg
    assert "allowed under irl: method, iterations, inner, qp, select, tol" in msg
    msg = _message({}, ["bogus=1"])
    assert "unknown key path 'bogus'" in msg and "seed" in msg
    msg = _message({}, ["env.rows.x=1"])
    assert "unknown key path 'env.rows.x'" in msg
    msg = _message({}, ["env.danger=[[1,1]"])
    assert "override 'env.danger=[[1,1]': value is not valid YAML" in msg
    msg = _message({"env": 3}, ["env.rows=4"])
    assert "override 'env.rows=4': env is int 3, not a mapping" in msg


# --------------------------------------------------------------------------- errors


def test_error_is_value_error_with_source():
    err = _error({"irl": {"inner": "robustt"}}, source="exp.yaml")
    assert isinstance(err, ValueError)
    assert err.source == "exp.yaml"
    assert err.errors == ("irl.inner: 'robustt' is not one of best_response, robust; "
                          "did you mean 'robust'?",)
    assert str(err).startswith("exp.yaml: irl.inner: 'robustt' is not one of best_response, robust")
    again = pickle.loads(pickle.dumps(err))
    assert str(again) == str(err) and again.errors == err.errors


def test_error_names_the_file(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("irl:\n  inner: robustt\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(path) in str(info.value)
    assert "irl.inner: 'robustt' is not one of best_response, robust" in str(info.value)


def test_unknown_key_top_level():
    msg = _message({"seeed": 1})
    assert ("seeed: unknown key; allowed: name, seed, device, env, layouts, features, "
            "true_weights") in msg
    assert "did you mean 'seed'?" in msg


def test_unknown_key_nested():
    msg = _message({"env": {"rowz": 5}})
    assert "env.rowz: unknown key; allowed: kind, rows, cols, goal, danger, initial" in msg
    assert "did you mean 'rows'?" in msg
    msg = _message({"demos": {"exact": True, "episode": 3}})
    assert "demos.episode: unknown key; allowed: exact, episodes, max_steps" in msg


def test_section_not_a_mapping():
    assert "irl: expected a mapping, got list [1, 2]" in _message({"irl": [1, 2]})


@pytest.mark.parametrize(
    ("mapping", "expected"),
    [
        ({"adversary": {"kind": "random"}},
         "adversary.kind: 'random' is not one of none, uniform, rs, critic, optimal"),
        ({"features": {"kind": "onehot"}},
         "features.kind: 'onehot' is not one of paper_grid, one_hot, rbf"),
        ({"expert": {"solver": "q"}},
         "expert.solver: 'q' is not one of exact, sarsa, modified_sarsa"),
        ({"irl": {"method": "maxent"}}, "irl.method: 'maxent' is not one of samm, max_margin"),
        ({"irl": {"qp": "lp"}}, "irl.qp: 'lp' is not one of max_margin, projection"),
        ({"irl": {"select": "best"}}, "irl.select: 'best' is not one of last, closest, mixture"),
        ({"env": {"kind": "gym"}}, "env.kind: 'gym' is not one of grid"),
        ({"env": {"reward_on": "actual"}}, "env.reward_on: 'actual' is not one of believed, true"),
        ({"adversary": {"kind": 3}}, "adversary.kind: 3 is not one of none, uniform"),
    ],
)
def test_bad_choice(mapping, expected):
    assert expected in _message(mapping)


@pytest.mark.parametrize(
    ("mapping", "expected"),
    [
        ({"seed": "3"}, "seed: expected an integer, got str '3'"),
        ({"irl": {"iterations": 2.5}}, "irl.iterations: expected an integer, got float 2.5"),
        ({"env": {"gamma": "0.9"}}, "env.gamma: expected a number, got str '0.9'"),
        ({"env": {"perturb_goal": "yes"}}, "env.perturb_goal: expected a boolean (true or false)"),
        ({"env": {"terminal_goal": 1}}, "env.terminal_goal: expected a boolean (true or false)"),
        ({"env": {"goal": 4}}, "env.goal: expected a cell [row, col], got int 4"),
        ({"env": {"goal": [1, 2, 3]}}, "env.goal: expected a cell [row, col]"),
        ({"env": {"danger": "none"}}, "env.danger: expected a list of cells [[row, col], ...]"),
        ({"env": {"initial": [[0, 0]]}}, "env.initial[0]: expected [row, col, probability]"),
        ({"true_weights": 1.0}, "true_weights: expected a list of numbers, got float 1.0"),
        ({"true_weights": [1, 1, "a", 1, 1]}, "true_weights[2]: expected a number, got str 'a'"),
        ({"name": ""}, "name: expected a non-empty string"),
        ({"demos": {"exact": "no"}}, "demos.exact: expected a boolean (true or false), got str"),
        ({"seed": None}, "seed: expected an integer, got null"),
    ],
)
def test_wrong_type(mapping, expected):
    assert expected in _message(mapping)


@pytest.mark.parametrize(
    ("mapping", "path"),
    [
        ({"seed": True}, "seed"),
        ({"env": {"rows": True}}, "env.rows"),
        ({"env": {"perturb_radius": False}}, "env.perturb_radius"),
        ({"irl": {"iterations": True}}, "irl.iterations"),
        ({"demos": {"episodes": True, "max_steps": 3}}, "demos.episodes"),
        ({"env": {"goal": [True, 4]}}, "env.goal[0]"),
    ],
)
def test_bool_is_not_an_int(mapping, path):
    msg = _message(mapping)
    assert f"{path}: expected an integer, got bool" in msg
    assert "booleans are not integers" in msg


def test_bool_is_not_a_float_but_int_is():
    assert "env.gamma: expected a number, got bool False" in _message({"env": {"gamma": False}})
    assert parse_config({"env": {"gamma": 0}}).env.gamma == 0.0
    assert parse_config({"irl": {"tol": 1}}).irl.tol == 1.0


@pytest.mark.parametrize(
    ("mapping", "expected"),
    [
        ({"env": {"gamma": 1.0}}, "env.gamma: 1.0 is out of range; must be in [0, 1)"),
        ({"env": {"gamma": -0.5}}, "env.gamma: -0.5 is out of range; must be in [0, 1)"),
        ({"env": {"slip": -0.1}}, "env.slip: -0.1 is out of range; must be in [0, 1)"),
        ({"env": {"slip": 1}}, "env.slip: 1.0 is out of range; must be in [0, 1)"),
        ({"env": {"rows": 1}}, "env.rows: 1 is out of range; must be an integer in [2, 2000]"),
        ({"env": {"cols": 0}}, "env.cols: 0 is out of range; must be an integer in [2, 2000]"),
        ({"env": {"perturb_radius": -1}},
         "env.perturb_radius: -1 is out of range; must be an integer >= 0"),
        ({"irl": {"iterations": 0}},
         "irl.iterations: 0 is out of range; must be an integer in [1, 100000]"),
        ({"irl": {"tol": 0.0}}, "irl.tol: 0.0 is out of range; must be > 0"),
        ({"irl": {"tol": float("nan")}}, "irl.tol: nan is out of range; must be > 0"),
        ({"seed": -1}, "seed: -1 is out of range; must be an integer in [0, 9223372036854775807]"),
        ({"true_weights": [1, 1, float("inf"), 1, 1]},
         "true_weights[2]: inf is out of range; must be a finite number"),
        ({"demos": {"episodes": 0, "max_steps": 10}},
         "demos.episodes: 0 is out of range; must be an integer in [1, 10000000]"),
        ({"demos": {"episodes": 10, "max_steps": 0}},
         "demos.max_steps: 0 is out of range; must be an integer in [1, 1000000]"),
    ],
)
def test_out_of_range(mapping, expected):
    assert expected in _message(mapping)


def test_goal_outside_grid():
    msg = _message({"env": {"goal": [5, 2]}})
    assert "env.goal: [5, 2] is outside the 5x5 grid; row must be in 0..4 and col in 0..4" in msg
    msg = _message({"env": {"rows": 3, "cols": 3, "goal": [2, 2], "danger": [[0, 3]],
                            "initial": [[0, 0, 1.0]]}})
    assert "env.danger[0]: [0, 3] is outside the 3x3 grid" in msg
    msg = _message({"env": {"goal": [-1, 0]}})
    assert "env.goal: [-1, 0] is outside the 5x5 grid" in msg


def test_danger_on_goal_and_duplicates():
    msg = _message({"env": {"danger": [[1, 1], [4, 4], [1, 1]]}})
    assert "env.danger[1]: [4, 4] is the goal cell; danger cells must differ from env.goal" in msg
    assert "env.danger[2]: [1, 1] duplicates env.danger[0]; danger cells must be distinct" in msg


def test_initial_distribution():
    msg = _message({"env": {"initial": [[0, 0, 0.5], [0, 1, 0.4]]}})
    assert "env.initial: probabilities sum to 0.9; they must sum to 1 (within 1e-06)" in msg
    msg = _message({"env": {"initial": [[0, 0, 1.0], [0, 1, 0.0]]}})
    assert "env.initial[1][2]: 0.0 is out of range; must be > 0" in msg
    msg = _message({"env": {"initial": [[4, 4, 1.0]]}})
    assert "env.initial[0]: [4, 4] is the goal cell" in msg
    msg = _message({"env": {"initial": [[0, 0, 0.5], [0, 0, 0.5]]}})
    assert "env.initial[1]: [0, 0] duplicates env.initial[0]" in msg
    msg = _message({"env": {"initial": [[9, 0, 1.0]]}})
    assert "env.initial[0]: [9, 0] is outside the 5x5 grid" in msg
    assert "env.initial: must list at least one" in _message({"env": {"initial": []}})
    # Within the tolerance is fine.
    cfg = parse_config({"env": {"initial": [[0, 0, 0.5], [0, 1, 0.5 + 5e-7]]}})
    assert len(cfg.env.initial) == 2


def test_demos_modes():
    assert parse_config({"demos": {"exact": True}}).demos.exact is True
    sampled = parse_config({"demos": {"episodes": 5, "max_steps": 20}}).demos
    assert (sampled.exact, sampled.episodes, sampled.max_steps) == (False, 5, 20)
    explicit = parse_config({"demos": {"exact": False, "episodes": 5, "max_steps": 20}}).demos
    assert explicit == sampled


def test_exact_demos_with_episodes():
    msg = _message({"demos": {"exact": True, "episodes": 10, "max_steps": 5}})
    assert "demos.episodes: not allowed when demos.exact is true" in msg
    assert "demos.max_steps: not allowed when demos.exact is true" in msg
    assert "{episodes: N, max_steps: M}" in msg


def test_sampled_demos_need_both_counts():
    msg = _message({"demos": {"episodes": 10}})
    assert "demos.max_steps: required when demos.exact is false; must be an integer >= 1" in msg
    msg = _message({"demos": {"exact": False}})
    assert "demos.episodes: required when demos.exact is false" in msg
    assert "demos.max_steps: required when demos.exact is false" in msg


def test_true_weights_length():
    msg = _message({"true_weights": [1.0, 2.0, 3.0]})
    assert ("true_weights: has 3 weights but features.kind 'paper_grid' has 5 features; "
            "must have length 5") in msg
    msg = _message({"features": {"kind": "one_hot"}})
    assert "true_weights: has 5 weights but features.kind 'one_hot' has 25 features" in msg
    assert "rows*cols = 5*5" in msg
    cfg = parse_config({"features": {"kind": "one_hot"}, "env": {"rows": 2, "cols": 3,
                        "goal": [1, 2], "danger": [], "initial": [[0, 0, 1]]},
                        "true_weights": [0, 0, 0, 0, 0, 1]})
    assert len(cfg.true_weights) == feature_dim("one_hot", cfg.env) == 6
    assert "true_weights: must not be empty" in _message({"true_weights": []})


def test_feature_dim():
    env = EnvConfig()
    assert feature_dim("paper_grid", env) == 5
    assert feature_dim("paper_grid", None) == 5
    assert feature_dim("one_hot", env) == 25
    assert feature_dim("one_hot", None) is None
    assert feature_dim("unknown", env) is None


# --------------------------------------------------------------------------- many errors


def test_multiple_errors_reported_together():
    err = _error(
        {
            "bogus": 1,
            "seed": True,
            "env": {"rowz": 5, "gamma": 1.0, "goal": [9, 9]},
            "irl": {"inner": "robustt", "iterations": 0, "tol": -1},
            "adversary": {"kind": "random"},
            "true_weights": [1.0],
        },
        ["demos.episodes=3"],
        source="many.yaml",
    )
    msg = str(err)
    assert msg.startswith(f"many.yaml: {len(err.errors)} config errors:")
    expected = [
        "bogus: unknown key",
        "seed: expected an integer, got bool True",
        "env.rowz: unknown key",
        "env.gamma: 1.0 is out of range",
        "env.goal: [9, 9] is outside the 5x5 grid",
        "irl.inner: 'robustt' is not one of best_response, robust",
        "irl.iterations: 0 is out of range",
        "irl.tol: -1.0 is out of range; must be > 0",
        "adversary.kind: 'random' is not one of",
        "demos.max_steps: required when demos.exact is false",
        "true_weights: has 1 weights but features.kind 'paper_grid' has 5 features",
    ]
    for text in expected:
        assert text in msg, text
    assert len(err.errors) == len(expected)
    for line in err.errors:
        assert f"\n  - {line}" in msg


def test_multiple_bad_overrides_reported_with_other_errors():
    err = _error({"env": {"rows": 1}}, ["nope", "irl.x=1"])
    assert len(err.errors) == 3
    assert any(e.startswith("override 'nope'") for e in err.errors)
    assert any(e.startswith("override 'irl.x=1'") for e in err.errors)
    assert any(e.startswith("env.rows: 1 is out of range") for e in err.errors)


def _keys(value):
    """The nested key structure of a plain config mapping."""
    return {k: _keys(v) for k, v in value.items()} if isinstance(value, dict) else None


def test_paper_gridworld_yaml_is_the_default_written_out():
    path = ROOT / "configs" / "paper_gridworld.yaml"
    default = ExperimentConfig().replace(name="paper_gridworld")
    assert load_config(path) == default
    # every key is written out: the defaults' keys, the dqn keys left to the preset included
    full = default.model_dump(mode="json")
    written = config_to_dict(default)
    full["adversary"] = written["adversary"]  # no continuous-observation keys on a grid
    full["demos"] = written["demos"]  # exact: the sampled counts and the source do not apply
    assert _keys(yaml.safe_load(path.read_text())) == _keys(full)


def test_reproduce_section_defaults_and_errors():
    cfg = parse_config({})
    assert cfg.reproduce.adversaries == ("uniform", "rs", "critic", "optimal")
    assert cfg.reproduce.methods == ("samm", "max_margin")
    assert cfg.reproduce.seeds == 3
    assert (cfg.reproduce.sampled_episodes, cfg.reproduce.sampled_max_steps) == (500, 100)
    assert cfg.irl.adversary_mode == "fixed"
    cfg = parse_config({}, ["reproduce.adversaries=[rs, critic]", "reproduce.seeds=1"])
    assert cfg.reproduce.adversaries == ("rs", "critic") and cfg.reproduce.seeds == 1
    with pytest.raises(ConfigError, match=r"reproduce\.adversaries\[1\]: 'rss' is not one of"):
        parse_config({"reproduce": {"adversaries": ["uniform", "rss"]}})
    with pytest.raises(ConfigError, match=r"reproduce\.methods: lists an entry twice"):
        parse_config({"reproduce": {"methods": ["samm", "samm"]}})
    with pytest.raises(ConfigError, match=r"reproduce\.seeds"):
        parse_config({"reproduce": {"seeds": 0}})
    with pytest.raises(ConfigError, match=r"irl\.adversary_mode: 'adaptiv' is not one of fixed"):
        parse_config({"irl": {"adversary_mode": "adaptiv"}})
    # the paper's Algorithm 3 as written runs beside the methods unless turned off
    from neural_samm.config.jobs import REPRODUCE_VARIANTS
    from neural_samm.jobs.reproduce import method_runs

    assert parse_config({}).reproduce.variants == ("as_written",)
    assert REPRODUCE_VARIANTS == {"as_written": {"qp": "max_margin", "select": "last"}}
    runs = method_runs(parse_config({}, ["irl.iterations=7"]))
    assert [(r.key, r.method, r.irl.qp, r.irl.select, r.irl.iterations) for r in runs] == [
        ("samm", "samm", "projection", "closest", 7),
        ("samm_as_written", "samm", "max_margin", "last", 7),
        ("max_margin", "max_margin", "projection", "closest", 7)]
    assert runs[1].label == "samm (Alg. 3 as written)" and runs[0].label == "samm"
    assert [r.key for r in method_runs(parse_config({}, ["reproduce.variants=[]"]))] == [
        "samm", "max_margin"]
    assert [r.key for r in method_runs(parse_config({}, ["reproduce.methods=[max_margin]"]))
            ] == ["max_margin", "samm_as_written"]
    with pytest.raises(ConfigError, match=r"reproduce\.variants\[0\]: 'as_writen' is not one "
                                          r"of as_written; did you mean 'as_written'"):
        parse_config({}, ["reproduce.variants=[as_writen]"])


# --------------------------------------------------------------------------- learned features


def test_learned_features_section():
    cfg = parse_config({"features": {"kind": "learned", "encoder": "cnn", "dim": 4,
                                     "spectral_norm": True, "pretrain": "dynamics",
                                     "joint": True}})
    f = cfg.features
    assert (f.kind, f.encoder, f.observation, f.dim) == ("learned", "cnn", "image", 4)
    assert f.resolved_true_kind(cfg.env) == "paper_grid"
    assert len(cfg.true_weights) == 5  # the truth stays on the paper's five features
    assert parse_config(config_to_dict(cfg)) == cfg
    default = parse_config({"features": {"kind": "learned"}}).features  # chosen on tune layouts
    assert (default.encoder, default.observation, default.dim, default.pretrain,
            default.pretrained_on) == ("coord", "image", 3, "reward_rule", "family")
    sub = parse_config({"features": {"kind": "paper_grid[-danger]"}}).features
    assert sub.resolved_true_kind() == "paper_grid" and sub.base_kind() == "paper_grid"


@pytest.mark.parametrize("features, text", [
    ({"kind": "learned", "encoder": "cnn", "obs": "coords"},
     "features.obs: encoder 'cnn' reads image; got 'coords'"),
    ({"kind": "learned", "pretrain": "contrastive"}, "features.pretrain: 'contrastive' is not"),
    ({"kind": "paper_grid", "dim": 4}, "features.dim: only used with kind learned"),
    ({"kind": "learned[goal]"}, "applies to handcrafted kinds only"),
    ({"kind": "learnt"}, "did you mean 'learned'"),
    ({"kind": "learned", "hidden": []}, "features.hidden: expected a non-empty list"),
    ({"kind": "learned", "joint_lr": 0}, "features.joint_lr"),
])
def test_learned_features_errors(features, text):
    with pytest.raises(ConfigError) as exc:
        parse_config({"features": features})
    assert text in str(exc.value)


def test_true_kind_sets_the_true_weights_length():
    cfg = parse_config({"features": {"kind": "one_hot", "true_kind": "paper_grid"}})
    assert cfg.features.resolved_true_kind() == "paper_grid"
    with pytest.raises(ConfigError, match=r"features.true_kind\) 'rbf' have 9 features"):
        parse_config({"features": {"kind": "learned", "true_kind": "rbf"}})


def test_joint_needs_a_fixed_adversary():
    with pytest.raises(ConfigError, match=r"irl\.adversary_mode fixed only"):
        parse_config({"features": {"kind": "learned", "joint": True},
                      "irl": {"adversary_mode": "adaptive"}})


def _objectworld(**env):
    base = {"kind": "objectworld", "rows": 6, "cols": 6, "goal": [5, 5], "danger": [],
            "initial": [[0, 0, 1.0]], "objects": [[2, 2, 0], [4, 1, 1]]}
    base.update(env)
    return {"env": base}


def test_objectworld_env():
    cfg = parse_config(_objectworld())
    assert cfg.env.objects == ((2, 2, 0), (4, 1, 1))
    assert cfg.features.resolved_true_kind(cfg.env) == "objectworld"
    assert parse_config(config_to_dict(cfg)) == cfg


@pytest.mark.parametrize("raw, text", [
    (_objectworld(objects=[[2, 2, 2]]), "env.objects[0][2]: colour 2 must be < env.n_colours"),
    (_objectworld(objects=[[2, 2, 0], [2, 2, 1]]), "env.objects[1]: [2, 2] duplicates"),
    (_objectworld(objects=[[9, 2, 0]]), "env.objects[0]: [9, 2] is outside the 6x6 grid"),
    (_objectworld(objects=[]), "env.objects: an objectworld needs at least one"),
    (_objectworld(rows=4, goal=[3, 3]), "an objectworld needs both >= 5"),
    ({"env": {"objects": [[0, 1, 0]]}}, "env.objects: only used with env.kind objectworld"),
    ({**_objectworld(), "true_weights": [1, 0, 0, 0, 0]}, "true_weights: not used on an"),
])
def test_objectworld_errors(raw, text):
    with pytest.raises(ConfigError) as exc:
        parse_config(raw)
    assert text in str(exc.value)


def test_ablate_section():
    cfg = parse_config({"ablate": {"feature_sets": [
        "paper_grid[-danger]", {"name": "ae", "kind": "learned", "pretrain": "autoencoder"},
        {"kind": "learned", "encoder": "mlp", "dim": 8, "pretrain": "none",
         "spectral_norm": True}], "adversaries": ["uniform"], "seeds": 1}})
    sets = cfg.ablate.feature_sets
    assert [fs.name for fs in sets] == ["paper_grid[-danger]", "ae", "learned_mlp_coords_sn"]
    assert sets[1].features.pretrain == "autoencoder"
    assert parse_config(config_to_dict(cfg)) == cfg
    default = ExperimentConfig().ablate
    assert len(default.feature_sets) == 12 and default.seeds == 3


@pytest.mark.parametrize("ablate, text", [
    ({"feature_sets": []}, "ablate.feature_sets: must be a non-empty list"),
    ({"feature_sets": ["one_hot", "one_hot"]}, "names must be unique; repeated: one_hot"),
    ({"feature_sets": [{"kind": "learned", "dimm": 3}]},
     "ablate.feature_sets[0].dimm: unknown key"),
    ({"feature_sets": [{"kind": "learned", "pretrain": "x"}]},
     "ablate.feature_sets[0].pretrain: 'x' is not"),
    ({"feature_sets": [3]}, "ablate.feature_sets[0]: expected a feature kind"),
    ({"adversaries": ["uniform", "bogus"]}, "ablate.adversaries[1]: 'bogus' is not"),
    ({"seeds": 0}, "ablate.seeds"),
])
def test_ablate_errors(ablate, text):
    with pytest.raises(ConfigError) as exc:
        parse_config({"ablate": ablate})
    assert text in str(exc.value)


def test_local_encoder_and_presence_pretraining_in_configs():
    cfg = parse_config({"features": {"kind": "learned", "encoder": "local", "dim": 4,
                                     "pretrain": "presence", "pretrain_radius": 2}})
    f = cfg.features
    assert (f.encoder, f.observation, f.pretrain, f.pretrain_radius) == (
        "local", "image", "presence", 2)
    with pytest.raises(ConfigError, match="encoder 'local' has no spectral-norm option"):
        parse_config({"features": {"kind": "learned", "encoder": "local",
                                   "spectral_norm": True}})
    with pytest.raises(ConfigError, match=r"features\.pretrain_radius"):
        parse_config({"features": {"kind": "learned", "pretrain_radius": -1}})


_LEARNED = ["features.kind=learned", "features.encoder=mlp", "features.pretrain=autoencoder"]


@pytest.mark.parametrize("override, text", [
    ("features.pretrain_steps=100001", "features.pretrain_steps: 100001 is out of range; must "
                                       "be an integer in [1, 100000]"),
    ("features.pretrain_episodes=100001", "features.pretrain_episodes: 100001 is out of range"),
    ("features.dim=4097", "features.dim: 4097 is out of range; must be an integer in [1, 4096]"),
    ("features.hidden=[64, 4097]", "features.hidden[1]: 4097 is out of range"),
    ("features.hidden=[" + ", ".join(["8"] * 17) + "]",
     "features.hidden: must have at most 16 entries, got 17"),
    ("features.hidden=[4096, 4096, 4096, 4096]", "features.hidden: [4096, 4096, 4096, 4096] "
                                                 "and features.dim ask for 50,356,227 "
                                                 "parameters; at most 50,000,000"),
    ("features.joint_steps=100001", "features.joint_steps: 100001 is out of range"),
    ("features.pretrain_radius=2001", "features.pretrain_radius: 2001 is out of range"),
])
def test_learned_feature_sizes_have_upper_bounds(override, text):
    with pytest.raises(ConfigError) as exc:
        parse_config({}, [*_LEARNED, override])
    assert text in str(exc.value)
    assert len(exc.value.errors) == 1


def test_learned_feature_sizes_at_their_limits_are_accepted():
    cfg = parse_config({}, [*_LEARNED, "features.pretrain_steps=100000",
                            "features.pretrain_episodes=100000", "features.dim=4096",
                            "features.hidden=[4096, 4096, 2048]", "features.joint_steps=100000",
                            "features.pretrain_radius=2000"])
    assert cfg.features.hidden == (4096, 4096, 2048)


def test_sampled_demonstrations_are_bounded_in_all():
    parse_config({"demos": {"episodes": 100_000, "max_steps": 1000}})
    with pytest.raises(ConfigError, match=r"demos\.episodes: 1,000,000 demonstrations of 1,000 "
                                          r"steps .* are 1,000,000,000 steps; at most "
                                          r"100,000,000 in all"):
        parse_config({"demos": {"episodes": 1_000_000, "max_steps": 1000}})


def test_yaml_nested_beyond_the_limit_is_a_config_error_naming_the_file(tmp_path):
    from neural_samm.config.yaml_io import MAX_NESTING

    path = tmp_path / "deep.yaml"
    path.write_text("name: " + "[" * 50_000 + "]" * 50_000 + "\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=rf"deep\.yaml: invalid YAML: collections nested more "
                                          rf"than {MAX_NESTING} deep \(line 1, column \d+\)"):
        load_config(path)
    path.write_text("name: " + "{a: " * MAX_NESTING + "1" + "}" * MAX_NESTING + "\n",
                    encoding="utf-8")  # MAX_NESTING + 1 levels with the document's mapping
    with pytest.raises(ConfigError, match="nested more than"):
        load_config(path)
    path.write_text("name: " + "[" * (MAX_NESTING - 1) + "]" * (MAX_NESTING - 1) + "\n",
                    encoding="utf-8")  # at the limit: read, then refused as a name
    with pytest.raises(ConfigError, match=r"^\S*deep\.yaml: name: "):
        load_config(path)
    with pytest.raises(ConfigError, match=r"override 'name=\[\[.*: value is not valid YAML "
                                          r"\(collections nested more than"):
        parse_config({}, ["name=" + "[" * 200 + "]" * 200])


def test_select_clean_too_needs_an_adversary_and_a_selection():
    """``dqn.select_clean_too`` compares the return under the training adversary with the
    clean one: refused (one line naming the key) without an adversary or without a
    selection; accepted under the critic."""
    base = {"env": {"kind": "cartpole"}, "dqn": {"preset": "cartpole"}}
    msg = _message({**base, "adversary": {"kind": "none"}}, ["dqn.select_clean_too=true"])
    assert "dqn.select_clean_too" in msg and "adversary.kind is 'none'" in msg
    msg = _message({**base, "adversary": {"kind": "critic"}},
                   ["dqn.select_clean_too=true", "dqn.select_every=0"])
    assert "select_clean_too" in msg and "select_every is 0" in msg
    cfg = parse_config({**base, "adversary": {"kind": "critic"}}, ["dqn.select_clean_too=true"])
    assert cfg.dqn.to_dqn_config(cfg.env).select_clean_too is True
