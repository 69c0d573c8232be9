"""The feature-ablation job (``neural-samm ablate``): which features does IRL need?

Every ``ablate.feature_sets`` x ``ablate.adversaries`` x ``ablate.seeds`` cell trains the
expert of the adversary on the config's world (its true reward stays on the config's own
``features.true_kind``, or the object rule of an objectworld), builds the learner's feature
map of the feature set (handcrafted, a subset, one-hot, or a learned encoder seeded with the
cell's seed, pretrained or trained jointly as the set says) and runs every method of
``ablate.methods`` (SAMM-IRL, Algorithm 3; Max-Margin IRL, Algorithm 1) on it; the
recovered reward is scored by SCC/PCC against the true one.

Cells run in parallel (:func:`~neural_samm.jobs.pool.run_cells`: a process pool, default
one worker per core, or Ray). A cell that fails is reported with its error in
``failures.json`` and in the tables; the others still finish. The run directory gets
``config.yaml``, ``summary.json`` (feature set -> method -> adversary -> mean/std),
``summary.csv`` and ``results.md`` (the tables), ``cells.json`` (every run) and TensorBoard
events under ``tb/<feature set>/<adversary>/<method>/seed<k>``: per-iteration distance and
margin, true and recovered reward heatmaps, and an HParams row (the feature set's settings,
adversary, method, seed; final SCC, PCC, feature gap, values) so the HParams dashboard
compares cells.
"""

from __future__ import annotations

import csv
import io
import os
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from ..config import ConfigError, ExperimentConfig, FeatureSet, dump_config
from ..dashboards import RunWriter
from ..eval import format_markdown
from ..features import make_features
from .build import build_problem, grid_from_config, require_own_expert
from .experts import Expert, train_expert
from .io import atomic_write_text, write_json
from .pipeline import Outcome, expert_feature_expectations, run_method
from .pool import run_cells

__all__ = ["AblateResult", "ablate", "cell_config", "format_ablation_report"]

METRICS = ("scc", "pcc", "feature_gap", "expert_value", "learner_value")


@dataclass(frozen=True)
class AblateResult:
    """What the ablation measured.

    Attributes:
        out_dir: the run directory.
        summary: feature set -> method -> adversary -> ``{scc_mean, scc_std, pcc_mean,
            pcc_std, n, failed}``.
        cells: every run's record (dicts).
        failures: ``{feature_set, adversary, seed, error}`` of every failed cell.
        tables: Markdown tables by name (``scc``, ``pcc``).
        seconds: wall time.
    """

    out_dir: Path
    summary: dict
    cells: list
    failures: list
    tables: dict
    seconds: float


def cell_config(cfg: ExperimentConfig, feature_set: FeatureSet) -> ExperimentConfig:
    """``cfg`` with the learner's features replaced by ``feature_set``, the truth kept."""
    truth = cfg.features.resolved_true_kind(cfg.env)
    features = feature_set.features.replace(
        true_kind="auto" if truth == "objectworld" else truth)
    return cfg.replace(features=features)


_EXPERTS: dict[tuple, Expert] = {}


def _expert(cfg: ExperimentConfig, problem, adversary: str, seed: int) -> Expert:
    """The expert of a cell, cached per process (it does not depend on the learner)."""
    key = (cfg.env, cfg.true_weights, cfg.features.resolved_true_kind(cfg.env), adversary,
           seed, cfg.expert.solver)
    if key not in _EXPERTS:
        _EXPERTS[key] = train_expert(problem, adversary, seed=seed, solver=cfg.expert.solver)
    return _EXPERTS[key]


def _hparams(name: str, cfg: ExperimentConfig, outcome: Outcome) -> dict:
    f = cfg.features
    out = {"feature_set": name, "kind": f.kind, "adversary": outcome.adversary,
           "method": outcome.method, "seed": outcome.seed}
    if f.learned:
        out.update(encoder=f.encoder, obs=f.observation, dim=f.dim,
                   spectral_norm=f.spectral_norm, pretrain=f.pretrain, joint=f.joint)
    return out


