"""Robust training of deep experts on the paper's grid: plain DQN, DQN trained under the
critic and SA-DQN's hinge over B(s), each scored clean and under the grid's attacks (issue
11, item 2; prints JSON).

What it runs, per seed, with the job's code (``neural-samm train-expert`` on
``configs/expert_grid_critic.yaml``: the paper's 5 x 5 grid with a terminal goal, +1 on the
goal and -1 on danger cells, 16 ``GridEnv`` sub-envs, coords observations, the grid DQN
preset, 20,480 frames), one model per training mode:

- ``plain``: no adversary while training (``adversary.kind=none``);
- ``under_attack``: the critic on the learner's live Q-network while training (the config's
  adversary: the shown state is argmin over B(s) of max_a Q, Appendix B.2 item 3);
- ``under_attack_clean_too``: the same training, with a selection the grid preset does not
  make: every 2048 frames the network is scored by the lower of its mean return
  over 64 episodes under the critic and clean (``dqn.select_clean_too``), and the best
  snapshot is kept (settings fixed before any run, not tuned);
- ``sa_set``: clean training plus SA-DQN's hinge on the greedy action's Q-margin, maximised
  exactly over B(s) (``dqn.robust: sa_set``, :func:`neural_samm.rl.deep.robust.set_regulariser`;
  ``--sa-overrides`` sets its keys, e.g. ``dqn.robust_kappa=1``);
- ``atla``: ATLA's alternation (``adversary.kind=learned``,
  :mod:`neural_samm.rl.deep.alternation`): the first 5,120 frames clean, then at every
  checkpoint boundary (every 5,120 frames) the optimal adversary of the network's greedy
  policy learned by DQN over B(s) (the kind's defaults) and trained against; the settings
  are the presets', not tuned.

Each model is then scored by ``neural-samm evaluate``'s code (``evaluate_model``, rollout seed
20000 + seed, ``--episodes`` episodes) without an attack and under each attack of
``--attacks`` (default uniform, critic and optimal, the exact optimal adversary of the
model's greedy policy, Eq. 6: the worst case; ``learned`` learns it by DQN instead, about
12 s a model; on a grid every attack chooses within B(s), the
radius is ``env.perturb_radius``, so there is no eps axis; PGD is for continuous
observations). Reported per run: mean return and success rate (episodes that reach the
goal); ``summary`` has mean, min, spread and the values by seed per mode and attack.

Run from the repository root (about 25 s a model on one core, 75 s for ``atla``)::

    .venv/bin/python benchmarks/robustness_grid.py --seeds 0 1 2 3 4
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from _report import add_out, emit, quiet_torchrl

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "expert_grid_critic.yaml"
MODES = {
    "plain": ["adversary.kind=none"],
    "under_attack": [],
    "under_attack_clean_too": ["dqn.select_every=2048", "dqn.select_episodes=64",
                               "dqn.select_clean_too=true"],
    "sa_set": ["adversary.kind=none", "dqn.robust=sa_set"],
    "atla": ["adversary.kind=learned"],
}
METRICS = ("mean_return", "success_rate")


def _one(mode: str, seed: int, episodes: int, attacks: list[str], work: Path,
         extra: list[str]) -> dict:
    from neural_samm.config import load_config
    from neural_samm.jobs.deep_expert import train_deep_expert
    from neural_samm.jobs.evaluate import evaluate_model

    overrides = [*MODES[mode], f"seed={seed}", f"name=robustness_grid_{mode}_{seed}",
                 "dqn.demo_episodes=1", *extra]
    cfg = load_config(CONFIG, overrides)
    model = work / f"{mode}_{seed}"
    t0 = time.perf_counter()
    train_deep_expert(cfg, model, progress=False, command="benchmarks/robustness_grid.py")
    wall = time.perf_counter() - t0
    ev = evaluate_model(model, work / f"{mode}_{seed}_eval", episodes=episodes,
                        attacks=["none", *attacks], seed=20_000 + seed)
    scores = {attack: {m: row[m] for m in METRICS}
              for attack, by_radius in ev.table.items() for row in by_radius.values()}
    return {"mode": mode, "seed": seed, "overrides": extra,
            "train_wall_seconds": round(wall, 1), "scores": scores,
            "exact": _exact_values(cfg, model)}


def _exact_values(cfg, model: Path) -> dict:
    """The greedy policy's E_P0 V from the tables (Eq. 4): clean and under its exact optimal
    adversary (Eq. 6); with ATLA, the last learned adversary's value too (its metrics)."""
    from neural_samm.adversaries import solve_optimal_adversary
    from neural_samm.jobs.build import build_problem
    from neural_samm.jobs.evaluate import check_model_dir
    from neural_samm.rl.deep.alternation import greedy_policy, q_table
    from neural_samm.samdp.operators import policy_evaluation

    _, loaded = check_model_dir(model)
    problem = build_problem(cfg)
    policy = greedy_policy(q_table(problem.grid, loaded.q_network, cfg.dqn.obs))
    r = problem.true_reward
    out = {"clean_value": float(policy_evaluation(problem.samdp, policy, r).value),
           "optimal_value": float(solve_optimal_adversary(problem.samdp, policy, r).value)}
    rounds = json.loads((model / "metrics.json").read_text()).get("alternation")
    if rounds:
        out["learned_value"] = rounds[-1]["learned_value"]
        out["rounds"] = rounds
    return out


