"""imitation's maximum causal entropy pieces on a tabular model the project exported: the
peer side of ``benchmarks/peers_maxent.py``. Runs in the peers' virtualenv
(``bash peers/make_venv.sh imitation``; imitation 1.0.1 pins gymnasium 0.29 and SB3 2.2).

Usage: ``peers/.venv-imitation/bin/python peers/imitation_mce.py IN.npz OUT.npz``. ``IN``
holds the dense transitions ``P [S, A, S]``, the state reward ``R [S]``, ``P0 [S]``, ``gamma``,
``horizon``, the features ``phi [S, k]`` and the demonstrations' discounted state
occupancy ``occupancy [S]``. With ``timing = N`` it only times one MCE iteration
(``mce_partition_fh`` + ``mce_occupancy_measures``), best of N, and writes ``seconds``.
Otherwise ``OUT`` gets imitation's soft values, policy and occupancy at t = 0
(``mce_partition_fh`` / ``mce_occupancy_measures`` with the same discount) and the
per-state reward its ``MCEIRL`` recovers from ``occupancy`` with a linear reward net on phi,
as released and with its soft policy planned with the same discount (see ``main``).
"""

from __future__ import annotations

import sys

import numpy as np


def main() -> None:
    src, dst = sys.argv[1], sys.argv[2]
    d = np.load(src)
    import torch
    from imitation.algorithms import mce_irl
    from imitation.rewards.reward_nets import BasicRewardNet
    from seals import base_envs

    torch.set_num_threads(1)
    gamma, horizon = float(d["gamma"]), int(d["horizon"])
    env = base_envs.TabularModelPOMDP(
        transition_matrix=d["P"], observation_matrix=d["phi"].astype(np.float32),
        reward_matrix=d["R"], horizon=horizon, initial_state_dist=d["P0"])
    if int(d.get("timing", 0)):  # one MCE iteration (soft VI + occupancy), best of N
        import time

        best = float("inf")
        for _ in range(int(d["timing"])):
            t0 = time.perf_counter()
            _, _, pi = mce_irl.mce_partition_fh(env, discount=gamma)
            mce_irl.mce_occupancy_measures(env, pi=pi, discount=gamma)
            best = min(best, time.perf_counter() - t0)
        np.savez(dst, seconds=best)
        return
    V, _, pi = mce_irl.mce_partition_fh(env, discount=gamma)
    _, Dcum = mce_irl.mce_occupancy_measures(env, pi=pi, discount=gamma)
    rewards = {}
    original = mce_irl.mce_occupancy_measures
    for variant in ("as_released", "policy_discounted"):
        if variant == "policy_discounted":
            # MCEIRL's occupancy step calls mce_occupancy_measures(env, reward=r,
            # discount=gamma) without a policy, and that plans the soft policy with
            # mce_partition_fh's default discount 1.0: here the policy is planned with
            # gamma too, the objective the project's mce_irl ascends
            def consistent(env_, *, reward=None, pi=None, discount=1.0):
                if pi is None:
                    pi = mce_irl.mce_partition_fh(env_, reward=reward, discount=discount)[2]
                return original(env_, reward=reward, pi=pi, discount=discount)

            mce_irl.mce_occupancy_measures = consistent
        torch.manual_seed(0)
        net = BasicRewardNet(env.observation_space, env.action_space, hid_sizes=[],
                             use_action=False, use_next_state=False, use_done=False)
        trainer = mce_irl.MCEIRL(d["occupancy"], env, net, rng=np.random.default_rng(0),
                                 discount=gamma, linf_eps=1e-4, grad_l2_eps=1e-5,
                                 log_interval=None)
        trainer.train(max_iter=int(d["mce_iter"]))
        obs = torch.as_tensor(d["phi"], dtype=torch.float32)
        with torch.no_grad():
            rewards[variant] = net(obs, None, None, None).numpy().astype(np.float64)
    mce_irl.mce_occupancy_measures = original
    np.savez(dst, V0=V[0], pi0=pi[0], Dcum=Dcum, reward=rewards["as_released"],
             reward_policy_discounted=rewards["policy_discounted"])


if __name__ == "__main__":
    main()
