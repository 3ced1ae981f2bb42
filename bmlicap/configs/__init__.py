"""Frozen-dataclass configurations to and from plain data (dicts, lists, YAML), and overrides.

- :func:`to_dict` turns a (nested) dataclass into dicts, lists and scalars: what checkpoints
  store (``torch.load(weights_only=True)`` reads it back) and what run folders record.
- :func:`from_dict` rebuilds the dataclass from such data, following the type hints (nested
  dataclasses, tuples of them, ``X | None``); unknown keys are refused with the key's path.
- :func:`override` applies ``"a.b.c=value"`` strings (values parsed as YAML) to a dataclass.
- :func:`load_yaml` reads a YAML mapping.
"""
from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any

__all__ = ["to_dict", "from_dict", "override", "load_yaml", "diff"]


def to_dict(obj) -> Any:
    """Dataclasses -> dicts, tuples -> lists, recursively; scalars unchanged."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_dict(v) for k, v in obj.items()}
    return obj


def _convert(hint, value, where: str):
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        errors = []
        if isinstance(value, dict):
            # a union of dataclasses: try the one naming most of the keys first, so its error is the one reported
            def fit(a):
                return -len(set(value) & {f.name for f in dataclasses.fields(a)}) if dataclasses.is_dataclass(a) else 0
            args = tuple(sorted(args, key=fit))
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(a, value, where)
            except (TypeError, ValueError) as e:
                errors.append(str(e))
        raise ValueError(errors[0] if errors else f"{where}: cannot convert {value!r}")
    if dataclasses.is_dataclass(hint):
        if dataclasses.is_dataclass(value) and isinstance(value, hint):
            return value
        if not isinstance(value, dict):
            raise ValueError(f"{where}: got {value!r}, expected a mapping for {hint.__name__}")
        return from_dict(hint, value, where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where}: got {value!r}, expected a list")
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if args and len(args) != len(value):
            raise ValueError(f"{where}: got {len(value)} items, expected {len(args)}")
        return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value))) if args \
            else tuple(value)
    if hint is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if hint is float and isinstance(value, str):  # YAML 1.1 reads "3e-4" as a string
        try:
            return float(value)
        except ValueError:
            raise ValueError(f"{where}: got {value!r}, expected a number") from None
    if hint is int and isinstance(value, bool):
        raise ValueError(f"{where}: got {value!r}, expected an integer")
    if hint in (int, str, bool) and not isinstance(value, hint):
        if hint is int and isinstance(value, float) and value.is_integer():
            return int(value)
        raise ValueError(f"{where}: got {value!r}, expected {hint.__name__}")
    return value


def from_dict(cls, data: dict, where: str = "config"):
    """Build dataclass ``cls`` from ``data`` (missing keys take their defaults)."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: got {type(data).__name__}, expected a mapping")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{where}: unknown key {where}.{unknown[0]} (expected one of {sorted(names)})")
    kwargs = {k: _convert(hints[k], v, f"{where}.{k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except TypeError as e:
        raise ValueError(f"{where}: {e}") from None


def override(cfg, assignments) -> Any:
    """``cfg`` with ``"a.b=value"`` assignments applied (values parsed as YAML: ``0.3``, ``[1, 2]``,
    ``null``, ``true``); ValueError naming a bad assignment or key."""
    import yaml

    data = to_dict(cfg)
    for text in assignments:
        key, sep, raw = str(text).partition("=")
        if not sep or not key:
            raise ValueError(f"override {text!r}: expected KEY=VALUE, e.g. optim.lr=3e-4")
        node = data
        parts = key.strip().split(".")
        for p in parts[:-1]:
            if not isinstance(node, dict) or p not in node:
                raise ValueError(f"override {text!r}: no key {key!r} in the configuration")
            node = node[p]
        if not isinstance(node, dict) or parts[-1] not in node:
            raise ValueError(f"override {text!r}: no key {key!r} in the configuration")
        try:
            node[parts[-1]] = yaml.safe_load(raw)
        except yaml.YAMLError as e:
            raise ValueError(f"override {text!r}: value is not valid YAML ({e})") from None
    return from_dict(type(cfg), data)


def load_yaml(path) -> dict:
    """A YAML file holding a mapping; ValueError naming the file otherwise."""
    import yaml

    try:
        with open(path) as f:
            data = yaml.safe_load(f)
    except OSError as e:
        raise ValueError(f"{path}: cannot read ({e.strerror})") from None
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML ({e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a YAML mapping at the top level")
    return data


def diff(a, b, where: str = "") -> str | None:
    """The first key path where plain data ``a`` and ``b`` differ, or None."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return f"{where}{k}"
            d = diff(a[k], b[k], f"{where}{k}.")
            if d:
                return d
        return None
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return where.rstrip(".") or "(root)"
        for i, (x, y) in enumerate(zip(a, b)):
            d = diff(x, y, f"{where}{i}.")
            if d:
                return d
        return None
    return None if a == b else (where.rstrip(".") or "(root)")
