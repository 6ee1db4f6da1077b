"""numpy and Python values → plain JSON values, written once for the whole station.

Two uses, one walk:

* :func:`plain_json` — live data (session snapshots, events, the guide's answers):
  a deep copy with numpy arrays and scalars turned into lists and Python numbers,
  everything else kept as it is (NaN stays NaN; keys keep their type);
  ``drop_private`` leaves out the keys starting with ``_`` (internal fields).
* :func:`json_safe` — what a JSON column or a JSON text takes: keys become
  strings, NaN and ±inf become None, and a value of any other type raises
  ``error`` (the store raises its StorageError).

A leaf module (it imports neither sessions nor storage) so both can use it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any


class NotJsonable(TypeError):
    """A value :func:`json_safe` cannot turn into JSON (no JSON type holds it)."""


def plain_json(value: Any, *, drop_private: bool = False) -> Any:
    """A deep copy of JSON-like data with numpy values turned into Python ones."""
    return _convert(value, drop_private, None)


def copy_json(value: Any) -> Any:
    """A deep copy of JSON-like data (dicts, lists, scalars); keys starting with ``_`` dropped."""
    return _convert(value, True, None)


def json_safe(value: Any, error: Callable[[str], Exception] = NotJsonable) -> Any:
    """A copy of ``value`` that any JSON column takes: numpy → Python, NaN/inf → None."""
    return _convert(value, False, error)


def _convert(value: Any, drop_private: bool, error: Callable[[str], Exception] | None) -> Any:
    strict = error is not None
    if isinstance(value, Mapping):
        return {
            (str(k) if strict else k): _convert(v, drop_private, error)
            for k, v in value.items()
            if not (drop_private and str(k).startswith("_"))
        }
    if isinstance(value, list | tuple):
        return [_convert(v, drop_private, error) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, str | bytes):  # numpy arrays/scalars
        # a numeric array's tolist() is plain already; only NaN needs another look
        plain = value.tolist()
        return _convert(plain, drop_private, error) if strict else plain
    if not strict:
        return value
    if isinstance(value, bool) or value is None or isinstance(value, int | str):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    raise error(f"cannot store a value of type {type(value).__name__} in a record")
