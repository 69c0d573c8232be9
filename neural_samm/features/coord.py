"""A size-agnostic image encoder that knows where things are: :class:`CoordEncoder`.

A feature map that is to hold up on layouts it never saw must be one function of the
observation for every layout: of any size, wherever the goal and the danger cells are. The
encoders of :mod:`.learned` are not (an MLP on coordinates or one-hot cells, and the CNN
with a Linear over the flattened map, give each cell its own weight; the local encoder sees
only a window around the agent, so it cannot tell where a goal five cells away lies).

:class:`CoordEncoder` reads ``image`` observations ``[..., C, H, W]`` (channel 0 the agent's
one-hot cell, the others static maps: goal, danger, object colours) of any ``H, W``:

1. CoordConv inputs (Liu et al. 2018, "An intriguing failing of convolutional neural
   networks and the CoordConv solution"): the image plus the cell's row and column scaled to
   [0, 1] and a constant "inside the grid" plane, so the zero padding marks the walls;
2. ``3 x 3`` convolutions with ReLUs (size kept; three by default, so the agent's cell sees
   three cells around it, the radius of an object world's reward terms), read out at the
   agent's cell: what surrounds the agent;
3. for every static channel, its centre of mass relative to the agent, in the same [0, 1]
   units: where the goal (or the danger, or each colour) lies as seen from the agent;
4. an MLP on (2, 3 and the agent's own scaled position) with a sigmoid head: k features in
   [0, 1].

Every part is a function of the observation only, so the same encoder applies on any layout
of a family (trained on some, frozen on others). No Lipschitz bound is certified (the
agent-gated readout is bilinear in the image).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from ..rng import isolated
from .base import FeatureMap

__all__ = ["CoordEncoder"]


def _coordinates(H: int, W: int, dtype: torch.dtype, device) -> Tensor:
    """``[2, H, W]``: each cell's row and column scaled to [0, 1] (0 on a side of length 1)."""
    rows = torch.linspace(0, 1, H, dtype=dtype, device=device) if H > 1 else \
        torch.zeros(1, dtype=dtype, device=device)
    cols = torch.linspace(0, 1, W, dtype=dtype, device=device) if W > 1 else \
        torch.zeros(1, dtype=dtype, device=device)
    return torch.stack(torch.meshgrid(rows, cols, indexing="ij"))


def _positive_ints(values, name: str) -> tuple[int, ...]:
    values = tuple(values)
    if not values or any(isinstance(v, bool) or not isinstance(v, int) or v < 1
                         for v in values):
        raise ValueError(f"CoordEncoder: {name} must be a non-empty list of ints >= 1, got "
                         f"{values}")
    return values


