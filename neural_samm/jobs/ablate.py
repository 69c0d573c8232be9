"""The feature-ablation job (``neural-samm ablate``): which features does IRL need?

Every ``ablate.feature_sets`` x ``ablate.adversaries`` x ``ablate.seeds`` x layout cell
trains the expert of the adversary on the layout (its true reward stays on the config's own
``features.true_kind``, or the object rule of an objectworld), builds the learner's feature
map of the feature set (handcrafted, a subset, one-hot, or a learned encoder seeded with the
cell's seed, pretrained or trained jointly as the set says) and runs every method of
``ablate.methods`` (SAMM-IRL, Algorithm 3; Max-Margin IRL, Algorithm 1) on it; the
recovered reward is scored by SCC/PCC against the true one and by its expected value
difference (``evd``, ``evd_clean``). The layout axis is the config's one layout, or, on a
family env, every layout of ``layouts.use`` (``report`` by default; ``tune`` to choose
settings), each also scored on the next layout of its role (``transfer_scc``,
``transfer_evd``; :mod:`.transfer`). Encoders pretrained across layouts learn on the tune
layouts only, once per feature set and seed, before the cells run (``encoders/``).

Cells run in parallel (:func:`~neural_samm.jobs.pool.run_cells`: a process pool, default
one worker per core, or Ray), each on one torch thread. A cell that fails is reported with
its error in ``failures.json`` and in the tables; the others still finish. The run
directory gets ``config.yaml``, ``summary.json`` (feature set -> method -> adversary ->
mean/std of every metric over seeds and layouts), ``summary.csv`` and ``results.md`` (the
tables), ``cells.json`` (every run), ``figures/`` (PNG: each metric per feature set and
adversary with error bars; true vs recovered reward maps of each feature set's best and
worst layout) and TensorBoard events under ``tb/<feature set>/<adversary>/<method>/
[layout<i>/]seed<k>``: per-iteration distance and margin, true and recovered reward
heatmaps, and an HParams row (the feature set's settings, adversary, method, seed, layout;
final metrics) so the HParams dashboard compares cells. While the sweep runs, every finished
cell is appended to ``cells.partial.jsonl`` (one JSON line each, flushed), so a sweep that is
killed keeps what it finished (in the job's ``.<name>.partial-*`` sibling when it ran from
the CLI); the file is removed when ``cells.json`` is written.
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
from ..dashboards.figures import MapPanel, metric_bars, reward_maps
from ..eval import format_markdown
from ..features import make_features
from .build import (
    build_problem,
    layout_grid,
    require_own_expert,
    run_device,
    single_threaded,
)
from .encoders import ENCODER_CACHE_ENV, cross_layout_encoder
from .experts import Expert, train_expert
from .io import append_json_line, atomic_write_text, write_json
from .irl import require_reward_settings
from .pipeline import Outcome, expert_feature_expectations, run_method, with_transfer
from .pool import run_cells
from .reproduce import cell_reason
from .transfer import TRANSFER_KEYS

__all__ = ["AblateResult", "ablate", "cell_config", "format_ablation_report",
           "format_failures"]

METRICS = ("scc", "pcc", "evd", "evd_clean", "feature_gap", "expert_value", "learner_value")
#: the metrics summarised over seeds and layouts (tables, figures, summary.json)
SUMMARY_METRICS = ("scc", "pcc", "evd", "evd_clean", *TRANSFER_KEYS)
#: finished cells of a running sweep, one JSON line each (module docs)
PARTIAL_CELLS = "cells.partial.jsonl"
TABLES = {"scc": "SCC of true and recovered rewards", "pcc": "PCC",
          "evd": "EVD under the expert's adversary (normalised; lower is better)",
          "evd_clean": "EVD clean",
          "transfer_scc": "Transfer SCC (the weights on the next layout of the same role)",
          "transfer_evd": "Transfer EVD"}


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
    key = (cfg.env, cfg.layouts, problem.layout, cfg.true_weights,
           cfg.features.resolved_true_kind(cfg.env), adversary, seed, cfg.expert.solver)
    if key not in _EXPERTS:
        _EXPERTS[key] = train_expert(problem, adversary, seed=seed, solver=cfg.expert.solver)
    return _EXPERTS[key]


def _hparams(name: str, cfg: ExperimentConfig, outcome: Outcome) -> dict:
    f = cfg.features
    out = {"feature_set": name, "kind": f.kind, "adversary": outcome.adversary,
           "method": outcome.method, "seed": outcome.seed,
           "layout": -1 if outcome.layout is None else outcome.layout}
    if f.learned:
        out.update(encoder=f.encoder, obs=f.observation, dim=f.dim,
                   spectral_norm=f.spectral_norm, pretrain=f.pretrain,
                   pretrain_on=f.pretrained_on, joint=f.joint)
    return out


def _log(out_dir: str, name: str, cfg: ExperimentConfig, problem, outcome: Outcome) -> None:
    log_dir = Path(out_dir) / "tb" / name.replace("/", "_") / outcome.adversary / outcome.method
    if outcome.layout is not None:
        log_dir = log_dir / f"layout{outcome.layout}"
    log_dir = log_dir / f"seed{outcome.seed}"
    with RunWriter(log_dir) as writer:
        for it in outcome.result.history:
            writer.scalars("irl", {"distance": it.distance, "margin": it.margin}, it.index)
        writer.heatmaps("reward", {"true": problem.true_reward,
                                   "recovered": outcome.recovered_reward},
                        problem.grid.rows, problem.grid.cols)
        writer.hparams(_hparams(name, cfg, outcome),
                       {**{m: getattr(outcome, m) for m in METRICS},
                        **{k: v for k, v in outcome.transfer.items() if k in TRANSFER_KEYS}})


def _cell(cfg: ExperimentConfig, name: str, adversary: str, seed: int, layout: int | None,
          out_dir: str) -> list[dict]:
    """Every method for one (feature set, adversary, seed, layout); runs in a worker, on
    one torch thread."""
    with single_threaded():
        problem = build_problem(cfg, seed=seed, layout=layout)
        expert = _expert(cfg, problem, adversary, seed)
        mu_E = expert_feature_expectations(problem, expert, cfg.demos, seed=seed)
        records = []
        for method in cfg.ablate.methods:
            t0 = time.perf_counter()
            outcome = run_method(problem, expert, mu_E, method, cfg.irl, cfg.demos, seed=seed)
            outcome = with_transfer(cfg, problem, outcome)
            _log(out_dir, name, cfg, problem, outcome)
            records.append({"feature_set": name, "adversary": adversary, "method": method,
                            "seed": seed, "layout": layout,
                            **{m: getattr(outcome, m) for m in METRICS}, **outcome.transfer,
                            "iterations": outcome.result.iterations,
                            "num_features": int(problem.features.shape[1]),
                            "seconds": time.perf_counter() - t0,
                            "_maps": _map(problem, outcome)})
    return records


def _map(problem, outcome: Outcome) -> dict:
    """What a reward-map figure needs of a cell (not written to cells.json)."""
    g = problem.grid
    return {"true": problem.true_reward.tolist(), "recovered": outcome.recovered_reward.tolist(),
            "rows": g.rows, "cols": g.cols, "goal": tuple(g.goal),
            "danger": [tuple(d) for d in g.danger],
            "objects": [tuple(o[:2]) for o in getattr(g, "objects", ())]}


def _layouts(cfg: ExperimentConfig) -> list[int | None]:
    """The layout axis: the env's one layout, or every layout of ``layouts.use``."""
    return list(cfg.layouts.indices()) if cfg.env.is_family else [None]


