"""Strict YAML loading of the config dataclasses, and writing them back.

Loading is strict: an unknown key, a missing required key or a value of the wrong type raises
:class:`~voke.errors.ConfigError` naming the file and the dotted key path; every number is
checked where it enters (:mod:`voke.config.ranges`). Lists in YAML become tuples so that configs
stay frozen and hashable. :func:`config_to_dict` and :func:`dump_config` write a config back;
reloading the written file gives an equal object.
"""

from __future__ import annotations

import dataclasses
import math
import os
import reprlib
import types
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from voke.builtin import config_path_for_class
from voke.config.ranges import check_number
from voke.errors import ConfigError
from voke.io import atomic_write_text

T = TypeVar("T")


_SHORT_REPR = reprlib.Repr()
_SHORT_REPR.maxlevel, _SHORT_REPR.maxlist, _SHORT_REPR.maxdict = 1, 4, 4
_SHORT_REPR.maxstring = _SHORT_REPR.maxother = 40


def _shown(value: Any) -> str:
    """A short ``repr(value)``, with nested and long values cut.

    A YAML alias bomb must not fill an error line, or the memory, with its expansion.
    """
    return _SHORT_REPR.repr(value)


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(value: Any, tp: Any, where: str) -> Any:
    """Convert a YAML value to type ``tp``; raise ConfigError mentioning ``where``."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, where)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0] if len(errors) == 1 else f"{where}: no type matched: {errors}")
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(f"{where}: expected one of {list(get_args(tp))}, got {_shown(value)}")
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(
                f"{where}: expected a list, got {type(value).__name__} {_shown(value)}"
            )
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if dataclasses.is_dataclass(tp):
        return _from_dict(value, tp, where)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(
                f"{where}: expected a number, got {type(value).__name__} {_shown(value)}"
            )
        if not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {value}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(
                f"{where}: expected an integer, got {type(value).__name__} {_shown(value)}"
            )
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {_shown(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(
                f"{where}: expected a string, got {type(value).__name__} {_shown(value)}"
            )
        return value
    if tp is Any:
        return value
    raise ConfigError(f"{where}: unsupported field type {_type_name(tp)}")


def _from_dict(data: Any, cls: type[T], where: str) -> T:
    if not isinstance(data, dict):
        got = "an empty file" if data is None and not where else _shown(data)
        problem = f"expected a mapping for {cls.__name__}, got {got}"
        raise ConfigError(f"{where}: {problem}" if where else problem)
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    prefix = f"{where}." if where else ""
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{prefix}{unknown[0]}: unknown key (allowed keys of {cls.__name__}: {sorted(fields)})"
        )
    kwargs = {}
    for name, f in fields.items():
        key = f"{prefix}{name}"
        if name not in data:
            no_default = (
                f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            )
            if no_default:
                raise ConfigError(f"{key}: missing required key")
            continue
        kwargs[name] = _convert(data[name], hints[name], key)
        check_number(kwargs[name], f.metadata.get("range"), key)
    try:
        return cls(**kwargs)
    except ConfigError as err:
        raise ConfigError(f"{where or cls.__name__}: {err}") from None


def config_from_dict(data: Any, cls: type[T], source: str = "<dict>") -> T:
    """Build ``cls`` from a plain dict, strictly.

    Args:
        data: the parsed YAML mapping.
        cls: the config dataclass.
        source: the file name used in error messages.

    Raises:
        ConfigError: ``"<source>: <dotted.key>: <problem>"``.
    """
    try:
        return _from_dict(data, cls, "")
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from None


def load_config(path: str | os.PathLike, cls: type[T]) -> T:
    """Load a YAML file into the frozen dataclass ``cls``.

    ``path`` may also be the name of a built-in config of that class (``sim`` for a rig, see
    :mod:`voke.builtin`).

    Raises:
        ConfigError: unreadable file, invalid YAML, unknown/missing key or wrong type, unknown
            built-in name; the message starts with the file name.
    """
    path = config_path_for_class(cls.__name__, path)
    try:
        data = yaml.safe_load(read_text(path))
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: invalid YAML: {err}") from None
    return config_from_dict(data, cls, str(path))


def read_text(path: str | os.PathLike, what: str = "config") -> str:
    """The text of a UTF-8 file (a config, a reference, dataset.yaml).

    Raises:
        ConfigError: the file cannot be read or is not UTF-8 text; the message names the file.
    """
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{path}: cannot read {what} ({err.strerror})") from None
    except UnicodeDecodeError as err:
        raise ConfigError(
            f"{path}: cannot read {what}: not UTF-8 text (byte {err.start} is 0x"
            f"{err.object[err.start]:02x})"
        ) from None


def config_to_dict(cfg: Any) -> Any:
    """A plain-Python (YAML-ready) copy of a config: dataclasses to dicts, tuples to lists."""
    if dataclasses.is_dataclass(cfg):
        return {f.name: config_to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, tuple | list):
        return [config_to_dict(v) for v in cfg]
    return cfg


def dump_config(cfg: Any, path: str | os.PathLike) -> None:
    """Write a config as YAML (atomically); :func:`load_config` reads it back equal."""
    atomic_write_text(path, yaml.safe_dump(config_to_dict(cfg), sort_keys=False))
