"""The cost of one attack call as the DQN loop makes it (issue 11's attack overhead; prints
JSON).

``benchmarks/dqn.py`` times whole training runs with and without the attack; on this shared
machine those wall times move by +-40% between runs of the same code, so a change to the
attack alone is measured here, per call, on what the jobs build:

- ``pgd``: the critic adversary's continuous face (``make_adversary("critic", eps=0.05,
  pgd_steps=S).attack_factory()``, 1-step PGD by default) on the CartPole preset's
  Q-network (MLP [256, 256], 4 inputs, 2 actions), one observation (1 env) and 8;
- ``critic_grid``: the critic's grid face on the paper grid (coords) at 16 observations,
  the grid preset's Q-network (MLP [64, 64]);
- ``step_*``: one ``step_and_maybe_reset`` of CartPole-v1 (``GymEnv``, actions from a fixed
  random sequence, resets included) bare (``step_bare``) and with the attack transform
  attached as the library attaches it (``append_attack``; a checkout without it:
  ``append_transform``), attacking with no perturbation (``step_none``: TorchRL's transform
  layer alone) and with the 1-step PGD above (``step_pgd``).

Each case runs ``--rounds`` rounds of ``--calls`` calls after a warm-up and reports the
median microseconds per call. ``--root DIR`` also times another checkout of the project
(e.g. a ``git worktree`` of the commit before a change) in a subprocess, the rounds of the
two interleaved, and reports both and their ratio.

Run from the repository root::

    .venv/bin/python benchmarks/attack_cost.py
    .venv/bin/python benchmarks/attack_cost.py --root /tmp/before
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _report import add_out, emit

ROOT = Path(__file__).resolve().parents[1]
CASES = ("pgd_1", "pgd_8", "critic_grid_16", "step_bare", "step_none", "step_pgd")


def _attack(case: str, pgd_steps: int):
    """One case's attack call, seeded (the same in every checkout)."""
    import torch

    from neural_samm.adversaries import make_adversary
    from neural_samm.rl.deep.networks import make_q_network

    torch.manual_seed(0)
    if case.startswith("step"):
        return _step(case, pgd_steps)
    if case.startswith("pgd"):
        net = make_q_network((4,), 2, (256, 256))
        transform = make_adversary("critic", eps=0.05, pgd_steps=pgd_steps).attack_factory()(net)
        obs = torch.randn(int(case.split("_")[1]), 4)
        return lambda: transform.attack.perturb(obs)
    from neural_samm.samdp import paper_grid

    grid = paper_grid(terminal_goal=True)
    net = make_q_network((2,), 4, (64, 64))
    transform = make_adversary("critic").attack_factory(grid=grid, obs_mode="coords")(net)
    state = torch.randint(grid.num_states, (16,))
    obs = grid.observe(state, "coords")
    return lambda: transform.attack.perturb(obs, state)


def _step(case: str, pgd_steps: int):
    """One CartPole step through the env the case builds."""
    import torch
    from dqn import attach_attack
    from torchrl.envs import GymEnv

    from neural_samm.adversaries import make_adversary
    from neural_samm.adversaries.env_attacks import NoAttack
    from neural_samm.adversaries.transform import ObservationAttack
    from neural_samm.rl.deep.networks import make_q_network

    env = GymEnv("CartPole-v1")
    if case != "step_bare":
        if case == "step_none":
            transform = ObservationAttack(NoAttack())
        else:
            net = make_q_network((4,), 2, (256, 256))
            transform = make_adversary("critic", eps=0.05,
                                       pgd_steps=pgd_steps).attack_factory()(net)
        env = attach_attack(env, transform)
    env.set_seed(0)
    actions = torch.nn.functional.one_hot(torch.randint(2, (997,)), 2).to(torch.long)
    state = {"td": env.reset(), "t": 0}

    def step():
        td = state["td"]
        td["action"] = actions[state["t"] % len(actions)]
        state["t"] += 1
        _, state["td"] = env.step_and_maybe_reset(td)

    return torch.no_grad()(step)


def _time(case: str, pgd_steps: int, calls: int) -> float:
    """Microseconds per call of one round (after a warm-up of ``calls // 10``)."""
    fn = _attack(case, pgd_steps)
    for _ in range(max(1, calls // 10)):
        fn()
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls * 1e6


def _worker(pgd_steps: int, calls: int) -> None:
    """Subprocess mode: read case names from stdin, print one round's time per line."""
    import torch

    torch.set_num_threads(1)
    for line in sys.stdin:
        print(_time(line.strip(), pgd_steps, calls), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", help="another checkout to time beside this one")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--calls", type=int, default=1500)
    ap.add_argument("--pgd-steps", type=int, default=1)
    add_out(ap)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        _worker(args.pgd_steps, args.calls)
        return
    roots = {"this": ROOT} | ({"root": Path(args.root).resolve()} if args.root else {})
    procs = {}
    for name, root in roots.items():
        env = dict(os.environ, PYTHONPATH=str(root))
        procs[name] = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--worker", "--calls",
             str(args.calls), "--pgd-steps", str(args.pgd_steps)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=root, env=env)
    times: dict[str, dict[str, list[float]]] = {n: {c: [] for c in CASES} for n in roots}
    for r in range(args.rounds):
        for case in CASES:
            order = list(roots) if r % 2 == 0 else list(reversed(roots))
            for name in order:
                proc = procs[name]
                proc.stdin.write(case + "\n")
                proc.stdin.flush()
                times[name][case].append(float(proc.stdout.readline()))
        print(f"[attack_cost] round {r + 1}/{args.rounds}", file=sys.stderr, flush=True)
    for proc in procs.values():
        proc.stdin.close()
        proc.wait()
    results = {}
    for case in CASES:
        row = {f"{n}_us": statistics.median(times[n][case]) for n in roots}
        row |= {f"{n}_us_all": [round(t, 1) for t in times[n][case]] for n in roots}
        if args.root:
            row["root_over_this"] = row["root_us"] / row["this_us"]
        results[case] = row
    info = {"python": sys.version.split()[0], "cpus": os.cpu_count(),
            "loadavg": os.getloadavg(), "roots": {n: str(p) for n, p in roots.items()},
            "torch_threads": 1, "pgd_steps": args.pgd_steps}
    emit({"benchmark": "attack_cost", "args": vars(args), "info": info,
                       "results": results}, args.out)


if __name__ == "__main__":
    main()
