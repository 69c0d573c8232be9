"""Return per seed of the DQN preset ``train-expert`` uses on CartPole, double DQN on and off.

What it measures: for each seed and each ``double_dqn`` setting, ``train_dqn`` on gymnasium's
CartPole-v1 (one ``GymEnv``) with ``DQNConfig.cartpole(seed=s, double_dqn=d, **--set)`` (the
job's preset: rl-baselines3-zoo's hyper-parameters, 50k frames), then the greedy return
over ``--episodes`` episodes (``evaluate_policy``, evaluation seed 10000 + s), the mean of
the last 10 training episodes, the best training episode, the frame counter of the
snapshot the run returned (``DQNConfig.select_every``: the best of its greedy evaluations)
and the wall time.

The anchor runs in the same command, seed by seed between the project's runs:
stable-baselines3's ``DQN`` with the same rl-zoo hyper-parameters (``peers/sb3_dqn.py``, in
the peers' own virtualenv made by ``bash peers/make_venv.sh sb3``; ``--peer PYTHON`` picks the
interpreter, ``--peer none`` skips it), its final model evaluated greedily over the same
number of episodes.

Run from the repository root (one JSON object on stdout, progress on stderr)::

    bash peers/make_venv.sh sb3
    .venv/bin/python benchmarks/dqn_returns.py --seeds 0 1 2 3 4     # ~2 min a run, 1 core
    .venv/bin/python benchmarks/dqn_returns.py --seeds 0 --set '{"select_every": null}'
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import torch
from _report import quiet_torchrl
from _sb3 import PEER_HELP, peer_python, run_sb3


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
            "selected_frames": res.selected_frames, "wall_seconds": round(wall, 1)}


def _summary(runs: list[dict], peers: list[dict]) -> dict:
    """Per setting: the greedy returns by seed, their mean and how many reach 475."""
    groups: dict[str, list[float]] = {}
    for r in runs:
        groups.setdefault(f"neural_samm_double_{str(r['double_dqn']).lower()}",
                          []).append(r["greedy_return"])
    if peers:
        groups["stable_baselines3"] = [r["greedy_return"] for r in peers]
    return {k: {"greedy_returns": v, "mean": sum(v) / len(v),
                "seeds_at_least_475": sum(x >= 475 for x in v)} for k, v in groups.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--double", choices=("both", "on", "off"), default="both")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--set", default="{}", help="JSON of DQNConfig fields to override")
    p.add_argument("--out", default=None, help="also write the JSON here")
    p.add_argument("--peer", default=None, help=PEER_HELP)
    args = p.parse_args()
    peer = peer_python(args.peer)
    torch.set_num_threads(1)
    quiet_torchrl()
    extra = json.loads(args.set)
    doubles = {"both": (True, False), "on": (True,), "off": (False,)}[args.double]
    from neural_samm.rl.deep.config import DQNConfig

    frames = DQNConfig.cartpole(**extra).frames
    runs, peers = [], []
    for seed in args.seeds:
        for double in doubles:
            runs.append(_run(seed, double, extra, args.episodes))
            print(json.dumps(runs[-1]), file=sys.stderr, flush=True)
        if peer is not None:
            peers.append(run_sb3(peer, seed=seed, frames=frames, episodes=args.episodes))
            print(json.dumps(peers[-1]), file=sys.stderr, flush=True)
    out = {"preset": "cartpole", "overrides": extra, "runs": runs, "stable_baselines3": peers,
           "summary": _summary(runs, peers)}
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