def _log(out_dir: str, name: str, cfg: ExperimentConfig, problem, outcome: Outcome) -> None:
    log_dir = (Path(out_dir) / "tb" / name.replace("/", "_") / outcome.adversary
               / outcome.method / f"seed{outcome.seed}")
    with RunWriter(log_dir) as writer:
        for it in outcome.result.history:
            writer.scalars("irl", {"distance": it.distance, "margin": it.margin}, it.index)
        writer.heatmaps("reward", {"true": problem.true_reward,
                                   "recovered": outcome.recovered_reward},
                        problem.grid.rows, problem.grid.cols)
        writer.hparams(_hparams(name, cfg, outcome),
                       {m: getattr(outcome, m) for m in METRICS})


def _cell(cfg: ExperimentConfig, name: str, adversary: str, seed: int,
          out_dir: str) -> list[dict]:
    """Every method for one (feature set, adversary, seed); runs in a worker."""
    torch.set_num_threads(1)
    problem = build_problem(cfg, seed=seed)
    expert = _expert(cfg, problem, adversary, seed)
    mu_E = expert_feature_expectations(problem, expert, cfg.demos, seed=seed)
    records = []
    for method in cfg.ablate.methods:
        t0 = time.perf_counter()
        outcome = run_method(problem, expert, mu_E, method, cfg.irl, cfg.demos, seed=seed)
        _log(out_dir, name, cfg, problem, outcome)
        records.append({"feature_set": name, "adversary": adversary, "method": method,
                        "seed": seed, **{m: getattr(outcome, m) for m in METRICS},
                        "iterations": outcome.result.iterations,
                        "num_features": int(problem.features.shape[1]),
                        "seconds": time.perf_counter() - t0})
    return records


def _check_feature_sets(cfg: ExperimentConfig) -> None:
    """Fail before any cell runs on a feature set the library cannot build (a bad name in
    a subset, a config that does not validate with the truth kept)."""
    grid = grid_from_config(cfg.env)
    issues = []
    for i, fs in enumerate(cfg.ablate.feature_sets):
        try:
            cell_config(cfg, fs)
        except ConfigError as exc:
            issues += [f"ablate.feature_sets[{i}] ({fs.name}): {e}" for e in exc.errors]
        if not fs.features.learned:
            try:
                make_features(fs.features.kind, grid)
            except ValueError as exc:
                issues.append(f"ablate.feature_sets[{i}].kind: {exc}")
    if issues:
        raise ConfigError(issues, cfg.name)


def _summary(cfg: ExperimentConfig, cells: list[dict], failures: list[dict]) -> dict:
    summary: dict = {}
    for fs in cfg.ablate.feature_sets:
        for method in cfg.ablate.methods:
            for adv in cfg.ablate.adversaries:
                runs = [c for c in cells if (c["feature_set"], c["method"], c["adversary"])
                        == (fs.name, method, adv)]
                entry: dict = {"n": len(runs),
                               "failed": sum((f["feature_set"], f["adversary"]) ==
                                             (fs.name, adv) for f in failures)}
                for metric in ("scc", "pcc"):
                    vals = torch.tensor([r[metric] for r in runs], dtype=torch.float64)
                    vals = vals[~torch.isnan(vals)]
                    entry[f"{metric}_mean"] = float(vals.mean()) if len(vals) else float("nan")
                    entry[f"{metric}_std"] = (float(vals.std()) if len(vals) > 1
                                              else 0.0 if len(vals) else float("nan"))
                summary.setdefault(fs.name, {}).setdefault(method, {})[adv] = entry
    return summary


