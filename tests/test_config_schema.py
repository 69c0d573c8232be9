"""The declared config schema: the generated reference, adversary kinds from the registry,
the full ``dqn`` section, old spellings, and the YAML loader's limits."""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import pytest
import yaml
from pydantic import BaseModel, ConfigDict, Field

from neural_samm.config import (
    SECTIONS,
    ConfigError,
    DQNConfig,
    ExperimentConfig,
    config_to_dict,
    load_config,
    parse_config,
    schema,
)
from neural_samm.config.reference import REGENERATE, render_reference
from neural_samm.registry import ADVERSARIES

ROOT = Path(__file__).resolve().parent.parent


def _message(mapping, overrides=()) -> str:
    with pytest.raises(ConfigError) as info:
        parse_config(mapping, overrides)
    return str(info.value)


# --------------------------------------------------------------------------- the reference


def test_docs_config_md_is_generated_from_the_schema():
    text = (ROOT / "docs" / "config.md").read_text(encoding="utf-8")
    assert text == render_reference(), f"docs/config.md is out of date; run `{REGENERATE}`"


def test_every_key_has_a_description():
    for model in (ExperimentConfig, *SECTIONS.values(), DQNConfig):
        for name, field in model.model_fields.items():
            assert field.description, f"{model.__name__}.{name}"


def test_reference_lists_every_key_and_kind():
    text = render_reference()
    for section, model in SECTIONS.items():
        assert f"## `{section}`" in text
        for key in model.model_fields:
            if key != "params":
                assert f"| `{key}` |" in text, f"{section}.{key}"
    for kind in ADVERSARIES.names():
        assert f"### adversary kind `{kind}`" in text


# --------------------------------------------------------------------------- adversary kinds


class ToyParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    strength: float = Field(0.5, ge=0, le=1, description="how hard it pushes")
    radius: float = Field(0.2, ge=0, json_schema_extra={"env": "continuous"},
                          description="ball radius (continuous observations only)")


class ToyAdversary:
    """A toy kind: the schema reads only its name and Params."""

    name = "toy"
    Params = ToyParams
    summary = "a toy kind registered by a test"


@pytest.fixture
def toy_kind():
    ADVERSARIES.register("toy", ToyAdversary)
    yield "toy"
    ADVERSARIES.unregister("toy")


def test_a_registered_kind_validates_with_its_own_keys(toy_kind):
    cfg = parse_config({"adversary": {"kind": "toy", "strength": 0.3}})
    assert cfg.adversary.kind == "toy"
    assert cfg.adversary.params == ToyParams(strength=0.3)
    assert cfg.adversary.options() == {"strength": 0.3, "radius": 0.2}
    assert config_to_dict(cfg)["adversary"] == {"kind": "toy", "strength": 0.3}  # grid: no radius
    assert parse_config(config_to_dict(cfg)) == cfg
    assert hash(cfg) == hash(parse_config(config_to_dict(cfg)))
    cart = parse_config({"env": {"kind": "cartpole"}, "adversary": {"kind": "toy", "radius": 0.5}})
    assert cart.adversary.params.radius == 0.5
    assert config_to_dict(cart)["adversary"] == {"kind": "toy", "strength": 0.5, "radius": 0.5}
    assert parse_config({}, ["adversary.kind=toy", "adversary.strength=1"]).adversary.options() \
        == {"strength": 1.0, "radius": 0.2}
    assert parse_config({}, ["reproduce.adversaries=[toy, uniform]"]).reproduce.adversaries \
        == ("toy", "uniform")
    assert "### adversary kind `toy`" in render_reference()


def test_a_registered_kind_refuses_bad_keys_with_their_paths(toy_kind):
    msg = _message({"adversary": {"kind": "toy", "strength": 2, "strenght": 1}})
    assert "adversary.strength: 2.0 is out of range; must be in [0, 1]" in msg
    assert ("adversary.strenght: unknown key; allowed: kind, strength, radius; "
            "did you mean 'strength'?") in msg
    msg = _message({"adversary": {"kind": "toy", "radius": 0.5}})
    assert "adversary.radius: only used with continuous observations (env.kind cartpole)" in msg
    assert "env.kind is 'grid'" in msg


