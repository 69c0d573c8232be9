"""The paper reproduction: Tables 1a, 1b and 2 on the 5 x 5 grid (``neural-samm reproduce``).

For every adversary of ``reproduce.adversaries`` and seed, the job trains the expert in the
learner's own model (:func:`~neural_samm.jobs.experts.train_expert`), gives its believed
feature expectations to every method of ``reproduce.methods`` and every SAMM-IRL variant of
``reproduce.variants`` (:func:`method_runs`; by default ``samm_as_written``, the paper's
Algorithm 3 as written: ``irl.qp=max_margin``, ``irl.select=last``) in two settings:

- ``default``: the config's ``demos`` (exact expectations unless configured otherwise);
- ``sampled``: ``reproduce.sampled_episodes`` demonstrations of
  ``reproduce.sampled_max_steps`` steps (the paper's Table 3 sizes), the learner's
  expectations sampled the same way;

and evaluates the recovered reward (PCC/SCC over states, Table 1b). A run's method key
(``method`` in ``cells.json``, the method level of the summaries) is the method's name or,
for a variant, ``samm_<variant>``; every cell also records its ``qp`` and ``select``. The
run directory gets
``config.yaml``, ``summary.json`` (default setting), ``summary_sampled.json``,
``cells.json`` (every run's metrics), ``results.md`` (all tables), ``figures/*.png``
(:mod:`.reproduce_figures`) and TensorBoard events
under ``tb/<setting>/<adversary>/<method key>/seed<k>`` (per-iteration margin, distance, w
and theorem diagnostics; true and recovered reward heatmaps; hparams).
"""

from __future__ import annotations

import math
import os
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from ..config import DemosConfig, ExperimentConfig, IRLConfig, dump_config
from ..config.jobs import REPRODUCE_VARIANTS
from ..dashboards import RunWriter
from ..eval import (
    diagnostics_row,
    feature_matching_table,
    format_markdown,
    iteration_bound,
    perturbation_radius,
    policy_metrics,
    table2,
)
from ..eval.theory import VACUOUS_RATIO, is_vacuous, largest_feature_gap, vacuity_ratio
from ..rl import value_iteration
from ..samdp import feature_expectations
from .build import Problem, build_problem, require_own_expert, run_device
from .experts import train_expert
from .io import write_json
from .irl import require_reward_settings
from .pipeline import Outcome, expert_feature_expectations, run_method
from .pool import run_cells
from .reproduce_figures import figure_inputs, write_figures

__all__ = ["METHOD_LABELS", "PAPER_TABLE_1B", "MethodRun", "ReproduceResult", "cell_reason",
           "method_runs", "reproduce"]

#: The paper's Table 1b: metric -> adversary -> method -> (mean, std).
PAPER_TABLE_1B = {
    "scc": {"uniform": {"max_margin": (0.48, 0.19), "samm": (0.91, 0.12)},
            "rs": {"max_margin": (0.23, 0.07), "samm": (0.84, 0.12)},
            "critic": {"max_margin": (0.52, 0.21), "samm": (0.78, 0.18)}},
    "pcc": {"uniform": {"max_margin": (0.65, 0.13), "samm": (0.90, 0.09)},
            "rs": {"max_margin": (0.38, 0.13), "samm": (0.83, 0.16)},
            "critic": {"max_margin": (0.62, 0.15), "samm": (0.77, 0.17)}},
}
SETTINGS = ("default", "sampled")
#: Table headers of the method keys that are not a method's own name.
METHOD_LABELS = {"samm_as_written": "samm (Alg. 3 as written)"}


@dataclass(frozen=True)
class MethodRun:
    """One method of the reproduction: ``key`` names it in the cells, summaries and tables;
    ``method`` (an ``irl.method``) runs with ``irl``."""

    key: str
    method: str
    irl: IRLConfig

    @property
    def label(self) -> str:
        return METHOD_LABELS.get(self.key, self.key)


def method_runs(cfg: ExperimentConfig) -> list[MethodRun]:
    """The methods of a reproduction: each of ``reproduce.methods`` with the config's
    ``irl``, and each of ``reproduce.variants`` as SAMM-IRL with the variant's ``irl`` keys
    (:data:`~neural_samm.config.jobs.REPRODUCE_VARIANTS`), listed right after ``samm`` (last
    when ``samm`` is not among the methods)."""
    runs = [MethodRun(m, m, cfg.irl) for m in cfg.reproduce.methods]
    variants = [MethodRun(f"samm_{v}", "samm",
                          IRLConfig.model_validate({**cfg.irl.model_dump(),
                                                    **REPRODUCE_VARIANTS[v]}))
                for v in cfg.reproduce.variants]
    at = next((i + 1 for i, r in enumerate(runs) if r.key == "samm"), len(runs))
    return runs[:at] + variants + runs[at:]


