"""Typed experiment configs, loaded from YAML with field-level errors.

An experiment is described by one YAML file. Every section and every key is optional; the
defaults are the paper's 5x5 grid-world set-up (Section 6 and Appendix B of
``samm_irl.txt``). A complete file, every key at its default::

    name: paper_grid          # default: the file's stem (``paper_grid.yaml``), else "experiment"
    seed: 0                   # integer >= 0
    env:
      kind: grid              # one of ENV_KINDS: grid | objectworld | cartpole
      rows: 5                 # integer >= 2
      cols: 5                 # integer >= 2
      goal: [4, 4]            # [row, col] inside the grid
      danger: [[1, 1], [1, 3], [3, 2]]        # inside, not the goal, no duplicates
      initial:                # [row, col, probability]: p > 0, summing to 1 (within 1e-6)
        - [0, 0, 0.4]
        - [0, 4, 0.2]
        - [4, 0, 0.2]
        - [2, 0, 0.2]
      slip: 0.0               # in [0, 1)
      gamma: 0.9              # in [0, 1)
      perturb_radius: 1       # integer >= 0
      perturb_goal: false     # may the adversary perturb an observation of the goal?
      terminal_goal: false    # does the episode end at the goal?
      reward_on: believed     # one of REWARD_ON: believed | true
      objects: []             # objectworld only: [[row, col, colour], ...] (true reward rule)
      n_colours: 2            # objectworld only, >= 2
    features:                 # the learner's phi
      kind: paper_grid        # paper_grid | one_hot | rbf (optionally [names] / [-names]) | learned
      true_kind: auto         # features of the true reward: auto (kind itself, else paper_grid)
      encoder: mlp            # learned only: mlp (coords | one_hot) | cnn | local (image)
      obs: auto               # learned only: auto | coords | one_hot | image
      dim: 8                  # learned only: number of features
      hidden: [64, 64]        # learned only: MLP widths
      spectral_norm: false    # learned only
      pretrain: none          # none | autoencoder | dynamics | neighbourhood | presence
      pretrain_steps: 300
      pretrain_episodes: 200
      pretrain_radius: 3      # window of neighbourhood / presence
      joint: false            # learned only: train the encoder inside SAMM-IRL
      joint_steps: 20
      joint_lr: 0.01
    true_weights: [0.68, 0.34, 0.34, -0.51, -0.17]  # one per feature of features.true_kind
    adversary:
      kind: uniform           # one of ADVERSARY_KINDS: none | uniform | rs | critic | optimal
    expert:
      solver: exact           # one of EXPERT_SOLVERS: exact | sarsa | modified_sarsa
    demos:
      exact: true             # or: {episodes: 500, max_steps: 100} (optionally with exact: false)
                              # or: {source: models/<name>} (a train-expert model directory)
    irl:
      method: samm            # one of IRL_METHODS: samm | max_margin
      iterations: 30          # integer >= 1
      inner: best_response    # one of IRL_INNER: best_response | robust
      qp: projection          # one of IRL_QP: max_margin | projection
      select: closest         # one of IRL_SELECT: last | closest | mixture
      tol: 1.0e-06            # number > 0
      adversary_mode: fixed   # one of IRL_ADVERSARY_MODES: fixed | adaptive
      inner_steps: 100        # ascent steps of each exact inner solve (integer >= 1)
      inner_restarts: 2       # starts of each exact inner solve (integer >= 1)
      solver: exact           # inner forward solver, one of EXPERT_SOLVERS
    reproduce:                # the paper reproduction (neural-samm reproduce)
      adversaries: [uniform, rs, critic, optimal]
      methods: [samm, max_margin]
      seeds: 3                # integer >= 1
      sampled_episodes: 500   # demonstrations of the sampled setting (Table 3 sizes)
      sampled_max_steps: 100
      table2_adversary: uniform
    ablate:                   # the feature ablation (neural-samm ablate)
      feature_sets:           # kind strings, or features mappings with an optional name
        - paper_grid
        - paper_grid[-goal]
        - paper_grid[-horizontal]
        - paper_grid[-vertical]
        - paper_grid[-danger]
        - paper_grid[-boundary]
        - one_hot
        - {kind: learned}
        - {kind: learned, pretrain: autoencoder}
        - {kind: learned, spectral_norm: true}
        - {kind: learned, pretrain: autoencoder, spectral_norm: true}
      adversaries: [uniform, rs, critic]
      methods: [samm, max_margin]
      seeds: 3
    dqn:                      # deep experts (neural-samm train-expert)
      preset: auto            # auto | grid | cartpole
      frames: null            # null: the preset's
      checkpoint_every: null
      num_envs: 16
      obs: coords             # coords | image
      max_steps: 100
      eps: 0.1                # CartPole attack radius (L-inf, raw units)
      pgd_steps: 10
      eval_episodes: 200
      demo_episodes: 256
      demo_max_steps: 100
      demo_epsilon: 0.05      # the recorded expert acts epsilon-greedily

The public API:

- :class:`ExperimentConfig` and its sections :class:`EnvConfig`, :class:`FeaturesConfig`,
  :class:`AdversaryConfig`, :class:`ExpertConfig`, :class:`DemosConfig`, :class:`IRLConfig`:
  frozen, hashable dataclasses that validate themselves on construction (lists are converted
  to tuples, integers given for float fields to floats).
- :func:`load_config` (a YAML file), :func:`parse_config` (a mapping), both taking overrides
  such as ``["irl.iterations=5", "adversary.kind=rs", "env.danger=[[1,1]]", "seed=3"]``;
  override values are read as YAML and applied to the raw mapping before validation.
- :func:`config_to_dict` (plain YAML-able types; ``parse_config(config_to_dict(c)) == c``)
  and :func:`dump_config` (atomic YAML write).
- :class:`ConfigError` (a ``ValueError``) listing every problem found, each naming the full
  key path, the bad value and what is allowed, e.g.::

      exp.yaml: 2 config errors:
        - env.rowz: unknown key; allowed: kind, rows, cols, ...; did you mean 'rows'?
        - irl.inner: 'robustt' is not one of best_response, robust; did you mean 'robust'?

- The allowed values of each choice field as module constants (``ADVERSARY_KINDS`` ...) and
  :func:`feature_dim`, the number of reward features of a feature kind on an environment.

YAML is read with :class:`yaml.SafeLoader` plus two fixes: ``1e-6`` (no dot) reads as a float,
as in YAML 1.2, and a key repeated in one mapping is an error instead of silently keeping the
last value. An unquoted ``true`` given for a choice field whose allowed values include
``"true"`` (``env.reward_on``) is read as that string.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import yaml

from .atomic import atomic_write

__all__ = [
    "ADVERSARY_KINDS",
    "DEFAULT_FEATURE_SETS",
    "DQN_GRID_OBS",
    "DQN_PRESETS",
    "ENV_KINDS",
    "EXPERT_SOLVERS",
    "FEATURE_DIMS",
    "FEATURE_KINDS",
    "INITIAL_SUM_TOL",
    "IRL_ADVERSARY_MODES",
    "IRL_INNER",
    "IRL_METHODS",
    "IRL_QP",
    "IRL_SELECT",
    "LEARNED_ENCODER_OBS",
    "OBJECTWORLD_MIN_SIDE",
    "OBSERVATION_KINDS",
    "PAPER_GRID_NUM_FEATURES",
    "PAPER_TRUE_WEIGHTS",
    "PRETRAIN_OBJECTIVES",
    "REWARD_ON",
    "SECTIONS",
    "TRUE_FEATURE_KINDS",
    "AblateConfig",
    "AdversaryConfig",
    "ConfigError",
    "DQNSectionConfig",
    "DemosConfig",
    "EnvConfig",
    "ExperimentConfig",
    "ExpertConfig",
    "FeatureSet",
    "FeaturesConfig",
    "IRLConfig",
    "ReproduceConfig",
    "config_to_dict",
    "dump_config",
    "feature_dim",
    "load_config",
    "parse_config",
]

# --------------------------------------------------------------------------- allowed values
# A new kind is one more entry in the tuple (plus its implementation elsewhere).

#: Environment kinds (``env.kind``): the paper's grid, a grid with coloured objects whose
#: reward the paper's features cannot express (``neural_samm.samdp.ObjectWorld``), or
#: gymnasium's CartPole-v1 (deep experts only: ``neural-samm train-expert``).
ENV_KINDS: tuple[str, ...] = ("grid", "objectworld", "cartpole")
#: Reward feature maps (``features.kind``); handcrafted kinds also take a subset in brackets.
FEATURE_KINDS: tuple[str, ...] = ("paper_grid", "one_hot", "rbf", "learned")
#: Handcrafted feature kinds a true reward can be defined on (``features.true_kind``).
TRUE_FEATURE_KINDS: tuple[str, ...] = ("auto", "paper_grid", "one_hot", "rbf")
#: Learned encoders and the observation modes each reads (first: the default).
LEARNED_ENCODER_OBS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {"mlp": ("coords", "one_hot"), "cnn": ("image",), "local": ("image",)})
#: Observation modes of a grid state.
OBSERVATION_KINDS: tuple[str, ...] = ("coords", "one_hot", "image")
#: Hyper-parameter presets of deep experts (``dqn.preset``).
DQN_PRESETS: tuple[str, ...] = ("auto", "grid", "cartpole")
#: Observations a deep grid expert can read (``dqn.obs``).
DQN_GRID_OBS: tuple[str, ...] = ("coords", "image")
#: Self-supervised pretraining objectives (``features.pretrain``).
PRETRAIN_OBJECTIVES: tuple[str, ...] = ("none", "autoencoder", "dynamics", "neighbourhood",
                                         "presence")
#: Adversaries (``adversary.kind``).
ADVERSARY_KINDS: tuple[str, ...] = ("none", "uniform", "rs", "critic", "optimal")
#: Solvers for the expert's policy (``expert.solver``).
EXPERT_SOLVERS: tuple[str, ...] = ("exact", "sarsa", "modified_sarsa")
#: IRL algorithms (``irl.method``).
IRL_METHODS: tuple[str, ...] = ("samm", "max_margin")
#: Inner policy optimisation of each IRL iteration (``irl.inner``).
IRL_INNER: tuple[str, ...] = ("best_response", "robust")
#: Weight update of each IRL iteration (``irl.qp``).
IRL_QP: tuple[str, ...] = ("max_margin", "projection")
#: Which iterate IRL returns (``irl.select``).
IRL_SELECT: tuple[str, ...] = ("last", "closest", "mixture")
#: Whether the observer's adversary is held fixed or re-derived (``irl.adversary_mode``).
IRL_ADVERSARY_MODES: tuple[str, ...] = ("fixed", "adaptive")
#: Which state the reward is computed on (``env.reward_on``).
REWARD_ON: tuple[str, ...] = ("believed", "true_state")

#: Number of features of the paper's grid feature map (goal reached, horizontal and vertical
#: direction to the goal, danger zone, boundary proximity).
PAPER_GRID_NUM_FEATURES = 5
#: The paper's true reward weights w* (Table 4), in ``paper_grid`` feature order.
PAPER_TRUE_WEIGHTS: tuple[float, ...] = (0.68, 0.34, 0.34, -0.51, -0.17)
#: Smallest side of an objectworld (``neural_samm.samdp.ObjectWorld``).
OBJECTWORLD_MIN_SIDE = 5
#: Tolerance on ``sum(p for r, c, p in env.initial) == 1``.
INITIAL_SUM_TOL = 1e-6

#: Feature kind -> number of features on an environment (``None`` when the kind's size
#: depends on an environment that is not known, i.e. given as ``None``). A kind missing here
#: has no length check on ``true_weights``.
FEATURE_DIMS: Mapping[str, Callable[[EnvConfig | None], int | None]] = MappingProxyType(
    {
        "paper_grid": lambda env: PAPER_GRID_NUM_FEATURES,
        "one_hot": lambda env: None if env is None else env.rows * env.cols,
        "rbf": lambda env: 9,  # the default 3 x 3 lattice of centres
    }
)


def feature_dim(kind: str, env: EnvConfig | None) -> int | None:
    """Number of reward features of feature map ``kind`` on ``env``; ``None`` if not known."""
    fn = FEATURE_DIMS.get(kind)
    return None if fn is None else fn(env)


# --------------------------------------------------------------------------- errors


class ConfigError(ValueError):
    """An invalid experiment config.

    ``errors`` holds one line per problem, each starting with the full key path
    (``"irl.inner: 'robustt' is not one of best_response, robust"``); ``source`` names where
    the config came from (a file name, ``"<dict>"`` or the class constructed in Python).
    """

    def __init__(self, errors: str | Sequence[str], source: str | None = None) -> None:
        errs = (errors,) if isinstance(errors, str) else tuple(errors)
        super().__init__(errs, source)
        self.errors: tuple[str, ...] = errs
        self.source = source

    def __str__(self) -> str:
        prefix = f"{self.source}: " if self.source else ""
        if len(self.errors) == 1:
            return prefix + self.errors[0]
        lines = "".join(f"\n  - {e}" for e in self.errors)
        return f"{prefix}{len(self.errors)} config errors:{lines}"


# --------------------------------------------------------------------------- field checks
# Each check appends its problems to ``issues`` and returns the normalised value, or ``None``
# when the value is unusable (so dependent checks can be skipped).


def _describe(value: Any) -> str:
    if value is None:
        return "null"
    return f"{type(value).__name__} {value!r}"


def _num(x: float) -> str:
    return f"{x:g}"


def _suggest(value: Any, choices: Sequence[str]) -> str:
    if not isinstance(value, str):
        return ""
    close = difflib.get_close_matches(value, list(choices), n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


def _check_int(issues: list[str], path: str, value: Any, minimum: int | None = None) -> int | None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        hint = " (booleans are not integers)" if isinstance(value, bool) else ""
        issues.append(f"{path}: expected an integer, got {_describe(value)}{hint}")
        return None
    value = int(value)
    if minimum is not None and value < minimum:
        issues.append(f"{path}: {value} is out of range; must be an integer >= {minimum}")
        return None
    return value


def _check_float(
    issues: list[str],
    path: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> float | None:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        hint = " (booleans are not numbers)" if isinstance(value, bool) else ""
        issues.append(f"{path}: expected a number, got {_describe(value)}{hint}")
        return None
    value = float(value)
    ok = math.isfinite(value)
    if low is not None:
        ok = ok and (value > low if low_open else value >= low)
    if high is not None:
        ok = ok and (value < high if high_open else value <= high)
    if not ok:
        if low is not None and high is not None:
            left, right = "([" [not low_open], ")]" [not high_open]
            rng = f"in {left}{_num(low)}, {_num(high)}{right}"
        elif low is not None:
            rng = f"{'>' if low_open else '>='} {_num(low)}"
        elif high is not None:
            rng = f"{'<' if high_open else '<='} {_num(high)}"
        else:
            rng = "a finite number"
        issues.append(f"{path}: {value!r} is out of range; must be {rng}")
        return None
    return value


def _check_bool(issues: list[str], path: str, value: Any) -> bool | None:
    if not isinstance(value, bool):
        issues.append(f"{path}: expected a boolean (true or false), got {_describe(value)}")
        return None
    return value


def _check_choice(
    issues: list[str], path: str, value: Any, choices: Sequence[str]
) -> str | None:
    # YAML 1.1 reads an unquoted `true` as a boolean; map it back where "true" is a choice.
    if isinstance(value, bool) and str(value).lower() in choices:
        return str(value).lower()
    if isinstance(value, str) and value in choices:
        return value
    issues.append(f"{path}: {value!r} is not one of {', '.join(choices)}{_suggest(value, choices)}")
    return None


def _check_choice_list(
    issues: list[str], path: str, value: Any, allowed: Sequence[str]
) -> tuple[str, ...] | None:
    """A non-empty list of distinct choices from ``allowed``."""
    items = _as_list(value)
    if not items:
        issues.append(f"{path}: must be a non-empty list of {', '.join(allowed)}")
        return None
    checked = [_check_choice(issues, f"{path}[{i}]", v, allowed) for i, v in enumerate(items)]
    if len(set(checked)) != len(checked):
        issues.append(f"{path}: lists an entry twice: {checked}")
    return tuple(checked)


def _check_str(issues: list[str], path: str, value: Any) -> str | None:
    if not isinstance(value, str) or not value.strip():
        issues.append(f"{path}: expected a non-empty string, got {_describe(value)}")
        return None
    return value


def _as_list(value: Any) -> list[Any] | None:
    """``value`` as a list if it is a list, tuple or array-like; else ``None``."""
    if isinstance(value, (str, bytes, Mapping)):
        return None
    if not isinstance(value, (list, tuple)) and hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return list(value)
    return None


def _check_cell(
    issues: list[str], path: str, value: Any, grid: tuple[int, int] | None
) -> tuple[int, int] | None:
    items = _as_list(value)
    if items is None or len(items) != 2:
        issues.append(f"{path}: expected a cell [row, col], got {_describe(value)}")
        return None
    r = _check_int(issues, f"{path}[0]", items[0])
    c = _check_int(issues, f"{path}[1]", items[1])
    if r is None or c is None:
        return None
    if grid is not None:
        rows, cols = grid
        if not (0 <= r < rows and 0 <= c < cols):
            issues.append(
                f"{path}: [{r}, {c}] is outside the {rows}x{cols} grid; "
                f"row must be in 0..{rows - 1} and col in 0..{cols - 1}"
            )
            return None
    return (r, c)


def _set(obj: Any, **values: Any) -> None:
    for key, value in values.items():
        object.__setattr__(obj, key, value)


class _Validated:
    """Mixin: validate (and normalise) a frozen dataclass when it is constructed."""

    def __post_init__(self) -> None:
        issues = self._validate()
        if issues:
            raise ConfigError(issues, source=type(self).__name__)

    def _validate(self) -> list[str]:  # pragma: no cover - overridden
        raise NotImplementedError


# --------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class EnvConfig(_Validated):
    """``env``: the grid world (the SA-MDP's dynamics, start distribution and perturbations).

    Cells are ``(row, col)`` with ``(0, 0)`` the top-left corner. ``initial`` lists
    ``(row, col, probability)`` start states. ``perturb_radius`` bounds the adversary's shift
    of an observed state; ``perturb_goal`` lets it perturb observations of the goal;
    ``terminal_goal`` ends episodes at the goal; ``reward_on`` says whether rewards are
    computed on the believed (perturbed) state or the true one.
    """

    kind: str = "grid"
    rows: int = 5
    cols: int = 5
    goal: tuple[int, int] = (4, 4)
    danger: tuple[tuple[int, int], ...] = ((1, 1), (1, 3), (3, 2))
    initial: tuple[tuple[int, int, float], ...] = (
        (0, 0, 0.4),
        (0, 4, 0.2),
        (4, 0, 0.2),
        (2, 0, 0.2),
    )
    slip: float = 0.0
    gamma: float = 0.9
    perturb_radius: int = 1
    perturb_goal: bool = False
    terminal_goal: bool = False
    reward_on: str = "believed"
    objects: tuple[tuple[int, int, int], ...] = ()
    n_colours: int = 2

    def _validate(self) -> list[str]:
        issues: list[str] = []
        kind = _check_choice(issues, "env.kind", self.kind, ENV_KINDS)
        rows = _check_int(issues, "env.rows", self.rows, minimum=2)
        cols = _check_int(issues, "env.cols", self.cols, minimum=2)
        grid = (rows, cols) if rows is not None and cols is not None else None
        goal = _check_cell(issues, "env.goal", self.goal, grid)

        danger: list[tuple[int, int]] = []
        items = _as_list(self.danger)
        if items is None:
            issues.append(
                f"env.danger: expected a list of cells [[row, col], ...], got "
                f"{_describe(self.danger)}"
            )
        else:
            seen: dict[tuple[int, int], int] = {}
            for i, item in enumerate(items):
                path = f"env.danger[{i}]"
                cell = _check_cell(issues, path, item, grid)
                if cell is None:
                    continue
                if goal is not None and cell == goal:
                    issues.append(
                        f"{path}: {list(cell)} is the goal cell; danger cells must differ "
                        f"from env.goal"
                    )
                elif cell in seen:
                    issues.append(
                        f"{path}: {list(cell)} duplicates env.danger[{seen[cell]}]; "
                        f"danger cells must be distinct"
                    )
                else:
                    seen[cell] = i
                danger.append(cell)

        initial = self._validate_initial(issues, grid, goal)
        slip = _check_float(issues, "env.slip", self.slip, low=0.0, high=1.0, high_open=True)
        gamma = _check_float(issues, "env.gamma", self.gamma, low=0.0, high=1.0, high_open=True)
        radius = _check_int(issues, "env.perturb_radius", self.perturb_radius, minimum=0)
        perturb_goal = _check_bool(issues, "env.perturb_goal", self.perturb_goal)
        terminal_goal = _check_bool(issues, "env.terminal_goal", self.terminal_goal)
        reward_on = self.reward_on
        if reward_on is True or reward_on == "true":  # the old spelling (a YAML boolean)
            import warnings
            warnings.warn("env.reward_on: 'true' is renamed 'true_state'", DeprecationWarning,
                          stacklevel=2)
            reward_on = "true_state"
        reward_on = _check_choice(issues, "env.reward_on", reward_on, REWARD_ON)
        objects, n_colours = self._validate_objects(issues, kind, grid)
        if kind == "cartpole":
            defaults = EnvConfig.__dataclass_fields__
            changed = [k for k in ("rows", "cols", "goal", "danger", "initial", "slip",
                                   "perturb_radius", "perturb_goal", "terminal_goal")
                       if _plain(getattr(self, k)) != _plain(defaults[k].default)]
            if changed:
                issues.append(f"env.{changed[0]}: grid keys are not used with env.kind "
                              f"cartpole (given: {', '.join(changed)})")
        if not issues:
            _set(
                self,
                objects=objects,
                n_colours=n_colours,
                kind=kind,
                rows=rows,
                cols=cols,
                goal=goal,
                danger=tuple(danger),
                initial=initial,
                slip=slip,
                gamma=gamma,
                perturb_radius=radius,
                perturb_goal=perturb_goal,
                terminal_goal=terminal_goal,
                reward_on=reward_on,
            )
        return issues

    def _validate_objects(self, issues: list[str], kind: str | None,
                          grid: tuple[int, int] | None) -> tuple[tuple, int | None]:
        n_colours = _check_int(issues, "env.n_colours", self.n_colours, minimum=2)
        items = _as_list(self.objects)
        if items is None:
            issues.append(f"env.objects: expected a list of [row, col, colour], got "
                          f"{_describe(self.objects)}")
            return (), n_colours
        if kind != "objectworld":
            if items or n_colours != 2:
                key = "env.objects" if items else "env.n_colours"
                issues.append(f"{key}: only used with env.kind objectworld; env.kind is "
                              f"{kind!r}")
            return (), n_colours
        if grid is not None and min(grid) < OBJECTWORLD_MIN_SIDE:
            issues.append(f"env.rows/env.cols: an objectworld needs both >= "
                          f"{OBJECTWORLD_MIN_SIDE}, got {grid[0]}x{grid[1]}")
        if not items:
            issues.append("env.objects: an objectworld needs at least one [row, col, colour]")
        out, seen = [], {}
        for i, item in enumerate(items):
            path = f"env.objects[{i}]"
            entry = _as_list(item)
            if entry is None or len(entry) != 3:
                issues.append(f"{path}: expected [row, col, colour], got {_describe(item)}")
                continue
            cell = _check_cell(issues, path, entry[:2], grid)
            colour = _check_int(issues, f"{path}[2]", entry[2], minimum=0)
            if colour is not None and n_colours is not None and colour >= n_colours:
                issues.append(f"{path}[2]: colour {colour} must be < env.n_colours "
                              f"({n_colours})")
            if cell is None or colour is None:
                continue
            if cell in seen:
                issues.append(f"{path}: {list(cell)} duplicates env.objects[{seen[cell]}]; "
                              "one object per cell")
            seen[cell] = i
            out.append((cell[0], cell[1], colour))
        return tuple(out), n_colours

    def _validate_initial(
        self,
        issues: list[str],
        grid: tuple[int, int] | None,
        goal: tuple[int, int] | None,
    ) -> tuple[tuple[int, int, float], ...] | None:
        items = _as_list(self.initial)
        if items is None:
            issues.append(
                "env.initial: expected a list of [row, col, probability], got "
                f"{_describe(self.initial)}"
            )
            return None
        if not items:
            issues.append("env.initial: must list at least one [row, col, probability]")
            return None
        out: list[tuple[int, int, float]] = []
        seen: dict[tuple[int, int], int] = {}
        complete = True
        for i, item in enumerate(items):
            path = f"env.initial[{i}]"
            entry = _as_list(item)
            if entry is None or len(entry) != 3:
                issues.append(f"{path}: expected [row, col, probability], got {_describe(item)}")
                complete = False
                continue
            cell = _check_cell(issues, path, entry[:2], grid)
            p = _check_float(issues, f"{path}[2]", entry[2], low=0.0, low_open=True)
            if cell is None or p is None:
                complete = False
                continue
            if goal is not None and cell == goal:
                issues.append(
                    f"{path}: {list(cell)} is the goal cell; initial states must differ "
                    f"from env.goal"
                )
            elif cell in seen:
                issues.append(
                    f"{path}: {list(cell)} duplicates env.initial[{seen[cell]}]; "
                    f"initial states must be distinct"
                )
            else:
                seen[cell] = i
            out.append((cell[0], cell[1], p))
        if complete:
            total = math.fsum(p for _, _, p in out)
            if abs(total - 1.0) > INITIAL_SUM_TOL:
                issues.append(
                    f"env.initial: probabilities sum to {total:.10g}; they must sum to 1 "
                    f"(within {INITIAL_SUM_TOL:g})"
                )
        return tuple(out)


@dataclass(frozen=True)
class FeaturesConfig(_Validated):
    """``features``: the learner's reward feature map phi(s) (``paper_grid``: the paper's 5).

    ``kind`` is a handcrafted map (``paper_grid``, ``one_hot``, ``rbf``, optionally with a
    subset: ``paper_grid[-danger]`` drops a feature, ``paper_grid[goal,danger]`` keeps those)
    or ``learned``: an encoder over observations (``encoder``, ``obs``, ``dim``, ``hidden``,
    ``spectral_norm``), frozen at its seeded random initialisation (``pretrain: none``) or
    pretrained self-supervised on ``pretrain_episodes`` uniform-random exploration episodes
    of 30 steps (``autoencoder`` | ``dynamics`` | ``neighbourhood`` | ``presence``, the last
    two reading image windows of ``pretrain_radius`` cells; ``pretrain_steps`` Adam steps),
    and
    optionally trained jointly inside SAMM-IRL (``joint``: ``joint_steps`` Adam steps of
    learning rate ``joint_lr`` after each QP step; ``docs/neural.md``). The encoder's seed is
    the run's seed. The learned-only keys must stay at their defaults for handcrafted kinds.

    ``true_kind`` names the handcrafted features the expert's true reward
    ``phi_true . true_weights`` is built on; ``auto`` means ``kind`` itself for a plain
    handcrafted kind and ``paper_grid`` otherwise (subsets and learned maps are what the
    learner sees, not how the truth is defined). On an ``objectworld`` env the truth is the
    object rule and ``true_kind`` must be ``auto``.
    """

    kind: str = "paper_grid"
    true_kind: str = "auto"
    encoder: str = "mlp"
    obs: str = "auto"
    dim: int = 8
    hidden: tuple[int, ...] = (64, 64)
    spectral_norm: bool = False
    pretrain: str = "none"
    pretrain_steps: int = 300
    pretrain_episodes: int = 200
    pretrain_radius: int = 3
    joint: bool = False
    joint_steps: int = 20
    joint_lr: float = 0.01

    def _validate(self) -> list[str]:
        issues: list[str] = []
        values: dict[str, Any] = {}
        kind = _check_str(issues, "features.kind", self.kind)
        if kind is not None:
            base, _, rest = kind.partition("[")
            base = base.strip()
            if base not in FEATURE_KINDS:
                _check_choice(issues, "features.kind", base, FEATURE_KINDS)
            elif rest and (base == "learned" or not rest.rstrip().endswith("]")):
                issues.append(f"features.kind: {kind!r}: a subset [names] or [-names] "
                              "applies to handcrafted kinds only and must end with ']'")
            values["kind"] = kind.strip()
        values["true_kind"] = _check_choice(issues, "features.true_kind", self.true_kind,
                                            TRUE_FEATURE_KINDS)
        values["encoder"] = _check_choice(issues, "features.encoder", self.encoder,
                                          tuple(LEARNED_ENCODER_OBS))
        obs = _check_choice(issues, "features.obs", self.obs,
                            ("auto", *OBSERVATION_KINDS))
        encoder = values["encoder"]
        if obs is not None and encoder is not None and obs != "auto" \
                and obs not in LEARNED_ENCODER_OBS[encoder]:
            issues.append(f"features.obs: encoder {encoder!r} reads "
                          f"{' or '.join(LEARNED_ENCODER_OBS[encoder])}; got {obs!r}")
        values["obs"] = obs
        values["dim"] = _check_int(issues, "features.dim", self.dim, minimum=1)
        hidden = _as_list(self.hidden)
        if not hidden:
            issues.append(f"features.hidden: expected a non-empty list of layer widths, got "
                          f"{_describe(self.hidden)}")
        else:
            values["hidden"] = tuple(_check_int(issues, f"features.hidden[{i}]", h, minimum=1)
                                     for i, h in enumerate(hidden))
        values["spectral_norm"] = _check_bool(issues, "features.spectral_norm",
                                              self.spectral_norm)
        values["pretrain"] = _check_choice(issues, "features.pretrain", self.pretrain,
                                           PRETRAIN_OBJECTIVES)
        values["pretrain_radius"] = _check_int(issues, "features.pretrain_radius",
                                               self.pretrain_radius, minimum=0)
        for key in ("pretrain_steps", "pretrain_episodes", "joint_steps"):
            values[key] = _check_int(issues, f"features.{key}", getattr(self, key), minimum=1)
        values["joint"] = _check_bool(issues, "features.joint", self.joint)
        values["joint_lr"] = _check_float(issues, "features.joint_lr", self.joint_lr, low=0.0,
                                          low_open=True)
        if not issues and values["encoder"] == "local" and values["spectral_norm"]:
            issues.append("features.spectral_norm: encoder 'local' has no spectral-norm option")
        if not issues and values["kind"] != "learned":
            defaults = FeaturesConfig.__dataclass_fields__
            for key in _LEARNED_KEYS:
                if values[key] != defaults[key].default:
                    issues.append(f"features.{key}: only used with kind learned; features.kind "
                                  f"is {values['kind']!r}")
        if not issues:
            _set(self, **values)
        return issues

    @property
    def learned(self) -> bool:
        return self.kind == "learned"

    @property
    def observation(self) -> str:
        """The observation mode the encoder reads (``obs`` with ``auto`` resolved)."""
        return LEARNED_ENCODER_OBS[self.encoder][0] if self.obs == "auto" else self.obs

    def base_kind(self) -> str:
        """``kind`` without its subset brackets."""
        return self.kind.partition("[")[0].strip()

    def resolved_true_kind(self, env: EnvConfig | None = None) -> str:
        """The handcrafted kind of the true reward (``true_kind`` with ``auto`` resolved;
        ``objectworld`` on an objectworld env)."""
        if env is not None and env.kind == "objectworld":
            return "objectworld"
        if self.true_kind != "auto":
            return self.true_kind
        return self.kind if self.kind in TRUE_FEATURE_KINDS else "paper_grid"


_LEARNED_KEYS = ("encoder", "obs", "dim", "hidden", "spectral_norm", "pretrain",
                 "pretrain_steps", "pretrain_episodes", "pretrain_radius", "joint",
                 "joint_steps", "joint_lr")


@dataclass(frozen=True)
class AdversaryConfig(_Validated):
    """``adversary``: the state-perturbation adversary nu (Appendix B.2 of the paper)."""

    kind: str = "uniform"

    def _validate(self) -> list[str]:
        issues: list[str] = []
        kind = _check_choice(issues, "adversary.kind", self.kind, ADVERSARY_KINDS)
        if not issues:
            _set(self, kind=kind)
        return issues


@dataclass(frozen=True)
class ExpertConfig(_Validated):
    """``expert``: how the expert's policy is computed (exact, Sarsa or modified Sarsa)."""

    solver: str = "exact"

    def _validate(self) -> list[str]:
        issues: list[str] = []
        solver = _check_choice(issues, "expert.solver", self.solver, EXPERT_SOLVERS)
        if not issues:
            _set(self, solver=solver)
        return issues