def _pretrain_encoders(cfg: ExperimentConfig, out: Path, *, workers: int | None,
                       backend: str, progress: bool) -> None:
    """Train every encoder the cells share (pretrained across the family's pretrain
    layouts) once, in parallel, into ``out/encoders``; the cells load them from there (an
    encoder that cannot be trained fails its cells, with the error)."""
    todo = [(cell_config(cfg, fs), seed, str(out / "encoders"))
            for fs in cfg.ablate.feature_sets
            if fs.features.learned and fs.features.pretrained_on == "family"
            for seed in range(cfg.seed, cfg.seed + cfg.ablate.seeds)]
    if not todo:
        return
    run_cells(_pretrain_one, todo, workers=workers, backend=backend,
              desc="pretrain encoders", progress=progress, device=run_device(cfg))


def _pretrain_one(cfg: ExperimentConfig, seed: int, folder: str) -> None:
    with single_threaded():
        cross_layout_encoder(cfg, seed=seed, cache_dir=folder, device=run_device(cfg))


def _check_feature_sets(cfg: ExperimentConfig) -> None:
    """Fail before any cell runs on a feature set the library cannot build (a bad name in
    a subset, a config that does not validate with the truth kept)."""
    grid = layout_grid(cfg, _layouts(cfg)[0])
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
    """feature set -> method -> adversary -> ``{<metric>_mean, <metric>_std, n, failed}``
    over seeds and layouts (NaN values, such as the transfer of features that do not
    transfer, are left out; ``<metric>_n`` counts the rest; a metric with no value has mean
    and std ``None``). Transfer metrics appear for family runs only."""
    metrics = summary_metrics(cfg)
    summary: dict = {}
    for fs in cfg.ablate.feature_sets:
        for method in cfg.ablate.methods:
            for adv in cfg.ablate.adversaries:
                runs = [c for c in cells if (c["feature_set"], c["method"], c["adversary"])
                        == (fs.name, method, adv)]
                entry: dict = {"n": len(runs),
                               "failed": sum((f["feature_set"], f["adversary"]) ==
                                             (fs.name, adv) for f in failures)}
                for metric in metrics:
                    vals = torch.tensor([r.get(metric, float("nan")) for r in runs],
                                        dtype=torch.float64)
                    vals = vals[~torch.isnan(vals)]
                    entry[f"{metric}_mean"] = float(vals.mean()) if len(vals) else None
                    entry[f"{metric}_std"] = (float(vals.std()) if len(vals) > 1
                                              else 0.0 if len(vals) else None)
                    entry[f"{metric}_n"] = len(vals)
                summary.setdefault(fs.name, {}).setdefault(method, {})[adv] = entry
    return summary


