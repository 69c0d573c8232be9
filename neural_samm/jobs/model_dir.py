"""Reading a model directory (``neural-samm train-expert``'s output) back, safely.

Every file is read with the loader that cannot run code (``yaml`` safe loading with the
config's alias limit for ``card.yaml``, ``torch.load(..., weights_only=True)`` for tensors),
and every problem is one :class:`ModelDirError` line that names the file and what is wrong:
a file that is not UTF-8, not YAML, not a tensor file, a card whose ``q_network`` section is
not a network description (or asks for more than :data:`MAX_Q_PARAMETERS` parameters),
weights that do not fit the card's network or are not finite, demonstrations with a
non-finite entry, a kernel file without its two tensors.

:func:`check_model_dir` is the one check every job that reads a model directory runs
(``neural-samm evaluate --model``, ``irl``'s ``demos.source``): the files above, then the
directory against its card (every file the card lists, the card's config against
``config.yaml``, its metrics against ``metrics.json``, its demonstration counts against
``demos.pt``) and, on grids, ``policy.pt`` and ``adversary_kernel.pt`` against the world of
``config.yaml`` (``[S, A]``, probability rows, the epsilon-greedy policy of ``q_network.pt``;
a kernel over S states within every B(s)).

Hand-written because each of these is a different exception type in the libraries below
(``yaml``, ``pickle``, ``torch``) and none names the file.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from ..config import ConfigError, ExperimentConfig, config_to_dict, load_config, parse_config
from ..config.dqn import MAX_Q_LAYERS, MAX_Q_PARAMETERS
from ..config.errors import shown
from ..config.yaml_io import load_yaml
from ..data import Demonstrations, load_demonstrations
from ..samdp import PerturbationKernel
from ..samdp.kernel import PROB_ATOL

__all__ = ["GRID_FILES", "MAX_Q_PARAMETERS", "MODEL_FILES", "LoadedExpert", "ModelDirError",
           "check_model_dir", "load_deep_expert"]

MODEL_FILES = ("card.yaml", "config.yaml", "metrics.json", "q_network.pt", "demos.pt")
GRID_FILES = ("policy.pt", "adversary_kernel.pt")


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
        demos = load_demonstrations(path)
    except ValueError as exc:  # its message names the file already
        raise ModelDirError(str(exc).strip().splitlines()[0]) from None
    for name in ("state", "observed", "reward"):  # over the recorded steps (not padding)
        values = getattr(demos, name)
        if values.is_floating_point() and not bool(torch.isfinite(values[demos.valid]).all()):
            raise ModelDirError(f"{path}: field {name} has non-finite entries (NaN or inf)")
    return demos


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
                    ("hidden", lambda v: isinstance(v, list) and len(v) <= MAX_Q_LAYERS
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
    from ..rl.deep import make_q_network, q_network_size

    root = Path(model_dir)
    for name in MODEL_FILES:
        if not (root / name).exists():
            raise FileNotFoundError(f"{root}: not a model directory; missing {name}")
    card_path = root / "card.yaml"
    card = _read(card_path, "not a readable YAML model card", _yaml_file)
    spec = _network_spec(card, card_path)
    try:
        # sized before anything is allocated (an edited card)
        size = q_network_size(spec["obs_shape"], spec["num_actions"], spec["hidden"])
    except (ValueError, TypeError, RuntimeError) as exc:
        raise ModelDirError(f"{card_path}: q_network is not a network this package builds "
                            f"({_first_line(exc)})") from None
    if size > MAX_Q_PARAMETERS:
        raise ModelDirError(f"{card_path}: q_network has {size:,} parameters; at most "
                            f"{MAX_Q_PARAMETERS:,} are loaded")
    q_network = make_q_network(spec["obs_shape"], spec["num_actions"], spec["hidden"])
    weights_path = root / "q_network.pt"
    weights = _read(weights_path, "not a tensor file", _tensors)
    _read(weights_path, "does not match card.yaml's q_network",
          lambda _: q_network.load_state_dict(weights))
    for key, value in weights.items():
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise ModelDirError(f"{weights_path}: weight {key} has non-finite entries "
                                "(NaN or inf)")
    policy = kernel = None
    if (root / "policy.pt").exists():
        policy = _read(root / "policy.pt", "not a tensor file", _tensors)
        if not isinstance(policy, Tensor) or policy.dim() != 2:
            raise ModelDirError(f"{root / 'policy.pt'}: expected one [S, A] tensor")
        if not (root / "adversary_kernel.pt").is_file():
            raise ModelDirError(f"{root}: holds policy.pt but no adversary_kernel.pt (a grid "
                                "expert's policy comes with the kernel it was recorded under)")
        k = _read(root / "adversary_kernel.pt", "not a tensor file", _tensors)
        kernel = _read(root / "adversary_kernel.pt",
                       "expected a dict of the kernel's index and weight tensors",
                       lambda _: PerturbationKernel(k["index"], k["weight"]))
    demos = _read(root / "demos.pt", "not a demonstrations file", _demos)
    return LoadedExpert(card=card, q_network=q_network.eval(), demos=demos, policy=policy,
                        kernel=kernel)


def check_model_dir(model_dir: str | os.PathLike, *, flag: str = "--model"
                    ) -> tuple[ExperimentConfig, LoadedExpert]:
    """``(config, LoadedExpert)`` of a model directory that matches its card (module docs),
    else a :class:`ConfigError` of one line naming the file and what is wrong.

    Args:
        model_dir: the directory.
        flag: how the job's user named it (``--model``, ``demos.source``), for the errors
            about the directory itself (not one, not a model directory).
    """
    root = Path(model_dir)
    source = "command line" if flag.startswith("--") else None
    if not root.is_dir():
        raise ConfigError([f"{flag} {root}: not a directory"], source)
    try:
        loaded = load_deep_expert(root)
    except FileNotFoundError as e:  # names the missing file of MODEL_FILES
        raise ConfigError([f"{flag} {e}"], source) from None
    except ModelDirError as e:  # names the file and what is wrong with it
        raise ConfigError([str(e)]) from None
    cfg = load_config(root / "config.yaml")
    try:
        _check_card(root, loaded, cfg)
        if loaded.policy is not None:
            _check_grid_files(root, loaded, cfg)
    except ModelDirError as e:
        raise ConfigError([str(e)]) from None
    return cfg, loaded


def _check_card(root: Path, loaded: LoadedExpert, cfg: ExperimentConfig) -> None:
    """The card against the directory: metrics.json, the files it lists, its config,
    the demonstration counts it records."""
    card, card_path = loaded.card, root / "card.yaml"
    try:
        metrics = json.loads((root / "metrics.json").read_text(encoding="utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise ModelDirError(f"{root / 'metrics.json'}: not JSON text "
                            f"({type(e).__name__})") from None
    if metrics != card.get("metrics"):
        raise ModelDirError(f"{root / 'metrics.json'}: differs from card.yaml's metrics; the "
                            "directory was edited or mixed")
    listed = card.get("files", [])
    missing = [f for f in listed if not isinstance(f, str) or not (root / f).is_file()] \
        if isinstance(listed, list) else [shown(listed)]
    if missing:
        raise ModelDirError(f"{card_path}: lists {', '.join(map(str, missing))}, which the "
                            "directory does not hold")
    if not isinstance(card.get("config"), dict):
        raise ModelDirError(f"{card_path}: has no config section (the config the model was "
                            "trained with); not a card written by neural-samm train-expert")
    try:
        carded = parse_config(card["config"], source=str(card_path))
    except ConfigError as e:
        raise ModelDirError(f"{card_path}: its config is invalid ({e.errors[0]})") from None
    theirs, ours = config_to_dict(carded), config_to_dict(cfg)
    if theirs != ours:
        key, a, b = _first_difference(theirs, ours)
        raise ModelDirError(f"{card_path}: its config differs from {root / 'config.yaml'} at "
                            f"{key} ({shown(a)} in the card, {shown(b)} in config.yaml); the "
                            "directory was edited or mixed")
    recorded = metrics.get("demos") if isinstance(metrics, dict) else None
    demos = loaded.demos
    if isinstance(recorded, dict) and (recorded.get("episodes"), recorded.get("steps")) != (
            demos.num_episodes, demos.num_steps):
        raise ModelDirError(f"{root / 'demos.pt'}: holds {demos.num_episodes} episodes of "
                            f"{demos.num_steps} steps, card.yaml's metrics.demos records "
                            f"{shown(recorded.get('episodes'))} of "
                            f"{shown(recorded.get('steps'))}; the directory was edited or mixed")


def _first_difference(a: Any, b: Any, path: str = "") -> tuple[str, Any, Any]:
    """The first key path where two nested mappings differ, and the two values there."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in [*a, *(k for k in b if k not in a)]:
            if a.get(key) != b.get(key):
                return _first_difference(a.get(key), b.get(key),
                                         f"{path}.{key}" if path else str(key))
    return path or "the top level", a, b


