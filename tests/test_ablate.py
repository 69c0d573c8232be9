"""The feature-ablation job, the cell pool, and learned features wired through configs."""

import csv
import json

import pytest
import torch
from scipy.stats import spearmanr

from neural_samm.cli import main
from neural_samm.config import load_config, parse_config
from neural_samm.jobs import ablate as ablate_module
from neural_samm.jobs import build_problem
from neural_samm.jobs.ablate import ablate, cell_config
from neural_samm.jobs.pipeline import run_experiment
from neural_samm.jobs.pool import run_cells
from neural_samm.samdp import ObjectWorld


def _square_or_fail(x):
    if x == 3:
        raise ValueError("three is not allowed")
    return x * x


@pytest.mark.parametrize("workers", [1, 2])
def test_run_cells_keeps_order_and_reports_failures(workers):
    results = run_cells(_square_or_fail, [(i,) for i in range(6)], workers=workers,
                        progress=False)
    assert [r.args for r in results] == [(i,) for i in range(6)]
    assert [r.value for r in results if r.ok] == [0, 1, 4, 16, 25]
    failed = [r for r in results if not r.ok]
    assert len(failed) == 1 and failed[0].args == (3,)
    assert failed[0].error.startswith("ValueError: three is not allowed")
    assert "Traceback" in failed[0].error


def _mark_and_sleep(folder, i):
    import time
    from pathlib import Path

    (Path(folder) / f"started-{i}").write_text("")
    time.sleep(30)  # a long cell: only stopping its worker ends it early
    (Path(folder) / f"finished-{i}").write_text("")
    return i


def test_an_interrupt_stops_a_parallel_sweep_at_once(tmp_path):
    """A KeyboardInterrupt in this process (Ctrl-C, or the CLI's SIGTERM handler) drops
    the queued cells and ends the running ones: the pool's own exit used to wait for every
    queued cell. Here the interrupt comes from ``on_done`` after the first (failed) cell."""
    import time

    def interrupt(result):
        raise KeyboardInterrupt

    jobs = [(str(tmp_path), i) for i in range(8)]
    jobs[0] = (str(tmp_path), "bad")  # fails at once: on_done interrupts the sweep
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        run_cells(_fail_fast_or_sleep, jobs, workers=2, progress=False, on_done=interrupt)
    elapsed = time.monotonic() - t0
    started = sorted(p.name for p in tmp_path.glob("started-*"))
    assert not list(tmp_path.glob("finished-*")), "a running cell was left to finish"
    assert len(started) <= 2, started  # the queued cells never started
    assert elapsed < 25, elapsed  # far below one cell's 30 s


def _fail_fast_or_sleep(folder, i):
    if i == "bad":
        raise ValueError("fails at once")
    return _mark_and_sleep(folder, i)


def test_run_cells_rejects_an_unknown_backend():
    with pytest.raises(ValueError, match="backend must be one of process, ray"):
        run_cells(_square_or_fail, [(1,)], backend="dask")


def _two_cells(**ablate):
    spec = {"feature_sets": ["paper_grid", "paper_grid[-danger]"], "adversaries": ["uniform"],
            "methods": ["samm"], "seeds": 1, **ablate}
    return parse_config({"name": "two", "irl": {"iterations": 6}, "ablate": spec})


def test_two_cell_ablation_matches_single_runs(tmp_path):
    """Each cell's numbers equal a direct run of the pipeline on that feature set; the
    summary, CSV, Markdown and HParams all carry them."""
    cfg = _two_cells()
    result = ablate(cfg, tmp_path / "run", workers=2, progress=False)
    assert not result.failures
    for fs in cfg.ablate.feature_sets:
        cell = cell_config(cfg, fs)
        direct = run_experiment(build_problem(cell, seed=0), "uniform", "samm", cell.irl,
                                cell.demos, seed=0)
        entry = result.summary[fs.name]["samm"]["uniform"]
        assert entry["n"] == 1 and entry["failed"] == 0
        assert entry["scc_mean"] == pytest.approx(direct.scc, abs=1e-9)
        assert entry["pcc_mean"] == pytest.approx(direct.pcc, abs=1e-9)
    out = tmp_path / "run"
    assert json.loads((out / "summary.json").read_text()) == result.summary
    rows = list(csv.DictReader((out / "summary.csv").open()))
    assert [(r["feature_set"], r["method"], r["adversary"]) for r in rows] == [
        ("paper_grid", "samm", "uniform"), ("paper_grid[-danger]", "samm", "uniform")]
    assert float(rows[1]["scc_mean"]) == pytest.approx(
        result.summary["paper_grid[-danger]"]["samm"]["uniform"]["scc_mean"])
    md = (out / "results.md").read_text()
    scc = result.summary["paper_grid"]["samm"]["uniform"]["scc_mean"]
    assert "| paper_grid " in md and f"{scc:.2f} ± 0.00" in md
    # the HParams plugin: one run per cell with its hyper-parameters and final metrics
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    run = out / "tb" / "paper_grid[-danger]" / "uniform" / "samm" / "seed0"
    acc = EventAccumulator(str(run))
    acc.Reload()
    content = acc.PluginTagToContent("hparams")
    assert content
    hp = {}
    for raw in content.values():
        data = plugin_data_pb2.HParamsPluginData.FromString(raw)
        if data.HasField("session_start_info"):
            hp = {k: v.string_value or v.number_value
                  for k, v in data.session_start_info.hparams.items()}
    assert hp["feature_set"] == "paper_grid[-danger]" and hp["method"] == "samm"
    assert acc.Scalars("hparam/scc")[0].value == pytest.approx(
        result.summary["paper_grid[-danger]"]["samm"]["uniform"]["scc_mean"], abs=1e-6)


