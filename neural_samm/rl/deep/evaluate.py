"""Evaluation of a trained (or any) TorchRL policy: whole episodes, their undiscounted
returns, lengths and successes."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch import Tensor, nn
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

from ...devices import module_device
from .config import is_int

__all__ = ["EvalResult", "evaluate_policy"]


@dataclass
class EvalResult:
    """What :func:`evaluate_policy` returns: ``mean_return`` / ``std_return`` (population)
    of the undiscounted returns, ``success_rate`` (fraction of episodes ended by
    ``terminated``, i.e. reaching the goal of a grid), and ``returns [E]``,
    ``lengths [E]``, ``successes [E]``."""

    mean_return: float
    std_return: float
    success_rate: float
    returns: Tensor
    lengths: Tensor
    successes: Tensor


@torch.no_grad()
def evaluate_policy(env: EnvBase, policy: Callable[[TensorDictBase], TensorDictBase],
                    episodes: int = 10, *, max_steps: int = 100_000,
                    seed: int | None = None) -> EvalResult:
    """Roll out ``policy`` (deterministic exploration, e.g. :attr:`DQNResult.policy`) for
    ``episodes`` whole episodes and summarise their undiscounted returns.

    On a batched env every sub-env contributes its first ``ceil(episodes / B)`` episodes
    (so the sample is not biased towards short episodes); the first ``episodes`` of those
    are kept, sub-env by sub-env. Success is an episode that ended with ``terminated``
    (a grid's goal; for CartPole termination is failure).

    Args:
        env: TorchRL environment (with its adversary transform, if any).
        policy: TensorDict module writing ``"action"``.
        episodes: number of episodes (>= 1).
        max_steps: safety cap on steps per sub-env; exceeding it raises.
        seed: reseed the env first (``env.set_seed``), or ``None``.

    Returns:
        :class:`EvalResult`.

    Raises:
        ValueError: bad ``episodes``/``max_steps``; RuntimeError if episodes do not end.
    """
    if not is_int(episodes) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1; got {episodes!r}")
    if not is_int(max_steps) or max_steps < 1:
        raise ValueError(f"max_steps must be an int >= 1; got {max_steps!r}")
    if seed is not None:
        env.set_seed(seed)
    # a policy on another device than the env (a DQN on a GPU, gymnasium on the CPU) reads
    # and writes copies on its own device
    where = module_device(policy) if isinstance(policy, nn.Module) else None
    env_device = env.device if env.device is not None else torch.device("cpu")
    if where is not None and where != env_device:
        def act(td: TensorDictBase) -> TensorDictBase:
            return policy(td.to(where)).to(env_device)
    else:
        act = policy
    n_envs = max(1, env.batch_size.numel())
    per_env = -(-episodes // n_envs)
    running = torch.zeros(n_envs, dtype=torch.float64)
    length = torch.zeros(n_envs, dtype=torch.int64)
    got: list[list[tuple[float, int, bool]]] = [[] for _ in range(n_envs)]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        for _ in range(max_steps):
            td = act(td)
            td, td_next = env.step_and_maybe_reset(td)
            nxt = td.get("next")
            # the tallies stay on the CPU whatever the env's device
            running += nxt.get("reward").reshape(n_envs).to("cpu", torch.float64)
            length += 1
            done = nxt.get("done").reshape(n_envs).cpu()
            if bool(done.any()):
                term = nxt.get("terminated").reshape(n_envs).cpu()
                for i in done.nonzero().flatten().tolist():
                    if len(got[i]) < per_env:
                        got[i].append((float(running[i]), int(length[i]), bool(term[i])))
                running[done] = 0.0
                length[done] = 0
            if all(len(g) >= per_env for g in got):
                break
            td = td_next
        else:
            raise RuntimeError(f"evaluate_policy: episodes did not end within {max_steps} "
                               f"steps per sub-env")
    flat = [e for g in got for e in g][:episodes]
    returns = torch.tensor([e[0] for e in flat], dtype=torch.float32)
    lengths = torch.tensor([e[1] for e in flat], dtype=torch.int64)
    successes = torch.tensor([e[2] for e in flat], dtype=torch.bool)
    return EvalResult(mean_return=float(returns.mean()),
                      std_return=float(returns.std(unbiased=False)),
                      success_rate=float(successes.float().mean()), returns=returns,
                      lengths=lengths, successes=successes)
