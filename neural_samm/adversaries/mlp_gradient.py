"""The PGD objective's input gradient through a plain ReLU MLP, without autograd.

Why hand-written: :class:`~.ball_attacks.PGDAttack` runs once per environment step while a
DQN trains under attack (batch 1 with one environment), and there autograd's per-call
machinery (building the graph, the engine, ``nn.Module`` dispatch) costs several times the
arithmetic of a small MLP. For a network that is a chain of ``nn.Linear`` and ``nn.ReLU``
(the deep loop's vector Q-network, :func:`neural_samm.rl.deep.make_q_network`), the
gradient of the objective with respect to the observation is a few matrix products, and
they are computed here with the kernels autograd itself calls:

- the forward pass is the modules' own ``F.linear`` / ``torch.relu`` on the same tensors;
- ``d loss / d q`` is a one-hot of the target actions (``clean_action_q``) or, through the
  log-softmax, ``aten._log_softmax_backward_data`` of minus that one-hot
  (``target_cross_entropy``);
- each ``nn.Linear`` passes ``g @ W`` back (what autograd's ``addmm`` / ``mm`` backward
  computes for the input), each ReLU ``aten.threshold_backward(g, relu_output, 0)``.

So the forward values and the gradients equal autograd's bit for bit
(``tests/test_mlp_gradient.py`` checks it on random networks, shapes and both objectives,
and a DQN trained under PGD with and without this path). Anything else (convolutions, a
custom ``forward``, hooks, integer or non-float inputs) returns ``None`` from
:func:`relu_mlp` and the attack keeps autograd.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.modules import module as _module_hooks

__all__ = ["BODY_ATTRIBUTE", "ReluMLP", "objective_grad", "relu_mlp"]

#: a module class that sets this class attribute to the name of an ``nn.Sequential``
#: attribute declares that, for floating inputs, its ``forward(x)`` is that sequential's
#: (the deep loop's MLP Q-network does); only the class's own ``__dict__`` is read, so a
#: subclass with another ``forward`` is not taken for one
BODY_ATTRIBUTE = "relu_mlp_body"


def _has_hooks(module: nn.Module) -> bool:
    return bool(module._forward_hooks or module._forward_pre_hooks or module._backward_hooks
                or getattr(module, "_backward_pre_hooks", None))


def _global_hooks() -> bool:
    return bool(_module_hooks._global_forward_hooks or _module_hooks._global_forward_pre_hooks
                or _module_hooks._global_backward_hooks
                or getattr(_module_hooks, "_global_backward_pre_hooks", None))


class ReluMLP:
    """The ``nn.Linear`` layers of a Linear-ReLU-...-Linear network, read live at each call.

    Attributes:
        layers: the linear layers in order (a ReLU follows every one but the last).
    """

    def __init__(self, layers: list[nn.Linear]):
        self.layers = layers

    def forward(self, x: Tensor) -> tuple[Tensor, list[Tensor]]:
        """``(q, relu_outputs)``: the network's output on ``x`` (computed as the modules
        compute it) and the ReLU outputs the gradient needs."""
        acts = []
        h = x
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            h = F.linear(h, layer.weight, layer.bias)
            if i < last:
                h = torch.relu(h)
                acts.append(h)
        return h, acts

    def input_grad(self, grad_q: Tensor, acts: list[Tensor], x_shape: torch.Size) -> Tensor:
        """``d (sum of the objective) / d x`` from ``grad_q = d / d q`` (shape ``[*B, A]``)."""
        g = grad_q.reshape(-1, grad_q.shape[-1])
        for i in range(len(self.layers) - 1, -1, -1):
            g = g.mm(self.layers[i].weight)
            if i > 0:
                h = acts[i - 1]
                g = torch.ops.aten.threshold_backward(g, h.reshape(g.shape), 0)
        return g.reshape(x_shape)


def relu_mlp(q_network, x: Tensor) -> ReluMLP | None:
    """The fast path's view of ``q_network`` for input ``x``, or ``None`` to use autograd.

    Accepted: an ``nn.Sequential`` of ``nn.Linear`` / ``nn.ReLU`` (alternating, starting and
    ending with a linear layer) or a module declaring one as its body (``BODY_ATTRIBUTE``:
    the deep loop's MLP Q-network), possibly behind
    the attacks' device wrapper, with no hooks anywhere, every parameter on ``x``'s device
    and in ``x``'s floating dtype. The classes are matched exactly, so a subclass with its
    own ``forward`` is never bypassed.
    """
    net = getattr(q_network, "module", q_network) if not isinstance(q_network, nn.Module) \
        else q_network
    if not isinstance(net, nn.Module) or not x.is_floating_point() or x.dim() < 1:
        return None
    body = type(net).__dict__.get(BODY_ATTRIBUTE)  # declared by the class itself only
    if body is not None:
        if _has_hooks(net):
            return None
        net = getattr(net, body)
    if type(net) is not nn.Sequential or _has_hooks(net) or _global_hooks():
        return None
    children = list(net)
    if len(children) % 2 != 1:
        return None
    layers = []
    for i, child in enumerate(children):
        want = nn.Linear if i % 2 == 0 else nn.ReLU
        if type(child) is not want or _has_hooks(child):
            return None
        if want is nn.ReLU:
            if child.inplace:
                return None
            continue
        w, b = child.weight, child.bias
        if w.device != x.device or w.dtype != x.dtype or (
                b is not None and (b.device != x.device or b.dtype != x.dtype)):
            return None
        layers.append(child)
    if layers[0].in_features != x.shape[-1]:
        return None
    return ReluMLP(layers)


def objective_grad(q: Tensor, target: Tensor, targeted: bool) -> Tensor:
    """``d / d q`` of the summed PGD objective (:meth:`PGDAttack._loss`) at ``q [*B, A]``,
    ``target [*B, 1]``: a one-hot of the target (``q[target]``), or the log-softmax's
    backward of minus that one-hot (``-log softmax(q)[target]``), as autograd computes it."""
    if not targeted:
        return torch.zeros_like(q).scatter_(-1, target, 1.0)
    minus_onehot = torch.zeros_like(q).scatter_(-1, target, -1.0)
    return torch.ops.aten._log_softmax_backward_data(minus_onehot, torch.log_softmax(q, -1),
                                                     -1, q.dtype)
