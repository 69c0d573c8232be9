"""The learned adversary against the exact optimal adversary on grids (issue 11; prints JSON).

For each grid and seed: the victim is the epsilon-greedy (``--victim-epsilon``, default 0.1)
optimal clean policy of the grid's default reward (+1 goal, -1 danger; epsilon 0: its
deterministic greedy policy, the kind of victim ``neural-samm evaluate --attacks learned``
and ATLA's rounds attack); the adversary is the one ``adversary.kind:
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
recorded too; it means little where V_opt is near 0, as on several family layouts (``None``
where V_opt is 0).

Grids: the paper's 5 x 5 (terminal goal) and paper-style family layouts 2000-2004
(``samdp.GridFamily``, 7x7-10x10; report layouts).

Run from the repository root::

    .venv/bin/python benchmarks/learned_adversary.py                 # ~4 min on 1 core
    .venv/bin/python benchmarks/learned_adversary.py --layouts --seeds 0   # paper grid only
    # the tune comparison the kind's settings were chosen on (~15 min on 1 core):
    .venv/bin/python benchmarks/learned_adversary.py --no-paper-grid --layouts 20 21 24 \
        --seeds 100 101 102 --variants kind one_hot_last coords_last
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import torch
from _report import add_out, emit, quiet_torchrl

#: ``--variants``: the kind as the jobs build it, and the two ablations its settings were
#: chosen against (the same DQN without the snapshot selection, on one-hot or coords
#: observations of the true state)
VARIANTS = ("kind", "one_hot_last", "coords_last")


def _learned_kernel(variant: str, grid, m, pi, r, seed: int, frames: int):
    from neural_samm.adversaries import make_adversary
    from neural_samm.rl.deep.adversary import learn_adversary

    kind = make_adversary("learned", frames=frames, dqn_seed=seed)
    if variant == "kind":
        return kind.attack(m, policy=pi, reward=r)
    obs = None  # learn_adversary's default: one-hot states
    if variant == "coords_last":
        obs = grid.observe(torch.arange(m.num_states), "coords").float()
    cfg = kind.grid_config().replace(select_every=0)
    return learn_adversary(m, pi, r, observations=obs, config=cfg).kernel


def _case(name: str, grid, seed: int, frames: int, variant: str, epsilon: float = 0.1
          ) -> dict:
    from neural_samm.adversaries import make_adversary
    from neural_samm.rl import evaluate, solve_optimal_adversary, value_iteration
    from neural_samm.samdp.torch_env import default_reward

    m, r = grid.build(), default_reward(grid).double()
    pi = (1 - epsilon) * value_iteration(m, r).policy + epsilon / m.num_actions
    clean = evaluate(m, pi, r).value
    exact = solve_optimal_adversary(m, pi, r).value
    uniform = evaluate(m, pi, r, make_adversary("uniform").attack(m)).value
    t0 = time.perf_counter()
    kernel = _learned_kernel(variant, grid, m, pi, r, seed, frames)
    wall = time.perf_counter() - t0
    learned = evaluate(m, pi, r, kernel).value
    return {"grid": name, "states": m.num_states, "seed": seed, "variant": variant,
            "victim_epsilon": epsilon,
            "clean": clean, "learned": learned, "optimal": exact, "uniform": uniform,
            "gap": abs(learned - exact) / abs(exact) if exact else None,
            # None where the optimal attack does no harm (nothing to fall short of)
            "damage": (clean - learned) / (clean - exact) if clean != exact else None,
            "shortfall": (learned - exact) / (clean - exact) if clean != exact else None,
            "wall_seconds": round(wall, 1)}


def _summary(runs: list[dict]) -> dict:
    runs = [r for r in runs if r["shortfall"] is not None]
    if not runs:
        return {"runs": 0}
    short = [r["shortfall"] for r in runs]
    return {"shortfall_mean": statistics.fmean(short), "shortfall_max": max(short),
            "runs_within_5_percent": sum(x <= 0.05 for x in short), "runs": len(runs),
            "damage_mean": statistics.fmean(r["damage"] for r in runs),
            "damage_min": min(r["damage"] for r in runs)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--layouts", type=int, nargs="*", default=[2000, 2001, 2002, 2003, 2004])
    p.add_argument("--frames", type=int, default=20_480)
    p.add_argument("--variants", nargs="+", choices=VARIANTS, default=["kind"])
    p.add_argument("--no-paper-grid", action="store_true", help="family layouts only")
    p.add_argument("--victim-epsilon", type=float, default=0.1,
                   help="the victim's epsilon-greedy mixing (0: its deterministic greedy "
                        "policy, the victims of `evaluate --attacks learned` and ATLA)")
    add_out(p)
    args = p.parse_args()
    torch.set_num_threads(1)
    quiet_torchrl()
    from neural_samm.samdp import paper_grid
    from neural_samm.samdp.families import GridFamily

    grids = [] if args.no_paper_grid else [("paper_grid", paper_grid(terminal_goal=True))]
    family = GridFamily()
    grids += [(f"grid_family_{i}", family.layout(i)) for i in args.layouts]
    runs = []
    for variant in args.variants:
        for name, grid in grids:
            for seed in args.seeds:
                runs.append(_case(name, grid, seed, args.frames, variant,
                                  args.victim_epsilon))
                print(json.dumps(runs[-1]), file=sys.stderr, flush=True)
    summary = {v: _summary([r for r in runs if r["variant"] == v]) for v in args.variants}
    out = {"benchmark": "learned_adversary", "args": vars(args), "runs": runs,
           "summary": summary[args.variants[0]] if len(args.variants) == 1 else summary}
    emit(out, args.out)


if __name__ == "__main__":
    main()
