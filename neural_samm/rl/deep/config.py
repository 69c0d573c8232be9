"""The deep loop's hyper-parameters: :class:`~neural_samm.config.DQNConfig`, declared once in
the config schema (``neural_samm/config/dqn.py``, with its presets ``DQNConfig.grid()`` and
``DQNConfig.cartpole()``); this module re-exports it with the plain-dict form checkpoints
store, and the small argument checks of the loop's functions.
"""

from __future__ import annotations

from ...config import LOSS_FUNCTIONS, TARGET_UPDATES, DQNConfig

__all__ = ["LOSS_FUNCTIONS", "TARGET_UPDATES", "DQNConfig", "config_dict", "is_int"]


def config_dict(cfg: DQNConfig) -> dict:
    """``cfg`` as plain Python values (tuples stay tuples): what a checkpoint records and
    the resume check compares."""
    return cfg.model_dump()


def is_int(v) -> bool:
    """An ``int`` that is not a ``bool``."""
    return isinstance(v, int) and not isinstance(v, bool)
