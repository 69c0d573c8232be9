"""Objects from a config: the grid, its SA-MDP, the learner's features, the true reward.

The learner's feature map (``features``) and the features the true reward is defined on
(``features.true_kind``, or the object rule of an objectworld) are kept apart, so a
learner can see a subset, one-hot cells or a learned encoder while the expert's reward
stays the paper's ``phi w*``. With a family env (``env.kind: grid_family`` or
``objectworld_family``) every problem is one layout of the family, by index
(:func:`layout_grid`); an encoder pretrained across layouts comes from the family's tune
layouts (:mod:`.encoders`).
"""

from __future__ import annotations

import copy
import dataclasses
import warnings
from dataclasses import dataclass

import torch
from torch import Tensor

from ..adversaries import Adversary, make_adversary
from ..config import (
    AdversaryConfig,
    ConfigError,
    EnvConfig,
    ExperimentConfig,
    FeaturesConfig,
)
from ..config.env import CONTINUOUS_ENV_KINDS
from ..config.features import NEIGHBOURHOOD_OBJECTIVES
from ..config.fields import MAX_PARAMETERS, MAX_TABLE_ENTRIES, parameter_count
from ..data import sample_demonstrations
from ..devices import DeviceError, module_device, resolve_device
from ..features import FeatureMap, feature_table, make_features
from ..features.pretrain import pretrain
from ..samdp import GridWorld, ObjectWorld, TabularSAMDP
from ..samdp.families import GridFamily, LayoutSplit, ObjectWorldFamily
from ..samdp.threads import single_threaded

__all__ = ["EXPLORATION_STEPS", "Problem", "build_problem", "check_learned_sizes",
           "check_table_sizes", "family_of",
           "grid_from_config", "layout_grid", "layout_split", "learner_features",
           "require_own_expert", "run_device", "single_threaded", "true_reward_of"]

#: Length of each uniform-random exploration episode used for pretraining.
EXPLORATION_STEPS = 30


def grid_from_config(env: EnvConfig) -> GridWorld:
    """The :class:`GridWorld` (or :class:`ObjectWorld`) of an ``env`` config section."""
    spec = dict(rows=env.rows, cols=env.cols, goal=tuple(env.goal),
                danger=tuple(tuple(d) for d in env.danger),
                initial=tuple(tuple(i) for i in env.initial), slip=env.slip,
                gamma=env.gamma, perturb_radius=env.perturb_radius,
                perturb_goal=env.perturb_goal, terminal_goal=env.terminal_goal)
    if env.kind == "objectworld":
        return ObjectWorld(**spec, objects=tuple(tuple(o) for o in env.objects),
                           n_colours=env.n_colours)
    return GridWorld(**spec)


def family_of(cfg: ExperimentConfig) -> GridFamily:
    """The layout family of a config: the ``layouts`` generator with the env's dynamics
    (a :class:`GridFamily`, or an :class:`ObjectWorldFamily` for object worlds)."""
    env = cfg.env
    dynamics = dict(slip=env.slip, gamma=env.gamma, perturb_radius=env.perturb_radius,
                    perturb_goal=env.perturb_goal, terminal_goal=env.terminal_goal)
    spec = cfg.layouts.family_spec(env.world)
    if env.world == "objectworld":
        return ObjectWorldFamily(**spec, **dynamics, n_colours=env.n_colours)
    return GridFamily(**spec, **dynamics)


def layout_split(cfg: ExperimentConfig) -> LayoutSplit:
    """The config's pretrain / tune / report split."""
    return LayoutSplit(pretrain=cfg.layouts.pretrain, tune=cfg.layouts.tune,
                       report=cfg.layouts.report)


def layout_grid(cfg: ExperimentConfig, layout: int | None = None) -> GridWorld:
    """The world of one run: the env's layout, or layout ``layout`` of a family env
    (default ``layouts.index``, else the first layout of ``layouts.use``). A continuous env
    (``cartpole``) has no layout: it is refused with a :class:`ConfigError`."""
    if cfg.env.kind in CONTINUOUS_ENV_KINDS:
        raise ConfigError([f"env.kind: {cfg.env.kind} has no tabular model; this job needs "
                           "grid, objectworld, grid_family or objectworld_family "
                           f"({cfg.env.kind} is for `neural-samm train-expert`)"], cfg.name)
    if not cfg.env.is_family:
        if layout is not None:
            raise ValueError(f"layout {layout}: env.kind {cfg.env.kind!r} is one layout; a "
                             "layout index needs env.kind grid_family or objectworld_family")
        return grid_from_config(cfg.env)
    return family_of(cfg).layout(cfg.layouts.run_index() if layout is None else layout)


