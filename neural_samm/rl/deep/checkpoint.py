"""The deep loop's checkpoint: one file ``dqn_checkpoint.pt`` of tensors and plain Python
numbers, strings and containers, loadable with ``torch.load(..., weights_only=True)`` and
written atomically (:func:`neural_samm.atomic.atomic_write`: temp file, fsync, rename).

It holds the online and target networks (DQNLoss's state), the optimiser, epsilon, the
counters, the replay buffer, torch's RNG state, the states of the adversary's generators
and the histories: all a resumed run needs to go on bitwise as the uninterrupted run
would (:func:`~neural_samm.rl.deep.train_dqn` reseeds and resets the env at every
checkpoint boundary, so the env's own state is not needed). ``docs/environments.md``
("Checkpoints") says why this is not ``torchrl.checkpoint``.

Reading one back checks it first (:func:`load_checkpoint`): every problem is one
:class:`CheckpointError` line that starts with the file's path and says what is wrong
(not a torch file, not ours, a missing or mistyped entry, NaN or inf weights, a frame count
that no run writes); :func:`read_for_resume` then refuses, as a :class:`ConfigError` naming
each key, a config that differs from the one it was trained with in more than a growing
``frames``.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor
from torchrl.objectives import HardUpdate

from ...atomic import atomic_write
from ...config import ConfigError
from .config import DQNConfig, config_dict, is_int
from .records import History

if TYPE_CHECKING:
    from .learner import Learner

__all__ = ["CHECKPOINT_NAME", "CheckpointError", "check_checkpoint", "load_checkpoint",
           "read_for_resume", "restore_learner", "restore_rng", "save_checkpoint"]

CHECKPOINT_NAME = "dqn_checkpoint.pt"
_CHECKPOINT_FORMAT = 1
_NOT_OURS = "not a checkpoint written by neural-samm"
#: entry -> what it holds ("tensors": a mapping of tensors)
_ENTRIES: dict[str, Any] = {
    "config": dict, "frames": int, "updates": int, "loss": "tensors", "q_network": "tensors",
    "optimizer": dict, "egreedy": "tensors", "replay_buffer": dict, "rng_torch": Tensor,
    "rng_cuda": list, "rng_adversary": list, "history": "tensors", "attack": "tensors"}
_HISTORY = ("returns", "successes", "end_frames", "losses", "loss_frames")
#: entries whose numbers must be finite: the networks, the optimiser's state, epsilon
_FINITE = ("loss", "q_network", "optimizer", "egreedy")


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed from; the message starts with its path."""


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Load a :func:`~neural_samm.rl.deep.train_dqn` checkpoint with
    ``torch.load(..., weights_only=True)`` and check it (:func:`check_checkpoint`).

    Returns the dict: ``format``, ``config`` (the :class:`DQNConfig` as a dict), ``frames``,
    ``updates``, ``loss`` (DQNLoss state: online and target parameters), ``q_network``,
    ``optimizer``, ``egreedy``, ``replay_buffer``, ``rng_torch``, ``rng_cuda`` (a list, empty
    on CPU), ``rng_adversary`` (the adversary's generator states), ``history`` (tensors),
    ``attack`` (tensors) and ``selection``. Everything is a tensor or a plain Python
    number/string/container.

    Raises:
        FileNotFoundError: no file at ``path``.
        CheckpointError: anything else (module docs).
    """
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"{path}: is a directory, not a checkpoint file")
    if path.is_file() and path.stat().st_size == 0:
        raise CheckpointError(f"{path}: an empty file, {_NOT_OURS}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch's notes on a foreign pickle
            saved = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except PermissionError as exc:
        raise CheckpointError(f"{path}: cannot be read ({exc.strerror})") from None
    except Exception as exc:
        raise CheckpointError(f"{path}: {_NOT_OURS}: {_unreadable(exc)}") from None
    check_checkpoint(saved, path)
    return saved


def _unreadable(exc: Exception) -> str:
    text = str(exc)
    found = re.search(r"unsupported (?:global:? )?GLOBAL ([\w.]+)", text, re.IGNORECASE)
    if found:
        return (f"it asks for the Python object {found.group(1)} (not run: only "
                f"tensors and plain values are loaded)")
    if "Weights only load failed" in text:
        return "not a file of tensors and plain values (torch.load with weights_only=True)"
    if "PytorchStreamReader" in text or isinstance(exc, (EOFError, OSError)):
        return "truncated, or not a torch file"
    first = text.strip().splitlines()[0][:120] if text.strip() else ""
    return f"{type(exc).__name__}: {first}"


def _kind(value: Any) -> str:
    return f"a {type(value).__name__}"


def check_checkpoint(saved: Any, path: str | Path) -> DQNConfig:
    """Check what :func:`torch.load` read from ``path`` is a checkpoint of this format;
    returns the :class:`DQNConfig` it records.

    Raises:
        CheckpointError: the first problem, naming ``path`` (module docs).
    """
    def bad(what: str) -> CheckpointError:
        return CheckpointError(f"{path}: {what}")

    if not isinstance(saved, dict):
        raise bad(f"{_NOT_OURS}: it holds {_kind(saved)}, not a mapping")
    if "format" not in saved:
        raise bad(f"{_NOT_OURS}: it has no format entry")
    if saved["format"] != _CHECKPOINT_FORMAT:
        raise bad(f"format {saved['format']!r} is not supported (this version reads "
                  f"format {_CHECKPOINT_FORMAT})")
    missing = [k for k in _ENTRIES if k not in saved]
    if missing:
        raise bad(f"{_NOT_OURS}: it has no {', '.join(missing)}")
    for key, kind in _ENTRIES.items():
        value = saved[key]
        if kind == "tensors":
            if not _tensor_map(value):
                raise bad(f"{key} is {_kind(value)}; expected a mapping of tensors")
        elif not (is_int(value) if kind is int else isinstance(value, kind)):
            raise bad(f"{key} is {_kind(value)}; expected {kind.__name__}")
    lacking = [k for k in _HISTORY if k not in saved["history"]]
    if lacking:
        raise bad(f"history has no {', '.join(lacking)}")
    rng = saved["rng_torch"]
    if not all(isinstance(t, Tensor) for t in (*saved["rng_adversary"], *saved["rng_cuda"])) \
            or rng.dtype != torch.uint8 or rng.shape != torch.get_rng_state().shape:
        raise bad("its RNG states are not those of torch's generators")
    _check_selection(saved.get("selection"), bad)
    try:
        cfg = DQNConfig(**saved["config"])
    except (ConfigError, TypeError) as exc:
        raise bad(f"its config is not a DQN config ({str(exc).splitlines()[-1].strip()})") \
            from None
    frames, batch = saved["frames"], cfg.frames_per_batch
    if frames < batch or frames % batch:
        raise bad(f"frames is {frames}; a checkpoint holds a positive multiple of its "
                  f"frames_per_batch ({batch})")
    if frames > cfg.total_frames:
        raise bad(f"frames is {frames}, beyond the {cfg.total_frames} frames of the run "
                  f"that wrote it (its config's frames)")
    if saved["updates"] < 0:
        raise bad(f"updates is {saved['updates']}; expected a count >= 0")
    for key in _FINITE:
        for name, value in _numbers(saved[key], key):
            if not _finite(value):
                raise bad(f"{name} holds NaN or inf; a training run never writes them")
    return cfg


def _tensor_map(value: Any) -> bool:
    return isinstance(value, Mapping) and all(isinstance(v, Tensor) for v in value.values())


def _check_selection(sel: Any, bad) -> None:
    """``selection`` (optional): the evaluations of :mod:`.selection`, the best network's
    weights finite."""
    if sel is None:
        return
    keys = ("frames", "returns", "best_return", "best_frames", "best_state")
    ok = isinstance(sel, dict) and all(k in sel for k in keys)
    if ok:
        listed = [*sel["frames"], *sel["returns"]] if isinstance(sel["frames"], list) \
            and isinstance(sel["returns"], list) else None
        ok = listed is not None and all(isinstance(x, (int, float)) for x in listed) \
            and isinstance(sel["best_return"], (int, float)) and is_int(sel["best_frames"]) \
            and (sel["best_state"] is None or _tensor_map(sel["best_state"]))
    if not ok:
        raise bad(f"selection is not an evaluation record (a mapping of {', '.join(keys)})")
    for name, value in _numbers(sel["best_state"] or {}, "selection.best_state"):
        if not _finite(value):
            raise bad(f"{name} holds NaN or inf; a training run never writes them")


def _numbers(value: Any, name: str) -> Iterator[tuple[str, Tensor | float]]:
    """Every tensor and float inside ``value`` (nested mappings and lists), with its path."""
    if isinstance(value, (Tensor, float)):
        yield name, value
    elif isinstance(value, Mapping):
        for k, v in value.items():
            yield from _numbers(v, f"{name}.{k}")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            yield from _numbers(v, f"{name}[{i}]")


def _finite(value: Tensor | float) -> bool:
    if isinstance(value, float):
        return value == value and abs(value) != float("inf")
    return not value.is_floating_point() or bool(torch.isfinite(value).all())


def read_for_resume(path: Path, cfg: DQNConfig, device: torch.device, *,
                    keys: str = "") -> dict | None:
    """The checkpoint at ``path`` if there is one (checked, and checked against ``cfg``),
    else ``None``. ``keys`` prefixes the key names of the errors (``"dqn."``).

    Raises:
        CheckpointError: the file cannot be resumed from (:func:`load_checkpoint`).
        ConfigError: ``cfg`` differs from the checkpoint's config in more than ``frames``,
            or asks for fewer frames than the checkpoint holds (one line per key).
    """
    if not path.exists():
        return None
    saved = load_checkpoint(path, device)
    old, now = config_dict(DQNConfig(**saved["config"])), config_dict(cfg)
    problems = [f"{keys}{k}: {_shown(now[k])}, but {path} was trained with {_shown(old[k])}"
                for k in now if k != "frames" and old[k] != now[k]]
    if saved["frames"] > cfg.total_frames:
        problems.append(f"{keys}frames: {cfg.frames} is fewer than the {saved['frames']} "
                        f"frames {path} holds; resume with {keys}frames >= {saved['frames']}")
    if problems:
        raise ConfigError(problems)
    return saved


def _shown(v: Any) -> str:
    return repr(list(v) if isinstance(v, tuple) else v)


def save_checkpoint(path: Path, cfg: DQNConfig, learner: Learner, history: History) -> None:
    """Write the checkpoint of a run at ``history.frames`` atomically to ``path``."""
    returns, successes, end_frames = history.episodes()
    losses, loss_frames = history.loss_tensors()
    state = {
        "format": _CHECKPOINT_FORMAT,
        "config": config_dict(cfg),
        "frames": history.frames,
        "updates": history.updates,
        "loss": learner.loss.state_dict(),
        "q_network": learner.q_network.state_dict(),
        "optimizer": learner.optimizer.state_dict(),
        "egreedy": learner.egreedy.state_dict(),
        "replay_buffer": learner.buffer.state_dict(),
        "rng_torch": torch.get_rng_state(),
        "rng_cuda": (torch.cuda.get_rng_state_all() if learner.device.type == "cuda"
                     else []),
        "rng_adversary": [g.get_state() for g in learner.adversary_rngs],
        "history": {"returns": returns, "successes": successes, "end_frames": end_frames,
                    "losses": losses, "loss_frames": loss_frames},
        "attack": history.attack_tensors(),
        "selection": history.selection.state_dict(),
    }
    atomic_write(path, lambda fh: torch.save(state, fh), binary=True)


def restore_learner(learner: Learner, saved: dict, cfg: DQNConfig, path: Path) -> History:
    """Load the networks, optimiser, epsilon and replay buffer of ``saved`` (read from
    ``path``) into ``learner``; return the saved :class:`History`. The RNG states follow
    later (:func:`restore_rng`), once the collector is built.

    Raises:
        CheckpointError: ``saved`` does not fit ``learner`` (the networks' shapes, the number
            of adversary generators, the replay buffer's length and values).
    """
    rngs, states = learner.adversary_rngs, saved["rng_adversary"]
    if len(states) != len(rngs) or any(s.numel() != g.get_state().numel()
                                       for s, g in zip(states, rngs, strict=True)):
        raise CheckpointError(f"{path}: holds {len(states)} adversary generator states; this "
                              f"run's adversary has {len(rngs)}: not the same adversary")
    frames, updates = int(saved["frames"]), int(saved["updates"])
    try:
        learner.loss.load_state_dict(saved["loss"])
        learner.optimizer.load_state_dict(saved["optimizer"])
        learner.egreedy.load_state_dict(saved["egreedy"])
        learner.buffer.load_state_dict(saved["replay_buffer"])
        stored = learner.buffer.storage[:len(learner.buffer)] if len(learner.buffer) else None
    except Exception as exc:
        first = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else ""
        raise CheckpointError(f"{path}: does not fit this run's networks and replay buffer "
                              f"({type(exc).__name__}: {first})") from None
    if len(learner.buffer) != min(frames, cfg.buffer_size):
        raise CheckpointError(f"{path}: its replay buffer holds {len(learner.buffer)} "
                              f"transitions; {frames} frames leave "
                              f"{min(frames, cfg.buffer_size)}")
    if stored is not None and not all(_finite(t) for t in stored.values(True, True)):
        raise CheckpointError(f"{path}: its replay buffer holds NaN or inf")
    needed = learner.buffer_keys()
    missing = [k for k in needed if stored is not None and k not in stored.keys(True)]
    if missing:  # TorchRL would fill them with zeros for every transition already stored
        raise CheckpointError(f"{path}: its replay buffer has no {', '.join(map(str, missing))}"
                              " column, which this run's regulariser reads (a checkpoint "
                              "written before it was stored); start again with --overwrite")
    if isinstance(learner.target_update, HardUpdate):
        # it copies on every target_update_every-th step(): after `updates` steps its
        # counter is updates % target_update_every
        learner.target_update.load_state_dict({"counter": updates % cfg.target_update_every})
    h = saved["history"]
    return History(frames=frames, updates=updates, returns=[h["returns"]],
                   successes=[h["successes"]], end_frames=[h["end_frames"]],
                   losses=h["losses"].tolist(), loss_frames=h["loss_frames"].tolist(),
                   attack={k: v.tolist() for k, v in saved["attack"].items()})


def restore_rng(learner: Learner, saved: dict) -> None:
    """Set torch's (and CUDA's) RNG and the adversary's generators to their saved states
    (their number is checked by :func:`restore_learner`)."""
    torch.set_rng_state(saved["rng_torch"].cpu())
    if saved["rng_cuda"]:
        torch.cuda.set_rng_state_all([t.cpu() for t in saved["rng_cuda"]])
    for g, st in zip(learner.adversary_rngs, saved["rng_adversary"], strict=True):
        g.set_state(st.cpu())
