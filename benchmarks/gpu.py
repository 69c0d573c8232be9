"""The library on a CUDA device against the same work on the CPU, in one run (issue 15, item 6).

What it measures, on ``--device`` (default ``auto``: the first CUDA device, else the CPU, in
which case the run is a dry run of this script and says so):

- ``optimal_adversary``: one ``solve_optimal_adversary(..., solver="value_iteration")`` of a
  random stochastic policy and reward on the ``random_grid`` of ``benchmarks/
  tabular_scaling.py`` (slip 0.1, radius 1, gamma 0.9), at sides ``--sides`` (default 1000
  and 3163: 10^6 and 10^7 states), wall seconds after a warm-up on a small grid, the peak
  CUDA memory, and at the first side the largest difference of the adversary's values from
  the CPU solve (target: 1e-6 in float64).
- ``samm_irl``: the paper reproduction's default run (``run_experiment``, uniform adversary,
  30 SAMM-IRL iterations) with the problem on the device and on the CPU: wall seconds and
  the largest differences of w and of the recovered reward.
- ``grid_env``: ``GridEnv`` on the device, batch ``--batch`` (default 65536), driven by
  ``rand_action`` + ``step_and_maybe_reset``: env steps per second.
- ``dqn``: ``train_dqn`` with ``DQNConfig.grid()`` on the paper grid (16 ``GridEnv``s,
  ``--dqn-frames`` frames, networks and replay buffer on the device) against the same on the
  CPU: wall seconds and frames per second, and the greedy success rate of each.

Everything runs in this process; CUDA timings synchronise first. One JSON object on stdout,
progress on stderr::

    .venv/bin/python benchmarks/gpu.py                     # on a machine with CUDA
    .venv/bin/python benchmarks/gpu.py --device cpu --quick  # the dry run (about 1 min)
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import add_out, emit, quiet_torchrl
from tabular_scaling import make_grid, random_inputs

from neural_samm.devices import resolve_device


def _log(msg: str) -> None:
    print(f"[gpu] {msg}", file=sys.stderr, flush=True)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _timed(fn, device: torch.device):
    _sync(device)
    t = time.perf_counter()
    out = fn()
    _sync(device)
    return out, time.perf_counter() - t


def optimal_adversary(sides: list[int], device: torch.device) -> list[dict]:
    from neural_samm.adversaries import solve_optimal_adversary

    def solve(samdp, policy, reward):
        return solve_optimal_adversary(samdp, policy, reward, solver="value_iteration")

    small = make_grid(32).build()
    solve(small.to(device), *(t.to(device) for t in random_inputs(small.num_states, 4)))
    rows = []
    for i, n in enumerate(sides):
        samdp = make_grid(n).build()
        policy, reward = random_inputs(samdp.num_states, samdp.num_actions)
        on = samdp.to(device)
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(device)
        out, seconds = _timed(lambda on=on, p=policy, r=reward: solve(on, p.to(device),
                                                                       r.to(device)), device)
        row = {"side": n, "states": samdp.num_states, "seconds": seconds,
               "sweeps": out.sweeps, "value": out.value}
        if device.type == "cuda":
            row["peak_cuda_gib"] = torch.cuda.max_memory_allocated(device) / 2**30
        if i == 0:
            ref, cpu_seconds = _timed(lambda m=samdp, p=policy, r=reward: solve(m, p, r),
                                      torch.device("cpu"))
            row["cpu_seconds"] = cpu_seconds
            row["max_abs_value_diff_vs_cpu"] = float(
                (out.values.cpu() - ref.values).abs().max())
        _log(f"optimal adversary {n}x{n}: {seconds:.2f} s")
        rows.append(row)
    return rows


def samm_irl(device: torch.device, iterations: int) -> dict:
    from neural_samm.config import ExperimentConfig
    from neural_samm.jobs.build import build_problem
    from neural_samm.jobs.pipeline import run_experiment

    cfg = ExperimentConfig()
    irl = cfg.irl.model_copy(update={"iterations": iterations})
    out = []
    for where in (torch.device("cpu"), device):
        problem = build_problem(cfg, device=where)
        run = lambda p=problem: run_experiment(p, "uniform", "samm", irl, cfg.demos,  # noqa: E731
                                               seed=0)
        run()  # warm-up (first calls, CUDA kernels)
        out.append(_timed(run, where))
    (cpu, cpu_s), (dev, dev_s) = out
    return {"iterations": iterations, "seconds": dev_s, "cpu_seconds": cpu_s,
            "scc": dev.scc, "cpu_scc": cpu.scc,
            "max_abs_w_diff_vs_cpu": float((dev.w.cpu() - cpu.w).abs().max()),
            "max_abs_reward_diff_vs_cpu": float(
                (dev.recovered_reward.cpu() - cpu.recovered_reward).abs().max())}


def grid_env(device: torch.device, batch: int, steps: int) -> dict:
    from neural_samm.samdp import GridEnv, paper_grid

    env = GridEnv(paper_grid(terminal_goal=True), batch_size=(batch,), obs_mode="coords",
                  max_steps=100, seed=0, device=device)

    def run(T):
        td = env.reset()
        for _ in range(T):
            td = env.rand_action(td)
            _, td = env.step_and_maybe_reset(td)

    run(5)
    _, seconds = _timed(lambda: run(steps), device)
    return {"batch": batch, "steps": steps, "seconds": seconds,
            "env_steps_per_s": batch * steps / seconds}


def dqn(device: torch.device, frames: int) -> dict:
    from neural_samm.rl.deep import DQNConfig, evaluate_policy, train_dqn
    from neural_samm.samdp import GridEnv, paper_grid

    grid = paper_grid(terminal_goal=True)
    cfg = DQNConfig.grid(frames=frames, eps_frames=max(1, frames * 3 // 10), seed=0,
                         checkpoint_every=None)
    warm = cfg.replace(frames=4 * cfg.frames_per_batch, eps_frames=cfg.frames_per_batch)
    out = {"frames": frames}
    for key, where in (("cpu", torch.device("cpu")), ("device", device)):
        def train(c, w=where):
            return train_dqn(lambda: GridEnv(grid, batch_size=(16,), seed=0, device=w), c,
                             device=w, progress=False)

        train(warm)  # first-call costs (TorchRL's module set-up, CUDA context) untimed
        res, seconds = _timed(lambda: train(cfg), where)
        ev = evaluate_policy(GridEnv(grid, batch_size=(16,), seed=100, device=where),
                             res.policy, 64)
        out[f"{key}_seconds"] = seconds
        out[f"{key}_frames_per_s"] = res.frames / seconds
        out[f"{key}_success"] = ev.success_rate
        _log(f"dqn on {where}: {seconds:.1f} s")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="auto", help="auto | cpu | cuda | cuda:N")
    p.add_argument("--sides", default="1000,3163", help="optimal-adversary grid sides")
    p.add_argument("--batch", type=int, default=65536, help="GridEnv batch size")
    p.add_argument("--env-steps", type=int, default=200)
    p.add_argument("--dqn-frames", type=int, default=20480)
    p.add_argument("--irl-iterations", type=int, default=30)
    p.add_argument("--quick", action="store_true",
                   help="small sizes (sides 100, batch 4096, 2048 DQN frames, 5 iterations)")
    add_out(p)
    args = p.parse_args(argv)
    quiet_torchrl()
    device = resolve_device(args.device, key="--device")
    if args.quick:
        args.sides, args.batch, args.env_steps = "100", 4096, 50
        args.dqn_frames, args.irl_iterations = 2048, 5
    sides = [int(s) for s in args.sides.split(",") if s.strip()]
    report = {
        "benchmark": "gpu", "device": str(device),
        "cuda_available": torch.cuda.is_available(),
        "dry_run": device.type != "cuda",
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else
        platform.processor() or platform.machine(),
        "torch": torch.__version__, "cuda_build": torch.version.cuda,
        "quick": args.quick,
    }
    if device.type != "cuda":
        _log("no CUDA device: a dry run on the CPU (the numbers are not GPU numbers)")
    t0 = time.perf_counter()
    report["optimal_adversary"] = optimal_adversary(sides, device)
    report["samm_irl"] = samm_irl(device, args.irl_iterations)
    _log(f"samm_irl: {report['samm_irl']['seconds']:.2f} s")
    report["grid_env"] = grid_env(device, args.batch, args.env_steps)
    _log(f"grid env: {report['grid_env']['env_steps_per_s']:.3g} steps/s")
    report["dqn"] = dqn(device, args.dqn_frames)
    report["total_s"] = time.perf_counter() - t0
    emit(report, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
