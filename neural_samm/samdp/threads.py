"""Small tabular problems on one torch thread, whatever the caller's setting.

Why: on problems of up to :data:`~neural_samm.samdp.operators.DENSE_MAX_STATES` states each
torch operation works on a few hundred numbers, so a second intra-op thread has nothing to
gain; but some operations still open a parallel region (batched LU factorisations, small
broadcast matmuls), and after each region the pool's worker threads wait by spinning. On a
quiet machine that costs little; beside other processes (a sweep, a second run) the spinning
workers and the waits for a descheduled worker made the README's tour 2.6x slower at
torch's default two threads than at one beside two busy processes, 6-12x beside two DQN
trainings, and doubled its CPU time on a quiet machine (``benchmarks/threads.py``, issue
15). Torch has no
per-operation thread setting, so the public tabular solvers run small CPU problems inside
:func:`single_threaded`: the thread count is 1 for the duration of the call and restored on
return (also on an exception); the caller's setting is what it was before the call.

Concurrency: :func:`single_threaded` counts the blocks in progress across Python threads and
the first to enter saves the setting, the last to leave restores it, so solvers called from
several Python threads at once still leave the setting as found. Torch work that the caller
runs *concurrently* in another Python thread does run on one thread while a solver call is in
progress (torch's setting is per process).

Results do not change: the same operations run in the same order; parallel reductions that
sum in a thread-dependent order (learned encoders) are exactly why the jobs were already
single-threaded (:func:`neural_samm.jobs.build.single_threaded` is this function).
"""

from __future__ import annotations

import contextlib
import functools
import threading
from collections.abc import Callable, Iterator
from typing import TypeVar

import torch

__all__ = ["single_threaded", "small_problem_single_threaded"]

F = TypeVar("F", bound=Callable)

_lock = threading.Lock()
_depth = 0
_saved = 1


@contextlib.contextmanager
def single_threaded() -> Iterator[None]:
    """Run the block on one torch thread; the setting found on entry is restored when the
    last concurrent block leaves (module docs)."""
    global _depth, _saved
    with _lock:
        if _depth == 0:
            _saved = torch.get_num_threads()
            if _saved != 1:
                torch.set_num_threads(1)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0 and _saved != 1:
                torch.set_num_threads(_saved)


def small_problem_single_threaded(fn: F) -> F:
    """Decorate a solver whose first argument is a :class:`TabularSAMDP`: on CPU problems of
    up to ``DENSE_MAX_STATES`` states it runs in :func:`single_threaded` (module docs)."""
    @functools.wraps(fn)
    def wrapper(samdp, *args, **kwargs):
        from .operators import DENSE_MAX_STATES  # operators itself uses this decorator

        if (_depth or torch.get_num_threads() == 1 or samdp.num_states > DENSE_MAX_STATES
                or samdp.device.type != "cpu"):
            return fn(samdp, *args, **kwargs)
        with single_threaded():
            return fn(samdp, *args, **kwargs)
    return wrapper  # type: ignore[return-value]
