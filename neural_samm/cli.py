"""The ``neural-samm`` command line: one subcommand per job.

    neural-samm demo                       # the paper grid, end to end (make demo)
    neural-samm experts [--config FILE] [key=value ...]
"""

from __future__ import annotations

import argparse
import sys
import time

import torch

from .config import ConfigError, load_config, parse_config


def _config(args):
    overrides = list(args.overrides)
    if args.config:
        return load_config(args.config, overrides)
    return parse_config({}, overrides, source="<defaults>", default_name="paper_gridworld")


def _experts(args) -> int:
    from .jobs import build_problem, expert_table, format_expert_table

    cfg = _config(args)
    problem = build_problem(cfg)
    t0 = time.perf_counter()
    experts = expert_table(problem, seed=cfg.seed)
    print(f"Experts on the {cfg.env.rows}x{cfg.env.cols} grid (reward_on={cfg.env.reward_on},"
          f" gamma={cfg.env.gamma}, w*={list(cfg.true_weights)}):\n")
    print(format_expert_table(experts))
    print(f"\n({time.perf_counter() - t0:.1f} s)")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="neural-samm", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, helptext in [("demo", "the paper grid end to end (what `make demo` runs)"),
                           ("experts", "train the exact expert of every adversary kind")]:
        p = sub.add_parser(name, help=helptext)
        p.add_argument("--config", help="YAML experiment config (default: the paper grid)")
        p.add_argument("overrides", nargs="*", help="key.sub=value overrides")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # env-heavy small problems: threads only add overhead here
    try:
        return {"demo": _experts, "experts": _experts}[args.command](args)
    except ConfigError as e:
        print(f"neural-samm: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
