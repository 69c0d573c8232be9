"""The learned adversary on CartPole against PGD at the same radius (issue 11; prints JSON).

For each shipped CartPole model (``--models``), radius (``--eps``) and director seed
(``--seeds``): the greedy victim's return over ``--episodes`` episodes (the same rollout
seed for every attack) clean, under 10-step PGD aimed at the worst clean action
(``pgd_objective: target_cross_entropy``, SA-DQN's attack, the strongest myopic one), under
PGD on the clean action's Q-value (the critic's default objective), and under the learned
adversary (``adversary.kind: learned``: a PA-AD director learned by DQN in the adversary's
MDP of the fixed victim, the same 10-step targeted PGD as its actor;
:mod:`neural_samm.rl.deep.director`). Issue 11's anchor: the learned adversary lowers the
return more than PGD at the same eps.

Each attack is built by the adversary kinds' environment faces and rolled out by
``evaluate_policy`` behind the ``ObservationAttack`` transform, the code
``neural-samm evaluate`` runs; nothing here was tuned (the learned kind's defaults: the
CartPole DQN preset at ``--frames`` frames).

Run from the repository root::

    .venv/bin/python benchmarks/learned_adversary_cartpole.py              # ~30-60 min on 1 core
    .venv/bin/python benchmarks/learned_adversary_cartpole.py --models cartpole_dqn --eps 0.1 \\
        --seeds 0 --frames 5120
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

from _report import add_out, emit, quiet_torchrl

ROOT = Path(__file__).resolve().parent.parent


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _returns(q, attack, episodes: int, seed: int) -> dict:
    from torchrl.modules import QValueActor

    from neural_samm.adversaries.transform import ObservationAttack, append_attack
    from neural_samm.jobs.deep_expert import cartpole_env
    from neural_samm.rl.deep import evaluate_policy

    env = cartpole_env()
    env.set_seed(seed)
    if attack is not None:
        env = append_attack(env, ObservationAttack(attack))
    actor = QValueActor(q, in_keys=["observation"], spec=env.action_spec_unbatched)
    res = evaluate_policy(env, actor, episodes, seed=seed)
    return {"mean_return": res.mean_return, "std_return": res.std_return}


def run(model: str, eps: float, seeds: list[int], frames: int, episodes: int,
        rollout_seed: int) -> dict:
    from neural_samm.adversaries import make_adversary
    from neural_samm.adversaries.ball_attacks import PGDAttack
    from neural_samm.jobs.deep_expert import cartpole_env
    from neural_samm.jobs.model_dir import check_model_dir

    cfg, loaded = check_model_dir(ROOT / "models" / model)
    if cfg.env.kind != "cartpole":
        raise SystemExit(f"benchmarks/learned_adversary_cartpole.py: models/{model} is not a "
                         f"CartPole model (env.kind {cfg.env.kind})")
    q = loaded.q_network
    out = {"model": model, "eps": eps,
           "clean": _returns(q, None, episodes, rollout_seed),
           "pgd_worst_action": _returns(q, PGDAttack(q, eps, steps=10, targeted=True),
                                        episodes, rollout_seed),
           "pgd_clean_action_q": _returns(q, PGDAttack(q, eps, steps=10), episodes,
                                          rollout_seed),
           "learned": []}
    _log(f"{model} eps {eps}: clean {out['clean']['mean_return']:.1f}, PGD worst action "
         f"{out['pgd_worst_action']['mean_return']:.1f}, PGD clean-action Q "
         f"{out['pgd_clean_action_q']['mean_return']:.1f}")
    for seed in seeds:
        t = time.perf_counter()
        adversary = make_adversary("learned", eps=eps, frames=frames, dqn_seed=seed,
                                   pgd_steps=10)
        attack = adversary.env_attack(q_network=q, env_fn=cartpole_env)
        train_s = time.perf_counter() - t
        got = _returns(q, attack, episodes, rollout_seed)
        out["learned"].append({"seed": seed, **got, "train_seconds": train_s})
        _log(f"  learned, seed {seed}: {got['mean_return']:.1f} (trained {train_s:.0f} s)")
    means = [r["mean_return"] for r in out["learned"]]
    out["learned_mean"] = statistics.fmean(means) if means else None
    out["learned_beats_pgd_on"] = sum(m < out["pgd_worst_action"]["mean_return"]
                                      for m in means)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["cartpole_dqn", "cartpole_sa_dqn"])
    ap.add_argument("--eps", type=float, nargs="+", default=[0.05, 0.1])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--frames", type=int, default=20_480)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--rollout-seed", type=int, default=20_000)
    add_out(ap)
    args = ap.parse_args(argv)
    for name in args.models:
        if not (ROOT / "models" / name).is_dir():
            raise SystemExit(f"benchmarks/learned_adversary_cartpole.py: --models: no "
                             f"models/{name}")
    quiet_torchrl()
    import torch

    torch.set_num_threads(1)
    start = time.perf_counter()
    rows = [run(m, e, args.seeds, args.frames, args.episodes, args.rollout_seed)
            for m in args.models for e in args.eps]
    result = {"benchmark": "learned_adversary_cartpole", "frames": args.frames,
              "episodes": args.episodes, "rollout_seed": args.rollout_seed,
              "seconds": time.perf_counter() - start, "rows": rows}
    emit(result, args.out)


if __name__ == "__main__":
    main()