@dataclass(frozen=True)
class DemosConfig(_Validated):
    """``demos``: how the expert's feature expectations are obtained.

    ``source``: a model directory written by ``neural-samm train-expert`` (its
    ``demos.pt`` and ``adversary_kernel.pt``, e.g. ``models/grid_critic_dqn``): the IRL job
    starts from those recorded demonstrations and that adversary instead of training an
    expert.

    Either exactly (``exact=True``, the default) or from ``episodes`` sampled trajectories of
    at most ``max_steps`` steps each (``exact=False``, both counts required). ``exact=None``
    (the constructor's default) is inferred: ``False`` when ``episodes`` or ``max_steps`` is
    given, else ``True``; after construction ``exact`` is always a bool.
    """

    exact: bool | None = None
    episodes: int | None = None
    max_steps: int | None = None
    source: str | None = None

    def _validate(self) -> list[str]:
        issues: list[str] = []
        if self.source is not None:
            source = _check_str(issues, "demos.source", self.source)
            if self.exact is True or self.episodes is not None or self.max_steps is not None:
                issues.append("demos.source: recorded demonstrations replace exact and sampled "
                              "ones; leave out demos.exact, demos.episodes and demos.max_steps")
            if not issues:
                _set(self, exact=False, source=source)
            return issues
        sampled = self.episodes is not None or self.max_steps is not None
        exact = self.exact
        if exact is None:
            exact = not sampled
        elif not isinstance(exact, bool):
            _check_bool(issues, "demos.exact", exact)
            exact = None
        counts: dict[str, int | None] = {}
        for key in ("episodes", "max_steps"):
            value = getattr(self, key)
            path = f"demos.{key}"
            if exact is True and value is not None:
                issues.append(
                    f"{path}: not allowed when demos.exact is true; use either {{exact: true}} "
                    f"or {{episodes: N, max_steps: M}} (optionally with exact: false)"
                )
            elif exact is False and value is None:
                issues.append(
                    f"{path}: required when demos.exact is false; must be an integer >= 1"
                )
            elif value is not None:
                counts[key] = _check_int(issues, path, value, minimum=1)
        if not issues:
            _set(self, exact=exact, **counts)
        return issues


