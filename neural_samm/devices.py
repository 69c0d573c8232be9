"""Where a run's tensors live: the ``device`` config key and its resolution.

``device`` is ``cpu`` (the default), ``cuda`` / ``cuda:N`` (a CUDA device), or ``auto``
(the first CUDA device when ``torch.cuda.is_available()``, else the CPU). The key's *syntax*
is checked with the rest of the config (:func:`check_spec`), so a config written for a
GPU machine still validates on a laptop; whether the device *exists* is checked when a job
starts (:func:`resolve_device`), before anything is written.

What runs on the device: the tabular problem and everything computed from it (the exact
solvers, SAMM-IRL and its baselines, the metrics' inputs), learned encoders and their
pretraining, and the DQN loop's networks and replay buffer (its environments step where
they live: gymnasium's on the CPU, ``GridEnv`` on the problem's device). Some pieces run on
the CPU by design and copy to and from the device: sparse LU solves (SciPy's SuperLU),
Max-Margin's QP (SciPy / cvxpy), SARSA (a Python loop over scalars), the reward
correlations (``scipy.stats``). Exact computations agree across devices to rounding;
sampled ones (demonstrations, exploration) draw from generators on the device, whose
streams differ from the CPU's, so the same seed reproduces a run on the same kind of
device only. Files a run writes hold CPU tensors, so a model trained on a GPU loads on a
machine without one.
"""

from __future__ import annotations

import re

import torch

__all__ = ["DEVICE_CHOICES", "DeviceError", "check_spec", "cpu_state_dict", "module_device",
           "resolve_device"]

#: what ``device`` may be (``cuda:N`` picks device N)
DEVICE_CHOICES = ("auto", "cpu", "cuda", "cuda:N")
_SPEC = re.compile(r"^(auto|cpu|cuda(:\d{1,3})?)$")


class DeviceError(ValueError):
    """The requested device does not exist on this machine (one line, naming the key)."""


def check_spec(spec: str) -> str:
    """``spec`` if it is one of :data:`DEVICE_CHOICES`, else a ``ValueError`` saying what is
    allowed. Says nothing about whether the device exists (:func:`resolve_device`)."""
    if not isinstance(spec, str) or not _SPEC.match(spec):
        raise ValueError(f"must be one of {' | '.join(DEVICE_CHOICES)}, got {spec!r}")
    return spec


def resolve_device(spec: str = "cpu", *, key: str = "device") -> torch.device:
    """The ``torch.device`` of a ``device`` value on this machine.

    ``auto`` is ``cuda:0`` when CUDA is available, else ``cpu``. ``cuda`` / ``cuda:N`` on a
    machine without CUDA (or without device N) raise :class:`DeviceError`, whose message
    names ``key`` and what this machine has.
    """
    check_spec(spec)
    available = torch.cuda.is_available()
    count = torch.cuda.device_count() if available else 0
    if spec == "cpu":
        return torch.device("cpu")
    if spec == "auto":
        return torch.device("cuda", 0) if available else torch.device("cpu")
    index = int(spec.partition(":")[2] or 0)
    if not available:
        raise DeviceError(f"{key}: {spec} asked for, but torch finds no CUDA device on this "
                          f"machine (torch {torch.__version__}, CUDA build "
                          f"{torch.version.cuda or 'none'}); use cpu or auto")
    if index >= count:
        raise DeviceError(f"{key}: {spec} asked for, but this machine has {count} CUDA "
                          f"device{'s' if count != 1 else ''} (cuda:0..cuda:{count - 1}); "
                          "use one of those or auto")
    return torch.device("cuda", index)


def module_device(module: torch.nn.Module) -> torch.device:
    """The device of a module's first parameter or buffer (the CPU for a module that has
    neither, such as a handcrafted feature map)."""
    for t in module.parameters():
        return t.device
    for t in module.buffers():
        return t.device
    return torch.device("cpu")


def cpu_state_dict(module: torch.nn.Module) -> dict:
    """``module.state_dict()`` with every tensor on the CPU, for files that must load on
    any machine."""
    return {k: v.detach().cpu() if isinstance(v, torch.Tensor) else v
            for k, v in module.state_dict().items()}
