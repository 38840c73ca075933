"""YAML configs: load into the typed dataclasses (unknown keys rejected) and write resolved ones."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, TypeVar

import yaml

from reefmap.config import ConfigError, config_from_dict, config_to_dict
from reefmap.io.atomic import write_atomic

__all__ = ["load_config", "save_config"]

ConfigT = TypeVar("ConfigT")


def load_config(cls: type[ConfigT], path: str | os.PathLike, defaults: ConfigT | None = None) -> ConfigT:
    """Read a YAML file into the config dataclass `cls`; the fields it does not name take `defaults`' values
    (default: the class's own defaults).

    Raises:
        ConfigError: missing or unreadable file, invalid YAML, unknown keys or bad values; the message
            names the file and the field.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read config ({exc.strerror or exc})") from exc
    try:
        data: Any = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: invalid YAML ({str(exc).splitlines()[0]})") from exc
    if defaults is not None and (data is None or isinstance(data, dict)):
        data = _merged(config_to_dict(defaults), data or {})
    try:
        return config_from_dict(cls, data)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc


def save_config(config: Any, path: str | os.PathLike) -> Path:
    """Write the resolved config as YAML (atomically).

    Raises:
        OSError: if the file cannot be written.
    """
    text = yaml.safe_dump(config_to_dict(config), sort_keys=False)
    return write_atomic(path, lambda handle: handle.write(text.encode("utf-8")))


def _merged(base: dict, override: dict) -> dict:
    """`base` with `override`'s values, nested sections merged key by key."""
    out = dict(base)
    for key, value in override.items():
        out[key] = _merged(base[key], value) if isinstance(value, dict) and isinstance(base.get(key), dict) else value
    return out
