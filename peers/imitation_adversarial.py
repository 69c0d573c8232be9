"""imitation's AIRL and GAIL (SB3 PPO generator) on demonstrations the project exported: the
peer side of ``benchmarks/peers_adversarial.py``. Runs in the peers' virtualenv
(``bash peers/make_venv.sh imitation``; imitation 1.0.1, seals 0.2.1, stable-baselines3 2.2).

Usage: ``peers/.venv-imitation/bin/python peers/imitation_adversarial.py IN.npz OUT.npz``.

``IN`` holds the world and the demonstrations:

- ``P [S, A, S]`` dense transitions, ``P0 [S]``, ``gamma``, ``horizon`` (the episode length
  of the generator's environment, a seals ``TabularModelPOMDP``: fixed horizon, as
  imitation's adversarial trainers want);
- ``obs [S, d]`` the observation of each state (what the generator policy, the
  discriminator and the reward nets read);
- ``actions [N, T]`` and, for each name in ``variants``, ``states_<name> [N, T + 1]``: the
  demonstrations as N trajectories of T actions and the T + 1 states recorded with them
  (``true``: the states the demonstrator visited; ``shown``: the states it was shown);
- ``algorithms`` (``airl`` and/or ``gail``), ``budget`` (generator environment steps per
  run), ``seed``, and the hyper-parameters ``n_envs``, ``n_steps`` (so one round of the
  adversarial loop is ``n_envs * n_steps`` generator steps), ``demo_batch_size``,
  ``disc_updates``, ``disc_lr``, ``ppo_lr``, ``ppo_batch``, ``ppo_epochs``, ``ent_coef``,
  ``airl_reward_hid`` (hidden widths of AIRL's g; empty: linear in ``obs``).

``OUT`` gets, for each ``<algo>_<variant>``: ``reward_<...> [S]`` the learned per-state
reward, ``policy_<...> [S, A]`` the generator's action probabilities at each state's
observation, ``wall_<...>`` the seconds of that run (building the trainer and training;
imports and data loading excluded), ``rounds_<...>``; for GAIL also ``reward_max_<...>``;
and the peers' versions (``versions``, a JSON string). With ``roundtrip = 1`` nothing is
trained: ``OUT`` gets the tables and trajectories as imitation and seals read them back
(``_roundtrip``; the export's slow test).

The reward read back:

- AIRL: the reward net is ``BasicShapedRewardNet`` with a state-only base
  (``use_action=False, use_next_state=False``), so f(s, a, s') = g(s) + gamma h(s') - h(s);
  what is read back is AIRL's ``reward_test``, the unshaped g(s), at every state.
- GAIL: the discriminator is ``BasicRewardNet`` on (s, a) (imitation's defaults, MLP 32-32);
  the reward the generator was trained on is -log(1 - D(s, a)) (``reward_train``); per
  state it is reduced by the mean over the A actions (``reward``; ``reward_max``: the max).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time

import numpy as np


def _env(d):
    from seals import base_envs

    return base_envs.TabularModelPOMDP(
        transition_matrix=d["P"], observation_matrix=d["obs"].astype(np.float32),
        reward_matrix=np.zeros(d["P"].shape[0]), horizon=int(d["horizon"]),
        initial_state_dist=d["P0"])


def _trajectories(d, variant: str) -> list:
    from imitation.data import types

    obs = d["obs"].astype(np.float32)
    states, actions = d[f"states_{variant}"], d["actions"]
    return [types.Trajectory(obs=obs[states[i]], acts=actions[i].astype(np.int64),
                             infos=None, terminal=True) for i in range(len(actions))]


def _state_batch(obs: np.ndarray, A: int):
    """Every (state, action) pair once: obs repeated A times, actions 0..A-1 per state."""
    S = len(obs)
    o = np.repeat(obs, A, axis=0)
    a = np.tile(np.arange(A), S)
    return o, a, o.copy(), np.zeros(S * A, dtype=bool)


def _run(d, algo: str, variant: str, work: str) -> dict:
    import torch
    from imitation.algorithms.adversarial.airl import AIRL
    from imitation.algorithms.adversarial.gail import GAIL
    from imitation.rewards.reward_nets import BasicRewardNet, BasicShapedRewardNet
    from imitation.util import logger
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    seed, gamma = int(d["seed"]), float(d["gamma"])
    obs = d["obs"].astype(np.float32)
    S, A = d["P"].shape[:2]
    start = time.perf_counter()
    torch.manual_seed(seed)
    venv = DummyVecEnv([lambda: _env(d) for _ in range(int(d["n_envs"]))])
    venv.seed(seed)
    quiet = logger.configure(folder=f"{work}/{algo}_{variant}", format_strs=[])
    gen = PPO("MlpPolicy", venv, n_steps=int(d["n_steps"]), batch_size=int(d["ppo_batch"]),
              n_epochs=int(d["ppo_epochs"]), learning_rate=float(d["ppo_lr"]), gamma=gamma,
              gae_lambda=0.95, ent_coef=float(d["ent_coef"]), clip_range=0.2,
              policy_kwargs={"net_arch": [32, 32]}, seed=seed, device="cpu", verbose=0)
    common = dict(demonstrations=_trajectories(d, variant),
                  demo_batch_size=int(d["demo_batch_size"]), venv=venv, gen_algo=gen,
                  n_disc_updates_per_round=int(d["disc_updates"]),
                  disc_opt_kwargs={"lr": float(d["disc_lr"])}, custom_logger=quiet)
    if algo == "airl":
        net = BasicShapedRewardNet(venv.observation_space, venv.action_space,
                                   reward_hid_sizes=tuple(int(h) for h in d["airl_reward_hid"]),
                                   potential_hid_sizes=(32, 32), use_state=True,
                                   use_action=False, use_next_state=False, use_done=False,
                                   discount_factor=gamma)
        trainer = AIRL(reward_net=net, **common)
    elif algo == "gail":
        net = BasicRewardNet(venv.observation_space, venv.action_space, use_state=True,
                             use_action=True, use_next_state=False, use_done=False)
        trainer = GAIL(reward_net=net, **common)
    else:
        raise ValueError(f"algorithm must be airl or gail, got {algo!r}")
    trainer.train(int(d["budget"]))
    wall = time.perf_counter() - start
    o, a, o2, done = _state_batch(obs, A)
    out = {}
    if algo == "airl":
        out["reward"] = trainer.reward_test.predict(obs, np.zeros(S, dtype=np.int64), obs,
                                                    np.zeros(S, dtype=bool))
    else:
        r = trainer.reward_train.predict(o, a, o2, done).reshape(S, A)
        out["reward"], out["reward_max"] = r.mean(1), r.max(1)
    with torch.no_grad():
        dist = gen.policy.get_distribution(torch.as_tensor(obs))
        out["policy"] = dist.distribution.probs.numpy().astype(np.float64)
    out["wall"] = wall
    out["rounds"] = int(d["budget"]) // trainer.gen_train_timesteps
    venv.close()
    return out


def _roundtrip(d) -> dict:
    """The export as imitation and seals read it: the environment's tables, and each
    variant's trajectories flattened into the transitions imitation's trainers consume
    (``rollout.flatten_trajectories``), for ``tests/test_peers_export.py``."""
    from imitation.data import rollout

    env = _env(d)
    out = {"P": np.asarray(env.transition_matrix), "obs": np.asarray(env.observation_matrix),
           "P0": np.asarray(env.initial_state_dist), "horizon": np.asarray(env.horizon)}
    for variant in [str(x) for x in d["variants"]]:
        trajectories = _trajectories(d, variant)
        flat = rollout.flatten_trajectories(trajectories)
        out[f"traj_obs_{variant}"] = np.stack([t.obs for t in trajectories])
        out[f"traj_acts_{variant}"] = np.stack([t.acts for t in trajectories])
        out[f"flat_obs_{variant}"] = np.asarray(flat.obs)
        out[f"flat_next_obs_{variant}"] = np.asarray(flat.next_obs)
        out[f"flat_acts_{variant}"] = np.asarray(flat.acts)
        out[f"flat_dones_{variant}"] = np.asarray(flat.dones)
    return out


def main() -> None:
    src, dst = sys.argv[1], sys.argv[2]
    d = dict(np.load(src))
    import gymnasium
    import imitation
    import seals
    import stable_baselines3
    import torch

    torch.set_num_threads(1)
    if int(d.get("roundtrip", 0)):  # what imitation reads from the export, nothing trained
        np.savez(dst, **_roundtrip(d))
        return
    result = {"versions": json.dumps({
        "imitation": imitation.__version__, "seals": seals.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "gymnasium": gymnasium.__version__, "torch": torch.__version__})}
    with tempfile.TemporaryDirectory(prefix="imitation-adv-") as work:
        for algo in [str(x) for x in d["algorithms"]]:
            for variant in [str(x) for x in d["variants"]]:
                for key, value in _run(d, algo, variant, work).items():
                    result[f"{key}_{algo}_{variant}"] = np.asarray(value)
                print(f"{algo} {variant}: {float(result[f'wall_{algo}_{variant}']):.1f} s",
                      file=sys.stderr, flush=True)
    np.savez(dst, **result)


if __name__ == "__main__":
    main()