def summary_metrics(cfg: ExperimentConfig) -> tuple[str, ...]:
    """The metrics a run summarises: transfer ones only on a family env with transfer."""
    if cfg.env.is_family and cfg.layouts.transfer:
        return SUMMARY_METRICS
    return tuple(m for m in SUMMARY_METRICS if m not in TRANSFER_KEYS)


def _table(cfg: ExperimentConfig, summary: dict, metric: str) -> str:
    rows = []
    for fs in cfg.ablate.feature_sets:
        for method in cfg.ablate.methods:
            row = {"feature set": fs.name, "method": method}
            for adv in cfg.ablate.adversaries:
                e = summary[fs.name][method][adv]
                if e["n"] == 0:
                    text = "-"
                elif e[f"{metric}_n"] == 0:
                    text = "n/a"  # e.g. features that do not transfer
                else:  # EVDs are small fractions of the optimal value: more digits
                    digits = 4 if "evd" in metric else 2
                    text = f"{e[f'{metric}_mean']:.{digits}f} ± {e[f'{metric}_std']:.{digits}f}"
                row[adv] = text + (f" ({e['failed']} failed)" if e["failed"] else "")
            rows.append(row)
    return format_markdown(rows)


def _csv(cfg: ExperimentConfig, summary: dict) -> str:
    buf = io.StringIO()
    stats = [f"{m}_{s}" for m in summary_metrics(cfg) for s in ("mean", "std", "n")]
    fields = ["feature_set", "method", "adversary", *stats, "n", "failed"]
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for fs, by_method in summary.items():
        for method, by_adv in by_method.items():
            for adv, e in by_adv.items():
                writer.writerow({"feature_set": fs, "method": method, "adversary": adv,
                                 **{k: e[k] for k in fields[3:]}})
    return buf.getvalue()


