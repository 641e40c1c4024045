"""Typed run configuration: dataclasses loaded from YAML, overridden on the command line, saved
beside every run's outputs with each field's docstring as a comment.

A config is a plain dataclass (nested dataclasses allowed) whose every field is followed by a
docstring, as in shared/camera.py. The same docstrings become `--help` text (tyro reads them)
and comments in saved configs (`field_docs` reads them with `ast`).

Loading starts from the dataclass defaults, so a YAML file or an override that sets one nested
field keeps the others at the defaults the *parent* declares (a `default_factory` that builds a
non-default child is honoured), then merges the file, then the overrides, then builds the
object with dacite (strict: unknown keys and wrong types are errors, reported with the file or
override and the dotted field path).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import enum
import functools
import inspect
import math
import textwrap
import typing
from pathlib import Path
from typing import Any, Mapping, Sequence, TypeVar

import dacite
import yaml

T = TypeVar("T")

__all__ = [
    "ConfigError", "load_config", "config_to_dict", "config_to_yaml", "save_config", "field_docs",
    "missing_field_docs", "parse_cli",
]


class ConfigError(ValueError):
    """A configuration file, override or value that cannot become the requested config."""


# introspection ------------------------------------------------------------------------
def _require_dataclass_type(cls: Any) -> None:
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"expected a dataclass type, got {cls!r}")


@functools.lru_cache(maxsize=None)
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _init_fields(cls: type) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if f.init]


def _nested_dataclass(annotation: Any) -> type | None:
    """The dataclass of a field typed `Sub` or `Sub | None`, else None."""
    if isinstance(annotation, type) and dataclasses.is_dataclass(annotation):
        return annotation
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if _is_union(annotation) and len(args) == 1:
        return _nested_dataclass(args[0])
    return None


def _is_union(annotation: Any) -> bool:
    origin = typing.get_origin(annotation)
    return origin is typing.Union or (origin is not None and getattr(origin, "__name__", "") == "UnionType")


def _type_name(annotation: Any) -> str:
    if isinstance(annotation, type) and not typing.get_args(annotation):
        return annotation.__name__
    return str(annotation).replace("typing.", "").replace("pathlib.", "").replace("NoneType", "None")


@functools.lru_cache(maxsize=None)
def _class_source_docs(cls: type) -> tuple[str | None, dict[str, str]]:
    """(class docstring, {field: docstring}) parsed from the class's own source, if available."""
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):  # defined in a REPL or generated: no source to read
        return None, {}
    node = ast.parse(source).body[0]
    if not isinstance(node, ast.ClassDef):
        return None, {}
    docs: dict[str, str] = {}
    for statement, following in zip(node.body, node.body[1:]):
        if (isinstance(statement, ast.AnnAssign) and isinstance(statement.target, ast.Name)
                and isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)):
            docs[statement.target.id] = inspect.cleandoc(following.value.value)
    return ast.get_docstring(node), docs