def _check_grid_files(root: Path, loaded: LoadedExpert, cfg: ExperimentConfig) -> None:
    """``policy.pt`` and ``adversary_kernel.pt`` against the world of ``config.yaml`` and
    the Q-network (module docs)."""
    from .build import layout_grid

    path, kernel_path = root / "policy.pt", root / "adversary_kernel.pt"
    try:
        grid = layout_grid(cfg)
    except ConfigError:
        raise ModelDirError(f"{path}: a {cfg.env.kind} model has no tabular policy; the "
                            "directory was edited or mixed") from None
    samdp = grid.build()
    S, A = samdp.num_states, samdp.num_actions
    policy = loaded.policy
    if tuple(policy.shape) != (S, A):
        raise ModelDirError(f"{path}: policy must be [S, A]=[{S}, {A}] (the world of "
                            f"config.yaml), got {tuple(policy.shape)}")
    policy = policy.to(torch.float64)
    if not bool(torch.isfinite(policy).all()):
        raise ModelDirError(f"{path}: policy has non-finite entries (NaN or inf)")
    if (policy < -1e-12).any() or ((policy.sum(1) - 1).abs() > PROB_ATOL).any():
        raise ModelDirError(f"{path}: policy rows must be probability distributions over "
                            f"the {A} actions")
    obs = grid.observe(torch.arange(S), cfg.dqn.obs)
    if list(obs.shape[1:]) != list(loaded.card["q_network"]["obs_shape"]):
        raise ModelDirError(f"{root / 'card.yaml'}: q_network.obs_shape "
                            f"{loaded.card['q_network']['obs_shape']} is not the shape "
                            f"{list(obs.shape[1:])} of config.yaml's dqn.obs {cfg.dqn.obs}")
    with torch.no_grad():
        q = loaded.q_network(obs).double()
    eps, action = cfg.dqn.demo_epsilon, policy.argmax(1)
    expected = (1 - eps) * nn.functional.one_hot(action, A).double() + eps / A
    best = q.gather(1, action[:, None])[:, 0] >= q.max(1).values - 1e-6 * (1 + q.abs().max())
    bad = ((policy - expected).abs() > PROB_ATOL).any(1) | (~best if eps < 1 else False)
    if bad.any():
        raise ModelDirError(f"{path}: not the epsilon-greedy policy of q_network.pt "
                            f"(dqn.demo_epsilon {eps}) at state {int(bad.nonzero()[0, 0])}; "
                            "the directory was edited or mixed")
    kernel = loaded.kernel
    if kernel.num_states != S:
        raise ModelDirError(f"{kernel_path}: the adversary kernel covers {kernel.num_states} "
                            f"states, the world of config.yaml has {S}")
    try:
        samdp.check_kernel(kernel)
    except ValueError as e:
        raise ModelDirError(f"{kernel_path}: {e}") from None