def _figures(cfg: ExperimentConfig, cells: list[dict], out: Path) -> list[Path]:
    """The PNG figures of the run (see the module docs); returns their paths. With several
    methods, the bar charts group by (feature set, method) and each method gets its own
    reward maps (``rewards_<set>_<method>.png``)."""
    paths = []
    methods = cfg.ablate.methods
    several = len(methods) > 1
    label = (lambda fs, m: f"{fs} ({m})") if several else (lambda fs, m: fs)
    for metric in [m for m in ("scc", "evd", "transfer_scc", "transfer_evd")
                   if m in summary_metrics(cfg)]:
        values = {label(fs.name, method):
                  {adv: [c.get(metric, float("nan")) for c in cells
                         if (c["feature_set"], c["method"], c["adversary"])
                         == (fs.name, method, adv)]
                   for adv in cfg.ablate.adversaries}
                  for fs in cfg.ablate.feature_sets for method in methods}
        shown = ", ".join(methods) if several else methods[0]
        paths.append(metric_bars(out / "figures" / f"{metric}.png", values, metric=metric,
                                 title=f"{metric} per feature set ({shown}; mean ± std over "
                                       "seeds and layouts)"))
    for fs in cfg.ablate.feature_sets:
        for method in methods:
            runs = [c for c in cells if c["feature_set"] == fs.name and c["method"] == method
                    and c["scc"] == c["scc"]]
            if not runs:
                continue
            best, worst = max(runs, key=lambda c: c["scc"]), min(runs, key=lambda c: c["scc"])
            panels = []
            for which, c in (("best", best), ("worst", worst)):
                m = c["_maps"]
                where = "" if c["layout"] is None else f"layout {c['layout']}, "
                panels.append(MapPanel(f"{which} ({where}{c['adversary']}, seed {c['seed']}, "
                                       f"SCC {c['scc']:.2f})", torch.tensor(m["true"]),
                                       torch.tensor(m["recovered"]), m["rows"], m["cols"],
                                       goal=m["goal"], danger=m["danger"],
                                       objects=m["objects"]))
            safe = fs.name.replace("/", "_").replace("[", "(").replace("]", ")")
            name = f"rewards_{safe}_{method}.png" if several else f"rewards_{safe}.png"
            paths.append(reward_maps(out / "figures" / name, panels,
                                     suptitle=f"{fs.name} ({method})"))
    return paths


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
    require_reward_settings(cfg, cfg.ablate.adversaries, "ablate.adversaries")
    require_own_expert(cfg, "ablate")
    t0 = time.perf_counter()
    _check_feature_sets(cfg)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dump_config(cfg, out / "config.yaml")
    # layout-major, then seed: a sweep stopped early holds every seed, feature set and
    # adversary of the layouts it finished, a comparison on fewer layouts
    jobs = [(cell_config(cfg, fs), fs.name, adv, seed, layout, str(out))
            for layout in _layouts(cfg)
            for seed in range(cfg.seed, cfg.seed + cfg.ablate.seeds)
            for fs in cfg.ablate.feature_sets for adv in cfg.ablate.adversaries]
    before = os.environ.get(ENCODER_CACHE_ENV)
    os.environ[ENCODER_CACHE_ENV] = str(out / "encoders")  # for the cells (and Ray's)
    try:
        _pretrain_encoders(cfg, out, workers=workers, backend=backend, progress=progress)
        partial = out / PARTIAL_CELLS

        def keep(res) -> None:  # a killed sweep keeps what it finished
            for rec in res.value if res.ok else ():
                append_json_line(partial, {k: v for k, v in rec.items() if k != "_maps"})

        results = run_cells(_cell, jobs, workers=workers, backend=backend, desc="ablate",
                            progress=progress, on_done=keep, device=run_device(cfg))
    finally:
        if before is None:
            os.environ.pop(ENCODER_CACHE_ENV, None)
        else:
            os.environ[ENCODER_CACHE_ENV] = before
    cells = [rec for r in results if r.ok for rec in r.value]
    failures = [{"feature_set": r.args[1], "adversary": r.args[2], "seed": r.args[3],
                 "layout": r.args[4], "error": r.error} for r in results if not r.ok]
    summary = _summary(cfg, cells, failures)
    tables = {m: _table(cfg, summary, m) for m in TABLES if m in summary_metrics(cfg)}
    _figures(cfg, cells, out)
    cells = [{k: v for k, v in c.items() if k != "_maps"} for c in cells]
    write_json(out / "summary.json", summary)
    write_json(out / "cells.json", cells)
    (out / PARTIAL_CELLS).unlink(missing_ok=True)
    if failures:
        write_json(out / "failures.json", failures)
    atomic_write_text(out / "summary.csv", _csv(cfg, summary))
    result = AblateResult(out_dir=out, summary=summary, cells=cells, failures=failures,
                          tables=tables, seconds=time.perf_counter() - t0)
    atomic_write_text(out / "results.md", format_ablation_report(cfg, result))
    return result


