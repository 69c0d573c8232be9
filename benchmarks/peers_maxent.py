"""The project's soft-optimal control and MCE IRL against imitation's, on the same tables and
demonstrations, in one run (issue 12; prints JSON).

1. **Primitives.** On the paper grid (absorbing goal, the default reward) and on a seeded
   random MDP, the project's :func:`~neural_samm.rl.soft_value_iteration` (infinite horizon,
   temperature 1) and its discounted state occupancy against imitation's
   ``mce_partition_fh`` / ``mce_occupancy_measures`` at t = 0 with the same discount and a
   horizon of ``--horizon`` steps (the truncation error is of order gamma^horizon): max
   absolute differences of V, pi and the occupancy.
2. **MCE IRL on a realizable target.** The clean soft expert of the paper grid's true reward:
   both implementations must find the same reward (up to the constant imitation's bias
   adds): SCC / PCC between the two recovered rewards.
3. **MCE IRL on the paper grid's perturbed demonstrations.** The expert of the default
   config under each adversary; the demonstrations' discounted occupancy of *shown* states
   (what the observer sees: its features are mu~_E, Eq. 11); the paper's five features.
   imitation's ``MCEIRL`` (a linear reward net on the five features, Adam, its defaults)
   and the project's ``mce_irl`` both read that occupancy as if it were the expert's own;
   ``sa_mce_irl`` feeds the soft policy the adversary. SCC of each recovered reward with the
   true one. imitation 1.0.1's ``MCEIRL`` plans its soft policy with discount 1 whatever its
   ``discount`` (its occupancy step calls ``mce_occupancy_measures`` without a policy, which
   calls ``mce_partition_fh`` with the default discount); ``MCEIRL_policy_discounted`` is the
   same run with the policy planned with gamma, the objective ``mce_irl`` ascends.

imitation runs in its own virtualenv (``bash peers/make_venv.sh imitation``;
``peers/imitation_mce.py``), the project's side here; the tables travel as ``.npz`` files.

4. **Speed.** One MCE iteration (soft policy + occupancy) on a 50 x 50 grid, best of 3,
   the project's infinite-horizon solve (what ``mce_irl`` runs per gradient: cold, and the
   mean over a run whose solves are warm-started) against imitation's dense finite-horizon
   one (``--speed-side``; ``--speed-only`` runs just this; :func:`_iteration_speed`).

Run from the repository root::

    bash peers/make_venv.sh imitation
    .venv/bin/python benchmarks/peers_maxent.py            # about 3 min on 1 core
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent


def _peer(python: str, tables: dict, work: Path, name: str) -> dict:
    src, dst = work / f"{name}_in.npz", work / f"{name}_out.npz"
    np.savez(src, **tables)
    subprocess.run([python, str(ROOT / "peers" / "imitation_mce.py"), str(src), str(dst)],
                   check=True, capture_output=True, text=True)
    return dict(np.load(dst))


def _tables(samdp, reward, phi, occupancy, horizon: int, mce_iter: int) -> dict:
    return {"P": samdp.dense_transitions().numpy(), "R": reward.numpy(),
            "P0": samdp.initial.numpy(), "gamma": samdp.gamma, "horizon": horizon,
            "phi": phi.numpy(), "occupancy": occupancy.numpy(), "mce_iter": mce_iter}


def _primitives(name: str, samdp, reward, python: str, horizon: int, work: Path) -> dict:
    from neural_samm.rl import soft_value_iteration
    from neural_samm.samdp import feature_expectations

    soft = soft_value_iteration(samdp, reward, tol=1e-13)
    eye = torch.eye(samdp.num_states, dtype=torch.float64)
    occ = feature_expectations(samdp, soft.policy, eye, tol=1e-13).actual
    peer = _peer(python, _tables(samdp, reward, eye, occ, horizon, 1), work, name)
    return {"case": name, "states": samdp.num_states, "gamma": samdp.gamma,
            "max_abs_V": float(np.abs(peer["V0"] - soft.values.numpy()).max()),
            "max_abs_pi": float(np.abs(peer["pi0"] - soft.policy.numpy()).max()),
            "max_abs_occupancy": float(np.abs(peer["Dcum"] - occ.numpy()).max())}


def _random_mdp(seed: int, S: int = 30, A: int = 3):
    from neural_samm.samdp import TabularSAMDP

    rng = np.random.default_rng(seed)
    P = torch.as_tensor(rng.dirichlet(np.full(S, 0.3), size=(S, A)))
    P0 = torch.as_tensor(rng.dirichlet(np.ones(S)))
    return TabularSAMDP.from_dense(P, P0, 0.9), torch.as_tensor(rng.normal(size=S))


def _irl(adversary: str, seed: int, python: str, horizon: int, mce_iter: int,
         work: Path) -> dict:
    from neural_samm.config import parse_config
    from neural_samm.eval import reward_correlation
    from neural_samm.irl.maxent import mce_irl, sa_mce_irl
    from neural_samm.jobs import build_problem
    from neural_samm.jobs.experts import train_expert
    from neural_samm.samdp import feature_expectations

    problem = build_problem(parse_config({}, [f"seed={seed}"]))
    expert = train_expert(problem, adversary, seed=seed)
    m, phi = problem.samdp, problem.features
    eye = torch.eye(m.num_states, dtype=torch.float64)
    shown = feature_expectations(m, expert.result.policy, eye, expert.kernel).believed
    mu_tilde = shown @ phi  # mu~_E (Eq. 11): the shown states' occupancy times phi
    peer = _peer(python, _tables(m, problem.true_reward, phi, shown, horizon, mce_iter),
                 work, f"irl_{adversary}_{seed}")
    ours = mce_irl(m, phi, mu_tilde)
    robust = sa_mce_irl(m, phi, mu_tilde, expert.kernel, reward_on=problem.reward_on)
    scc = {k: reward_correlation(problem.true_reward, torch.as_tensor(r)).scc for k, r in (
        ("imitation_MCEIRL", peer["reward"]),
        ("imitation_MCEIRL_policy_discounted", peer["reward_policy_discounted"]),
        ("neural_samm_mce", phi @ ours.w),
        ("neural_samm_sa_mce", phi @ robust.w))}
    return {"adversary": adversary, "seed": seed, "scc": scc,
            "neural_samm_mce_gap": ours.gaps[-1], "neural_samm_sa_mce_gap": robust.gaps[-1]}


def _realizable(python: str, horizon: int, mce_iter: int, work: Path) -> dict:
    """A clean soft expert of the paper grid's true reward (phi_five . w*): its moments are
    realizable, so the two MCE IRL implementations must agree on the reward they find."""
    from neural_samm.config import parse_config
    from neural_samm.eval import reward_correlation
    from neural_samm.irl.maxent import mce_irl
    from neural_samm.jobs import build_problem
    from neural_samm.rl import soft_value_iteration
    from neural_samm.samdp import feature_expectations

    problem = build_problem(parse_config({}))
    m, phi, r = problem.samdp, problem.features, problem.true_reward
    expert = soft_value_iteration(m, r, tol=1e-13).policy
    eye = torch.eye(m.num_states, dtype=torch.float64)
    occ = feature_expectations(m, expert, eye, tol=1e-13).actual
    peer = _peer(python, _tables(m, r, phi, occ, horizon, mce_iter), work, "realizable")
    ours = mce_irl(m, phi, occ @ phi, tol=1e-9, iterations=500)
    theirs = torch.as_tensor(peer["reward_policy_discounted"])
    return {"ours_gap": ours.gaps[-1], "ours_converged": ours.converged,
            "scc_ours_vs_true": reward_correlation(r, phi @ ours.w).scc,
            "scc_imitation_vs_true": reward_correlation(r, theirs).scc,
            "scc_ours_vs_imitation": reward_correlation(theirs, phi @ ours.w).scc,
            "pcc_ours_vs_imitation": reward_correlation(theirs, phi @ ours.w).pcc}


def _iteration_speed(side: int, python: str, repeats: int, work: Path) -> dict:
    """One MCE iteration (the soft policy of a reward and its discounted feature
    expectations) on a ``side x side`` grid, the project's against imitation's, best of
    ``repeats`` each, on one thread.

    The project's side is what :func:`~neural_samm.irl.maxent.mce_irl` runs per gradient
    (:class:`~neural_samm.irl.maxent.MCELearner`: the soft solve to 1e-13, the occupancy):
    ``cold`` is one such evaluation from scratch (a fresh learner, V started at R, no
    factorisation); ``in_run`` is the mean per evaluation of a whole ``mce_irl`` run (L-BFGS
    with its line search, 12 steps, on the grid's five paper features against a realizable
    target), where each solve is warm-started from the previous one's values and Newton
    factorisation, as the library does. imitation plans over a finite horizon:
    H = log(1e-10) / log(gamma), where gamma^H reaches 1e-10 (it has no warm start: every
    iteration is a full backward and forward pass over dense S x A x S tables).
    ``threads_max_abs_diff``: the cold evaluation's mu at one thread against two."""
    import math
    import time

    from neural_samm.features import PaperGridFeatures, feature_table
    from neural_samm.irl.maxent import MCELearner, mce_irl
    from neural_samm.rl import soft_value_iteration
    from neural_samm.samdp import feature_expectations, random_grid

    g = random_grid(side, side, n_danger=max(1, side // 5), seed=0)
    m = g.build()
    phi = feature_table(PaperGridFeatures(g), g)
    w_true = torch.tensor([0.68, 0.34, 0.34, -0.51, -0.17], dtype=torch.float64)
    cold, mus = float("inf"), {}
    for threads in (2, 1):  # the timing at one thread, last
        torch.set_num_threads(threads)
        for _ in range(repeats):
            t0 = time.perf_counter()
            step = MCELearner(m, phi)(w_true)
            cold = min(cold, time.perf_counter() - t0) if threads == 1 else cold
        mus[threads] = step.actual_mu
    expert = soft_value_iteration(m, phi @ w_true, tol=1e-13).policy
    mu_E = feature_expectations(m, expert, phi, tol=1e-13).actual
    in_run, evaluations = float("inf"), 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = mce_irl(m, phi, mu_E, iterations=12, tol=1e-9)
        evaluations = res.evaluations
        in_run = min(in_run, (time.perf_counter() - t0) / evaluations)
    horizon = math.ceil(math.log(1e-10) / math.log(m.gamma))
    eye = np.eye(m.num_states, dtype=np.float32)
    r = phi @ w_true
    tables = {"P": m.dense_transitions().numpy(), "R": r.numpy(), "P0": m.initial.numpy(),
              "gamma": m.gamma, "horizon": horizon, "phi": eye,
              "occupancy": np.zeros(m.num_states), "mce_iter": 1, "timing": repeats}
    peer = _peer(python, tables, work, f"speed_{side}")
    theirs = float(peer["seconds"])
    return {"side": side, "states": m.num_states, "imitation_horizon": horizon,
            "neural_samm_cold_s": cold, "neural_samm_in_run_s": in_run,
            "in_run_evaluations": evaluations, "in_run_final_gap": res.gaps[-1],
            "imitation_s": theirs, "ratio_cold": theirs / cold,
            "ratio_in_run": theirs / in_run,
            "threads_max_abs_diff": float((mus[1] - mus[2]).abs().max())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--peer", default=str(ROOT / "peers" / ".venv-imitation" / "bin" / "python"))
    p.add_argument("--horizon", type=int, default=400)
    p.add_argument("--mce-iter", type=int, default=1000, help="imitation MCEIRL's max_iter")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--adversaries", nargs="+", default=["uniform", "rs", "critic", "optimal"])
    p.add_argument("--speed-side", type=int, default=50,
                   help="grid side of the MCE-iteration timing (0: skip it)")
    p.add_argument("--speed-only", action="store_true", help="only the timing")
    args = p.parse_args()
    if not Path(args.peer).exists():
        sys.exit(f"--peer {args.peer}: not found; run `bash peers/make_venv.sh imitation` first")
    torch.set_num_threads(1)
    from neural_samm.samdp import paper_grid
    from neural_samm.samdp.torch_env import default_reward

    out: dict = {"horizon": args.horizon, "primitives": [], "irl": []}
    with tempfile.TemporaryDirectory(prefix="peers-") as tmp:
        work = Path(tmp)
        if args.speed_side:
            out["mce_iteration_speed"] = _iteration_speed(args.speed_side, args.peer, 3, work)
            print(json.dumps(out["mce_iteration_speed"]), file=sys.stderr, flush=True)
        if args.speed_only:
            print(json.dumps(out, indent=2))
            return
        g = paper_grid()
        out["primitives"].append(_primitives("paper_grid", g.build(),
                                             default_reward(g).double(), args.peer,
                                             args.horizon, work))
        out["primitives"].append(_primitives("random_mdp_seed0", *_random_mdp(0), args.peer,
                                             args.horizon, work))
        out["realizable"] = _realizable(args.peer, args.horizon, args.mce_iter, work)
        print(json.dumps(out["realizable"]), file=sys.stderr, flush=True)
        for adversary in args.adversaries:
            for seed in args.seeds:
                out["irl"].append(_irl(adversary, seed, args.peer, args.horizon,
                                       args.mce_iter, work))
                print(json.dumps(out["irl"][-1]), file=sys.stderr, flush=True)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
