"""Frozen-dataclass configurations to and from plain data (dicts, lists, YAML), and overrides.

- :func:`to_dict` turns a (nested) dataclass into dicts, lists and scalars: what checkpoints
  store (``torch.load(weights_only=True)`` reads it back) and what run folders record.
- :func:`from_dict` rebuilds the dataclass from such data, following the type hints (nested
  dataclasses, tuples of them, ``X | None``); unknown keys are refused with the key's path.
- :func:`override` applies ``"a.b.c=value"`` strings (values parsed as YAML) to a dataclass.
- :func:`load_yaml` reads a YAML mapping.

Which library does what. ``dacite`` builds the dataclasses from the data (``from_dict``: type
hints, unions, nested dataclasses and tuples of them, unknown keys refused), the standard
library's ``dataclasses.asdict`` takes them apart, PyYAML parses files and override values.
Not OmegaConf's structured configs: they turn tuple fields into lists (a frozen dataclass
built back would no longer equal, or hash like, the original), take unions only of
primitives (``augment: AugmentConfig | None`` is a union with a dataclass), and read override
values with their own grammar rather than YAML, which ``--set`` has always used. A field
someone adds keeps working with no change here: everything follows the type hints.
"""
from __future__ import annotations

import dataclasses
from typing import Any

__all__ = ["to_dict", "from_dict", "override", "load_yaml", "diff"]


def _plain(obj) -> Any:
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    return obj


def to_dict(obj) -> Any:
    """Dataclasses -> dicts, tuples -> lists, recursively; scalars unchanged."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        obj = dataclasses.asdict(obj)
    return _plain(obj)


def _number(hint):
    """The ``type_hooks`` that read numbers as before: an int or a numeric string ("3e-4", which
    YAML 1.1 reads as a string) for a float, a whole float for an int. Anything else is passed
    on unchanged, so dacite's type check names the field it fails on."""
    def to_float(v):
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
        if isinstance(v, str):
            try:
                return float(v)
            except ValueError:
                return v
        return v

    def to_int(v):
        return int(v) if isinstance(v, float) and v.is_integer() else v
    return {float: to_float, int: to_int}[hint]


def _unknown_key(cls, data, where: str) -> str | None:
    """The first key of ``data`` (a path under ``where``) that no field of ``cls`` has, with the
    names expected there; dacite says which key, not where."""
    import typing
    if isinstance(data, (list, tuple)) and typing.get_origin(cls) is tuple:
        args = [a for a in typing.get_args(cls) if a is not Ellipsis]
        for i, item in enumerate(data):
            found = _unknown_key(args[min(i, len(args) - 1)], item, f"{where}.{i}") if args else None
            if found:
                return found
        return None
    if not (dataclasses.is_dataclass(cls) and isinstance(data, dict)):
        return None
    hints = typing.get_type_hints(cls)
    names = sorted(f.name for f in dataclasses.fields(cls))
    for k in sorted(data, key=str):
        if k not in names:
            return f"unknown key {where}.{k} (expected one of {names})"
        hint = hints[k]
        for sub in ((hint,) if typing.get_origin(hint) is tuple else (typing.get_args(hint) or (hint,))):
            found = _unknown_key(sub, data[k], f"{where}.{k}")
            if found:
                return found
    return None


_DACITE_CONFIG = None


def _dacite_config():
    global _DACITE_CONFIG
    if _DACITE_CONFIG is None:
        import dacite
        _DACITE_CONFIG = dacite.Config(strict=True, cast=[tuple], type_hooks={float: _number(float), int: _number(int)})
    return _DACITE_CONFIG


def from_dict(cls, data: dict, where: str = "config"):
    """Build dataclass ``cls`` from ``data`` (missing keys take their defaults)."""
    import dacite

    if not isinstance(data, dict):
        raise ValueError(f"{where}: got {type(data).__name__}, expected a mapping")
    try:
        return dacite.from_dict(cls, data, config=_dacite_config())
    except dacite.UnexpectedDataError as e:
        found = _unknown_key(cls, data, where) or f"unknown key {sorted(e.keys)[0]}"
        raise ValueError(f"{where}: {found}") from None
    except dacite.WrongTypeError as e:
        want = getattr(e.field_type, "__name__", str(e.field_type))
        raise ValueError(f"{where}.{e.field_path}: got {e.value!r}, expected {want}") from None
    except (dacite.DaciteError, TypeError, ValueError) as e:
        raise ValueError(f"{where}: {' '.join(str(e).split())}") from None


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