def test_a_misspelt_kind_gets_the_registered_names(toy_kind):
    names = "none, uniform, rs, critic, optimal, learned, toy"
    assert (f"adversary.kind: 'toyy' is not one of {names}; did you mean 'toy'?"
            in _message({"adversary": {"kind": "toyy"}}))
    assert f"ablate.adversaries[1]: 'toyy' is not one of {names}" in _message(
        {}, ["ablate.adversaries=[uniform, toyy]"])
    assert "reproduce.table2_adversary: 'toyy' is not one of" in _message(
        {"reproduce": {"table2_adversary": "toyy"}})


def test_an_unregistered_kind_is_refused():
    assert "toy" not in ADVERSARIES
    assert "adversary.kind: 'toy' is not one of" in _message({"adversary": {"kind": "toy"}})


def test_builtin_kind_keys():
    critic = parse_config({"env": {"kind": "cartpole"},
                           "adversary": {"kind": "critic", "eps": 0.05, "pgd_steps": 1}})
    assert critic.adversary.options() == {"eps": 0.05, "mode": "value", "pgd_steps": 1,
                                          "pgd_objective": "clean_action_q"}
    assert ("adversary.tol: unknown key; allowed: kind, eps, mode, pgd_steps, pgd_objective"
            in _message(
        {"adversary": {"kind": "critic", "tol": 1}}))
    assert "adversary.mode: 'Q' is not one of value, q" in _message(
        {"adversary": {"kind": "critic", "mode": "Q"}})
    # switching kinds with replace starts from the new kind's defaults
    assert critic.adversary.replace(kind="optimal").options() == {}


# --------------------------------------------------------------------------- the dqn section


def test_every_dqn_key_can_be_set_and_overridden():
    cfg = parse_config({}, ["dqn.lr=3e-4", "dqn.double_dqn=false", "dqn.hidden=[128,128]"])
    dqn = cfg.dqn.to_dqn_config(cfg.env, seed=cfg.seed)
    assert (dqn.lr, dqn.double_dqn, dqn.hidden) == (3e-4, False, (128, 128))
    assert dqn == DQNConfig.grid(lr=3e-4, double_dqn=False, hidden=(128, 128))  # the rest: grid
    assert parse_config(config_to_dict(cfg)) == cfg
    cart = parse_config({"env": {"kind": "cartpole"}, "dqn": {"frames": 4096}})
    assert cart.dqn.to_dqn_config(cart.env, seed=5) == DQNConfig.cartpole(frames=4096, seed=5)
    forced = parse_config({"dqn": {"preset": "cartpole"}})
    assert forced.dqn.to_dqn_config(forced.env) == DQNConfig.cartpole()


def test_dqn_keys_are_validated_at_load():
    msg = _message({}, ["dqn.lr=0", "dqn.hidden=[64, 0]", "dqn.loss_function=mse"])
    assert "dqn.lr: 0.0 is out of range; must be > 0" in msg
    assert "dqn.hidden[1]: 0 is out of range; must be an integer >= 1" in msg
    assert "dqn.loss_function: 'mse' is not one of l2, l1, smooth_l1" in msg
    # constraints between fields hold for the preset's values too
    assert ("dqn.init_random_frames: 512 must be a multiple of frames_per_batch (200)"
            in _message({}, ["dqn.frames_per_batch=200"]))
    msg = _message({}, ["dqn.seed=1"])
    assert "unknown key path 'dqn.seed'" in msg and "allowed under dqn: preset," in msg


def test_the_shipped_cards_record_the_dqn_config_the_section_resolves():
    for card_path in sorted((ROOT / "models").glob("*/card.yaml")):
        card = yaml.safe_load(card_path.read_text())
        cfg = parse_config(card["config"])
        assert cfg.dqn.to_dqn_config(cfg.env, seed=cfg.seed).model_dump(mode="json") \
            == card["dqn"], card_path


def test_unused_keys_of_an_env_family():
    cart = parse_config({"env": {"kind": "cartpole"}, "dqn": {"num_envs": 8, "obs": "image"}})
    assert cart.dqn.unused_keys(cart.env) == ("num_envs", "obs")
    grid = parse_config({"dqn": {"num_envs": 8}})
    assert grid.dqn.unused_keys(grid.env) == ()


