"""Metrics: PCC/SCC (Table 1b), Table 1a/4 and Table 2 quantities, theorem diagnostics.

Every metric is a pure function of tensors (torch inside; numpy/scipy only at the edge).

- :mod:`.correlation`: :func:`reward_correlation` (Table 1b).
- :mod:`.evd`: :func:`expected_value_difference` (EVD, in a layout and clean) and
  :func:`transfer_metrics` (the recovered weights scored on another layout).
- :mod:`.tables`: :func:`feature_matching_table` (Table 1a / 4, Eq. 12), Markdown output.
- :mod:`.rollout_metrics`: :func:`policy_metrics` and :func:`table2` (Table 2), exact.
- :mod:`.theory`: Lemma 1, Theorem 3, Corollary 1 and Theorem 4 bounds vs measured values.
"""

from .correlation import Correlation, reward_correlation
from .evd import EVD, Transfer, expected_value_difference, transfer_metrics
from .rollout_metrics import (
    TABLE2_COLUMNS,
    TABLE2_ROWS,
    PolicyMetrics,
    policy_metrics,
    table2,
)
from .tables import (
    FEATURE_TABLE_COLUMNS,
    TOTAL_ROW,
    feature_matching_table,
    format_markdown,
    format_mean_std,
)
from .theory import (
    IterationBound,
    believed_gap,
    contraction_bound,
    contraction_bound_eps0,
    diagnostics_row,
    iteration_bound,
    lemma1_bound,
    perturbation_radius,
    project_on_line,
    projection_ratio,
)

__all__ = [
    "EVD",
    "FEATURE_TABLE_COLUMNS",
    "TABLE2_COLUMNS",
    "TABLE2_ROWS",
    "TOTAL_ROW",
    "Correlation",
    "IterationBound",
    "PolicyMetrics",
    "Transfer",
    "believed_gap",
    "contraction_bound",
    "contraction_bound_eps0",
    "diagnostics_row",
    "expected_value_difference",
    "feature_matching_table",
    "format_markdown",
    "format_mean_std",
    "iteration_bound",
    "lemma1_bound",
    "perturbation_radius",
    "policy_metrics",
    "project_on_line",
    "projection_ratio",
    "reward_correlation",
    "table2",
    "transfer_metrics",
]
