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

from shared.config import field_docs, provider_choices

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


def _dataclass_of(annotation: Any) -> type | None:
    if isinstance(annotation, type) and dataclasses.is_dataclass(annotation):
        return annotation
    return None


def _fields(value: Any) -> list[tuple[dataclasses.Field, Any, Any]]:
    """(field, annotation, current value) of a config instance's init fields."""
    hints = typing.get_type_hints(type(value))
    return [(f, hints[f.name], getattr(value, f.name)) for f in dataclasses.fields(value) if f.init]


def count_flags(value: Any) -> int:
    """Flags under a config instance, nested groups included (a provider role counts its current provider's)."""
    total = 0
    for _, annotation, current in _fields(value):
        if provider_choices(annotation) is not None or _dataclass_of(annotation) is not None:
            total += count_flags(current)
        else:
            total += 1
    return total


def _hasprovider_choices(value: Any) -> bool:
    return any(provider_choices(a) is not None or (_dataclass_of(a) is not None and _hasprovider_choices(c)) for _, a, c in _fields(value))


def _walk(value: Any, prefix: str, groups: list, choices: list) -> None:
    """Provider roles and setting groups under `value` (a nested config) at dotted `prefix`."""
    docs = field_docs(type(value))
    own = 0
    for f, annotation, current in _fields(value):
        name = f"{prefix}{f.name}"
        doc = _first_sentence(docs.get(f.name, ""))
        members = provider_choices(annotation)
        if members is not None:
            options = " | ".join(m.kind + (" (current)" if m is type(current) else "") for m in members)
            choices.append((name, options, doc))
        elif _dataclass_of(annotation) is not None:
            if _hasprovider_choices(current):
                _walk(current, f"{name}.", groups, choices)
            else:
                groups.append((f"--{name.replace('_', '-')}.*", count_flags(current), doc))
        else:
            own += 1
    if prefix and own:
        groups.append((f"--{prefix.replace('_', '-')}*", own, "its own settings (the groups under it are listed apart)"))


def _wrap(left: str, text: str, indent: int) -> list[str]:
    lines, line = [], f"  {left:<{indent - 2}}"
    if len(left) > indent - 4:  # no room for a gap: the text starts on the next line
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
    groups: list = []
    choices: list = []
    docs = field_docs(cls)
    top = []
    for f, annotation, current in _fields(default):
        if provider_choices(annotation) is None and _dataclass_of(annotation) is None:
            top.append((f.name, current, _first_sentence(docs.get(f.name, ""))))
    _walk(default, "", groups, choices)
    indent = 28
    usage = f"usage: {prog} [-h] [--help-all] [--config FILE.yaml]"
    usage += "".join(f" {name.upper()}" for name in positional)
    if choices:
        usage += " [ROLE:PROVIDER ...]"
    usage += " [--GROUP.FIELD VALUE ...]"
    lines = [usage, "", description.strip(), ""]
    if positional:
        lines.append("positional arguments:")
        for name, _, doc in (t for t in top if t[0] in positional):
            lines += _wrap(name.upper(), doc, indent)
        lines.append("")
    lines.append("options:")
    lines += _wrap("-h, --help", "this summary", indent)
    providers = " with the current providers" if choices else ""
    lines += _wrap("--help-all", f"every flag ({count_flags(default)}{providers}), with its default", indent)
    lines += _wrap("--config FILE.yaml", "start from a saved config (a run's *_config.yaml); flags override it", indent)
    for name, value, doc in (t for t in top if t[0] not in positional):
        lines += _wrap(f"--{name.replace('_', '-')}", f"{doc} (default: {value})", indent)
    if choices:
        lines += ["", "providers (choose one per role as ROLE:PROVIDER, e.g. perception.segmenter:sam; then its flags",
                  "are --ROLE.FIELD, listed by `ROLE:PROVIDER --help-all`):"]
        for name, options, doc in choices:
            lines += _wrap(name, f"{options}. {doc}", indent)
    if groups:
        lines += ["", "settings (--GROUP.FIELD VALUE; every field and its default: --help-all, or a run's saved config):"]
        for name, count, doc in groups:
            lines += _wrap(name, f"{count} flag{'s' if count != 1 else ''}. {doc}", indent)
    return "\n".join(lines) + "\n"
