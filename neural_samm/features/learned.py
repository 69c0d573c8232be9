"""Learned encoders behind the :class:`FeatureMap` interface, with certified Lipschitz bounds.

An encoder maps observations to k features in [0, 1] through a sigmoid head, so it is a
drop-in reward feature map phi: S -> [0, 1]^k (Section 3.2), and certifies the Lipschitz
constant L that Lemma 1 and Theorem 4 assume.

An encoder is ``x -> sigmoid(A_m relu(A_{m-1} ... relu(A_1 x + b_1) ... ) + b_m)`` with
affine layers A_l (Linear or zero-padded conv). Two certified bounds, both computed from the
*effective* weights at call time (for spectral-norm layers the normalised weight the layer
uses; the power-iteration estimate is never trusted as a norm):

- :meth:`~_Encoder.product_lipschitz_bound`: ``prod_l ||A_l||_2 / 4`` (ReLU is 1-Lipschitz,
  the sigmoid 1/4-Lipschitz).
- :meth:`~_Encoder.lipschitz_bound`: the averaged-activation bound of Combettes & Pesquet
  (2020, "Lipschitz certificates for layered network structures driven by averaged
  activation operators"), never larger and about 1.8x tighter on random networks. ReLU is
  ``(Id + |.|) / 2`` with ``|.|`` 1-Lipschitz, so expanding every ReLU gives
  ``L <= 1/4 * sum over the 2^(m-1) ways of cutting the chain A_m ... A_1 into blocks of
  2^-(m-1) * prod over blocks of ||block product||_2`` (see :func:`averaged_activation_bound`
  for the recursion). Block products are linear maps whose norms are computed exactly (SVD
  of the explicit matrix) where the matrix is small, else bounded by the product of the
  layers' norms, so the bound stays certified at any size.

``spectral_norm=True`` wraps each layer in
:func:`torch.nn.utils.parametrizations.spectral_norm`, which keeps the layer norms near 1
(for a conv: its reshaped kernel matrix near 1, so the conv operator <= 3). Training modes
come later; a frozen random encoder (:meth:`~_Encoder.frozen`) is already a feature map.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.utils import parametrize
from torch.nn.utils.parametrizations import spectral_norm as _spectral_norm

from ..rng import isolated
from .base import FeatureMap

__all__ = ["SIGMOID_LIPSCHITZ", "CNNEncoder", "LocalCNNEncoder", "MLPEncoder",
           "averaged_activation_bound",
           "conv_operator_norm_bound", "effective_weight"]

#: Lipschitz constant of the logistic sigmoid (its largest slope, at 0).
SIGMOID_LIPSCHITZ = 0.25
#: Largest explicit matrix (entries) a conv block is materialised as for an exact norm.
EXACT_NORM_MAX_ENTRIES = 1 << 22


def effective_weight(layer: nn.Module) -> Tensor:
    """The weight ``layer`` computes with now, detached (spectral-normalised if wrapped).

    For a spectral-norm parametrisation this is ``W / sigma_hat`` with sigma_hat from the
    stored power-iteration vectors: the weight of an eval-mode forward, and of the last
    train-mode forward. Reading it runs no power iteration and changes no state.
    """
    if not parametrize.is_parametrized(layer, "weight"):
        return layer.weight.detach()
    plist = layer.parametrizations.weight
    modes = [p.training for p in plist]
    try:
        for p in plist:
            p.eval()
        with torch.no_grad():
            return layer.weight.detach().clone()
    finally:
        for p, mode in zip(plist, modes, strict=True):
            p.train(mode)


def _matrix_norm(w: Tensor) -> float:
    """Largest singular value of a matrix, by SVD in float64."""
    return float(torch.linalg.matrix_norm(w.detach().to(torch.float64), ord=2))


def conv_operator_norm_bound(kernel: Tensor, rows: int, cols: int) -> float:
    """A certified upper bound on the 2-norm of a stride-1, zero-padded conv on rows x cols.

    Let the ``[C_out, C_in, kh, kw]`` kernel read offsets ``-p .. kh - 1 - p`` around each
    pixel (padding ``p = kh // 2``; likewise for columns). The zero-padded convolution on an
    H x W image equals ``R C E``: E embeds the image in an N1 x N2 torus with
    ``N1 = H + max(p, kh - 1 - p)`` (and N2 alike) filled with zeros elsewhere (an
    isometry); C is the circular convolution on the torus, whose reads outside the image land
    on that zero band and never wrap onto image pixels; R restricts to the image (norm 1). So
    ``||conv||_2 <= ||C||_2``, and C is block-diagonalised by the 2-D DFT:
    ``||C||_2 = max_f ||K_hat(f)||_2`` over the N1 * N2 frequencies, each ``K_hat(f)`` a
    C_out x C_in complex matrix (Sedghi, Gupta & Long, 2019). Computed exactly (FFT and
    batched SVD in float64), not estimated by power iteration. Where the kernel sits on the
    torus only multiplies ``K_hat(f)`` by a phase, which leaves its norm unchanged. On random
    3 x 3 kernels and a 5 x 5 image it exceeds the conv's exact norm by about 6%.
    """
    c_out, c_in, kh, kw = kernel.shape
    n1 = max(rows + max(kh // 2, kh - 1 - kh // 2), kh)
    n2 = max(cols + max(kw // 2, kw - 1 - kw // 2), kw)
    padded = torch.zeros(c_out, c_in, n1, n2, dtype=torch.float64, device=kernel.device)
    padded[..., :kh, :kw] = kernel.detach().to(torch.float64)
    spectrum = torch.fft.fft2(padded).permute(2, 3, 0, 1)  # [N1, N2, C_out, C_in]
    return float(torch.linalg.matrix_norm(spectrum, ord=2).max())


def averaged_activation_bound(block_norm: Callable[[int, int], float], num_layers: int) -> float:
    """Lipschitz bound of ``A_m relu(A_{m-1} ... relu(A_1 x))`` from its block norms.

    Args:
        block_norm: ``(i, j) -> `` a certified bound on ``||A_j A_{j-1} ... A_i||_2``
            (0-based, ``i <= j``), the linear parts of layers i..j with no activation between.
        num_layers: m.

    Writing each ReLU as ``(Id + N) / 2`` with N = |.| nonexpansive, the prefix network
    ``f_j`` ending in layer j satisfies, for any matrix P in front,
    ``Lip(P f_j) <= 1/2 Lip(P A_j N(f_{j-1})) + 1/2 Lip((P A_j) f_{j-1})``, which unrolls to
    ``T_j = sum_{i=1..j} 2^-(j-i+1) ||A_j..A_i|| T_{i-1} + 2^-j ||A_j..A_0||`` (0-based;
    ``T_0 = ||A_0||``). The result, ``T_{m-1}``, is at most ``prod_l ||A_l||`` (the block
    norms are sub-multiplicative and the weights sum to 1).
    """
    cache: dict[tuple[int, int], float] = {}

    def norm(i: int, j: int) -> float:
        if (i, j) not in cache:
            cache[(i, j)] = float(block_norm(i, j))
        return cache[(i, j)]

    bound: list[float] = []
    for j in range(num_layers):
        t = 0.5 ** j * norm(0, j)
        for i in range(1, j + 1):
            t += 0.5 ** (j - i + 1) * norm(i, j) * bound[i - 1]
        bound.append(t)
    return bound[-1]


def _check_rows(rows: Sequence[int] | None, dim: int) -> list[int] | None:
    if rows is None:
        return None
    rows = [int(r) for r in rows]
    if not rows or any(not 0 <= r < dim for r in rows):
        raise ValueError(f"feature indices must be in [0, {dim}), got {rows}")
    return rows


class _Encoder(FeatureMap):
    """Shared pieces: names z0..z{k-1}, freezing, and the two certified bounds.

    Subclasses give ``_num_layers`` and ``_block_norm(i, j, rows)``: a certified bound on the
    norm of the linear parts of layers i..j (0-based), the last layer restricted to the
    output ``rows`` when given.
    """

    _num_layers: int

    def __init__(self, dim: int):
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise ValueError(f"{type(self).__name__}: dim must be an int >= 1, got {dim!r}")
        super().__init__(tuple(f"z{i}" for i in range(dim)))

    def frozen(self) -> _Encoder:
        """Fix the encoder in place and return it: no gradients, eval mode (so spectral-norm
        vectors stop updating and the function, and its bound, stay fixed)."""
        self.requires_grad_(False)
        self.eval()
        return self

    def _block_norm(self, i: int, j: int, rows: list[int] | None) -> float:
        raise NotImplementedError

    def layer_norms(self) -> tuple[float, ...]:
        """Certified 2-norm of each layer's linear part, input to head (exact where
        materialisable; input scaling folded into the first)."""
        return tuple(self._block_norm(i, i, None) for i in range(self._num_layers))

    def product_lipschitz_bound(self) -> float:
        """``prod(layer_norms()) * 1 (ReLU) * 1/4 (sigmoid)``: the plain certified bound."""
        return math.prod(self.layer_norms()) * SIGMOID_LIPSCHITZ

    def lipschitz_bound(self, rows: Sequence[int] | None = None) -> float:
        """Certified L2 Lipschitz constant (of features ``rows`` only, if given): 1/4 times
        :func:`averaged_activation_bound` of the layers. Always <=
        :meth:`product_lipschitz_bound`."""
        sel = _check_rows(rows, self.dim)
        last = self._num_layers - 1
        inner = averaged_activation_bound(
            lambda i, j: self._block_norm(i, j, sel if j == last else None), self._num_layers)
        return inner * SIGMOID_LIPSCHITZ

    def subset_lipschitz_bound(self, rows: Sequence[int]) -> float:
        """Certified bound of the features ``rows`` (used by :class:`FeatureSubset`)."""
        return self.lipschitz_bound(rows)

    def feature_lipschitz_bounds(self) -> tuple[float, ...]:
        """Certified bound of each single feature."""
        return tuple(self.lipschitz_bound([i]) for i in range(self.dim))


class MLPEncoder(_Encoder):
    """phi(x) = sigmoid(W_n relu(... relu(W_1 (s * x) + b_1) ...) + b_n), on flat obs.

    Args:
        obs_dim: length of the observation vector (2 for ``coords``, S for ``one_hot``).
        dim: k, the number of features.
        hidden: widths of the ReLU layers.
        obs_mode: ``coords`` or ``one_hot``.
        spectral_norm: wrap each Linear in torch's spectral-norm parametrisation.
        input_scale: a fixed scale s applied to the observation first (a number or a
            length-``obs_dim`` sequence, e.g. ``1 / (grid size - 1)`` so coords lie in
            [0, 1]); default none.
        seed: seeds the initialisation (torch's global RNG is left untouched).
        generator: draw the initialisation from this generator instead of ``seed``
            (:func:`neural_samm.rng.isolated`).

    Lipschitz bounds (certified, L2 in observation units): every block norm
    ``||W_j ... W_i||_2`` is exact, the largest singular value (``torch.linalg.matrix_norm(.,
    ord=2)`` in float64) of the product of effective weights, with ``diag(s)`` folded into
    W_1. For spectral-norm layers the bound is that of the eval-mode function, which is also
    the function of the last train-mode forward (a later train-mode forward runs one more
    power iteration and moves the weights slightly).

    Examples:
        >>> enc = MLPEncoder(2, 4, hidden=(8,), seed=0)
        >>> enc(torch.zeros(3, 2)).shape, enc.names
        (torch.Size([3, 4]), ('z0', 'z1', 'z2', 'z3'))
        >>> enc.lipschitz_bound() <= enc.product_lipschitz_bound()
        True
    """

    def __init__(self, obs_dim: int, dim: int, *, hidden: Sequence[int] = (64, 64),
                 obs_mode: str = "coords", spectral_norm: bool = False,
                 input_scale: float | Sequence[float] | None = None, seed: int = 0,
                 generator: torch.Generator | None = None):
        super().__init__(dim)
        if obs_mode not in ("coords", "one_hot"):
            raise ValueError(f"MLPEncoder: obs_mode must be coords or one_hot, got {obs_mode!r}")
        if isinstance(obs_dim, bool) or not isinstance(obs_dim, int) or obs_dim < 1:
            raise ValueError(f"MLPEncoder: obs_dim must be an int >= 1, got {obs_dim!r}")
        hidden = tuple(hidden)
        if any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in hidden):
            raise ValueError(f"MLPEncoder: hidden widths must be ints >= 1, got {hidden}")
        self.obs_mode = obs_mode
        self.obs_dim = obs_dim
        self.spectral_norm = bool(spectral_norm)
        self.seed = seed
        if input_scale is None:
            scale = torch.ones(obs_dim)
        else:
            scale = torch.as_tensor(input_scale, dtype=torch.float32).flatten()
            if scale.numel() == 1:
                scale = scale.expand(obs_dim).clone()
            if scale.shape != (obs_dim,) or not torch.isfinite(scale).all():
                raise ValueError(f"MLPEncoder: input_scale must be a finite number or "
                                 f"{obs_dim} numbers, got {input_scale!r}")
        self.register_buffer("input_scale", scale)
        with isolated(seed, generator):
            widths = (obs_dim, *hidden, dim)
            layers = [nn.Linear(a, b) for a, b in itertools.pairwise(widths)]
            if self.spectral_norm:
                layers = [_spectral_norm(layer) for layer in layers]
        self.linears = nn.ModuleList(layers)
        self._num_layers = len(layers)

    def forward(self, obs: Tensor) -> Tensor:
        if obs.shape[-1:] != (self.obs_dim,):
            raise ValueError(f"MLPEncoder reads {self.obs_mode} [..., {self.obs_dim}]; got "
                             f"{tuple(obs.shape)}")
        x = obs.to(self.input_scale.dtype) * self.input_scale
        for layer in self.linears[:-1]:
            x = torch.relu(layer(x))
        return torch.sigmoid(self.linears[-1](x))

    def weight_matrices(self) -> list[Tensor]:
        """Effective weights W_1..W_n in float64, ``diag(input_scale)`` folded into W_1."""
        mats = [effective_weight(layer).to(torch.float64) for layer in self.linears]
        mats[0] = mats[0] * self.input_scale.to(torch.float64)
        return mats

    def _block_norm(self, i: int, j: int, rows: list[int] | None) -> float:
        mats = self.weight_matrices()
        prod = mats[j] if rows is None else mats[j][rows]
        for k in range(j - 1, i - 1, -1):
            prod = prod @ mats[k]
        return _matrix_norm(prod)

    def extra_repr(self) -> str:
        hidden = tuple(layer.out_features for layer in self.linears[:-1])
        return (f"{super().extra_repr()}, obs_dim={self.obs_dim}, hidden={hidden}, "
                f"spectral_norm={self.spectral_norm}")


class CNNEncoder(_Encoder):
    """phi(img) = sigmoid(W flatten(relu(conv_n ... relu(conv_1 img)))), on ``image`` obs.

    Each conv is 3 x 3, stride 1, padding 1 (the image size is kept) and followed by a
    ReLU; a Linear maps the flattened last feature map to k features. Accepts
    ``[..., in_channels, rows, cols]`` with any leading batch dims (flattened and restored).

    Args:
        in_channels: image channels (3: agent, goal, danger).
        rows, cols: image size (the grid's).
        dim: k, the number of features.
        channels: output channels of each conv layer.
        spectral_norm: wrap each conv and the Linear in torch's spectral-norm
            parametrisation. For a conv, torch normalises the ``[C_out, C_in * 9]`` reshaped
            kernel, which bounds the conv operator's norm by 3 (= sqrt(kernel area): each
            output pixel reads 9 shifted copies of the input), not 1.
        seed: seeds the initialisation (torch's global RNG is left untouched).
        generator: draw the initialisation from this generator instead of ``seed``
            (:func:`neural_samm.rng.isolated`).

    Lipschitz bounds (certified, L2 on the image): block norms are exact (SVD of the
    explicit matrix) for blocks ending in the Linear (its k rows pulled back through the
    transposed convs) and for conv blocks whose matrix has at most
    :data:`EXACT_NORM_MAX_ENTRIES` entries; a larger single conv is bounded by
    :func:`conv_operator_norm_bound` (FFT on a torus: a true upper bound, not a power
    iteration) and a larger conv block by the product of its convs' bounds.
    """

    obs_mode = "image"

    def __init__(self, *, in_channels: int = 3, rows: int, cols: int, dim: int,
                 channels: Sequence[int] = (16, 32), spectral_norm: bool = False, seed: int = 0,
                 generator: torch.Generator | None = None):
        super().__init__(dim)
        for name, v in (("in_channels", in_channels), ("rows", rows), ("cols", cols)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"CNNEncoder: {name} must be an int >= 1, got {v!r}")
        channels = tuple(channels)
        if not channels or any(isinstance(c, bool) or not isinstance(c, int) or c < 1
                               for c in channels):
            raise ValueError(f"CNNEncoder: channels must be ints >= 1, got {channels}")
        self.in_channels, self.rows, self.cols = in_channels, rows, cols
        self.spectral_norm = bool(spectral_norm)
        self.seed = seed
        with isolated(seed, generator):
            widths = (in_channels, *channels)
            convs = [nn.Conv2d(a, b, 3, padding=1) for a, b in itertools.pairwise(widths)]
            head = nn.Linear(channels[-1] * rows * cols, dim)
            if self.spectral_norm:
                convs = [_spectral_norm(conv) for conv in convs]
                head = _spectral_norm(head)
        self.convs = nn.ModuleList(convs)
        self.head = head
        self._num_layers = len(convs) + 1

    def forward(self, obs: Tensor) -> Tensor:
        shape = (self.in_channels, self.rows, self.cols)
        if obs.shape[-3:] != shape:
            raise ValueError(f"CNNEncoder reads image [..., {', '.join(map(str, shape))}]; got "
                             f"{tuple(obs.shape)}")
        lead = obs.shape[:-3]
        x = obs.to(self.head.bias.dtype).reshape(-1, *shape)
        for conv in self.convs:
            x = torch.relu(conv(x))
        z = torch.sigmoid(self.head(x.flatten(1)))
        return z.reshape(*lead, self.dim)

    def _block_norm(self, i: int, j: int, rows: list[int] | None) -> float:
        kernels = [effective_weight(c).to(torch.float64) for c in self.convs]
        if j == len(kernels):  # ends in the Linear: pull its rows back through convs j-1..i
            w = effective_weight(self.head).to(torch.float64)
            w = w if rows is None else w[rows]
            x = w.reshape(w.shape[0], -1, self.rows, self.cols)
            for k in range(j - 1, i - 1, -1):
                x = F.conv_transpose2d(x, kernels[k], padding=1)
            return _matrix_norm(x.flatten(1))
        n_in = kernels[i].shape[1] * self.rows * self.cols
        n_out = kernels[j].shape[0] * self.rows * self.cols
        if n_in * n_out <= EXACT_NORM_MAX_ENTRIES:  # materialise convs i..j on a basis
            x = torch.eye(n_in, dtype=torch.float64, device=kernels[i].device)
            x = x.reshape(n_in, kernels[i].shape[1], self.rows, self.cols)
            for k in range(i, j + 1):
                x = F.conv2d(x, kernels[k], padding=1)
            return _matrix_norm(x.flatten(1))
        if i == j:
            return conv_operator_norm_bound(kernels[i], self.rows, self.cols)
        return math.prod(self._block_norm(k, k, None) for k in range(i, j + 1))

    def extra_repr(self) -> str:
        channels = tuple(c.out_channels for c in self.convs)
        return (f"{super().extra_repr()}, image=({self.in_channels}, {self.rows}, "
                f"{self.cols}), channels={channels}, spectral_norm={self.spectral_norm}")


class LocalCNNEncoder(FeatureMap):
    """phi(img) = sigmoid(W h(agent cell) + b), h = relu(conv_n ... relu(conv_1 img)).

    A translation-equivariant "what surrounds the agent" encoder: the first conv is
    ``kernel x kernel`` (zero padding, size kept; ``kernel = 7`` sees 3 cells around each
    pixel, the radius of an objectworld's object terms), the others 1 x 1 (channel mixing),
    each followed by a ReLU; the readout takes the feature vector at the agent's cell,
    ``h_agent = sum_p img[agent, p] h(p)`` (channel 0 is the agent's one-hot), and a Linear
    maps it to k features. Unlike :class:`CNNEncoder` (a Linear over the whole flattened map,
    i.e. a separate weight per cell), every cell is described by the same function of its
    neighbourhood. Accepts ``[..., in_channels, rows, cols]``.

    No Lipschitz bound is certified (:meth:`lipschitz_bound` is None): the agent-gated
    readout is bilinear in the image, so it has no global Lipschitz constant on R^n.
    """

    obs_mode = "image"

    def __init__(self, *, in_channels: int = 3, rows: int, cols: int, dim: int,
                 channels: Sequence[int] = (16,), kernel: int = 7, seed: int = 0,
                 generator: torch.Generator | None = None):
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise ValueError(f"LocalCNNEncoder: dim must be an int >= 1, got {dim!r}")
        super().__init__(tuple(f"z{i}" for i in range(dim)))
        for name, v in (("in_channels", in_channels), ("rows", rows), ("cols", cols),
                        ("kernel", kernel)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"LocalCNNEncoder: {name} must be an int >= 1, got {v!r}")
        if kernel % 2 == 0:
            raise ValueError(f"LocalCNNEncoder: kernel must be odd, got {kernel}")
        channels = tuple(channels)
        if not channels or any(isinstance(c, bool) or not isinstance(c, int) or c < 1
                               for c in channels):
            raise ValueError(f"LocalCNNEncoder: channels must be ints >= 1, got {channels}")
        self.in_channels, self.rows, self.cols, self.kernel = in_channels, rows, cols, kernel
        self.seed = seed
        with isolated(seed, generator):
            sizes = (kernel, *([1] * (len(channels) - 1)))
            widths = (in_channels, *channels)
            self.convs = nn.ModuleList(
                nn.Conv2d(a, b, k, padding=k // 2)
                for (a, b), k in zip(itertools.pairwise(widths), sizes, strict=True))
            self.head = nn.Linear(channels[-1], dim)

    def frozen(self) -> LocalCNNEncoder:
        """Fix the encoder in place (no gradients, eval mode) and return it."""
        self.requires_grad_(False)
        self.eval()
        return self

    def forward(self, obs: Tensor) -> Tensor:
        shape = (self.in_channels, self.rows, self.cols)
        if obs.shape[-3:] != shape:
            raise ValueError(f"LocalCNNEncoder reads image [..., {', '.join(map(str, shape))}]"
                             f"; got {tuple(obs.shape)}")
        lead = obs.shape[:-3]
        img = obs.to(self.head.bias.dtype).reshape(-1, *shape)
        x = img
        for conv in self.convs:
            x = torch.relu(conv(x))
        h = (x * img[:, :1]).sum((-2, -1))  # the features at the agent's cell
        return torch.sigmoid(self.head(h)).reshape(*lead, self.dim)

    def extra_repr(self) -> str:
        channels = tuple(c.out_channels for c in self.convs)
        return (f"{super().extra_repr()}, image=({self.in_channels}, {self.rows}, "
                f"{self.cols}), channels={channels}, kernel={self.kernel}")