def test_figures_of_a_two_method_ablation_show_every_method(tmp_path, monkeypatch):
    """With two methods the bar charts group by (feature set, method), with the bar heights
    the cells' means, and each (feature set, method) gets its reward maps."""
    from neural_samm.jobs import ablate as ablate_module

    seen = {}
    real = ablate_module.metric_bars

    def spy(path, values, **kwargs):
        seen[path.name] = values
        return real(path, values, **kwargs)

    monkeypatch.setattr(ablate_module, "metric_bars", spy)
    cfg = _two_cells(methods=["samm", "max_margin"])
    result = ablate(cfg, tmp_path / "run", workers=1, progress=False)
    figures = tmp_path / "run" / "figures"
    assert set(seen["scc.png"]) == {f"{fs} ({m})" for fs in ("paper_grid", "paper_grid[-danger]")
                                    for m in ("samm", "max_margin")}
    for fs in ("paper_grid", "paper_grid[-danger]"):
        for m in ("samm", "max_margin"):
            bars = seen["scc.png"][f"{fs} ({m})"]["uniform"]
            assert bars == [pytest.approx(result.summary[fs][m]["uniform"]["scc_mean"])]
    for name in ("scc.png", "rewards_paper_grid_samm.png",
                 "rewards_paper_grid(-danger)_max_margin.png"):
        assert (figures / name).stat().st_size > 1000, name


def test_a_failing_cell_is_reported_and_the_others_finish(tmp_path, monkeypatch, capsys):
    real = ablate_module.run_method

    def flaky(problem, *args, **kwargs):
        if problem.features.shape[1] == 4:  # the paper_grid[-danger] cell
            raise RuntimeError("solver exploded")
        return real(problem, *args, **kwargs)

    monkeypatch.setattr(ablate_module, "run_method", flaky)
    cfg = _two_cells()
    result = ablate(cfg, tmp_path / "run", workers=1, progress=False)
    assert [f["feature_set"] for f in result.failures] == ["paper_grid[-danger]"]
    assert result.failures[0]["error"].startswith("RuntimeError: solver exploded")
    assert result.summary["paper_grid"]["samm"]["uniform"]["n"] == 1
    assert result.summary["paper_grid[-danger]"]["samm"]["uniform"]["failed"] == 1
    saved = json.loads((tmp_path / "run" / "failures.json").read_text())
    assert saved[0]["seed"] == 0
    assert "(1 failed)" in (tmp_path / "run" / "results.md").read_text()


def test_ablate_cli_rejects_a_bad_feature_name_before_running(tmp_path, capsys):
    rc = main(["ablate", "--out", str(tmp_path / "run"), "--quiet",
               "ablate.feature_sets=[paper_grid, 'paper_grid[-dangr]']"])
    assert rc == 2 and not (tmp_path / "run").exists()
    err = capsys.readouterr().err
    assert "ablate.feature_sets[1].kind" in err and "unknown feature 'dangr'" in err


def test_shipped_ablation_configs_load():
    paper = load_config("configs/ablation_paper_grid.yaml")
    assert len(paper.ablate.feature_sets) == 17
    world = load_config("configs/ablation_objectworld.yaml")
    problem = build_problem(cell_config(world, world.ablate.feature_sets[0]))
    assert isinstance(problem.grid, ObjectWorld)
    # the truth is the object rule; the learner sees the paper's five features
    assert torch.equal(problem.true_reward, problem.grid.true_reward())
    assert problem.features.shape == (100, 5)


