"""The ``neural-samm`` command line: one subcommand per job.

    neural-samm demo                                  # what `make demo` runs
    neural-samm reproduce [--config FILE] [--out DIR] [--workers N] [key=value ...]
    neural-samm irl --config FILE [--out DIR] [key=value ...]
    neural-samm experts [--config FILE] [key=value ...]
    neural-samm train-expert --config FILE [--out DIR] [--resume] [key=value ...]
    neural-samm ablate [--config FILE] [--out DIR] [--workers N] [--backend process|ray] [k=v]
    neural-samm evaluate --model DIR [--out DIR] [--episodes N] [--attacks a,b] [--eps e,f]
                         [--pgd-steps K] [--pgd-objective clean_action_q|target_cross_entropy]

Every job takes ``key.sub=value`` overrides (e.g. ``irl.iterations=5``, before or after
the options) and writes its run directory under ``runs/<name>/`` unless ``--out`` says
otherwise. A directory holding an earlier run is refused unless ``--overwrite`` (or
``train-expert --resume``); a run appears there only when it succeeds, and never in (or
around) a model directory the job reads, the current directory or the directory of its
``--config`` (:mod:`neural_samm.rundir`). ``experts`` prints its table and takes no
``--out``. Errors are one line (``--debug`` shows the traceback): exit 2
for a refused config or command line, 1 for a failed job, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
import threading
import time
import warnings
from pathlib import Path

import torch

from .adversaries.critic import MAX_PGD_STEPS
from .config import ConfigError, ExperimentConfig, load_config, parse_config
from .config.fields import MAX_SEED
from .rundir import NotCommitted, claimed_run_dir

#: the name of the embedded default config: the config dataclasses' defaults are the paper
#: reproduction, written out key by key in configs/paper_gridworld.yaml
DEFAULT_NAME = "paper_gridworld"


#: most greedy episodes per attack and radius of ``evaluate`` (CartPole: 500 steps each)
MAX_EVAL_EPISODES = 100_000

def _config(args) -> ExperimentConfig:
    """The job's config; refused (before anything is written) when its ``device`` does not
    exist on this machine."""
    from .jobs.build import run_device

    if args.config is not None:
        path = Path(args.config)
        if not path.is_file():
            what = "is a directory" if path.is_dir() else "no such file"
            raise ConfigError([f"--config {path}: {what}; give a YAML config file"],
                              "command line")
        cfg = load_config(path, list(args.overrides))
    else:
        cfg = parse_config({}, list(args.overrides), source="<embedded default config>",
                           default_name=DEFAULT_NAME)
    run_device(cfg)
    return cfg


def _target(args, cfg: ExperimentConfig) -> Path:
    """Where the run ends up (the job itself writes a temporary sibling, :mod:`.rundir`)."""
    return Path(args.out) if args.out is not None else Path("runs") / cfg.name


def _claim(args, cfg: ExperimentConfig, **kw):
    return claimed_run_dir(args.out, cfg.name, overwrite=args.overwrite, config=args.config,
                           **kw)


def _reproduce(args) -> int:
    from .jobs.irl import require_discount, require_reward_settings
    from .jobs.reproduce import format_report, reproduce

    cfg = _config(args)
    require_discount(cfg)
    require_reward_settings(cfg, cfg.reproduce.adversaries, "reproduce.adversaries")
    out = _target(args, cfg)
    with _claim(args, cfg) as work:
        print(f"neural-samm reproduce: {cfg.name} -> {out}", file=sys.stderr)
        result = reproduce(cfg, work, workers=args.workers, progress=not args.quiet)
    print(format_report(cfg, result))
    print(f"Run directory: {out} (TensorBoard: tensorboard --logdir {out / 'tb'})")
    return 0


def _irl(args) -> int:
    from .jobs.irl import run_irl

    cfg = _config(args)
    out = _target(args, cfg)
    reads = [] if cfg.demos.source is None else [cfg.demos.source]
    with _claim(args, cfg, reads=reads) as work:
        outcome = run_irl(cfg, work, progress=not args.quiet)
    print(f"{cfg.irl.method} under {outcome.adversary}: SCC {outcome.scc:.3f}, "
          f"PCC {outcome.pcc:.3f}, feature gap {outcome.feature_gap:.4f}, "
          f"{outcome.result.iterations} iterations ({outcome.result.stop_reason}); "
          f"expert value {outcome.expert_value:.3f}, learner value "
          f"{outcome.learner_value:.3f}")
    print(f"Run directory: {out}")
    return 0


def _ablate(args) -> int:
    from .jobs.ablate import ablate, format_ablation_report, format_failures
    from .jobs.irl import require_discount, require_reward_settings

    cfg = _config(args)
    require_discount(cfg)
    require_reward_settings(cfg, cfg.ablate.adversaries, "ablate.adversaries")
    out = _target(args, cfg)
    try:
        with _claim(args, cfg) as work:
            print(f"neural-samm ablate: {cfg.name} -> {out}", file=sys.stderr)
            result = ablate(cfg, work, workers=args.workers, backend=args.backend,
                            progress=not args.quiet)
            if result.failures:  # committed unless it would replace an earlier run
                raise _KeepEarlier(result)
    except _KeepEarlier as keep:
        print(f"neural-samm ablate: {format_failures(keep.result, keep.kept)}; the earlier "
              f"run in {out} is kept (--overwrite replaces it only when every cell "
              "succeeds), this one beside it", file=sys.stderr)
        return 1
    print(format_ablation_report(cfg, result))
    print(f"Run directory: {out} (TensorBoard HParams: tensorboard --logdir {out / 'tb'})")
    if result.failures:  # the reason on stderr too, where every failure is reported
        print(f"neural-samm ablate: {format_failures(result, out)}", file=sys.stderr)
        return 1
    return 0


class _KeepEarlier(NotCommitted):
    """An ``ablate`` whose cells did not all succeed: an earlier run stays and the new one
    is kept beside it (:mod:`.rundir`: a run is replaced only on success)."""

    def __init__(self, result):
        super().__init__("cells failed")
        self.result = result


def _train_expert(args) -> int:
    from .jobs.deep_expert import check_expert_config, train_deep_expert
    from .rl.deep.checkpoint import CHECKPOINT_NAME

    cfg = _config(args)
    check_expert_config(cfg)  # refused before the directory is claimed or a line printed
    out = _target(args, cfg)
    if args.resume and args.overwrite:
        raise ConfigError(["--resume and --overwrite: continue the run in the directory or "
                           "replace it, not both"], "command line")
    if args.resume and not (out / "checkpoints" / CHECKPOINT_NAME).is_file():
        raise ConfigError([f"--resume: {out} has no checkpoint "
                           f"(checkpoints/{CHECKPOINT_NAME}) to continue from"], cfg.name)
    with _claim(args, cfg, resume=args.resume,
                keep=f"checkpoints/{CHECKPOINT_NAME}") as work:
        print(f"neural-samm train-expert: {cfg.name} ({cfg.env.kind}, {cfg.adversary.kind} "
              f"adversary) -> {out}", file=sys.stderr)
        try:
            expert = train_deep_expert(cfg, work, resume=args.resume,
                                       progress=not args.quiet)
        except KeyboardInterrupt:
            if (work / "checkpoints" / CHECKPOINT_NAME).is_file():
                print(f"neural-samm train-expert: interrupted; continue with the same "
                      f"command and --resume (checkpoint in {out / 'checkpoints'})",
                      file=sys.stderr)
            raise
    m = expert.metrics
    print(f"{m['frames']} frames in {m['train_wall_seconds']:.0f} s "
          f"({m['frames_per_second']:.0f} frames/s); evaluation:")
    for kind, ev in m["evaluation"].items():
        success = "" if ev["success_rate"] is None else f", success {ev['success_rate']:.2f}"
        print(f"  {kind:>8}: return {ev['mean_return']:.2f} ± {ev['std_return']:.2f}"
              f"{success} ({ev['episodes']} episodes)")
    print(f"Model directory: {out} (card.yaml; TensorBoard: tensorboard --logdir {out / 'tb'})")
    return 0


def _experts(args) -> int:
    from .jobs import build_problem, expert_table, format_expert_table
    from .jobs.build import require_own_expert

    cfg = _config(args)
    require_own_expert(cfg, "experts")
    for flag, given in (("--out", args.out is not None), ("--overwrite", args.overwrite)):
        if given:  # every parser has them; experts writes no run directory
            raise ConfigError([f"{flag}: experts prints its table and writes no run "
                               f"directory; leave {flag} out (redirect the output to keep "
                               "it)"], "command line")
    problem = build_problem(cfg)
    t0 = time.perf_counter()
    experts = expert_table(problem, seed=cfg.seed, solver=cfg.expert.solver)
    print(f"Experts on the {cfg.env.rows}x{cfg.env.cols} grid (reward_on={cfg.env.reward_on},"
          f" gamma={cfg.env.gamma}, w*={list(cfg.true_weights)}):\n")
    print(format_expert_table(experts))
    print(f"\n({time.perf_counter() - t0:.1f} s)")
    return 0


def _evaluate(args) -> int:
    from .jobs.evaluate import evaluate_model, format_evaluation

    if args.model is None:
        raise ConfigError(["--model: required: the train-expert model directory to "
                           "evaluate"], "command line")
    if args.config is not None:
        raise ConfigError(["--config: evaluate reads the model directory's own config; "
                           "leave --config out"], "command line")
    if args.overrides:
        raise ConfigError([f"evaluate takes no config overrides, got {' '.join(args.overrides)}"],
                          "command line")
    attacks = None if args.attacks is None else [a.strip() for a in args.attacks.split(",")
                                                  if a.strip()]
    if attacks == []:
        raise ConfigError([f"--attacks: {args.attacks!r} names no attack; give comma-separated "
                           "attack kinds (e.g. none,critic), or leave --attacks out for every "
                           "kind that can attack the model"], "command line")
    eps = None if args.eps is None else _floats(args.eps, "--eps")
    name = Path(args.model).name or "model"
    out = Path(args.out) if args.out is not None else Path("runs") / f"evaluate_{name}"
    with claimed_run_dir(args.out, f"evaluate_{name}", overwrite=args.overwrite,
                         reads=[args.model]) as work:
        ev = evaluate_model(args.model, work, episodes=args.episodes, attacks=attacks,
                            eps=eps, seed=args.seed, pgd_steps=args.pgd_steps,
                            pgd_objective=args.pgd_objective)
    print(format_evaluation(ev))
    print(f"Run directory: {out} (evaluation.json, robustness.png)")
    return 0


def _floats(text: str, flag: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError([f"{flag}: comma-separated numbers, got {text!r}"],
                          "command line") from None


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line, as every other message of the command line
    (argparse prints its usage block first); ``-h`` still shows the usage. The job's
    parsers are of this class too (``add_subparsers`` makes its parent's kind)."""

    def error(self, message: str):
        _usage_error(self.prog, message)


