"""The whole ``neural-samm irl`` run as the grid grows: wall time of the process, beside the
cost of its parts (issue 15, item 2).

What it measures, for each grid side n (``--sizes``, default 5, 32, 100), adversary
(``--adversaries``, default uniform, critic) and seed (``--seeds``, default 0; the config's
``seed``, which draws pi^(0)): one ``neural-samm irl`` process (a fresh
Python, the CLI's defaults: exact expectations, 30 SAMM-IRL iterations, the paper's five
features, gamma 0.9) on an n x n grid with the goal in the far corner, three danger cells
((1, 1), the centre, (n - 3, 2)) and the paper grid's four start cells; n = 5 is the
default config itself (the paper grid). Per run:

- ``wall_s``: wall seconds of the process (``time.perf_counter`` around it) and
  ``cpu_s``: its user + system CPU seconds (``resource.getrusage(RUSAGE_CHILDREN)``);
- ``expert_value`` and ``expert_value_bound`` from its ``metrics.json``: the expert's value
  under its adversary and the clean optimum of the reward it earns there, an upper bound on
  any best response (``bound - value`` bounds the inner solver's optimality gap);
- ``scc``, ``pcc``, ``iterations``, ``stop_reason``;
- ``load``: the 1-minute load average before and after the process (``os.getloadavg``).

Before and after the runs it records ``machine_speed`` (``benchmarks/_report.py``: a Python
loop of 10^6 additions and one 25 x 25 float64 product): this machine's speed at small work
has moved 2x between days, and only runs at a similar speed compare.

``--root DIR`` runs the CLI of another checkout of the project (e.g. ``git archive`` of an
earlier commit unpacked in DIR) with this interpreter, so that a before/after table can be
measured in one sitting, the two interleaved by the caller.

The inner solver is :func:`~neural_samm.rl.best_response` with its defaults: the softmax
ascent up to 400 states and Frank-Wolfe with Newton steps on the face above
(:func:`~neural_samm.rl.frank_wolfe.frank_wolfe_newton`, ``method="auto"``; plain
Frank-Wolfe, the solver before, is ``method="frank_wolfe"``), from the clean greedy start
and, in the IRL iterations, the previous iterate's policy while that warm start keeps
winning (:mod:`neural_samm.irl.solvers`, ``warm_start="won_recently"``); the IRL loop also
stops at a repeated iterate (:mod:`neural_samm.irl.loop`, ``stop_reason`` "iterate
repeated"). Other processes on the machine move the wall times (the load average is
recorded); CPU seconds move less, but not nothing: on 2 cores beside two busy processes the
same run took 1.5-2.7x the CPU seconds it took on a quiet machine, so compare only runs
measured side by side (``--root``).

Run from the repository root (one JSON object on stdout, progress on stderr)::

    .venv/bin/python benchmarks/pipeline_scaling.py                 # a few minutes on 2 cores
    .venv/bin/python benchmarks/pipeline_scaling.py --sizes 5,32 --adversaries uniform
    .venv/bin/python benchmarks/pipeline_scaling.py --sizes 32,100 --seeds 0,1,2
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _report import add_out, emit, machine_speed

ROOT = Path(__file__).resolve().parent.parent


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def grid_overrides(n: int) -> list[str]:
    """The CLI overrides of the n x n grid (none for n = 5: the paper grid)."""
    if n == 5:
        return []
    danger = [[1, 1], [n // 2, n // 2], [n - 3, 2]]
    initial = [[0, 0, 0.4], [0, n - 1, 0.2], [n - 1, 0, 0.2], [n // 2, 0, 0.2]]
    return [f"env.rows={n}", f"env.cols={n}", f"env.goal=[{n - 1},{n - 1}]",
            f"env.danger={json.dumps(danger)}", f"env.initial={json.dumps(initial)}"]


def run_once(n: int, adversary: str, work: Path, timeout: float, *, seed: int = 0,
             root: Path = ROOT) -> dict:
    out = work / f"n{n}_{adversary}_s{seed}"
    cmd = [sys.executable, "-m", "neural_samm.cli", "irl", "--quiet", "--out", str(out),
           f"adversary.kind={adversary}", f"seed={seed}", *grid_overrides(n)]
    load = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=root)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    row = {"side": n, "states": n * n, "adversary": adversary, "seed": seed, "wall_s": wall,
           "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
           "load": [load, os.getloadavg()[0]], "returncode": proc.returncode}
    if proc.returncode != 0:
        row["error"] = proc.stderr.strip().splitlines()[-1:] or ["(no stderr)"]
        return row
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    for key in ("scc", "pcc", "iterations", "stop_reason", "expert_value",
                "expert_value_bound"):
        row[key] = metrics.get(key)
    if row["expert_value_bound"] is not None:
        row["expert_gap_bound"] = row["expert_value_bound"] - row["expert_value"]
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="5,32,100", help="grid sides, comma separated")
    ap.add_argument("--adversaries", default="uniform,critic")
    ap.add_argument("--seeds", default="0", help="config seeds, comma separated")
    ap.add_argument("--root", default=str(ROOT),
                    help="the checkout whose CLI runs (default: this one)")
    ap.add_argument("--timeout", type=float, default=1200.0, help="seconds per run")
    add_out(ap)
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    adversaries = args.adversaries.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    rows = []
    speed_before = machine_speed()
    _log(f"machine speed: {json.dumps(speed_before)}")
    with tempfile.TemporaryDirectory(prefix="pipeline_scaling_") as tmp:
        for n in sizes:
            for adv in adversaries:
                for seed in seeds:
                    _log(f"{n}x{n} {adv} seed {seed} ...")
                    try:
                        row = run_once(n, adv, Path(tmp), args.timeout, seed=seed,
                                       root=Path(args.root))
                    except subprocess.TimeoutExpired:
                        row = {"side": n, "states": n * n, "adversary": adv, "seed": seed,
                               "error": f"did not finish in {args.timeout:g} s"}
                    _log(f"  {json.dumps(row)}")
                    rows.append(row)
    result = {"benchmark": "pipeline_scaling", "python": platform.python_version(),
              "cpus": os.cpu_count(), "root": str(Path(args.root).resolve()),
              "load_average": os.getloadavg(),
              "machine_speed": {"before": speed_before, "after": machine_speed()},
              "runs": rows}
    emit(result, args.out)


if __name__ == "__main__":
    main()
