"""Runnable jobs: a config in, a run directory and a result object out."""

from .build import Problem, build_problem, grid_from_config
from .experts import Expert, expert_table, format_expert_table, train_expert

__all__ = ["Expert", "Problem", "build_problem", "expert_table", "format_expert_table",
           "grid_from_config", "train_expert"]
