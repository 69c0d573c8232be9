"""``neural-samm evaluate``: a model directory's expert under every attack and radius.

For a model written by ``neural-samm train-expert`` (:func:`~.deep_expert.train_deep_expert`)
the greedy Q-network policy is rolled out ``episodes`` times in its environment under each
attack (a registered adversary kind's environment face; ``pgd`` names the critic's face on
continuous observations) and, on continuous observations, each L-inf radius ``eps``. The
result is ``OUT/evaluation.json``::

    {attack: {eps: {mean_return, std_return, success_rate, episodes}}}

with ``eps`` written as a string (``"0.05"``); a grid's attacks choose within B(s) and have
no radius, so their single key is ``"B(s)"``. ``success_rate`` is the fraction of episodes
that ended with ``terminated`` on grids (the goal) and ``null`` on CartPole (where ending
is failing). ``OUT/robustness.png`` draws mean return against eps per attack (bars on
grids).

The model directory is checked before anything runs (:func:`~.model_dir.check_model_dir`,
which ``irl``'s ``demos.source`` runs too): every file the card lists, the Q-network's
shapes and weights, the card's config and metrics against ``config.yaml`` and
``metrics.json``, and on grids ``policy.pt`` and ``adversary_kernel.pt`` against the world.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from ..config import AdversaryConfig, ConfigError, ExperimentConfig
from ..rng import isolated
from .build import build_problem
from .deep_expert import attack_kinds, evaluation_kinds
from .io import write_json
from .model_dir import check_model_dir

__all__ = ["ATTACK_ALIASES", "DEFAULT_RADII", "Evaluation", "check_model_dir", "evaluate_model",
           "format_evaluation"]

#: names accepted for ``--attacks`` beside the registered kinds, and the kind they mean
ATTACK_ALIASES = {"pgd": "critic"}
#: attacks of a fixed grid model in the default list beside those that attack a learner:
#: the exact optimal adversary of its greedy policy (a tabular solve, milliseconds on the
#: paper grid), the worst case over B(s)
GRID_DEFAULT_EXTRA = ("optimal",)
GRID_KEY = "B(s)"
#: the radii a CartPole model is evaluated at when ``--eps`` is not given and its adversary
#: has no positive radius (trained clean, or with ``eps: 0``): issue 11's robustness
#: curve; a model trained under attack is evaluated at its own ``adversary.eps``
DEFAULT_RADII = (0.0, 0.025, 0.05, 0.1)


@dataclass(frozen=True)
class Evaluation:
    """``table[attack][eps] = {mean_return, std_return, success_rate, episodes}`` and
    where it was written."""

    table: dict
    model: Path
    out: Path


def _attacks(cfg: ExperimentConfig, requested: list[str] | None) -> list[tuple[str, str]]:
    """``[(name as asked, registered kind)]``: by default the kinds that attack a learner
    (:func:`~.deep_expert.attack_kinds`) and, on grids, :data:`GRID_DEFAULT_EXTRA`; on
    request also those that first learn against the fixed model (``learned``: minutes of
    DQN per radius on CartPole, about 12 s on the paper grid)."""
    allowed = list(evaluation_kinds(cfg))
    aliases = {a: k for a, k in ATTACK_ALIASES.items()
               if k in allowed and cfg.env.kind == "cartpole"}
    extra = [] if cfg.env.kind == "cartpole" else [k for k in GRID_DEFAULT_EXTRA
                                                     if k in allowed]
    names = [*attack_kinds(cfg), *extra] if requested is None else requested
    out = []
    for name in names:
        kind = aliases.get(name, name)
        if kind not in allowed:
            raise ConfigError([f"--attacks: {name!r} cannot attack this model "
                               f"({cfg.env.kind}); allowed: "
                               f"{', '.join([*allowed, *aliases])}"], "command line")
        out.append((name, kind))
    return out


def evaluate_model(model_dir: str | os.PathLike, out_dir: str | os.PathLike, *,
                   episodes: int = 20, attacks: list[str] | None = None,
                   eps: list[float] | None = None, seed: int = 0,
                   pgd_steps: int | None = None,
                   pgd_objective: str | None = None) -> Evaluation:
    """Evaluate the model in ``model_dir`` (see the module docs) into ``out_dir``;
    ``pgd_steps`` and ``pgd_objective`` replace the model's ``adversary.pgd_steps`` /
    ``adversary.pgd_objective`` for the critic's PGD on continuous observations (a kind
    other than the model's own gets the flags it takes). Without ``eps``, continuous models
    are attacked at their ``adversary.eps``, or at :data:`DEFAULT_RADII` when they have no
    positive one (radius 0 alone would give every attack the clean return)."""
    from torchrl.modules import QValueActor

    from ..rl.deep import evaluate_policy
    from .deep_expert import _attacked_env  # the env and its attack, as train-expert builds

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ConfigError([f"--episodes: an int >= 1, got {episodes!r}"], "command line")
    cfg, loaded = check_model_dir(model_dir)
    grid = cfg.env.kind != "cartpole"
    pgd = {k: v for k, v in (("pgd_steps", pgd_steps), ("pgd_objective", pgd_objective))
           if v is not None}
    chosen = _attacks(cfg, attacks)
    for key in pgd:
        flag = "--" + key.replace("_", "-")
        if grid:
            raise ConfigError([f"{flag}: a grid's attacks choose within B(s); PGD applies "
                               "to continuous observations"], "command line")
        if not any(key in AdversaryConfig(kind=kind).options() for _, kind in chosen):
            raise ConfigError([f"{flag}: none of the attacks evaluated "
                               f"({', '.join(name for name, _ in chosen)}) runs PGD; ask for "
                               "--attacks pgd"], "command line")
    if grid and eps:
        raise ConfigError(["--eps: a grid's attacks choose within B(s) "
                           f"(env.perturb_radius {cfg.env.perturb_radius}); eps is the radius "
                           "of attacks on continuous observations"], "command line")
    own = cfg.adversary.options().get("eps", 0.0)
    radii = list(eps) if eps else [own] if own > 0 else list(DEFAULT_RADII)
    if any(not (isinstance(e, float | int) and 0 <= e < float("inf")) for e in radii):
        raise ConfigError([f"--eps: finite radii >= 0, got {radii}"], "command line")
    problem = build_problem(cfg) if grid else None
    q = loaded.q_network
    table: dict = {}
    for name, kind in chosen:
        table[name] = {}
        kernel = _fixed_kernel(cfg, problem, kind, q) if grid else None
        for e in ([None] if grid else radii):
            run = _at_radius(cfg, kind, e, pgd)
            with isolated(seed):  # every attack and radius from the same seed
                env = _attacked_env(run, problem, kind, q, min(episodes, 64) if grid else 1,
                                    seed, kernel)
                actor = QValueActor(q, in_keys=["observation"],
                                    spec=env.action_spec_unbatched)
                res = evaluate_policy(env, actor, episodes, seed=seed)
            table[name][GRID_KEY if e is None else f"{e:g}"] = {
                "mean_return": res.mean_return, "std_return": res.std_return,
                "success_rate": res.success_rate if grid else None, "episodes": episodes}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "evaluation.json", table)
    _figure(table, out / "robustness.png", title=f"{Path(model_dir).name}: greedy return "
                                                  f"over {episodes} episodes")
    return Evaluation(table=table, model=Path(model_dir), out=out)


def _fixed_kernel(cfg: ExperimentConfig, problem, kind: str, q):
    """For a grid kind whose environment face samples a given kernel (the optimal and the
    learned adversary), its tabular face against the model's greedy observation policy and
    the true reward (what the rollouts play); ``None`` for the other kinds."""
    from ..adversaries import make_adversary
    from ..rl.deep.alternation import greedy_policy, q_table

    adversary = make_adversary(kind, grid=problem.grid, **cfg.adversary.options_for(kind))
    if "kernel" not in adversary.needs_on("grid"):
        return None
    policy = greedy_policy(q_table(problem.grid, q, cfg.dqn.obs))
    return adversary.attack(problem.samdp, policy=policy, reward=problem.true_reward,
                            reward_on=cfg.env.reward_on)


def _at_radius(cfg: ExperimentConfig, kind: str, eps: float | None, pgd: dict
               ) -> ExperimentConfig:
    """The config whose adversary attacks at radius ``eps``: the model's own adversary keys
    with ``eps`` (and the PGD flags) replaced, or, for a model trained without a radius
    (``adversary.kind: none``), the defaults of the attack ``kind`` at ``eps`` and the PGD
    flags. A flag the model's own kind does not take (a model trained under the uniform
    ball) goes to the evaluated ``kind``, with the keys it shares with the model's section
    (:meth:`~neural_samm.config.AdversaryConfig.options_for`)."""
    if eps is None:
        return cfg
    own = cfg.adversary
    if "eps" in own.options():
        section = own.replace(eps=eps, **_taken(pgd, own))
        if kind == own.kind or set(pgd) <= set(own.options()):
            return cfg.replace(adversary=section)
        target = AdversaryConfig(kind=kind)
        return cfg.replace(adversary=target.replace(**{**section.options_for(kind),
                                                       **_taken(pgd, target)}))
    fresh = AdversaryConfig(kind=kind)
    if "eps" not in fresh.options():
        return cfg
    return cfg.replace(adversary=fresh.replace(eps=eps, **_taken(pgd, fresh)))


def _taken(pgd: dict, section: AdversaryConfig) -> dict:
    """The PGD flags ``section``'s kind takes."""
    return {k: v for k, v in pgd.items() if k in section.options()}


def _figure(table: dict, path: Path, *, title: str) -> Path:
    from ..dashboards.figures import robustness_curves

    return robustness_curves(path, {a: {k: (v["mean_return"], v["std_return"])
                                        for k, v in by_eps.items()}
                                    for a, by_eps in table.items()}, title=title)


def format_evaluation(ev: Evaluation) -> str:
    """The table as Markdown: one row per attack and radius."""
    rows = ["| attack | eps | mean return | std | success | episodes |",
            "|---|---|---|---|---|---|"]
    for attack, by_eps in ev.table.items():
        for e, m in by_eps.items():
            success = "-" if m["success_rate"] is None else f"{m['success_rate']:.2f}"
            rows.append(f"| {attack} | {e} | {m['mean_return']:.2f} | {m['std_return']:.2f} "
                        f"| {success} | {m['episodes']} |")
    return "\n".join(rows)
