"""Randomness: where a public function's random numbers come from.

Every public function that draws random numbers takes ``generator: torch.Generator | None``
beside its ``seed``. The rule is the same everywhere (:func:`resolve`):

- ``generator`` given: the draws come from it and advance it (``seed`` is ignored); pass one
  generator to several calls to chain them, as numpy and torch users do;
- otherwise the function makes its own ``torch.Generator().manual_seed(seed)``: the same
  seed gives the same result, whatever ran before.

The library never seeds torch's global RNG for the caller. Where a well-kept library only
draws from the global RNG (``torch.nn`` initialisers, TorchRL's epsilon-greedy module and
replay-buffer samplers), the work runs inside :func:`isolated`, which seeds a fork of the
global RNG and restores the caller's state on the way out.

Jobs make the generators of a run from its config's ``seed``: each component (expert,
demonstrations, IRL starts, encoder initialisation) gets its own generator seeded from it,
so adding a random draw to one component does not shift the numbers of another, and a
run is reproduced from ``config.yaml`` alone.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np
import torch

__all__ = ["child_seed", "isolated", "numpy_rng", "resolve", "round_seed"]

#: child seeds drawn from a generator lie in [0, 2^63)
_SEED_BOUND = 2**63 - 1


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    return int(seed)


def resolve(seed: int | None = 0, generator: torch.Generator | None = None, *,
            device: str | torch.device | None = None) -> torch.Generator:
    """The generator a function draws from: ``generator`` itself when given, else a new one
    seeded with ``seed`` (``None``: a non-deterministic seed) on ``device`` (module docs)."""
    if generator is not None:
        if not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator, got "
                            f"{type(generator).__name__}")
        return generator
    gen = torch.Generator(device=device or "cpu")
    if seed is None:
        gen.seed()
    else:
        gen.manual_seed(_check_seed(seed))
    return gen


def round_seed(seed: int, k: int) -> int:
    """The seed of round ``k`` of a run seeded with ``seed`` (SAMM-IRL's k-th sampled
    measurement of the learner; MCE's learner samples use round 1), in [0, 2^63) so that any
    config seed (up to 2^63 - 1) gives a seed torch accepts."""
    return (int(seed) * 100_003 + int(k)) % 2**63


def child_seed(generator: torch.Generator) -> int:
    """An int seed drawn from ``generator`` (advancing it), for a library that only takes
    int seeds (numpy, TorchRL's ``set_seed``)."""
    return int(torch.randint(_SEED_BOUND, (), generator=generator, device=generator.device))


def numpy_rng(seed: int | None = 0, generator: torch.Generator | None = None
              ) -> np.random.Generator:
    """A numpy generator under the rule of :func:`resolve`: from ``generator`` (one child
    seed drawn from it) when given, else ``np.random.default_rng(seed)``."""
    if generator is not None:
        return np.random.default_rng(child_seed(resolve(None, generator)))
    return np.random.default_rng(None if seed is None else _check_seed(seed))


@contextlib.contextmanager
def isolated(seed: int | None = 0, generator: torch.Generator | None = None,
             *, cuda: bool = False) -> Iterator[None]:
    """Run the block on torch's global RNG seeded by ``seed`` (or by a child seed of
    ``generator``), and give the caller its own RNG state back afterwards: for code that
    can only draw from the global RNG. ``cuda`` forks the CUDA generators too."""
    start = child_seed(generator) if generator is not None else seed
    devices = list(range(torch.cuda.device_count())) if cuda else []
    with torch.random.fork_rng(devices=devices):
        if start is None:
            torch.seed()
        else:
            torch.manual_seed(_check_seed(start))
        yield
