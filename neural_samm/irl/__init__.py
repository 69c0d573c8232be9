"""Inverse RL: the one max-margin loop and its builders.

- :mod:`.loop`: steps 7-12 of Algorithms 1 and 3 (weight step, stopping rules, history,
  selection) and the one result type :class:`IRLResult`;
- :mod:`.max_margin`: the QP pieces (cvxpy reference, NNLS fast path), the projection step
  (Eq. 30-31), mixture weights;
- :mod:`.samm`: SAMM-IRL (Algorithm 3) and Max-Margin IRL (Algorithm 1) on tabular SA-MDPs;
- :mod:`.neural`: the same over a learned encoder, optionally trained inside the loop;
- :mod:`.maxent`: maximum causal entropy IRL and its SA-MDP sibling over believed expectations
  (``mce_irl``, ``sa_mce_irl``);
- :mod:`.deep`: the same with a DQN inner solver on any TorchRL environment (imports
  TorchRL; not imported here).
"""

from .loop import (
    QP_KINDS,
    SELECTIONS,
    IRLIteration,
    IRLResult,
    Iterate,
    MaxMarginWeights,
    ProjectionWeights,
    WeightStep,
    make_weight_step,
    max_margin_loop,
)
from .max_margin import MarginStep, max_margin_step, mixture_weights, projection_step
from .maxent import MCE_OPTIMIZERS, MCEResult, mce_irl, sa_mce_irl
from .samm import ADVERSARY_MODES, EXPECTATIONS, initial_policy, max_margin_irl, samm_irl
from .solvers import INNER_SOLVERS, SOLVER_KINDS, InnerSolver, make_inner_solver

__all__ = [
    "ADVERSARY_MODES",
    "EXPECTATIONS",
    "INNER_SOLVERS",
    "MCE_OPTIMIZERS",
    "QP_KINDS",
    "SELECTIONS",
    "SOLVER_KINDS",
    "IRLIteration",
    "IRLResult",
    "InnerSolver",
    "Iterate",
    "MCEResult",
    "MarginStep",
    "MaxMarginWeights",
    "ProjectionWeights",
    "WeightStep",
    "initial_policy",
    "make_inner_solver",
    "make_weight_step",
    "max_margin_irl",
    "max_margin_loop",
    "max_margin_step",
    "mce_irl",
    "mixture_weights",
    "projection_step",
    "sa_mce_irl",
    "samm_irl",
]
