"""Old spellings of a config mapping, accepted for one release with a FutureWarning.

- ``dqn.eps`` / ``dqn.pgd_steps`` (the CartPole attack's radius and PGD steps) are now the
  adversary's keys ``adversary.eps`` / ``adversary.pgd_steps``. On a grid they were never
  read, so their old defaults are dropped there.
- ``env.reward_on: true`` is ``true_state`` (renamed in :class:`~.env.EnvConfig` itself, so
  Python construction reads it too).
- The learned features' defaults changed (0.1: an MLP on coords with 8 features, no
  pretraining, 300 steps; now the setting chosen on the tune layouts, ``docs/neural.md``). A
  file written by 0.1 records them in full, also beside a handcrafted ``features.kind``,
  where they were never read: there they are dropped (:data:`OLD_LEARNED_DEFAULTS`). The
  default ``pretrain`` changed again (``rewards`` -> ``reward_rule``), so a file written
  between the two records ``pretrain: rewards`` beside a handcrafted kind: dropped too.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from ..registry import ADVERSARIES
from .adversary import DEFAULT_KIND, params_model
from .env import CONTINUOUS_ENV_KINDS

__all__ = ["MOVED", "OLD_LEARNED_DEFAULTS", "migrate"]

#: the earlier defaults of the learned-only keys that changed
OLD_LEARNED_DEFAULTS: Mapping[str, tuple[Any, ...]] = MappingProxyType(
    {"encoder": ("mlp",), "dim": (8,), "pretrain": ("none", "rewards"), "pretrain_steps": (300,)})

#: old place -> (new place, the old default)
MOVED: Mapping[tuple[str, str], tuple[tuple[str, str], Any]] = MappingProxyType({
    ("dqn", "eps"): (("adversary", "eps"), 0.1),
    ("dqn", "pgd_steps"): (("adversary", "pgd_steps"), 10),
})


def _takes(kind: Any, key: str) -> bool:
    return kind in ADVERSARIES and key in params_model(kind).model_fields


def migrate(raw: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """``raw`` with the moved keys at their new places, and the problems found.

    A moved key whose new place is given too, with another value, is a problem; so is one
    set away from its old default on an environment that never read it.
    """
    issues: list[str] = []
    raw = _unread_old_learned_defaults(raw)
    env = raw.get("env")
    continuous = isinstance(env, Mapping) and env.get("kind") in CONTINUOUS_ENV_KINDS
    for (old_section, old_key), ((section, key), old_default) in MOVED.items():
        source = raw.get(old_section)
        target = raw.get(section)
        target = {} if target is None else target
        if not isinstance(source, Mapping) or old_key not in source \
                or not isinstance(target, Mapping):
            continue
        old, new = f"{old_section}.{old_key}", f"{section}.{key}"
        warnings.warn(f"{old} is moved to {new}; the old place will be refused in the next "
                      "release", FutureWarning, stacklevel=3)
        source, target = dict(source), dict(target)
        value = source.pop(old_key)
        raw = {**raw, old_section: source}
        if key in target:
            if target[key] != value:
                issues.append(f"{old}: given twice, here ({value!r}) and as {new} "
                              f"({target[key]!r}); keep {new} only")
            continue
        if not continuous and value == old_default:
            continue  # a grid never read it
        if not continuous:
            issues.append(f"{old}: not used by a grid expert (now {new}, for continuous "
                          "observations only)")
            continue
        kind = target.get("kind", DEFAULT_KIND)
        if _takes(kind, key):
            target[key] = value
        elif value != old_default:  # the old loader read it for another attack only
            warnings.warn(f"{old}: the adversary kind {kind!r} takes no {key}; dropped",
                          FutureWarning, stacklevel=3)
        raw[section] = target
    return raw, issues


def _unread_old_learned_defaults(raw: dict[str, Any]) -> dict[str, Any]:
    """Drop learned-only keys at an earlier default beside a handcrafted kind (never read)."""
    features = raw.get("features")
    if not isinstance(features, Mapping) or features.get("kind", "paper_grid") == "learned":
        return raw
    kept = {k: v for k, v in features.items()
            if not (k in OLD_LEARNED_DEFAULTS and v in OLD_LEARNED_DEFAULTS[k])}
    return raw if len(kept) == len(features) else {**raw, "features": kept}
