"""Encoders pretrained across the pretrain layouts of a family, once per setting and seed.

``features: {kind: learned, pretrain_on: family, ...}`` trains one encoder on every state of
every ``layouts.pretrain`` layout (:func:`neural_samm.features.across.pretrain_across_layouts`)
and applies that same, frozen encoder on whichever layout a run is about. Pretraining costs
minutes; a run builds a problem per (layout, adversary, method) cell, so the encoder is
cached: per process (by its setting and seed) and, when a job names a cache folder
(``ablate`` uses ``<run dir>/encoders``), on disk as a tensors-only state dict, so the cells
of a process pool load the encoder the parent trained instead of each training their own.

Only pretrain layouts are read: :meth:`~neural_samm.samdp.families.LayoutSplit.check`
refuses anything else, whichever layouts the run is then tuned or reported on.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import torch

from ..atomic import atomic_write
from ..config import ExperimentConfig
from ..config.features import REWARD_OBJECTIVES
from ..devices import cpu_state_dict
from ..features import FeatureMap, make_features
from ..features.across import LayoutData, pretrain_across_layouts

__all__ = ["ENCODER_CACHE_ENV", "cross_layout_encoder", "encoder_key", "tune_layout_data"]

#: environment variable naming a folder of pretrained encoders (set by jobs for their cells)
ENCODER_CACHE_ENV = "NEURAL_SAMM_ENCODER_CACHE"
_CACHE: dict[tuple[str, torch.device], FeatureMap] = {}


def encoder_key(cfg: ExperimentConfig, seed: int, encoder: FeatureMap) -> str:
    """A stable name for the encoder of ``cfg``'s learned features and ``seed``: a hash of
    everything it depends on (the features section, the family and its pretrain layouts,
    their reward rule, the env's dynamics, and the untrained ``encoder``'s architecture:
    its parameter names and shapes)."""
    rule = cfg.features.pretrain_weights or cfg.true_weights
    spec = {"features": cfg.features.model_dump(mode="json"),
            "architecture": {k: list(v.shape) for k, v in encoder.state_dict().items()},
            "env": cfg.env.model_dump(mode="json"),
            "family": cfg.layouts.family_spec(cfg.env.world),
            "pretrain": list(cfg.layouts.pretrain),
            "truth": cfg.features.resolved_true_kind(cfg.env), "rule": list(rule),
            "seed": seed}
    text = json.dumps(spec, sort_keys=True)
    return f"{cfg.features.encoder}_{cfg.features.pretrain}_" + \
        hashlib.sha256(text.encode()).hexdigest()[:16]


def tune_layout_data(cfg: ExperimentConfig) -> list[LayoutData]:
    """Every pretrain layout's image observations and true reward (the ``rewards``
    objective's rule: ``features.pretrain_weights``, else the config's own)."""
    from .build import family_of, layout_split, true_reward_of

    family, split = family_of(cfg), layout_split(cfg)
    indices = list(split.indices("pretrain"))
    split.check(indices, "pretrain")
    weights = cfg.features.pretrain_weights
    data = []
    for index in indices:
        grid = family.layout(index)
        obs = grid.observe(torch.arange(grid.num_states), "image")
        reward = None
        if cfg.features.pretrain in REWARD_OBJECTIVES:
            phi, w = true_reward_of(cfg, grid, weights)
            reward = phi @ w
        data.append(LayoutData(obs, reward))
    return data


def cross_layout_encoder(cfg: ExperimentConfig, *, seed: int,
                         cache_dir: str | os.PathLike | None = None,
                         device: torch.device | str = "cpu") -> FeatureMap:
    """The frozen encoder of ``cfg.features`` pretrained across the family's pretrain
    layouts, on ``device`` (initialised on the CPU, trained there; files hold CPU tensors).

    Looked up in this process's cache, then in ``cache_dir`` (default: the folder named by
    ``$NEURAL_SAMM_ENCODER_CACHE``, if any); trained and stored there otherwise.
    """
    from .build import family_of, layout_split

    f = cfg.features
    first = family_of(cfg).layout(layout_split(cfg).indices("pretrain")[0])
    encoder = make_features("learned", first, encoder=f.encoder, obs=f.observation, dim=f.dim,
                            seed=seed, hidden=f.hidden)
    key = encoder_key(cfg, seed, encoder)
    device = torch.device(device)
    if (key, device) in _CACHE:
        return _CACHE[key, device]
    encoder.to(device)
    folder = cache_dir if cache_dir is not None else os.environ.get(ENCODER_CACHE_ENV)
    path = None if folder is None else Path(folder) / f"{key}.pt"
    if path is not None and path.exists():
        encoder.load_state_dict(torch.load(path, weights_only=True, map_location=device))
    else:
        pretrain_across_layouts(encoder, tune_layout_data(cfg), f.pretrain,
                                steps=f.pretrain_steps, seed=seed, radius=f.pretrain_radius)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(path, lambda fh: torch.save(cpu_state_dict(encoder), fh),
                         binary=True)
    encoder = encoder.frozen()
    _CACHE[key, device] = encoder
    return encoder