class CoordEncoder(FeatureMap):
    """phi(img) = sigmoid(MLP[h(agent cell), agent position, static channels' centres
    relative to the agent]) on ``image`` observations of any size (see the module docs).

    Args:
        in_channels: image channels (3 on grids: agent, goal, danger; 3 + colours on object
            worlds).
        dim: k, the number of features.
        channels: output channels of the 3 x 3 convolutions.
        hidden: widths of the MLP.
        seed: seeds the initialisation (torch's global RNG is left untouched).
        generator: draw the initialisation from this generator instead of ``seed``
            (:func:`neural_samm.rng.isolated`).
    """

    obs_mode = "image"

    def __init__(self, *, in_channels: int = 3, dim: int = 8,
                 channels: Sequence[int] = (32, 32, 32), hidden: Sequence[int] = (64, 64),
                 seed: int = 0, generator: torch.Generator | None = None):
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise ValueError(f"CoordEncoder: dim must be an int >= 1, got {dim!r}")
        if isinstance(in_channels, bool) or not isinstance(in_channels, int) or in_channels < 2:
            raise ValueError(f"CoordEncoder: in_channels must be an int >= 2 (the agent and at "
                             f"least one static map), got {in_channels!r}")
        super().__init__(tuple(f"z{i}" for i in range(dim)))
        channels, hidden = _positive_ints(channels, "channels"), _positive_ints(hidden, "hidden")
        self.in_channels, self.seed = in_channels, seed
        with isolated(seed, generator):
            widths = (in_channels + 3, *channels)
            self.convs = nn.ModuleList(nn.Conv2d(a, b, 3, padding=1)
                                       for a, b in itertools.pairwise(widths))
            n_in = channels[-1] + 2 + 2 * (in_channels - 1)
            layers: list[nn.Module] = []
            for width in hidden:
                layers += [nn.Linear(n_in, width), nn.ReLU()]
                n_in = width
            layers.append(nn.Linear(n_in, dim))
            self.mlp = nn.Sequential(*layers)

    def frozen(self) -> CoordEncoder:
        """Fix the encoder in place (no gradients, eval mode) and return it."""
        self.requires_grad_(False)
        self.eval()
        return self

    def forward(self, obs: Tensor) -> Tensor:
        if obs.dim() < 3 or obs.shape[-3] != self.in_channels:
            raise ValueError(f"CoordEncoder reads image [..., {self.in_channels}, rows, cols]; "
                             f"got {tuple(obs.shape)}")
        lead, (C, H, W) = obs.shape[:-3], obs.shape[-3:]
        dtype = self.mlp[-1].weight.dtype
        img = obs.to(dtype).reshape(-1, C, H, W)
        coords = _coordinates(H, W, dtype, img.device)
        agent = img[:, :1]  # [n, 1, H, W]
        flat = agent.flatten(1)
        one_hot = bool(((flat == 0) | (flat == 1)).all() and (flat.sum(1) == 1).all())
        h_agent = self._at_agent_windowed(img, coords) if one_hot else \
            self._at_agent_full(img, coords)
        at = (coords * agent).sum((-2, -1))  # [n, 2] the agent's scaled position
        static = img[:, 1:]  # [n, C - 1, H, W]
        mass = static.sum((-2, -1)).clamp_min(1e-6).unsqueeze(-1)  # [n, C - 1, 1]
        centre = torch.einsum("nchw,dhw->ncd", static, coords) / mass  # [n, C - 1, 2]
        relative = (centre - at.unsqueeze(1)) * (mass > 1e-5)  # absent channel: 0
        z = self.mlp(torch.cat([h_agent, at, relative.flatten(1)], 1))
        return torch.sigmoid(z).reshape(*lead, self.dim)

    def _inputs(self, img: Tensor, coords: Tensor) -> Tensor:
        """``[n, C + 3, H, W]``: the image and its coordinate and inside planes."""
        n, _, H, W = img.shape
        planes = torch.cat([coords, torch.ones(1, H, W, dtype=img.dtype, device=img.device)])
        return torch.cat([img, planes.expand(n, 3, H, W)], 1)

    def _at_agent_full(self, img: Tensor, coords: Tensor) -> Tensor:
        """The conv features at the agent's cell, computed on the whole image (any agent
        channel: the sum over cells weighted by it)."""
        x = self._inputs(img, coords)
        for conv in self.convs:
            x = torch.relu(conv(x))
        return (x * img[:, :1]).sum((-2, -1))

    def _at_agent_windowed(self, img: Tensor, coords: Tensor) -> Tensor:
        """The same for a one-hot agent channel, on the window that can reach the agent's
        cell only: ``L`` 3 x 3 convs see ``L`` cells around it, so the zero-padded image is
        cropped to the ``(2L + 1)^2`` window centred there, every layer's output is zeroed off
        the grid (where the whole-image convs' padding is zero) and the convs read out at the
        window's centre. The same function (up to the conv backend's float rounding; tested
        against :meth:`_at_agent_full`), and on a 16 x 16 object world about eight times
        cheaper than convolving every state's whole image."""
        reach = len(self.convs)
        k = 2 * reach + 1
        n, _, _, W = img.shape
        x = nn.functional.pad(self._inputs(img, coords), (reach,) * 4)
        pos = img[:, 0].reshape(n, -1).argmax(1)
        offs = torch.arange(k, device=img.device)
        r = (pos // W).unsqueeze(1) + offs
        c = (pos % W).unsqueeze(1) + offs
        win = x[torch.arange(n, device=img.device)[:, None, None], :, r[:, :, None],
                c[:, None, :]].permute(0, 3, 1, 2)  # [n, C + 3, k, k]
        inside = win[:, -1:]  # the inside plane: 1 on the grid, 0 in the padding
        for conv in self.convs:  # the whole-image convs see zeros off the grid, at every layer
            win = torch.relu(conv(win)) * inside
        return win[:, :, reach, reach]

    def extra_repr(self) -> str:
        channels = tuple(c.out_channels for c in self.convs)
        return f"{super().extra_repr()}, in_channels={self.in_channels}, channels={channels}"
