"""The ``irl`` job: one experiment from a config (``neural-samm irl --config FILE``).

Trains the expert of ``adversary.kind`` (``expert.solver``) and records its believed feature
expectations (``demos``), or, with ``demos.source: models/<name>``, starts from a shipped
deep expert's recorded demonstrations and adversary kernel; then runs ``irl.method`` and
writes the run directory: ``config.yaml``,
``metrics.json`` (scc, pcc, evd, evd_clean, feature_gap, iterations, expert_value,
learner_value, method, adversary, ...; on a family layout also ``layout`` and the transfer
metrics of :mod:`.transfer`), ``history.json`` (per iteration: w, margin, distance, mu~) and
TensorBoard events (``tb/``). On a family env the run is on ``layouts.index`` (default: the
first layout of ``layouts.use``).

``demos.source`` is checked as ``neural-samm evaluate --model`` checks it
(:func:`~.model_dir.check_model_dir`) before anything runs. ``env.gamma: 0`` is refused
(:func:`require_discount`): every policy then has the feature expectations of the initial
distribution, so the demonstrations say nothing about the reward.
"""

from __future__ import annotations

import os
from pathlib import Path

from tqdm import tqdm

from ..config import ConfigError, DemosConfig, ExperimentConfig, dump_config
from ..dashboards import RunWriter
from .build import build_problem, single_threaded
from .io import write_json
from .model_dir import check_model_dir
from .pipeline import Outcome, expert_from_model, run_experiment, run_method, with_transfer

__all__ = ["require_discount", "require_reward_settings", "run_irl"]


def require_reward_settings(cfg: ExperimentConfig, kinds, where: str) -> None:
    """Refuse adversary ``kinds`` (the ones the job runs, named by ``where``:
    ``adversary.kind``, ``reproduce.adversaries``, ``ablate.adversaries``) that cannot be
    paid the config's ``env.reward_on`` (their class's ``reward_settings``; the learned
    adversary: the true state's reward only), naming ``env.reward_on``, before anything
    runs (it was a ValueError when the adversary was built, or a failed cell after the
    others). CartPole has no ``reward_on``."""
    from ..registry import ADVERSARIES

    if cfg.env.kind == "cartpole":
        return
    problems = []
    for kind in dict.fromkeys(kinds):
        settings = getattr(ADVERSARIES[kind], "reward_settings", None)
        if settings and cfg.env.reward_on not in settings:
            problems.append(f"env.reward_on: {cfg.env.reward_on!r}, but the {kind} adversary "
                            f"({where}) is paid the reward of {' or '.join(sorted(settings))} "
                            f"only: set env.reward_on: {sorted(settings)[0]} or choose another "
                            "kind")
    if problems:
        raise ConfigError(problems, cfg.name)


def require_discount(cfg: ExperimentConfig) -> None:
    """Refuse ``env.gamma: 0`` in the IRL jobs (irl, reproduce, ablate; module docs)."""
    if cfg.env.gamma == 0:
        raise ConfigError(["env.gamma: 0 gives every policy the feature expectations of the "
                           "initial distribution, so IRL has nothing to recover; give "
                           "0 < gamma < 1"], cfg.name)


def run_irl(cfg: ExperimentConfig, out_dir: str | os.PathLike, *, progress: bool = True
            ) -> Outcome:
    """Run one IRL experiment and write its run directory (see the module docs)."""
    require_discount(cfg)
    require_reward_settings(cfg, [cfg.adversary.kind], "adversary.kind")
    if cfg.demos.source is not None:
        check_model_dir(cfg.demos.source, flag="demos.source")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dump_config(cfg, out / "config.yaml")
    problem = build_problem(cfg)
    names = problem.feature_map.names
    bar = tqdm(total=cfg.irl.iterations, desc=f"{cfg.irl.method}/{cfg.adversary.kind}",
               unit="it", disable=not progress)
    with RunWriter(out / "tb") as writer:
        def on_iteration(it) -> None:
            writer.scalars("irl", {"distance": it.distance, "margin": it.margin,
                                   "inner_value": it.inner_value}, it.index)
            if it.w is not None:
                writer.scalars("irl/w", dict(zip(names, it.w.tolist(), strict=True)), it.index)
                bar.update()
                bar.set_postfix(distance=f"{it.distance:.4f}")

        if cfg.demos.source is not None:  # a shipped expert: its demonstrations and adversary
            expert, mu_E = expert_from_model(cfg, problem, cfg.demos.source)
            with single_threaded():
                outcome = run_method(problem, expert, mu_E, cfg.irl.method, cfg.irl,
                                     DemosConfig(exact=True), seed=cfg.seed,
                                     progress=on_iteration)
        else:
            outcome = run_experiment(problem, cfg.adversary.kind, cfg.irl.method, cfg.irl,
                                     cfg.demos, seed=cfg.seed, expert_solver=cfg.expert.solver,
                                     progress=on_iteration)
        outcome = with_transfer(cfg, problem, outcome)
        bar.close()
        writer.heatmaps("reward", {"true": problem.true_reward,
                                   "recovered": outcome.recovered_reward},
                        problem.grid.rows, problem.grid.cols)
        writer.hparams({"adversary": cfg.adversary.kind, "method": cfg.irl.method,
                        "seed": cfg.seed, "qp": cfg.irl.qp, "select": cfg.irl.select,
                        "inner": cfg.irl.inner, "reward_on": cfg.env.reward_on},
                       {"scc": outcome.scc, "pcc": outcome.pcc,
                        "feature_gap": outcome.feature_gap})
    write_json(out / "metrics.json", outcome.metrics())
    write_json(out / "history.json", [
        {"iteration": it.index, "w": None if it.w is None else it.w.tolist(),
         "margin": it.margin, "distance": it.distance, "believed_mu": it.believed_mu.tolist(),
         "actual_mu": it.actual_mu.tolist(), "inner_value": it.inner_value}
        for it in outcome.result.history])
    return outcome