@dataclass(frozen=True)
class Problem:
    """Everything a job needs about the world.

    Attributes:
        grid: the spec (a :class:`GridWorld` or :class:`ObjectWorld`).
        samdp: its tabular SA-MDP.
        feature_map: the learner's phi (handcrafted, a subset, or a learned encoder).
        features: ``[S, k]`` the learner's phi of every state.
        true_features: ``[S, k*]`` the features the true reward is defined on.
        true_weights: ``[k*]`` w*.
        true_reward: ``[S]`` R = true_features w*.
        reward_on: ``"believed"`` or ``"true_state"``.
        features_config: the ``features`` section (``joint`` training happens in IRL).
        observations: ``[S, *obs]`` every state's observation in the learner's mode.
        adversary_config: the ``adversary`` section: its kind's keys (e.g. the critic's
            ``mode``) apply whenever that kind is built here.
        layout: the family layout index (``None`` for a one-layout env).
    """

    grid: GridWorld
    samdp: TabularSAMDP
    feature_map: FeatureMap
    features: Tensor
    true_features: Tensor
    true_weights: Tensor
    true_reward: Tensor
    reward_on: str
    features_config: FeaturesConfig
    observations: Tensor
    adversary_config: AdversaryConfig | None = None
    layout: int | None = None

    @property
    def device(self) -> torch.device:
        """Where the problem's tables live (``cfg.device``; :mod:`neural_samm.devices`)."""
        return self.samdp.device

    def to(self, device: torch.device | str) -> Problem:
        """The same problem with its tables (and a learned feature map) on ``device``."""
        device = torch.device(device)
        if device == self.device:
            return self
        fmap = self.feature_map  # a learned one is moved (a copy: the caller's stays put)
        has_tensors = any(True for _ in fmap.parameters()) or any(True for _ in fmap.buffers())
        if has_tensors and module_device(fmap) != device:
            fmap = copy.deepcopy(fmap).to(device)
        return dataclasses.replace(
            self, samdp=self.samdp.to(device), feature_map=fmap,
            features=self.features.to(device), true_features=self.true_features.to(device),
            true_weights=self.true_weights.to(device), true_reward=self.true_reward.to(device),
            observations=self.observations.to(device))

    def adversary(self, kind: str) -> Adversary:
        """The adversary of a config name on this grid, with the config's keys for it
        (:meth:`~neural_samm.config.AdversaryConfig.options_for`)."""
        section = self.adversary_config
        options = {} if section is None else section.options_for(kind)
        return make_adversary(kind, grid=self.grid, **options)


def learner_features(cfg: FeaturesConfig, grid: GridWorld, samdp: TabularSAMDP, *,
                     seed: int, experiment: ExperimentConfig | None = None,
                     device: torch.device | str = "cpu") -> FeatureMap:
    """The learner's feature map of a ``features`` section (a learned one initialised on
    the CPU, then moved to ``device`` and pretrained there).

    A learned encoder is seeded with ``seed``; with ``pretrain`` it is trained on
    ``pretrain_episodes`` uniform-random episodes of :data:`EXPLORATION_STEPS` steps from P0
    (observations, next observations and actions of every step), then put in eval mode;
    with ``pretrain_on: family`` it is trained across the pretrain layouts of the experiment's
    family instead (:func:`~neural_samm.jobs.encoders.cross_layout_encoder`, cached) and is
    the same encoder on every layout.
    """
    if not cfg.learned:
        return make_features(cfg.kind, grid)
    if cfg.pretrained_on == "family":
        from .encoders import cross_layout_encoder

        if experiment is None:
            raise ValueError("an encoder pretrained across layouts needs the experiment config "
                             "(its family and true reward)")
        return cross_layout_encoder(experiment.replace(features=cfg), seed=seed,
                                    device=device)
    encoder = make_features("learned", grid, encoder=cfg.encoder, obs=cfg.observation,
                            dim=cfg.dim, spectral_norm=cfg.spectral_norm, seed=seed,
                            hidden=cfg.hidden).to(device)
    if cfg.pretrain != "none":
        uniform = torch.full((samdp.num_states, samdp.num_actions), 1.0 / samdp.num_actions,
                             dtype=torch.float64)
        demos = sample_demonstrations(samdp, uniform, None, episodes=cfg.pretrain_episodes,
                                      max_steps=EXPLORATION_STEPS, seed=seed)
        step = demos.valid[:, :-1] & demos.valid[:, 1:]
        mode = encoder.obs_mode
        pretrain(encoder, cfg.pretrain, grid.observe(demos.state[:, :-1][step], mode),
                 next_obs=grid.observe(demos.state[:, 1:][step], mode),
                 actions=demos.action[:, :-1][step], num_actions=samdp.num_actions,
                 steps=cfg.pretrain_steps, seed=seed, radius=cfg.pretrain_radius)
    return encoder


