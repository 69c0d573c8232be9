"""Reading and writing experiment configs: the YAML loader, overrides, load / parse / dump.

YAML is read with :class:`yaml.SafeLoader` plus three fixes: ``1e-6`` (no dot) reads as a
float, as in YAML 1.2; a key repeated in one mapping is an error instead of silently
keeping the last value; aliases may not expand a document by more than
:data:`MAX_ALIAS_NODES` nodes (a "billion laughs" file is refused before it is built); and
collections may nest at most :data:`MAX_NESTING` deep (50,000 nested ``[`` would exhaust
Python's recursion limit).
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from ..atomic import atomic_write
from .adversary import adversary_keys, env_only, params_model
from .env import CONTINUOUS_ENV_KINDS
from .errors import ConfigError, describe, explain, lines, shown, suggest
from .experiment import SECTIONS, ExperimentConfig
from .migrations import MOVED, migrate

__all__ = ["MAX_ALIAS_NODES", "MAX_NESTING", "config_to_dict", "dump_config", "load_config",
           "load_yaml", "parse_config"]

#: How many nodes aliases may add to a YAML document (a config has a few hundred).
MAX_ALIAS_NODES = 100_000
#: How deep YAML collections may nest (a config nests four deep; the composer recurses).
MAX_NESTING = 100


class AliasBombError(yaml.YAMLError):
    """A YAML document whose aliases expand it beyond :data:`MAX_ALIAS_NODES` nodes."""


class NestingError(yaml.YAMLError):
    """A YAML document whose collections nest deeper than :data:`MAX_NESTING`."""


def _expanded_size(root: yaml.Node) -> tuple[int, int]:
    """(distinct nodes, nodes once every alias is expanded) of a composed document.

    Aliases make the node graph a DAG (or a cycle); sizes are summed bottom-up once per
    node, so this costs the distinct nodes, not the expansion."""
    size: dict[int, int] = {}
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    on_path: set[int] = set()
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            on_path.discard(key)
            kids = _children(node)
            size[key] = 1 + sum(size[id(k)] for k in kids)
            if size[key] > MAX_ALIAS_NODES + len(size):
                return len(size), size[key]
            continue
        if key in size:
            continue
        if key in on_path:
            raise AliasBombError(f"a recursive alias (line {node.start_mark.line + 1})")
        on_path.add(key)
        stack.append((node, True))
        stack.extend((k, False) for k in _children(node) if id(k) not in size)
    return len(size), size[id(root)]


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    return []


class _ConfigLoader(yaml.SafeLoader):
    """SafeLoader that reads ``1e-6`` as a float, refuses repeated keys in a mapping and
    refuses aliases that expand the document by more than :data:`MAX_ALIAS_NODES` nodes
    and collections nested deeper than :data:`MAX_NESTING`."""

    _depth = 0

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:
        self._depth += 1
        try:
            if self._depth > MAX_NESTING:
                mark = self.peek_event().start_mark
                raise NestingError(f"collections nested more than {MAX_NESTING} deep (line "
                                   f"{mark.line + 1}, column {mark.column + 1})")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_document(self, node: yaml.Node) -> Any:
        distinct, expanded = _expanded_size(node)
        if expanded - distinct > MAX_ALIAS_NODES:
            raise AliasBombError(f"aliases expand the document to more than "
                                 f"{MAX_ALIAS_NODES} extra nodes (nested anchors such as a "
                                 f"'billion laughs' file); write the values out instead")
        return super().construct_document(node)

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


def load_yaml(stream: Any) -> Any:
    """YAML text or a file object, read as configs are: safe loading (no Python tags), at
    most :data:`MAX_ALIAS_NODES` nodes added by aliases (:class:`AliasBombError`) and
    :data:`MAX_NESTING` levels of nesting (:class:`NestingError`), no repeated keys. Raises
    ``yaml.YAMLError``."""
    return yaml.load(stream, Loader=_ConfigLoader)  # a SafeLoader subclass


def _yaml_problem(exc: yaml.YAMLError) -> str:
    if isinstance(exc, (AliasBombError, NestingError)):
        return str(exc)
    return " ".join(str(exc).split())


# --------------------------------------------------------------------------- overrides


def _section_keys(section: str) -> tuple[str, ...]:
    """The keys a section allows (the adversary's: those of every registered kind), with
    the keys moved away from it that are still accepted there."""
    keys = adversary_keys() if section == "adversary" else tuple(SECTIONS[section].model_fields)
    return (*keys, *(k for s, k in MOVED if s == section))


def _apply_overrides(mapping: Mapping[Any, Any],
                     overrides: Sequence[str]) -> tuple[dict[Any, Any], list[str]]:
    """Return a copy of ``mapping`` with ``overrides`` applied, and the override problems."""
    raw: dict[Any, Any] = dict(mapping)
    issues: list[str] = []
    top = tuple(ExperimentConfig.model_fields)
    if isinstance(overrides, str):
        overrides = (overrides,)
    for ov in overrides:
        if not isinstance(ov, str):
            issues.append(f"override {shown(ov)}: expected a string 'key=value' or "
                          "'section.key=value'")
            continue
        name = shown(ov)
        key, sep, text = ov.partition("=")
        key = key.strip()
        if not sep:
            issues.append(f"override {name}: no '=' found; expected 'key=value' or "
                          "'section.key=value'")
            continue
        parts = key.split(".")
        if not ((len(parts) == 1 and key in top)
                or (len(parts) == 2 and parts[0] in SECTIONS
                and parts[1] in _section_keys(parts[0]))):
            if len(parts) == 2 and parts[0] in SECTIONS:
                allowed = _section_keys(parts[0])
                where, hint = f"allowed under {parts[0]}: {', '.join(allowed)}", \
                    suggest(parts[1], allowed)
            else:
                paths = [*(k for k in top if k not in SECTIONS), *(f"{s}.<key>" for s in SECTIONS)]
                where, hint = f"allowed: {', '.join(paths)}", suggest(parts[0], top)
            issues.append(f"override {name}: unknown key path {shown(key)}; {where}{hint}")
            continue
        try:
            value = load_yaml(text)
        except yaml.YAMLError as exc:
            issues.append(f"override {name}: value is not valid YAML ({_yaml_problem(exc)})")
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
            issues.append(f"override {name}: {parts[0]} is {describe(section)}, not a mapping")
            continue
        section[parts[1]] = value
        raw[parts[0]] = section
    return raw, issues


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
    mapping first, so they are validated like the rest; old spellings are then moved to
    their new places (:mod:`.migrations`, with a ``FutureWarning``). ``default_name``
    is used when the mapping has no ``name``. Raises :class:`ConfigError` listing every
    problem found, each prefixed by ``source``. The mapping is not modified. A ``null``
    section means defaults.
    """
    if mapping is None:
        mapping = {}
    if not isinstance(mapping, Mapping):
        raise ConfigError([f"<top level>: expected a mapping of keys and sections, got "
                           f"{describe(mapping)}"], source)
    raw, issues = _apply_overrides(mapping, overrides)
    raw, moved = migrate(raw)
    issues += moved
    raw.setdefault("name", default_name)
    try:
        cfg = ExperimentConfig.model_validate(raw)
    except ValidationError as exc:
        issues += lines(explain(exc, ExperimentConfig))
    if issues:
        raise ConfigError(issues, source)
    return cfg


def load_config(path: str | os.PathLike[str], overrides: Sequence[str] = ()) -> ExperimentConfig:
    """Load and validate an experiment YAML file (every key: ``docs/config.md``).

    ``name`` defaults to the file's stem. ``overrides`` as in :func:`parse_config`. Raises
    :class:`ConfigError` (naming the file) for a file that is not UTF-8 text, invalid YAML or an
    invalid config, ``OSError`` if the file cannot be read.
    """
    path = Path(path)
    try:
        with path.open(encoding="utf-8") as fh:
            data = load_yaml(fh)  # a file object, so YAML errors name the file and line
    except yaml.YAMLError as exc:
        raise ConfigError([f"invalid YAML: {_yaml_problem(exc)}"], str(path)) from None
    except UnicodeDecodeError as exc:
        raise ConfigError([f"not UTF-8 text (byte {exc.start})"], str(path)) from None
    return parse_config(data, overrides, source=str(path), default_name=path.stem)


def config_to_dict(cfg: ExperimentConfig) -> dict[str, Any]:
    """``cfg`` as nested dicts/lists of plain scalars; ``parse_config`` of it gives ``cfg``.

    Every key is written (defaults included), except the unset (``null``) ones: ``demos``'
    counts when demos are exact, the ``dqn`` hyper-parameters left to the preset, and
    adversary keys the env's observations never read (continuous-only keys on a grid,
    discrete-only keys on CartPole).
    """
    if not isinstance(cfg, ExperimentConfig):
        raise TypeError(f"expected an ExperimentConfig, got {type(cfg).__name__}")
    plain = cfg.model_dump(mode="json", exclude_none=True)
    unused = "discrete" if cfg.env.kind in CONTINUOUS_ENV_KINDS else "continuous"
    for key in env_only(params_model(cfg.adversary.kind), unused):
        del plain["adversary"][key]  # at its default: the schema refuses anything else
    return plain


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