@dataclass(frozen=True)
class IRLConfig(_Validated):
    """``irl``: the IRL loop (Algorithm 1 / Algorithm 3 of the paper).

    ``iterations`` caps the number of iterations and ``tol`` is the margin/distance at which
    it stops; ``inner`` picks the per-iteration policy optimisation, ``qp`` the weight update
    (max-margin QP or the projection method) and ``select`` the returned iterate.
    """

    method: str = "samm"
    iterations: int = 30
    inner: str = "best_response"
    qp: str = "projection"
    select: str = "closest"
    tol: float = 1e-6
    adversary_mode: str = "fixed"
    inner_steps: int = 100
    inner_restarts: int = 2
    solver: str = "exact"

    def _validate(self) -> list[str]:
        issues: list[str] = []
        values = {
            "solver": _check_choice(issues, "irl.solver", self.solver, EXPERT_SOLVERS),
            "inner_steps": _check_int(issues, "irl.inner_steps", self.inner_steps, minimum=1),
            "inner_restarts": _check_int(issues, "irl.inner_restarts", self.inner_restarts,
                                         minimum=1),
            "adversary_mode": _check_choice(issues, "irl.adversary_mode", self.adversary_mode,
                                            IRL_ADVERSARY_MODES),
            "method": _check_choice(issues, "irl.method", self.method, IRL_METHODS),
            "iterations": _check_int(issues, "irl.iterations", self.iterations, minimum=1),
            "inner": _check_choice(issues, "irl.inner", self.inner, IRL_INNER),
            "qp": _check_choice(issues, "irl.qp", self.qp, IRL_QP),
            "select": _check_choice(issues, "irl.select", self.select, IRL_SELECT),
            "tol": _check_float(issues, "irl.tol", self.tol, low=0.0, low_open=True),
        }
        if not issues:
            _set(self, **values)
        return issues


