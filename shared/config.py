"""Typed run configuration: dataclasses loaded from YAML, overridden on the command line, saved
beside every run's outputs with each field's docstring as a comment.

A config is a plain dataclass (nested dataclasses allowed) whose every field is followed by a
docstring, as in shared/camera.py. The same docstrings become `--help` text (tyro reads them)
and comments in saved configs (`field_docs` reads them with `ast`). A config checks its values
when it is built (`__post_init__`, raising shared/errors.py `ConfigError`); there is no
separate validate() to remember.

Loading starts from the dataclass defaults, so a YAML file that sets one nested field keeps the
others at the defaults the *parent* declares (a `default_factory` that builds a non-default
child is honoured), then merges the file, then builds the object with dacite (strict: unknown
keys and wrong types are errors, reported with the file and the dotted field path). On the
command line (`parse_cli`) the flags are applied on top of that, by tyro.

A field may hold one of several provider configs (a union of dataclasses that each name
themselves by a `kind` class attribute: backend/providers.py). Such a field is saved with its
`kind`, loaded by it (a file may switch providers; the other keys merge over that provider's
defaults), and offered on the command line as a subcommand, `ROLE:KIND`, whose flags follow.
A config with many flags answers `--help` with a summary (shared/cli_help.py) and `--help-all`
with every flag.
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

from shared.errors import ConfigError


T = TypeVar("T")

__all__ = [
    "ConfigError", "load_config", "config_to_dict", "config_to_yaml", "save_config", "field_docs",
    "missing_field_docs", "parse_cli",
]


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


def provider_kind(cfg_or_cls: Any) -> str | None:
    """The `kind` a provider config names itself by (a str class attribute), else None."""
    kind = getattr(cfg_or_cls if isinstance(cfg_or_cls, type) else type(cfg_or_cls), "kind", None)
    return kind if isinstance(kind, str) else None


def provider_choices(annotation: Any) -> list[type] | None:
    """The members of a provider union (a field that holds one of several provider configs, each
    naming itself by `kind`; the command line offers them as subcommands), else None."""
    if not _is_union(annotation):
        return None
    members = [typing.get_args(a)[0] if typing.get_origin(a) is typing.Annotated else a for a in typing.get_args(annotation)]
    if len(members) < 2 or not all(dataclasses.is_dataclass(m) and provider_kind(m) for m in members):
        return None
    return members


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
        data = {f.name: config_to_dict(getattr(cfg, f.name)) for f in _init_fields(type(cfg))}
        kind = provider_kind(cfg)
        return {"kind": kind, **data} if kind else data  # a provider config records which it is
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
    """Plain data for one config class, built up from its defaults and a file.

    Remembers which source set each dotted path so a type error found later by dacite can name
    the file the bad value came from.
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
            choices = provider_choices(annotation)
            if choices is not None:
                self._merge_provider(choices, base, key, value, path, source)
                continue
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

    def _merge_provider(self, choices: list[type], base: dict, key: str, value: Any, path: str, source: str) -> None:
        """A provider field: `kind` picks the config class (the current one when left out), whose
        defaults the other keys are merged over."""
        kinds = [provider_kind(c) for c in choices]
        if not isinstance(value, Mapping):
            raise ConfigError(f"{source}: field '{path}' is a provider: a mapping with 'kind' one of {kinds}, got {value!r}")
        current = base.get(key) if isinstance(base.get(key), dict) else {}
        kind = value.get("kind", current.get("kind"))
        if kind not in kinds:
            raise ConfigError(f"{source}: field '{path}.kind' must be one of {kinds}, got {kind!r}")
        member = choices[kinds.index(kind)]
        if current.get("kind") != kind:
            base[key] = {"kind": kind, **_defaults(member)}
        self.sources[f"{path}.kind"] = source
        self._merge(member, base[key], {k: v for k, v in value.items() if k != "kind"}, f"{path}.", source)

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


def load_config(cls: type[T], path: str | Path | None = None) -> T:
    """Build a `cls` from its defaults and the YAML file `path` (None: the defaults alone)."""
    _require_dataclass_type(cls)
    return _build(cls, _merged(cls, path))


def _merged(cls: type, path: str | Path | None) -> _Merge:
    merge = _Merge(cls, str(path) if path is not None else f"defaults of {cls.__name__}")
    if path is not None:
        merge.apply(_read_yaml(Path(path)), str(path))
    return merge


