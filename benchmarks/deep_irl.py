"""SAMM-IRL beyond tabular worlds: CartPole with a DQN inner solver (prints JSON).

The expert is the shipped ``models/cartpole_critic_dqn`` (a DQN trained against one-step PGD
on its own Q-network towards the worst clean action; ``neural-samm train-expert --config
configs/expert_cartpole_critic.yaml``).
Its recorded demonstrations give mu~_E (Eq. 11) over RBF features of the *perturbed*
observations (:class:`neural_samm.features.BoxRBFFeatures`, 5 per dimension: 20). Two
learners then run Algorithm 3 with a DQN inner solver (:func:`neural_samm.irl.deep_samm_irl`;
``--frames`` per iteration, warm-started):

- ``samm``: the learner trains and is measured under the expert's fixed adversary (PGD on
  the expert's Q-network, the expert's eps, steps and objective);
- ``max_margin``: the same loop without the adversary (Max-Margin IRL, Algorithm 1).

Each learned policy (its selected iterate's greedy DQN policy), and the expert's, is
evaluated by its true CartPole return (episode length, at most 500) over ``--episodes``
episodes: clean, under the expert's fixed adversary, and under PGD on the evaluated
policy's own Q-network. Also reported: the distance ||mu~_E - mu~|| per iteration.

Run: ``.venv/bin/python benchmarks/deep_irl.py [--frames 10240] [--iterations 5]
[--quick]``. About 10 minutes on 2 cores with the defaults.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch
from _report import add_out, emit, torchrl_logs_to_stderr

ROOT = Path(__file__).resolve().parent.parent


def _env(n: int):
    from neural_samm.jobs.deep_expert import cartpole_env

    return cartpole_env(n)


def _returns(q_network, attack, episodes: int, seed: int) -> dict:
    """Greedy episodes of ``q_network`` under ``attack`` (a Transform or None)."""
    from torchrl.modules import QValueActor

    from neural_samm.data import record_demonstrations

    env = _env(episodes)
    env.set_seed(seed)
    if attack is not None:
        from neural_samm.adversaries.transform import append_attack

        env = append_attack(env, attack)
    actor = QValueActor(q_network, in_keys=["observation"], spec=env.action_spec_unbatched)
    torch.manual_seed(seed)
    d = record_demonstrations(env, actor, max_steps=500, gamma=0.99)
    r = (d.reward * d.valid).sum(1)
    return {"mean": float(r.mean()), "std": float(r.std(unbiased=False)),
            "episodes": d.num_episodes}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=str(ROOT / "models" / "cartpole_critic_dqn"))
    parser.add_argument("--frames", type=int, default=10_240)
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="2 iterations of 4096 frames")
    add_out(parser)
    args = parser.parse_args()
    if args.quick:
        args.frames, args.iterations, args.episodes = 4096, 2, 16
    torch.set_num_threads(1)
    torchrl_logs_to_stderr()

    from neural_samm.adversaries import ObservationAttack, PGDAttack
    from neural_samm.config import parse_config
    from neural_samm.data import empirical_feature_expectations
    from neural_samm.features import BoxRBFFeatures
    from neural_samm.irl.deep import deep_samm_irl
    from neural_samm.jobs.deep_expert import load_deep_expert
    from neural_samm.rl.deep import DQNConfig

    t0 = time.perf_counter()
    expert = load_deep_expert(args.model)
    attack = parse_config(expert.card["config"]).adversary.params  # the card's PGD attack
    eps, steps = attack.eps, attack.pgd_steps
    targeted = attack.pgd_objective == "target_cross_entropy"  # the objective it trained under
    features = BoxRBFFeatures(per_dim=5)
    mu_E = empirical_feature_expectations(expert.demos, features)[1]

    def fixed_attack():
        return ObservationAttack(PGDAttack(expert.q_network, eps, steps=steps,
                                           targeted=targeted))

    def own_attack(q):
        return ObservationAttack(PGDAttack(q, eps, steps=steps, targeted=targeted))

    def evaluate(q) -> dict:
        return {"clean": _returns(q, None, args.episodes, args.seed + 7),
                "expert_adversary": _returns(q, fixed_attack(), args.episodes, args.seed + 7),
                "own_critic": _returns(q, own_attack(q), args.episodes, args.seed + 7)}

    out = {"benchmark": "deep_irl", "model": args.model, "eps": eps, "pgd_steps": steps,
           "pgd_objective": attack.pgd_objective,
           "frames_per_iteration": args.frames, "iterations": args.iterations,
           "features": features.dim, "expert": evaluate(expert.q_network), "learners": {}}
    print(f"[deep_irl] expert: {out['expert']}", file=sys.stderr, flush=True)
    dqn = DQNConfig.cartpole(frames=args.frames, checkpoint_every=None, select_every=0)
    for name, clean in (("samm", False), ("max_margin", True)):
        t = time.perf_counter()
        res = deep_samm_irl(_env, features, mu_E, attack=fixed_attack, dqn=dqn,
                            iterations=args.iterations, episodes=args.episodes,
                            max_steps=500, gamma=0.99, clean=clean, seed=args.seed,
                            progress=lambda it, n=name: print(
                                f"[deep_irl] {n} it {it.index}: distance {it.distance:.3f}",
                                file=sys.stderr, flush=True))
        out["learners"][name] = {
            "distances": [it.distance for it in res.history], "selected": res.selected,
            "seconds": time.perf_counter() - t, "evaluation": evaluate(res.model)}
        print(f"[deep_irl] {name}: {out['learners'][name]['evaluation']}", file=sys.stderr,
              flush=True)
    out["total_seconds"] = time.perf_counter() - t0
    emit(out, args.out)


if __name__ == "__main__":
    main()