def _usage_error(prog: str, message: str):
    print(f"neural-samm: command line: {' '.join(message.split())} (usage: {prog} -h)",
          file=sys.stderr)
    raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="neural-samm", description=__doc__,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    jobs = [("demo", "the paper reproduction on its embedded config (make demo)"),
            ("reproduce", "Tables 1a, 1b and 2 of the paper, every adversary and method"),
            ("irl", "one IRL experiment; writes metrics.json"),
            ("experts", "the exact expert of every adversary kind and its values"),
            ("ablate", "feature sets x adversaries x seeds x methods: which features IRL needs"),
            ("train-expert", "a DQN expert trained against its adversary; writes a model dir"),
            ("evaluate", "a model directory's expert under every attack and eps")]
    for name, helptext in jobs:
        p = sub.add_parser(name, help=helptext)
        # evaluate reads the model's own config and experts writes no directory: their
        # help leaves those options out (given, they are refused with a line saying why)
        configured, writes = name != "evaluate", name != "experts"
        p.add_argument("--config", help="YAML experiment config (default: the embedded "
                                        "paper config, = configs/paper_gridworld.yaml)"
                       if configured else argparse.SUPPRESS)
        p.add_argument("--out", help="run directory (default: runs/<name>)" if writes
                       else argparse.SUPPRESS)
        p.add_argument("--quiet", action="store_true", help="no progress bars")
        p.add_argument("--overwrite", action="store_true",
                       help="replace an earlier run in the run directory (on success only)"
                       if writes else argparse.SUPPRESS)
        p.add_argument("--debug", action="store_true",
                       help="show the traceback of an error")
        if name in ("demo", "reproduce", "ablate"):
            p.add_argument("--workers", type=_positive_int, default=None,
                           help="processes (default: number of cores)")
        if name == "train-expert":
            p.add_argument("--resume", action="store_true",
                           help="continue from the run directory's last checkpoint")
        if name == "evaluate":
            # checked in _evaluate, not by argparse: an unknown option is named first
            p.add_argument("--model", default=None,
                           help="a train-expert model directory (required)")
            p.add_argument("--episodes", type=_bounded(MAX_EVAL_EPISODES), default=20,
                           help="greedy episodes per attack and eps (default 20, at most "
                                f"{MAX_EVAL_EPISODES:,})")
            p.add_argument("--attacks", default=None,
                           help="comma-separated attacks (default: every kind that can "
                                "attack a learner, and on grids the exact optimal adversary; "
                                "learned on request; pgd = the critic on CartPole)")
            p.add_argument("--eps", default=None,
                           help="comma-separated L-inf radii (continuous observations; "
                                "default: the model's adversary.eps, or 0,0.025,0.05,0.1 "
                                "for a model trained without a positive radius)")
            p.add_argument("--pgd-steps", type=_bounded(MAX_PGD_STEPS), default=None,
                           help="steps of the PGD attack (continuous observations; default: "
                                "the model's adversary.pgd_steps, else the attack's; at most "
                                f"{MAX_PGD_STEPS})")
            p.add_argument("--pgd-objective", default=None,
                           choices=("clean_action_q", "target_cross_entropy"),
                           help="what PGD minimises (default: the model's "
                                "adversary.pgd_objective, else the attack's)")
            p.add_argument("--seed", type=_seed, default=0,
                           help="seed of the rollouts (0 <= seed < 2**63; default 0). A "
                                "model trained with seed s reset its training env with seed "
                                "s + frames at each segment start (s at the first), so for "
                                "episodes held out from training pass another seed (the "
                                "README's numbers use 20000)")
        if name == "ablate":
            p.add_argument("--backend", choices=("process", "ray"), default="process",
                           help="local process pool (default) or a Ray cluster")
        p.add_argument("overrides", nargs="*", metavar="key=value",
                       help="config overrides, e.g. irl.iterations=5" if configured
                       else argparse.SUPPRESS)
    return parser