def format_ablation_report(cfg: ExperimentConfig, result: AblateResult) -> str:
    """The ablation's tables (and its failed cells) as Markdown."""
    a = cfg.ablate
    if cfg.env.is_family:
        lo, hi = getattr(cfg.layouts, cfg.layouts.use)
        world = (f"{hi - lo} {cfg.layouts.use} layouts [{lo}, {hi}) of a {cfg.env.kind} "
                 f"({cfg.layouts.family_spec(cfg.env.world)})")
    else:
        world = f"a {cfg.env.rows}x{cfg.env.cols} {cfg.env.kind}"
    head = (f"# Feature ablation: {cfg.name}\n\n{len(a.feature_sets)} feature sets x "
            f"{len(a.adversaries)} adversaries x {a.seeds} seeds (from {cfg.seed}) x "
            f"{len(a.methods)} methods on {world}; true reward on "
            f"{cfg.features.resolved_true_kind(cfg.env)}; mean ± std over seeds and layouts; "
            f"{result.seconds:.0f} s.")
    if cfg.env.is_family and cfg.layouts.transfer:
        head += (" Transfer: the recovered weights read through the features of the next "
                 "layout of the same role; n/a where the features do not transfer (one-hot "
                 "cells, RBF positions, encoders tied to one layout).")
    parts = [head, *(f"## {TABLES[m]}\n\n{t}" for m, t in result.tables.items())]
    if result.failures:
        lines = [f"- {_cell_name(f)}: {cell_reason(f['error'])}" for f in result.failures]
        parts.append(f"## Failed cells ({len(lines)})\n\n" + "\n".join(lines))
    return "\n\n".join(parts) + "\n"


def _cell_name(failure: dict) -> str:
    return (f"{failure['feature_set']} / {failure['adversary']} / seed {failure['seed']}"
            + ("" if failure.get("layout") is None else f" / layout {failure['layout']}"))


def format_failures(result: AblateResult, out: str | os.PathLike) -> str:
    """One line: how many cells failed, the first one's reason, where the rest are."""
    first = result.failures[0]
    return (f"{len(result.failures)} cell(s) failed; the first ({_cell_name(first)}): "
            f"{cell_reason(first['error'])} (all of them: {Path(out) / 'failures.json'})")
