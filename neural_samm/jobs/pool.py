"""Run independent cells of a sweep in parallel, with a progress bar and per-cell errors.

``backend="process"``: a local process pool (fork where the platform has it, so no
``__main__`` guard is needed); ``workers=1`` runs in this process. ``backend="ray"``: Ray
tasks on the cluster of ``ray.init()`` (an existing connection, or a local one started
here); ``pip install 'neural-samm[ray]'``. A cell that raises is reported with its error and
traceback; the others still run.
"""

from __future__ import annotations

import os
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_all_start_methods, get_context
from typing import Any

import torch
from tqdm import tqdm

__all__ = ["BACKENDS", "CellResult", "mp_context", "run_cells"]

BACKENDS = ("process", "ray")


@dataclass(frozen=True)
class CellResult:
    """One cell: its arguments, its return value, or its error (``None`` when it ran)."""

    args: tuple
    value: Any = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def mp_context():
    """fork where the platform has it (no ``__main__`` guard needed), else spawn."""
    return get_context("fork" if "fork" in get_all_start_methods() else "spawn")


def _guarded(fn: Callable, args: tuple) -> CellResult:
    try:
        return CellResult(args, fn(*args))
    except Exception as exc:  # a failing cell must not stop the sweep
        return CellResult(args, error=f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}")


def _stop(pool: ProcessPoolExecutor) -> None:
    """Stop a sweep now: drop the queued cells and end the workers' running ones. The
    executor's own exit waits for every queued cell (its workers catch a KeyboardInterrupt
    as a cell's error and go on to the next), which made a Ctrl-C wait for the whole sweep;
    the workers are found through the executor's ``_processes`` table, the one handle it
    keeps on them (its public API can only wait for them)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:  # SIGKILL: a forked worker inherits the CLI's SIGTERM handler
        if proc.is_alive():
            proc.kill()
    for proc in processes:
        proc.join(timeout=5)


def _ray():
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError("backend 'ray' needs Ray: pip install 'neural-samm[ray]' "
                           "(or pip install ray)") from exc
    return ray


def run_cells(fn: Callable, jobs: Sequence[tuple], *, workers: int | None = None,
              backend: str = "process", desc: str = "cells", progress: bool = True,
              on_done: Callable[[CellResult], None] | None = None,
              device: torch.device | str = "cpu") -> list[CellResult]:
    """``fn(*args)`` for every ``args`` of ``jobs``; results in the order of ``jobs``.

    Args:
        fn: a module-level (picklable) function.
        jobs: argument tuples.
        workers: processes (default ``os.cpu_count()``); with Ray, the CPUs of a local
            cluster started here (an existing cluster is used as it is).
        backend: ``process`` or ``ray``.
        desc: the progress bar's label.
        progress: show the progress bar.
        on_done: called in this process with each cell's result as it finishes (e.g. to
            keep the finished cells of a long sweep on disk).
        device: the run's device (``cfg.device``, resolved). On a CUDA device the cells run
            one after another in this process whatever ``workers`` and ``backend`` say: the
            GPU is the parallel part, and a forked worker cannot use CUDA.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}; got {backend!r}")
    jobs = [tuple(j) for j in jobs]
    workers = max(1, min(workers or os.cpu_count() or 1, max(len(jobs), 1)))
    if torch.device(device).type == "cuda":
        workers, backend = 1, "process"
    results: list[CellResult | None] = [None] * len(jobs)
    bar = tqdm(total=len(jobs), desc=desc, unit="cell", disable=not progress)
    failed = 0

    def done(i: int, res: CellResult) -> None:
        nonlocal failed
        results[i] = res
        failed += not res.ok
        if on_done is not None:
            on_done(res)
        bar.update()
        if failed:
            bar.set_postfix(failed=failed)

    try:
        if backend == "ray":
            ray = _ray()
            if not ray.is_initialized():
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            remote = ray.remote(_guarded)
            refs = {remote.remote(fn, args): i for i, args in enumerate(jobs)}
            pending = list(refs)
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                i = refs[ready[0]]
                try:
                    done(i, ray.get(ready[0]))
                except Exception as exc:  # the worker died
                    done(i, CellResult(jobs[i], error=f"{type(exc).__name__}: {exc}"))
        elif workers == 1:
            for i, args in enumerate(jobs):
                done(i, _guarded(fn, args))
        else:
            pool = ProcessPoolExecutor(workers, mp_context=mp_context())
            try:
                futures = {pool.submit(_guarded, fn, args): i for i, args in enumerate(jobs)}
                for fut in as_completed(futures):
                    i = futures[fut]
                    try:
                        done(i, fut.result())
                    except Exception as exc:  # the worker died (memory, a signal)
                        done(i, CellResult(jobs[i], error=f"{type(exc).__name__}: {exc}"))
            except BaseException:  # interrupted (Ctrl-C, SIGTERM) or on_done raised
                _stop(pool)
                raise
            pool.shutdown(wait=True)
    finally:
        bar.close()
    return results  # type: ignore[return-value]
