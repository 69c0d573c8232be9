"""The attack's overhead in DQN training, the clean and the attacked run taking turns batch
by batch (issue 11: attacked / clean wall time <= 1.3; prints JSON).

``benchmarks/dqn.py`` runs the clean training and then the attacked one; on this machine a
process's speed moves by up to a half between minutes, so the ratio of two adjacent ~20 s
runs of the same code spans 1.0-1.5 (docs/results.md). Here the same two trainings
(``dqn.py``'s ``cartpole_torchrl_{N}env`` and ``cartpole_torchrl_{N}env_pgd``: the CartPole
preset with vanilla targets, ``--frames`` frames, seed 0, the critic's PGD at ``--pgd-eps``
/ ``--pgd-steps``, with or without the snapshot selection) run in two worker processes that
take turns: each collects one batch and runs its gradient updates (256 frames and 128
updates, ~0.3 s), then hands over to the other, so both meet the same machine at a grain
far finer than its drifts. A worker's time is the sum of its turns (wall and process CPU,
from the call of ``train_dqn`` to its return; the hand-over, a pipe message, costs ~0.1 ms
of each ~0.3 s turn); each repeat gives one ratio, the first mover alternating between
repeats. After training, each worker evaluates its policy as ``dqn.py`` does (10 greedy
episodes, seed 123, and under the attack for the attacked run), outside the clock, so the
runs can be checked against ``dqn.py``'s: they are the same trainings.

Run from the repository root::

    .venv/bin/python benchmarks/attack_overhead.py                 # 1 env, 3 repeats, ~3 min
    .venv/bin/python benchmarks/attack_overhead.py --envs 8 --repeats 5
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import statistics
import sys
import time

from _report import add_out, emit, torchrl_logs_to_stderr

CASES = ("clean", "attacked")


def _worker(conn, case: str, frames: int, n_envs: int, eps: float, steps: int,
            select: bool) -> None:
    """One training, run a batch per turn: wait for ``"go"``, hand back after each batch."""
    import torch

    torch.set_num_threads(1)
    torchrl_logs_to_stderr()
    from dqn import _cartpole_config, _cartpole_env, evaluate_cartpole, pgd_factory

    from neural_samm.rl.deep import loop, train_dqn

    clock = {"wall": 0.0, "cpu": 0.0, "turns": 0}
    since = [0.0, 0.0]

    def start() -> None:
        since[:] = [time.perf_counter(), time.process_time()]

    def stop() -> None:
        clock["wall"] += time.perf_counter() - since[0]
        clock["cpu"] += time.process_time() - since[1]
        clock["turns"] += 1

    report = loop._report

    def report_and_hand_over(*args, **kwargs):  # called once a batch by the loop
        report(*args, **kwargs)
        stop()
        conn.send(("turn",))
        conn.recv()
        start()

    loop._report = report_and_hand_over
    adversary = pgd_factory({"eps": eps, "steps": steps} if case == "attacked" else None)
    cfg = _cartpole_config(frames, select)
    conn.send(("ready",))  # imports done: the other worker's first turn cannot overlap them
    conn.recv()  # the first "go"
    start()
    res = train_dqn(lambda: _cartpole_env(n_envs), cfg, adversary=adversary, progress=False)
    stop()
    loop._report = report
    out = {"wall_s": clock["wall"], "cpu_s": clock["cpu"], "turns": clock["turns"],
           "train_s": res.train_seconds, "frames": res.frames,
           **evaluate_cartpole(res, adversary)}
    conn.send(("done", out))
    conn.recv()  # "exit": this interpreter's teardown must not overlap the other's turns
    conn.close()


def _repeat(args, first: str) -> dict[str, dict]:
    """One lockstep pair of trainings; ``first`` takes the first turn."""
    ctx = mp.get_context("spawn")
    workers = {}
    for case in CASES:
        ours, theirs = ctx.Pipe()
        proc = ctx.Process(target=_worker, args=(theirs, case, args.frames, args.envs,
                                                 args.pgd_eps, args.pgd_steps, args.select))
        proc.start()
        theirs.close()  # else a worker that dies would never end this side's recv()
        workers[case] = (proc, ours)

    def talk(case: str, message: str | None):
        conn = workers[case][1]
        try:
            if message is not None:
                conn.send(message)
            return conn.recv()
        except (EOFError, OSError):
            for other, _ in workers.values():
                other.kill()
            raise SystemExit(f"attack_overhead: the {case} training's worker stopped "
                             "(its error is printed above)") from None

    for case in CASES:
        talk(case, None)  # "ready"
    order = [first] + [c for c in CASES if c != first]
    results: dict[str, dict] = {}
    while len(results) < len(CASES):
        for case in order:
            if case not in results:
                msg = talk(case, "go")
                if msg[0] == "done":
                    results[case] = msg[1]
    for proc, conn in workers.values():
        conn.send("exit")
        proc.join()
        conn.close()
    return results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20_000, help="CartPole frames")
    ap.add_argument("--envs", type=int, default=1, help="vectorised CartPole envs")
    ap.add_argument("--pgd-eps", type=float, default=0.05)
    ap.add_argument("--pgd-steps", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-select", dest="select", action="store_false",
                    help="without the snapshot selection's evaluations (training alone)")
    add_out(ap)
    args = ap.parse_args()
    if args.frames < 1 or args.envs < 1 or args.repeats < 1 or args.pgd_steps < 1:
        ap.error("--frames, --envs, --repeats and --pgd-steps must be >= 1")
    if not args.pgd_eps >= 0:
        ap.error(f"--pgd-eps must be >= 0, got {args.pgd_eps}")
    runs = []
    for r in range(args.repeats):
        first = CASES[r % 2]
        pair = _repeat(args, first)
        pair["first"] = first
        pair["wall_ratio"] = pair["attacked"]["wall_s"] / pair["clean"]["wall_s"]
        pair["cpu_ratio"] = pair["attacked"]["cpu_s"] / pair["clean"]["cpu_s"]
        runs.append(pair)
        print(f"[attack_overhead] repeat {r + 1}/{args.repeats}: clean "
              f"{pair['clean']['wall_s']:.1f} s, attacked {pair['attacked']['wall_s']:.1f} s, "
              f"ratio {pair['wall_ratio']:.3f}", file=sys.stderr, flush=True)
    walls = [p["wall_ratio"] for p in runs]
    cpus = [p["cpu_ratio"] for p in runs]
    summary = {"wall_ratio_median": statistics.median(walls), "wall_ratio_min": min(walls),
               "wall_ratio_max": max(walls), "cpu_ratio_median": statistics.median(cpus),
               "target": "<= 1.3"}
    info = {"python": platform.python_version(), "cpus": os.cpu_count(),
            "loadavg": list(os.getloadavg()), "torch_threads": 1,
            "timing_method": "sum of each worker's turns, perf_counter and process_time, "
                             "train_dqn only"}
    emit({"benchmark": "attack_overhead", "args": vars(args), "info": info,
          "summary": summary, "runs": runs}, args.out)


if __name__ == "__main__":
    main()
