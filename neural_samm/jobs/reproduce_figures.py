"""The figures of the paper reproduction (``neural-samm reproduce``, ``make demo``).

Written to ``<run>/figures`` and, as the same images, to TensorBoard under ``tb/figures``:

- ``table1b_scc.png``, ``table1b_pcc.png``: Table 1b as bars (mean and one std over seeds,
  exact expectations), a group per adversary and a bar per method;
- ``reward_maps.png``: true vs recovered reward of SAMM-IRL (the config's first seed), one
  row per adversary, goal and danger cells marked;
- ``convergence.png``: the IRL loop's distance ||mu~_E - mu~|| per iteration (Algorithm 3's
  stopping quantity; an MCE method's optimiser steps), a panel per method and a line per
  adversary;
- ``visitation.png``: the expert's and SAMM-IRL's learner's discounted state visitation
  under the expert's adversary (true states, one logarithmic colour scale per row), one
  row per adversary.

The numbers come from the cells (:func:`figure_inputs` keeps what a figure needs of a run in
``cells.json``); the drawing is :mod:`neural_samm.dashboards.figures`.
"""

from __future__ import annotations

from pathlib import Path

from ..config import ExperimentConfig
from ..dashboards import RunWriter
from ..dashboards.figures import MapPanel, convergence_curves, metric_bars, reward_maps
from ..samdp import occupancy
from .build import Problem
from .pipeline import Outcome

__all__ = ["figure_inputs", "write_figures"]


def figure_inputs(problem: Problem, outcome: Outcome) -> dict:
    """What the figures need of one run: the recovered reward, the distance per iteration
    and both policies' state visitation under the expert's adversary."""
    samdp, kernel = problem.samdp, outcome.expert.kernel
    return {"recovered_reward": outcome.recovered_reward.tolist(),
            "distance": [float(it.distance) for it in outcome.result.history],
            "expert_visits": occupancy(samdp, outcome.expert.result.policy, kernel).tolist(),
            "learner_visits": occupancy(samdp, outcome.result.policy, kernel).tolist()}


def write_figures(cfg: ExperimentConfig, problem: Problem, cells: list[dict], out: Path
                  ) -> list[Path]:
    """Draw the figures of the module docs from the default-setting cells; returns their
    paths."""
    default = [c for c in cells if c["setting"] == "default"]
    adversaries = list(dict.fromkeys(c["adversary"] for c in default))
    methods = list(dict.fromkeys(c["method"] for c in default))
    folder = out / "figures"
    paths = []
    for metric in ("scc", "pcc"):
        values = {adv: {m: [c[metric] for c in default
                            if c["adversary"] == adv and c["method"] == m] for m in methods}
                  for adv in adversaries}
        paths.append(metric_bars(folder / f"table1b_{metric}.png", values,
                                 metric=metric.upper(),
                                 title=f"Table 1b, {metric.upper()} of true and recovered "
                                       f"rewards ({cfg.reproduce.seeds} seeds)"))
    first = [c for c in default if c["seed"] == cfg.seed]
    mapped = "samm" if "samm" in methods else methods[0]
    shown = [c for c in first if c["method"] == mapped]
    g = problem.grid
    marks = dict(rows=g.rows, cols=g.cols, goal=tuple(g.goal),
                 danger=[tuple(d) for d in g.danger])
    paths.append(reward_maps(folder / "reward_maps.png", [
        MapPanel(f"{c['adversary']} adversary, {mapped}, seed {c['seed']}",
                 problem.true_reward, c["recovered_reward"], **marks) for c in shown],
        suptitle="True vs recovered reward"))
    paths.append(convergence_curves(
        folder / "convergence.png",
        {m: {c["adversary"]: c["distance"] for c in first if c["method"] == m}
         for m in methods},
        ylabel="||mu~_E - mu~|| (believed)",
        title=f"IRL loop distance to the expert, seed {cfg.seed}"))
    paths.append(reward_maps(folder / "visitation.png", [
        MapPanel(f"{c['adversary']} adversary, seed {c['seed']}", c["expert_visits"],
                 c["learner_visits"], labels=("expert", f"learner ({mapped})"),
                 log_scale=True, shared_scale=True, **marks)
        for c in shown], suptitle="Discounted state visitation under the expert's adversary"))
    with RunWriter(out / "tb" / "figures") as writer:
        for path in paths:
            writer.figure(path.stem, path)
    return paths