def _terminated(signum, frame) -> None:
    raise KeyboardInterrupt


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"an int >= 1, got {text!r}")
    return value


def _bounded(most: int):
    """An argparse type: an int in [1, ``most``]."""
    def parse(text: str) -> int:
        value = _positive_int(text)
        if value > most:
            raise argparse.ArgumentTypeError(f"an int in [1, {most:,}], got {text!r}")
        return value
    return parse


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"an int in [0, {MAX_SEED}] (as the config's seed), "
                                         f"got {text!r}")
    return value


def main(argv: list[str] | None = None) -> int:
    """Run one command; every failure is one line on stderr (the traceback with
    ``--debug``): exit 2 for a refused config or command line, 1 for a failed job, 130 when
    interrupted."""
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    unknown = [a for a in extra if a.startswith("-") or "=" not in a]
    if unknown:
        _usage_error(f"neural-samm {args.command}", f"unrecognized arguments: "
                                                    f"{' '.join(unknown)}")
    args.overrides = [*args.overrides, *extra]  # overrides may follow the options too
    torch.set_num_threads(1)  # small env-heavy problems: extra threads only add overhead
    on_main = threading.current_thread() is threading.main_thread()
    # SIGTERM cleans up as Ctrl-C does (rundir, checkpoints); restored on return
    previous = signal.signal(signal.SIGTERM, _terminated) if on_main else None
    try:
        with warnings.catch_warnings(), _torchrl_quiet(not args.debug):
            if not args.debug:  # the caller's warning display is restored after
                warnings.showwarning = _one_line_warning
            return _dispatch(args)
    finally:
        if on_main and previous is not None:
            signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def _torchrl_quiet(quiet: bool):
    """TorchRL's INFO lines (``Initialized LazyTensorStorage ...``, in colour) go to stdout
    among a job's own output: for the job (and its forked workers) its logger is at WARNING,
    by ``RL_LOGGING_LEVEL`` (read when torchrl is imported: the jobs import it lazily) and
    on the logger itself if it is imported already; the logger's and its handlers' levels
    are restored after (torchrl's INFO if it was imported during the job). A level the user
    set in ``RL_LOGGING_LEVEL`` is kept, and ``--debug`` keeps them all."""
    if not quiet or "RL_LOGGING_LEVEL" in os.environ:
        yield
        return
    logger = logging.getLogger("torchrl")
    imported = "torchrl" in sys.modules
    # what to restore: the levels now, or those torchrl's import sets (INFO) if it comes
    # in during the job
    levels = ([logger.level, *(h.level for h in logger.handlers)] if imported else None)
    os.environ["RL_LOGGING_LEVEL"] = "WARNING"
    if imported:
        logger.setLevel(logging.WARNING)
    try:
        yield
    finally:
        os.environ.pop("RL_LOGGING_LEVEL", None)
        if "torchrl" in sys.modules:
            if levels is None or len(levels) != 1 + len(logger.handlers):
                levels = [logging.INFO] * (1 + len(logger.handlers))
            logger.setLevel(levels[0])
            for handler, level in zip(logger.handlers, levels[1:], strict=True):
                handler.setLevel(level)


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning as one line on stderr, like every other message of the command line
    (``--debug`` keeps Python's two-line form with the source location)."""
    print(f"neural-samm: {category.__name__}: {' '.join(str(message).split())}",
          file=sys.stderr if file is None else file)


def _dispatch(args) -> int:
    handlers = {"demo": _reproduce, "reproduce": _reproduce, "irl": _irl, "experts": _experts,
                "ablate": _ablate, "train-expert": _train_expert, "evaluate": _evaluate}
    try:
        return handlers[args.command](args)
    except ConfigError as e:
        if args.debug:
            raise
        print(f"neural-samm: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"neural-samm {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # the one place every other error becomes a line
        if args.debug:
            raise
        detail = str(e).splitlines()[0] if str(e) else ""
        print(f"neural-samm {args.command}: {type(e).__name__}: {detail} (--debug shows "
              "the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
