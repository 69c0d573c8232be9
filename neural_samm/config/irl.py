"""``expert``, ``demos`` and ``irl``: the expert's solver, its demonstrations, the IRL loop."""

from __future__ import annotations

from typing import Any, ClassVar, Literal, get_args

from pydantic import Field, model_validator

from .base import ConfigModel
from .errors import Issues
from .fields import (
    MAX_DEMO_STEPS,
    MAX_EPISODES,
    MAX_ITERATIONS,
    MAX_STEPS,
    Bool,
    Float,
    NonEmptyStr,
    PosInt,
)

__all__ = ["EXPERT_SOLVERS", "IRL_ADVERSARY_MODES", "IRL_INNER", "IRL_METHODS", "IRL_QP",
           "IRL_SELECT", "DemosConfig", "ExpertConfig", "IRLConfig"]

#: Solvers for the expert's policy (``expert.solver``, ``irl.solver``).
ExpertSolver = Literal["exact", "sarsa", "modified_sarsa"]
EXPERT_SOLVERS: tuple[str, ...] = get_args(ExpertSolver)
#: IRL algorithms (``irl.method``).
IRLMethod = Literal["samm", "max_margin", "mce", "sa_mce"]
IRL_METHODS: tuple[str, ...] = get_args(IRLMethod)
#: Inner policy optimisation of each IRL iteration (``irl.inner``).
IRLInner = Literal["best_response", "robust"]
IRL_INNER: tuple[str, ...] = get_args(IRLInner)
#: Weight update of each IRL iteration (``irl.qp``).
IRLQP = Literal["max_margin", "projection"]
IRL_QP: tuple[str, ...] = get_args(IRLQP)
#: Which iterate IRL returns (``irl.select``).
IRLSelect = Literal["last", "closest", "mixture"]
IRL_SELECT: tuple[str, ...] = get_args(IRLSelect)
#: Whether the observer's adversary is held fixed or re-derived (``irl.adversary_mode``).
IRLAdversaryMode = Literal["fixed", "adaptive"]
IRL_ADVERSARY_MODES: tuple[str, ...] = get_args(IRLAdversaryMode)


class ExpertConfig(ConfigModel):
    """``expert``: how the expert's policy is computed (exact, Sarsa or modified Sarsa)."""

    section: ClassVar[str] = "expert"

    solver: ExpertSolver = Field("exact", description="exact (value iteration / RSO), sarsa, "
                                                      "or the paper's modified Sarsa (Eq. 66)")


