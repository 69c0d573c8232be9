"""Jobs: the irl job's run directory, config errors, and a short reproduction."""

import json
import re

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
    for kind in adversaries.ADVERSARIES.names():  # (learned needs the true state's reward)
        assert parse_config({}, [f"adversary.kind={kind}", "env.reward_on=true_state"]
                            ).adversary.kind == kind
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
    assert len(cells) == 4 * 2 * 3  # adversaries x settings x (samm, as written, max_margin)
    for setting in (summary, sampled):
        assert all(list(by) == ["samm", "samm_as_written", "max_margin"]
                   for by in setting.values())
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
    assert len(tb) >= 24
    _check_as_written(cfg, cells, result, report)
    _check_vacuity(result, report)


def _check_as_written(cfg, cells, result, report):
    """The paper's Algorithm 3 as written is its own method: its cells are a direct
    samm_irl call with qp=max_margin, select=last on the same problem, and its own rows."""
    from neural_samm.irl import make_inner_solver, samm_irl
    from neural_samm.jobs.experts import train_expert
    from neural_samm.samdp import feature_expectations

    header = result.tables["table1b_default"].splitlines()[0]
    assert [x.strip() for x in header.split("|")[1:-1]] == [
        "metric", "adversary", "samm", "paper samm", "samm (Alg. 3 as written)", "max_margin",
        "paper max_margin"]
    assert "samm (Alg. 3 as written)" in result.tables["table1b_sampled"]
    assert "samm (Alg. 3 as written): SAMM-IRL with qp=max_margin, select=last" in report
    problem = build_problem(cfg)
    for adv in ("uniform", "critic"):
        expert = train_expert(problem, adv, seed=cfg.seed, solver="exact")
        mu_E = feature_expectations(problem.samdp, expert.result.policy, problem.features,
                                    expert.kernel).believed
        solver = make_inner_solver(problem.samdp, "best_response", solver="exact",
                                   reward_on=problem.reward_on, restarts=2, steps=30,
                                   seed=cfg.seed)
        direct = samm_irl(problem.samdp, problem.features, mu_E, adversary_kernel=expert.kernel,
                          inner="best_response", solver=solver,
                          adversary=problem.adversary(adv), qp="max_margin", select="last",
                          iterations=4, tol=1e-6, seed=cfg.seed, reward_on=problem.reward_on)
        (cell,) = [c for c in cells if c["setting"] == "default" and c["adversary"] == adv
                   and c["method"] == "samm_as_written"]
        (default,) = [c for c in cells if c["setting"] == "default" and c["adversary"] == adv
                      and c["method"] == "samm"]
        assert (cell["qp"], cell["select"]) == ("max_margin", "last")
        assert (default["qp"], default["select"]) == ("projection", "closest")
        assert torch.allclose(torch.tensor(cell["w"], dtype=torch.float64), direct.w,
                              atol=1e-9)
        assert cell["iterations"] == direct.iterations
        corr = spearmanr(problem.true_reward, problem.features @ direct.w)[0]
        assert cell["scc"] == pytest.approx(corr)
        assert not torch.allclose(torch.tensor(default["w"], dtype=torch.float64), direct.w,
                                  atol=1e-3)


def _check_vacuity(result, report):
    """The bounds against their trivial maxima, by hand on the paper grid (gamma 0.9, the
    features of docs/paper_grid.md): the largest one-cell change of phi is a danger cell
    shown as the boundary cell below it (danger 1 -> 0, boundary 0 -> 1, vertical
    0.75 -> 1), the largest over any two states the goal vs (1, 1)."""
    rows = [[x.strip() for x in re.split(r"(?<!\\)\|", line)[2:-1]]
            for line in result.tables["vacuity"].splitlines()[2:]]
    eps0 = 1.7677669529663689 / 0.1      # L = lipschitz_bound() of the paper features, delta 1
    reach = (1 + 1 + 0.25 ** 2) ** 0.5 / 0.1
    pairs = (1 + 0.75 ** 2 + 0.75 ** 2 + 1 + 1) ** 0.5 / 0.1
    assert [float(x) for x in rows[1][:3]] == pytest.approx([eps0, reach, eps0 / reach],
                                                            abs=1e-4)
    assert rows[1][3] == "True"
    assert [float(x) for x in rows[2][:3]] == pytest.approx([eps0, pairs, eps0 / pairs],
                                                            abs=1e-4)
    assert rows[2][3] == "False"
    assert [float(x) for x in rows[3][:3]] == pytest.approx([2 * eps0, pairs,
                                                             2 * eps0 / pairs], abs=1e-4)
    assert rows[3][3] == "True"
    bound, trivial = float(rows[0][0]), float(rows[0][1])
    assert trivial == 1.0 and 0.95 <= bound < 1.0 and rows[0][3] == "True"
    assert "How far the bounds are from vacuous" in report


