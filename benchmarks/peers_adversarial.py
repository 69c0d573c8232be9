"""imitation's AIRL and GAIL beside SAMM-IRL, SA-MCE and MCE IRL on the same perturbed
demonstrations of the paper grid, scored by the project's metrics (issue 12; prints JSON).

For each adversary (``none``, the identity: the clean expert; ``uniform``, ``rs``,
``critic``, ``optimal``) and seed:

1. **Expert and demonstrations.** The expert of the default config
   (``configs/paper_gridworld.yaml``; :func:`neural_samm.jobs.experts.train_expert`) and its
   demonstrations as the config's sampled setting records them
   (``reproduce.sampled_episodes`` x ``reproduce.sampled_max_steps`` = 500 x 100 steps,
   :func:`neural_samm.data.sample_demonstrations` with the run's seed): every step holds the
   true state s_t, the state shown o_t = nu(s_t) and the action a_t ~ pi(. | o_t).
2. **The project's methods** (``samm``, ``sa_mce``, ``mce``;
   :func:`neural_samm.jobs.pipeline.run_method` with the config's ``irl`` section) get the
   believed feature expectations mu~_E of exactly those demonstrations (Eq. 11, the shown
   states' discounted features; checked equal to what
   :func:`~neural_samm.jobs.pipeline.expert_feature_expectations` computes for the
   sampled setting), as in Table 1b's sampled rows.
3. **The peers** (``peers/imitation_adversarial.py``, run in the peers' own virtualenv by
   subprocess; tables and trajectories travel as ``.npz``) get the same episodes as
   imitation ``Trajectory`` objects (T = 100 actions, T + 1 states; the sampler is run for
   101 steps with the same seed, whose first 100 steps are the project's demonstrations,
   to have the state after the last action). Which states does the peer see?

   - ``true`` (the realistic recording, the default ``--variants``): the states the
     demonstrator visited and its actions. A user who logs an agent records where it
     was, not what a hidden adversary showed it; imitation assumes the actions were chosen
     on the recorded states, so the perturbation appears to it as noise in the expert's
     policy.
   - ``shown`` (``--variants shown``): the states the demonstrator was shown
     (o_0, ..., o_T) and its actions: the information the project's methods use (mu~_E is
     computed from shown states), recorded "through the adversary" as the paper assumes.
     The recorded o_t -> o_{t+1} under a_t need not be a transition of the grid.

   The generator trains in the clean grid (a seals ``TabularModelPOMDP``, horizon 100,
   P0 of the grid; the peers know nothing of the adversary). **Observation encoding: the
   paper's five features** phi(s) (goal, column/4, row/4, danger, boundary), the features
   the project's methods are given. They are injective on the 25 cells (they contain the
   coordinates), so the PPO policy, the discriminator and the potential see every state
   apart, and AIRL's g(s) is linear in phi (``airl_reward_hid = []``): the same reward
   class w . phi + b as the project's methods, so the comparison is between algorithms,
   not function classes. GAIL's discriminator is imitation's default MLP (32, 32) on
   (phi(s), one-hot a); its per-state reward is the mean over actions of
   -log(1 - D(s, a)) (the JSON also scores the max over actions).
4. **Scores**, the project's for every method: SCC and PCC of the per-state reward with the
   true reward (:func:`neural_samm.eval.reward_correlation`), ``evd`` (under the expert's
   adversary) and ``evd_clean``
   (:func:`neural_samm.eval.evd.expected_value_difference`: the recovered reward is
   re-optimised by the project's solvers), the true value of the method's own policy under
   the expert's adversary (the peers' PPO generator; the project's selected policy) beside
   the expert's, and wall time (peers: building the trainer and training, per run; the
   project: ``run_method`` without its EVD, which the scoring adds for everyone alike).

Peer hyper-parameters (small grid, one fixed budget; chosen on the clean expert of seed 0,
not tuned per cell): 8 environments x 128 steps = 1024 generator steps a round,
``--budget`` steps a run (default 102400: 100 rounds); PPO lr 1e-3, batch 256, 10 epochs,
entropy 0.01, gamma = the grid's 0.9, policy and value MLPs (32, 32) (with the true reward
this PPO reaches E_P0 V 6.86 of the optimal 7.47 in 40960 steps); discriminator Adam lr
1e-3, 16 updates a round on 512 expert and 512 generator transitions. On the clean expert
AIRL's g (seed 0) had SCC 0.52 after 40 rounds, 0.89 after 100 (tuning runs, not in the
JSON).

Run from the repository root::

    bash peers/make_venv.sh imitation
    .venv/bin/python benchmarks/peers_adversarial.py --variants true \
        --out /tmp/peers_adversarial.json

Defaults: adversaries none uniform rs critic optimal, seeds 0 1 2, the ``true`` variant,
budget 102400. The run of 2026-12-18 took 2841 s (47 min) on the 2-core machine shared
with other jobs (load 3-7): each peer run 44-137 s, the project's three methods 1-6 s each
plus their scoring. ``--variants true shown`` doubles the peers' part;
``--seeds 0 --adversaries uniform --budget 8192`` is a 1-minute smoke run (its peers learn
little at that budget). ``docs/results.md`` has the tables.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _report import add_out, emit

ROOT = Path(__file__).resolve().parent.parent
ADVERSARIES = ["none", "uniform", "rs", "critic", "optimal"]
METHODS = ["samm", "sa_mce", "mce"]
PEER_HPARAMS = {"n_envs": 8, "n_steps": 128, "demo_batch_size": 512, "disc_updates": 16,
                "disc_lr": 1e-3, "ppo_lr": 1e-3, "ppo_batch": 256, "ppo_epochs": 10,
                "ent_coef": 0.01, "airl_reward_hid": np.zeros(0, dtype=np.int64)}


def record_demonstrations(problem, expert, episodes: int, max_steps: int, seed: int):
    """The expert's demonstrations of the sampled setting and the state after each
    episode's last action: ``(demos, final_true [N], final_shown [N])``.

    ``demos`` is what :func:`~neural_samm.jobs.pipeline.expert_feature_expectations`
    samples (same seed, ``max_steps`` steps): the first ``max_steps`` steps of one run of
    ``max_steps + 1`` (the sampler draws step by step from one generator, so the prefix is
    the same draw). Refuses worlds with terminal states (the peers' environment has a fixed
    horizon, so every episode must run ``max_steps`` steps).
    """
    from neural_samm.data import Demonstrations, sample_demonstrations

    m = problem.samdp
    if bool(m.terminal.any()):
        raise ValueError("the world has terminal states; imitation's adversarial trainers "
                         "need fixed-horizon episodes (use env.terminal_goal: false)")
    longer = sample_demonstrations(m, expert.result.policy, expert.kernel, episodes=episodes,
                                   max_steps=max_steps + 1, seed=seed)
    assert bool(longer.valid.all()) and longer.horizon == max_steps + 1
    cut = {k: getattr(longer, k)[:, :max_steps] for k in
           ("state", "observed", "action", "reward", "done", "valid")}
    demos = Demonstrations(**cut, gamma=longer.gamma)
    return demos, longer.state[:, max_steps], longer.observed[:, max_steps]


def peer_tables(problem, demos, final_true, final_shown, *, obs, budget: int, seed: int,
                algorithms, variants) -> dict:
    """The ``.npz`` fields ``peers/imitation_adversarial.py`` reads (its docstring)."""
    m = problem.samdp
    states = {"true": torch.cat([demos.state, final_true[:, None]], 1),
              "shown": torch.cat([demos.observed, final_shown[:, None]], 1)}
    return {"P": m.dense_transitions().numpy(), "P0": m.initial.numpy(), "gamma": m.gamma,
            "horizon": demos.horizon, "obs": obs.numpy(), "actions": demos.action.numpy(),
            **{f"states_{v}": states[v].numpy() for v in variants},
            "algorithms": np.array(algorithms), "variants": np.array(variants),
            "budget": budget, "seed": seed, **PEER_HPARAMS}


def _clean(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _score(problem, expert, reward, policy, seed: int) -> dict:
    from neural_samm.eval import reward_correlation
    from neural_samm.eval.evd import expected_value_difference
    from neural_samm.rl import evaluate

    m, truth, on = problem.samdp, problem.true_reward, problem.reward_on
    reward = torch.as_tensor(np.asarray(reward), dtype=torch.float64)
    corr = reward_correlation(truth, reward)
    loss = expected_value_difference(m, truth, reward, expert.kernel, reward_on=on, seed=seed)
    policy = torch.as_tensor(np.asarray(policy), dtype=torch.float64)
    policy = policy / policy.sum(1, keepdim=True)
    return {"scc": _clean(corr.scc), "pcc": _clean(corr.pcc), "evd": _clean(loss.evd),
            "evd_clean": _clean(loss.evd_clean),
            "policy_value": evaluate(m, policy, truth, expert.kernel, reward_on=on).value}


def run_cell(adversary: str, seed: int, args, work: Path) -> list[dict]:
    """Every method on one (adversary, seed): a list of result rows."""
    from neural_samm.config import DemosConfig, parse_config
    from neural_samm.data import empirical_feature_expectations
    from neural_samm.jobs import build_problem
    from neural_samm.jobs.build import single_threaded
    from neural_samm.jobs.experts import train_expert
    from neural_samm.jobs.pipeline import expert_feature_expectations, run_method

    cfg = parse_config({}, [f"seed={seed}"])
    problem = build_problem(cfg)
    episodes, steps = cfg.reproduce.sampled_episodes, cfg.reproduce.sampled_max_steps
    demos_cfg = DemosConfig(episodes=episodes, max_steps=steps)
    rows = []
    with single_threaded():
        torch.manual_seed(seed)
        expert = train_expert(problem, adversary, seed=seed)
        demos, final_true, final_shown = record_demonstrations(problem, expert, episodes,
                                                               steps, seed)
        mu_E = empirical_feature_expectations(demos, problem.features)[1]
        check = expert_feature_expectations(problem, expert, demos_cfg, seed=seed)
        if not torch.equal(mu_E, check):
            raise AssertionError("the exported demonstrations are not the sampled setting's")
        base = {"adversary": adversary, "seed": seed, "expert_value": expert.value_attacked}
        for method in args.methods:
            t0 = time.perf_counter()
            out = run_method(problem, expert, mu_E, method, cfg.irl, demos_cfg, seed=seed,
                             evd=False)
            wall = time.perf_counter() - t0
            rows.append({**base, "method": method, "peer": False, "demos": "shown",
                         "wall_s": wall,
                         **_score(problem, expert, out.recovered_reward, out.result.policy,
                                  seed)})
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    if not args.algorithms:
        return rows
    tables = peer_tables(problem, demos, final_true, final_shown, obs=problem.features,
                         budget=args.budget, seed=seed, algorithms=args.algorithms,
                         variants=args.variants)
    src, dst = work / f"{adversary}_{seed}_in.npz", work / f"{adversary}_{seed}_out.npz"
    np.savez(src, **tables)
    proc = subprocess.run([args.peer, str(ROOT / "peers" / "imitation_adversarial.py"),
                           str(src), str(dst)], capture_output=True, text=True)
    if proc.returncode:
        raise RuntimeError(f"peer failed ({adversary}, seed {seed}):\n{proc.stderr[-4000:]}")
    peer = dict(np.load(dst))
    versions = json.loads(str(peer["versions"]))
    with single_threaded():
        for algo in args.algorithms:
            for variant in args.variants:
                key = f"{algo}_{variant}"
                row = {**base, "method": f"imitation_{algo}", "peer": True, "demos": variant,
                       "versions": versions, "wall_s": float(peer[f"wall_{key}"]),
                       "rounds": int(peer[f"rounds_{key}"]), "budget": args.budget,
                       **_score(problem, expert, peer[f"reward_{key}"], peer[f"policy_{key}"],
                                seed)}
                if f"reward_max_{key}" in peer:
                    alt = _score(problem, expert, peer[f"reward_max_{key}"],
                                 peer[f"policy_{key}"], seed)
                    row["max_over_actions"] = {k: alt[k] for k in
                                               ("scc", "pcc", "evd", "evd_clean")}
                rows.append(row)
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return rows


def summarise(rows: list[dict]) -> list[dict]:
    """Mean and sample std over seeds per (method, demos, adversary)."""
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["method"], r["demos"], r["adversary"]), []).append(r)
    out = []
    for (method, demos, adversary), rs in groups.items():
        cell = {"method": method, "demos": demos, "adversary": adversary,
                "peer": rs[0]["peer"], "seeds": [r["seed"] for r in rs]}
        for k in ("scc", "pcc", "evd", "evd_clean", "policy_value", "expert_value", "wall_s"):
            xs = [r[k] for r in rs if r[k] is not None]
            cell[k] = {"mean": statistics.fmean(xs) if xs else None,
                       "std": statistics.stdev(xs) if len(xs) > 1 else None,
                       "n": len(xs)}
        out.append(cell)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--peer", default=str(ROOT / "peers" / ".venv-imitation" / "bin" / "python"))
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--adversaries", nargs="+", default=ADVERSARIES)
    p.add_argument("--budget", type=int, default=102400,
                   help="generator environment steps per peer run (1024 a round)")
    p.add_argument("--variants", nargs="+", default=["true"],
                   choices=["true", "shown"], help="which states the peers see")
    p.add_argument("--algorithms", nargs="*", default=["airl", "gail"],
                   choices=["airl", "gail"])
    p.add_argument("--methods", nargs="*", default=METHODS, choices=METHODS)
    add_out(p)
    args = p.parse_args()
    if args.algorithms and not Path(args.peer).exists():
        sys.exit(f"--peer {args.peer}: not found; run `bash peers/make_venv.sh imitation` first")
    if args.budget < PEER_HPARAMS["n_envs"] * PEER_HPARAMS["n_steps"]:
        sys.exit(f"--budget must be at least one round, "
                 f"{PEER_HPARAMS['n_envs'] * PEER_HPARAMS['n_steps']} steps")
    torch.set_num_threads(1)
    start = time.perf_counter()
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="peers-adv-") as tmp:
        for adversary in args.adversaries:
            for seed in args.seeds:
                rows.extend(run_cell(adversary, seed, args, Path(tmp)))
    hp = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in PEER_HPARAMS.items()}
    out = {"grid": "paper_gridworld (default config)", "seeds": args.seeds,
           "adversaries": args.adversaries, "budget": args.budget,
           "variants": args.variants, "peer_hparams": hp,
           "observation": "paper_grid five features", "date": time.strftime("%Y-%m-%d"),
           "versions": next((r["versions"] for r in rows if r["peer"]), None),
           "total_wall_s": time.perf_counter() - start,
           "summary": summarise(rows), "runs": rows}
    emit(out, args.out)


if __name__ == "__main__":
    main()
