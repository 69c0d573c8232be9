"""Transfer: the weights recovered on one layout, scored on another layout of the family.

Many rewards explain one layout's behaviour; a reward that generalises still gives the right
behaviour on a layout it was not learned on. For a run on family layout ``i`` (role
``tune`` or ``report``), the transfer layout is the next layout of the same role
(cyclically), which took no part in the run. The recovered w is read through the features
of that layout and scored against its true reward there (``transfer_scc``,
``transfer_pcc``) and re-optimised there under its own kernel of the run's adversary
(``transfer_evd``, ``transfer_evd_clean``; :func:`neural_samm.eval.transfer_metrics`).

Which features transfer (:func:`transfer_features`): the paper's five (and their subsets)
are defined on every layout by the same formulas; a learned encoder that reads any layout
(``coord``) is the same function there. One-hot cells, RBF bumps on cell positions and the
other learned encoders (per-layout sizes, per-layout pretraining) name cells of one layout,
so their weights mean nothing on another: their transfer metrics are ``nan``.
"""

from __future__ import annotations

import math

from torch import Tensor

from ..config import ExperimentConfig
from ..eval import transfer_metrics
from ..features import CoordEncoder, feature_table
from .build import Problem, build_problem, layout_split
from .experts import train_expert

__all__ = ["TRANSFER_KEYS", "transfer_features", "transfer_layout", "transfer_outcome"]

TRANSFER_KEYS = ("transfer_scc", "transfer_pcc", "transfer_evd", "transfer_evd_clean")


def transfer_layout(cfg: ExperimentConfig, layout: int) -> int | None:
    """The layout a run on ``layout`` transfers to: the next of its role, cyclically;
    ``None`` when the role has that one layout only (there is nothing to transfer to)."""
    split = layout_split(cfg)
    role = split.role_of(layout)
    if role is None:
        raise ValueError(f"layout {layout} is neither a tune nor a report layout")
    indices = split.indices(role)
    if len(indices) < 2:
        return None
    return indices[(layout - indices.start + 1) % len(indices)]


def transfer_features(problem: Problem, other: Problem) -> Tensor | None:
    """``[S', k]`` the features of ``problem``'s learner on ``other``'s layout, or ``None``
    where they do not transfer (see the module docs)."""
    f = problem.features_config
    if not f.learned and f.base_kind() == "paper_grid":
        return other.features
    if isinstance(problem.feature_map, CoordEncoder):
        return feature_table(problem.feature_map, other.grid)
    return None


def transfer_outcome(cfg: ExperimentConfig, problem: Problem, w: Tensor, adversary: str, *,
                     seed: int) -> dict:
    """The transfer metrics of weights ``w`` recovered on ``problem`` (a family layout):
    ``{transfer_layout, transfer_scc, ...}``; ``{}`` when the env is one layout, the run's
    role has a single layout or ``layouts.transfer`` is off; ``nan`` where the features do
    not transfer."""
    if problem.layout is None or not cfg.layouts.transfer:
        return {}
    target = transfer_layout(cfg, problem.layout)
    if target is None:
        return {}
    other = build_problem(cfg, seed=seed, layout=target)
    out = {"transfer_layout": target}
    phi = transfer_features(problem, other)
    if phi is None:
        return {**out, **dict.fromkeys(TRANSFER_KEYS, math.nan)}
    kernel = train_expert(other, adversary, seed=seed, solver=cfg.expert.solver).kernel
    t = transfer_metrics(other.samdp, other.true_reward, phi, w, kernel,
                         reward_on=other.reward_on, seed=seed)
    return {**out, **t.as_dict()}
