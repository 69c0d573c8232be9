"""How much the paper-grid SAMM-IRL results depend on floating-point rounding (prints JSON).

Why: issue 15 asks for a faster inner solve on the paper grid with results "bit for bit or
within 1e-9". A faster schedule of the same ascent (two line-search trials per call) changed
one cell's SCC from 0.988 to 0.664. This benchmark shows that the cause is the pipeline's
sensitivity to rounding, not the schedule: it runs every cell twice with the *same*
mathematics and the same arithmetic per start, changing only how the best response's starts
are batched:

- ``batched``: the job's inner solver (``best_response``: the starts evaluated together, one
  call of the fused dense objective per line-search round, as ``neural-samm irl`` runs);
- ``per_start``: the same starts, steps, line search and objective, but each start evaluated
  in a call of its own (``per_start``). MKL's batched LU rounds a matrix by its place in the
  batch, so the two differ in the last bits of the ascent direction and nowhere else.

Per cell (adversary, seed; the default config otherwise, exact expectations): the largest
difference of the recovered w, SCC and PCC of both, and the number of inner solves whose
returned policies differ by more than 1e-9. The JSON ends with how many cells moved by more
than 1e-9 in w, and by more than 0.01 in SCC.

Run from the repository root::

    .venv/bin/python benchmarks/rounding.py                     # about 4 min on 2 cores
    .venv/bin/python benchmarks/rounding.py --adversaries critic --seeds 0,1
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import torch

from neural_samm.config import parse_config
from neural_samm.eval import reward_correlation
from neural_samm.irl import make_inner_solver, samm_irl
from neural_samm.jobs.build import build_problem, single_threaded
from neural_samm.jobs.experts import train_expert
from neural_samm.jobs.pipeline import expert_feature_expectations
from neural_samm.rl import PolicyResult, value_iteration
from neural_samm.rl.linear import ObservationObjective
from neural_samm.rl.policy_gradient import best_of_starts, initial_logits, per_start
from neural_samm.samdp import effective_reward

ADVERSARIES = ("uniform", "rs", "critic", "optimal")


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def per_start_solver(samdp, *, reward_on: str, restarts: int, steps: int, seed: int):
    """``best_response``'s dense path (its starts, steps, tolerance and objective) with
    each start evaluated in its own call instead of all starts in one."""
    def solve(reward, kernel, init):
        kernel = samdp.as_kernel(kernel)
        r = effective_reward(samdp, reward, kernel, reward_on)
        clean = value_iteration(samdp, r)
        objective = ObservationObjective(samdp, kernel, r)
        if not objective.model.dense:
            raise SystemExit("benchmarks/rounding.py: the problem is above the dense size")

        def single(theta):
            J, direction, values = objective(theta.unsqueeze(0))
            return float(J[0]), direction[0], values[0]

        starts = initial_logits(samdp, r, restarts, seed, init=init, clean_policy=clean.policy)
        theta, J, v, hist, finals = best_of_starts(per_start(single), starts, steps=steps,
                                                   tol=1e-10)
        return PolicyResult(policy=torch.softmax(theta, 1), value=J, values=v,
                            method="best_response", history=tuple(hist),
                            restarts=tuple(finals), bound=clean.value)
    return solve


def run_cell(adversary: str, seed: int) -> dict:
    cfg = parse_config({}, [f"adversary.kind={adversary}", f"seed={seed}"])
    problem = build_problem(cfg)
    with single_threaded():
        expert = train_expert(problem, adversary, seed=seed)
        mu_E = expert_feature_expectations(problem, expert, cfg.demos, seed=seed)
        irl = cfg.irl
        kw = dict(reward_on=problem.reward_on, restarts=irl.inner_restarts,
                  steps=irl.inner_steps, seed=seed)
        out = {}
        for name, solver in (("batched", make_inner_solver(problem.samdp, irl.inner, **kw)),
                             ("per_start", per_start_solver(problem.samdp, **kw))):
            policies = []

            def recording(reward, kernel, init, solver=solver, policies=policies):
                result = solver(reward, kernel, init)
                policies.append(result.policy)
                return result

            t = time.process_time()
            res = samm_irl(problem.samdp, problem.features, mu_E, adversary_kernel=expert.kernel,
                           inner=irl.inner, solver=recording, qp=irl.qp, select=irl.select,
                           iterations=irl.iterations, tol=irl.tol, seed=seed,
                           reward_on=problem.reward_on, expectations="exact")
            corr = reward_correlation(problem.true_reward, problem.features @ res.w)
            out[name] = {"w": res.w, "scc": corr.scc, "pcc": corr.pcc, "policies": policies,
                         "cpu_s": time.process_time() - t}
    a, b = out["batched"], out["per_start"]
    n = min(len(a["policies"]), len(b["policies"]))
    first = next((i for i in range(n)
                  if float((a["policies"][i] - b["policies"][i]).abs().max()) > 1e-9), None)
    return {"adversary": adversary, "seed": seed,
            "w_max_diff": float((a["w"] - b["w"]).abs().max()),
            "scc": {"batched": a["scc"], "per_start": b["scc"]},
            "pcc": {"batched": a["pcc"], "per_start": b["pcc"]},
            "inner_solves": [len(a["policies"]), len(b["policies"])],
            "first_solve_differing_1e-9": first,
            "cpu_s": {"batched": a["cpu_s"], "per_start": b["cpu_s"]}}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--adversaries", default=",".join(ADVERSARIES))
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)
    adversaries = [a for a in args.adversaries.split(",") if a]
    unknown = sorted(set(adversaries) - set(ADVERSARIES))
    if unknown:
        raise SystemExit(f"benchmarks/rounding.py: --adversaries: unknown {', '.join(unknown)}; "
                         f"allowed: {', '.join(ADVERSARIES)}")
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s]
    except ValueError:
        raise SystemExit("benchmarks/rounding.py: --seeds must be integers separated by "
                         "commas") from None
    cells = []
    for adversary in adversaries:
        for seed in seeds:
            cell = run_cell(adversary, seed)
            cells.append(cell)
            _log(f"{adversary:>8} seed {seed}: w diff {cell['w_max_diff']:.2e}, scc "
                 f"{cell['scc']['batched']:.6f} / {cell['scc']['per_start']:.6f}")
    result = {"benchmark": "rounding", "machine": platform.processor() or platform.machine(),
              "torch": torch.__version__,
              "cells_w_beyond_1e-9": sum(c["w_max_diff"] > 1e-9 for c in cells),
              "cells_scc_beyond_0.01": sum(abs(c["scc"]["batched"] - c["scc"]["per_start"])
                                           > 0.01 for c in cells),
              "cells": cells}
    text = json.dumps(result, indent=2)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
