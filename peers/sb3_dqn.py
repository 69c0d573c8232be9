"""stable-baselines3's DQN on CartPole-v1 with rl-baselines3-zoo's tuned hyper-parameters:
the anchor of ``benchmarks/dqn_returns.py``. Runs in the peers' own virtualenv
(``bash peers/make_venv.sh sb3``), never in the project's: SB3 pins its own gymnasium.

Usage: ``peers/.venv-sb3/bin/python peers/sb3_dqn.py --seed S [--frames N] [--episodes E]``;
prints one JSON line: the greedy return over ``--episodes`` episodes after training (the
evaluation env seeded ``10000 + S``, as the project's side), the mean of the last 10
training episodes and the wall time.
"""

from __future__ import annotations

import argparse
import json
import time


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--frames", type=int, default=50_000)
    p.add_argument("--episodes", type=int, default=20)
    args = p.parse_args()

    import gymnasium as gym
    import numpy as np
    import stable_baselines3
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.monitor import Monitor

    torch.set_num_threads(1)
    env = Monitor(gym.make("CartPole-v1"))
    # rl-baselines3-zoo hyperparams/dqn.yml, CartPole-v1
    model = DQN("MlpPolicy", env, learning_rate=2.3e-3, batch_size=64, buffer_size=100_000,
                learning_starts=1000, gamma=0.99, target_update_interval=10, train_freq=256,
                gradient_steps=128, exploration_fraction=0.16, exploration_final_eps=0.04,
                policy_kwargs=dict(net_arch=[256, 256]), seed=args.seed, verbose=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.frames)
    wall = time.perf_counter() - t0
    train = env.get_episode_rewards()
    eval_env = gym.make("CartPole-v1")
    returns = []
    for i in range(args.episodes):
        obs, _ = eval_env.reset(seed=10_000 + args.seed + i)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, _ = eval_env.step(int(action))
            total += float(r)
            done = term or trunc
        returns.append(total)
    print(json.dumps({"seed": args.seed, "library": "stable-baselines3",
                      "version": stable_baselines3.__version__,
                      "greedy_return": float(np.mean(returns)),
                      "train_last10": float(np.mean(train[-10:])),
                      "wall_seconds": round(wall, 1)}))


if __name__ == "__main__":
    main()