@dataclass(frozen=True)
class ReproduceResult:
    """What the reproduction measured.

    Attributes:
        out_dir: the run directory.
        summaries: setting -> ``{adversary: {method: {scc_mean, scc_std, pcc_mean, pcc_std,
            n}}}``.
        cells: every run's metrics (a list of dicts).
        tables: Markdown of every table, by name.
        seconds: wall time.
        figures: the PNGs written under ``out_dir/figures``
            (:mod:`~neural_samm.jobs.reproduce_figures`).
    """

    out_dir: Path
    summaries: dict
    cells: list
    tables: dict
    seconds: float
    figures: tuple[Path, ...] = ()


def _settings(cfg: ExperimentConfig) -> dict[str, DemosConfig]:
    rep = cfg.reproduce
    return {"default": cfg.demos,
            "sampled": DemosConfig(exact=False, episodes=rep.sampled_episodes,
                                   max_steps=rep.sampled_max_steps)}


def _log_run(out_dir: Path, setting: str, problem: Problem, outcome: Outcome,
             run: MethodRun) -> tuple[list, dict]:
    """TensorBoard events of one run; returns its per-iteration theorem diagnostics and the
    trivial bounds they are judged against (:func:`largest_feature_gap`)."""
    samdp, grid = problem.samdp, problem.grid
    k, gamma = problem.features.shape[1], samdp.gamma
    lipschitz = problem.feature_map.lipschitz_bound() or float("nan")
    delta = perturbation_radius(samdp, outcome.expert.kernel, grid.coords())
    hist = outcome.result.history
    rows = []
    log_dir = out_dir / "tb" / setting / outcome.adversary / run.key / f"seed{outcome.seed}"
    with RunWriter(log_dir) as writer:
        for i, it in enumerate(hist):
            scalars = {"distance": it.distance, "margin": it.margin,
                       "inner_value": it.inner_value}
            writer.scalars("irl", scalars, it.index)
            if it.w is not None:
                writer.scalars("irl/w", dict(zip(problem.feature_map.names, it.w.tolist(),
                                                 strict=True)), it.index)
            if i + 1 < len(hist):
                row = diagnostics_row(k, gamma, outcome.expert_mu, it.believed_mu,
                                      hist[i + 1].believed_mu, lipschitz, delta, it.actual_mu,
                                      it.believed_mu)
                rows.append(row)
                writer.scalars("theory", {key: float(v) for key, v in row.items()}, it.index)
        writer.heatmaps("reward", {"true": problem.true_reward,
                                   "recovered": outcome.recovered_reward},
                        grid.rows, grid.cols)
        writer.hparams({"setting": setting, "adversary": outcome.adversary,
                        "method": run.key, "seed": outcome.seed, "qp": run.irl.qp,
                        "select": run.irl.select, "inner": run.irl.inner,
                        "reward_on": problem.reward_on},
                       {"scc": outcome.scc, "pcc": outcome.pcc,
                        "feature_gap": outcome.feature_gap})
    trivial = {"max_possible_believed_gap": largest_feature_gap(samdp, problem.features,
                                                                outcome.expert.kernel),
               "max_possible_gap": largest_feature_gap(samdp, problem.features)}
    return rows, trivial


def _cell(cfg: ExperimentConfig, adversary: str, seed: int, out_dir: str) -> list[dict]:
    """Every method and setting for one (adversary, seed); runs in a worker process."""
    torch.set_num_threads(1)
    problem = build_problem(cfg)
    expert = train_expert(problem, adversary, seed=seed, solver=cfg.expert.solver)
    records = []
    for setting, demos in _settings(cfg).items():
        mu_E = expert_feature_expectations(problem, expert, demos, seed=seed)
        for run in method_runs(cfg):
            t0 = time.perf_counter()
            # the paper's tables need no EVD (measured by irl and ablate): keep the demo fast
            outcome = run_method(problem, expert, mu_E, run.method, run.irl, demos, seed=seed,
                                 evd=False)
            diagnostics, trivial = _log_run(Path(out_dir), setting, problem, outcome, run)
            record = {"setting": setting, **outcome.metrics(), "method": run.key,
                      "qp": run.irl.qp, "select": run.irl.select,
                      "seconds": time.perf_counter() - t0}
            record["diagnostics"] = _summarise_diagnostics(diagnostics, trivial)
            if setting == "default":
                record.update(_table_inputs(problem, outcome, run.key, cfg))
                record.update(figure_inputs(problem, outcome))
            records.append(record)
    return records


