"""DQN training throughput: neural_samm's TorchRL loop, with and without an adversary in it,
against stable-baselines3's DQN on the same frames and hyper-parameters.

The loop: TorchRL's ``Collector`` running the epsilon-greedy policy as one module
(``rl/deep/explore.py``), DQNLoss's TD loss computed on plain tensors
(``rl/deep/td_loss.py``, bitwise DQNLoss's), fused Adam; ``docs/results.md`` ("Environments
and DQN") has the 50k-frame comparison beside SB3 with one and eight envs.

What it measures (wall time ``time.perf_counter``, process CPU time, single-threaded by
default), each case trained from scratch with seed 0:

- CartPole-v1, ``--frames`` (default 20k, rounded up to whole batches of 256: 20224) with
  rl-baselines3-zoo's DQN hyper-parameters (``DQNConfig.cartpole``: lr 2.3e-3, batch 64,
  buffer 1e5, learning starts ~1k, train every 256 frames with 128 gradient steps, target
  copied before each phase, epsilon 1 -> 0.04 over 16% of the frames, MLP [256, 256], Huber
  loss, grad norm 10) and vanilla DQN targets (``double_dqn=False``, as SB3):

  * ``cartpole_torchrl_1env``: ``GymEnv("CartPole-v1")``, one environment;
  * ``cartpole_torchrl_{N}env``: ``--envs`` (default 8) CartPoles in a gymnasium
    ``SyncVectorEnv`` (same-step autoreset) behind ``GymWrapper``; same frames and updates
    (256 frames = 32 steps of 8 envs per batch), TorchRL's per-step cost shared by N frames;
  * the same two with a PGD observation attack in the loop
    (the critic adversary's continuous face, ``make_adversary("critic", eps=--pgd-eps,
    pgd_steps=--pgd-steps).attack_factory()``: it reads the learner's live Q-network at
    every step, the continuous-observation counterpart of the grid's critic);
  * ``cartpole_sb3_1env`` / ``cartpole_sb3_{N}env``: stable-baselines3's ``DQN`` with the
    same hyper-parameters (``train_freq`` in env steps = 256 frames / N), run by
    ``peers/sb3_dqn.py`` in the peers' own virtualenv (``bash peers/make_venv.sh sb3``;
    ``--peer PYTHON`` picks the interpreter; skipped when there is none or with
    ``--skip-sb3``), with rl-zoo's ``EvalCallback`` on the schedule of the project's
    snapshot selection (5 greedy episodes every 5120 frames, which the project's cases run
    as the jobs do; the project also evaluates once at the end), so that both sides time
    the same work; SB3's final model is evaluated on 10 episodes of its own seeds. How
    long those evaluations take depends on the returns each side has reached (a 500-step
    episode costs five times a 100-step one), so ``--no-select`` drops them on both sides
    and times the training alone.

- the paper's 5 x 5 grid (``paper_grid(terminal_goal=True)``, ``GridEnv`` with 16 sub-envs,
  coords observations), ``DQNConfig.grid()`` (20480 frames): ``grid_torchrl`` clean and
  ``grid_torchrl_critic`` with the critic adversary
  (``make_adversary("critic").attack_factory(grid=..., obs_mode="coords")``: argmin over
  B(s) of max_a Q of the live network, Appendix B.2 item 3).

Each case reports wall/CPU seconds, the part spent in gradient updates (ours), frames/s and
the learned policy's quality (CartPole: mean return of 10 deterministic episodes; grid:
success rate of 64 episodes, clean and, for the attacked run, under the same attack). Ratios:
``torchrl / sb3`` wall time (target <= 1.0) and ``attacked / clean`` (target <= 1.3).
With ``--repeats R`` the cases run R times interleaved and medians are reported; each ratio
also comes as the median of its R per-repeat ratios (``wall_paired_median``: the two runs
of a repeat are adjacent, so the machine's slow drifts, +-15% between runs here, cancel).
The attacked / clean ratio of one repeat still moves by +-0.2 here when the machine's speed
changes between the two runs; ``benchmarks/attack_overhead.py`` runs the same two CartPole
trainings taking turns batch by batch, which holds it to +-0.02.

Run from the repository root (one JSON object on stdout, progress on stderr)::

    bash peers/make_venv.sh sb3                   # once: stable-baselines3's own venv
    .venv/bin/python benchmarks/dqn.py            # ~5 min on 2 cores
    .venv/bin/python benchmarks/dqn.py --quick    # 5k CartPole frames, 5k grid frames
    .venv/bin/python benchmarks/dqn.py --skip-sb3 --cases grid_torchrl,grid_torchrl_critic
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import torch
from _report import add_out, emit, torchrl_logs_to_stderr
from _sb3 import PEER_HELP, peer_python, run_sb3


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _cartpole_env(n_envs: int):
    from neural_samm.jobs.deep_expert import cartpole_env

    return cartpole_env(n_envs)


def _timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def _cartpole_config(frames: int, select: bool = True):
    from neural_samm.rl.deep import DQNConfig

    extra = {} if select else {"select_every": 0}
    return DQNConfig.cartpole(frames=frames, double_dqn=False, eps_frames=int(0.16 * frames),
                              checkpoint_every=None, seed=0, **extra)


def pgd_factory(attack: dict | None):
    """The CartPole cases' adversary: the critic's PGD at ``attack``'s eps and steps."""
    if attack is None:
        return None
    from neural_samm.adversaries import make_adversary

    return make_adversary("critic", eps=attack["eps"], pgd_steps=attack["steps"]
                          ).attack_factory()


