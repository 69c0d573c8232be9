"""The config reference (``docs/config.md``), generated from the schema.

Every section and key with its type, default, allowed values or range and the one-line
``description`` of its field; the adversary kinds and their keys come from the adversary
registry. Regenerate the file with::

    python -m neural_samm.config.reference > docs/config.md

(a test fails when it differs from :func:`render_reference`).
"""

from __future__ import annotations

import re
import sys
from typing import Any

import yaml
from pydantic import BaseModel

from ..registry import ADVERSARIES
from . import schema as _schema
from .adversary import AdversaryConfig, env_only, params_model
from .dqn import DQN_KEYS, PRESETS, DQNConfig
from .experiment import SECTIONS, ExperimentConfig
from .jobs import DEFAULT_FEATURE_SETS

__all__ = ["REGENERATE", "render_reference"]

#: the command that rewrites ``docs/config.md``
REGENERATE = "python -m neural_samm.config.reference > docs/config.md"

_HEADER = f"""# Config reference

<!-- Generated from the schema (neural_samm/config/) by `{REGENERATE}`; do not edit. -->

An experiment is one YAML file (`neural-samm <job> --config FILE`). Every section and key is
optional; the defaults are the paper's 5x5 grid-world set-up, written out in
`configs/paper_gridworld.yaml`. Keys can be overridden on the command line as
`section.key=value` (values read as YAML: `irl.iterations=5`, `env.danger=[[1,1]]`,
`dqn.hidden=[128,128]`). A config is checked as a whole and every problem is reported at
once, each line naming the key path, the bad value and what is allowed.

Old spellings still read, with a `FutureWarning`, for one release: `env.reward_on:
true` (now `true_state`), `dqn.eps` and `dqn.pgd_steps` (now `adversary.eps` and
`adversary.pgd_steps`).
"""


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _yaml(value: Any) -> str:
    return yaml.safe_dump(value, default_flow_style=True, width=10_000).strip().removesuffix(
        "\n...").removesuffix(" ...")


def _plain(value: Any) -> Any:
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _type(root: dict[str, Any], node: dict[str, Any]) -> str:
    """The type of a key, in words, from its JSON schema."""
    nullable = any(a.get("type") == "null" for a in node.get("anyOf", ()))
    node = _schema.resolve(root, node)
    choices = _schema.choices(node)
    if choices is not None:
        text = "one of " + ", ".join(f"`{c}`" for c in choices)
    elif node.get("type") == "array":
        prefix = node.get("prefixItems")
        if prefix:
            text = "[" + ", ".join(_type(root, p) for p in prefix) + "]"
        else:
            text = f"list of {_type(root, node.get('items', {}))}"
    elif node.get("type") in ("integer", "number"):
        rng = _schema.range_text(node)
        word = "integer" if node["type"] == "integer" else "number"
        text = (rng if rng.startswith("an integer") else f"{word} {rng}") if rng else word
        text = text.removeprefix("an ")
    elif "reads" in node:
        text = node["reads"]
    elif node.get("type") == "object":
        text = node.get("title", "mapping")
    else:
        text = node.get("type", "any")
    return f"{text} or null" if nullable else text


def _table(model: type[BaseModel], rows: list[tuple[str, str, str, str]] | None = None,
           *, skip: tuple[str, ...] = (), defaults: dict[str, str] | None = None) -> str:
    root = _schema.of(model)
    props = root.get("properties", {})
    out = ["| key | type | default | description |", "| --- | --- | --- | --- |"]
    for name, field in model.model_fields.items():
        if name in skip or name not in props:
            continue
        if defaults and name in defaults:
            default = defaults[name]
        else:
            default = f"`{_yaml(_plain(field.get_default(call_default_factory=True)))}`"
        out.append(f"| `{name}` | {_cell(_type(root, props[name]))} | {_cell(default)} | "
                   f"{_cell(field.description or '')} |")
    out += [f"| {' | '.join(_cell(c) for c in row)} |" for row in rows or ()]
    return "\n".join(out)


def _markdown(text: str) -> str:
    """A docstring paragraph in Markdown: one line, ``code`` and :role:`x` as `x`."""
    text = " ".join(line.strip() for line in text.splitlines())
    return re.sub(r":\w+:`~?([^`]+)`", r"`\1`", text).replace("``", "`")


def _intro(model: type) -> str:
    """A model's docstring, but for paragraphs about the Python API or this reference."""
    paragraphs = (model.__doc__ or "").strip().split("\n\n")
    return "\n\n".join(_markdown(p) for p in paragraphs
                        if "docs/config.md" not in p and "Python" not in p)


def _adversary() -> str:
    kind = AdversaryConfig.model_fields["kind"]
    out = [_intro(AdversaryConfig), "",
           "| key | type | default | description |", "| --- | --- | --- | --- |",
           f"| `kind` | one of {', '.join(f'`{k}`' for k in ADVERSARIES.names())} | "
           f"`{kind.default}` | {_cell(kind.description or '')} |", "",
           "The other keys are the kind's (its `Params`). Keys marked *continuous* apply to "
           "environments with continuous observations only (`env.kind: cartpole`); on a grid "
           "they must stay at their defaults. Keys marked *discrete* apply to tabular "
           "SA-MDPs and grid environments only.", ""]
    for name, cls in ADVERSARIES.items():
        params = params_model(name)
        summary = getattr(cls, "summary", "") or (cls.__doc__ or "").strip().split("\n")[0]
        out += [f"### adversary kind `{name}`", "", _cell(summary), ""]
        if not params.model_fields:
            out += ["No keys.", ""]
            continue
        marks = {k: which for which in ("continuous", "discrete")
                 for k in env_only(params, which)}
        table = _table(params).splitlines()
        for i, name_ in enumerate(params.model_fields, start=2):
            if name_ in marks:
                table[i] = table[i][:-2] + f" *({marks[name_]})* |"
        out += [*table, ""]
    return "\n".join(out).rstrip()


def _dqn() -> str:
    section = SECTIONS["dqn"]
    preset_defaults = {}
    for name in DQN_KEYS:
        default = DQNConfig.model_fields[name].default
        grid, cart = (PRESETS[p].get(name, default) for p in ("grid", "cartpole"))
        preset_defaults[name] = (f"preset's: grid `{_yaml(_plain(grid))}`, "
                                 f"cartpole `{_yaml(_plain(cart))}`")
    return "\n".join([_intro(section), "", _table(section, defaults=preset_defaults)])


def render_reference() -> str:
    """The text of ``docs/config.md``."""
    parts = [_HEADER, "## Top-level keys", "",
             _table(ExperimentConfig, skip=tuple(SECTIONS))]
    for name, model in SECTIONS.items():
        parts += ["", f"## `{name}`", ""]
        if name == "adversary":
            parts.append(_adversary())
        elif name == "dqn":
            parts.append(_dqn())
        elif name == "ablate":
            shown = {"feature_sets": f"`{_yaml(list(DEFAULT_FEATURE_SETS))}`"}
            parts += [_intro(model), "", _table(model, defaults=shown)]
        else:
            parts += [_intro(model), "", _table(model)]
    return "\n".join(parts).rstrip() + "\n"


def main() -> None:
    sys.stdout.write(render_reference())


if __name__ == "__main__":
    main()