def _summarise_diagnostics(rows: list[dict], trivial: dict) -> dict:
    if not rows:
        return {}
    ratios = [r["projection_ratio"] for r in rows if math.isfinite(r["projection_ratio"])]
    return {"max_projection_ratio": max(ratios) if ratios else float("nan"),
            "min_contraction_bound": min(r["contraction_bound"] for r in rows),
            "contraction_holds": all(bool(r["contraction_holds"]) for r in rows),
            "eps0": rows[0]["eps0"],
            "max_believed_gap": max(r["believed_gap"] for r in rows),
            "lemma1_holds": all(bool(r["lemma1_holds"]) for r in rows), **trivial}


def _table_inputs(problem: Problem, outcome: Outcome, key: str, cfg: ExperimentConfig) -> dict:
    """Table 1a (actual feature expectations) and Table 2 inputs of one default-setting run."""
    samdp, kernel = problem.samdp, outcome.expert.kernel
    expert_policy, learner_policy = outcome.expert.result.policy, outcome.result.policy
    mu_expert = feature_expectations(samdp, expert_policy, problem.features, kernel).actual
    mu_learner = feature_expectations(samdp, learner_policy, problem.features, kernel).actual
    out = {"actual_mu_expert": mu_expert.tolist(), "actual_mu_learner": mu_learner.tolist()}
    if outcome.adversary == cfg.reproduce.table2_adversary and key == "samm":
        goal = problem.grid.goal_state
        reopt = value_iteration(samdp, outcome.recovered_reward).policy
        expert_m = policy_metrics(samdp, expert_policy, problem.true_reward, goal)
        ref = dict(reference_policy=expert_policy)
        out["table2"] = table2(expert_m,
                               policy_metrics(samdp, learner_policy, problem.true_reward, goal,
                                              **ref),
                               policy_metrics(samdp, reopt, problem.true_reward, goal, **ref))
    return out


def _mean_std(values: list[float]) -> tuple[float, float]:
    vals = [v for v in values if v == v]
    if not vals:
        return float("nan"), float("nan")
    return statistics.fmean(vals), statistics.stdev(vals) if len(vals) > 1 else 0.0


def _summary(cells: list[dict], setting: str) -> dict:
    out: dict = {}
    for c in cells:
        if c["setting"] != setting:
            continue
        out.setdefault(c["adversary"], {}).setdefault(c["method"], []).append(c)
    summary = {}
    for adv, methods in out.items():
        summary[adv] = {}
        for method, runs in methods.items():
            scc_m, scc_s = _mean_std([r["scc"] for r in runs])
            pcc_m, pcc_s = _mean_std([r["pcc"] for r in runs])
            summary[adv][method] = {"scc_mean": scc_m, "scc_std": scc_s, "pcc_mean": pcc_m,
                                    "pcc_std": pcc_s, "n": len(runs)}
    return summary


def _table_1b(summary: dict, runs: list[MethodRun]) -> str:
    """Table 1b: a column per method run, the paper's beside each method the paper reports
    (a variant has no paper column of its own: the paper reports one SAMM-IRL)."""
    rows = []
    for metric in ("scc", "pcc"):
        for adv, by_method in summary.items():
            row = {"metric": metric.upper(), "adversary": adv}
            for run in runs:
                s = by_method.get(run.key)
                row[run.label] = "-" if s is None else (
                    f"{s[f'{metric}_mean']:.2f} ± {s[f'{metric}_std']:.2f}")
                if run.key in PAPER_TABLE_1B[metric]["uniform"]:
                    paper = PAPER_TABLE_1B[metric].get(adv, {}).get(run.key)
                    row[f"paper {run.key}"] = ("-" if paper is None
                                               else f"{paper[0]:.2f} ± {paper[1]:.2f}")
            rows.append(row)
    return format_markdown(rows)


def _table_1a(cells: list[dict], names, true_w) -> str:
    parts = []
    for adv in dict.fromkeys(c["adversary"] for c in cells):
        runs = [c for c in cells if c["setting"] == "default" and c["adversary"] == adv
                and c["method"] == "samm"]
        if not runs:
            continue
        means = {key: torch.tensor([r[key] for r in runs], dtype=torch.float64).mean(0)
                 for key in ("actual_mu_expert", "actual_mu_learner", "w")}
        rows = feature_matching_table(names, means["actual_mu_expert"],
                                      means["actual_mu_learner"], true_w, means["w"])
        parts.append(f"**{adv}** (SAMM-IRL, mean of {len(runs)} seeds)\n\n"
                     + format_markdown(rows))
    return "\n\n".join(parts)