def attach_attack(env, transform):
    """``transform`` attached as the library attaches attacks (``append_attack``), or, in an
    older checkout timed beside this one, as it did (``append_transform``)."""
    from neural_samm.adversaries import transform as attack_transform

    attach = getattr(attack_transform, "append_attack", None)
    return attach(env, transform) if attach else env.append_transform(transform)


def evaluate_cartpole(res, adversary) -> dict:
    """The trained policy's mean greedy return over 10 episodes (seed 123), clean and, with
    an adversary, under it."""
    from torchrl.envs import GymEnv

    from neural_samm.rl.deep import evaluate_policy

    out = {"eval_mean_return": evaluate_policy(GymEnv("CartPole-v1"), res.policy,
                                               episodes=10, seed=123).mean_return}
    if adversary is not None:
        env = attach_attack(GymEnv("CartPole-v1"), adversary(res.q_network))
        out["eval_mean_return_attacked"] = evaluate_policy(env, res.policy, episodes=10,
                                                           seed=123).mean_return
    return out


def run_torchrl_cartpole(frames: int, n_envs: int, attack: dict | None, select: bool = True
                         ) -> dict:
    from neural_samm.rl.deep import train_dqn

    adversary = pgd_factory(attack)
    cfg = _cartpole_config(frames, select)
    res, wall, cpu = _timed(lambda: train_dqn(lambda: _cartpole_env(n_envs), cfg,
                                              adversary=adversary, progress=False))
    out = {"wall_s": wall, "cpu_s": cpu, "train_s": res.train_seconds, "frames": res.frames,
           "updates": int(res.losses.numel()) * cfg.updates_per_batch,
           "frames_per_s": res.frames / wall, **evaluate_cartpole(res, adversary)}
    if attack is not None:
        out["attack_action_changed"] = float(res.attack["action_changed"].mean())
    return out