def _table(cfg: ExperimentConfig, summary: dict, metric: str) -> str:
    rows = []
    for fs in cfg.ablate.feature_sets:
        for method in cfg.ablate.methods:
            row = {"feature set": fs.name, "method": method}
            for adv in cfg.ablate.adversaries:
                e = summary[fs.name][method][adv]
                text = ("-" if e["n"] == 0 else
                        f"{e[f'{metric}_mean']:.2f} ± {e[f'{metric}_std']:.2f}")
                row[adv] = text + (f" ({e['failed']} failed)" if e["failed"] else "")
            rows.append(row)
    return format_markdown(rows)


def _csv(summary: dict) -> str:
    buf = io.StringIO()
    fields = ["feature_set", "method", "adversary", "scc_mean", "scc_std", "pcc_mean",
              "pcc_std", "n", "failed"]
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for fs, by_method in summary.items():
        for method, by_adv in by_method.items():
            for adv, e in by_adv.items():
                writer.writerow({"feature_set": fs, "method": method, "adversary": adv,
                                 **{k: e[k] for k in fields[3:]}})
    return buf.getvalue()


def ablate(cfg: ExperimentConfig, out_dir: str | os.PathLike, *, workers: int | None = None,
           backend: str = "process", progress: bool = True) -> AblateResult:
    """Run the ablation grid of ``cfg.ablate`` (see the module docs); write the run dir.

    Args:
        cfg: the experiment config (e.g. ``configs/ablation_paper_grid.yaml``).
        out_dir: the run directory (created).
        workers: parallel workers (default: the number of cores; 1 runs in this process).
        backend: ``process`` (local pool) or ``ray``.
        progress: show a progress bar.
    """
    require_own_expert(cfg, "ablate")
    t0 = time.perf_counter()
    _check_feature_sets(cfg)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dump_config(cfg, out / "config.yaml")
    jobs = [(cell_config(cfg, fs), fs.name, adv, seed, str(out))
            for fs in cfg.ablate.feature_sets for adv in cfg.ablate.adversaries
            for seed in range(cfg.seed, cfg.seed + cfg.ablate.seeds)]
    results = run_cells(_cell, jobs, workers=workers, backend=backend, desc="ablate",
                        progress=progress)
    cells = [rec for r in results if r.ok for rec in r.value]
    failures = [{"feature_set": r.args[1], "adversary": r.args[2], "seed": r.args[3],
                 "error": r.error} for r in results if not r.ok]
    summary = _summary(cfg, cells, failures)
    tables = {m: _table(cfg, summary, m) for m in ("scc", "pcc")}
    write_json(out / "summary.json", summary)
    write_json(out / "cells.json", cells)
    if failures:
        write_json(out / "failures.json", failures)
    atomic_write_text(out / "summary.csv", _csv(summary))
    result = AblateResult(out_dir=out, summary=summary, cells=cells, failures=failures,
                          tables=tables, seconds=time.perf_counter() - t0)
    atomic_write_text(out / "results.md", format_ablation_report(cfg, result))
    return result


def format_ablation_report(cfg: ExperimentConfig, result: AblateResult) -> str:
    """The ablation's tables (and its failed cells) as Markdown."""
    a = cfg.ablate
    head = (f"# Feature ablation: {cfg.name}\n\n{len(a.feature_sets)} feature sets x "
            f"{len(a.adversaries)} adversaries x {a.seeds} seeds (from {cfg.seed}) x "
            f"{len(a.methods)} methods on a {cfg.env.rows}x{cfg.env.cols} {cfg.env.kind}; "
            f"true reward on {cfg.features.resolved_true_kind(cfg.env)}; mean ± std over "
            f"seeds; {result.seconds:.0f} s.")
    parts = [head,
             "## SCC of true and recovered rewards\n\n" + result.tables["scc"],
             "## PCC\n\n" + result.tables["pcc"]]
    if result.failures:
        lines = [f"- {f['feature_set']} / {f['adversary']} / seed {f['seed']}: "
                 f"{f['error'].splitlines()[0]}" for f in result.failures]
        parts.append(f"## Failed cells ({len(lines)})\n\n" + "\n".join(lines))
    return "\n\n".join(parts) + "\n"
