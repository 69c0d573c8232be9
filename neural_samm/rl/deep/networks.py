"""Q-networks of the deep loop: ``[..., *obs] -> [..., A]`` action values (an MLP for
vector observations, a small convolutional torso for images)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from .config import is_int

__all__ = ["OBS_KINDS", "action_count", "make_q_network", "q_network_size"]

OBS_KINDS = ("auto", "vector", "image")


class _MLPQNetwork(nn.Module):
    """``[..., D] -> [..., A]`` Q-values; integer inputs are cast to float."""

    #: for floating inputs ``forward`` is ``self.net``: PGD may take the gradient through it
    #: without autograd (:mod:`neural_samm.adversaries.mlp_gradient`)
    relu_mlp_body = "net"

    def __init__(self, in_dim: int, num_actions: int, hidden: Sequence[int]):
        super().__init__()
        layers, width = [], in_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, num_actions))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: Tensor) -> Tensor:
        return self.net(obs if obs.is_floating_point() else obs.float())


class _ConvQNetwork(nn.Module):
    """``[..., C, H, W] -> [..., A]``: two 3x3 conv layers (32 channels, padding 1, ReLU)
    and an MLP head over the flattened feature map."""

    def __init__(self, in_shape: Sequence[int], num_actions: int, hidden: Sequence[int],
                 channels: int = 32):
        super().__init__()
        c, h, w = in_shape
        self.in_shape = tuple(in_shape)
        self.conv = nn.Sequential(nn.Conv2d(c, channels, 3, padding=1), nn.ReLU(),
                                  nn.Conv2d(channels, channels, 3, padding=1), nn.ReLU(),
                                  nn.Flatten())
        self.head = _MLPQNetwork(channels * h * w, num_actions, hidden)

    def forward(self, obs: Tensor) -> Tensor:
        lead = obs.shape[:-3]
        x = obs if obs.is_floating_point() else obs.float()
        x = self.conv(x.reshape(-1, *self.in_shape))
        return self.head(x).reshape(*lead, -1)


def make_q_network(obs_shape: Sequence[int] | torch.Size | object, num_actions: int,
                   hidden: Sequence[int] = (256, 256), obs_kind: str = "auto") -> nn.Module:
    """The Q-network Q(o, .) of DQN (Mnih et al. 2015): a plain ``nn.Module`` mapping
    observations to action values, ``[..., *obs] -> [..., A]``.

    Args:
        obs_shape: the *unbatched* observation shape, or a TorchRL spec (its ``.shape``).
            ``[D]`` for vector observations, ``[C, H, W]`` for images.
        num_actions: number of discrete actions A (>= 1).
        hidden: hidden widths of the MLP (for images: of the head after the convolutions).
        obs_kind: ``"vector"`` (MLP), ``"image"`` (two 3x3 conv layers + MLP head, as a small
            version of the Nature-DQN torso) or ``"auto"`` (image for 3-d shapes, else
            vector).

    Raises:
        ValueError: for a bad shape, kind, action count or hidden widths.
    """
    shape = getattr(obs_shape, "shape", obs_shape)
    try:
        shape = tuple(int(s) for s in shape)
    except TypeError:
        raise ValueError(f"obs_shape must be a shape (sequence of ints) or a spec; "
                         f"got {obs_shape!r}") from None
    if obs_kind not in OBS_KINDS:
        raise ValueError(f"obs_kind must be one of {', '.join(OBS_KINDS)}; got {obs_kind!r}")
    if not is_int(num_actions) or num_actions < 1:
        raise ValueError(f"num_actions must be an int >= 1; got {num_actions!r}")
    hidden = tuple(hidden)
    if not hidden or not all(is_int(h) and h >= 1 for h in hidden):
        raise ValueError(f"hidden must be a non-empty sequence of ints >= 1; got {hidden!r}")
    if obs_kind == "auto":
        obs_kind = "image" if len(shape) == 3 else "vector"
    if obs_kind == "image":
        if len(shape) != 3 or min(shape) < 1:
            raise ValueError(f"obs_kind 'image' needs obs_shape [C, H, W]; got {list(shape)}")
        return _ConvQNetwork(shape, num_actions, hidden)
    if len(shape) != 1 or shape[0] < 1:
        raise ValueError(f"obs_kind 'vector' needs obs_shape [D]; got {list(shape)} (for a "
                         f"scalar state index use a one-hot or coords observation)")
    return _MLPQNetwork(shape[0], num_actions, hidden)


def action_count(spec) -> int:
    """The number of discrete actions of a TorchRL action spec (OneHot or Categorical)."""
    space = getattr(spec, "space", None)
    n = getattr(space, "n", None)
    if n is None:
        raise ValueError(f"DQN needs a discrete action spec (OneHot or Categorical); got "
                         f"{type(spec).__name__}")
    return int(n)


def q_network_size(obs_shape: Sequence[int], num_actions: int,
                   hidden: Sequence[int] = (256, 256)) -> int:
    """The parameter count of ``make_q_network(obs_shape, num_actions, hidden)``, built on
    PyTorch's ``meta`` device so nothing is allocated (a config or a model card can ask for
    a network far too large to build); raises as :func:`make_q_network` does."""
    with torch.device("meta"):
        return sum(p.numel() for p in make_q_network(obs_shape, num_actions,
                                                     hidden).parameters())
