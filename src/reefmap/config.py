"""Typed configuration: dataclasses built from plain dicts with unknown keys rejected.

File formats stay out of the core: `reefmap.io.config` reads and writes YAML and calls
`config_from_dict` / `config_to_dict` here.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import re
import types
import typing
from typing import Any, TypeVar

__all__ = ["ConfigError", "config_from_dict", "config_to_dict", "require_count"]

ConfigT = TypeVar("ConfigT")


_YAML11_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


class ConfigError(ValueError):
    """A configuration value or key is wrong; the message names the field."""


def require_count(where: str, value: object, least: int) -> None:
    """Refuse a count that is not a whole number (any integral type, numpy's too; not a bool or a float such as
    2.0) of at least `least`: counts size arrays and loops, and a wrong one would only fail later, far from the
    setting.

    Raises:
        ValueError: naming `where`, the bound and the value.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < least:
        raise ValueError(f"{where}: must be a whole number >= {least}, got {value!r}")


def _convert(value: Any, annotation: Any, where: str, base: Any = None) -> Any:
    """`value` read as `annotation`; `base` is the field's default, which a partial nested section updates."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Literal:
        if isinstance(value, bool) or value not in args:
            raise ConfigError(f"{where}: {value!r} unknown; use one of {', '.join(map(repr, args))}")
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, where, base)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where}: invalid value {value!r}")
    if dataclasses.is_dataclass(annotation):
        if isinstance(value, annotation):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__}")
        return _from_dict(annotation, value, where, base if isinstance(base, annotation) else None)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if annotation is float:
        if isinstance(value, str) and _YAML11_NUMBER.fullmatch(value.strip()):
            # YAML 1.1 (PyYAML) reads an exponent without a decimal point, 1e-6, as a string
            value = float(value)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        # Infinity only where it is the field's own default (a "none" such as classes_beyond_m), so that every
        # saved config loads again; NaN never.
        infinite_default = isinstance(base, float) and math.isinf(base) and float(value) == base
        if not math.isfinite(float(value)) and not infinite_default:
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported field type {annotation!r}")


def _field_default(field: dataclasses.Field, base: Any) -> Any:
    """The value a field takes when its section leaves it out: `base`'s (the enclosing section's own default)
    or the field's default; None when it has neither."""
    if base is not None:
        return getattr(base, field.name)
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return None


def _from_dict(cls: type[ConfigT], data: dict, where: str, base: Any = None) -> ConfigT:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; allowed: {', '.join(fields)}")
    # A nested section given in part updates its field's default (which may differ from the nested class's own
    # defaults), so every key the file does not name keeps the value it has without the file.
    kwargs = {name: getattr(base, name) for name in fields} if base is not None else {}
    for name, value in data.items():
        default = _field_default(fields[name], base)
        kwargs[name] = _convert(value, hints[name], f"{where}.{name}", default)
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def config_from_dict(cls: type[ConfigT], data: dict | None) -> ConfigT:
    """Build the dataclass `cls` from a (nested) dict; missing keys take defaults.

    Args:
        cls: a dataclass type whose fields are bool, int, float, str, `Literal` choices, tuples of those,
            nested dataclasses, or optionals of those. A nested section given in part keeps every default it does
            not name, including defaults the enclosing class sets for it.
        data: the values; None means all defaults.

    Returns:
        A validated instance of `cls`.

    Raises:
        ConfigError: an unknown key, a value of the wrong type, or a value the dataclass rejects; the
            message names the dotted field.
    """
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{cls.__name__}: expected a mapping at the top level, got {type(data).__name__}")
    return _from_dict(cls, data, cls.__name__)


def config_to_dict(config: Any) -> dict:
    """Plain dict (tuples as lists) of a dataclass config, ready for YAML or JSON.

    Raises:
        TypeError: if `config` is not a dataclass instance.
    """
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise TypeError(f"config_to_dict: expected a dataclass instance, got {type(config).__name__}")

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        return value

    return plain(config)
