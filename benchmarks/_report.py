"""The end of every benchmark: its JSON on stdout (nothing else goes there) and, with
``--out``, the same text in a file; and the TorchRL logger kept off stdout (silenced, or
sent to stderr beside the progress lines).

Run as scripts (``python benchmarks/NAME.py``), the benchmarks find this module beside them.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

__all__ = ["add_out", "emit", "machine_speed", "quiet_torchrl", "torchrl_logs_to_stderr"]


def add_out(parser: argparse.ArgumentParser) -> None:
    """The ``--out FILE`` option :func:`emit` reads."""
    parser.add_argument("--out", default=None, help="also write the JSON to this file")


def emit(result: dict, out: str | Path | None, *, indent: int = 2) -> None:
    """Print ``result`` as JSON on stdout and, when ``out`` is given, write the same text
    (and a final newline) to that file, atomically (a reader never sees half of it)."""
    text = json.dumps(result, indent=indent)
    print(text, flush=True)
    if out:
        from neural_samm.atomic import atomic_write

        atomic_write(out, lambda fh: fh.write(text + "\n"))


def machine_speed(repeats: int = 5) -> dict:
    """How fast this machine runs small work right now, to compare runs of different days.

    The pipeline's small problems cost per-operation overhead (interpreter and torch
    dispatch), not arithmetic or bandwidth, and this machine's speed at such work has moved
    by 2x or more between days. Two medians over ``repeats``:

    - ``python_loop_1e6_s``: a Python ``for`` loop of 10^6 integer additions (seconds);
    - ``torch_matmul_25_us``: one ``torch.mm`` of two 25 x 25 float64 matrices, the size of
      the paper grid's dense solves (microseconds, averaged over 2,000 calls; torch's
      default threads).
    """
    import statistics
    import time

    import torch

    def loop() -> float:
        t0, total = time.perf_counter(), 0
        for i in range(1_000_000):
            total += i
        return time.perf_counter() - t0

    a = torch.rand(25, 25, dtype=torch.float64, generator=torch.Generator().manual_seed(0))

    def matmul() -> float:
        t0 = time.perf_counter()
        for _ in range(2000):
            torch.mm(a, a)
        return (time.perf_counter() - t0) / 2000 * 1e6

    matmul()  # warm-up
    return {"python_loop_1e6_s": round(statistics.median(loop() for _ in range(repeats)), 4),
            "torch_matmul_25_us": round(statistics.median(matmul() for _ in range(repeats)), 3)}


def quiet_torchrl() -> None:
    """Import TorchRL and raise its logger to WARNING: its INFO lines go to stdout, where a
    benchmark's JSON must stand alone."""
    import torchrl  # noqa: F401  (importing it installs the handler)

    logging.getLogger("torchrl").setLevel(logging.WARNING)


def torchrl_logs_to_stderr() -> None:
    """Import TorchRL and point its log handlers at stderr, keeping its INFO lines as
    progress while stdout carries only the JSON."""
    import sys

    import torchrl  # noqa: F401  (its logger exists once it is imported)

    for handler in logging.getLogger("torchrl").handlers:
        if isinstance(handler, logging.StreamHandler):
            handler.setStream(sys.stderr)