@dataclass(frozen=True)
class ReproduceConfig(_Validated):
    """``reproduce``: the grid of the paper reproduction (Table 1b and friends).

    Every ``adversaries`` x ``methods`` x ``seeds`` cell is run twice: with the ``demos``
    setting of the config (the default: exact expectations) and with sampled
    demonstrations of ``sampled_episodes`` trajectories of ``sampled_max_steps`` steps
    (the paper's Table 3 sizes).
    """

    adversaries: tuple[str, ...] = ("uniform", "rs", "critic", "optimal")
    methods: tuple[str, ...] = ("samm", "max_margin")
    seeds: int = 3
    sampled_episodes: int = 500
    sampled_max_steps: int = 100
    table2_adversary: str = "uniform"

    def _validate(self) -> list[str]:
        issues: list[str] = []
        values: dict[str, Any] = {}
        for key, allowed in (("adversaries", ADVERSARY_KINDS), ("methods", IRL_METHODS)):
            values[key] = _check_choice_list(issues, f"reproduce.{key}", getattr(self, key),
                                             allowed)
        values["seeds"] = _check_int(issues, "reproduce.seeds", self.seeds, minimum=1)
        values["sampled_episodes"] = _check_int(issues, "reproduce.sampled_episodes",
                                                self.sampled_episodes, minimum=1)
        values["sampled_max_steps"] = _check_int(issues, "reproduce.sampled_max_steps",
                                                 self.sampled_max_steps, minimum=1)
        values["table2_adversary"] = _check_choice(
            issues, "reproduce.table2_adversary", self.table2_adversary, ADVERSARY_KINDS)
        if not issues:
            _set(self, **values)
        return issues