def run_sb3_cartpole(python: str, frames: int, n_envs: int, select: bool = True,
                     threads: int = 1) -> dict:
    """stable-baselines3's DQN (``peers/sb3_dqn.py`` in the peers' virtualenv) on the same
    frames and hyper-parameters, with rl-zoo's ``EvalCallback`` on the schedule of the
    project's snapshot selection (``select_every`` frames, ``select_episodes`` episodes),
    so that both sides time the same work; its final model's greedy return over 10
    episodes (without ``select``: no evaluations on either side)."""
    cfg = _cartpole_config(frames, select)
    run = run_sb3(python, seed=0, frames=cfg.frames, episodes=10, envs=n_envs,
                  eval_every=cfg.select_every, eval_episodes=cfg.select_episodes,
                  threads=threads)
    return {"wall_s": run["wall_s"], "cpu_s": run["cpu_s"], "frames": run["frames"],
            "frames_per_s": run["frames"] / run["wall_s"],
            "eval_mean_return": run["greedy_return"], "version": run["version"]}


def run_grid(frames: int, critic: bool) -> dict:
    from neural_samm.adversaries import make_adversary
    from neural_samm.rl.deep import DQNConfig, evaluate_policy, train_dqn
    from neural_samm.samdp import paper_grid
    from neural_samm.samdp.torch_env import GridEnv

    grid = paper_grid(terminal_goal=True)
    factory = make_adversary("critic").attack_factory(grid=grid, obs_mode="coords")
    cfg = DQNConfig.grid(frames=frames, eps_frames=max(1, frames * 3 // 10), seed=0)
    res, wall, cpu = _timed(lambda: train_dqn(
        lambda: GridEnv(grid, batch_size=(16,), seed=0), cfg,
        adversary=factory if critic else None, progress=False))
    clean = evaluate_policy(GridEnv(grid, batch_size=(16,), seed=100), res.policy, 64)
    out = {"wall_s": wall, "cpu_s": cpu, "train_s": res.train_seconds, "frames": res.frames,
           "updates": int(res.losses.numel()) * cfg.updates_per_batch,
           "frames_per_s": res.frames / wall, "eval_success_clean": clean.success_rate}
    if critic:
        from neural_samm.adversaries.transform import append_attack

        env = append_attack(GridEnv(grid, batch_size=(16,), seed=100), factory(res.q_network))
        out["eval_success_attacked"] = evaluate_policy(env, res.policy, 64).success_rate
        out["attack_action_changed"] = float(res.attack["action_changed"].mean())
    return out


def _median_case(runs: list[dict]) -> dict:
    def middle(values: list):  # the median of numbers; anything else (a version) as is
        if all(isinstance(v, (int, float)) for v in values):
            return statistics.median(values)
        return values[0]

    out = {k: middle([r[k] for r in runs]) for k in runs[0]}
    if len(runs) > 1:
        out["wall_s_all"] = [r["wall_s"] for r in runs]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--quick", action="store_true",
                        help="5k CartPole frames and 5k grid frames, SB3 1-env only")
    parser.add_argument("--frames", type=int, default=20_000, help="CartPole frames")
    parser.add_argument("--grid-frames", type=int, default=20_480)
    parser.add_argument("--envs", type=int, default=8, help="vectorised CartPole envs")
    parser.add_argument("--pgd-eps", type=float, default=0.05)
    parser.add_argument("--pgd-steps", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--skip-sb3", action="store_true")
    parser.add_argument("--peer", default=None, help=PEER_HELP)
    parser.add_argument("--no-select", dest="select", action="store_false",
                        help="CartPole without the snapshot selection's evaluations (and SB3 "
                             "without its EvalCallback): training alone on both sides")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--cases", help="comma-separated case names to run (default: all; "
                        "e.g. grid_torchrl,grid_torchrl_critic)")
    add_out(parser)
    args = parser.parse_args()
    if args.quick:
        args.frames, args.grid_frames = 5_000, 5_120
    torch.set_num_threads(args.threads)
    peer = None if args.skip_sb3 else peer_python(args.peer)
    torchrl_logs_to_stderr()
    import torchrl

    info = {"python": platform.python_version(), "torch": torch.__version__,
            "torchrl": torchrl.__version__, "stable_baselines3_python": peer,
            "torch_threads": torch.get_num_threads(), "cpus": os.cpu_count(),
            "loadavg_start": list(os.getloadavg()), "timing_method":
            "time.perf_counter wall and time.process_time CPU around training only "
            "(env construction inside, evaluation outside)"}
    n = args.envs
    attack = {"eps": args.pgd_eps, "steps": args.pgd_steps}
    sel = args.select
    cases = {
        "cartpole_torchrl_1env": lambda: run_torchrl_cartpole(args.frames, 1, None, sel),
        f"cartpole_torchrl_{n}env": lambda: run_torchrl_cartpole(args.frames, n, None, sel),
        "cartpole_torchrl_1env_pgd": lambda: run_torchrl_cartpole(args.frames, 1, attack, sel),
        f"cartpole_torchrl_{n}env_pgd": lambda: run_torchrl_cartpole(args.frames, n, attack,
                                                                     sel),
        "grid_torchrl": lambda: run_grid(args.grid_frames, False),
        "grid_torchrl_critic": lambda: run_grid(args.grid_frames, True),
    }
    if peer is not None:
        th = args.threads
        cases["cartpole_sb3_1env"] = lambda: run_sb3_cartpole(peer, args.frames, 1, sel, th)
        if not args.quick:
            cases[f"cartpole_sb3_{n}env"] = lambda: run_sb3_cartpole(peer, args.frames, n,
                                                                     sel, th)
    if args.cases:
        wanted = [c for c in args.cases.split(",") if c]
        unknown = [c for c in wanted if c not in cases]
        if unknown:
            parser.error(f"--cases: unknown {', '.join(unknown)}; allowed: "
                         f"{', '.join(cases)}")
        cases = {k: cases[k] for k in wanted}
    runs: dict[str, list[dict]] = {k: [] for k in cases}
    for rep in range(args.repeats):
        for name, fn in cases.items():
            _log(f"[dqn bench] repeat {rep + 1}/{args.repeats}: {name} ...")
            runs[name].append(fn())
            _log(f"[dqn bench]   {name}: {runs[name][-1]['wall_s']:.1f} s")
    results = {k: _median_case(v) for k, v in runs.items()}
    info["loadavg_end"] = list(os.getloadavg())

    def ratio(a, b):
        """Medians' ratio, and the median of the per-repeat ratios (each pair run side by
        side, so slow drifts of the machine cancel in it)."""
        if a not in results or b not in results:
            return None
        paired = [x["wall_s"] / y["wall_s"] for x, y in zip(runs[a], runs[b], strict=True)]
        return {"wall": results[a]["wall_s"] / results[b]["wall_s"],
                "cpu": results[a]["cpu_s"] / results[b]["cpu_s"],
                "wall_paired_median": statistics.median(paired), "wall_paired": paired}

    ratios = {
        "cartpole_1env_pgd_over_clean": ratio("cartpole_torchrl_1env_pgd",
                                              "cartpole_torchrl_1env"),
        f"cartpole_{n}env_pgd_over_clean": ratio(f"cartpole_torchrl_{n}env_pgd",
                                                 f"cartpole_torchrl_{n}env"),
        "grid_critic_over_clean": ratio("grid_torchrl_critic", "grid_torchrl"),
        "cartpole_torchrl_1env_over_sb3_1env": ratio("cartpole_torchrl_1env",
                                                     "cartpole_sb3_1env"),
        f"cartpole_torchrl_{n}env_over_sb3_1env": ratio(f"cartpole_torchrl_{n}env",
                                                        "cartpole_sb3_1env"),
        f"cartpole_torchrl_{n}env_over_sb3_{n}env": ratio(f"cartpole_torchrl_{n}env",
                                                          f"cartpole_sb3_{n}env"),
    }
    report = {"benchmark": "dqn", "args": vars(args), "info": info, "results": results,
              "ratios": ratios,
              "targets": {"attacked_over_clean": "<= 1.3", "torchrl_over_sb3": "<= 1.0"}}
    emit(report, args.out)


if __name__ == "__main__":
    main()
