"""The learned adversary against the exact optimal adversary on grids (issue 11; prints JSON).

For each grid and seed: the victim is the epsilon-greedy (0.1) optimal clean policy of the
grid's default reward (+1 goal, -1 danger); the adversary is the one ``adversary.kind:
learned`` builds (``make_adversary("learned", frames=F, dqn_seed=seed).attack(...)``: DQN over
the B(s) choices in its MDP with one-hot observations of the true state and the best greedy
snapshot kept, :meth:`neural_samm.rl.learned_adversary.LearnedAdversary.grid_config`; settings
chosen on the family's tune layouts 20, 21, 24 with DQN seeds 100-102; nothing here was
chosen on the grids and seeds below).

Reported per run: the victim's value clean, under the learned adversary (exact policy
evaluation of its kernel, Eq. 4), under the exact optimal one (``solve_optimal_adversary``,
Eq. 6) and under the uniform adversary over B(s); ``damage`` = (V_clean - V_learned) /
(V_clean - V_opt), the fraction of the optimal attack's harm the learned one does;
``shortfall`` = 1 - damage, the learned adversary's value gap as a fraction of the optimal
attack's effect ("within 5%": shortfall <= 0.05). ``gap`` = |V_learned - V_opt| / |V_opt| is
recorded too; it means little where V_opt is near 0, as on several family layouts.

Grids: the paper's 5 x 5 (terminal goal) and paper-style family layouts 2000-2004
(``samdp.GridFamily``, 7x7-10x10; report layouts).

Run from the repository root::

    .venv/bin/python benchmarks/learned_adversary.py                 # ~5 min on 1 core
    .venv/bin/python benchmarks/learned_adversary.py --layouts --seeds 0   # paper grid only
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
import time


def _case(name: str, grid, seed: int, frames: int) -> dict:
    from neural_samm.adversaries import make_adversary
    from neural_samm.rl import evaluate, solve_optimal_adversary, value_iteration
    from neural_samm.samdp.torch_env import default_reward

    m, r = grid.build(), default_reward(grid).double()
    pi = 0.9 * value_iteration(m, r).policy + 0.1 / m.num_actions
    clean = evaluate(m, pi, r).value
    exact = solve_optimal_adversary(m, pi, r).value
    uniform = evaluate(m, pi, r, make_adversary("uniform").attack(m)).value
    t0 = time.perf_counter()
    kernel = make_adversary("learned", frames=frames, dqn_seed=seed).attack(m, policy=pi,
                                                                            reward=r)
    wall = time.perf_counter() - t0
    learned = evaluate(m, pi, r, kernel).value
    return {"grid": name, "states": m.num_states, "seed": seed, "clean": clean,
            "learned": learned, "optimal": exact, "uniform": uniform,
            "gap": abs(learned - exact) / abs(exact),
            "damage": (clean - learned) / (clean - exact),
            "shortfall": (learned - exact) / (clean - exact),
            "wall_seconds": round(wall, 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--layouts", type=int, nargs="*", default=[2000, 2001, 2002, 2003, 2004])
    p.add_argument("--frames", type=int, default=20_480)
    args = p.parse_args()
    import torch

    torch.set_num_threads(1)
    import torchrl  # noqa: F401  (its logger prints INFO lines on stdout; keep stdout JSON)

    logging.getLogger("torchrl").setLevel(logging.WARNING)
    from neural_samm.samdp import paper_grid
    from neural_samm.samdp.families import GridFamily

    grids = [("paper_grid", paper_grid(terminal_goal=True))]
    family = GridFamily()
    grids += [(f"grid_family_{i}", family.layout(i)) for i in args.layouts]
    runs = []
    for name, grid in grids:
        for seed in args.seeds:
            runs.append(_case(name, grid, seed, args.frames))
            print(json.dumps(runs[-1]), file=sys.stderr, flush=True)
    short = [r["shortfall"] for r in runs]
    out = {"runs": runs, "summary": {
        "shortfall_mean": statistics.fmean(short), "shortfall_max": max(short),
        "runs_within_5_percent": sum(x <= 0.05 for x in short), "runs": len(runs),
        "damage_mean": statistics.fmean(r["damage"] for r in runs),
        "damage_min": min(r["damage"] for r in runs)}}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