@dataclass(frozen=True)
class DQNSectionConfig(_Validated):
    """``dqn``: a deep expert trained against the adversary (``neural-samm train-expert``).

    ``preset`` picks :class:`neural_samm.rl.DQNConfig`'s ``grid`` or ``cartpole``
    hyper-parameters (``auto``: by ``env.kind``); ``frames`` and ``checkpoint_every``
    override the preset's (``null``: keep). On grids the expert sees ``obs``
    (``coords`` | ``image``) in ``num_envs`` batched sub-environments, episodes of at most
    ``max_steps`` steps, and collects the true reward ``phi_true(s) . true_weights``. The
    adversary is ``adversary.kind``: on grids uniform / rs / critic over B(s) (critic reads
    the learner's live Q-network); on CartPole ``uniform`` is uniform noise and ``critic``
    PGD on the live Q-network (``pgd_steps`` steps), both in the L-inf ball of radius
    ``eps`` in raw observation units. The trained expert acts epsilon-greedily with
    ``demo_epsilon`` (a deterministic policy can be trapped in cycles by a deterministic
    adversary; SA-MDPs may have no optimal deterministic policy): it is evaluated on
    ``eval_episodes`` episodes under every attack of its env and records ``demo_episodes``
    demonstrations of at most ``demo_max_steps`` steps through its adversary.
    """

    preset: str = "auto"
    frames: int | None = None
    checkpoint_every: int | None = None
    num_envs: int = 16
    obs: str = "coords"
    max_steps: int = 100
    eps: float = 0.1
    pgd_steps: int = 10
    eval_episodes: int = 200
    demo_episodes: int = 256
    demo_max_steps: int = 100
    demo_epsilon: float = 0.05

    def _validate(self) -> list[str]:
        issues: list[str] = []
        values: dict[str, Any] = {
            "preset": _check_choice(issues, "dqn.preset", self.preset, DQN_PRESETS),
            "obs": _check_choice(issues, "dqn.obs", self.obs, DQN_GRID_OBS),
            "eps": _check_float(issues, "dqn.eps", self.eps, low=0.0),
            "demo_epsilon": _check_float(issues, "dqn.demo_epsilon", self.demo_epsilon,
                                         low=0.0, high=1.0),
        }
        for key in ("frames", "checkpoint_every"):
            value = getattr(self, key)
            values[key] = None if value is None else _check_int(issues, f"dqn.{key}", value,
                                                                  minimum=1)
        for key in ("num_envs", "max_steps", "pgd_steps", "eval_episodes", "demo_episodes",
                    "demo_max_steps"):
            values[key] = _check_int(issues, f"dqn.{key}", getattr(self, key), minimum=1)
        if not issues:
            _set(self, **values)
        return issues

    def resolved_preset(self, env: EnvConfig) -> str:
        """``preset`` with ``auto`` resolved by the env kind."""
        if self.preset != "auto":
            return self.preset
        return "cartpole" if env.kind == "cartpole" else "grid"