def _table_diagnostics(cells: list[dict], k: int, gamma: float) -> str:
    """Per run: Theorem 3's contraction (Eq. 28), Lemma 1 (Eq. 13), Theorem 4 (Eq. 47).

    Theorem 4 bounds the iterations needed to reach ||mu_E - mu|| <= eps in *actual*
    feature expectations; it is finite only for eps > 2 eps0, so at the measured final gap
    it is usually infinite (the bound is vacuous on this grid).
    """
    rows = []
    for c in cells:
        d = c.get("diagnostics") or {}
        if c["setting"] != "default" or c["method"] != "samm" or not d:
            continue
        actual_gap = float(torch.tensor(c["actual_mu_expert"]).sub(
            torch.tensor(c["actual_mu_learner"])).norm())
        bound = iteration_bound(k, gamma, max(actual_gap, 1e-12), d["eps0"])
        rows.append({"adversary": c["adversary"], "seed": c["seed"],
                     "max ratio (Eq. 28)": d["max_projection_ratio"],
                     "min bound (Eq. 28)": d["min_contraction_bound"],
                     "Eq. 28 holds": d["contraction_holds"], "eps0 (Eq. 13)": d["eps0"],
                     "max ||mu - mu~||": d["max_believed_gap"],
                     "Lemma 1 holds": d["lemma1_holds"],
                     "final ||mu_E - mu|| (actual)": actual_gap,
                     "Thm 4 T at that eps (Eq. 47)": bound.explicit})
    return format_markdown(rows, floatfmt=".3f")


def _table_vacuity(cells: list[dict]) -> str:
    """Each bound of the diagnostics against its trivial maximum, where the bound is most
    informative over the default-setting SAMM-IRL runs (the smallest ratio); vacuous by
    :func:`~neural_samm.eval.theory.is_vacuous` (ratio >= ``VACUOUS_RATIO``).

    - Theorem 3 (Eq. 28): the contraction factor at the measured distances (its smallest
      over all iterations) against 1 (a projection is never farther than mu~^(i));
    - Lemma 1 (Eq. 13): eps0 against the largest ||mu - mu~|| the adversary's reach allows
      and against the largest over any two states (:func:`largest_feature_gap`);
    - Theorem 4 (Eq. 47): its floor 2 eps0 (targets eps <= 2 eps0 are out of its reach)
      against the largest ||mu_E - mu|| of any two policies.
    """
    runs = [c["diagnostics"] for c in cells if c["setting"] == "default"
            and c["method"] == "samm" and c.get("diagnostics")]
    if not runs:
        return ""
    bounds = [
        ("Theorem 3 (Eq. 28): contraction factor at the measured distances",
         lambda d: (d["min_contraction_bound"], 1.0)),
        ("Lemma 1 (Eq. 13): eps0 vs the largest ||mu - mu~|| within the adversary's reach",
         lambda d: (d["eps0"], d["max_possible_believed_gap"])),
        ("Lemma 1 (Eq. 13): eps0 vs the largest ||mu - mu~|| over any two states",
         lambda d: (d["eps0"], d["max_possible_gap"])),
        ("Theorem 4 (Eq. 47): its floor 2 eps0 vs the largest ||mu_E - mu||",
         lambda d: (2.0 * d["eps0"], d["max_possible_gap"])),
    ]
    rows = []
    for name, pick in bounds:
        bound, trivial = min((pick(d) for d in runs), key=lambda bt: vacuity_ratio(*bt))
        rows.append({"bound": name, "value": bound, "trivial maximum": trivial,
                     "ratio": vacuity_ratio(bound, trivial),
                     f"vacuous (ratio >= {VACUOUS_RATIO:g})": is_vacuous(bound, trivial)})
    return format_markdown(rows, floatfmt=".4f")


def cell_reason(error: str) -> str:
    """The reason a sweep cell failed (:class:`~.pool.CellResult`'s ``error``) as one line:
    ``ErrorType: message`` without the traceback, the message's lines joined."""
    head = error.split("\nTraceback (most recent call last):", 1)[0]
    return " ".join(line.strip() for line in head.splitlines() if line.strip())


