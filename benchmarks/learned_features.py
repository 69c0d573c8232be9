"""Learned vs handcrafted features for SAMM-IRL on the paper grid or an objectworld (JSON).

For each adversary (uniform, rs, critic) and encoder setting, the exact expert's believed
shown-state occupancy is given to neural SAMM-IRL (`neural_samm.irl.neural_samm_irl`), and
the recovered reward phi_theta(obs) w is compared with the true reward (SCC/PCC). The
handcrafted row runs SAMM-IRL on the paper's five features. Settings: an MLP on coords
(8 features), frozen at its random initialisation, after autoencoder or dynamics
pretraining (on 200 uniform-random episodes of 30 steps), and trained jointly; and a
:class:`~neural_samm.features.learned.LocalCNNEncoder` on images (7 x 7 conv, readout at
the agent's cell, 4 features) pretrained with the ``neighbourhood`` or ``presence``
objective (radius 3). ``--world objectworld`` runs configs/ablation_objectworld.yaml.

Run: ``.venv/bin/python benchmarks/learned_features.py [--seeds N] [--world objectworld]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

from neural_samm.config import load_config, parse_config
from neural_samm.data import sample_demonstrations
from neural_samm.eval import reward_correlation
from neural_samm.features import MLPEncoder
from neural_samm.features.learned import LocalCNNEncoder
from neural_samm.features.pretrain import pretrain
from neural_samm.irl import samm_irl
from neural_samm.irl.neural import neural_samm_irl, shown_occupancy
from neural_samm.jobs import build_problem, train_expert

SETTINGS = ("handcrafted", "frozen", "autoencoder", "dynamics", "joint", "local_neighbourhood",
            "local_presence")
OBJECTWORLD = Path(__file__).resolve().parents[1] / "configs" / "ablation_objectworld.yaml"


def run(adversaries, seeds: int, world: str = "paper") -> dict:
    cfg = parse_config({}) if world == "paper" else load_config(OBJECTWORLD)
    problem = build_problem(cfg)
    samdp, grid = problem.samdp, problem.grid
    obs = grid.observe(torch.arange(samdp.num_states), "coords")
    images = grid.observe(torch.arange(samdp.num_states), "image")
    scale = 1.0 / (max(grid.rows, grid.cols) - 1)
    uniform = torch.full((samdp.num_states, 4), 0.25, dtype=torch.float64)
    demos = sample_demonstrations(samdp, uniform, None, episodes=200, max_steps=30, seed=0)
    step = demos.valid[:, :-1] & demos.valid[:, 1:]
    o = grid.observe(demos.state[:, :-1][step], "coords")
    o_next = grid.observe(demos.state[:, 1:][step], "coords")
    actions = demos.action[:, :-1][step]
    o_img = grid.observe(demos.state[:, :-1][step], "image")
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
                elif setting.startswith("local_"):
                    enc = LocalCNNEncoder(in_channels=images.shape[1], rows=grid.rows,
                                          cols=grid.cols, dim=4, seed=seed)
                    pretrain(enc, setting.removeprefix("local_"), o_img, steps=300, seed=seed)
                    recovered = neural_samm_irl(samdp, enc.eval(), images, b_E,
                                                adversary_kernel=expert.kernel,
                                                seed=seed).recovered_reward
                else:
                    enc = MLPEncoder(2, 8, input_scale=scale, seed=seed)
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
    parser.add_argument("--world", choices=("paper", "objectworld"), default="paper")
    args = parser.parse_args()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    results = run(args.adversaries.split(","), args.seeds, args.world)
    print(json.dumps({"benchmark": "learned_features", "world": args.world,
                      "seeds": args.seeds,
                      "torch": torch.__version__, "results": results,
                      "total_seconds": time.perf_counter() - t0}, indent=2))


if __name__ == "__main__":
    main()