@dataclass(frozen=True)
class FeatureSet:
    """One named learner feature map of an ablation (``ablate.feature_sets`` entry)."""

    name: str
    features: FeaturesConfig

    def _plain(self) -> dict[str, Any]:
        defaults = FeaturesConfig()
        out: dict[str, Any] = {"name": self.name}
        for f in dataclasses.fields(FeaturesConfig):
            value = getattr(self.features, f.name)
            if f.name == "kind" or value != getattr(defaults, f.name):
                out[f.name] = _plain(value)
        return out


def _feature_set(issues: list[str], i: int, item: Any) -> FeatureSet | None:
    path = f"ablate.feature_sets[{i}]"
    if isinstance(item, FeatureSet):
        return item
    if isinstance(item, str):
        item = {"kind": item}
    if not isinstance(item, Mapping):
        issues.append(f"{path}: expected a feature kind such as 'paper_grid[-danger]' or a "
                      f"mapping of features keys (plus an optional name), got {_describe(item)}")
        return None
    raw = dict(item)
    name = raw.pop("name", None)
    allowed = tuple(f.name for f in dataclasses.fields(FeaturesConfig))
    issues += [e.replace("ablate.feature_sets.", f"{path}.", 1)
               for e in _unknown_keys("ablate.feature_sets", raw, ("name", *allowed))]
    try:
        features = FeaturesConfig(**{k: v for k, v in raw.items() if k in allowed})
    except ConfigError as exc:
        issues += [e.replace("features.", f"{path}.", 1) for e in exc.errors]
        return None
    if name is None:
        name = features.kind if features.kind != "learned" else _learned_name(features)
    name = _check_str(issues, f"{path}.name", name)
    return None if name is None else FeatureSet(name, features)


def _learned_name(f: FeaturesConfig) -> str:
    parts = [f"learned_{f.encoder}_{f.observation}"]
    if f.dim != 8:
        parts.append(f"d{f.dim}")
    if f.pretrain != "none":
        parts.append(f.pretrain)
    if f.spectral_norm:
        parts.append("sn")
    if f.joint:
        parts.append("joint")
    return "_".join(parts)


