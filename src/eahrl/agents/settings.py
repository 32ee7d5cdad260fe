"""Configs as data: every algorithm's config is a frozen dataclass, addressed by dotted paths.

    config = override(EAHRLConfig(), "llc.learning_rate", "1e-4")   # a string, typed by the field
    config = from_dict(EAHRLConfig, asdict(config))                 # round trip through JSON
    for path, default, doc in settings(EAHRLConfig): ...           # what `eahrl train` lists

A field's type (from its annotation) parses a string value: ``int``, ``float``, ``bool``
(true/false, 1/0, yes/no), ``str``, a tuple (comma-separated items of its item type), a
dataclass (reached by its own fields). Setting a field rebuilds the dataclasses on its path,
so their ``__post_init__`` checks run on the new value.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import functools
import inspect
import json
import textwrap
import types
import typing
from typing import Any

TRUE, FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")
FLIGHT_SETTINGS = {"eahrl": ("adaptive_margin", "margin_floor", "tour_prune", "turn_cap",
                             "mask_infeasible", "stall_guard", "pad_approach",
                             "last_resort", "last_resort_reserve", "tour_finish")}
"""Settings an agent may fly with other than those it was trained with (``--fly-with``): they
change which choices the high level is offered, or how the governor caps the speed, not the
networks' shapes. Here, with no JAX import, so that the CLI's help can list them."""


def flight_settings_text() -> str:
    """``eahrl: adaptive_margin, ...`` for the CLI's ``--fly-with`` help."""
    return "; ".join(f"{algo}: {', '.join(names)}" for algo, names in FLIGHT_SETTINGS.items())


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _fields(cls: type) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if f.init]