def check_table_sizes(cfg: ExperimentConfig, grid: GridWorld) -> None:
    """Refuse a grid whose perturbation sets or handcrafted feature tables (the learner's
    and the true reward's) would hold more than :data:`MAX_TABLE_ENTRIES` numbers, before
    any of them is allocated, and a feature kind the registry cannot build on it (a
    :class:`ConfigError` naming the key). B(s) holds s and its
    shifts by 1..r cells in the four directions (a shift past the border adds nothing)."""
    states = grid.num_states
    radius = min(grid.perturb_radius, max(grid.rows, grid.cols) - 1)
    members = 1 + 4 * radius
    problems = []
    if states * members > MAX_TABLE_ENTRIES:
        problems.append(f"env.perturb_radius: {grid.perturb_radius} gives B(s) up to {members} "
                        f"states on {states:,} states ({states * members:,} entries); at "
                        f"most {MAX_TABLE_ENTRIES:,} (a smaller radius or grid)")
    kinds = [("features.true_kind", cfg.features.resolved_true_kind(cfg.env))]
    if not cfg.features.learned:
        kinds.insert(0, ("features.kind", cfg.features.kind))
    for key, kind in kinds:
        if isinstance(grid, ObjectWorld) and key == "features.true_kind":
            continue  # an object world's true reward is its object rule
        try:
            dim = make_features(kind, grid).dim
        except ValueError as exc:  # a subset naming no feature of the kind, ...
            problems.append(f"{key}: {' '.join(str(exc).split())}")
            continue
        if states * dim > MAX_TABLE_ENTRIES:
            problems.append(f"{key}: {kind} features of the {states:,} states hold "
                            f"{states * dim:,} numbers; at most {MAX_TABLE_ENTRIES:,} (fewer "
                            "features or a smaller grid)")
    if problems:
        raise ConfigError(problems, cfg.name)


def check_learned_sizes(cfg: ExperimentConfig, grid: GridWorld) -> None:
    """Refuse learned features whose tables or encoder would not fit on ``grid``, before any
    of them is allocated (:class:`ConfigError` naming the key; limits in
    :mod:`neural_samm.config.fields`).

    The tables are the observations and the features of every state, the pretraining
    observations (and next observations, or window targets) and the encoder's parameters
    (sized on PyTorch's ``meta`` device).
    """
    f = cfg.features
    states, mode = grid.num_states, f.observation
    width = grid.observe(torch.zeros((), dtype=torch.long), mode).numel()
    if f.pretrained_on == "family":
        split = layout_split(cfg)
        samples = sum(family_of(cfg).layout(i).num_states for i in split.indices("pretrain"))
    else:
        samples = f.pretrain_episodes * EXPLORATION_STEPS
    channels = width // states if mode == "image" else 0
    tables = [("obs", states * width, f"the {mode} observations of the {states:,} states",
               "a smaller grid or coords observations"),
              ("dim", states * f.dim, f"the features of the {states:,} states",
               "fewer features or a smaller grid"),
              ("pretrain_episodes", 0 if f.pretrained_on != "layout" else 2 * samples * width,
               f"the {mode} observations of {samples:,} pretraining steps and the next ones",
               "fewer episodes")]
    if f.pretrained_on != "none" and f.pretrain in NEIGHBOURHOOD_OBJECTIVES:
        tables.append(("pretrain_radius", samples * channels * (2 * f.pretrain_radius + 1) ** 2,
                       f"the {f.pretrain} windows of {samples:,} pretraining observations",
                       "a smaller radius"))
    problems = [f"features.{key}: {what} hold {size:,} numbers; at most {MAX_TABLE_ENTRIES:,} "
                f"({hint})" for key, size, what, hint in tables if size > MAX_TABLE_ENTRIES]
    if not problems:
        if f.encoder == "mlp" and mode == "coords":  # two inputs: built, not sized on meta
            count = parameter_count((width, *f.hidden, f.dim))
        else:
            with torch.device("meta"):
                encoder = make_features("learned", grid, encoder=f.encoder, obs=mode,
                                        dim=f.dim, spectral_norm=f.spectral_norm,
                                        hidden=f.hidden)
            count = sum(p.numel() for p in encoder.parameters())
        if count > MAX_PARAMETERS:
            problems.append(f"features.encoder: the {f.encoder} encoder on {mode} observations "
                            f"of this grid has {count:,} parameters; at most "
                            f"{MAX_PARAMETERS:,} (smaller features.hidden or features.dim)")
    if problems:
        raise ConfigError(problems, cfg.name)


