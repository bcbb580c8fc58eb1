"""A nested config dict stored as flat HDF5 attributes ("physics.radius" -> value) and back.

Scalars, strings and homogeneous non-empty lists are stored natively; anything else (empty
lists or tables, nested or mixed lists) as JSON text, listed in the attribute ``__json_keys__``.
"""

from __future__ import annotations

import json
from typing import Any

import h5py
import numpy as np

from taichi_dem.storage.schema import py

JSON_KEYS_ATTR = "__json_keys__"


def flatten(config: dict, prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1}; a key containing "." is refused (ValueError)."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        key = str(key)
        if "." in key:
            raise ValueError(f"config key {prefix + key!r} contains '.', which the run file uses as separator")
        full = prefix + key
        if isinstance(value, dict) and value:
            out.update(flatten(value, full + "."))
        else:
            out[full] = value
    return out


def _attr_value(value: Any) -> tuple[Any, bool]:
    """(value to store as an HDF5 attribute, stored_as_json)."""
    if isinstance(value, (bool, np.bool_)):
        return np.bool_(value), False
    if isinstance(value, (int, np.integer)):
        return np.int64(value), False
    if isinstance(value, (float, np.floating)):
        return np.float64(value), False
    if isinstance(value, str):
        return value, False
    if isinstance(value, (list, tuple)) and value:
        types = {type(v) for v in value}
        dtype = {frozenset({bool}): bool, frozenset({int}): np.int64, frozenset({float}): np.float64,
                 frozenset({str}): h5py.string_dtype()}.get(frozenset(types))
        if dtype is not None:
            return np.array(value, dtype=dtype), False
    if isinstance(value, np.ndarray) and value.dtype.kind in "biuf" and value.ndim == 1 and value.size:
        return value, False
    if isinstance(value, np.ndarray):
        value = value.tolist()
    return json.dumps(value, default=str), True


def write_config(attrs: h5py.AttributeManager, config: dict) -> None:
    """Store ``config`` flattened into ``attrs``."""
    json_keys = []
    for key, value in flatten(config).items():
        stored, as_json = _attr_value(value)
        attrs[key] = stored
        if as_json:
            json_keys.append(key)
    attrs[JSON_KEYS_ATTR] = np.array(json_keys, dtype=h5py.string_dtype())


def read_config(attrs: h5py.AttributeManager) -> dict:
    """The nested config dict stored by :func:`write_config`."""
    json_keys = set(py(attrs[JSON_KEYS_ATTR])) if JSON_KEYS_ATTR in attrs else set()
    out: dict = {}
    for full in sorted(attrs.keys()):
        if full == JSON_KEYS_ATTR:
            continue
        value = py(attrs[full])
        if full in json_keys:
            value = json.loads(value)
        node = out
        parts = full.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out
