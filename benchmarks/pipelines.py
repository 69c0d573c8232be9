"""Exact vs paper-faithful SARSA pipelines on the paper grid, side by side in one run.

What it measures: for each pipeline (``exact``, ``sarsa``, ``modified_sarsa``; the expert's
solver and the IRL inner solver are the same kind, ``expert.solver`` = ``irl.solver``), each
adversary (``--adversaries``, default uniform, rs, critic), each IRL method (samm,
max_margin) and each seed 0..N-1 (``--seeds``, default 2), on the default paper config
(``parse_config({}, overrides)``: the 5x5 grid of Section 6, paper_grid features and w*):

- the expert is trained once per (pipeline, adversary, seed) with
  ``neural_samm.jobs.experts.train_expert`` and shared by both methods; its wall time
  (``expert_s``) is timed apart from the IRL run's (``irl_s``, ``run_method``);
- the expert's believed feature expectations mu~_E are the exact ones (the default
  ``demos.exact``) in every pipeline, so that only the solver differs between pipelines;
- per cell (pipeline, adversary, method): mean and sample std over seeds of SCC and PCC of
  the recovered reward phi w against the true one, of the expert's value E_P0 V under its
  own adversary, of the learner's value under that adversary, of the feature gap, of the IRL
  iterations and of the wall times; per pipeline: total wall time and time per run, where a
  run is one (adversary, method, seed) and costs ``irl_s`` plus its expert's ``expert_s``
  (the expert is trained once for both methods, so ``total_s`` counts it once).

Timings are wall time (``time.perf_counter``) and process CPU time, single-threaded
(``torch.set_num_threads(1)``), after one untimed warm-up run; other jobs on the machine move
wall times (the load averages are recorded). The default run (36 runs) takes about 40 s on 2 cores.

Run from the repository root (prints one JSON object on stdout, progress on stderr)::

    .venv/bin/python benchmarks/pipelines.py
    .venv/bin/python benchmarks/pipelines.py --seeds 5 --adversaries uniform,rs --out p.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import torch

from neural_samm.config import parse_config
from neural_samm.jobs.build import build_problem
from neural_samm.jobs.experts import train_expert
from neural_samm.jobs.pipeline import expert_feature_expectations, run_method

PIPELINES = ("exact", "sarsa", "modified_sarsa")
METHODS = ("samm", "max_margin")
DEFAULT_ADVERSARIES = ("uniform", "rs", "critic")


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _stats(values: list[float]) -> dict:
    """Mean and sample standard deviation (``null`` for a single value)."""
    return {"mean": statistics.fmean(values),
            "std": statistics.stdev(values) if len(values) > 1 else None,
            "n": len(values)}


def _timed(fn, *args, **kwargs):
    """``(result, wall seconds, CPU seconds)`` of ``fn(*args, **kwargs)``."""
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - wall, time.process_time() - cpu


def _config(pipeline: str, adversary: str, method: str):
    return parse_config({}, [f"expert.solver={pipeline}", f"irl.solver={pipeline}",
                             f"adversary.kind={adversary}", f"irl.method={method}"])


def run_pipeline(pipeline: str, adversaries, methods, seeds: int) -> dict:
    """Every (adversary, method, seed) run of one pipeline, with the cell summaries."""
    runs, expert_total = [], 0.0
    start = time.perf_counter()
    for adversary in adversaries:
        for seed in range(seeds):
            cfg = _config(pipeline, adversary, methods[0])
            problem = build_problem(cfg)
            torch.manual_seed(seed)
            expert, expert_s, expert_cpu = _timed(train_expert, problem, adversary, seed=seed,
                                                  solver=cfg.expert.solver)
            expert_total += expert_s
            mu_E = expert_feature_expectations(problem, expert, cfg.demos, seed=seed)
            for method in methods:
                cfg = _config(pipeline, adversary, method)
                torch.manual_seed(seed)
                out, irl_s, irl_cpu = _timed(run_method, problem, expert, mu_E, cfg.irl.method,
                                             cfg.irl, cfg.demos, seed=seed)
                runs.append({"adversary": adversary, "method": method, "seed": seed,
                             "scc": out.scc, "pcc": out.pcc, "expert_value": out.expert_value,
                             "learner_value": out.learner_value,
                             "feature_gap": out.feature_gap,
                             "iterations": out.result.iterations,
                             "stop_reason": out.result.stop_reason,
                             "expert_s": expert_s, "expert_cpu_s": expert_cpu,
                             "irl_s": irl_s, "irl_cpu_s": irl_cpu,
                             "run_s": expert_s + irl_s})
                _log(f"  {pipeline:>14} {adversary:>8} {method:>10} seed {seed}: "
                     f"scc {out.scc:+.3f} pcc {out.pcc:+.3f} "
                     f"expert {expert_s:.2f}s irl {irl_s:.2f}s")
    total = time.perf_counter() - start

    cells = []
    for adversary in adversaries:
        for method in methods:
            rs = [r for r in runs if r["adversary"] == adversary and r["method"] == method]
            cells.append({"adversary": adversary, "method": method,
                          **{key: _stats([r[key] for r in rs])
                             for key in ("scc", "pcc", "expert_value", "learner_value",
                                         "feature_gap", "iterations", "expert_s", "irl_s",
                                         "run_s")}})
    by_method = {method: {key: _stats([r[key] for r in runs if r["method"] == method])
                          for key in ("scc", "pcc", "irl_s", "run_s")}
                 for method in methods}
    return {"pipeline": pipeline, "expert_solver": pipeline, "irl_solver": pipeline,
            "total_s": total, "expert_total_s": expert_total,
            "irl_total_s": sum(r["irl_s"] for r in runs), "runs_count": len(runs),
            "per_run_s": _stats([r["run_s"] for r in runs]),
            "by_method": by_method, "cells": cells, "runs": runs}


def machine_info() -> dict:
    return {"torch": torch.__version__, "python": platform.python_version(),
            "platform": platform.platform(), "processor": platform.processor() or None,
            "cpu_count": os.cpu_count(),
            "cpus_available": len(os.sched_getaffinity(0))
            if hasattr(os, "sched_getaffinity") else None,
            "torch_threads": torch.get_num_threads(), "loadavg_start": list(os.getloadavg())}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--adversaries", default=",".join(DEFAULT_ADVERSARIES),
                        help="comma-separated adversary kinds (default: %(default)s)")
    parser.add_argument("--methods", default=",".join(METHODS),
                        help="comma-separated IRL methods (default: %(default)s)")
    parser.add_argument("--pipelines", default=",".join(PIPELINES),
                        help="comma-separated pipelines (default: %(default)s)")
    parser.add_argument("--seeds", type=int, default=2, help="seeds 0..N-1 (default: 2)")
    parser.add_argument("--out", help="also write the JSON to this file")
    args = parser.parse_args(argv)
    adversaries = [a for a in args.adversaries.split(",") if a]
    methods = [m for m in args.methods.split(",") if m]
    pipelines = [p for p in args.pipelines.split(",") if p]
    if args.seeds < 1:
        parser.error("--seeds must be >= 1")
    for p in pipelines:
        if p not in PIPELINES:
            parser.error(f"unknown pipeline {p!r}; choose from {', '.join(PIPELINES)}")
    for a in adversaries:  # a ConfigError names a bad adversary or method before any run
        _config(pipelines[0], a, methods[0])
    for m in methods:
        _config(pipelines[0], adversaries[0], m)

    torch.set_num_threads(1)
    info = machine_info()
    cfg = _config("exact", adversaries[0], methods[0])
    _log("warm-up (untimed): exact expert + one IRL run")
    problem = build_problem(cfg)
    expert = train_expert(problem, adversaries[0], seed=0, solver="exact")
    run_method(problem, expert, expert_feature_expectations(problem, expert, cfg.demos, seed=0),
               methods[0], cfg.irl, cfg.demos, seed=0)

    start = time.perf_counter()
    results = []
    for pipeline in pipelines:
        _log(f"pipeline {pipeline}")
        results.append(run_pipeline(pipeline, adversaries, methods, args.seeds))
    total = time.perf_counter() - start
    info["loadavg_end"] = list(os.getloadavg())

    summary = {p["pipeline"]: {"total_s": p["total_s"], "per_run_s": p["per_run_s"]["mean"],
                               **{f"{m}_{k}_mean": p["by_method"][m][k]["mean"]
                                  for m in methods for k in ("scc", "pcc")}}
               for p in results}
    report = {
        "benchmark": "pipelines",
        "description": "exact vs SARSA vs modified-SARSA pipelines (expert solver = IRL inner "
                       "solver) on the default paper grid config",
        "config_base": "parse_config({}, ['expert.solver=P', 'irl.solver=P', "
                       "'adversary.kind=A', 'irl.method=M'])",
        "irl": {"iterations": cfg.irl.iterations, "inner": cfg.irl.inner, "qp": cfg.irl.qp,
                "select": cfg.irl.select, "adversary_mode": cfg.irl.adversary_mode},
        "expectations": "exact mu~_E (demos.exact=true) in every pipeline, so only the "
                        "expert and inner solvers differ",
        "timing_method": "time.perf_counter wall seconds (CPU seconds from "
                         "time.process_time alongside), torch.set_num_threads(1), after one "
                         "untimed warm-up run; expert_s is the expert's training (shared by "
                         "the methods of one adversary and seed), irl_s the run_method call, "
                         "run_s = expert_s + irl_s",
        "std": "sample standard deviation over seeds (null for one seed)",
        "adversaries": adversaries, "methods": methods, "pipelines": pipelines,
        "seeds": list(range(args.seeds)),
        "machine": info,
        "total_s": total,
        "summary": summary,
        "results": results,
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    _log(f"done in {total:.1f}s")
    return report


if __name__ == "__main__":
    main()
