"""Nested dataclass configs to and from plain dicts / YAML (saved beside every checkpoint)."""

from __future__ import annotations

import dataclasses
import os
import tempfile
import types
import typing

import yaml


def to_dict(cfg) -> dict:
    """A YAML-safe dict of a (nested) dataclass config; tuples become lists."""

    def plain(x):
        if dataclasses.is_dataclass(x):
            return {f.name: plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
        if isinstance(x, tuple | list):
            return [plain(v) for v in x]
        if isinstance(x, dict):
            return {k: plain(v) for k, v in x.items()}
        return x

    return plain(cfg)


def _build(tp, value):
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        return _build(inner[0], value)
    if origin is tuple:
        return tuple(value)
    return value


def from_dict(cls, data: dict):
    """Rebuild a dataclass of type `cls` from to_dict's output (unknown keys are an error)."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown config keys {sorted(unknown)}; allowed {sorted(names)}")
    return cls(**{k: _build(hints[k], v) for k, v in data.items()})


def atomic_write_text(path: str, text: str) -> None:
    """Write a file so that readers see the old or the new content, never a partial one."""
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
    with os.fdopen(fd, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def save_yaml(cfg, path: str) -> None:
    atomic_write_text(path, yaml.safe_dump(to_dict(cfg), sort_keys=False))