def _bad_values(node: dict) -> list:
    """Values a key's JSON schema refuses: another type, and each side of its bounds."""
    if "enum" in node:
        return ["bogus"]
    kind = node.get("type")
    bad: list = {"integer": [1.5, True], "number": ["0.5", True], "boolean": [1, "yes"],
                 "array": [64, "x"]}[kind]
    step = 1 if kind == "integer" else 0.5
    bad += [node[k] - step for k in ("minimum",) if k in node]
    bad += [node[k] + step for k in ("maximum",) if k in node]
    bad += [node[k] for k in ("exclusiveMinimum", "exclusiveMaximum") if k in node]
    return bad


_DQN_SCHEMA = schema.of(DQNConfig)
_BAD_DQN = [(name, value) for name in DQNConfig.model_fields
            for value in _bad_values(schema.at(_DQN_SCHEMA, (name,)))]


@pytest.mark.parametrize("field, value", [
    *_BAD_DQN, ("lr", float("nan")), ("hidden", ()), ("hidden", (64, 0)),
    ("init_random_frames", 100), ("checkpoint_every", 1000),
    ("select_every", 1000),  # not whole batches of 256
])
def test_dqn_config_rejects_a_bad_field_naming_it(field, value):
    with pytest.raises(ValueError, match=rf"DQNConfig\.{field}(\[\d+\])?: "):
        DQNConfig(**{field: value})


def test_every_dqn_field_is_checked():
    assert {name for name, _ in _BAD_DQN} == set(DQNConfig.model_fields)
    assert DQNConfig(max_grad_norm=None, checkpoint_every=None).checkpoint_every is None


def test_dqn_config_presets_replace_and_rounding():
    cp = DQNConfig.cartpole()
    assert (cp.lr, cp.batch_size, cp.frames_per_batch, cp.updates_per_batch) == \
        (2.3e-3, 64, 256, 128)
    assert cp == DQNConfig()  # the defaults are the CartPole preset's
    g = DQNConfig.grid(frames=1000)
    assert g.gamma == 0.9 and g.total_frames == 1024
    assert cp.replace(lr=1e-3).lr == 1e-3
    assert DQNConfig(hidden=[32, 16]).hidden == (32, 16)
    with pytest.raises(ValueError, match="no field"):
        cp.replace(learning_rate=1e-3)
    with pytest.raises(ValueError, match=r"DQNConfig\.tau"):
        cp.replace(tau=2.0)
    assert hash(cp) == hash(DQNConfig.cartpole())


# --------------------------------------------------------------------------- old spellings

OLD_CARTPOLE = """\
name: cartpole_critic_dqn
env: {kind: cartpole}
adversary: {kind: critic}
dqn: {preset: cartpole, frames: 50000, eps: 0.05, pgd_steps: 1, eval_episodes: 20,
      demo_episodes: 32, demo_max_steps: 500}
"""
OLD_GRID = """\
name: grid_critic_dqn
env: {terminal_goal: true, reward_on: true}
true_weights: [1.0, 0.0, 0.0, -1.0, 0.0]
adversary: {kind: critic}
dqn: {preset: grid, max_steps: 50, eps: 0.1, pgd_steps: 10, eval_episodes: 256,
      demo_max_steps: 50}
"""


@pytest.mark.parametrize("old, model, moved", [
    (OLD_CARTPOLE, "cartpole_critic_dqn", ["dqn.eps", "dqn.pgd_steps"]),
    (OLD_GRID, "grid_critic_dqn", ["env.reward_on", "dqn.eps", "dqn.pgd_steps"]),
])
def test_old_spellings_load_with_a_deprecation_and_give_the_same_config(tmp_path, old, model,
                                                                        moved):
    path = tmp_path / "old.yaml"
    path.write_text(old)
    with pytest.warns(FutureWarning) as record:
        cfg = load_config(path)
    shipped = load_config(ROOT / "models" / model / "config.yaml")
    # the shipped file records the ablation grid of its time (0.1's default feature sets,
    # written out); it plays no part in the model, and its defaults have changed since
    if model == "cartpole_critic_dqn":  # re-trained (2026-12-24) under keys the old
        assert shipped.adversary.params.pgd_objective == "target_cross_entropy"  # lacks
        assert shipped.dqn.select_clean_too is True
        shipped = shipped.replace(adversary=shipped.adversary.replace(
            pgd_objective="clean_action_q"), dqn=shipped.dqn.replace(select_clean_too=None))
    assert cfg == shipped.replace(ablate=cfg.ablate)
    texts = [str(w.message) for w in record]
    for key in moved:
        line = next(t for t in texts if t.startswith(key))
        assert {"env.reward_on": "true_state", "dqn.eps": "adversary.eps",
                "dqn.pgd_steps": "adversary.pgd_steps"}[key] in line