def _is_dataclass_type(tp) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _parse(tp, text: str, where: str):
    """``text`` as a value of type ``tp`` (a one-line ValueError naming ``where`` if not)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        if type(None) in typing.get_args(tp) and text.strip().lower() in ("none", "null", ""):
            return None
        return _parse(options[0], text, where)
    if origin is tuple:
        item = typing.get_args(tp)[0] if typing.get_args(tp) else str
        parts = [part.strip() for part in text.split(",")]
        if "" in parts and text.strip():
            raise ValueError(f"{where}: expected comma-separated values, got {text!r}")
        return tuple(_parse(item, part, where) for part in parts if part)
    try:
        if tp is bool:
            low = text.strip().lower()
            if low not in TRUE + FALSE:
                raise ValueError
            return low in TRUE
        if tp is int:
            return int(text)
        if tp is float:
            value = float(text)
            if value != value:
                raise ValueError
            return value
        if tp is str:
            return text
    except ValueError:
        raise ValueError(f"{where}: expected {getattr(tp, '__name__', tp)}, got {text!r}") \
            from None
    raise ValueError(f"{where}: cannot be set from the command line ({tp})")


def override(config, path: str, value, _where: str | None = None):
    """``config`` with the field at dotted ``path`` set to ``value`` (a string is parsed by
    the field's type; other values are taken as they are)."""
    where = _where or path
    head, _, rest = path.partition(".")
    cls = type(config)
    names = [f.name for f in _fields(cls)]
    if head not in names:
        raise ValueError(f"{where}: {cls.__name__} has no setting {head!r} "
                         f"(settings: {', '.join(names)})")
    tp = _hints(cls)[head]
    if rest:
        inner = getattr(config, head)
        if not dataclasses.is_dataclass(inner):
            raise ValueError(f"{where}: {head} is a {type(inner).__name__}, not a group")
        return dataclasses.replace(config, **{head: override(inner, rest, value, where)})
    if _is_dataclass_type(tp):
        raise ValueError(f"{where}: a group of settings; set one of its fields "
                         f"({where}.{_fields(tp)[0].name}=...)")
    if isinstance(value, str):
        value = _parse(tp, value, where)
    elif isinstance(value, list):
        value = tuple(value)
    return dataclasses.replace(config, **{head: value})


def apply_sets(config, assignments: list[str]):
    """``config`` with each ``path=value`` applied in order."""
    for item in assignments:
        path, eq, value = item.partition("=")
        if not eq or not path.strip():
            raise ValueError(f"--set: expected FIELD=VALUE, got {item!r}")
        config = override(config, path.strip(), value.strip())
    return config


def from_dict(cls: type, data: dict, where: str = ""):
    """The ``cls`` instance that :func:`dataclasses.asdict` turned into ``data`` (JSON).

    Every field must be there, of its type: a saved config that lacks a setting would fly with
    today's default instead of what it was trained with, so it is refused (a one-line
    ValueError naming the field by its dotted path, after ``where``). Only a setting ``cls``
    lists in ``ADDED_SETTINGS`` ({name: value}) may be absent: it did not exist in format 1,
    and ``value`` is what the method did before it. A setting ``cls`` lists in its
    ``REMOVED_SETTINGS`` ({name: (value, change)}) is dropped when it holds the value that
    means what ``cls`` does now, and refused otherwise."""
    if not isinstance(data, dict):
        raise ValueError(f"{where.rstrip('.') or cls.__name__}: expected an object of "
                         f"settings, got {_shown(data)}")
    data = _without_removed(cls, data)
    added = getattr(cls, "ADDED_SETTINGS", {})
    kwargs = {}
    for f in _fields(cls):
        tp, path = _hints(cls)[f.name], f"{where}{f.name}"
        if f.name not in data and f.name in added:
            kwargs[f.name] = added[f.name]
        elif f.name not in data:
            raise ValueError(f"lacks {path}")
        elif _is_dataclass_type(tp):
            kwargs[f.name] = from_dict(tp, data[f.name], f"{path}.")
        else:
            kwargs[f.name] = check_value(tp, data[f.name], path)
    unknown = sorted(set(data) - {f.name for f in _fields(cls)})
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown settings {', '.join(unknown)}")
    return cls(**kwargs)


def check_fields(data: dict, types_: dict[str, Any], where: str = "") -> dict:
    """The ``types_`` fields of ``data`` (a JSON object), each checked by
    :func:`check_value`; one line naming the first one missing or of another type."""
    if not isinstance(data, dict):
        raise ValueError(f"{where.rstrip('.') or 'file'}: expected a JSON object, got "
                         f"{_shown(data)}")
    missing = [name for name in types_ if name not in data]
    if missing:
        raise ValueError(f"lacks {', '.join(where + name for name in missing)}")
    return {name: check_value(tp, data[name], where + name) for name, tp in types_.items()}


_KINDS = {bool: "true or false", int: "a whole number", float: "a number", str: "a string",
          dict: "an object"}


def check_value(tp, value, where: str):
    """``value`` (read from JSON) as a value of type ``tp`` (a list becomes a tuple); a
    one-line ValueError naming ``where`` if it is of another type. A float field takes an
    integer (a hand-edited file may write 10 for 10.0); a bool is never a number."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for option in (a for a in args if a is not type(None)):
            with contextlib.suppress(ValueError):
                return check_value(option, value, where)
    elif origin is tuple:
        if isinstance(value, list | tuple):
            return tuple(check_value(args[0] if args else Any, v, where) for v in value)
    elif tp in _KINDS:
        number = isinstance(value, int | float) and not isinstance(value, bool)
        ok = {bool: isinstance(value, bool), int: number and isinstance(value, int),
              float: number, str: isinstance(value, str), dict: isinstance(value, dict)}[tp]
        if ok:
            return value
    else:
        return value  # a type JSON cannot hold: nothing to check here
    raise ValueError(f"{where}: expected {_kind(tp)}, got {_shown(value)}")


def _kind(tp) -> str:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is tuple:
        return f"a list (each {_kind(args[0])})" if args else "a list"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_kind(a) for a in args)
    return "null" if tp is type(None) else _KINDS.get(tp, getattr(tp, "__name__", str(tp)))


def _shown(value) -> str:
    """``value`` as the file writes it, cut to one short line."""
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _without_removed(cls: type, data: dict) -> dict:
    removed = getattr(cls, "REMOVED_SETTINGS", {})
    for name in set(data) & set(removed):
        kept, change = removed[name]
        if data[name] != kept:
            raise ValueError(f"{cls.__name__}: {name}={_cli_value(data[name])} is no longer "
                             f"supported: {change}")
    return {k: v for k, v in data.items() if k not in removed}


def _cli_value(value) -> str:
    """A JSON value as the command line writes it (true/false for booleans)."""
    return str(value).lower() if isinstance(value, bool) else str(value)


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass (its first line)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body
        for node, after in zip(body, body[1:], strict=False):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                    and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                    and isinstance(after.value.value, str)):
                docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def settings(cls: type, instance=None, prefix: str = "") -> list[tuple[str, Any, str]]:
    """Every settable leaf of ``cls`` as (dotted path, current value, doc), nested groups
    flattened; values from ``instance`` (default: ``cls()``)."""
    instance = cls() if instance is None else instance
    out = []
    docs = field_docs(cls)
    for f in _fields(cls):
        value = getattr(instance, f.name)
        tp = _hints(cls)[f.name]
        if _is_dataclass_type(tp):
            out += settings(tp, value, f"{prefix}{f.name}.")
        else:
            out.append((f"{prefix}{f.name}", value, docs.get(f.name, "")))
    return out


def groups(cls: type) -> list[str]:
    """Top-level names of ``cls``'s settings, nested groups as ``name.*``."""
    return [f"{f.name}.*" if _is_dataclass_type(_hints(cls)[f.name]) else f.name
            for f in _fields(cls)]


def check_ranges(config, *, positive=(), at_least_one=(), non_negative=(), fractions=()):
    """One line naming the first field of ``config`` outside its range."""
    import math

    rules = ([(n, lambda v: v > 0, "finite and positive") for n in positive]
             + [(n, lambda v: v >= 1, "at least 1") for n in at_least_one]
             + [(n, lambda v: v >= 0, "finite and non-negative") for n in non_negative]
             + [(n, lambda v: 0 <= v <= 1, "between 0 and 1") for n in fractions])
    for name, ok, what in rules:
        value = getattr(config, name)
        if not (math.isfinite(value) and ok(value)):
            raise ValueError(f"{name}: must be {what}, got {value}")
