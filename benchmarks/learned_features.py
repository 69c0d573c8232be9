"""Learned vs handcrafted features for SAMM-IRL on the paper grid (prints JSON).

For each adversary (uniform, rs, critic) and encoder setting, the exact expert's believed
shown-state occupancy is given to neural SAMM-IRL (`neural_samm.irl.neural_samm_irl`), and
the recovered reward phi_theta(obs) w is compared with the true reward (SCC/PCC). The
handcrafted row runs SAMM-IRL on the paper's five features. Settings: an MLP on coords
(8 features), frozen at its random initialisation, after autoencoder or dynamics
pretraining (on 200 uniform-random episodes of 30 steps), and trained jointly.

Run: ``.venv/bin/python benchmarks/learned_features.py [--seeds N]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import torch

from neural_samm.config import parse_config
from neural_samm.data import sample_demonstrations
from neural_samm.eval import reward_correlation
from neural_samm.features import MLPEncoder
from neural_samm.features.pretrain import pretrain
from neural_samm.irl import samm_irl
from neural_samm.irl.neural import neural_samm_irl, shown_occupancy
from neural_samm.jobs import build_problem, train_expert

SETTINGS = ("handcrafted", "frozen", "autoencoder", "dynamics", "joint")


def run(adversaries, seeds: int) -> dict:
    problem = build_problem(parse_config({}))
    samdp, grid = problem.samdp, problem.grid
    obs = grid.observe(torch.arange(samdp.num_states), "coords")
    uniform = torch.full((samdp.num_states, 4), 0.25, dtype=torch.float64)
    demos = sample_demonstrations(samdp, uniform, None, episodes=200, max_steps=30, seed=0)
    step = demos.valid[:, :-1] & demos.valid[:, 1:]
    o = grid.observe(demos.state[:, :-1][step], "coords")
    o_next = grid.observe(demos.state[:, 1:][step], "coords")
    actions = demos.action[:, :-1][step]
    out: dict = {}
    for adv in adversaries:
        expert = train_expert(problem, adv)
        b_E = shown_occupancy(samdp, expert.result.policy, expert.kernel)
        out[adv] = {}
        for setting in SETTINGS:
            sccs, pccs, t0 = [], [], time.perf_counter()
            for seed in range(seeds):
                if setting == "handcrafted":
                    phi = problem.features
                    res = samm_irl(samdp, phi, b_E @ phi, adversary_kernel=expert.kernel,
                                   qp="projection", seed=seed)
                    recovered = phi @ res.w
                else:
                    enc = MLPEncoder(2, 8, input_scale=0.25, seed=seed)
                    if setting in ("autoencoder", "dynamics"):
                        pretrain(enc, setting, o, next_obs=o_next, actions=actions,
                                 steps=300, seed=seed)
                    recovered = neural_samm_irl(samdp, enc, obs, b_E,
                                                adversary_kernel=expert.kernel,
                                                joint=setting == "joint",
                                                seed=seed).recovered_reward
                corr = reward_correlation(problem.true_reward, recovered)
                sccs.append(corr.scc)
                pccs.append(corr.pcc)
            out[adv][setting] = {
                "scc_mean": statistics.fmean(sccs), "pcc_mean": statistics.fmean(pccs),
                "scc_std": statistics.stdev(sccs) if seeds > 1 else 0.0,
                "seconds": time.perf_counter() - t0}
            print(f"[learned_features] {adv} {setting}: SCC {out[adv][setting]['scc_mean']:.2f}",
                  file=sys.stderr)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--adversaries", default="uniform,rs,critic")
    args = parser.parse_args()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    results = run(args.adversaries.split(","), args.seeds)
    print(json.dumps({"benchmark": "learned_features", "seeds": args.seeds,
                      "torch": torch.__version__, "results": results,
                      "total_seconds": time.perf_counter() - t0}, indent=2))


if __name__ == "__main__":
    main()
