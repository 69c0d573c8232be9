"""The deep loop's checkpoint: one file ``dqn_checkpoint.pt`` of tensors and plain Python
numbers, strings and containers, loadable with ``torch.load(..., weights_only=True)`` and
written atomically (:func:`neural_samm.atomic.atomic_write`: temp file, fsync, rename).

It holds the online and target networks (DQNLoss's state), the optimiser, epsilon, the
counters, the replay buffer, torch's RNG state, the states of the adversary's generators
and the histories: all a resumed run needs to go on bitwise as the uninterrupted run
would (:func:`~neural_samm.rl.deep.train_dqn` reseeds and resets the env at every
checkpoint boundary, so the env's own state is not needed). ``docs/environments.md``
("Checkpoints") says why this is not ``torchrl.checkpoint``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import torch
from torchrl.objectives import HardUpdate

from ...atomic import atomic_write
from .config import DQNConfig, config_dict
from .records import History

if TYPE_CHECKING:
    from .learner import Learner

__all__ = ["CHECKPOINT_NAME", "load_checkpoint", "read_for_resume", "restore_learner",
           "restore_rng", "save_checkpoint"]

CHECKPOINT_NAME = "dqn_checkpoint.pt"
_CHECKPOINT_FORMAT = 1


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Load a :func:`~neural_samm.rl.deep.train_dqn` checkpoint with
    ``torch.load(..., weights_only=True)``.

    Returns the dict: ``format``, ``config`` (the :class:`DQNConfig` as a dict), ``frames``,
    ``updates``, ``loss`` (DQNLoss state: online and target parameters), ``q_network``,
    ``optimizer``, ``egreedy``, ``replay_buffer``, ``rng_torch``, ``rng_cuda`` (a list, empty
    on CPU), ``rng_adversary`` (the adversary's generator states), ``history`` (tensors) and
    ``attack`` (tensors). Everything is a tensor or a plain Python number/string/container.
    """
    return torch.load(Path(path), map_location=map_location, weights_only=True)


def read_for_resume(path: Path, cfg: DQNConfig, device: torch.device) -> dict | None:
    """The checkpoint at ``path`` if there is one (checked against ``cfg``), else ``None``.

    Raises:
        ValueError: an unknown format, or a config that differs in more than ``frames``.
    """
    if not path.exists():
        return None
    saved = load_checkpoint(path, device)
    if saved.get("format") != _CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint format {saved.get('format')!r} is not supported "
                         f"(expected {_CHECKPOINT_FORMAT})")
    now, old = config_dict(cfg), saved["config"]
    diff = sorted(k for k in now if k != "frames" and _norm(old.get(k)) != _norm(now[k]))
    if diff:
        raise ValueError("the checkpoint was written with a different config: "
                         + ", ".join(f"{k}={old.get(k)!r} (now {now[k]!r})" for k in diff))
    return saved


def _norm(v):
    return tuple(v) if isinstance(v, list) else v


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


def restore_learner(learner: Learner, saved: dict, cfg: DQNConfig) -> History:
    """Load the networks, optimiser, epsilon and replay buffer of ``saved`` into
    ``learner``; return the saved :class:`History`. The RNG states follow later
    (:func:`restore_rng`), once the collector is built."""
    learner.loss.load_state_dict(saved["loss"])
    learner.optimizer.load_state_dict(saved["optimizer"])
    learner.egreedy.load_state_dict(saved["egreedy"])
    learner.buffer.load_state_dict(saved["replay_buffer"])
    frames, updates = int(saved["frames"]), int(saved["updates"])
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
    """Set torch's (and CUDA's) RNG and the adversary's generators to their saved states.

    Raises:
        ValueError: the checkpoint holds a different number of adversary generators.
    """
    torch.set_rng_state(saved["rng_torch"].cpu())
    if saved["rng_cuda"]:
        torch.cuda.set_rng_state_all([t.cpu() for t in saved["rng_cuda"]])
    rngs = learner.adversary_rngs
    if len(saved["rng_adversary"]) != len(rngs):
        raise ValueError(f"the checkpoint holds {len(saved['rng_adversary'])} adversary "
                         f"generator states, the adversary has {len(rngs)}: not the same "
                         f"adversary")
    for g, st in zip(rngs, saved["rng_adversary"], strict=True):
        g.set_state(st.cpu())