def test_learned_features_keep_the_true_reward_on_paper_features():
    mlp = {"kind": "learned", "encoder": "mlp", "dim": 6, "pretrain": "none"}
    learned = build_problem(parse_config({"features": mlp}), seed=1)
    paper = build_problem(parse_config({}))
    assert torch.equal(learned.true_reward, paper.true_reward)
    assert learned.features.shape == (25, 6)
    assert 0.0 <= float(learned.features.min()) and float(learned.features.max()) <= 1.0
    again = build_problem(parse_config({"features": mlp}), seed=1)
    assert torch.equal(learned.features, again.features)  # the seed fixes the encoder
    other = build_problem(parse_config({"features": mlp}), seed=2)
    assert not torch.equal(learned.features, other.features)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_presence_pretraining_makes_the_danger_cells_linearly_readable(seed):
    """Presence pretraining through the config (local encoder, dim 4) makes the danger
    indicator a near-linear function of the features: the least-squares residual of the
    indicator on [phi, 1] drops well below the frozen encoder's (measured 0.002-0.02
    against 0.075-0.081)."""
    def residual(pretrain: str) -> float:
        cfg = parse_config({"features": {"kind": "learned", "encoder": "local", "dim": 4,
                                         "pretrain": pretrain, "pretrain_steps": 300}})
        p = build_problem(cfg, seed=seed)
        x = torch.cat([p.features, torch.ones(25, 1, dtype=torch.float64)], 1)
        target = p.grid.danger_mask().double().unsqueeze(1)
        fit = x @ torch.linalg.lstsq(x, target).solution
        return float((fit - target).pow(2).mean())

    frozen, pretrained = residual("none"), residual("presence")
    assert pretrained < 0.5 * frozen, (pretrained, frozen)


@pytest.mark.parametrize("adversary", ["uniform", "rs", "critic"])
def test_learned_encoder_on_the_paper_grid_is_close_to_handcrafted(adversary):
    """SAMM-IRL with the local image encoder pretrained on presence targets (dim 4, seed 0,
    the best learned set of docs/neural.md) recovers the reward within 0.1 SCC of the
    paper's five handcrafted features (measured: 0.88 vs 0.93, 0.88 vs 0.91, 0.95 vs 0.99)."""
    def scc(features):
        cfg = parse_config({"features": features})
        return run_experiment(build_problem(cfg, seed=0), adversary, "samm", cfg.irl,
                              cfg.demos, seed=0).scc

    hand = scc({"kind": "paper_grid"})
    learned = scc({"kind": "learned", "encoder": "local", "dim": 4, "pretrain": "presence",
                   "pretrain_steps": 300})
    assert learned > 0.8 and hand - learned < 0.1, (hand, learned)


def test_joint_training_runs_through_the_pipeline():
    """features.joint: the reward is recovered on the jointly trained encoder's table."""
    cfg = parse_config({"features": {"kind": "learned", "encoder": "mlp", "dim": 8,
                                     "pretrain": "none", "joint": True, "joint_steps": 5},
                        "irl": {"iterations": 4}})
    problem = build_problem(cfg, seed=0)
    before = problem.features.clone()
    out = run_experiment(problem, "uniform", "samm", cfg.irl, cfg.demos, seed=0)
    assert torch.equal(problem.features, before)  # the problem's encoder is left as built
    # recovered on the trained encoder's table, not on the one the problem was built with
    assert not torch.allclose(out.recovered_reward, problem.features @ out.w)
    rho = spearmanr(out.recovered_reward.numpy(), problem.true_reward.numpy()).statistic
    assert out.scc == pytest.approx(rho, abs=1e-9)
    assert out.recovered_reward.shape == (25,)


@pytest.mark.slow
def test_ray_backend_runs_cells(tmp_path):
    """On a local Ray cluster: failures are reported per cell (a builtin, so workers can
    unpickle it), and a two-cell ablation gives the process pool's numbers."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        results = run_cells(int, [("1",), ("x",), ("3",)], backend="ray", progress=False)
        ray_run = ablate(_two_cells(), tmp_path / "ray", backend="ray", progress=False)
    finally:
        ray.shutdown()
    assert [r.value for r in results if r.ok] == [1, 3]
    assert [r.args for r in results if not r.ok] == [("x",)]
    assert results[1].error.startswith("ValueError: invalid literal for int()")
    local = ablate(_two_cells(), tmp_path / "local", workers=1, progress=False)
    assert ray_run.summary == local.summary


def test_a_sweep_that_dies_keeps_its_finished_cells(tmp_path, monkeypatch):
    """Every finished cell is on disk as a JSON line before the sweep ends: a sweep killed
    before writing its summary leaves exactly the cells a full run reports."""
    import json

    cfg = _two_cells()
    full = ablate(cfg, tmp_path / "full", workers=1, progress=False)
    assert not (tmp_path / "full" / ablate_module.PARTIAL_CELLS).exists()

    def die(*args, **kwargs):
        raise KeyboardInterrupt  # the sweep is stopped after its last cell

    monkeypatch.setattr(ablate_module, "_summary", die)
    with pytest.raises(KeyboardInterrupt):
        ablate(cfg, tmp_path / "killed", workers=1, progress=False)
    lines = (tmp_path / "killed" / ablate_module.PARTIAL_CELLS).read_text().splitlines()
    kept = [json.loads(line) for line in lines]
    assert len(kept) == len(full.cells) == 2
    for got, want in zip(sorted(kept, key=lambda c: c["feature_set"]),
                         sorted(full.cells, key=lambda c: c["feature_set"]), strict=True):
        assert got["scc"] == pytest.approx(want["scc"], abs=1e-12)
        assert got["feature_set"] == want["feature_set"] and got["seed"] == want["seed"]
