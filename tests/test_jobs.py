"""Jobs: the irl job's run directory, config errors, and a short reproduction."""

import json

import pytest
import torch
from scipy.stats import pearsonr, spearmanr

from neural_samm import adversaries, config, features
from neural_samm.cli import main
from neural_samm.config import load_config, parse_config
from neural_samm.features import feature_table, make_features
from neural_samm.jobs import build_problem
from neural_samm.jobs.reproduce import reproduce


def test_config_kinds_match_the_registries():
    # the kinds a config accepts are exactly the registry's (the config reads the registry)
    for kind in adversaries.ADVERSARIES.names():
        assert parse_config({}, [f"adversary.kind={kind}"]).adversary.kind == kind
    assert adversaries.ADVERSARIES.names() == ("none", "uniform", "rs", "critic", "optimal",
                                               "learned")
    with pytest.raises(config.ConfigError, match="is not one of none, uniform, rs, critic, "
                                                 "optimal"):
        parse_config({}, ["adversary.kind=pgd"])
    assert dict(config.LEARNED_ENCODER_OBS) == dict(features.LEARNED_ENCODERS)
    # every feature kind a config accepts is buildable, with the size the config assumes
    assert set(config.FEATURE_KINDS) <= set(features.FEATURE_KINDS)
    cfg = parse_config({})
    grid = build_problem(cfg).grid
    for kind in config.FEATURE_KINDS:
        if kind != "learned":  # a learned map's size is features.dim
            assert make_features(kind, grid).dim == config.feature_dim(kind, cfg.env)


def test_shipped_config_is_the_embedded_default():
    shipped = load_config("configs/paper_gridworld.yaml")
    assert shipped == parse_config({}, default_name="paper_gridworld")


def test_irl_job_writes_metrics(tmp_path):
    out = tmp_path / "run"
    rc = main(["irl", "--out", str(out), "--quiet", "adversary.kind=rs", "irl.iterations=4"])
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("scc", "pcc", "feature_gap", "iterations", "expert_value", "learner_value",
                "method", "adversary"):
        assert key in metrics
    assert metrics["method"] == "samm" and metrics["adversary"] == "rs"
    assert 1 <= metrics["iterations"] <= 4
    # the correlations are those of the recovered reward phi @ w, recomputed here
    cfg = load_config(out / "config.yaml")
    assert cfg.adversary.kind == "rs" and cfg.irl.iterations == 4
    problem = build_problem(cfg)
    recovered = problem.features @ torch.tensor(metrics["w"], dtype=torch.float64)
    assert metrics["scc"] == pytest.approx(spearmanr(problem.true_reward, recovered)[0])
    assert metrics["pcc"] == pytest.approx(pearsonr(problem.true_reward, recovered)[0])
    history = json.loads((out / "history.json").read_text())
    assert len(history) == metrics["iterations"] + 1
    assert metrics["feature_gap"] == pytest.approx(min(h["distance"] for h in history[1:]))
    assert any(p.name.startswith("events.out.tfevents") for p in (out / "tb").iterdir())


def test_bad_config_writes_nothing(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["irl", "--out", str(out), "--quiet", "irl.inner=robustt", "env.rowz=3"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "irl.inner: 'robustt' is not one of best_response, robust" in err
    assert "unknown key path 'env.rowz'" in err and "did you mean 'rows'" in err
    assert not out.exists()


def test_short_reproduction(tmp_path):
    cfg = parse_config({"irl": {"iterations": 4, "inner_steps": 30},
                        "reproduce": {"seeds": 1, "sampled_episodes": 100,
                                      "sampled_max_steps": 60}},
                       default_name="short")
    result = reproduce(cfg, tmp_path, workers=1, progress=False)
    for name in ("config.yaml", "summary.json", "summary_sampled.json", "cells.json",
                 "results.md"):
        assert (tmp_path / name).exists(), name
    summary = json.loads((tmp_path / "summary.json").read_text())
    sampled = json.loads((tmp_path / "summary_sampled.json").read_text())
    assert set(summary) == set(sampled) == {"uniform", "rs", "critic", "optimal"}
    cells = json.loads((tmp_path / "cells.json").read_text())
    assert len(cells) == 4 * 2 * 2
    grid_phi = feature_table(make_features("paper_grid", build_problem(cfg).grid),
                             build_problem(cfg).grid)
    true_reward = grid_phi @ torch.tensor(cfg.true_weights, dtype=torch.float64)
    for c in cells:
        entry = (summary if c["setting"] == "default" else sampled)[c["adversary"]][c["method"]]
        assert set(entry) >= {"scc_mean", "scc_std", "pcc_mean", "pcc_std"}
        # one seed: the mean is that seed's value and the std is 0
        assert entry["scc_mean"] == pytest.approx(c["scc"]) and entry["scc_std"] == 0.0
        recovered = grid_phi @ torch.tensor(c["w"], dtype=torch.float64)
        assert c["scc"] == pytest.approx(spearmanr(true_reward, recovered)[0])
    report = (tmp_path / "results.md").read_text()
    assert "Table 1b" in report and "Table 2" in report and "0.91 ± 0.12" in report
    # the figures: PNGs in the run directory, the same images in TensorBoard, and the
    # numbers they draw checked against independent computations
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    names = {"table1b_scc", "table1b_pcc", "reward_maps", "convergence", "visitation"}
    assert {p.stem for p in result.figures} == names
    for p in result.figures:
        assert p.parent == tmp_path / "figures" and p.stat().st_size > 1000, p
        assert f"figures/{p.name}" in report
    acc = EventAccumulator(str(tmp_path / "tb" / "figures"))
    acc.Reload()
    assert set(acc.Tags()["images"]) == names
    gamma = cfg.env.gamma
    for c in cells:
        if c["setting"] != "default":
            continue
        recovered = grid_phi @ torch.tensor(c["w"], dtype=torch.float64)
        assert torch.allclose(torch.tensor(c["recovered_reward"], dtype=torch.float64), recovered,
                              atol=1e-12)
        # no terminal state on the paper grid: a discounted occupancy sums to 1 / (1 - gamma)
        for key in ("expert_visits", "learner_visits"):
            assert sum(c[key]) == pytest.approx(1 / (1 - gamma), rel=1e-8)
        assert len(c["distance"]) == c["iterations"] + 1  # the initial policy, then each
    assert result.tables["table1b_default"] in report
    tb = list((tmp_path / "tb").rglob("events.out.tfevents*"))
    assert len(tb) >= 16
