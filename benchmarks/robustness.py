"""Robust training of deep experts on CartPole: plain DQN, DQN trained under attack and
SA-DQN, each scored clean and under PGD at several radii (issue 11; prints JSON).

What it runs, per seed, with the job's code (``neural-samm train-expert`` on
``configs/expert_cartpole_critic.yaml``, the CartPole preset, 50k frames, best-snapshot
selection as the preset does it), one model per training mode:

- ``plain``: no attack while training (the critic adversary at eps 0, which is the identity:
  ``tests/test_evaluate.py`` checks it);
- ``under_attack``: the critic's PGD on the learner's live Q-network at the config's eps
  (0.05) while training: the agent acts on and learns from perturbed observations;
- ``under_attack_clean_too``: the same training, each snapshot scored by the lower of its
  return under that attack and clean (``dqn.select_clean_too``; the same network as
  ``under_attack`` wherever the two scores keep the same snapshot);
- ``under_attack_half``: the same attack on half of the observations, chosen at random
  (``dqn.attack_fraction: 0.5``), the others clean: a mix of clean and attacked inputs;
- ``under_attack_ce``: training under the one-step PGD towards the worst clean action
  (``adversary.pgd_objective: target_cross_entropy``, the attack that breaks plain DQN here)
  instead of the one on the clean action's Q;
- ``under_attack_ce_clean_too``: that training, each snapshot scored by the lower of its
  return under its attack and clean (``dqn.select_clean_too``);
- ``sa_dqn``: clean training plus SA-DQN's hinge regulariser (``dqn.robust: sa_pgd``; Zhang
  et al. 2020; kappa, eps and PGD steps are ``DQNConfig``'s defaults unless ``--overrides``
  sets them, e.g. ``dqn.robust_kappa=1 dqn.robust_margin=1 dqn.robust_eps_frames=25000
  dqn.robust_select_under_attack=true``: config overrides of the ``sa_dqn`` mode only,
  recorded in the JSON; ``dqn.robust=sa_ibp`` takes the hinge on an interval bound instead
  of PGD, the paper's convex-relaxation variant, as ``configs/expert_cartpole_sa_ibp.yaml``).

Each model is then scored by ``neural-samm evaluate``'s code (``evaluate_model``): the greedy
return over ``--episodes`` episodes under the critic's PGD on the model's own Q-network at
each radius of ``--eps`` (eps 0: clean), with ``--pgd-steps`` signed-gradient steps
(default 10; the training attack of ``under_attack`` takes the config's 1), for each PGD
objective of ``--objectives`` (``adversary.pgd_objective``: the Q-value of the clean greedy
action, the config's, or SA-DQN's cross-entropy towards the worst action). Mean and spread
over seeds per mode, objective and radius are in ``summary``.

Run from the repository root::

    .venv/bin/python benchmarks/robustness.py --seeds 0 1 2          # ~5 min a model, 1 core
    .venv/bin/python benchmarks/robustness.py --seeds 0 --frames 4096 --episodes 3  # a smoke run
    .venv/bin/python benchmarks/robustness.py --modes sa_dqn --overrides dqn.robust_kappa=1
    # ^ SA-DQN as configs/expert_cartpole_sa_dqn.yaml trains it (kappa tuned on seeds 100-101)
    .venv/bin/python benchmarks/robustness.py --modes sa_dqn \
        --overrides dqn.robust=sa_ibp dqn.robust_kappa=1    # as expert_cartpole_sa_ibp.yaml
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
CONFIG = ROOT / "configs" / "expert_cartpole_critic.yaml"
OBJECTIVES = ("clean_action_q", "target_cross_entropy")
MODES = {
    "plain": ["adversary.eps=0.0"],
    "under_attack": ["adversary.pgd_objective=clean_action_q"],
    "under_attack_clean_too": ["adversary.pgd_objective=clean_action_q",
                               "dqn.select_clean_too=true"],
    "under_attack_half": ["adversary.pgd_objective=clean_action_q", "dqn.attack_fraction=0.5"],
    "under_attack_ce": ["adversary.pgd_objective=target_cross_entropy"],
    "under_attack_ce_clean_too": ["adversary.pgd_objective=target_cross_entropy",
                                  "dqn.select_clean_too=true"],
    "sa_dqn": ["adversary.eps=0.0", "dqn.robust=sa_pgd"],
}


def _one(mode: str, seed: int, frames: int | None, episodes: int, eps: list[float],
         pgd_steps: int, objectives: list[str], work: Path,
         extra: list[str] | None = None) -> dict:
    from neural_samm.config import load_config
    from neural_samm.jobs.deep_expert import train_deep_expert
    from neural_samm.jobs.evaluate import evaluate_model

    overrides = [*MODES[mode], f"seed={seed}", f"name=robustness_{mode}_{seed}",
                 "dqn.demo_episodes=1", *(extra or [])]
    if frames is not None:
        overrides.append(f"dqn.frames={frames}")
    cfg = load_config(CONFIG, overrides)
    model = work / f"{mode}_{seed}"
    t0 = time.perf_counter()
    expert = train_deep_expert(cfg, model, progress=False, command="benchmarks/robustness.py")
    wall = time.perf_counter() - t0
    returns = {}
    for objective in objectives:
        ev = evaluate_model(model, work / f"{mode}_{seed}_{objective}", episodes=episodes,
                            attacks=["critic"], eps=eps, seed=20_000 + seed,
                            pgd_steps=pgd_steps, pgd_objective=objective)
        returns[objective] = {e: v["mean_return"] for e, v in ev.table["critic"].items()}
    return {"mode": mode, "seed": seed, "overrides": list(extra or []),
            "train_wall_seconds": round(wall, 1),
            "selected_frames": expert.result.selected_frames, "returns": returns}


def _summary(runs: list[dict], eps: list[float], objectives: list[str]) -> dict:
    out: dict = {}
    for mode in MODES:
        rows = [r for r in runs if r["mode"] == mode]
        if not rows:
            continue
        out[mode] = {}
        for objective in objectives:
            out[mode][objective] = {}
            for e in (f"{x:g}" for x in eps):
                xs = [r["returns"][objective][e] for r in rows]
                out[mode][objective][e] = {
                    "mean": statistics.fmean(xs), "min": min(xs), "by_seed": xs,
                    "std": statistics.pstdev(xs) if len(xs) > 1 else 0.0}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--modes", nargs="+", choices=list(MODES), default=list(MODES))
    p.add_argument("--eps", type=float, nargs="+", default=[0.0, 0.025, 0.05, 0.1])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--frames", type=int, default=None, help="override the preset's 50k")
    p.add_argument("--pgd-steps", type=int, default=10, help="steps of the evaluation's PGD")
    p.add_argument("--objectives", nargs="+", default=list(OBJECTIVES), choices=OBJECTIVES,
                   help="what the evaluation's PGD minimises (adversary.pgd_objective)")
    p.add_argument("--overrides", nargs="*", default=[], metavar="KEY=VALUE",
                   help="config overrides of the sa_dqn mode (e.g. dqn.robust_kappa=1)")
    add_out(p)
    args = p.parse_args()
    import torch

    torch.set_num_threads(1)
    quiet_torchrl()
    runs = []
    with tempfile.TemporaryDirectory(prefix="robustness-") as tmp:
        for seed in args.seeds:
            for mode in args.modes:
                runs.append(_one(mode, seed, args.frames, args.episodes, args.eps,
                                 args.pgd_steps, args.objectives, Path(tmp),
                                 args.overrides if mode == "sa_dqn" else None))
                print(json.dumps(runs[-1]), file=sys.stderr, flush=True)
    out = {"env": "CartPole-v1", "attack": "critic (PGD on the model's own Q-network)",
           "pgd_steps": args.pgd_steps,
           "config": str(CONFIG.relative_to(ROOT)), "episodes": args.episodes,
           "frames": args.frames or "preset", "sa_dqn_overrides": list(args.overrides),
           "runs": runs,
           "summary": _summary(runs, args.eps, args.objectives)}
    emit(out, args.out)


if __name__ == "__main__":
    main()