#: The default ablation: each paper feature left out, all five, one-hot, and an MLP on
#: coords with and without autoencoder pretraining, with and without spectral norm.
DEFAULT_FEATURE_SETS: tuple[str | dict[str, Any], ...] = (
    "paper_grid",
    *(f"paper_grid[-{n}]" for n in ("goal", "horizontal", "vertical", "danger", "boundary")),
    "one_hot",
    {"kind": "learned"},
    {"kind": "learned", "pretrain": "autoencoder"},
    {"kind": "learned", "spectral_norm": True},
    {"kind": "learned", "pretrain": "autoencoder", "spectral_norm": True},
)


def _default_feature_sets() -> tuple[FeatureSet, ...]:
    issues: list[str] = []
    out = tuple(_feature_set(issues, i, x) for i, x in enumerate(DEFAULT_FEATURE_SETS))
    assert not issues, issues
    return out


@dataclass(frozen=True)
class AblateConfig(_Validated):
    """``ablate``: the feature-ablation grid (``neural-samm ablate``).

    Every ``feature_sets`` x ``adversaries`` x ``seeds`` x ``methods`` cell runs the
    config's pipeline with the learner's ``features`` section replaced by the feature set
    (the true reward stays on the config's own ``features.true_kind``). A feature set is a
    kind string (``"paper_grid[-danger]"``, ``"one_hot"``) or a mapping of ``features``
    keys with an optional ``name`` (default: the kind, or ``learned_<encoder>_<obs>`` plus
    ``_<pretrain>``, ``_sn``, ``_joint``).
    """

    feature_sets: tuple[FeatureSet, ...] = field(default_factory=_default_feature_sets)
    adversaries: tuple[str, ...] = ("uniform", "rs", "critic")
    methods: tuple[str, ...] = ("samm", "max_margin")
    seeds: int = 3

    def _validate(self) -> list[str]:
        issues: list[str] = []
        values: dict[str, Any] = {}
        items = _as_list(self.feature_sets)
        if not items:
            issues.append("ablate.feature_sets: must be a non-empty list of feature sets")
        else:
            sets = [_feature_set(issues, i, x) for i, x in enumerate(items)]
            names = [fs.name for fs in sets if fs is not None]
            dup = sorted({n for n in names if names.count(n) > 1})
            if dup:
                issues.append(f"ablate.feature_sets: names must be unique; repeated: "
                              f"{', '.join(dup)} (give each entry a name)")
            values["feature_sets"] = tuple(sets)
        for key, allowed in (("adversaries", ADVERSARY_KINDS), ("methods", IRL_METHODS)):
            values[key] = _check_choice_list(issues, f"ablate.{key}", getattr(self, key),
                                             allowed)
        values["seeds"] = _check_int(issues, "ablate.seeds", self.seeds, minimum=1)
        if not issues:
            _set(self, **values)
        return issues


def _validate_top(
    name: Any,
    seed: Any,
    true_weights: Any,
    env: EnvConfig | None,
    features: FeaturesConfig | None,
) -> tuple[list[str], dict[str, Any]]:
    """Check the top-level scalars; ``env``/``features`` are ``None`` when invalid."""
    issues: list[str] = []
    values: dict[str, Any] = {
        "name": _check_str(issues, "name", name),
        "seed": _check_int(issues, "seed", seed, minimum=0),
    }
    items = _as_list(true_weights)
    if items is None:
        issues.append(f"true_weights: expected a list of numbers, got {_describe(true_weights)}")
        return issues, values
    if not items:
        issues.append("true_weights: must not be empty")
    weights = [_check_float(issues, f"true_weights[{i}]", w) for i, w in enumerate(items)]
    true_kind = None if features is None else features.resolved_true_kind(env)
    if true_kind == "objectworld":
        if tuple(weights) != PAPER_TRUE_WEIGHTS:
            issues.append("true_weights: not used on an objectworld (its true reward is the "
                          "object rule of neural_samm.samdp.ObjectWorld); leave it out")
        if features is not None and features.true_kind != "auto":
            issues.append(f"features.true_kind: must be auto on an objectworld, got "
                          f"{features.true_kind!r}")
        true_kind = None
    dim = None if true_kind is None else feature_dim(true_kind, env)
    if dim is not None and len(items) != dim:
        how = ""
        if true_kind == "one_hot" and env is not None:
            how = f" (rows*cols = {env.rows}*{env.cols})"
        which = (f"features.kind {true_kind!r} has" if features.kind == true_kind else
                 f"the true reward's features (features.true_kind) {true_kind!r} have")
        issues.append(
            f"true_weights: has {len(items)} weights but {which} {dim} features{how}; "
            f"must have length {dim}"
        )
    values["true_weights"] = tuple(weights)
    return issues, values


@dataclass(frozen=True)
class ExperimentConfig(_Validated):
    """A whole experiment: the top-level keys plus one object per section.

    ``true_weights`` are the expert's reward weights w*, one per feature of ``features.kind``
    (checked when the kind's size is known, see :data:`FEATURE_DIMS`).
    """

    name: str = "experiment"
    seed: int = 0
    env: EnvConfig = field(default_factory=EnvConfig)
    features: FeaturesConfig = field(default_factory=FeaturesConfig)
    true_weights: tuple[float, ...] = PAPER_TRUE_WEIGHTS
    adversary: AdversaryConfig = field(default_factory=AdversaryConfig)
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    demos: DemosConfig = field(default_factory=DemosConfig)
    irl: IRLConfig = field(default_factory=IRLConfig)
    reproduce: ReproduceConfig = field(default_factory=ReproduceConfig)
    ablate: AblateConfig = field(default_factory=AblateConfig)
    dqn: DQNSectionConfig = field(default_factory=DQNSectionConfig)

    def _validate(self) -> list[str]:
        issues: list[str] = []
        for key, cls in SECTIONS.items():
            value = getattr(self, key)
            if not isinstance(value, cls):
                got = _describe(value)
                issues.append(f"{key}: expected an instance of {cls.__name__}, got {got}")
        env = self.env if isinstance(self.env, EnvConfig) else None
        features = self.features if isinstance(self.features, FeaturesConfig) else None
        top_issues, values = _validate_top(
            self.name, self.seed, self.true_weights, env, features
        )
        issues += top_issues
        if features is not None and features.joint and isinstance(self.irl, IRLConfig) \
                and self.irl.adversary_mode != "fixed":
            issues.append("features.joint: joint encoder training runs with "
                          "irl.adversary_mode fixed only; got "
                          f"{self.irl.adversary_mode!r}")
        if not issues:
            _set(self, **values)
        return issues


#: Section name -> its dataclass, in file order.
SECTIONS: Mapping[str, type] = MappingProxyType(
    {
        "env": EnvConfig,
        "features": FeaturesConfig,
        "adversary": AdversaryConfig,
        "expert": ExpertConfig,
        "demos": DemosConfig,
        "irl": IRLConfig,
        "reproduce": ReproduceConfig,
        "ablate": AblateConfig,
        "dqn": DQNSectionConfig,
    }
)

_TOP_KEYS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(ExperimentConfig))
_SCALAR_KEYS: tuple[str, ...] = tuple(k for k in _TOP_KEYS if k not in SECTIONS)


def _section_keys(section: str) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(SECTIONS[section]))


# --------------------------------------------------------------------------- YAML