def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of dataclass `cls`, inherited ones included.

    A subclass that redeclares a field without a docstring keeps its base's docstring.
    """
    _require_dataclass_type(cls)
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if dataclasses.is_dataclass(klass):
            docs.update(_class_source_docs(klass)[1])
    names = {f.name for f in dataclasses.fields(cls)}
    return {name: doc for name, doc in docs.items() if name in names}


def _nested_types(annotation: Any) -> list[type]:
    """Every dataclass type reachable from a field annotation (Sub, Sub | None, list[Sub], ...)."""
    if isinstance(annotation, type) and dataclasses.is_dataclass(annotation):
        return [annotation]
    found: list[type] = []
    for arg in typing.get_args(annotation):
        found.extend(_nested_types(arg))
    return found


def missing_field_docs(cls: type) -> list[str]:
    """'Class.field' for every field without a docstring, in `cls` and every dataclass it nests."""
    _require_dataclass_type(cls)
    missing: list[str] = []
    seen: set[type] = set()
    pending = [cls]
    while pending:
        klass = pending.pop(0)
        if klass in seen:
            continue
        seen.add(klass)
        docs = field_docs(klass)
        for f in dataclasses.fields(klass):
            if not docs.get(f.name, "").strip():
                missing.append(f"{klass.__qualname__}.{f.name}")
            pending.extend(_nested_types(_hints(klass)[f.name]))
    return missing


# to plain data ------------------------------------------------------------------------
def config_to_dict(cfg: Any) -> Any:
    """A config as plain YAML data: dataclasses -> dicts, Path -> str, tuples -> lists, Enum -> value."""
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return {f.name: config_to_dict(getattr(cfg, f.name)) for f in _init_fields(type(cfg))}
    if isinstance(cfg, enum.Enum):
        return config_to_dict(cfg.value)
    if isinstance(cfg, Path):
        return str(cfg)
    if isinstance(cfg, (list, tuple)):
        return [config_to_dict(item) for item in cfg]
    if isinstance(cfg, Mapping):
        return {config_to_dict(key): config_to_dict(value) for key, value in cfg.items()}
    if hasattr(cfg, "item") and hasattr(cfg, "dtype"):  # numpy scalars
        return cfg.item()
    return cfg


def _defaults(cls: type) -> dict[str, Any]:
    """The defaults of `cls` as plain data; fields without a default are left out."""
    defaults: dict[str, Any] = {}
    for f in _init_fields(cls):
        if f.default is not dataclasses.MISSING:
            defaults[f.name] = config_to_dict(f.default)
        elif f.default_factory is not dataclasses.MISSING:
            defaults[f.name] = config_to_dict(f.default_factory())
    return defaults


# merging ------------------------------------------------------------------------------
class _Merge:
    """Plain data for one config class, built up from defaults, a file and overrides.

    Remembers which source set each dotted path so a type error found later by dacite can name
    the file or override the bad value came from.
    """

    def __init__(self, cls: type, default_source: str) -> None:
        self.cls = cls
        self.data = _defaults(cls)
        self.sources: dict[str, str] = {}
        self.default_source = default_source

    def apply(self, update: Mapping[str, Any], source: str) -> None:
        self._merge(self.cls, self.data, update, "", source)

    def _merge(self, cls: type, base: dict, update: Mapping[str, Any], prefix: str, source: str) -> None:
        fields = {f.name: f for f in _init_fields(cls)}
        for key, value in update.items():
            path = f"{prefix}{key}"
            if key not in fields:
                known = ", ".join(fields) or "none"
                raise ConfigError(f"{source}: unknown field '{path}' (fields of {cls.__name__}: {known})")
            annotation = _hints(cls)[key]
            nested = _nested_dataclass(annotation)
            if nested is not None and isinstance(value, Mapping):
                if not isinstance(base.get(key), dict):
                    base[key] = _defaults(nested)
                self._merge(nested, base[key], value, f"{path}.", source)
                continue
            if isinstance(value, bool) and annotation in (int, float):
                raise ConfigError(f"{source}: field '{path}' expects {annotation.__name__}, got {value!r}")
            if isinstance(annotation, type) and issubclass(annotation, enum.Enum):
                allowed = [member.value for member in annotation]
                if value not in allowed:
                    raise ConfigError(f"{source}: field '{path}' expects one of {allowed}, got {value!r}")
            base[key] = value
            self.sources = {p: s for p, s in self.sources.items() if not p.startswith(f"{path}.")}
            self.sources[path] = source

    def value_at(self, path: str, fallback: Any) -> Any:
        node: Any = self.data
        for part in path.split("."):
            if not isinstance(node, dict) or part not in node:
                return fallback
            node = node[part]
        return node

    def source_of(self, path: str) -> str:
        while path:
            if path in self.sources:
                return self.sources[path]
            path = path.rpartition(".")[0]
        return self.default_source


def _as_float(value: Any) -> Any:
    # PyYAML follows YAML 1.1, where '1e-3' (no dot) is a string: accept numeric text for floats.
    if isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, str) and any(c.isdigit() for c in value):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def _as_path(value: Any) -> Any:
    return Path(value) if isinstance(value, str) else value


# Path goes through a hook, not `cast`: Path(5) would raise a TypeError that carries no field
# path, while leaving a non-string alone lets dacite report "field 'x' expects Path, got 5".
_DACITE = dacite.Config(strict=True, check_types=True, cast=[tuple, enum.Enum],
                        type_hooks={float: _as_float, Path: _as_path})


def _parse_override(text: str) -> tuple[list[str], Any]:
    key, sep, raw = text.partition("=")
    parts = key.strip().split(".")
    if not sep or not all(parts):
        raise ConfigError(f"override {text!r} must look like 'dotted.key=value'")
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        value = raw  # not YAML (e.g. 'a: b: c'): take the text as it is
    return parts, value


def _check_override_path(cls: type, parts: list[str], text: str) -> None:
    """Overrides may only descend through nested configs; a dict-valued field is set as a whole."""
    klass = cls
    for depth, part in enumerate(parts[:-1]):
        names = [f.name for f in _init_fields(klass)]
        path = ".".join(parts[: depth + 1])
        if part not in names:
            raise ConfigError(f"override {text!r}: unknown field '{path}' (fields of {klass.__name__}: {', '.join(names)})")
        nested = _nested_dataclass(_hints(klass)[part])
        if nested is None:
            raise ConfigError(f"override {text!r}: field '{path}' is a {_type_name(_hints(klass)[part])}, "
                              f"not a nested config; set it as a whole with {path}=<value>")
        klass = nested


# loading ------------------------------------------------------------------------------
def _read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: not valid YAML: {error}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of field names, got {type(data).__name__}")
    return data


def nan_fields(cfg: Any, prefix: str = "") -> list[str]:
    """Dotted names of the fields of a config (nested dataclasses, lists and tuples included) that
    hold NaN: no knob of ours means anything at NaN, and a NaN threshold silently fails every test."""
    found: list[str] = []
    for f in dataclasses.fields(cfg):
        value, name = getattr(cfg, f.name), f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            found += nan_fields(value, name + ".")
        elif isinstance(value, float) and math.isnan(value):
            found.append(name)
        elif isinstance(value, (list, tuple)) and any(isinstance(v, float) and math.isnan(v) for v in value):
            found.append(name)
    return found


def load_config(cls: type[T], path: str | Path | None = None, overrides: Sequence[str] | None = None) -> T:
    """Build a `cls` from its defaults, the YAML file `path` and 'dotted.key=value' overrides."""
    _require_dataclass_type(cls)
    if isinstance(overrides, str):
        raise TypeError("overrides must be a list of 'dotted.key=value' strings, not one string")
    merge = _Merge(cls, str(path) if path is not None else f"defaults of {cls.__name__}")
    if path is not None:
        merge.apply(_read_yaml(Path(path)), str(path))
    for text in overrides or ():
        parts, value = _parse_override(text)
        _check_override_path(cls, parts, text)
        update: dict[str, Any] = {parts[-1]: value}
        for part in reversed(parts[:-1]):
            update = {part: update}
        merge.apply(update, f"override {text!r}")
    try:
        config = dacite.from_dict(cls, merge.data, config=_DACITE)
    except dacite.WrongTypeError as error:
        field_path = error.field_path or ""
        source = merge.source_of(field_path)
        # report the value as written, not dacite's partly converted one (it pads short tuples with None)
        value = merge.value_at(field_path, error.value)
        raise ConfigError(f"{source}: field '{field_path}' expects {_type_name(error.field_type)}, "
                          f"got {value!r}") from None
    except dacite.MissingValueError as error:
        raise ConfigError(f"{merge.default_source}: missing required field '{error.field_path}'") from None
    except dacite.DaciteError as error:
        raise ConfigError(f"{merge.default_source}: {error}") from None
    except (TypeError, ValueError) as error:  # a __post_init__ check or a failed cast
        raise ConfigError(f"{merge.default_source}: invalid {cls.__name__}: {error}") from None
    bad = nan_fields(config)
    if bad:
        raise ConfigError(f"{merge.default_source}: NaN is not a value for {', '.join(bad)}")
    return config


# saving -------------------------------------------------------------------------------
def _yaml_value(value: Any, indent: str) -> str:
    text = yaml.safe_dump(value, default_flow_style=True, width=float("inf"), allow_unicode=True, sort_keys=False)
    text = text.rstrip("\n")
    if text.endswith("\n..."):
        text = text[: -len("\n...")]
    # continuation lines of a long quoted scalar: indentation inside flow scalars is folded away
    first, *rest = text.split("\n")
    return "\n".join([first] + [f"{indent}  {line}" if line else "" for line in rest])


def _comment(doc: str, indent: str) -> list[str]:
    return [f"{indent}# {line}".rstrip() for line in doc.splitlines()]


def _dump(cfg: Any, indent: str, lines: list[str]) -> None:
    docs = field_docs(type(cfg))
    for f in _init_fields(type(cfg)):
        value = getattr(cfg, f.name)
        lines.extend(_comment(docs.get(f.name, ""), indent))
        if dataclasses.is_dataclass(value) and not isinstance(value, type) and _init_fields(type(value)):
            lines.append(f"{indent}{f.name}:")
            _dump(value, indent + "  ", lines)
        else:
            lines.append(f"{indent}{f.name}: {_yaml_value(config_to_dict(value), indent)}")


def config_to_yaml(cfg: Any) -> str:
    """The config as commented YAML text (deterministic: same config, same text)."""
    if not (dataclasses.is_dataclass(cfg) and not isinstance(cfg, type)):
        raise TypeError(f"expected a dataclass instance, got {cfg!r}")
    class_doc = _class_source_docs(type(cfg))[0]
    title = f"{type(cfg).__name__}: {class_doc.splitlines()[0]}" if class_doc else type(cfg).__name__
    lines = [f"# {title}"]
    _dump(cfg, "", lines)
    return "\n".join(lines) + "\n"


def save_config(cfg: Any, path: str | Path) -> Path:
    """Write the resolved config as self-documenting YAML; `load_config` reads it back equal."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(config_to_yaml(cfg), encoding="utf-8")
    return path


