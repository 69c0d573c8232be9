"""stable-baselines3's DQN on CartPole-v1 with rl-baselines3-zoo's tuned hyper-parameters:
the anchor of ``benchmarks/dqn_returns.py``. Runs in the peers' own virtualenv
(``bash peers/make_venv.sh sb3``), never in the project's: SB3 pins its own gymnasium.

Usage: ``peers/.venv-sb3/bin/python peers/sb3_dqn.py --seed S [--frames N] [--episodes E]
[--envs N] [--eval-every F --eval-episodes K] [--threads T]``, on the CPU; prints one JSON
line: the greedy return over ``--episodes`` episodes after training (the evaluation env
seeded ``10000 + S``, as the project's side; 0: none), the mean of the last 10 training
episodes and the wall and CPU seconds of ``learn``.

``--envs N`` trains on N CartPoles (``make_vec_env``, seeded S) collecting 256 frames
between training phases as with one (``train_freq`` = 256 / N env steps), as
``benchmarks/dqn.py`` compares. ``--eval-every F`` adds rl-zoo's ``EvalCallback`` (K
deterministic episodes every F frames, inside ``learn`` and so inside its timing), the
counterpart of the project's snapshot selection (``DQNConfig.select_every``).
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
    p.add_argument("--envs", type=int, default=1)
    p.add_argument("--eval-every", type=int, default=0, help="frames; 0: no EvalCallback")
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--threads", type=int, default=1, help="torch threads (as the project's side)")
    args = p.parse_args()
    if args.envs < 1 or 256 % args.envs:
        p.error("--envs must divide 256 (the frames between training phases)")

    import gymnasium as gym
    import numpy as np
    import stable_baselines3
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.monitor import Monitor

    torch.set_num_threads(args.threads)
    if args.envs == 1:
        env = Monitor(gym.make("CartPole-v1"))
    else:
        env = make_vec_env("CartPole-v1", n_envs=args.envs, seed=args.seed)
    # rl-baselines3-zoo hyperparams/dqn.yml, CartPole-v1
    model = DQN("MlpPolicy", env, learning_rate=2.3e-3, batch_size=64, buffer_size=100_000,
                learning_starts=1000, gamma=0.99, target_update_interval=10,
                train_freq=256 // args.envs, gradient_steps=128, exploration_fraction=0.16,
                exploration_final_eps=0.04, policy_kwargs=dict(net_arch=[256, 256]),
                seed=args.seed, device="cpu", verbose=0)
    callback = None
    if args.eval_every > 0:
        callback = EvalCallback(Monitor(gym.make("CartPole-v1")),
                                eval_freq=max(1, args.eval_every // args.envs),
                                n_eval_episodes=args.eval_episodes, deterministic=True,
                                verbose=0)
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=args.frames, callback=callback)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if args.envs == 1:
        train = env.get_episode_rewards()
    else:
        train = [ep["r"] for ep in model.ep_info_buffer]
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
                      "envs": args.envs, "frames": int(model.num_timesteps),
                      "greedy_return": float(np.mean(returns)) if returns else None,
                      "train_last10": float(np.mean(train[-10:])) if train else None,
                      "wall_s": wall, "cpu_s": cpu}))


if __name__ == "__main__":
    main()