def true_reward_of(cfg: ExperimentConfig, grid: GridWorld,
                   weights: tuple[float, ...] | None = None) -> tuple[Tensor, Tensor]:
    """``(phi_true [S, k*], w* [k*])`` of the config's true reward on ``grid``: the object
    rule of an object world, else ``features.true_kind`` with ``true_weights`` (or
    ``weights``)."""
    if isinstance(grid, ObjectWorld):
        if weights is not None:
            raise ValueError("an object world's true reward is its object rule; other "
                             "weights are not supported there")
        return grid.ideal_features(), grid.true_reward_weights()
    kind = cfg.features.resolved_true_kind(cfg.env)
    phi = feature_table(make_features(kind, grid), grid)
    w = torch.tensor(cfg.true_weights if weights is None else weights, dtype=torch.float64)
    if w.shape != (phi.shape[1],):
        raise ValueError(f"true_weights has {w.numel()} entries; the true reward's features "
                         f"'{kind}' have {phi.shape[1]}")
    return phi, w


def run_device(cfg: ExperimentConfig) -> torch.device:
    """The device of a run (``cfg.device`` on this machine, :func:`~neural_samm.devices.
    resolve_device`); a :class:`ConfigError` naming ``device`` when it does not exist here."""
    try:
        return resolve_device(cfg.device)
    except DeviceError as exc:
        raise ConfigError([str(exc)], cfg.name) from None


def build_problem(cfg: ExperimentConfig, *, seed: int | None = None,
                  layout: int | None = None,
                  device: torch.device | str | None = None) -> Problem:
    """Build the world of an experiment config (one layout of a family env: ``layout``,
    default :func:`layout_grid`'s), on the config's ``device`` (:func:`run_device`: the
    tables are built on the CPU and moved there; a learned encoder is pretrained there;
    ``device`` overrides it).

    ``seed`` (default ``cfg.seed``) seeds a learned encoder and its pretraining data; the
    handcrafted parts do not depend on it. A true reward that is the same in every state
    is warned about (``UserWarning``): the run is still defined, its reward correlations
    are not.
    """
    device = run_device(cfg) if device is None else torch.device(device)
    grid = layout_grid(cfg, layout)
    if cfg.env.is_family and layout is None:
        layout = cfg.layouts.run_index()
    check_table_sizes(cfg, grid)
    if cfg.features.learned:
        check_learned_sizes(cfg, grid)
    samdp = grid.build()
    with single_threaded():  # every table, not only the encoder's training (thread-free bits)
        feature_map = learner_features(cfg.features, grid, samdp,
                                       seed=cfg.seed if seed is None else seed, experiment=cfg,
                                       device=device)
        phi = feature_table(feature_map, grid).cpu()
        true_phi, w = true_reward_of(cfg, grid)
        obs = grid.observe(torch.arange(samdp.num_states), feature_map.obs_mode)
        reward = true_phi @ w
    if not bool(torch.isfinite(reward).all()):
        raise ConfigError([f"true_weights: {list(cfg.true_weights)} give a true reward that is "
                           "not finite in some state (its features times the weights overflow "
                           "float64); give smaller weights"], cfg.name)
    if bool((reward == reward[0]).all()):
        warnings.warn(f"the true reward is {float(reward[0]):g} in every state (true_weights "
                      f"{list(cfg.true_weights)}): every policy is optimal, and SCC and PCC "
                      "are undefined (reported as null)", UserWarning, stacklevel=2)
    problem = Problem(grid=grid, samdp=samdp, feature_map=feature_map, features=phi,
                      true_features=true_phi, true_weights=w, true_reward=reward,
                      reward_on=cfg.env.reward_on, features_config=cfg.features,
                      observations=obs, adversary_config=cfg.adversary, layout=layout)
    return problem.to(device)


def require_own_expert(cfg: ExperimentConfig, job: str) -> None:
    """Refuse ``demos.source`` in a job that trains its own experts (only ``irl`` starts
    from a shipped model)."""
    if cfg.demos.source is not None:
        raise ConfigError([f"demos.source: the {job} job trains its own experts; only "
                           "`neural-samm irl` starts from a model directory"], cfg.name)
