"""Reading a model directory (``neural-samm train-expert``'s output) back, safely.

Every file is read with the loader that cannot run code (``yaml`` safe loading with the
config's alias limit for ``card.yaml``, ``torch.load(..., weights_only=True)`` for tensors),
and every problem is one :class:`ModelDirError` line that names the file and what is wrong:
a file that is not UTF-8, not YAML, not a tensor file, a card whose ``q_network`` section is
not a network description (or asks for more than :data:`MAX_Q_PARAMETERS` parameters),
weights that do not fit the card's network, a kernel file without its two tensors.
Hand-written because each of these is a different exception type in the libraries below
(``yaml``, ``pickle``, ``torch``) and none names the file.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from ..config.yaml_io import load_yaml
from ..data import Demonstrations, load_demonstrations
from ..samdp import PerturbationKernel

__all__ = ["GRID_FILES", "MAX_Q_PARAMETERS", "MODEL_FILES", "LoadedExpert", "ModelDirError",
           "load_deep_expert"]

MODEL_FILES = ("card.yaml", "config.yaml", "metrics.json", "q_network.pt", "demos.pt")
GRID_FILES = ("policy.pt", "adversary_kernel.pt")
#: the largest Q-network a model directory may describe (200 MB of float32 weights)
MAX_Q_PARAMETERS = 50_000_000


class ModelDirError(ValueError):
    """A model directory file that cannot be used; the message starts with its path."""


@dataclass(frozen=True)
class LoadedExpert:
    """A model directory read back: its card, Q-network, demonstrations and, on grids, the
    greedy observation policy ``[S, A]`` and the adversary kernel it acted under."""

    card: dict
    q_network: nn.Module
    demos: Demonstrations
    policy: Tensor | None
    kernel: PerturbationKernel | None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0]}" if text else type(exc).__name__


def _read(path: Path, what: str, load: Callable[[Path], Any]) -> Any:
    """``load(path)``, every failure but a missing file as one line naming the file."""
    try:
        return load(path)
    except (FileNotFoundError, ModelDirError):
        raise
    except Exception as exc:
        raise ModelDirError(f"{path}: {what} ({_first_line(exc)})") from None


def _yaml_file(path: Path) -> Any:
    with path.open(encoding="utf-8") as fh:
        return load_yaml(fh)


def _tensors(path: Path) -> Any:
    return torch.load(path, map_location="cpu", weights_only=True)


def _demos(path: Path) -> Demonstrations:
    try:
        return load_demonstrations(path)
    except ValueError as exc:  # its message names the file already
        raise ModelDirError(str(exc).strip().splitlines()[0]) from None


def _count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 < value <= 1_000_000


def _network_spec(card: Any, path: Path) -> dict:
    """The card's ``q_network`` section, checked: ``obs_shape`` and ``hidden`` lists of
    positive integers, ``num_actions`` a positive integer."""
    spec = card.get("q_network") if isinstance(card, dict) else None
    if not isinstance(spec, dict):
        raise ModelDirError(f"{path}: not a model card (a mapping with a q_network section)")
    for key, ok in (("obs_shape", lambda v: isinstance(v, list) and 1 <= len(v) <= 3
                     and all(_count(x) for x in v)),
                    ("num_actions", _count),
                    ("hidden", lambda v: isinstance(v, list) and len(v) <= 16
                     and all(_count(x) for x in v))):
        if not ok(spec.get(key)):
            raise ModelDirError(f"{path}: q_network.{key} is {spec.get(key)!r}; expected "
                                + ("a positive integer" if key == "num_actions"
                                   else "a list of positive integers"))
    return spec


def load_deep_expert(model_dir: str | os.PathLike) -> LoadedExpert:
    """Read a directory written by :func:`~neural_samm.jobs.deep_expert.train_deep_expert`.

    Raises:
        FileNotFoundError: a file of :data:`MODEL_FILES` is missing (named).
        ModelDirError: a file cannot be used (named, with the reason; module docs).
    """
    from ..rl.deep import make_q_network

    root = Path(model_dir)
    for name in MODEL_FILES:
        if not (root / name).exists():
            raise FileNotFoundError(f"{root}: not a model directory; missing {name}")
    card_path = root / "card.yaml"
    card = _read(card_path, "not a readable YAML model card", _yaml_file)
    spec = _network_spec(card, card_path)
    with torch.device("meta"):  # sized before anything is allocated (an edited card)
        size = sum(p.numel() for p in make_q_network(spec["obs_shape"], spec["num_actions"],
                                                     spec["hidden"]).parameters())
    if size > MAX_Q_PARAMETERS:
        raise ModelDirError(f"{card_path}: q_network has {size:,} parameters; at most "
                            f"{MAX_Q_PARAMETERS:,} are loaded")
    q_network = make_q_network(spec["obs_shape"], spec["num_actions"], spec["hidden"])
    weights_path = root / "q_network.pt"
    weights = _read(weights_path, "not a tensor file", _tensors)
    _read(weights_path, "does not match card.yaml's q_network",
          lambda _: q_network.load_state_dict(weights))
    policy = kernel = None
    if (root / "policy.pt").exists():
        policy = _read(root / "policy.pt", "not a tensor file", _tensors)
        if not isinstance(policy, Tensor) or policy.dim() != 2:
            raise ModelDirError(f"{root / 'policy.pt'}: expected one [S, A] tensor")
        k = _read(root / "adversary_kernel.pt", "not a tensor file", _tensors)
        kernel = _read(root / "adversary_kernel.pt",
                       "expected a dict of the kernel's index and weight tensors",
                       lambda _: PerturbationKernel(k["index"], k["weight"]))
    demos = _read(root / "demos.pt", "not a demonstrations file", _demos)
    return LoadedExpert(card=card, q_network=q_network.eval(), demos=demos, policy=policy,
                        kernel=kernel)