# command line -------------------------------------------------------------------------
def parse_cli(cls: type[T], args: Sequence[str] | None = None, description: str | None = None,
              prog: str | None = None) -> T:
    """`[--config FILE.yaml] [--field.name VALUE ...]` -> a `cls`; flags override the file.

    Every field becomes a tyro flag whose help is its docstring; `--config` is read first
    and supplies the defaults those flags start from.
    """
    import sys

    import tyro

    _require_dataclass_type(cls)
    if "config" in {f.name for f in dataclasses.fields(cls)}:
        raise TypeError(f"{cls.__name__} has a field named 'config', which clashes with --config")
    pre = argparse.ArgumentParser(prog=prog, add_help=False, allow_abbrev=False)
    pre.add_argument("--config", type=Path, default=None)
    known, remaining = pre.parse_known_args(list(sys.argv[1:] if args is None else args))
    try:
        loaded = load_config(cls, known.config)
    except ConfigError as error:
        pre.error(str(error))
    text = description if description is not None else (_class_source_docs(cls)[0] or cls.__name__)
    text += "\n\nStart from a YAML file with --config FILE.yaml; the flags below override it."
    config = tyro.cli(cls, args=remaining, default=loaded, description=text, prog=prog)
    bad = nan_fields(config)
    if bad:
        pre.error(f"NaN is not a value for --{', --'.join(name.replace('_', '-') for name in bad)}")
    return config
