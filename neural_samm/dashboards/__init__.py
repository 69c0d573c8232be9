"""Dashboards: TensorBoard event files, heatmap images, summary tables."""

from .tensorboard import RunWriter, reward_heatmap

__all__ = ["RunWriter", "reward_heatmap"]