class DemosConfig(ConfigModel):
    """``demos``: how the expert's feature expectations are obtained.

    Exactly (``exact: true``, the default), from ``episodes`` sampled trajectories of at
    most ``max_steps`` steps (``exact: false``, both counts required; ``exact`` is inferred
    false when a count is given), or from the recorded demonstrations of a model directory
    written by ``neural-samm train-expert`` (``source``; the IRL job then starts from its
    ``demos.pt`` and ``adversary_kernel.pt`` instead of training an expert). With sampled
    demonstrations (``episodes`` and ``max_steps``) the learner's expectations are sampled
    too, as many trajectories per policy (SAMM-IRL and Max-Margin IRL at each iteration,
    MCE and SA-MCE IRL at each gradient, stepping with Adam); exact otherwise (``source``
    included).
    """

    section: ClassVar[str] = "demos"

    exact: Bool = Field(True, description="exact feature expectations (default: false when "
                                          "episodes or max_steps or source is given)")
    episodes: PosInt | None = Field(None, le=MAX_EPISODES,
                                    description=f"sampled demonstrations (exact: false); "
                                                f"times max_steps at most {MAX_DEMO_STEPS:,}")
    max_steps: PosInt | None = Field(None, le=MAX_STEPS,
                                     description="steps per sampled demonstration "
                                                       "(exact: false)")
    source: NonEmptyStr | None = Field(None, description="a train-expert model directory "
                                                         "(models/<name>) to start from")

    @model_validator(mode="before")
    @classmethod
    def _infer_exact(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("exact") is None:
            given = [data.get(k) is not None for k in ("episodes", "max_steps", "source")]
            data = {**data, "exact": not any(given)}
        return data

    @model_validator(mode="after")
    def _one_mode(self) -> DemosConfig:
        issues = Issues(in_field=False)
        if self.source is not None:
            if self.exact or self.episodes is not None or self.max_steps is not None:
                issues.add(("source",), "recorded demonstrations replace exact and sampled "
                                        "ones; leave out demos.exact, demos.episodes and "
                                        "demos.max_steps")
        else:
            for key in ("episodes", "max_steps"):
                value = getattr(self, key)
                if self.exact and value is not None:
                    issues.add((key,), "not allowed when demos.exact is true; use either "
                                       "{exact: true} or {episodes: N, max_steps: M} "
                                       "(optionally with exact: false)")
                elif not self.exact and value is None:
                    issues.add((key,), "required when demos.exact is false; must be an "
                                       "integer >= 1")
            if self.episodes is not None and self.max_steps is not None and \
                    self.episodes * self.max_steps > MAX_DEMO_STEPS:
                issues.add(("episodes",), f"{self.episodes:,} demonstrations of "
                                          f"{self.max_steps:,} steps (demos.max_steps) are "
                                          f"{self.episodes * self.max_steps:,} steps; at "
                                          f"most {MAX_DEMO_STEPS:,} in all")
        issues.raise_any()
        return self


class IRLConfig(ConfigModel):
    """``irl``: the IRL loop (Algorithm 1 / Algorithm 3 of the paper)."""

    section: ClassVar[str] = "irl"

    method: IRLMethod = Field("samm", description="SAMM-IRL (Algorithm 3), the clean "
                              "max-margin baseline, MCE IRL (Ziebart et al. 2010) or SA-MCE "
                              "IRL (MaxEnt over believed features, docs/equations.md)")
    iterations: PosInt = Field(30, le=MAX_ITERATIONS,
                               description="at most this many IRL iterations")
    inner: IRLInner = Field("best_response", description="policy optimisation of each "
                            "iteration: best response to the fixed adversary, or robust (RSO)")
    qp: IRLQP = Field("projection", description="weight update: the max-margin QP or Abbeel & "
                                                "Ng's projection method")
    select: IRLSelect = Field(
        "closest", description="the returned w: the last (Algorithm 3 as written), the one "
        "whose policy's mu~ came closest to mu~_E, or mixture: sum_i lambda_i w^(i), a convex "
        "mixture of the weights with Abbeel & Ng's lambda (they mix the policies, not the "
        "rewards; the optimal policy of the mixed reward is in general not the mixture of "
        "policies whose mu~ the QP mixed)")
    tol: Float = Field(1e-6, gt=0, description="stop when the margin / distance is below this")
    adversary_mode: IRLAdversaryMode = Field(
        "fixed", description="the observer's adversary: the expert's, held fixed, or "
                             "re-derived for each policy (adaptive)")
    inner_steps: PosInt = Field(100, le=MAX_STEPS,
                                description="ascent steps of each exact inner solve")
    inner_restarts: PosInt = Field(2, le=MAX_ITERATIONS,
                                   description="starts of each exact inner solve")
    solver: ExpertSolver = Field("exact", description="the inner forward solver")
    mce_steps: PosInt = Field(300, le=MAX_ITERATIONS, description="optimiser steps of mce / "
                              "sa_mce (L-BFGS for mce, Adam for sa_mce and, with sampled "
                              "demos, for both: the learner's expectations are then sampled, "
                              "demos.episodes x demos.max_steps per gradient); they stop at "
                              "the feature gap tol")
    temperature: Float = Field(1.0, gt=0, description="the soft policy's temperature (mce, "
                               "sa_mce)")