def reproduce(cfg: ExperimentConfig, out_dir: str | os.PathLike, *, workers: int | None = None,
              progress: bool = True) -> ReproduceResult:
    """Run the reproduction grid (see the module docs) and write the run directory.

    Args:
        cfg: the experiment config (``configs/paper_gridworld.yaml``).
        out_dir: the run directory (created).
        workers: processes for the (adversary, seed) cells; default ``os.cpu_count()``;
            1 runs in this process.
        progress: show a progress bar.
    """
    require_reward_settings(cfg, cfg.reproduce.adversaries, "reproduce.adversaries")
    require_own_expert(cfg, "reproduce")
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dump_config(cfg, out / "config.yaml")
    jobs = [(cfg, adv, seed, str(out)) for adv in cfg.reproduce.adversaries
            for seed in range(cfg.seed, cfg.seed + cfg.reproduce.seeds)]
    results = run_cells(_cell, jobs, workers=workers, desc="reproduce", progress=progress,
                        device=run_device(cfg))
    failed = [r for r in results if not r.ok]
    if failed:
        _, adv, seed, _ = failed[0].args
        raise RuntimeError(f"{len(failed)} of {len(jobs)} reproduction cells failed; the "
                           f"first ({adv}, seed {seed}): {cell_reason(failed[0].error)}")
    cells: list[dict] = [record for r in results for record in r.value]
    summaries = {s: _summary(cells, s) for s in SETTINGS}
    problem = build_problem(cfg)
    names = problem.feature_map.names
    runs = method_runs(cfg)
    tables = {
        "table1b_default": _table_1b(summaries["default"], runs),
        "table1b_sampled": _table_1b(summaries["sampled"], runs),
        "table1a": _table_1a(cells, names, torch.tensor(cfg.true_weights)),
        "theory": _table_diagnostics(cells, len(names), cfg.env.gamma),
        "vacuity": _table_vacuity(cells),
    }
    t2 = next((c["table2"] for c in cells if "table2" in c and c["seed"] == cfg.seed), None)
    if t2 is not None:
        tables["table2"] = format_markdown(t2)
    write_json(out / "summary.json", summaries["default"])
    write_json(out / "summary_sampled.json", summaries["sampled"])
    write_json(out / "cells.json", cells)
    figures = tuple(write_figures(cfg, problem, cells, out))
    seconds = time.perf_counter() - t0
    result = ReproduceResult(out_dir=out, summaries=summaries, cells=cells, tables=tables,
                             seconds=seconds, figures=figures)
    (out / "results.md").write_text(format_report(cfg, result), encoding="utf-8")
    return result


def format_report(cfg: ExperimentConfig, result: ReproduceResult) -> str:
    """All tables of a reproduction as Markdown."""
    demos = "exact expectations" if cfg.demos.exact else (
        f"{cfg.demos.episodes} demonstrations x {cfg.demos.max_steps} steps")
    rep = cfg.reproduce
    variants = "".join(
        f"; {r.label}: SAMM-IRL with qp={r.irl.qp}, select={r.irl.select}"
        for r in method_runs(cfg) if r.key != r.method)
    sections = [
        f"# Reproduction: {cfg.name}\n\nSeeds {cfg.seed}..{cfg.seed + rep.seeds - 1}; "
        f"irl: qp={cfg.irl.qp}, select={cfg.irl.select}, inner={cfg.irl.inner}, "
        f"iterations={cfg.irl.iterations}{variants}; reward_on={cfg.env.reward_on}; "
        f"{result.seconds:.0f} s.",
        f"## Table 1b: correlation of true and recovered rewards ({demos})\n\n"
        + result.tables["table1b_default"],
        f"## Table 1b with sampled demonstrations ({rep.sampled_episodes} x "
        f"{rep.sampled_max_steps} steps)\n\n" + result.tables["table1b_sampled"],
        "## Table 1a / 4: feature expectation matching (actual, Eq. 10)\n\n"
        + result.tables["table1a"],
    ]
    if "table2" in result.tables:
        sections.append(f"## Table 2: expert vs observer, clean MDP ({rep.table2_adversary} "
                        "adversary)\n\n" + result.tables["table2"])
    sections.append("## Theorem diagnostics (SAMM-IRL, default setting)\n\n"
                    + result.tables["theory"])
    if result.tables.get("vacuity"):
        sections.append(
            "### How far the bounds are from vacuous\n\nEach bound against its trivial "
            "maximum (what holds for every policy and adversary: 1 for a contraction "
            "factor, max ||phi(s) - phi(o)|| / (1 - gamma) for a feature-expectation gap), "
            "where it is tightest over the runs above; a bound at least "
            f"{VACUOUS_RATIO:g} of its trivial maximum says next to nothing (vacuous).\n\n"
            + result.tables["vacuity"])
    if result.figures:
        sections.append("## Figures\n\n" + "\n".join(
            f"![{p.stem}](figures/{p.name})" for p in result.figures))
    return "\n\n".join(sections) + "\n"
