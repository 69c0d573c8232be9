"""Feature maps by config name: one builder and one line here per kind.

``kind`` is a base kind of :data:`FEATURE_KINDS`, optionally with a subset in brackets
(``"paper_grid[-danger]"``, see :func:`~neural_samm.features.parse_feature_spec`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType

from ..samdp import GridWorld
from .base import FeatureMap
from .coord import CoordEncoder
from .grid import OneHotFeatures, PaperGridFeatures
from .learned import CNNEncoder, LocalCNNEncoder, MLPEncoder
from .rbf import RBFFeatures
from .subset import parse_feature_spec, select_features

__all__ = ["FEATURE_KINDS", "LEARNED_DEFAULT_DIM", "LEARNED_ENCODERS", "make_features"]

#: Encoders of the ``learned`` kind and the observations each reads (first: the default).
LEARNED_ENCODERS: Mapping[str, tuple[str, ...]] = MappingProxyType({
    "mlp": ("coords", "one_hot"),
    "cnn": ("image",),
    "local": ("image",),
    "coord": ("image",),
})
#: Number of features of a ``learned`` map when ``dim`` is not given.
LEARNED_DEFAULT_DIM = 8


def _paper_grid(grid: GridWorld) -> FeatureMap:
    return PaperGridFeatures(grid)


def _one_hot(grid: GridWorld) -> FeatureMap:
    return OneHotFeatures(grid)


def _rbf(grid: GridWorld, *, per_axis: int = 3, bandwidth: float | None = None,
         centers=None) -> FeatureMap:
    return RBFFeatures(grid, centers=centers, per_axis=per_axis, bandwidth=bandwidth)


def _learned(grid: GridWorld, *, encoder: str = "mlp", obs: str | None = None,
             dim: int = LEARNED_DEFAULT_DIM, spectral_norm: bool = False, seed: int = 0,
             hidden=(64, 64), channels=None, kernel: int = 7) -> FeatureMap:
    """An untrained encoder, in eval mode: ``mlp`` on coords (scaled to [0, 1]) or one-hot,
    ``cnn`` (a conv stack read out by a Linear over the whole image), ``local`` (one
    ``kernel x kernel`` conv read at the agent's cell) or ``coord`` (CoordConv, any layout
    size: :class:`~neural_samm.features.CoordEncoder`) on images."""
    if encoder not in LEARNED_ENCODERS:
        raise ValueError(f"learned features: encoder must be one of "
                         f"{', '.join(LEARNED_ENCODERS)}; got {encoder!r}")
    modes = LEARNED_ENCODERS[encoder]
    obs = modes[0] if obs is None else obs
    if obs not in modes:
        raise ValueError(f"learned features: encoder {encoder!r} reads obs "
                         f"{' or '.join(modes)}; got {obs!r}")
    in_channels = getattr(grid, "image_channels", 3)
    if encoder == "coord":
        if spectral_norm:
            raise ValueError("learned features: encoder 'coord' has no spectral-norm option")
        enc = CoordEncoder(in_channels=in_channels, dim=dim, hidden=hidden, seed=seed,
                           channels=(32, 32, 32) if channels is None else channels)
    elif encoder == "local":
        if spectral_norm:
            raise ValueError("learned features: encoder 'local' has no spectral-norm option "
                             "(its readout is bilinear in the image; no certified bound)")
        enc = LocalCNNEncoder(in_channels=in_channels, rows=grid.rows, cols=grid.cols, dim=dim,
                              channels=(16,) if channels is None else channels, kernel=kernel,
                              seed=seed)
    elif encoder == "cnn":
        channels = (16, 32) if channels is None else channels
        enc = CNNEncoder(in_channels=in_channels, rows=grid.rows,
                         cols=grid.cols, dim=dim, channels=channels,
                         spectral_norm=spectral_norm, seed=seed)
    elif obs == "coords":
        enc = MLPEncoder(2, dim, hidden=hidden, obs_mode="coords", spectral_norm=spectral_norm,
                         input_scale=1.0 / max(grid.rows - 1, grid.cols - 1, 1), seed=seed)
    else:
        enc = MLPEncoder(grid.num_states, dim, hidden=hidden, obs_mode="one_hot",
                         spectral_norm=spectral_norm, seed=seed)
    return enc.eval()  # a fixed function: train-mode spectral norm moves with every forward


_BUILDERS: Mapping[str, Callable[..., FeatureMap]] = MappingProxyType({
    "paper_grid": _paper_grid,
    "one_hot": _one_hot,
    "rbf": _rbf,
    "learned": _learned,
})
_OPTIONS: Mapping[str, tuple[str, ...]] = MappingProxyType({
    "paper_grid": (),
    "one_hot": (),
    "rbf": ("per_axis", "bandwidth", "centers"),
    "learned": ("encoder", "obs", "dim", "spectral_norm", "seed", "hidden", "channels",
                "kernel"),
})
FEATURE_KINDS = tuple(_BUILDERS)


def make_features(kind: str, grid: GridWorld, **options) -> FeatureMap:
    """Build a feature map by its config name.

    Args:
        kind: a base kind (``paper_grid``, ``one_hot``, ``rbf``, ``learned``), optionally
            with a subset: ``"paper_grid[goal,danger]"`` keeps, ``"paper_grid[-danger]"``
            drops.
        grid: the grid world.
        **options: the base kind's options. ``rbf``: ``per_axis``, ``bandwidth``,
            ``centers`` (:class:`RBFFeatures`). ``learned``: ``encoder`` (mlp | cnn),
            ``obs`` (mlp: coords (default) | one_hot; cnn: image), ``dim`` (default
            :data:`LEARNED_DEFAULT_DIM`), ``spectral_norm``, ``seed``, ``hidden`` (mlp),
            ``channels`` (cnn). An MLP on coords scales them by 1 / (max(rows, cols) - 1).
            Encoders come untrained and in eval mode, so they are a fixed function (in train
            mode a spectral-norm layer runs a power iteration, moving its weight, at every
            forward); call ``.train()`` to train one, ``.frozen()`` to fix its parameters.

    Raises:
        ValueError: an unknown kind, option or feature name (the message lists the allowed
            ones).

    Examples:
        >>> from neural_samm.samdp import paper_grid
        >>> make_features("paper_grid[-danger]", paper_grid()).names
        ('goal_reached', 'horizontal_direction', 'vertical_direction', 'near_boundary')
        >>> make_features("learned", paper_grid(), encoder="cnn", dim=4).obs_mode
        'image'
    """
    spec = parse_feature_spec(kind)
    if spec.kind not in _BUILDERS:
        raise ValueError(f"features kind must be one of {', '.join(FEATURE_KINDS)} (optionally "
                         f"with [names] or [-names]); got {kind!r}")
    unknown = sorted(set(options) - set(_OPTIONS[spec.kind]))
    if unknown:
        allowed = ", ".join(_OPTIONS[spec.kind]) or "none"
        raise ValueError(f"features kind {spec.kind!r}: unknown option(s) {', '.join(unknown)}; "
                         f"allowed: {allowed}")
    base = _BUILDERS[spec.kind](grid, **options)
    return select_features(base, spec.keep, spec.drop)
