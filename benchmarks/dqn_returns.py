"""Return per seed of the DQN preset ``train-expert`` uses on CartPole, double DQN on and off.

What it measures: for each seed and each ``double_dqn`` setting, ``train_dqn`` on gymnasium's
CartPole-v1 (one ``GymEnv``) with ``DQNConfig.cartpole(seed=s, double_dqn=d, **--set)`` (the
job's preset: rl-baselines3-zoo's hyper-parameters, 50k frames), then the greedy return
over ``--episodes`` episodes (``evaluate_policy``, evaluation seed 10000 + s), the mean of
the last 10 training episodes, the best training episode and the wall time. The anchor,
stable-baselines3's DQN with the same hyper-parameters, reaches 500 on seeds 0-2 (issue 11);
``benchmarks/dqn.py`` runs it side by side when it is installed.

Run from the repository root (one JSON object on stdout, progress on stderr)::

    .venv/bin/python benchmarks/dqn_returns.py --seeds 0 1 2        # ~2 min a run on 1 core
    .venv/bin/python benchmarks/dqn_returns.py --seeds 0 --set '{"checkpoint_every": null}'
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

import torch


def _run(seed: int, double: bool, extra: dict, episodes: int) -> dict:
    from neural_samm.jobs.deep_expert import cartpole_env
    from neural_samm.rl.deep import evaluate_policy, train_dqn
    from neural_samm.rl.deep.config import DQNConfig

    cfg = DQNConfig.cartpole(seed=seed, double_dqn=double, **extra)
    t0 = time.perf_counter()
    res = train_dqn(lambda: cartpole_env(1), cfg, progress=False)
    wall = time.perf_counter() - t0
    ev = evaluate_policy(cartpole_env(1), res.policy, episodes=episodes, seed=10_000 + seed)
    r = res.episode_returns
    return {"seed": seed, "double_dqn": double, "greedy_return": ev.mean_return,
            "train_last10": float(r[-10:].mean()), "train_max": float(r.max()),
            "wall_seconds": round(wall, 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--double", choices=("both", "on", "off"), default="both")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--set", default="{}", help="JSON of DQNConfig fields to override")
    p.add_argument("--out", default=None, help="also write the JSON here")
    args = p.parse_args()
    torch.set_num_threads(1)
    import torchrl  # noqa: F401  (its logger prints INFO lines on stdout; keep stdout JSON)

    logging.getLogger("torchrl").setLevel(logging.WARNING)
    extra = json.loads(args.set)
    doubles = {"both": (True, False), "on": (True,), "off": (False,)}[args.double]
    runs = []
    for seed in args.seeds:
        for double in doubles:
            runs.append(_run(seed, double, extra, args.episodes))
            print(json.dumps(runs[-1]), file=sys.stderr, flush=True)
    out = {"preset": "cartpole", "overrides": extra, "runs": runs}
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
