"""The short `--help` of a command whose config is large: one line per setting group and per
provider choice, instead of every flag (`--help-all` prints tyro's full help).

A build has about 150 flags in 40 groups; a user looking for how to run it wants the positional
arguments, the few top-level flags, which providers can be chosen and where the other settings
live. The summary is generated from the config dataclass (its field docstrings, as everywhere
else), so it cannot drift from the flags it summarises.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any

from shared.config import field_docs

_WIDTH = 100
SUMMARY_HELP_OVER_FLAGS = 40
"""A command with more flags than this answers --help with the summary (--help-all: every flag)."""


def positional_fields(cls: type) -> tuple[str, ...]:
    """Names of the fields marked `tyro.conf.Positional`, in order."""
    from tyro.conf import _markers

    hints = typing.get_type_hints(cls, include_extras=True)
    return tuple(f.name for f in dataclasses.fields(cls)
                 if f.init and _markers.Positional in getattr(hints[f.name], "__metadata__", ()))


def _first_sentence(doc: str) -> str:
    text = " ".join(doc.split())
    for end in (". ",):
        if end in text:
            text = text.split(end, 1)[0] + end.strip()
            break
    return text


def _choices(annotation: Any) -> list[type] | None:
    """The member classes of a provider union (dataclasses that name themselves by `kind`), else None."""
    if typing.get_origin(annotation) is not typing.Union:
        return None
    members = []
    for member in typing.get_args(annotation):
        if typing.get_origin(member) is typing.Annotated:
            member = typing.get_args(member)[0]
        if not (dataclasses.is_dataclass(member) and isinstance(getattr(member, "kind", None), str)):
            return None
        members.append(member)
    return members


def _dataclass_of(annotation: Any) -> type | None:
    if isinstance(annotation, type) and dataclasses.is_dataclass(annotation):
        return annotation
    return None


def count_flags(cls: type) -> int:
    """Flags under a config class, nested groups included (a provider union counts its default's)."""
    hints = typing.get_type_hints(cls)
    total = 0
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        annotation = hints[f.name]
        nested = _dataclass_of(annotation)
        if nested is not None:
            total += count_flags(nested)
        elif _choices(annotation) is not None:
            default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
            total += count_flags(type(default))
        else:
            total += 1
    return total


def _walk(cls: type, value: Any, prefix: str, flags: list, groups: list, choices: list, depth: int) -> None:
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        name = f"{prefix}{f.name}"
        annotation = hints[f.name]
        current = getattr(value, f.name)
        members = _choices(annotation)
        if members is not None:
            chosen = type(current)
            options = " | ".join(m.kind + (" (current)" if m is chosen else "") for m in members)
            choices.append((name, options, _first_sentence(docs.get(f.name, ""))))
            continue
        nested = _dataclass_of(annotation)
        if nested is not None:
            inner_choices = [h for h in typing.get_type_hints(nested).values() if _choices(h) is not None]
            if depth == 0 and not inner_choices:
                groups.append((f"--{name.replace('_', '-')}.*", count_flags(nested), _first_sentence(docs.get(f.name, ""))))
            else:
                before = len(choices)
                _walk(nested, current, f"{name}.", flags, groups, choices, depth + 1)
                rest = count_flags(nested) - sum(count_flags(type(getattr(current, g.name))) for g in dataclasses.fields(nested)
                                                 if _choices(typing.get_type_hints(nested)[g.name]) is not None)
                if rest and len(choices) > before:
                    groups.append((f"--{name.replace('_', '-')}.*", rest, _first_sentence(docs.get(f.name, ""))))
            continue
        if depth == 0:
            flags.append((f.name, current, _first_sentence(docs.get(f.name, ""))))


def _wrap(left: str, text: str, indent: int) -> list[str]:
    lines, line = [], f"  {left:<{indent - 2}}"
    if len(line) > indent:
        lines.append(line.rstrip())
        line = " " * indent
    for word in text.split():
        if len(line) + len(word) + 1 > _WIDTH and line.strip():
            lines.append(line.rstrip())
            line = " " * indent
        line += word + " "
    lines.append(line.rstrip())
    return lines


def summary_help(cls: type, default: Any, prog: str, description: str, positional: tuple[str, ...] = ()) -> str:
    """The short help of `prog`: usage, description, top-level flags, provider choices, setting groups."""
    flags: list = []
    groups: list = []
    choices: list = []
    _walk(cls, default, "", flags, groups, choices, 0)
    indent = 28
    usage = f"usage: {prog} [-h] [--help-all] [--config FILE.yaml]"
    usage += "".join(f" {name.upper()}" for name in positional)
    if choices:
        usage += " [ROLE:PROVIDER ...]"
    usage += " [--GROUP.FIELD VALUE ...]"
    lines = [usage, "", description.strip(), ""]
    top = [(n, v, d) for n, v, d in flags if n not in positional]
    pos = [(n, v, d) for n, v, d in flags if n in positional]
    if pos:
        lines.append("positional arguments:")
        for name, _, doc in pos:
            lines += _wrap(name.upper(), doc, indent)
        lines.append("")
    lines.append("options:")
    lines += _wrap("-h, --help", "this summary", indent)
    lines += _wrap("--help-all", f"every flag ({count_flags(cls)} with the chosen providers), with its default", indent)
    lines += _wrap("--config FILE.yaml", "start from a saved config (a run's *_config.yaml); flags override it", indent)
    for name, value, doc in top:
        lines += _wrap(f"--{name.replace('_', '-')}", f"{doc} (default: {value})", indent)
    if choices:
        lines += ["", "providers (choose one per role as ROLE:PROVIDER, e.g. perception.segmenter:sam; then its flags",
                  "are --ROLE.FIELD, listed by `ROLE:PROVIDER --help-all`):"]
        for name, options, doc in choices:
            lines += _wrap(name, f"{options}. {doc}", indent)
    if groups:
        lines += ["", "settings (--GROUP.FIELD VALUE; every field and its default: --help-all, or a run's saved config):"]
        for name, count, doc in groups:
            lines += _wrap(name, f"{count} flags. {doc}", indent)
    return "\n".join(lines) + "\n"