def _summary(runs: list[dict]) -> dict:
    out: dict = {}
    for mode in dict.fromkeys(r["mode"] for r in runs):
        rows = [r for r in runs if r["mode"] == mode]
        out[mode] = {}
        for attack in rows[0]["scores"]:
            out[mode][attack] = {}
            for metric in METRICS:
                xs = [r["scores"][attack][metric] for r in rows]
                out[mode][attack][metric] = {
                    "mean": statistics.fmean(xs), "min": min(xs), "by_seed": xs,
                    "std": statistics.pstdev(xs) if len(xs) > 1 else 0.0}
        out[mode]["exact"] = {}
        for key in ("clean_value", "optimal_value"):
            xs = [r["exact"][key] for r in rows]
            out[mode]["exact"][key] = {"mean": statistics.fmean(xs), "min": min(xs),
                                       "by_seed": xs,
                                       "std": statistics.pstdev(xs) if len(xs) > 1 else 0.0}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--modes", nargs="+", choices=list(MODES), default=list(MODES))
    p.add_argument("--attacks", nargs="+", default=["uniform", "critic", "optimal"],
                   help="grid attacks to score under besides none")
    p.add_argument("--episodes", type=int, default=256)
    p.add_argument("--overrides", nargs="*", default=[], metavar="KEY=VALUE",
                   help="config overrides of every mode (e.g. dqn.frames=40960)")
    p.add_argument("--sa-overrides", nargs="*", default=[], metavar="KEY=VALUE",
                   help="config overrides of the sa_set mode only (e.g. dqn.robust_kappa=1)")
    add_out(p)
    args = p.parse_args()
    import torch

    torch.set_num_threads(1)
    quiet_torchrl()
    runs = []
    with tempfile.TemporaryDirectory(prefix="robustness-grid-") as tmp:
        for seed in args.seeds:
            for mode in args.modes:
                extra = list(args.overrides)
                if mode == "sa_set":
                    extra += args.sa_overrides
                runs.append(_one(mode, seed, args.episodes, args.attacks, Path(tmp), extra))
                print(json.dumps(runs[-1]), file=sys.stderr, flush=True)
    out = {"env": "paper grid (5 x 5, terminal goal, coords)",
           "config": str(CONFIG.relative_to(ROOT)), "episodes": args.episodes,
           "overrides": list(args.overrides), "sa_overrides": list(args.sa_overrides),
           "runs": runs, "summary": _summary(runs)}
    emit(out, args.out)


if __name__ == "__main__":
    main()
