"""Environment throughput: raw torch stepping vs the TorchRL GridEnv vs gymnasium.

What it measures, on the paper's 5x5 grid (``paper_grid(terminal_goal=True)``, the spec
:class:`~neural_samm.samdp.GridGymEnv` uses by default; coords observations, ``max_steps``
100, uniform random actions, so episodes end at the goal or at step 100 and the sub-envs
reset independently), env steps per second (sub-env transitions; ``B * T`` for ``T`` steps
of a batch of ``B``) at batch sizes 1, 64 and 4096 of:

- ``raw``: a minimal torch loop over the same tables GridEnv uses (flat ``next_state``,
  cumulative probabilities, reward, terminal flags, observation table): per step a random
  action, the transition, reward, done flags, the observation and the reset of the done
  sub-envs. No TorchRL, nothing stored.
- ``torchrl_step``: ``GridEnv`` driven by ``env.rand_action`` + ``env.step_and_maybe_reset``
  (tensordicts through ``step``/``step_mdp``/auto-reset; nothing stored): the same work as
  ``raw`` plus TorchRL's per-step machinery and, with one-hot actions (the default), building
  the ``[B, 4]`` bool rows in ``rand_action`` and decoding them in the step (``raw`` draws
  integer actions; ``torchrl_step_categorical``, with ``Categorical(4)`` actions, has no such
  extra work).
- ``torchrl_rollout``: ``env.rollout(T, break_when_any_done=False)`` (random policy), which
  also stacks the whole trajectory into one tensordict.
- ``collector``: a ``torchrl.collectors.Collector`` over GridEnv with its random policy
  (``policy=None``, ``auto_register_policy_transforms=False``), ``frames_per_batch = B * T``;
  the timed part is iterating over the batches after one untimed batch.
- ``gym_sync``: ``gymnasium.vector.SyncVectorEnv`` of B ``GridGymEnv``s (numpy actions). At
  B = 4096 only a few steps are timed (Python loops over 4096 envs per step).

Each measurement runs ``--repeats`` times, interleaved across methods so a burst of load on
the machine hits all of them; the JSON gives the best (``steps_per_s``) and the median.
Ratios: ``torchrl_env_over_raw`` = torchrl_step / raw at B = 4096 (same work, same tables;
``torchrl_env_categorical_over_raw`` with integer actions),
``torchrl_rollout_over_raw`` and ``collector_over_raw`` likewise (those also store
trajectories), from the best runs; ``*_median`` from the medians.

Timing: ``time.perf_counter`` wall seconds (``time.process_time`` CPU seconds alongside),
``torch.set_num_threads(1)`` by default, after an untimed warm-up of each method.

Run from the repository root (one JSON object on stdout, progress on stderr)::

    .venv/bin/python benchmarks/env_throughput.py            # about 12 s on 2 cores
    .venv/bin/python benchmarks/env_throughput.py --quick    # about 5 s
    .venv/bin/python benchmarks/env_throughput.py --batches 1,64,4096 --repeats 5 --out e.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import gymnasium
import numpy as np
import torch
import torchrl
from torchrl.collectors import Collector

from neural_samm.atomic import atomic_write
from neural_samm.samdp import GridEnv, GridGymEnv, paper_grid

METHODS = ("raw", "torchrl_step", "torchrl_step_categorical", "torchrl_rollout", "collector",
           "gym_sync")
MAX_STEPS = 100


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- raw torch
class RawGrid:
    """The GridEnv tables as plain tensors, stepped by a minimal loop (the baseline)."""

    def __init__(self, env: GridEnv) -> None:
        self.A, self.M = env._A, env._M
        self.next_flat = env._next_flat  # [S*A*M]
        self.cdf = env._cdf  # [S*A, M]
        self.reward = env.reward_table  # [S]
        self.terminal = env._terminal  # [S]
        self.init_support, self.init_cdf = env._init_support, env._init_cdf  # [K], [K]
        self.obs = env._obs_table  # [S, 2]

    def initial(self, n: int, gen: torch.Generator) -> torch.Tensor:
        u = torch.rand((n, 1), generator=gen)
        return self.init_support.index_select(0, (self.init_cdf <= u).sum(-1))

    def run(self, B: int, T: int, seed: int) -> float:
        gen = torch.Generator().manual_seed(seed)
        s = self.initial(B, gen)
        count = torch.zeros(B, dtype=torch.long)
        total = torch.zeros((), dtype=torch.float32)
        for _ in range(T):
            a = torch.randint(self.A, (B,), generator=gen)
            idx = torch.add(a, s, alpha=self.A)
            if self.M == 1:
                nxt = self.next_flat.index_select(0, idx)
            else:
                u = torch.rand((B, 1), generator=gen)
                m = (self.cdf.index_select(0, idx) <= u).sum(-1)
                nxt = self.next_flat.index_select(0, torch.add(m, idx, alpha=self.M))
            r = self.reward.index_select(0, s)
            count += 1
            done = self.terminal.index_select(0, s) | (count >= MAX_STEPS)
            if bool(done.any()):
                nxt = nxt.masked_scatter(done, self.initial(int(done.sum()), gen))
                count.masked_fill_(done, 0)
            obs = self.obs.index_select(0, nxt)
            s = nxt
            total += r[0] + obs[0, 0]  # keep the results alive
        return float(total)


# ---------------------------------------------------------------------------- runners
def make_env(B: int, seed: int, categorical: bool = False) -> GridEnv:
    return GridEnv(paper_grid(terminal_goal=True), batch_size=(B,) if B > 1 else (),
                   obs_mode="coords", max_steps=MAX_STEPS, seed=seed,
                   categorical_action_encoding=categorical)


def run_torchrl_step(env: GridEnv, T: int) -> None:
    td = env.reset()
    for _ in range(T):
        td = env.rand_action(td)
        _, td = env.step_and_maybe_reset(td)


def run_rollout(env: GridEnv, T: int) -> None:
    env.rollout(T, break_when_any_done=False)


def run_collector(collector_iter, batches: int) -> None:
    for _ in range(batches):
        next(collector_iter)


def run_gym(vec, T: int, rng: np.random.Generator) -> None:
    n = vec.num_envs
    vec.reset(seed=0)
    for _ in range(T):
        vec.step(rng.integers(0, 4, n))


def timed(fn, steps: int) -> dict:
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return {"wall_s": wall, "cpu_s": cpu, "steps": steps, "steps_per_s": steps / wall}


def horizon(method: str, B: int, quick: bool) -> int:
    """Steps T per timed run (env steps = B * T)."""
    if method == "gym_sync":
        T = {1: 2000, 64: 200}.get(B, 5)
    elif method == "raw":
        T = {1: 4000, 64: 2000}.get(B, 500)
    else:
        T = {1: 1000, 64: 1000}.get(B, 300)
    return max(2, T // 10) if quick else T


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batches", default="1,64,4096", help="batch sizes (default: %(default)s)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per measurement")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    ap.add_argument("--quick", action="store_true", help="short runs (about 10x fewer steps)")
    ap.add_argument("--out", help="also write the JSON to this file")
    args = ap.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",") if b]
    if not batches or min(batches) < 1:
        ap.error("--batches must be positive integers")
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    repeats = 1 if args.quick else args.repeats
    torch.set_num_threads(args.threads)
    load_start = list(os.getloadavg())
    t_start = time.perf_counter()

    results: dict[str, dict[str, dict]] = {m: {} for m in METHODS}
    for B in batches:
        _log(f"batch {B}: setting up")
        env_step, env_roll, env_coll = make_env(B, 0), make_env(B, 1), make_env(B, 2)
        env_cat = make_env(B, 4, categorical=True)
        T = {m: horizon(m, B, args.quick) for m in METHODS}
        frames = B * T["collector"]
        collector = Collector(env_coll, None, frames_per_batch=frames, total_frames=-1,
                              auto_register_policy_transforms=False)
        coll_iter = iter(collector)
        t0 = time.perf_counter()
        vec = gymnasium.vector.SyncVectorEnv(
            [lambda: GridGymEnv(obs_mode="coords", max_steps=MAX_STEPS)] * B)
        gym_build_s = time.perf_counter() - t0
        rng = np.random.default_rng(0)
        raw = RawGrid(make_env(B, 3))
        runners = {
            "raw": lambda B=B, T=T, raw=raw: raw.run(B, T["raw"], seed=0),
            "torchrl_step": lambda T=T, e=env_step: run_torchrl_step(e, T["torchrl_step"]),
            "torchrl_step_categorical": lambda T=T, e=env_cat: run_torchrl_step(
                e, T["torchrl_step_categorical"]),
            "torchrl_rollout": lambda T=T, e=env_roll: run_rollout(e, T["torchrl_rollout"]),
            "collector": lambda it=coll_iter: run_collector(it, 1),
            "gym_sync": lambda T=T, v=vec, g=rng: run_gym(v, T["gym_sync"], g),
        }
        for fn in runners.values():  # warm-up, untimed
            fn()
        runs: dict[str, list[dict]] = {m: [] for m in METHODS}
        for rep in range(repeats):
            for m in METHODS:
                runs[m].append(timed(runners[m], B * T[m]))
            _log(f"batch {B} repeat {rep + 1}/{repeats}: " + ", ".join(
                f"{m} {runs[m][-1]['steps_per_s'] / 1e6:.3g}M/s" for m in METHODS))
        collector.shutdown()
        vec.close()
        for m in METHODS:
            rates = [r["steps_per_s"] for r in runs[m]]
            best = max(runs[m], key=lambda r: r["steps_per_s"])
            results[m][str(B)] = {"steps_per_s": best["steps_per_s"],
                                  "median_steps_per_s": statistics.median(rates),
                                  "steps_per_run": best["steps"], "T": T[m],
                                  "best_wall_s": best["wall_s"], "best_cpu_s": best["cpu_s"],
                                  "runs": len(rates)}
        results["gym_sync"][str(B)]["build_s"] = gym_build_s

    ratios = {}
    ref = str(max(batches))
    for m, name in (("torchrl_step", "torchrl_env_over_raw"),
                    ("torchrl_step_categorical", "torchrl_env_categorical_over_raw"),
                    ("torchrl_rollout", "torchrl_rollout_over_raw"),
                    ("collector", "collector_over_raw"), ("gym_sync", "gym_sync_over_raw")):
        raw = results["raw"][ref]
        ratios[name] = results[m][ref]["steps_per_s"] / raw["steps_per_s"]
        ratios[name + "_median"] = (results[m][ref]["median_steps_per_s"]
                                    / raw["median_steps_per_s"])
    report = {
        "benchmark": "env_throughput",
        "description": "env steps/s of raw torch stepping, GridEnv (step loop, rollout, "
                       "Collector) and gymnasium SyncVectorEnv of GridGymEnv",
        "grid": "paper_grid(terminal_goal=True), obs_mode=coords, max_steps=100, "
                "uniform random actions (one-hot for GridEnv), auto-reset of done sub-envs",
        "throughput_definition": "sub-env transitions per wall second (B * T / wall_s); "
                                 "steps_per_s is the best of the runs",
        "timing_method": "time.perf_counter wall seconds, time.process_time CPU seconds, "
                         f"torch.set_num_threads({args.threads}), after one untimed warm-up",
        "ratio_batch": int(ref),
        "ratios": ratios,
        "target": "torchrl_env_over_raw >= 0.5 at B=4096",
        "quick": args.quick,
        "batches": batches,
        "results": results,
        "machine": {"python": platform.python_version(), "torch": torch.__version__,
                    "torchrl": torchrl.__version__, "gymnasium": gymnasium.__version__,
                    "cpu_count": os.cpu_count(), "threads": args.threads,
                    "loadavg_start": load_start, "loadavg_end": list(os.getloadavg())},
        "total_s": time.perf_counter() - t_start,
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        atomic_write(args.out, lambda fh: fh.write(text + "\n"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