class _ConfigLoader(yaml.SafeLoader):
    """SafeLoader that reads ``1e-6`` as a float and refuses repeated keys in a mapping."""

    def construct_mapping(self, node: yaml.Node, deep: bool = False) -> dict[Any, Any]:
        if isinstance(node, yaml.MappingNode):
            seen: set[tuple[str, str]] = set()
            for key_node, _ in node.value:
                if not isinstance(key_node, yaml.ScalarNode):
                    continue
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = (key_node.tag, key_node.value)
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        "while constructing a mapping",
                        node.start_mark,
                        f"found duplicate key {key_node.value!r}",
                        key_node.start_mark,
                    )
                seen.add(key)
        return super().construct_mapping(node, deep=deep)


_ConfigLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _yaml_load(stream: Any) -> Any:
    return yaml.load(stream, Loader=_ConfigLoader)  # a SafeLoader subclass


# --------------------------------------------------------------------------- overrides


def _apply_overrides(
    mapping: Mapping[Any, Any], overrides: Sequence[str]
) -> tuple[dict[Any, Any], list[str]]:
    """Return a copy of ``mapping`` with ``overrides`` applied, and the override problems."""
    raw: dict[Any, Any] = dict(mapping)
    issues: list[str] = []
    if isinstance(overrides, str):
        overrides = (overrides,)
    for ov in overrides:
        if not isinstance(ov, str):
            issues.append(f"override {ov!r}: expected a string 'key=value' or 'section.key=value'")
            continue
        key, sep, text = ov.partition("=")
        key = key.strip()
        if not sep:
            issues.append(
                f"override {ov!r}: no '=' found; expected 'key=value' or 'section.key=value'"
            )
            continue
        parts = key.split(".")
        if len(parts) == 1 and key in _TOP_KEYS:
            pass
        elif len(parts) == 2 and parts[0] in SECTIONS and parts[1] in _section_keys(parts[0]):
            pass
        else:
            if len(parts) == 2 and parts[0] in SECTIONS:
                allowed = f"allowed under {parts[0]}: {', '.join(_section_keys(parts[0]))}"
                hint = _suggest(parts[1], _section_keys(parts[0]))
            else:
                paths = [*_SCALAR_KEYS, *(f"{s}.<key>" for s in SECTIONS)]
                allowed = f"allowed: {', '.join(paths)}"
                hint = _suggest(parts[0], _TOP_KEYS)
            issues.append(f"override {ov!r}: unknown key path {key!r}; {allowed}{hint}")
            continue
        try:
            value = _yaml_load(text)
        except yaml.YAMLError as exc:
            detail = " ".join(str(exc).split())
            issues.append(f"override {ov!r}: value is not valid YAML ({detail})")
            continue
        if len(parts) == 1:
            raw[key] = value
            continue
        section = raw.get(parts[0])
        if section is None:
            section = {}
        elif isinstance(section, Mapping):
            section = dict(section)
        else:
            issues.append(
                f"override {ov!r}: {parts[0]} is {_describe(section)}, not a mapping"
            )
            continue
        section[parts[1]] = value
        raw[parts[0]] = section
    return raw, issues


def _unknown_keys(prefix: str, mapping: Mapping[Any, Any], allowed: Sequence[str]) -> list[str]:
    issues = []
    for key in mapping:
        if isinstance(key, str) and key in allowed:
            continue
        path = f"{prefix}.{key}" if prefix else str(key)
        issues.append(
            f"{path}: unknown key; allowed: {', '.join(allowed)}{_suggest(key, allowed)}"
        )
    return issues


# --------------------------------------------------------------------------- public API


def parse_config(
    mapping: Mapping[str, Any] | None,
    overrides: Sequence[str] = (),
    *,
    source: str = "<dict>",
    default_name: str = "experiment",
) -> ExperimentConfig:
    """Validate a raw mapping (as read from YAML) into an :class:`ExperimentConfig`.

    ``overrides`` (``"section.key=value"`` strings, values read as YAML) are applied to the
    mapping first, so they are validated like the rest. ``default_name`` is used when the
    mapping has no ``name``. Raises :class:`ConfigError` listing every problem found, each
    prefixed by ``source``. The mapping is not modified. A ``null`` section means defaults.
    """
    if mapping is None:
        mapping = {}
    if not isinstance(mapping, Mapping):
        raise ConfigError(
            [f"<top level>: expected a mapping of keys and sections, got {_describe(mapping)}"],
            source,
        )
    raw, issues = _apply_overrides(mapping, overrides)
    issues += _unknown_keys("", raw, _TOP_KEYS)

    sections: dict[str, Any] = {}
    for key, cls in SECTIONS.items():
        value = raw.get(key)
        if value is None:
            value = {}
        if not isinstance(value, Mapping):
            issues.append(f"{key}: expected a mapping, got {_describe(value)}")
            sections[key] = None
            continue
        allowed = _section_keys(key)
        issues += _unknown_keys(key, value, allowed)
        try:
            sections[key] = cls(**{k: v for k, v in value.items() if k in allowed})
        except ConfigError as exc:
            issues.extend(exc.errors)
            sections[key] = None

    top = {k: raw[k] for k in _SCALAR_KEYS if k in raw}
    top.setdefault("name", default_name)
    if not issues:
        try:
            return ExperimentConfig(**top, **sections)
        except ConfigError as exc:
            issues.extend(exc.errors)
    else:
        features = sections["features"]
        top_issues, _ = _validate_top(
            top["name"],
            top.get("seed", 0),
            top.get("true_weights", PAPER_TRUE_WEIGHTS),
            sections["env"],
            features,
        )
        issues += top_issues
    raise ConfigError(issues, source)


def load_config(path: str | os.PathLike[str], overrides: Sequence[str] = ()) -> ExperimentConfig:
    """Load and validate an experiment YAML file (see the module docstring for its keys).

    ``name`` defaults to the file's stem. ``overrides`` as in :func:`parse_config`. Raises
    :class:`ConfigError` (naming the file) for invalid YAML or config, ``OSError`` if the file
    cannot be read.
    """
    path = Path(path)
    try:
        with path.open(encoding="utf-8") as fh:
            data = _yaml_load(fh)  # a file object, so YAML errors name the file and line
    except yaml.YAMLError as exc:
        raise ConfigError([f"invalid YAML: {exc}"], str(path)) from exc
    return parse_config(data, overrides, source=str(path), default_name=path.stem)


def _plain(value: Any) -> Any:
    if isinstance(value, FeatureSet):
        return value._plain()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out = {}
        for f in dataclasses.fields(value):
            item = getattr(value, f.name)
            if item is not None:
                out[f.name] = _plain(item)
        return out
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


def config_to_dict(cfg: ExperimentConfig) -> dict[str, Any]:
    """``cfg`` as nested dicts/lists of plain scalars; ``parse_config`` of it gives ``cfg``.

    Every key is written (defaults included), except ``demos.episodes``/``demos.max_steps``
    when demos are exact.
    """
    if not isinstance(cfg, ExperimentConfig):
        raise TypeError(f"expected an ExperimentConfig, got {type(cfg).__name__}")
    return _plain(cfg)


def dump_config(cfg: ExperimentConfig, path: str | os.PathLike[str]) -> Path:
    """Write ``cfg`` as YAML to ``path`` atomically; return the path.

    The text goes to a temporary file in the same directory which then replaces ``path``
    (``os.replace``), so readers never see a partial file. Missing parent directories are
    created; an existing file's permissions are kept (new files get 0o644).
    """
    path = Path(path)
    text = yaml.safe_dump(
        config_to_dict(cfg), sort_keys=False, default_flow_style=None, allow_unicode=True
    )
    return atomic_write(path, lambda fh: fh.write(text))
