"""PGD through a plain ReLU MLP without autograd, as one TorchScript function.

Why hand-written: :class:`~.ball_attacks.PGDAttack` runs once per environment step while a
DQN trains under attack (batch 1 with one environment), and there autograd's per-call
machinery (building the graph, the engine, ``nn.Module`` dispatch) and then Python's own
dispatch of some 60 small tensor operations cost several times the arithmetic of a small
MLP. For a network that is a chain of ``nn.Linear`` and ``nn.ReLU`` (the deep loop's vector
Q-network, :func:`neural_samm.rl.deep.make_q_network`), the gradient of the objective with
respect to the observation is a few matrix products, and they are computed here with the
kernels autograd itself calls:

- the forward pass is the modules' own ``F.linear`` / ``torch.relu`` on the same tensors
  (:func:`mlp_forward`);
- ``d loss / d q`` is a one-hot of the target actions (``clean_action_q``) or, through the
  log-softmax, ``aten._log_softmax_backward_data`` of minus that one-hot
  (``target_cross_entropy``; :func:`objective_grad`);
- each ``nn.Linear`` passes ``g @ W`` back (what autograd's ``addmm`` / ``mm`` backward
  computes for the input), each ReLU ``aten.threshold_backward(g, relu_output, 0)``
  (:func:`mlp_input_grad`).

:func:`descend` is the whole descent (steps, projection, best iterate), run by
TorchScript's interpreter (:mod:`._script`: the same kernels without Python between them;
on the CartPole preset's network, one observation, 1.6x faster a call at one step and 1.7x
at ten than the Python loop it replaced, ``benchmarks/attack_cost.py``).
So the forward values, the gradients and the attack equal autograd's bit for bit
(``tests/test_mlp_gradient.py`` checks it on random networks, shapes and both objectives,
scripted and in plain Python, and a DQN trained under PGD with and without this path).
Anything else (convolutions, a custom ``forward``, hooks, integer or non-float inputs)
returns ``None`` from :func:`relu_mlp` and the attack keeps autograd.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.modules import module as _module_hooks

from ._script import scripted
from .projection import project_exact

__all__ = ["BODY_ATTRIBUTE", "ReluMLP", "descend", "mlp_forward", "mlp_input_grad",
           "objective", "objective_grad", "relu_mlp", "scripted_descend"]

#: a module class that sets this class attribute to the name of an ``nn.Sequential``
#: attribute declares that, for floating inputs, its ``forward(x)`` is that sequential's
#: (the deep loop's MLP Q-network does); only the class's own ``__dict__`` is read, so a
#: subclass with another ``forward`` is not taken for one
BODY_ATTRIBUTE = "relu_mlp_body"


def _has_hooks(module: nn.Module) -> bool:
    d = module.__dict__  # the hook dicts are plain instance attributes of every module
    return bool(d["_forward_hooks"] or d["_forward_pre_hooks"] or d["_backward_hooks"]
                or d.get("_backward_pre_hooks"))


def _global_hooks() -> bool:
    return bool(_module_hooks._global_forward_hooks or _module_hooks._global_forward_pre_hooks
                or _module_hooks._global_backward_hooks
                or getattr(_module_hooks, "_global_backward_pre_hooks", None))


class ReluMLP:
    """The ``nn.Linear`` layers of a Linear-ReLU-...-Linear network and their parameters,
    as :func:`relu_mlp` read them (it is called again at every attack, so they are live).

    Attributes:
        layers: the linear layers in order (a ReLU follows every one but the last).
    """

    def __init__(self, layers: list[nn.Linear], weights: list[Tensor],
                 biases: list[Tensor | None]):
        self.layers = layers
        self._weights, self._biases = weights, biases

    def parameters(self) -> tuple[list[Tensor], list[Tensor | None]]:
        """``(weights, biases)``: the layers' parameters, as the scripted functions take
        them."""
        return self._weights, self._biases


def relu_mlp(q_network, x: Tensor) -> ReluMLP | None:
    """The fast path's view of ``q_network`` for input ``x``, or ``None`` to use autograd.

    Accepted: an ``nn.Sequential`` of ``nn.Linear`` / ``nn.ReLU`` (alternating, starting and
    ending with a linear layer) or a module declaring one as its body (``BODY_ATTRIBUTE``:
    the deep loop's MLP Q-network), possibly behind
    the attacks' device wrapper, with no hooks anywhere, every parameter on ``x``'s device
    and in ``x``'s floating dtype. The classes are matched exactly, so a subclass with its
    own ``forward`` is never bypassed, and their registries (``_modules``, ``_parameters``)
    are read directly: the attack calls this at every step (one environment: once a frame),
    where ``nn.Module.__getattr__``'s fallback for each child and parameter cost more than
    the checks.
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
    children = list(net._modules.values())  # what iterating the Sequential yields
    if len(children) % 2 != 1:
        return None
    layers, weights, biases = [], [], []
    device, dtype = x.device, x.dtype
    for i, child in enumerate(children):
        want = nn.Linear if i % 2 == 0 else nn.ReLU
        if type(child) is not want or _has_hooks(child):
            return None
        if want is nn.ReLU:
            if child.inplace:
                return None
            continue
        params = child._parameters
        if "weight" not in params or "bias" not in params:  # re-registered by hand
            return None
        weight, bias = params["weight"], params["bias"]
        for p in (weight, bias):
            if p is not None and (p.dtype != dtype or p.device != device):
                return None
        layers.append(child)
        weights.append(weight)
        biases.append(bias)
    if layers[0].in_features != x.shape[-1]:
        return None
    return ReluMLP(layers, weights, biases)


# The functions below are written in the subset of Python that TorchScript compiles
# (:mod:`._script`); ``descend`` runs scripted, the others are its pieces (and are tested
# one by one against autograd).


def mlp_forward(x: Tensor, weights: list[Tensor], biases: list[Tensor | None]
                ) -> tuple[Tensor, list[Tensor]]:
    """``(q, relu_outputs)``: the network's output on ``x`` (computed as its modules
    compute it: ``F.linear`` then ``torch.relu``) and the ReLU outputs the gradient needs."""
    acts: list[Tensor] = []
    h = x
    last = len(weights) - 1
    for i in range(len(weights)):
        h = F.linear(h, weights[i], biases[i])
        if i < last:
            h = torch.relu(h)
            acts.append(h)
    return h, acts


def objective_grad(q: Tensor, target: Tensor, targeted: bool,
                   log_softmax: Tensor | None = None) -> Tensor:
    """``d / d q`` of the summed PGD objective (:func:`objective`) at ``q [*B, A]``,
    ``target [*B, 1]``: a one-hot of the target (``q[target]``), or the log-softmax's
    backward of minus that one-hot (``-log softmax(q)[target]``), as autograd computes it
    (``log_softmax``: that of ``q``, if already computed)."""
    if not targeted:
        return torch.zeros_like(q).scatter_(-1, target, 1.0)
    if log_softmax is None:
        log_softmax = torch.log_softmax(q, -1)
    minus_onehot = torch.zeros_like(q).scatter_(-1, target, -1.0)
    return torch.ops.aten._log_softmax_backward_data(minus_onehot, log_softmax, -1, q.dtype)


def mlp_input_grad(grad_q: Tensor, acts: list[Tensor], weights: list[Tensor],
                   x_shape: list[int]) -> Tensor:
    """``d (sum of the objective) / d x`` from ``grad_q = d / d q`` (shape ``[*B, A]``):
    ``g @ W`` back through each linear layer, ``threshold_backward`` through each ReLU."""
    g = grad_q.reshape(-1, grad_q.shape[-1])
    for i in range(len(weights) - 1, -1, -1):
        g = g.mm(weights[i])
        if i > 0:
            g = torch.ops.aten.threshold_backward(g, acts[i - 1].reshape(g.shape), 0.0)
    return g.reshape(x_shape)


def objective(q: Tensor, target: Tensor, targeted: bool) -> Tensor:
    """``[*B]`` the PGD objective at ``q [*B, A]`` for ``target [*B, 1]`` (lower is better for
    the adversary): ``-log softmax(q)[target]`` when ``targeted``, else ``q[target]``."""
    if targeted:
        return -torch.log_softmax(q, -1).gather(-1, target).squeeze(-1)
    return q.gather(-1, target).squeeze(-1)


def descend(obs: Tensor, start: Tensor | None, weights: list[Tensor],
            biases: list[Tensor | None], eps: float, step_size: float, steps: int,
            targeted: bool, low: Tensor | None, high: Tensor | None,
            target: Tensor | None) -> tuple[Tensor, Tensor, bool]:
    """:meth:`PGDAttack._descend` for a plain ReLU MLP: ``(best iterate, the network's
    Q-values there, whether every iterate was inside the ball)``.

    From ``start`` (``None``: ``obs`` itself; or a random point of the ball), ``steps``
    signed gradient steps of ``step_size``, each projected onto the ball
    (:func:`project_exact`), keeping the iterate with the lowest objective (the start
    included). ``target [*B]``: the actions to push towards (``None``: the clean
    observation's worst action when ``targeted``, its greedy one otherwise). The same
    operations in the same order as the autograd loop of :meth:`PGDAttack._descend`
    (tested to the bit)."""
    inside = True
    x = obs
    if start is not None:
        x = start
        inside = bool(((start.to(torch.float64) - obs.to(torch.float64)).abs() <= eps).all())
    q, acts = mlp_forward(x, weights, biases)
    if target is None:
        q0 = q if start is None else mlp_forward(obs, weights, biases)[0]
        target = q0.argmin(-1) if targeted else q0.argmax(-1)
    aim = target.unsqueeze(-1)
    event = obs.dim() - (q.dim() - 1)
    # the objective is compared, not returned: as its sign-flipped gather, [*B, 1] (the
    # targeted one is minus the log-softmax's: "lower" is "higher" there; no rounding)
    ls = torch.log_softmax(q, -1) if targeted else q
    best, best_q, best_score = x, q, ls.gather(-1, aim)
    for _ in range(steps):
        gq = objective_grad(q, aim, targeted, ls if targeted else None)
        grad = mlp_input_grad(gq, acts, weights, x.shape)
        x, ok = project_exact(x - step_size * grad.sign(), obs, eps, low, high)
        inside = inside and ok
        q, acts = mlp_forward(x, weights, biases)
        ls = torch.log_softmax(q, -1) if targeted else q
        score = ls.gather(-1, aim)
        better = score > best_score if targeted else score < best_score
        best_score = torch.where(better, score, best_score)
        best_q = torch.where(better, q, best_q)
        best = torch.where(better.reshape(list(better.shape[:-1]) + [1] * event), x, best)
    return best, best_q, inside


scripted_descend = scripted(descend)