_G3 = ["env.rows=3", "env.cols=3", "env.goal=[2,2]", "env.danger=[[1,1]]",
       "env.initial=[[0,0,1.0]]"]


@pytest.mark.parametrize("overrides, text", [
    (["env.rows=200", "env.cols=200", "features.kind=learned"],
     "features.obs: the image observations of the 40,000 states hold 4,800,000,000 numbers; "
     "at most 1,073,741,824"),
    (["env.rows=200", "env.cols=200", "features.kind=learned", "features.encoder=mlp",
      "features.obs=one_hot", "features.pretrain=autoencoder"], "features.obs: the one_hot"),
    (["env.rows=1000", "env.cols=1000", "features.kind=learned", "features.encoder=mlp",
      "features.pretrain=autoencoder", "features.dim=2000"],
     "features.dim: the features of the 1,000,000 states"),
    (["env.rows=50", "env.cols=50", "features.kind=learned", "features.encoder=cnn",
      "features.pretrain=autoencoder", "features.pretrain_episodes=100000"],
     "features.pretrain_episodes: the image observations of 3,000,000 pretraining steps"),
    (["features.kind=learned", "features.encoder=local", "features.pretrain=presence",
      "features.pretrain_radius=2000"], "features.pretrain_radius: the presence windows"),
    (["env.rows=100", "env.cols=100", "features.kind=learned", "features.encoder=cnn",
      "features.pretrain=autoencoder", "features.dim=4096"],
     "features.encoder: the cnn encoder on image observations of this grid has 1,310,729,184 "
     "parameters; at most 50,000,000"),
])
def test_learned_features_too_large_for_the_grid_are_refused_before_allocating(
        overrides, text, tmp_path, capsys):
    cfg = parse_config({}, overrides)  # each key is within its own bound
    with pytest.raises(config.ConfigError) as exc:
        build_problem(cfg)
    assert text in str(exc.value)
    assert main(["irl", "--quiet", *overrides, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert text in err and len(err.splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_a_constant_true_reward_is_warned_about_once(tmp_path):
    cfg = parse_config({}, [*_G3, "true_weights=[0,0,0,0,0]"])
    with pytest.warns(UserWarning, match=r"the true reward is 0 in every state \(true_weights "
                                         r"\[0\.0, .*SCC and PCC are undefined"):
        problem = build_problem(cfg)
    assert bool((problem.true_reward == 0).all())
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        build_problem(parse_config({}, _G3))  # a reward that varies: no warning


def test_the_default_experts_table_leaves_out_kinds_the_reward_setting_cannot_run(
        monkeypatch):
    from neural_samm.jobs import experts as experts_module

    trained = []
    monkeypatch.setattr(experts_module, "train_expert",
                        lambda problem, kind, **kw: trained.append(kind) or kind)
    believed = build_problem(parse_config({}, _G3))
    with pytest.warns(UserWarning, match=r"experts: the 'learned' adversary is left out of the "
                                         r"table: it needs env\.reward_on: true_state \(this "
                                         r"config: believed\)"):
        experts_module.expert_table(believed)
    assert trained == ["none", "uniform", "rs", "critic", "optimal"]
    trained.clear()
    experts_module.expert_table(build_problem(parse_config({}, [*_G3,
                                                                "env.reward_on=true_state"])))
    assert trained == ["none", "uniform", "rs", "critic", "optimal", "learned"]
    trained.clear()
    experts_module.expert_table(believed, ["learned"])  # named: tried (and refused there)
    assert trained == ["learned"]