def _with_providers_built(cls: type, data: dict, prefix: str = "") -> dict:
    """`data` with each provider field (a mapping with its `kind`) built into its config class,
    which dacite cannot pick from a union by itself."""
    out = dict(data)
    for f in _init_fields(cls):
        if f.name not in out:
            continue
        annotation = _hints(cls)[f.name]
        choices = provider_choices(annotation)
        value = out[f.name]
        if choices is not None and isinstance(value, Mapping):
            member = next(c for c in choices if provider_kind(c) == value.get("kind"))
            fields = {k: v for k, v in value.items() if k != "kind"}
            try:
                out[f.name] = dacite.from_dict(member, _with_providers_built(member, fields, f"{prefix}{f.name}."),
                                               config=_DACITE)
            except dacite.DaciteFieldError as error:
                error.update_path(f"{prefix}{f.name}")
                raise
            continue
        nested = _nested_dataclass(annotation)
        if nested is not None and isinstance(value, Mapping):
            out[f.name] = _with_providers_built(nested, value, f"{prefix}{f.name}.")
    return out


def _build(cls: type[T], merge: _Merge, name: str | None = None) -> T:
    """`cls` from the merged data, every error a ConfigError that names the source and the field."""
    name = name or cls.__name__
    try:
        config = dacite.from_dict(cls, _with_providers_built(cls, merge.data), config=_DACITE)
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
    except (TypeError, ValueError) as error:  # a __post_init__ check (ConfigError is one) or a failed cast
        raise ConfigError(f"{merge.default_source}: invalid {name}: {error}") from None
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
    kind = provider_kind(cfg)
    if kind:
        lines.append(f"{indent}# which provider (the command line's subcommand)")
        lines.append(f"{indent}kind: {_yaml_value(kind, indent)}")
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
def _cli_default(cls: type, merge: _Merge) -> Any:
    """The `cls` instance tyro starts from: the defaults merged with the file.

    A field without a default that the file does not give either is set to tyro.MISSING, which
    tyro then asks for on the command line (a required positional argument or flag). Such an
    instance is only read by tyro, never used: it is made without calling `cls.__init__` (its
    given fields come from a dataclass of those fields alone, so nested configs are built and
    checked), and `cls` checks itself when tyro builds the real one from the arguments.
    """
    import tyro

    init_fields = _init_fields(cls)
    if all(f.name in merge.data for f in init_fields):
        return _build(cls, merge)
    given = [f for f in init_fields if f.name in merge.data]
    partial = dataclasses.make_dataclass(f"{cls.__name__}Given", [(f.name, _hints(cls)[f.name]) for f in given])
    built = _build(partial, merge, name=cls.__name__)
    default = object.__new__(cls)
    for f in init_fields:
        object.__setattr__(default, f.name, getattr(built, f.name) if f.name in merge.data else tyro.MISSING)
    return default


def parse_cli(cls: type[T], args: Sequence[str] | None = None, description: str | None = None,
              prog: str | None = None) -> T:
    """`[--config FILE.yaml] [POSITIONAL ...] [--field.name VALUE ...]` -> a `cls`; flags override the file.

    Every field becomes a tyro argument whose help is its docstring: a flag, or a positional
    argument where the field is marked `tyro.conf.Positional` (other tyro markers, such as
    `tyro.conf.arg(aliases=...)`, apply as well). `--config` is read first and supplies the
    defaults those arguments start from; a required field the file gives becomes optional.
    A bad value (a type error, a failed `__post_init__` check, NaN) is a usage error: exit 2.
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
        default = _cli_default(cls, _merged(cls, known.config))
    except ConfigError as error:
        pre.error(str(error))
    text = description if description is not None else (_class_source_docs(cls)[0] or cls.__name__)
    text += "\n\nStart from a YAML file with --config FILE.yaml; the arguments below override it."
    from shared.cli_help import SUMMARY_HELP_OVER_FLAGS, count_flags, positional_fields, summary_help
    if "--help-all" in remaining:  # tyro's full help: every flag of the chosen providers
        remaining = ["--help" if a == "--help-all" else a for a in remaining]
    elif ("-h" in remaining or "--help" in remaining) and count_flags(default) > SUMMARY_HELP_OVER_FLAGS:
        print(summary_help(cls, default, prog or cls.__name__, text, positional_fields(cls)), end="")
        raise SystemExit(0)
    # Flags may follow the provider subcommands they sit above (`build CAPTURE perception.segmenter:sam --out RUN`).
    config = tyro.cli(cls, args=remaining, default=default, description=text, prog=prog,
                      config=(tyro.conf.CascadeSubcommandArgs,))
    bad = nan_fields(config)
    if bad:
        pre.error(f"NaN is not a value for --{', --'.join(name.replace('_', '-') for name in bad)}")
    return config