def test_reward_on_true_reads_as_true_state():
    for value in (True, "true"):
        with pytest.warns(FutureWarning, match=r"env\.reward_on: 'true' is renamed "
                                                    r"'true_state'"):
            assert parse_config({"env": {"reward_on": value}}).env.reward_on == "true_state"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert parse_config({"env": {"reward_on": "true_state"}}).env.reward_on == "true_state"


def test_moved_dqn_keys_in_overrides_and_conflicts():
    with pytest.warns(FutureWarning, match=r"dqn\.eps is moved to adversary\.eps"):
        cfg = parse_config({"env": {"kind": "cartpole"}, "adversary": {"kind": "uniform"}},
                           ["dqn.eps=0.2"])
    assert cfg.adversary.options() == {"eps": 0.2}
    with pytest.warns(FutureWarning):
        msg = _message({"env": {"kind": "cartpole"},
                        "adversary": {"kind": "critic", "eps": 0.3}, "dqn": {"eps": 0.2}})
    assert "dqn.eps: given twice, here (0.2) and as adversary.eps (0.3)" in msg
    with pytest.warns(FutureWarning):
        assert "dqn.eps: not used by a grid expert" in _message({"dqn": {"eps": 0.3}})


# --------------------------------------------------------------------------- YAML and wording


def _laughs(levels: int) -> str:
    lines = ['a0: &a0 "lol"']
    for i in range(1, levels + 1):
        refs = ", ".join([f"*a{i - 1}"] * 9)
        lines.append(f"a{i}: &a{i} [{refs}]")
    return "\n".join(lines) + f"\nname: *a{levels}\n"


def test_a_billion_laughs_file_is_refused_quickly(tmp_path):
    path = tmp_path / "bomb.yaml"
    path.write_text(_laughs(9))  # 9**9 strings once expanded
    start = time.perf_counter()
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert time.perf_counter() - start < 2.0
    assert len(info.value.errors) == 1
    assert "aliases expand the document to more than 100000 extra nodes" in str(info.value)
    assert "bomb.yaml" in str(info.value)
    msg = _message({}, [f"name={_laughs(9).splitlines()[-2].split(': ', 1)[1]}"])
    assert "not valid YAML" in msg  # an override refers to anchors it does not define
    path.write_text("a: &a [*a]\n")
    with pytest.raises(ConfigError, match="recursive alias"):
        load_config(path)


def test_aliases_that_repeat_a_little_are_fine(tmp_path):
    path = tmp_path / "anchors.yaml"
    path.write_text("reproduce: {adversaries: &adv [uniform, rs], seeds: 1}\n"
                    "ablate: {adversaries: *adv, seeds: 1}\n")
    cfg = load_config(path)
    assert cfg.ablate.adversaries == cfg.reproduce.adversaries == ("uniform", "rs")


def test_huge_values_are_not_printed_whole():
    msg = _message({"name": ["x" * 1000] * 1000, "seed": "9" * 10**6,
                    "env": {"kind": "g" * 10**5}}, ["irl.bogus=" + "y" * 10**5])
    assert len(msg) < 2000
    assert all(len(line) < 400 for line in msg.splitlines())


def test_messages_carry_no_pydantic_wording():
    bad = [{"seed": 1.5}, {"env": {"goal": "a"}}, {"env": {"danger": [[1]]}},
           {"features": {"hidden": "x"}}, {"demos": {"episodes": "x", "max_steps": 3}},
           {"irl": 3}, {"ablate": {"feature_sets": [{"kind": "learned", "dim": "x"}]}},
           {"dqn": {"hidden": [1.5]}}, {"adversary": {"kind": "critic", "pgd_steps": "x"}},
           {"reproduce": {"methods": ["samm", "samm"]}}]
    for mapping in bad:
        msg = _message(mapping)
        assert "Input should be" not in msg and "pydantic" not in msg, msg
